"""The ``tune`` stage: a detector preset for this setting, calibrated on tuning-seed episodes.

A preset's options are score levels and reaction times: ``reference_eval``'s floor of 0.25 fits the
scores of the authors' setting, not necessarily those of another policy and corrector, and a floor alone
cannot tell a score that creeps up while the arm stalls from one that jumps at a disturbance. This stage
records what the detector has to tell apart here, then picks the options that tell it apart best:

1. **Observe-only episodes** on :data:`~.collect.TUNE_SEEDS` (never the evaluation seeds): the
   ``truncation`` variant at :attr:`TuneParams.horizon` with the base preset's floor raised to
   :data:`OBSERVE_FLOOR`, above every smoothed score, so that the detector never fires and every chunk
   runs to its end. ``episodes`` per task undisturbed, and ``disturbed_episodes`` per task and
   disturbance of the eval stage's suite (its ``disturbances`` on its ``disturbance_tasks`` in the task
   set), on seeds of their own. Their
   per-step scores ``E_t`` and smoothed scores ``e_t`` are kept (``tune_data.npz``).
2. **Every candidate** of a grid, the floor at the quantiles :data:`FLOOR_QUANTILES` of the undisturbed
   ``e_t`` times the :data:`WINDOWS`, :data:`LAMBDAS_ON` and :data:`PATIENCES` (every other option the
   base preset's), is replayed offline on those streams up to its first Interrupt. Up to there the replay
   is exact: the episode would have run the same; an Interrupt replans, so nothing after it is known.
   Per candidate (:class:`Candidate`):

   - its **alarm rate**: first Interrupts on undisturbed steps (the undisturbed episodes, and the disturbed
     ones before their jump) per 300 such steps at risk (a stream is at risk until its first Interrupt);
   - its **detections**: disturbed episodes with no Interrupt before the jump and one within
     :data:`~.disturb.DETECTION_STEPS` steps after it.
   Every candidate has the hard rule (``hard_retrigger``) off where it could only act on stale
   evidence (:func:`without_stale_retrigger`): the replay cannot see what it does, which comes after
   the first Interrupt, and in the eval episodes it fired bursts of Interrupts 3 steps apart.
3. **The choice**: the most detections among the candidates whose alarm rate is within
   :attr:`TuneParams.budget`, then the lowest rate, then the earlier candidate in grid order. Where no
   episode was disturbed (no task of the set has a disturbance, or no episode reached its phase), only
   the floor is tuned: the lowest floor quantile within the budget, the other options the base's.
   A detector that fires every few dozen steps turns every chunk into a short one and gives up what long
   chunks save; one that never fires is open loop: the budget is the price of the detections.
4. ``preset.json`` (``DetectorConfig`` keywords, the file ``--preset`` takes), ``candidates.json``
   (every candidate's options, rate and detections), ``tune.png`` (the trade-off, the choice marked) and
   ``tune_data.npz``. The summary has the chosen options, their rate and detections, and the base
   preset's on the same streams.
"""

from __future__ import annotations

import itertools
import json
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from vla_corrector.experiments.metaworld.collect import TUNE_SEEDS
from vla_corrector.experiments.metaworld.disturb import DETECTION_STEPS, TASKS_OF
from vla_corrector.experiments.metaworld.evaluate import (
    EvalCell,
    config_from_dict,
    detector_config,
    raise_on_failures,
    run_cells,
)
from vla_corrector.experiments.metaworld.stages import StageResult, run_stage

__all__ = ["OPTIONS", "OBSERVE_FLOOR", "FLOOR_QUANTILES", "WINDOWS", "LAMBDAS_ON", "PATIENCES", "TuneParams",
           "Stream", "Candidate", "config_to_dict", "first_interrupt", "replay_interrupts", "assess",
           "without_stale_retrigger", "score_floors", "motion_floors", "choose", "run_tune", "load_streams"]

