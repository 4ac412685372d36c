"""How fast can any detector of the family be? The in-sample frontier of a finished ``tune`` stage.

``tune`` picks its preset from a grid of floors, windows, multipliers and patiences around the base
preset; smoothing (``ewma_alpha``) and the jump rule stay the base's. Before blaming (or tuning) the
detector for slow detection, this measures what the whole family can do on the same observe-only
streams (``tune_data.npz``): a grid with the reaction options ``tune`` keeps at the base's
(:class:`FrontierGrid`: lighter or no smoothing, a counter of 1 or 2, the jump rule off or at two
sizes) over coarser levels and motion floors, replayed exactly as ``tune`` replays its candidates
(:func:`~.tune.assess`: up to each stream's first Interrupt), and per alarm budget the most
disturbances detected within ``within`` steps of their jump by it or by the tuned presets (which
join the pool: ``tune``'s grid has levels this one leaves out).

The numbers are **in sample**: the best candidate is chosen on the streams it is scored on, so they
are an optimistic bound of what the family detects on these episodes, not a calibration. Where even
this bound is far from a target, no choice of the detector's options reaches it; the score itself
(what the latents and the corrector give) has to change.

``vlac metaworld frontier --tune DIR`` prints the table; with ``--out DIR`` it also writes
``frontier.json`` and ``frontier.md`` there (the tune stage's own folder is left as it is).
"""

from __future__ import annotations

import itertools
import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

from vla_corrector.experiments.metaworld.tune import Candidate, Stream, assess, load_streams, motion_floors, score_floors

__all__ = ["FrontierGrid", "SMOKE", "BUDGETS", "load_streams", "grid", "frontier", "frontier_table", "run_frontier"]

#: Alarm budgets (first Interrupts per 300 undisturbed steps at risk, ``tune``'s rate): the detection
#: issue's bar (0.5), and ``tune``'s default budget (2.0).
BUDGETS: Final = (0.5, 1.0, 2.0)


@dataclass(frozen=True)
class FrontierGrid:
    """The options replayed, each crossed with every other (the rest are the tuned preset's, the hard
    rule off: it acts only after an Interrupt, which the replay stops at). Floors and motion floors are
    quantiles of the undisturbed smoothed scores and of the undisturbed norms ``max(|u|, |v|)``."""

    floor_quantiles: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 0.9, 0.95)
    windows: tuple[int, ...] = (15, 30)
    lambdas_on: tuple[float, ...] = (3.0, 5.0, 8.0)
    patiences: tuple[int, ...] = (1, 2, 3, 5)
    ewma_alphas: tuple[float, ...] = (0.35, 0.6, 1.0)
    jump_triggers: tuple[float | None, ...] = (None, 0.06, 0.15)
    motion_quantiles: tuple[float, ...] = (0.1, 0.2)

    def __post_init__(self) -> None:
        if not all((self.floor_quantiles, self.windows, self.lambdas_on, self.patiences, self.ewma_alphas,
                    self.jump_triggers)):
            raise ValueError("frontier grid: every option needs at least one value")
        if any(not 0.0 <= q <= 1.0 for q in self.floor_quantiles) or any(
                not 0.0 < q < 1.0 for q in self.motion_quantiles):
            raise ValueError("frontier grid: quantiles must lie in [0, 1] (motion floors: in (0, 1))")

    @property
    def size(self) -> int:
        """Candidates per set of streams."""
        return (len(self.floor_quantiles) * len(self.windows) * len(self.lambdas_on) * len(self.patiences)
                * len(self.ewma_alphas) * len(self.jump_triggers) * (1 + len(self.motion_quantiles)))


#: The CI smoke grid: one value per option but the reaction ones.
SMOKE = FrontierGrid(floor_quantiles=(0.5,), windows=(15,), lambdas_on=(3.0,), patiences=(1, 5), ewma_alphas=(1.0,),
                     jump_triggers=(None,), motion_quantiles=())


def grid(base: dict[str, Any], streams: Sequence[Stream], g: FrontierGrid) -> list[dict[str, Any]]:
    """The candidates' options: ``base`` with every combination of ``g`` (floors and motion floors
    resolved to numbers on ``streams``), ``lambda_off`` kept at most ``lambda_on``."""
    floors = score_floors(streams, g.floor_quantiles)
    if g.motion_quantiles and all(s.motion is None for s in streams):
        raise ValueError("frontier: motion floors need the streams' norms (a tune stage of version 4 or later)")
    motion: list[float | None] = [None, *(motion_floors(streams, g.motion_quantiles) if g.motion_quantiles else [])]
    return [base | {"motion_floor": m, "floor": f, "window": w, "lambda_on": lam,
                    "lambda_off": min(base["lambda_off"], lam), "patience": p, "ewma_alpha": a,
                    "jump_trigger": j, "hard_retrigger": None}
            for m, f, w, lam, p, a, j in itertools.product(motion, floors, g.windows, g.lambdas_on, g.patiences,
                                                            g.ewma_alphas, g.jump_triggers)]


