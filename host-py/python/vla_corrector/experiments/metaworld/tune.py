"""The ``tune`` stage: a detector preset for this setting, from episodes on the tuning seeds.

A preset's threshold floor is a score level: ``reference_eval``'s 0.25 fits the scores of the authors'
setting, not necessarily those of another policy and corrector. This stage measures the scores here and
sets the floor from them; every other option stays the base preset's.

1. ``truncation`` episodes at :attr:`TuneParams.horizon` on :data:`~.collect.TUNE_SEEDS` (never the
   evaluation seeds), ``episodes`` per task, with the base preset; their per-step scores ``E_t`` and
   smoothed scores ``e_t`` are kept (``tune_data.npz``).
2. The floor is the lowest quantile ``q`` of those ``e_t`` (``q`` = 0.50, 0.51, ..., 0.99, over every
   defined step) at which the recorded score streams, replayed offline through the detector with
   ``floor = quantile(e_t, q)``, give at most :attr:`TuneParams.budget` Interrupts per episode on
   average: an alarm budget. A detector that fires a dozen times an episode turns every chunk into a
   short one and gives up what long chunks save; one that never fires is open loop.
3. ``preset.json``: the base preset's options with that floor (``DetectorConfig`` keywords, the file
   ``--preset`` takes). The summary has the interrupts per episode of the base and the tuned detector
   on the recorded streams, for successful and failed episodes, and the quantile chosen.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from vla_corrector.experiments.metaworld.collect import TUNE_SEEDS
from vla_corrector.experiments.metaworld.evaluate import (
    EvalCell,
    config_from_dict,
    detector_config,
    raise_on_failures,
    run_cells,
)
from vla_corrector.experiments.metaworld.stages import StageResult, run_stage

__all__ = ["OPTIONS", "TuneParams", "config_to_dict", "replay_interrupts", "choose_floor", "run_tune"]

#: The ``DetectorConfig`` keywords, in SPEC section 3's order.
OPTIONS: Final = ("window", "lambda_on", "lambda_off", "mad_scale", "mad_min", "floor", "min_scores",
                  "warmup_threshold", "ewma_alpha", "window_includes_current", "clip_history_in_alert",
                  "counter_rule", "trigger_margin", "patience", "jump_trigger", "reset_steps", "cooldown",
                  "hard_retrigger")


@dataclass(frozen=True)
class TuneParams:
    """``tune``: ``episodes`` per task at ``horizon`` on the tuning seeds, the floor from the alarm
    ``budget`` (Interrupts per episode), the other options from ``base`` (a preset name or JSON file)."""

    horizon: int = 50
    episodes: int = 3
    budget: float = 2.0
    base: str = "reference_eval"

    def __post_init__(self) -> None:
        if not self.budget >= 0.0:
            raise ValueError(f"budget: expected a number >= 0, got {self.budget}")
        if self.episodes < 1 or self.horizon < 1:
            raise ValueError("episodes and horizon must be >= 1")


def config_to_dict(config: Any) -> dict[str, Any]:
    """A ``DetectorConfig`` as the JSON-able keywords that rebuild it."""
    out = {name: getattr(config, name) for name in OPTIONS}
    if out["hard_retrigger"] is not None:
        out["hard_retrigger"] = list(out["hard_retrigger"])
    return out


def replay_interrupts(config: Any, streams: list[npt.NDArray[np.float64]]) -> list[int]:
    """Interrupts per score stream (``NaN``: undefined step) through a fresh detector of ``config``."""
    import vla_corrector as vc

    counts = []
    for scores in streams:
        detector = vc.Detector(config)
        counts.append(sum(detector.step(None if np.isnan(s) else float(s)).interrupt for s in scores))
    return counts


def choose_floor(base: Any, streams: list[npt.NDArray[np.float64]], smoothed: npt.NDArray[np.float64],
                 budget: float) -> tuple[float, Any, list[int]]:
    """``(q, config, interrupts)``: the lowest ``q`` in 0.50, 0.51, ..., 0.99 whose
    ``floor = quantile(smoothed, q)`` keeps the mean Interrupts per stream within ``budget`` (else 0.99),
    ``base`` with that floor, and its Interrupts per stream."""
    options = config_to_dict(base)

    def attempt(q: float) -> tuple[float, Any, list[int]]:
        config = config_from_dict(options | {"floor": float(np.quantile(smoothed, q))})
        return q, config, replay_interrupts(config, streams)

    tried = (attempt(float(q)) for q in np.round(np.arange(0.50, 1.0, 0.01), 2))
    return next((t for t in tried if np.mean(t[2]) <= budget), None) or attempt(0.99)


def run_tune(workdir: str | Path, cfg: Any, params: TuneParams, *, workers: int = 2, progress: bool = True,
             force: bool = False) -> StageResult:
    """The cached ``tune`` stage (after ``train-corrector``): ``preset.json``, ``tune_data.npz``."""
    from vla_corrector.experiments.metaworld.pipeline import run_train_corrector, run_train_policy

    workdir = Path(workdir)
    policy = run_train_policy(workdir, cfg, progress=progress)
    corrector = run_train_corrector(workdir, cfg, progress=progress)

    def work(out: Path) -> dict[str, Any]:
        seeds = tuple(TUNE_SEEDS.seeds(params.episodes, 0))
        cells = [EvalCell(task=task, horizon=params.horizon, variant="truncation", seeds=seeds,
                          policy_dir=str(policy.path), corrector_dir=str(corrector.path), preset=params.base,
                          image_size=cfg.collect.image_size, episode_length=cfg.eval.episode_length)
                 for task in cfg.collect.tasks]
        began = time.perf_counter()
        results = run_cells(cells, workers=workers, progress=progress)
        raise_on_failures(results, "tune")
        episodes = [(e, t) for r in results for e, t in zip(r.episodes, r.traces, strict=True)]
        smoothed = np.concatenate([t["smoothed"] for _, t in episodes]).astype(np.float64)
        smoothed = smoothed[np.isfinite(smoothed)]
        if smoothed.size == 0:
            raise RuntimeError("tune: no defined score in any tuning episode")
        base = detector_config(params.base)
        streams = [np.asarray(t["score"], dtype=np.float64) for _, t in episodes]
        quantile, tuned_config, tuned_counts = choose_floor(base, streams, smoothed, params.budget)
        (out / "preset.json").write_text(json.dumps(config_to_dict(tuned_config), indent=1) + "\n")
        success = np.array([bool(e["success"]) for e, _ in episodes])
        np.savez_compressed(out / "tune_data.npz", score=np.stack(streams),
                            smoothed=np.stack([np.asarray(t["smoothed"], np.float64) for _, t in episodes]),
                            interrupt=np.stack([np.asarray(t["interrupt"], bool) for _, t in episodes]),
                            success=success, task=np.array([e["task"] for e, _ in episodes]),
                            seed=np.array([e["seed"] for e, _ in episodes]))
        replayed = {name: np.asarray(counts, dtype=np.float64)
                    for name, counts in (("base", replay_interrupts(base, streams)), ("tuned", tuned_counts))}

        def mean(x: npt.NDArray[np.float64]) -> float | None:
            return float(x.mean()) if x.size else None

        return {"floor": tuned_config.floor, "base_floor": base.floor, "quantile": quantile, "budget": params.budget,
                "episodes": len(episodes), "successes": int(success.sum()), "steps": int(smoothed.size),
                "smoothed_quantiles": {str(q): float(np.quantile(smoothed, q)) for q in (0.5, 0.9, 0.95, 0.99)},
                "interrupts_per_episode": {name: {"successful": mean(x[success]), "failed": mean(x[~success])}
                                           for name, x in replayed.items()},
                "seconds": time.perf_counter() - began}

    return run_stage(workdir, "tune", asdict(params), work,
                     upstream={"train-policy": policy, "train-corrector": corrector}, force=force)
