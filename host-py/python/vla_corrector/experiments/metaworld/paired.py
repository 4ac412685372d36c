"""Paired statistics: every variant against open loop on the same initial states.

Episode ``i`` of every variant of a (task, horizon, disturbance) starts from the same seed, so a
comparison is a set of **pairs** ``(variant episode, open-loop episode)`` with the same
``(task, horizon, disturbance, seed)``. Per comparison (:func:`compare`):

- ``wins`` / ``losses``: pairs where only the variant / only open loop succeeds, and the exact
  two-sided sign-test (McNemar) p-value of ``wins`` against ``losses``;
- the success difference ``mean(s_v - s_b)`` with a 95 % paired-bootstrap percentile interval
  (``B`` resamples of the pairs, a fixed seed, so a report is reproducible);
- the efficiency gain ``(S_v / C_v) / (S_b / C_b) - 1`` (``S`` successes, ``C`` policy calls of the
  resampled pairs; calls up to the success, as episodes end there) with its paired-bootstrap interval,
  over the resamples where the baseline succeeds at least once (``gain_defined`` says how many).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Final

import numpy as np

__all__ = ["BOOTSTRAP", "Comparison", "compare", "pair_up", "paired_rows", "sign_test", "variant_label", "paired_table"]

#: Bootstrap resamples of every interval.
BOOTSTRAP: Final = 10_000

#: What pairs two episodes: the same task, horizon, disturbance (and its options) and seed.
PAIR_KEY: Final = ("task", "horizon", "disturbance", "shift", "near", "moved", "seed")


@dataclass(frozen=True)
class Comparison:
    """One variant against its open-loop twins (see the module doc).

    ``diff`` and ``gain`` are point estimates; ``*_lo`` / ``*_hi`` their 95 % interval; ``gain*`` are
    ``None`` when open loop never succeeds in these pairs."""

    pairs: int
    wins: int
    losses: int
    p_value: float
    success: float
    baseline: float
    diff: float
    diff_lo: float
    diff_hi: float
    calls: float
    baseline_calls: float
    gain: float | None
    gain_lo: float | None
    gain_hi: float | None
    gain_defined: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)


def sign_test(wins: int, losses: int) -> float:
    """Exact two-sided binomial p-value of ``wins`` against ``losses`` under p = 1/2 (1.0 for none)."""
    n = wins + losses
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(wins, losses) + 1)) / 2**n
    return float(min(1.0, 2 * tail))


def compare(success: Sequence[bool], calls: Sequence[float], base_success: Sequence[bool],
            base_calls: Sequence[float], *, resamples: int = BOOTSTRAP, seed: int = 0) -> Comparison:
    """The paired comparison of a variant's episodes with their twins (index ``i`` is one pair);
    ``ValueError`` for no pairs or unequal lengths."""
    s = np.asarray(success, dtype=np.float64)
    c = np.asarray(calls, dtype=np.float64)
    sb = np.asarray(base_success, dtype=np.float64)
    cb = np.asarray(base_calls, dtype=np.float64)
    n = len(s)
    if n == 0 or not (len(c) == len(sb) == len(cb) == n):
        raise ValueError(f"compare: expected the same number (>= 1) of pairs in every column, got "
                         f"{len(s)}, {len(c)}, {len(sb)}, {len(cb)}")
    wins = int(np.sum((s == 1) & (sb == 0)))
    losses = int(np.sum((s == 0) & (sb == 1)))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(resamples, n))
    diffs = (s[idx] - sb[idx]).mean(axis=1)
    sv, cv, sbb, cbb = s[idx].sum(axis=1), c[idx].sum(axis=1), sb[idx].sum(axis=1), cb[idx].sum(axis=1)
    defined = (sbb > 0) & (cv > 0)
    gains = (sv[defined] / cv[defined]) / (sbb[defined] / cbb[defined]) - 1
    gain = (s.sum() / c.sum()) / (sb.sum() / cb.sum()) - 1 if sb.sum() > 0 and c.sum() > 0 else None
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    glo, ghi = (np.percentile(gains, [2.5, 97.5]) if gains.size else (None, None))
    return Comparison(pairs=n, wins=wins, losses=losses, p_value=sign_test(wins, losses), success=float(s.mean()),
                      baseline=float(sb.mean()), diff=float(s.mean() - sb.mean()), diff_lo=float(lo),
                      diff_hi=float(hi), calls=float(c.mean()), baseline_calls=float(cb.mean()),
                      gain=None if gain is None else float(gain),
                      gain_lo=None if glo is None else float(glo), gain_hi=None if ghi is None else float(ghi),
                      gain_defined=int(defined.sum()))


def pair_up(episodes: Sequence[Mapping[str, Any]], baseline: str = "open_loop"
            ) -> dict[tuple[Any, ...], list[tuple[Mapping[str, Any], Mapping[str, Any]]]]:
    """The pairs of every (disturbance, task, horizon, variant, eta) with its ``baseline`` twins
    (episodes without a twin are left out; a duplicate twin is a ``ValueError``)."""
    twins: dict[tuple[Any, ...], Mapping[str, Any]] = {}
    for e in episodes:
        if e["variant"] == baseline:
            key = tuple(e.get(k) for k in PAIR_KEY)
            if key in twins:
                raise ValueError(f"pair_up: two {baseline} episodes for {dict(zip(PAIR_KEY, key, strict=True))}")
            twins[key] = e
    groups: dict[tuple[Any, ...], list[tuple[Mapping[str, Any], Mapping[str, Any]]]] = defaultdict(list)
    for e in episodes:
        if e["variant"] == baseline:
            continue
        twin = twins.get(tuple(e.get(k) for k in PAIR_KEY))
        if twin is not None:
            groups[(e.get("disturbance") or "", e["task"], e["horizon"], e["variant"], e.get("eta"))].append((e, twin))
    return groups


def _calls(episode: Mapping[str, Any]) -> float:
    """The episode's calls up to its success (``calls_to_success`` of a full-length episode)."""
    return float(episode.get("calls_to_success", episode["calls"]))