def frontier(candidates: Sequence[Candidate], budgets: Sequence[float]) -> list[Candidate | None]:
    """Per budget, the candidate with the most detections among those whose rate is within it (then the
    lowest rate, then the first in grid order); ``None`` where none is."""
    best: list[Candidate | None] = []
    for budget in budgets:
        pool = [c for c in candidates if c.rate <= budget]
        best.append(max(pool, key=lambda c: (c.detected, -c.rate)) if pool else None)
    return best


_SHOWN: Final = ("ewma_alpha", "patience", "jump_trigger", "window", "lambda_on", "floor", "motion_floor")


def _options(o: dict[str, Any]) -> str:
    def fmt(v: Any) -> str:
        return "-" if v is None else f"{v:.3g}" if isinstance(v, float) else str(v)

    return ", ".join(f"{k} {fmt(o[k])}" for k in _SHOWN)


def _detected(c: dict[str, Any]) -> str:
    share = f" ({100 * c['detected'] / c['disturbed']:.0f} %)" if c["disturbed"] else ""
    return f"{c['detected']} / {c['disturbed']}{share}"


def frontier_table(result: dict[str, Any]) -> str:
    """The markdown of :func:`run_frontier`'s result."""
    w = result["within"]
    lines = [f"| alarm budget (per 300 steps) | best of the family: detected within {w} steps | its rate | its options |",
             "|---|---|---|---|"]
    for row in result["frontier"]:
        if row["best"] is None:
            lines.append(f"| {row['budget']:g} | none within the budget | - | - |")
            continue
        b = row["best"]
        lines.append(f"| {row['budget']:g} | {_detected(b)} | {b['rate']:.2f} | {_options(b['options'])} |")
    for name, c in result["presets"].items():
        lines.append(f"| the tuned `{name}` | {_detected(c)} | {c['rate']:.2f} | {_options(c['options'])} |")
    return (f"{result['candidates']} candidates replayed on {result['streams']} observe-only streams of "
            f"`{result['tune']}` ({result['disturbed']} disturbed) in {result['seconds']:.0f} s; in sample (an "
            "optimistic bound, not a calibration).\n\n" + "\n".join(lines) + "\n")


def run_frontier(tune_dir: Path, *, within: int = 10, budgets: Sequence[float] = BUDGETS,
                 g: FrontierGrid | None = None, progress: bool = True) -> dict[str, Any]:
    """The frontier of the family around ``tune_dir``'s ``preset.json`` and of the tuned presets
    (``preset.json``, and ``preset_motion.json`` where there is one) on its streams, and the presets
    replayed with the same ``within``. JSON-able; ``tune_dir`` is only read."""
    from tqdm.auto import tqdm  # type: ignore[import-untyped]

    from vla_corrector.experiments.metaworld.demo import MOTION_PRESET

    if not 1 <= within <= 300:
        raise ValueError(f"within: expected 1 to 300 steps, got {within}")
    if not budgets or any(not b >= 0.0 for b in budgets):
        raise ValueError(f"budgets: expected numbers >= 0, got {list(budgets)}")
    g = g or FrontierGrid()
    streams = load_streams(tune_dir)
    presets = {name: json.loads((tune_dir / name).read_text()) for name in ("preset.json", MOTION_PRESET)
               if (tune_dir / name).is_file()}
    if "preset.json" not in presets:
        raise FileNotFoundError(f"{tune_dir / 'preset.json'}: not a finished tune stage")
    began = time.perf_counter()
    options = grid(presets["preset.json"], streams, g)
    candidates = [assess(o, streams, within) for o in tqdm(options, desc="frontier", disable=not progress)]
    tuned = {name: assess(o, streams, within) for name, o in presets.items()}
    # The tuned presets join the pool: tune's grid has levels this one leaves out, so the bound is the
    # better of the two families.
    best = frontier([*candidates, *tuned.values()], budgets)
    result = {"tune": str(tune_dir), "within": within, "grid": asdict(g), "candidates": len(candidates),
              "streams": len(streams), "disturbed": sum(s.jump is not None for s in streams),
              "frontier": [{"budget": b, "best": None if c is None else c.to_dict()}
                           for b, c in zip(budgets, best, strict=True)],
              "presets": {name: c.to_dict() for name, c in tuned.items()},
              "seconds": time.perf_counter() - began}
    return result
