"""Detection measured as a detector is: delays, false alarms, the ROC of the smoothed score.

Read from the monitored episodes of an evaluation (``truncation``, ``truncation_ogg`` and
``oracle_latent``, and the motion-floor variants: their detector runs; the oracle-trigger variants' is
muted) and their per-step
traces:

- per disturbed episode (the jump made at step ``j``): detected within :data:`FAST` and within
  :data:`~.disturb.DETECTION_STEPS` steps (an Interrupt at ``j <= t <= j + n``, as ``tune`` counts), the delay ``t - j`` of
  the first Interrupt at or after ``j``, or never;
- per undisturbed episode: false alarms, i.e. Interrupts before the success (episodes end at the
  success; in full-length episodes only those before it are counted);
- the ROC of the smoothed score ``e_t`` as a detector of "within ``DETECTION_STEPS`` steps after a
  jump": positives are the steps ``j .. j + n`` of disturbed episodes, negatives every step of the
  undisturbed ones before their success (defined scores only), and its AUROC (the Mann-Whitney
  statistic, ties counted half);
- the same score within the disturbed episodes: its median over the :data:`~.disturb.DETECTION_STEPS`
  steps before the jump and after it, and the AUROC of after against before (``local``): whether the
  jump moves the score at all, apart from how high undisturbed episodes run (a failing episode stands
  still for hundreds of steps, and stillness scores high);
- the distribution of ``E_t`` (the raw score) over the steps of successful and of failed undisturbed
  episodes before the success, the paper's figure;
- where the Interrupts fall: the share at steps with the fingers within :data:`CRITICAL` of the object
  (before a grasp or holding it) and with the object within :data:`CRITICAL` of the goal.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from vla_corrector.experiments.metaworld.disturb import DETECTION_STEPS
from vla_corrector.experiments.metaworld.evaluate import trace_key

__all__ = ["FAST", "CRITICAL", "MONITORED", "auroc", "roc_curve", "detection_summary", "detection_table"]

#: The short detection window, steps.
FAST: Final = 10
#: Distance that makes a step critical (fingers to object, object to goal), metres.
CRITICAL: Final = 0.05
#: The variants whose own detector fires (on the policy's latents, and on privileged state).
MONITORED: Final = ("truncation", "truncation_ogg", "truncation_motion", "truncation_ogg_motion", "oracle_latent")

F64 = npt.NDArray[np.float64]


def auroc(positives: Sequence[float] | F64, negatives: Sequence[float] | F64) -> float | None:
    """``P(x_pos > x_neg) + P(x_pos == x_neg) / 2`` over all pairs (None when a side is empty)."""
    pos, neg = np.asarray(positives, np.float64), np.sort(np.asarray(negatives, np.float64))
    if pos.size == 0 or neg.size == 0:
        return None
    below = np.searchsorted(neg, pos, side="left")
    ties = np.searchsorted(neg, pos, side="right") - below
    return float((below + 0.5 * ties).sum() / (pos.size * neg.size))


def roc_curve(positives: Sequence[float] | F64, negatives: Sequence[float] | F64) -> tuple[F64, F64]:
    """``(false-positive rate, true-positive rate)`` at every threshold ``e >= x`` (from +inf down)."""
    pos, neg = np.sort(np.asarray(positives, np.float64)), np.sort(np.asarray(negatives, np.float64))
    thresholds = np.unique(np.concatenate([pos, neg]))[::-1]
    tpr = (pos.size - np.searchsorted(pos, thresholds, side="left")) / max(pos.size, 1)
    fpr = (neg.size - np.searchsorted(neg, thresholds, side="left")) / max(neg.size, 1)
    return np.r_[0.0, fpr], np.r_[0.0, tpr]


def _before_success(e: Mapping[str, Any], n: int) -> int:
    """Steps of the episode's trace before its success (all ``n`` when it never succeeds)."""
    return min(n, int(e["success_step"]) - 1) if e["success"] and e.get("success_step") else n


