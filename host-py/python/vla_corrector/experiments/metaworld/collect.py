"""The ``collect`` stage: scripted MetaWorld experts into a LeRobotDataset (v3, images as PNG).

Seed scheme (one place for every stage; the ranges are disjoint, so demos never share an initial
state with evaluation or detector tuning):

* :data:`COLLECT_SEEDS` ``[0, 1_000_000)``: expert demonstrations.  Task ``T``'s demo attempts use
  seeds ``seed_base, seed_base + 1, ...`` (each task has its own env, so tasks may share numbers).
* :data:`EVAL_SEEDS` ``[1_000_000, 2_000_000)``: evaluation and the disturbance suite (paired: episode
  ``i`` of every variant and horizon uses ``EVAL_SEEDS.start + i``).
* :data:`TUNE_SEEDS` ``[2_000_000, 3_000_000)``: detector / OGG tuning (so a tuned preset is never
  scored on the seeds it was tuned on).
* :data:`ROLLOUT_SEEDS` ``[3_000_000, 4_000_000)``: the policy's own rollouts (corrector training data).
* :data:`HELDOUT_SEEDS` ``[4_000_000, 5_000_000)``: the held-out evaluation of the shipped models
  (``demo``, ``report --shipped``): the shipped run was chosen on the sweep's evaluation seeds, so
  only these are seeds no stage trained, tuned or selected on.

Demo length: each episode is recorded from reset until the expert's first success plus
``tail_steps`` (default 50 = one policy chunk), capped at ``max_steps`` (300).  The experts succeed
after 30-150 steps, so recording all 300 steps would make most frames post-success hovering and teach
the policy to idle; recording only to the success step would make every chunk that starts in the
last 50 steps padded (``action_is_pad``) and leave the policy no example of holding a finished task,
which it needs because evaluation episodes run the full 300 steps.  One chunk of tail gives every
pre-success chunk real targets and shows the "stay put" behaviour.  Episodes whose expert does not
succeed within ``max_steps`` are not saved (``keep_failures`` keeps them) and the next seed is tried,
up to ``2 * episodes + 10`` attempts per task; every attempt is listed in ``episodes.jsonl``.

The expert's raw actions leave ``[-1, 1]`` on a large share of steps (MetaWorld warns that its
controller gains are high); the dataset stores the *executed* (clipped) action, and the summary
reports how many steps were clipped.

Outputs in the stage directory: ``dataset/`` (LeRobotDataset root, repo id :data:`REPO_ID`),
``episodes.jsonl`` (one line per attempt: task, seed, kept, success step, length, clipping) and
``summary.json`` (also in ``done.json``).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Final

import numpy as np

from vla_corrector.experiments.metaworld.disturb import KINDS, TASKS_OF, Disturbance
from vla_corrector.experiments.metaworld.env import (
    ACTION_DIM,
    IMAGE_KEY,
    STATE_KEY,
    STATE_LAYOUTS,
    STATE_NAMES,
    EnvConfig,
    MetaWorldEnv,
    check_mesh_faces,
    check_state_layout,
)
from vla_corrector.experiments.metaworld.stages import StageResult, omit_added_defaults, run_stage
from vla_corrector.experiments.metaworld.tasks import resolve_tasks, split_of

__all__ = [
    "SeedRange",
    "COLLECT_SEEDS",
    "EVAL_SEEDS",
    "TUNE_SEEDS",
    "ROLLOUT_SEEDS",
    "HELDOUT_SEEDS",
    "SEED_RANGES",
    "REPO_ID",
    "FPS",
    "CollectConfig",
    "dataset_features",
    "library_versions",
    "collect_dataset",
    "run_collect",
    "open_dataset",
    "expert_check",
    "run_expert_check",
]

#: Repo id of the collected dataset (local only: it is opened with ``root=<stage dir>/dataset``).
REPO_ID: Final = "vla_corrector/metaworld-experts"
#: MetaWorld control rate: frame_skip 5 x 2.5 ms = 12.5 ms per step (its ``render_fps``).
FPS: Final = 80
#: Stage code versions (bump when the code changes what the stage writes).
COLLECT_VERSION: Final = "1"
EXPERT_CHECK_VERSION: Final = "1"


@dataclass(frozen=True)
class SeedRange:
    """A half-open range of episode seeds reserved for one use."""

    name: str
    start: int
    stop: int

    def seeds(self, n: int, offset: int = 0) -> list[int]:
        """``n`` consecutive seeds from ``start + offset``; ``ValueError`` if they leave the range."""
        first = self.start + offset
        if offset < 0 or n < 0 or first + n > self.stop:
            raise ValueError(
                f"{self.name} seeds: [{first}, {first + n}) is outside [{self.start}, {self.stop})"
            )
        return list(range(first, first + n))

    def __contains__(self, seed: object) -> bool:
        return isinstance(seed, int) and self.start <= seed < self.stop


#: Expert demonstrations.
COLLECT_SEEDS: Final = SeedRange("collect", 0, 1_000_000)
#: Evaluation and disturbance suite (paired across variants and horizons).
EVAL_SEEDS: Final = SeedRange("eval", 1_000_000, 2_000_000)
#: Detector / guidance tuning.
TUNE_SEEDS: Final = SeedRange("tune", 2_000_000, 3_000_000)
#: The policy's own rollouts, for the corrector's training data (``rollouts`` stage).
ROLLOUT_SEEDS: Final = SeedRange("rollout", 3_000_000, 4_000_000)
#: Held-out evaluation of shipped models (``demo``, ``report --shipped``): no stage trains, tunes,
#: selects or ships on these (the shipped models were chosen on :data:`EVAL_SEEDS`' sweep).
HELDOUT_SEEDS: Final = SeedRange("heldout", 4_000_000, 5_000_000)

#: Every reserved range; pairwise disjoint (a test checks it).
SEED_RANGES: Final = (COLLECT_SEEDS, EVAL_SEEDS, TUNE_SEEDS, ROLLOUT_SEEDS, HELDOUT_SEEDS)


@dataclass(frozen=True)
class CollectConfig:
    """Parameters of the ``collect`` stage (all of them enter the stage key).

    Attributes:
        tasks: MetaWorld v3 task names.
        episodes: Saved (successful, unless ``keep_failures``) episodes per task.
        image_size: Square corner2 frame size.
        max_steps: Longest recorded episode (and the env's episode length).
        tail_steps: Steps recorded after the first success (one chunk by default).
        seed_base: First seed of every task's attempts, inside :data:`COLLECT_SEEDS`.
        keep_failures: Save episodes whose expert never succeeded too.
        msaa_samples: Anti-aliasing samples (see :class:`~.env.EnvConfig`).
        lerobot_camera_pose: LeRobot's corner2 pose (see :class:`~.env.EnvConfig`).
        state: The ``observation.state`` layout (:data:`~.env.STATE_LAYOUTS`); the policy trained on
            the dataset reads the same layout at evaluation (from its state size).
        mesh_faces: The renderer's mesh detail (see :class:`~.env.EnvConfig`); every later stage
            renders as the dataset was rendered.
        recovery_share: The share of each task's attempts in which one disturbance of the suite
            (:mod:`~.disturb`, the task's own kinds in turn) fires while the expert works, so that the
            policy sees the expert recover from it (:meth:`recovery_kind`; 0: none). The scripted
            experts act on the current state, so they re-aim at the moved object or goal.
    """

    tasks: tuple[str, ...]
    episodes: int = 50
    image_size: int = 64
    max_steps: int = 300
    tail_steps: int = 50
    seed_base: int = COLLECT_SEEDS.start
    keep_failures: bool = False
    msaa_samples: int = 0
    lerobot_camera_pose: bool = True
    state: str = "agent_pos"
    mesh_faces: int | None = None
    recovery_share: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "tasks", resolve_tasks(tuple(self.tasks)))
        if not 0.0 <= self.recovery_share <= 1.0:
            raise ValueError(f"recovery_share: expected a share in [0, 1], got {self.recovery_share}")
        check_state_layout(self.state)
        check_mesh_faces(self.mesh_faces)
        if self.episodes < 1:
            raise ValueError(f"episodes: expected >= 1, got {self.episodes}")
        if self.max_steps < 1 or self.tail_steps < 0:
            raise ValueError("max_steps must be >= 1 and tail_steps >= 0")
        COLLECT_SEEDS.seeds(self.max_attempts, self.seed_base - COLLECT_SEEDS.start)

    @property
    def max_attempts(self) -> int:
        """Seeds tried per task at most."""
        return self.episodes if self.keep_failures else 2 * self.episodes + 10

    def recovery_kind(self, task: str, attempt: int) -> str | None:
        """The disturbance of ``task``'s ``attempt``-th attempt (0-based), or ``None``.

        Attempt ``j`` is disturbed when ``floor((j + 1) * s) > floor(j * s)`` for ``s`` =
        :attr:`recovery_share`, which spreads the disturbed attempts evenly (``s = 0.5``: every second
        one); the ``d``-th disturbed attempt gets the task's ``d``-th kind of :data:`~.disturb.KINDS`
        in turn. Tasks without a disturbance are never disturbed."""
        kinds = [k for k in KINDS if task in TASKS_OF[k]]
        before = int(np.floor(attempt * self.recovery_share))
        if not kinds or int(np.floor((attempt + 1) * self.recovery_share)) == before:
            return None
        return kinds[before % len(kinds)]

    def env_config(self, task: str) -> EnvConfig:
        """The environment of ``task`` for this collection."""
        return EnvConfig(
            task=task,
            image_size=self.image_size,
            episode_length=self.max_steps,
            msaa_samples=self.msaa_samples,
            lerobot_camera_pose=self.lerobot_camera_pose,
            state=self.state,
            mesh_faces=self.mesh_faces,
        )

    def params(self) -> dict[str, Any]:
        """Stage parameters: the config, the env settings and the simulator library versions
        (:func:`~.stages.omit_added_defaults`)."""
        return {
            "config": omit_added_defaults(asdict(self)),
            "env": self.env_config(self.tasks[0]).to_dict() | {"task": None},
            "fps": FPS,
            "libraries": library_versions(),
        }


def library_versions() -> dict[str, str]:
    """Versions of the libraries that determine the collected data."""
    out: dict[str, str] = {}
    for name in ("metaworld", "mujoco", "gymnasium", "lerobot", "numpy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "missing"
    return out


def dataset_features(image_size: int, state: str = "agent_pos") -> dict[str, dict[str, Any]]:
    """LeRobot features of the collected dataset (images stored as PNG, not video; the state of the
    ``state`` layout)."""
    return {
        IMAGE_KEY: {
            "dtype": "image",
            "shape": (image_size, image_size, 3),
            "names": ["height", "width", "channels"],
        },
        STATE_KEY: {
            "dtype": "float32",
            "shape": (len(STATE_LAYOUTS[state]),),
            "names": list(STATE_NAMES[state]),
        },
        "action": {
            "dtype": "float32",
            "shape": (ACTION_DIM,),
            "names": ["dx", "dy", "dz", "gripper"],
        },
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }


def _tqdm(total: int, desc: str, enabled: bool) -> Any:
    from tqdm.auto import tqdm  # type: ignore[import-untyped]

    return tqdm(total=total, desc=desc, unit="ep", disable=not enabled, dynamic_ncols=True)


def collect_dataset(cfg: CollectConfig, out_dir: Path, *, progress: bool = True) -> dict[str, Any]:
    """Run the experts and write ``out_dir/dataset``, ``episodes.jsonl`` and ``summary.json``.

    Returns the summary: per task (split, attempts, kept, expert success rate over attempts, mean
    first-success step, frames, clipped steps) and totals (episodes, frames, wall time, frames/s,
    render ms/frame, physics steps/s).
    """
    import torch

    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # type: ignore[import-untyped]

    torch.set_num_threads(1)
    try:  # save_episode's per-episode "Map" bars would drown the episode bar
        import datasets  # type: ignore[import-untyped]

        datasets.disable_progress_bars()
    except ImportError:  # pragma: no cover - lerobot depends on it
        pass
    t_start = time.perf_counter()
    ds = LeRobotDataset.create(
        REPO_ID,
        fps=FPS,
        features=dataset_features(cfg.image_size, cfg.state),
        root=out_dir / "dataset",
        robot_type="sawyer",
        use_videos=False,
    )
    per_task: dict[str, dict[str, Any]] = {}
    total_frames = 0
    render_s = physics_s = write_s = 0.0
    n_frames_rendered = n_physics = 0
    bar = _tqdm(len(cfg.tasks) * cfg.episodes, "collect", progress)
    with open(out_dir / "episodes.jsonl", "w") as log:
        for task in cfg.tasks:
            env = MetaWorldEnv(cfg.env_config(task))
            kept = attempts = successes = clipped = frames = disturbed = 0
            success_steps: list[int] = []
            try:
                for seed in COLLECT_SEEDS.seeds(cfg.max_attempts, cfg.seed_base - COLLECT_SEEDS.start):
                    if kept >= cfg.episodes:
                        break
                    kind = cfg.recovery_kind(task, attempts)
                    disturb = Disturbance(kind, seed) if kind is not None else None
                    attempts += 1
                    obs, _ = env.reset(seed)
                    buf: list[dict[str, Any]] = []
                    while True:
                        if disturb is not None:  # before every step, as in evaluation
                            disturb(env, env.steps)
                        action = env.expert_action()
                        frame = env.frame
                        state = obs[STATE_KEY]
                        obs, reward, _, truncated, info = env.step(action)
                        executed = np.clip(action, -1.0, 1.0).astype(np.float32)
                        buf.append(
                            {
                                IMAGE_KEY: frame,
                                STATE_KEY: state,
                                "action": executed,
                                "next.reward": np.array([reward], dtype=np.float32),
                                "next.success": np.array([bool(info["is_success"])]),
                                "task": env.task_text,
                            }
                        )
                        s = env.success_step
                        if truncated or (s is not None and env.steps >= s + cfg.tail_steps):
                            break
                    ok = env.ever_succeeded
                    successes += int(ok)
                    keep = ok or cfg.keep_failures
                    record = {
                        "task": task,
                        "seed": seed,
                        "kept": keep,
                        "episode_index": ds.meta.total_episodes if keep else None,
                        "success": ok,
                        "success_step": env.success_step,
                        "disturbance": kind,
                        "disturbed_at": disturb.fired_at if disturb is not None else None,
                        "length": len(buf),
                        "clip_steps": env.clip_steps,
                        "clipped_components": env.clipped_components,
                        "max_clip_excess": round(env.max_clip_excess, 6),
                    }
                    log.write(json.dumps(record) + "\n")
                    if not keep:
                        continue
                    t0 = time.perf_counter()
                    for fr in buf:
                        ds.add_frame(fr)
                    ds.save_episode()
                    write_s += time.perf_counter() - t0
                    kept += 1
                    disturbed += disturb is not None and disturb.fired_at is not None
                    frames += len(buf)
                    clipped += env.clip_steps
                    if env.success_step is not None:
                        success_steps.append(env.success_step)
                    bar.update(1)
                    bar.set_postfix(task=task, expert=f"{successes}/{attempts}")
            finally:
                render_s += env.timing.render_s
                n_frames_rendered += env.timing.frames
                physics_s += env.timing.physics_s
                n_physics += env.timing.physics_steps
                env.close()
            if kept < cfg.episodes:
                print(
                    f"collect: WARNING {task}: only {kept}/{cfg.episodes} successful expert episodes "
                    f"in {attempts} attempts",
                    flush=True,
                )
            per_task[task] = {
                "split": split_of(task),
                "attempts": attempts,
                "successes": successes,
                "kept": kept,
                "kept_disturbed": disturbed,
                "expert_success_rate": successes / max(attempts, 1),
                "mean_success_step": float(np.mean(success_steps)) if success_steps else None,
                "frames": frames,
                "clipped_steps": clipped,
                "clipped_step_share": clipped / max(frames, 1),
            }
            total_frames += frames
    bar.close()
    t0 = time.perf_counter()
    ds.finalize()
    write_s += time.perf_counter() - t0
    wall = time.perf_counter() - t_start
    summary: dict[str, Any] = {
        "repo_id": REPO_ID,
        "dataset": "dataset",
        "tasks": per_task,
        "episodes": sum(t["kept"] for t in per_task.values()),
        "attempts": sum(t["attempts"] for t in per_task.values()),
        "frames": total_frames,
        "wall_time_s": round(wall, 2),
        "frames_per_s": round(total_frames / max(wall, 1e-9), 1),
        "render_ms_per_frame": round(1000 * render_s / max(n_frames_rendered, 1), 2),
        "physics_steps_per_s": round(n_physics / max(physics_s, 1e-9), 1),
        "dataset_write_s": round(write_s, 2),
        "seed_range": asdict(COLLECT_SEEDS),
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def run_collect(
    workdir: str | Path, cfg: CollectConfig, *, force: bool = False, progress: bool = True
) -> StageResult:
    """The cached ``collect`` stage: ``<workdir>/collect/<key>/`` (see :mod:`.stages`)."""
    return run_stage(
        workdir,
        "collect",
        cfg.params(),
        lambda out: collect_dataset(cfg, out, progress=progress),
        version=COLLECT_VERSION,
        force=force,
    )


def open_dataset(result: StageResult | str | Path, **kwargs: Any) -> Any:
    """Open a finished ``collect`` run's dataset read-only (``LeRobotDataset(REPO_ID, root=...)``)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path = result.path if isinstance(result, StageResult) else Path(result)
    return LeRobotDataset(REPO_ID, root=path / "dataset", **kwargs)


def expert_check(
    tasks: Sequence[str],
    episodes: int = 10,
    episode_length: int = 300,
    seed_base: int = COLLECT_SEEDS.start,
    *,
    progress: bool = True,
) -> dict[str, Any]:
    """Expert success per task over ``episodes`` collection seeds, full-length, state only (no frames).

    Returns ``{"tasks": {task: {split, successes, episodes, rate, success_steps, clip_share}},
    "physics_steps_per_s": ...}``.
    """
    names = resolve_tasks(tuple(tasks))
    seeds = COLLECT_SEEDS.seeds(episodes, seed_base - COLLECT_SEEDS.start)
    out: dict[str, Any] = {}
    steps = 0
    physics_s = 0.0
    bar = _tqdm(len(names) * episodes, "expert-check", progress)
    for task in names:
        env = MetaWorldEnv(EnvConfig(task, episode_length=episode_length, render=False))
        ok: list[bool] = []
        when: list[int | None] = []
        clip = 0
        try:
            for seed in seeds:
                env.reset(seed)
                truncated = False
                while not truncated:
                    _, _, _, truncated, _ = env.step(env.expert_action())
                ok.append(env.ever_succeeded)
                when.append(env.success_step)
                clip += env.clip_steps
                bar.update(1)
        finally:
            steps += env.timing.physics_steps
            physics_s += env.timing.physics_s
            env.close()
        out[task] = {
            "split": split_of(task),
            "successes": sum(ok),
            "episodes": len(ok),
            "rate": sum(ok) / len(ok),
            "success_steps": when,
            "clip_share": clip / (len(ok) * episode_length),
        }
        bar.set_postfix(task=task, ok=f"{sum(ok)}/{len(ok)}")
    bar.close()
    return {
        "tasks": out,
        "seeds": [seeds[0], seeds[-1] + 1],
        "physics_steps_per_s": round(steps / max(physics_s, 1e-9), 1),
    }


def run_expert_check(
    workdir: str | Path,
    tasks: Sequence[str],
    episodes: int = 10,
    episode_length: int = 300,
    seed_base: int = COLLECT_SEEDS.start,
    *,
    force: bool = False,
    progress: bool = True,
) -> StageResult:
    """The cached ``expert-check`` stage (writes ``expert_check.json``)."""
    names = resolve_tasks(tuple(tasks))

    def fn(out: Path) -> dict[str, Any]:
        res = expert_check(names, episodes, episode_length, seed_base, progress=progress)
        (out / "expert_check.json").write_text(json.dumps(res, indent=2) + "\n")
        return res

    params = {
        "tasks": list(names),
        "episodes": episodes,
        "episode_length": episode_length,
        "seed_base": seed_base,
        "libraries": library_versions(),
    }
    return run_stage(
        workdir, "expert-check", params, fn, version=EXPERT_CHECK_VERSION, force=force
    )