def paired_rows(episodes: Sequence[Mapping[str, Any]], *, by_task: bool = True,
                resamples: int = BOOTSTRAP) -> list[dict[str, Any]]:
    """One row per (disturbance, task (or ``all``), horizon, variant, eta): its :class:`Comparison`
    with open loop. Pooled rows (``task == "all"``) pool the pairs of every task."""
    from vla_corrector.experiments.metaworld.evaluate import ALL_VARIANTS

    groups = pair_up(episodes)
    pooled: dict[tuple[Any, ...], list[tuple[Mapping[str, Any], Mapping[str, Any]]]] = defaultdict(list)
    for (dist, _task, h, v, eta), pairs in groups.items():
        pooled[(dist, "all", h, v, eta)].extend(pairs)
    several = len({k[1] for k in groups}) > 1
    chosen = ({**groups, **pooled} if several else groups) if by_task else pooled
    rows = []
    order = {v: i for i, v in enumerate(ALL_VARIANTS)}
    for key in sorted(chosen, key=lambda k: (k[0], k[1] == "all", k[1], k[2], order.get(k[3], 99), k[4] or 0)):
        pairs = chosen[key]
        cmp = compare([bool(e["success"]) for e, _ in pairs], [_calls(e) for e, _ in pairs],
                      [bool(b["success"]) for _, b in pairs], [_calls(b) for _, b in pairs], resamples=resamples)
        dist, task, h, v, eta = key
        rows.append({"disturbance": dist or None, "task": task, "horizon": h, "variant": v, "eta": eta}
                    | cmp.to_dict())
    return rows


def _pct(x: float) -> str:
    return f"{100 * x:+.1f}"


def variant_label(row: Mapping[str, Any]) -> str:
    """A row's variant as a table names it: with its OGG strength where it has one
    (``truncation_ogg (eta 0.1)``), so that the rows of an eta sweep tell apart."""
    return row["variant"] if row.get("eta") is None else f"{row['variant']} (eta {row['eta']:g})"


def paired_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The rows of :func:`paired_rows` as a markdown table, the variants named by :func:`variant_label`."""
    lines = ["| disturbance | task | H | variant | pairs | success % (OL %) | wins / losses | p (sign) | "
             "diff, points [95 % CI] | calls (OL) | efficiency gain [95 % CI] |", "|" + "---|" * 11]
    for r in rows:
        gain = ("-" if r["gain"] is None else
                f"{r['gain']:+.3f} [{r['gain_lo']:+.3f}, {r['gain_hi']:+.3f}]" if r["gain_lo"] is not None else
                f"{r['gain']:+.3f}")
        lines.append(f"| {r['disturbance'] or 'none'} | {r['task'].removesuffix('-v3')} | {r['horizon']} | "
                     f"{variant_label(r)} | {r['pairs']} | {100 * r['success']:.1f} ({100 * r['baseline']:.1f}) | "
                     f"{r['wins']} / {r['losses']} | {r['p_value']:.3g} | {_pct(r['diff'])} "
                     f"[{_pct(r['diff_lo'])}, {_pct(r['diff_hi'])}] | {r['calls']:.2f} ({r['baseline_calls']:.2f}) | "
                     f"{gain} |")
    return "\n".join(lines)
