"""Evaluation cells of the MetaWorld experiment: one policy, one task, one horizon, one variant, a block
of paired seeds.

A cell runs its episodes in one process: :class:`~vla_corrector.experiments.metaworld.env.MetaWorldEnv`
(full-length episodes, no early stop), the trained policy through the LeRobot adapter, and the
:class:`~vla_corrector.AdaptiveHorizonExecutor` in one of three variants (docs/design.md, section 7; the paper's
ablation):

- ``open_loop``: a fixed horizon ``H``, no monitor (the baseline);
- ``truncation``: the monitor truncates a stale chunk on an Interrupt; the replan is unguided;
- ``truncation_ogg``: the same, and the replan after each Interrupt is guided by OGG (``eta``);
- ``oracle_trigger`` and ``oracle_trigger_ogg`` (disturbed cells only; the upper bound of detection):
  the detector runs muted (it scores every step but never fires), and one Interrupt comes exactly when
  the disturbance happens (:meth:`~vla_corrector.AdaptiveHorizonExecutor.interrupt` after the step the
  jump came before, so the replan sees the first observation after it), then the same replan as the
  two above, plain or guided;
- ``oracle_latent`` (the upper bound of the latents): truncation with the monitor on privileged state
  (finger, object and goal positions) and a corrector trained on it (:mod:`.oracle_latent`), through
  the same detector preset.

Episodes end at the success (the paper's and MetaWorld's protocol), or after ``episode_length`` steps;
``full_length=True`` runs every episode its full length (the earlier mode: calls after the success
counted, the detector sees the arm standing still).

Pairing: episode ``i`` of every variant and horizon starts from the same initial state (the env seed
``EVAL_SEEDS.start + offset + i``) with the same policy noise stream (``torch.manual_seed`` of that seed
at the episode's start), so variants differ only by what they do.

An episode's result is a flat dict (:func:`run_episode`), and its per-step trace (score, threshold,
events, calls) is kept for the plots. Cells are independent: :func:`run_cells` runs them in local
processes or on a Ray cluster; a cell that raises is retried once and then reported as failed, never
silently missing.
"""

from __future__ import annotations

import functools
import json
import math
import os
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final, TypeVar

import numpy as np
import numpy.typing as npt

__all__ = ["VARIANTS", "MOTION_VARIANTS", "ORACLE_VARIANTS", "ORACLE_LATENT", "ALL_VARIANTS", "GUIDED_VARIANTS", "EvalCell", "make_executor", "muted", "CellResult", "config_from_dict", "detector_config", "policy_state_layout",
           "preset_identity", "run_cell", "run_episode", "run_cells", "run_cached_cells", "process_map", "raise_on_failures", "trace_key"]

#: The variants of the ablation, in report order.
VARIANTS: Final = ("open_loop", "truncation", "truncation_ogg")

#: The upper-bound variants: an Interrupt exactly at the disturbance, detector muted (disturbed cells only).
ORACLE_VARIANTS: Final = ("oracle_trigger", "oracle_trigger_ogg")

#: The oracle-latent bound: truncation with the monitor on privileged state (:mod:`.oracle_latent`; its
#: cells' ``corrector_dir`` is the corrector trained on that state).
ORACLE_LATENT: Final = "oracle_latent"

#: Truncation and truncation + OGG with the detector preset that has a motion floor (docs/design.md,
#: section 2: no score where both the motion and the prediction are below it); their cells' ``preset``
#: is that preset, calibrated by ``tune`` (``preset_motion.json``).
MOTION_VARIANTS: Final = ("truncation_motion", "truncation_ogg_motion")

#: Every variant a cell can run, in report order.
ALL_VARIANTS: Final = (*VARIANTS, *MOTION_VARIANTS, ORACLE_LATENT, *ORACLE_VARIANTS)