#: The ``DetectorConfig`` keywords, in the order of docs/design.md, section 3.
OPTIONS: Final = ("window", "lambda_on", "lambda_off", "mad_scale", "mad_min", "floor", "min_scores",
                  "warmup_threshold", "ewma_alpha", "window_includes_current", "clip_history_in_alert",
                  "counter_rule", "trigger_margin", "patience", "jump_trigger", "reset_steps", "cooldown",
                  "hard_retrigger", "motion_floor")

#: The observe-only floor: ``E_t = 1 - cos`` lies in ``[0, 2]``, so ``e_t`` (a running mean of them)
#: never exceeds ``T_on >= 2``, and neither the counter, the jump rule nor the hard rule can fire.
OBSERVE_FLOOR: Final = 2.0

#: The grid: floors as quantiles of the undisturbed smoothed scores (0: the lowest, as good as no
#: floor, the paper preset's choice), and the reaction options.
FLOOR_QUANTILES: Final = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95)
WINDOWS: Final = (15, 30, 60)
LAMBDAS_ON: Final = (3.0, 5.0, 8.0, 12.0)
PATIENCES: Final = (3, 5, 10)

#: The alarm rate's unit: Interrupts per this many undisturbed steps (one episode of MetaWorld's 300).
RATE_STEPS: Final = 300


@dataclass(frozen=True)
class TuneParams:
    """``tune``: observe-only episodes at ``horizon`` on the tuning seeds (``episodes`` per task
    undisturbed, ``disturbed_episodes`` per task and disturbance), the options of ``base`` (a preset
    name or JSON file) calibrated within the alarm ``budget`` (Interrupts per 300 undisturbed steps)."""

    horizon: int = 50
    episodes: int = 3
    disturbed_episodes: int = 5
    budget: float = 2.0
    base: str = "reference_eval"
    #: Motion floors to try, as quantiles of ``max(|u|, |v|)`` (the larger of the two norms the score
    #: divides by) over the undisturbed steps; empty: no motion floor and no ``preset_motion.json``.
    motion_quantiles: tuple[float, ...] = ()
    #: Steps after a jump within which an Interrupt counts as detecting it (the calibration's target).
    within: int = DETECTION_STEPS

    def __post_init__(self) -> None:
        if not 1 <= self.within <= 300:
            raise ValueError(f"within: expected 1 to 300 steps, got {self.within}")
        if not self.budget >= 0.0:
            raise ValueError(f"budget: expected a number >= 0, got {self.budget}")
        if any(not 0.0 < q < 1.0 for q in self.motion_quantiles):
            raise ValueError(f"motion_quantiles: expected quantiles in (0, 1), got {self.motion_quantiles}")
        if self.episodes < 1 or self.horizon < 1 or self.disturbed_episodes < 0:
            raise ValueError("episodes and horizon must be >= 1, disturbed_episodes >= 0")


@dataclass(frozen=True)
class Stream:
    """One observe-only episode: its raw and smoothed scores (``NaN``: undefined step), the step of
    its disturbance's jump (``None``: undisturbed, or its phase never came) and, per step, the larger
    of the score's two norms ``max(|Z_t - Z_{t-k}|, |dZ_hat|)`` (``NaN`` where none was computed;
    ``None``: not recorded), which a motion floor compares."""

    scores: npt.NDArray[np.float64]
    smoothed: npt.NDArray[np.float64]
    jump: int | None
    motion: npt.NDArray[np.float64] | None = None

    def scores_with(self, motion_floor: float | None) -> npt.NDArray[np.float64]:
        """The raw scores as a monitor with ``motion_floor`` gives them: undefined (``NaN``) where both
        norms are below it (``max < floor``)."""
        if motion_floor is None:
            return self.scores
        if self.motion is None:
            raise ValueError("a motion floor needs the streams' norms (record them with the executor's trace)")
        return np.where(self.motion < motion_floor, np.nan, self.scores)

    @property
    def quiet(self) -> int:
        """Its undisturbed steps: all, or those before the jump."""
        return len(self.scores) if self.jump is None else self.jump