def detection_summary(episodes: Sequence[Mapping[str, Any]], traces: Mapping[str, Any],
                      variants: Sequence[str] = MONITORED) -> dict[str, Any]:
    """The metrics of the module doc for the episodes of ``variants``, per (disturbance, variant) and
    the score samples behind the ROC and the E_t distributions (``samples``, for the plots)."""
    ran = {e["variant"] for e in episodes}
    variants = [v for v in variants if v in ran]  # the variants the evaluation ran, in their order
    rows: list[dict[str, Any]] = []
    samples: dict[str, dict[str, list[float]]] = {}
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for e in episodes:
        if e["variant"] in variants:
            groups.setdefault((e.get("disturbance") or "", e["variant"]), []).append(e)
    negatives: dict[str, list[float]] = {v: [] for v in variants}
    positives: dict[str, list[float]] = {v: [] for v in variants}
    before: dict[str, list[float]] = {v: [] for v in variants}
    raw: dict[str, dict[bool, list[float]]] = {v: {True: [], False: []} for v in variants}
    critical: dict[str, list[int]] = {v: [0, 0, 0] for v in variants}
    for (dist, variant), eps in sorted(groups.items()):
        delays: list[int] = []
        within_fast = within = never = jumped = 0
        alarms: list[int] = []
        for e in eps:
            interrupts = np.asarray(traces[trace_key(e, "interrupt")], dtype=bool)
            smoothed = np.asarray(traces[trace_key(e, "smoothed")], dtype=np.float64)
            steps = np.flatnonzero(interrupts)
            grip = traces.get(trace_key(e, "gripper_obj_dist"))
            goal = traces.get(trace_key(e, "obj_goal_dist"))
            if grip is not None and goal is not None:
                for t in steps:
                    critical[variant][0] += 1
                    critical[variant][1] += bool(grip[t] < CRITICAL)
                    critical[variant][2] += bool(goal[t] < CRITICAL)
            if not dist:
                end = _before_success(e, len(interrupts))
                alarms.append(int(np.sum(interrupts[:end])))
                negatives[variant].extend(x for x in smoothed[:end] if np.isfinite(x))
                score = np.asarray(traces[trace_key(e, "score")], dtype=np.float64)[:end]
                raw[variant][bool(e["success"])].extend(x for x in score if np.isfinite(x))
                continue
            jump = e.get("disturbed_at")
            if jump is None:
                continue
            jumped += 1
            later = steps[steps >= jump]
            if later.size:
                delay = int(later[0] - jump)
                delays.append(delay)
                within_fast += delay <= FAST
                within += delay <= DETECTION_STEPS
            else:
                never += 1
            positives[variant].extend(x for x in smoothed[jump:jump + DETECTION_STEPS + 1] if np.isfinite(x))
            before[variant].extend(x for x in smoothed[max(0, jump - DETECTION_STEPS):jump] if np.isfinite(x))
        row: dict[str, Any] = {"disturbance": dist or None, "variant": variant, "episodes": len(eps)}
        if dist:
            row |= {"disturbed": jumped, "within_fast": within_fast, "within": within, "never": never,
                    "median_delay": float(np.median(delays)) if delays else None}
        else:
            row |= {"false_alarms": float(np.mean(alarms)) if alarms else None,
                    "episodes_with_alarm": int(sum(a > 0 for a in alarms))}
        rows.append(row)
    def median(xs: list[float]) -> float | None:
        return float(np.median(xs)) if xs else None

    roc = {v: {"auroc": auroc(positives[v], negatives[v]), "positives": len(positives[v]),
               "negatives": len(negatives[v]), "local_auroc": auroc(positives[v], before[v]),
               "median_before": median(before[v]), "median_after": median(positives[v]),
               "median_undisturbed": median(negatives[v])} for v in variants}
    shares = {v: {"interrupts": c[0], "near_object": c[1] / c[0] if c[0] else None,
                  "near_goal": c[2] / c[0] if c[0] else None} for v, c in critical.items()}
    for v in variants:
        samples[v] = {"positives": positives[v], "negatives": negatives[v], "raw_success": raw[v][True],
                      "raw_failure": raw[v][False]}
    return {"rows": rows, "roc": roc, "critical": shares, "samples": samples}


def detection_table(summary: Mapping[str, Any]) -> str:
    """The rows of :func:`detection_summary` as markdown: disturbed cells, then false alarms."""
    lines = [f"| disturbance | variant | disturbed episodes | detected <= {FAST} steps | detected <= "
             f"{DETECTION_STEPS} steps | median delay | never |", "|" + "---|" * 7]
    for r in summary["rows"]:
        if r["disturbance"]:
            n = max(r["disturbed"], 1)
            delay = "-" if r["median_delay"] is None else f"{r['median_delay']:.0f}"
            lines.append(f"| {r['disturbance']} | {r['variant']} | {r['disturbed']} | {r['within_fast']} "
                         f"({100 * r['within_fast'] / n:.0f} %) | {r['within']} ({100 * r['within'] / n:.0f} %) | "
                         f"{delay} | {r['never']} |")
    lines += ["", "| variant | undisturbed episodes | false alarms per episode (before success) | episodes with one |",
              "|---|---|---|---|"]
    for r in summary["rows"]:
        if not r["disturbance"]:
            fa = "-" if r["false_alarms"] is None else f"{r['false_alarms']:.2f}"
            lines.append(f"| {r['variant']} | {r['episodes']} | {fa} | {r['episodes_with_alarm']} |")
    lines += ["", f"| variant | AUROC of e_t (<= {DETECTION_STEPS} steps after a jump vs undisturbed steps) | "
              "positive steps | negative steps | median e_t: undisturbed / before the jump / after it | "
              "AUROC after vs before | interrupts | near the object | near the goal |",
              "|---|---|---|---|---|---|---|---|---|"]

    def fmt(x: float | None, spec: str) -> str:
        return "-" if x is None else format(x, spec)

    for v, roc in summary["roc"].items():
        crit = summary["critical"][v]
        near_obj = "-" if crit["near_object"] is None else f"{100 * crit['near_object']:.0f} %"
        near_goal = "-" if crit["near_goal"] is None else f"{100 * crit['near_goal']:.0f} %"
        lines.append(f"| {v} | {fmt(roc['auroc'], '.3f')} | {roc['positives']} | {roc['negatives']} | "
                     f"{fmt(roc['median_undisturbed'], '.3f')} / {fmt(roc['median_before'], '.3f')} / "
                     f"{fmt(roc['median_after'], '.3f')} | {fmt(roc['local_auroc'], '.3f')} | {crit['interrupts']} | "
                     f"{near_obj} | {near_goal} |")
    return "\n".join(lines)