#: The variants whose replans are guided by OGG.
GUIDED_VARIANTS: Final = ("truncation_ogg", "truncation_ogg_motion", "oracle_trigger_ogg")

#: The ``patience`` of the muted detector of the oracle variants: no episode is this long, so the
#: counter never reaches it (the jump and hard rules are off too).
MUTED_PATIENCE: Final = 1_000_000_000


@dataclass(frozen=True)
class EvalCell:
    """One independent unit of the sweep.

    Attributes:
        task: MetaWorld v3 task.
        horizon: ``H``, actions executed per chunk (at most the policy's chunk size).
        variant: one of :data:`VARIANTS`.
        seeds: the env seeds of its episodes (paired across variants and horizons).
        policy_dir: a folder written by ``vla_corrector.lerobot.train_policy``.
        corrector_dir: a corrector folder (``model.safetensors`` + ``config.json``); unused by
            ``open_loop``.
        preset: ``None`` for ``open_loop`` (no detector; so its cells do not depend on the preset); else
            the detector preset, ``"paper"`` or ``"reference_eval"``, or a path to a JSON file of
            ``DetectorConfig`` keywords.
        eta: OGG strength (:data:`GUIDED_VARIANTS` only).
        image_size, episode_length, mesh_faces: the env's (as the policy was trained).
        disturbance: one of :data:`~.disturb.KINDS` (None: undisturbed), fired once per episode by
            task phase (:class:`~.disturb.Disturbance`).
        full_length: run every episode ``episode_length`` steps (False: it ends at the success).
        shift, near, moved: the disturbance's least jump and phase thresholds, metres
            (:class:`~.disturb.Disturbance`; the suite's defaults).
    """

    task: str
    horizon: int
    variant: str
    seeds: tuple[int, ...]
    policy_dir: str
    corrector_dir: str
    preset: str | None = "reference_eval"
    eta: float = 1.0
    image_size: int = 64
    episode_length: int = 300
    disturbance: str | None = None
    mesh_faces: int | None = None
    full_length: bool = False
    shift: float = 0.05
    near: float = 0.05
    moved: float = 0.02

    def __post_init__(self) -> None:
        if self.variant not in ALL_VARIANTS:
            raise ValueError(f"variant: expected one of {ALL_VARIANTS}, got {self.variant!r}")
        if self.variant in ORACLE_VARIANTS and self.disturbance is None:
            raise ValueError(f"variant: {self.variant} needs a disturbance (its Interrupt comes at the jump)")
        for name in ("shift", "near", "moved"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a finite distance > 0 in metres, got {value!r}")
        if self.horizon < 1:
            raise ValueError(f"horizon: expected >= 1, got {self.horizon}")
        if not self.seeds:
            raise ValueError("seeds: a cell needs at least one episode")
        if (self.preset is None) != (self.variant == "open_loop"):
            raise ValueError(f"preset: None exactly for open_loop (it has no detector); got {self.preset!r} "
                             f"for {self.variant}")
        if self.disturbance is not None:
            from vla_corrector.experiments.metaworld.disturb import KINDS, TASKS_OF

            if self.disturbance not in KINDS:
                raise ValueError(f"disturbance: expected one of {KINDS} or None, got {self.disturbance!r}")
            if self.task not in TASKS_OF[self.disturbance]:
                raise ValueError(f"disturbance: {self.task} has no {self.disturbance} (only {TASKS_OF[self.disturbance]})")

    @property
    def key(self) -> str:
        """A readable, unique name: ``task/H10/truncation_ogg/eta1/seeds1000000-1000009`` (with
        ``/full`` for full-length episodes and the disturbance's options where they are not the
        defaults)."""
        eta = f"/eta{self.eta:g}" if self.variant in GUIDED_VARIANTS else ""
        dist = f"/{self.disturbance}" if self.disturbance else ""
        if self.disturbance and (self.shift, self.near, self.moved) != (0.05, 0.05, 0.02):
            dist += f"-shift{self.shift:g}-near{self.near:g}-moved{self.moved:g}"
        full = "/full" if self.full_length else ""
        return f"{self.task}/H{self.horizon}/{self.variant}{eta}{dist}{full}/seeds{self.seeds[0]}-{self.seeds[-1]}"


@dataclass
class CellResult:
    """What a cell returned: its episodes (one dict each), or the error after the retries."""

    cell: EvalCell
    episodes: list[dict[str, Any]]
    traces: list[dict[str, npt.NDArray[Any]]]
    error: str | None = None
    attempts: int = 1
    seconds: float = 0.0


def detector_config(preset: str) -> Any:
    """The ``DetectorConfig`` of ``preset``: ``paper``, ``reference_eval`` or a JSON file of keywords."""
    import json

    import vla_corrector as vc

    if preset == "paper":
        return vc.DetectorConfig.paper()
    if preset == "reference_eval":
        return vc.DetectorConfig.reference_eval()
    path = Path(preset)
    if not path.is_file():
        raise ValueError(f"preset: expected 'paper', 'reference_eval' or a JSON file, got {preset!r}")
    return config_from_dict(json.loads(path.read_text()))


def config_from_dict(raw: Mapping[str, Any]) -> Any:
    """The ``DetectorConfig`` of a preset file's keywords (``hard_retrigger`` as a JSON list or a tuple)."""
    import vla_corrector as vc

    options = dict(raw)
    if options.get("hard_retrigger") is not None:
        options["hard_retrigger"] = tuple(options["hard_retrigger"])
    return vc.DetectorConfig(**options)


def preset_identity(preset: str | None) -> str | None:
    """What a cell's results depend on in ``preset``: a preset name, or ``sha256:<hex>`` of a JSON file's
    bytes (so the same file under another path is the same preset, and an edited file is another)."""
    import hashlib

    if preset is None or preset in ("paper", "reference_eval"):
        return preset
    try:
        return "sha256:" + hashlib.sha256(Path(preset).read_bytes()).hexdigest()
    except OSError as e:
        raise ValueError(f"preset: cannot read {preset!r}: {e}") from e


class _Loaded:
    """The policy and corrector of one process, loaded once for all its cells."""

    cache: dict[tuple[str, str], tuple[Any, Any, Any]] = {}

    @classmethod
    def get(cls, policy_dir: str, corrector_dir: str) -> tuple[Any, Any, Any]:
        key = (policy_dir, corrector_dir)
        if key not in cls.cache:
            import vla_corrector as vc
            from vla_corrector.lerobot import adapt
            from vla_corrector.lerobot.train_policy import load_policy

            work = Path(os.environ.get("TMPDIR", "/tmp")) / f"vlac-eval-{os.getpid()}"
            tiny = load_policy(policy_dir, workdir=work)
            adapter = adapt(tiny.policy, tiny.preprocessor, tiny.postprocessor)
            corrector = vc.Corrector.load(corrector_dir) if corrector_dir else None
            cls.cache[key] = (tiny, adapter, corrector)
        return cls.cache[key]


def policy_state_layout(adapter: Any) -> str:
    """The env's ``observation.state`` layout that the adapter's policy was trained on, read from the
    size of its state feature (:func:`~.env.state_layout_for_dim`)."""
    from vla_corrector.experiments.metaworld.env import state_layout_for_dim

    feature = adapter.policy.config.robot_state_feature
    if feature is None:
        raise ValueError("the policy has no observation.state feature; the MetaWorld env always gives one")
    return state_layout_for_dim(int(feature.shape[0]))


def muted(config: Any) -> Any:
    """``config`` with its detector muted: every score is still computed and smoothed, but no rule can
    fire (``patience`` :data:`MUTED_PATIENCE`, no jump or hard rule). The oracle variants' monitor."""
    from vla_corrector.experiments.metaworld.tune import config_to_dict

    options = config_to_dict(config) | {"patience": MUTED_PATIENCE, "jump_trigger": None, "hard_retrigger": None}
    return config_from_dict(options)


def make_executor(cell: EvalCell, adapter: Any, corrector: Any, env: Any) -> Any:
    """The :class:`~vla_corrector.AdaptiveHorizonExecutor` of ``cell``'s variant (``env``: where the
    oracle-latent monitor reads its privileged state)."""
    import vla_corrector as vc

    if cell.horizon > adapter.chunk_size:
        raise ValueError(f"horizon {cell.horizon} exceeds the policy's chunk size {adapter.chunk_size}")
    if cell.variant == "open_loop":
        return vc.AdaptiveHorizonExecutor(adapter, horizon=cell.horizon)
    if corrector is None:
        raise ValueError(f"variant {cell.variant} needs a corrector")
    ogg = vc.OggSchedule(eta=cell.eta) if cell.variant in GUIDED_VARIANTS else None
    config = detector_config(str(cell.preset))
    if cell.variant in ORACLE_VARIANTS:
        config = muted(config)
    policy = adapter
    if cell.variant == ORACLE_LATENT:
        from vla_corrector.experiments.metaworld.oracle_latent import PrivilegedPolicy

        policy = PrivilegedPolicy(adapter, env)
    return vc.AdaptiveHorizonExecutor(policy, horizon=cell.horizon, corrector=corrector, config=config, ogg=ogg)


#: The per-step columns of an episode's trace: the executor's, then the task phase after the step
#: (finger-centre to object and object to goal distances, metres).
TRACE_COLUMNS: Final = ("score", "smoothed", "t_on", "t_off", "motion_norm", "prediction_norm", "interrupt", "calls",
                         "guided")
PHASE_COLUMNS: Final = ("gripper_obj_dist", "obj_goal_dist")


def run_episode(
    cell: EvalCell,
    seed: int,
    env: Any,
    adapter: Any,
    corrector: Any,
) -> tuple[dict[str, Any], dict[str, npt.NDArray[Any]]]:
    """One episode of ``cell`` from env seed ``seed``: ``(result, trace columns)``. It ends at the
    first success (or after ``episode_length`` steps; always the latter with ``cell.full_length``).

    With ``cell.disturbance``, its :class:`~.disturb.Disturbance` runs before every step and fires
    once, at the task phase (the same jump for every variant and horizon of ``seed``). The oracle
    variants call ``executor.interrupt()`` after the step the jump came before, so their replan is made
    on the first observation whose state and frame both show the jump."""
    import torch

    from vla_corrector.experiments.metaworld.disturb import Disturbance

    executor = make_executor(cell, adapter, corrector, env)
    disturb = (Disturbance(cell.disturbance, seed, near=cell.near, moved=cell.moved, shift=cell.shift)
               if cell.disturbance is not None else None)
    oracle = cell.variant in ORACLE_VARIANTS
    torch.manual_seed(seed)
    obs, _ = env.reset(seed)
    frames = env.timing.frames
    began = time.perf_counter()
    truncated = False
    phase: dict[str, list[float]] = {name: [] for name in PHASE_COLUMNS}
    interrupted = False
    while not truncated and (cell.full_length or not env.ever_succeeded):
        if disturb is not None:
            disturb(env, env.steps)
        action = executor.select_action(obs)
        obs, _, _, truncated, _ = env.step(action)
        signals = env.phase()
        phase["gripper_obj_dist"].append(signals.gripper_obj_dist)
        phase["obj_goal_dist"].append(signals.obj_goal_dist)
        if oracle and not interrupted and disturb is not None and disturb.fired_at is not None:
            # The jump came before this step's action; the observation after it is the first whose
            # state shows the moved object or goal: the oracle's replan is made on it.
            executor.interrupt()
            interrupted = True
    wall = time.perf_counter() - began
    summary = executor.summary(success=env.ever_succeeded)
    trace = executor.trace.to_numpy()
    guided = trace[trace["guided"]]
    plain_calls = trace[(trace["calls"] > 0) & ~trace["guided"]]
    result: dict[str, Any] = {
        "task": cell.task,
        "horizon": cell.horizon,
        "variant": cell.variant,
        "eta": cell.eta if cell.variant in GUIDED_VARIANTS else None,
        "preset": cell.preset,
        "disturbance": cell.disturbance,
        "disturbed_at": disturb.fired_at if disturb is not None else None,
        "jump_m": (float(np.linalg.norm(np.subtract(disturb.after, disturb.before)[:2]))
                   if disturb is not None and disturb.fired_at is not None else None),
        "shift": cell.shift if disturb is not None else None,
        "near": cell.near if disturb is not None else None,
        "moved": cell.moved if disturb is not None else None,
        "seed": seed,
        "success": bool(env.ever_succeeded),
        "success_step": env.success_step,
        "full_length": cell.full_length,
        "steps": summary.steps,
        "calls": summary.calls,
        "guided_calls": summary.guided_calls,
        "interrupts": summary.interrupts,
        "interrupt_steps": list(summary.interrupt_steps),
        "recoveries": summary.recoveries,
        "recovery_rate": summary.recovery_rate,
        "realized_horizons": list(summary.realized_horizons),
        "mean_realized_horizon": summary.mean_realized_horizon,
        "clip_steps": env.clip_steps,
        "frames": env.timing.frames - frames,
        "ms_per_call": float(np.median(plain_calls["policy_ms"])) if len(plain_calls) else None,
        "ms_per_guided_call": float(np.median(guided["policy_ms"] + guided["guidance_ms"])) if len(guided) else None,
        "wall_s": wall,
    }
    columns = {name: trace[name] for name in TRACE_COLUMNS}
    columns |= {name: np.asarray(values, dtype=np.float32) for name, values in phase.items()}
    return result, columns


class _Envs:
    """The MetaWorld envs of one process, one per configuration, reused by all its cells.

    Building one costs about 2.5 s (``metaworld.MT1``'s task sampling, the XML, the GL context), a fifth
    of a 5-episode open-loop cell at H = 50. Reuse cannot change results: every episode starts with
    ``reset(seed)``, whose state is a pure function of the seed, as the episodes within a cell already
    rely on. An env whose episode raised is closed and dropped, so a retry starts from a new one."""

    cache: dict[Any, Any] = {}

    @classmethod
    def get(cls, config: Any) -> Any:
        from vla_corrector.experiments.metaworld.env import MetaWorldEnv

        if config not in cls.cache:
            cls.cache[config] = MetaWorldEnv(config)
        return cls.cache[config]

    @classmethod
    def drop(cls, config: Any) -> None:
        env = cls.cache.pop(config, None)
        if env is not None:
            env.close()


def run_cell(cell: EvalCell) -> CellResult:
    """Runs every episode of ``cell`` in this process (policy, corrector and env built once per process)."""
    import torch

    from vla_corrector.experiments.metaworld.env import EnvConfig

    torch.set_num_threads(1)
    began = time.perf_counter()
    _, adapter, corrector = _Loaded.get(cell.policy_dir, cell.corrector_dir if cell.variant != "open_loop" else "")
    config = EnvConfig(cell.task, image_size=cell.image_size, episode_length=cell.episode_length,
                       mesh_faces=cell.mesh_faces,
                       state=policy_state_layout(adapter))
    env = _Envs.get(config)
    episodes, traces = [], []
    try:
        for seed in cell.seeds:
            result, trace = run_episode(cell, seed, env, adapter, corrector)
            episodes.append(result)
            traces.append(trace)
    except BaseException:
        _Envs.drop(config)
        raise
    return CellResult(cell, episodes, traces, seconds=time.perf_counter() - began)


def _run_with_retry(cell: EvalCell, retries: int) -> CellResult:
    """``run_cell`` with ``retries`` more attempts; the last error is reported in the result."""
    error = ""
    for attempt in range(1, retries + 2):
        try:
            result = run_cell(cell)
            result.attempts = attempt
            return result
        except Exception:  # noqa: BLE001 - reported in the result, never swallowed
            error = traceback.format_exc()
    return CellResult(cell, [], [], error=error, attempts=retries + 1)


def run_cells(
    cells: Sequence[EvalCell],
    *,
    workers: int = 2,
    ray_address: str | None = None,
    retries: int = 1,
    progress: bool = True,
    on_result: Callable[[CellResult], None] | None = None,
) -> list[CellResult]:
    """Runs ``cells`` (independent) in ``workers`` local processes, or on the Ray cluster at
    ``ray_address`` (``"local"`` starts one in this process); results in the order of ``cells``.

    Every cell is seeded, so the results do not depend on which worker ran it. A cell that raises is
    retried ``retries`` times, then returned with its ``error``; ``on_result`` sees each result as it
    arrives (to store it)."""
    from tqdm.auto import tqdm  # type: ignore[import-untyped]

    results: dict[int, CellResult] = {}
    bar = tqdm(total=len(cells), desc="eval cells", unit="cell", disable=not progress)

    def done(i: int, r: CellResult) -> None:
        results[i] = r
        if on_result is not None:
            on_result(r)
        bar.update(1)
        bar.set_postfix(failed=sum(1 for x in results.values() if x.error))

    if ray_address is not None:
        for i, r in _ray_map(cells, ray_address, retries):
            done(i, r)
    else:
        for i, r in process_map(functools.partial(_run_with_retry, retries=retries), cells, workers):
            done(i, r)
    bar.close()
    return [results[i] for i in range(len(cells))]


_Item = TypeVar("_Item")
_Out = TypeVar("_Out")


def process_map(fn: Callable[[_Item], _Out], items: Sequence[_Item], workers: int) -> Iterable[tuple[int, _Out]]:
    """``(index, fn(item))`` for every item, as each finishes: in this process when ``workers <= 1``,
    else in ``workers`` spawned processes (fresh interpreters: no forked torch threads or GL contexts;
    ``fn`` and the items must pickle)."""
    if workers <= 1:
        for i, item in enumerate(items):
            yield i, fn(item)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
        for future in as_completed(futures):
            yield futures[future], future.result()


def trace_key(episode: Mapping[str, Any], column: str) -> str:
    """The ``traces.npz`` key of one trace column (``score``, ``smoothed``, ``interrupt``, ``calls``,
    ...) of an ``eval`` episode (its record with the ``cell`` key): ``<cell>/<seed>:<column>``."""
    return f"{episode['cell']}/{episode['seed']}:{column}"


def raise_on_failures(results: Sequence[CellResult], stage: str, unit: str = "cell") -> None:
    """``RuntimeError`` naming how many of ``results`` failed and the first one's error, for a stage
    that needs them all."""
    failed = [r for r in results if r.error is not None]
    if failed:
        raise RuntimeError(f"{stage}: {len(failed)} {unit}(s) failed; first:\n{failed[0].error}")


def _ray_map(cells: Sequence[EvalCell], address: str, retries: int) -> Iterable[tuple[int, CellResult]]:
    """Runs the cells as Ray tasks (one CPU each); yields ``(index, result)`` as they finish."""
    try:
        import ray  # type: ignore[import-not-found, unused-ignore]  # typed when installed (CI), absent elsewhere
    except ImportError as e:
        raise RuntimeError("--ray needs Ray: `python -m pip install 'ray[default]'` in this package's virtual "
                           "environment (see host-py/requirements-lerobot.txt)") from e
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address)
    remote = ray.remote(num_cpus=1)(_run_with_retry)
    pending = {remote.remote(cell, retries): i for i, cell in enumerate(cells)}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            yield pending.pop(ref), ray.get(ref)