@dataclass(frozen=True)
class Candidate:
    """A detector configuration replayed on the streams: its options (``DetectorConfig`` keywords),
    alarm rate (first Interrupts per :data:`RATE_STEPS` undisturbed steps at risk) and detections
    (of ``disturbed`` streams with a jump)."""

    options: dict[str, Any]
    rate: float
    alarms: int
    steps_at_risk: int
    detected: int
    disturbed: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-able."""
        return asdict(self)


def config_to_dict(config: Any) -> dict[str, Any]:
    """A ``DetectorConfig`` as the JSON-able keywords that rebuild it."""
    out = {name: getattr(config, name) for name in OPTIONS}
    if out["hard_retrigger"] is not None:
        out["hard_retrigger"] = list(out["hard_retrigger"])
    return out


def _interrupt_steps(config: Any, scores: npt.NDArray[np.float64]) -> Iterator[int]:
    """The steps at which a fresh detector of ``config`` gives an Interrupt on ``scores`` (``NaN``:
    undefined step), lazily: a caller that needs the first stops the replay there."""
    import vla_corrector as vc

    detector = vc.Detector(config)
    return (t for t, s in enumerate(scores) if detector.step(None if np.isnan(s) else float(s)).interrupt)


def first_interrupt(config: Any, scores: npt.NDArray[np.float64]) -> int | None:
    """The step of the first Interrupt of a fresh detector of ``config`` on ``scores`` (``NaN``:
    undefined step), or ``None``."""
    return next(_interrupt_steps(config, scores), None)


def replay_interrupts(config: Any, streams: Sequence[npt.NDArray[np.float64]]) -> list[int]:
    """Interrupts per score stream (``NaN``: undefined step) through a fresh detector of ``config``."""
    return [sum(1 for _ in _interrupt_steps(config, scores)) for scores in streams]


def assess(options: dict[str, Any], streams: Sequence[Stream], within: int = DETECTION_STEPS) -> Candidate:
    """``options`` replayed on ``streams`` up to each stream's first Interrupt (see the module doc); a
    disturbance counts as detected by an Interrupt at most ``within`` steps after its jump."""
    config = config_from_dict(options)
    alarms = at_risk = detected = disturbed = 0
    for stream in streams:
        first = first_interrupt(config, stream.scores_with(options.get("motion_floor")))
        if first is not None and first < stream.quiet:
            alarms += 1
            at_risk += first + 1
        else:
            at_risk += stream.quiet
        if stream.jump is not None:
            disturbed += 1
            detected += first is not None and stream.jump <= first <= stream.jump + within
    rate = alarms / at_risk * RATE_STEPS if at_risk else 0.0
    return Candidate(options, rate, alarms, at_risk, detected, disturbed)


def without_stale_retrigger(options: dict[str, Any], k: int) -> dict[str, Any]:
    """``options`` with the hard rule off (``hard_retrigger`` None) when ``cooldown <= k``.

    The hard rule fires only in the cooldown after an Interrupt, and the score at step ``t`` measures the
    transition from ``t - k`` to ``t`` (docs/design.md, section 2: ``dZ_hat`` from ``(Z_{t-k}, a_{t-k})``). With
    ``cooldown <= k``, every step it could fire on measures actions of the chunk that the Interrupt
    already cut: it fires on evidence that has been acted on, and since each Interrupt restarts the
    cooldown, it goes on firing every ``steps`` steps while that evidence lasts. Otherwise ``options``
    unchanged."""
    if options["hard_retrigger"] is not None and options["cooldown"] <= k:
        return options | {"hard_retrigger": None}
    return options


def _grid(base: dict[str, Any], floors: Sequence[float], *, floor_only: bool,
          motion_floors: Sequence[float | None] = (None,)) -> list[dict[str, Any]]:
    """The candidates' options, motion floors first (``None``: none), then floors (ascending), each
    ``lambda_off`` kept at most ``lambda_on``."""
    if floor_only:
        return [base | {"motion_floor": m, "floor": f} for m in motion_floors for f in floors]
    return [base | {"motion_floor": m, "floor": floor, "window": window, "lambda_on": lambda_on,
                    "lambda_off": min(base["lambda_off"], lambda_on), "patience": patience}
            for m, floor, window, lambda_on, patience in itertools.product(motion_floors, floors, WINDOWS,
                                                                           LAMBDAS_ON, PATIENCES)]


def _pick(candidates: Sequence[Candidate], budget: float, floor_only: bool) -> Candidate:
    """Step 3 of the module doc among ``candidates``."""
    within = [c for c in candidates if c.rate <= budget]
    if floor_only:
        return within[0] if within else candidates[-1]  # the lowest floor within the budget
    pool = within or [min(candidates, key=lambda c: c.rate)]
    return max(pool, key=lambda c: (c.detected, -c.rate))  # max keeps the first of equals


def score_floors(streams: Sequence[Stream], quantiles: Sequence[float]) -> list[float]:
    """The floor candidates: ``quantiles`` of the smoothed scores over the undisturbed steps."""
    smoothed = np.concatenate([s.smoothed[: s.quiet] for s in streams] or [np.zeros(0)])
    smoothed = smoothed[np.isfinite(smoothed)]
    if smoothed.size == 0:
        raise RuntimeError("tune: no defined score on any undisturbed step")
    return [float(np.quantile(smoothed, q)) for q in quantiles]


def motion_floors(streams: Sequence[Stream], quantiles: Sequence[float]) -> list[float]:
    """The motion-floor candidates: ``quantiles`` of ``max(|u|, |v|)`` over the undisturbed steps."""
    values = np.concatenate([s.motion[: s.quiet] for s in streams if s.motion is not None] or [np.zeros(0)])
    values = values[np.isfinite(values)]
    if values.size == 0:
        raise RuntimeError("tune: no recorded norm on any undisturbed step (motion floors need them)")
    return [float(np.quantile(values, q)) for q in quantiles]


def choose(base: Any, streams: Sequence[Stream], budget: float, *, k: int, progress: bool = False,
           motion_quantiles: Sequence[float] = (), within: int = DETECTION_STEPS
           ) -> tuple[Candidate, list[Candidate], str, Candidate | None]:
    """``(chosen, candidates, calibration, chosen_motion)``: every candidate of the grid around ``base``
    (the hard rule off where :func:`without_stale_retrigger` says, for a corrector of lag ``k``; with
    ``motion_quantiles``, each also with the motion floors of :func:`motion_floors`) on ``streams`` and
    the choice of step 3 of the module doc, among the candidates without a motion floor (``chosen``)
    and among those with one (``chosen_motion``, ``None`` without ``motion_quantiles``);
    ``calibration`` is ``"disturbances"`` or, with no disturbed stream, ``"floor within the alarm budget"``;
    a disturbance counts as detected within ``within`` steps of its jump."""
    from tqdm.auto import tqdm  # type: ignore[import-untyped]

    floors = score_floors(streams, FLOOR_QUANTILES)
    floor_only = not any(s.jump is not None for s in streams)
    motion: list[float | None] = [None, *motion_floors(streams, motion_quantiles)] if motion_quantiles else [None]
    grid = _grid(without_stale_retrigger(config_to_dict(base), k), floors, floor_only=floor_only, motion_floors=motion)
    candidates = [assess(o, streams, within) for o in tqdm(grid, desc="tune candidates", disable=not progress)]
    plain = [c for c in candidates if c.options["motion_floor"] is None]
    moving = [c for c in candidates if c.options["motion_floor"] is not None]
    calibration = "floor within the alarm budget" if floor_only else "disturbances"
    return (_pick(plain, budget, floor_only), candidates, calibration,
            _pick(moving, budget, floor_only) if moving else None)


def _plot(candidates: Sequence[Candidate], chosen: Candidate, base: Candidate, budget: float, path: Path,
          within: int = DETECTION_STEPS) -> None:
    """Detections against alarm rate, one dot per candidate; the choice, the base and the budget marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    share = (lambda c: 100.0 * c.detected / c.disturbed) if chosen.disturbed else (lambda c: 0.0)
    ax.scatter([c.rate for c in candidates], [share(c) for c in candidates], s=12, color="0.6", label="candidates")
    ax.scatter([base.rate], [share(base)], marker="s", s=50, color="tab:blue", label="base preset")
    ax.scatter([chosen.rate], [share(chosen)], marker="*", s=160, color="tab:red", label="chosen")
    ax.axvline(budget, color="tab:red", linestyle="--", linewidth=1, label="alarm budget")
    ax.set_xlabel(f"Interrupts per {RATE_STEPS} undisturbed steps")
    ax.set_ylabel(f"disturbances detected within {within} steps (%)")
    ax.set_title("Detector calibration on the tuning seeds")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def tune_seeds(params: TuneParams) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The seeds of the undisturbed and of the disturbed tuning episodes: consecutive blocks of
    :data:`~.collect.TUNE_SEEDS`, disjoint from each other and from every other stage's."""
    return (tuple(TUNE_SEEDS.seeds(params.episodes, 0)),
            tuple(TUNE_SEEDS.seeds(params.disturbed_episodes, params.episodes)))


def run_tune(workdir: str | Path, cfg: Any, params: TuneParams, *, workers: int = 2, progress: bool = True,
             force: bool = False) -> StageResult:
    """The cached ``tune`` stage (after ``train-corrector``): ``preset.json``, ``candidates.json``,
    ``tune.png``, ``tune_data.npz``."""
    from vla_corrector.experiments.metaworld.pipeline import run_train_corrector, run_train_policy

    workdir = Path(workdir)
    policy = run_train_policy(workdir, cfg, progress=progress)
    corrector = run_train_corrector(workdir, cfg, progress=progress)

    def work(out: Path) -> dict[str, Any]:
        base = detector_config(params.base)
        base_options = config_to_dict(base)
        observe = out / "observe.json"
        observe.write_text(json.dumps(base_options | {"floor": OBSERVE_FLOOR}, indent=1) + "\n")
        plain, shaken = tune_seeds(params)
        runs = [(task, None, plain) for task in cfg.collect.tasks]
        if shaken:
            runs += [(task, kind, shaken) for kind in cfg.eval.disturbances for task in cfg.collect.tasks
                     if task in cfg.eval.disturbance_tasks and task in TASKS_OF[kind]]
        cells = [EvalCell(task=task, horizon=params.horizon, variant="truncation", seeds=seeds,
                          policy_dir=str(policy.path), corrector_dir=str(corrector.path), preset=str(observe),
                          disturbance=kind, **cfg.cell_env())
                 for task, kind, seeds in runs]
        began = time.perf_counter()
        results = run_cells(cells, workers=workers, progress=progress)
        raise_on_failures(results, "tune")
        episodes = [(e, t) for r in results for e, t in zip(r.episodes, r.traces, strict=True)]
        if any(np.any(t["interrupt"]) for _, t in episodes):
            raise RuntimeError("tune: an observe-only episode had an Interrupt")
        streams = [Stream(np.asarray(t["score"], np.float64), np.asarray(t["smoothed"], np.float64), e["disturbed_at"],
                          np.fmax(np.asarray(t["motion_norm"], np.float64), np.asarray(t["prediction_norm"], np.float64)))
                   for e, t in episodes]
        chosen, candidates, calibration, chosen_motion = choose(base, streams, params.budget, k=cfg.corrector.k,
                                                                progress=progress, motion_quantiles=params.motion_quantiles,
                                                                within=params.within)
        base_result = assess(base_options, streams, params.within)
        tuned = config_from_dict(chosen.options)
        (out / "preset.json").write_text(json.dumps(config_to_dict(tuned), indent=1) + "\n")
        if chosen_motion is not None:
            from vla_corrector.experiments.metaworld.demo import MOTION_PRESET

            moving = config_to_dict(config_from_dict(chosen_motion.options))
            (out / MOTION_PRESET).write_text(json.dumps(moving, indent=1) + "\n")
        (out / "candidates.json").write_text(json.dumps([c.to_dict() for c in candidates], indent=1) + "\n")
        _plot(candidates, chosen, base_result, params.budget, out / "tune.png", params.within)
        success = np.array([bool(e["success"]) for e, _ in episodes])
        # Episodes end at their success, so the streams differ in length: stored NaN-padded, with ``steps``.
        np.savez_compressed(out / "tune_data.npz", score=_padded([s.scores for s in streams]),
                            smoothed=_padded([s.smoothed for s in streams]),
                            motion=_padded([s.motion for s in streams if s.motion is not None]),
                            steps=np.array([len(s.scores) for s in streams]),
                            jump=np.array([-1 if s.jump is None else s.jump for s in streams]),
                            disturbance=np.array([e["disturbance"] or "" for e, _ in episodes]),
                            success=success, task=np.array([e["task"] for e, _ in episodes]),
                            seed=np.array([e["seed"] for e, _ in episodes]))

        def outcome(c: Candidate) -> dict[str, Any]:
            return {"rate": c.rate, "alarms": c.alarms, "steps_at_risk": c.steps_at_risk, "detected": c.detected,
                    "disturbed": c.disturbed}

        changed = {k: v for k, v in chosen.options.items() if v != base_options[k]}
        motion = {} if chosen_motion is None else {
            "motion": outcome(chosen_motion) | {"options": {k: v for k, v in chosen_motion.options.items()
                                                            if v != base_options[k]}}}
        return motion | {"calibration": calibration, "options": changed, "floor": tuned.floor, "base_floor": base.floor,
                "budget": params.budget, "chosen": outcome(chosen), "base": outcome(base_result),
                "candidates": len(candidates), "within_budget": sum(c.rate <= params.budget for c in candidates),
                "episodes": len(episodes), "disturbed_episodes": sum(s.jump is not None for s in streams),
                "successes": int(success.sum()), "seconds": time.perf_counter() - began}

    # Version 2: the hard rule off where it could only act on stale evidence (without_stale_retrigger);
    # 3: episodes end at the success (no post-success stillness in the calibration); 4: the norms recorded.
    return run_stage(workdir, "tune", asdict(params), work,
                     upstream={"train-policy": policy, "train-corrector": corrector}, force=force, version="4")


def load_streams(tune_dir: Path) -> list[Stream]:
    """The observe-only streams a ``tune`` stage stored in ``tune_data.npz`` (its steps, jumps and norms)."""
    path = tune_dir / "tune_data.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not a finished tune stage (no tune_data.npz)")
    data = np.load(path)
    score, smoothed, steps, jump = data["score"], data["smoothed"], data["steps"], data["jump"]
    motion = data["motion"] if data["motion"].shape == score.shape else None
    if not len(steps) == len(score) == len(jump) or np.any(steps > score.shape[1]) or np.any(steps < 0):
        raise ValueError(f"{path}: inconsistent arrays (steps {steps.shape}, score {score.shape}, jump {jump.shape})")
    return [Stream(score[i, :n], smoothed[i, :n], None if j < 0 else int(j),
                   None if motion is None else motion[i, :n])
            for i, (n, j) in enumerate(zip(steps, jump, strict=True))]


def _padded(rows: Sequence[npt.NDArray[np.float64]]) -> npt.NDArray[np.float64]:
    """``rows`` of different lengths as one array, each padded with ``NaN`` (an undefined score)."""
    out = np.full((len(rows), max((len(r) for r in rows), default=0)), np.nan)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out