def cell_to_dict(cell: EvalCell) -> dict[str, Any]:
    """The cell as JSON-ready data (:func:`~.stages.omit_added_defaults`: cells from before an option
    keep their keys)."""
    from vla_corrector.experiments.metaworld.stages import omit_added_defaults

    out = omit_added_defaults(asdict(cell))
    out["seeds"] = list(cell.seeds)
    return out


def run_cached_cells(cells: Sequence[EvalCell], cell_dir: Path, upstream: Sequence[str], out: Path, *, workers: int,
                     ray_address: str | None, progress: bool, stage: str) -> dict[str, Any]:
    """Runs the ``cells`` not yet in ``cell_dir`` (one JSON file per finished cell, named by the cell
    and the ``upstream`` keys of the models it ran, so an interrupted run resumes where it stopped) and
    writes ``episodes.jsonl`` (one line per episode, with its ``cell`` key), ``traces.npz`` (every trace
    column, :func:`trace_key`) and ``cells.json`` (every cell's status) to ``out``. ``RuntimeError``
    naming the first failed cell after the retries; returns ``{"cells", "episodes", "ran"}``."""
    from vla_corrector.experiments.metaworld.stages import fingerprint

    cell_dir.mkdir(parents=True, exist_ok=True)

    def cell_file(cell: EvalCell) -> Path:
        ident = {k: v for k, v in cell_to_dict(cell).items() if k not in ("policy_dir", "corrector_dir")}
        ident["preset"] = preset_identity(cell.preset)
        if cell.variant == ORACLE_LATENT:  # its own corrector: a stage run, named by its key
            ident["oracle_corrector"] = Path(cell.corrector_dir).name
        return cell_dir / f"{fingerprint({'cell': ident, 'upstream': list(upstream)})}.json"

    def store(result: CellResult) -> None:
        if result.error is None:
            payload = {"cell": cell_to_dict(result.cell), "episodes": result.episodes, "seconds": result.seconds,
                       "attempts": result.attempts,
                       "traces": [{k: v.tolist() for k, v in t.items()} for t in result.traces]}
            cell_file(result.cell).write_text(json.dumps(payload))

    todo = [c for c in cells if not cell_file(c).is_file()]
    fresh = {r.cell: r for r in run_cells(todo, workers=workers, ray_address=ray_address, progress=progress,
                                          on_result=store)}
    statuses, episodes, traces = [], [], {}
    for cell in cells:
        result = fresh.get(cell)
        if result is not None and result.error is not None:
            statuses.append({"cell": cell.key, "status": "failed", "error": result.error, "attempts": result.attempts})
            continue
        payload = json.loads(cell_file(cell).read_text())
        statuses.append({"cell": cell.key, "status": "done", "seconds": payload["seconds"],
                         "attempts": payload["attempts"], "reused": result is None})
        for ep, tr in zip(payload["episodes"], payload["traces"], strict=True):
            record = ep | {"cell": cell.key}
            episodes.append(record)
            for col, values in tr.items():
                traces[trace_key(record, col)] = np.asarray(values)
    with open(out / "episodes.jsonl", "w") as f:
        for ep in episodes:
            f.write(json.dumps(ep) + "\n")
    np.savez_compressed(out / "traces.npz", **traces)  # type: ignore[arg-type]  # numpy types **kwds as allow_pickle
    (out / "cells.json").write_text(json.dumps(statuses, indent=1))
    failed = [s for s in statuses if s["status"] == "failed"]
    if failed:
        raise RuntimeError(f"{stage}: {len(failed)} of {len(cells)} cells failed after retries; first: "
                           f"{failed[0]['cell']}\n{failed[0]['error']}")
    return {"cells": len(cells), "episodes": len(episodes), "ran": len(todo)}
