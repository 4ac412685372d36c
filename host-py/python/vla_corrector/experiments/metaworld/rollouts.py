"""The ``rollouts`` stage: the trained policy's own episodes, as latent episodes for the corrector.

The corrector is a dynamics model, ``M(Z_t, a_t) -> Z_{t+k} - Z_t``. Trained on the demonstrations
alone, it has seen only the states an expert visits. A policy weaker than its expert drifts away from
them, and there the corrector's predictions are poor whether or not anything unexpected happened: the
score rises with the drift, and a threshold high enough to keep quiet through it is deaf to a real
disturbance (``docs/results.md``, the diagnosis). These rollouts add the states the policy itself
visits: ``CorrectorParams.rollouts`` episodes per task, open loop at the policy's chunk length, on
:data:`~.collect.ROLLOUT_SEEDS` (never the evaluation or tuning seeds), each full length. At every
step ``Z_t`` is the policy's image tokens of the observation and ``a_t`` the executed action in the
policy's normalized space, as the demonstrations' are extracted (``extract``).

Output: ``episodes.npz`` (the format of :func:`vla_corrector.train.save_episodes_npz`, episode indices
from 1,000,000 on so that they never meet a demonstration's) and a summary with the policy's success.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from vla_corrector.experiments.metaworld.collect import ROLLOUT_SEEDS
from vla_corrector.experiments.metaworld.evaluate import process_map
from vla_corrector.experiments.metaworld.stages import StageResult, run_stage

__all__ = ["FIRST_INDEX", "RolloutJob", "rollout", "run_rollouts"]

#: The first rollout episode's index (demonstration indices stay below it).
FIRST_INDEX = 1_000_000


@dataclass(frozen=True)
class RolloutJob:
    """One task's rollouts: ``seeds`` open loop at ``horizon`` with the policy in ``policy_dir``."""

    task: str
    seeds: tuple[int, ...]
    policy_dir: str
    image_size: int
    episode_length: int
    horizon: int
    mesh_faces: int | None = None


def rollout(job: RolloutJob) -> list[tuple[int, bool, npt.NDArray[np.float32], npt.NDArray[np.float32]]]:
    """Runs ``job`` in this process (the policy loaded once per process, as the sweep's cells load
    it): per seed ``(seed, success, latents (T, L, D), actions (T, A))``."""
    import torch

    from vla_corrector.experiments.metaworld.env import EnvConfig, MetaWorldEnv
    from vla_corrector.experiments.metaworld.evaluate import _Loaded, policy_state_layout

    torch.set_num_threads(1)
    _, adapter, _ = _Loaded.get(job.policy_dir, "")
    env = MetaWorldEnv(EnvConfig(job.task, image_size=job.image_size, episode_length=job.episode_length,
                                 mesh_faces=job.mesh_faces,
                                 state=policy_state_layout(adapter)))
    out = []
    try:
        for seed in job.seeds:
            torch.manual_seed(seed)  # the policy noise of this seed, as in the sweep
            obs, _ = env.reset(seed)
            latents, actions = [], []
            for t in range(job.episode_length):
                batch = adapter.preprocess(obs)  # once per step, for the latents and any policy call
                latents.append(adapter.latents_of_batch(batch))
                if t % job.horizon == 0:
                    chunk = adapter.predict_chunk_of_batch(batch)
                action = chunk[t % job.horizon]
                actions.append(np.asarray(action, dtype=np.float32))
                obs, _, _, _, _ = env.step(adapter.to_env(action))
            out.append((seed, env.ever_succeeded, np.stack(latents), np.stack(actions)))
    finally:
        env.close()
    return out


def run_rollouts(workdir: str | Path, cfg: Any, *, workers: int = 2, progress: bool = True,
                 force: bool = False) -> StageResult:
    """The cached ``rollouts`` stage (after ``train-policy``): ``episodes.npz``; one task per worker
    process at a time (:func:`~.evaluate.process_map`)."""
    from tqdm.auto import tqdm  # type: ignore[import-untyped]

    from vla_corrector.experiments.metaworld.pipeline import run_train_policy
    from vla_corrector.train import Episode, save_episodes_npz

    workdir = Path(workdir)
    policy = run_train_policy(workdir, cfg, progress=progress)
    n = cfg.corrector.rollouts
    if n < 1:
        raise ValueError(f"rollouts: expected >= 1 episodes per task, got {n}")
    horizon = cfg.policy.chunk_size
    jobs = [RolloutJob(task, tuple(ROLLOUT_SEEDS.seeds(n)), str(policy.path), cfg.collect.image_size,
                       cfg.eval.episode_length, horizon, cfg.collect.mesh_faces) for task in cfg.collect.tasks]

    def work(out: Path) -> dict[str, Any]:
        began = time.perf_counter()
        by_job = {}
        with tqdm(total=len(jobs), desc="rollouts", unit="task", disable=not progress) as bar:
            for i, r in process_map(rollout, jobs, workers):
                by_job[i] = r
                bar.update(1)
        results = [by_job[i] for i in range(len(jobs))]
        episodes = [Episode(z, a, FIRST_INDEX + i)
                    for i, (_, _, z, a) in enumerate(item for task in results for item in task)]
        save_episodes_npz(out / "episodes.npz", episodes)
        success = {job.task: sum(s for _, s, _, _ in r) for job, r in zip(jobs, results, strict=True)}
        return {"episodes": len(episodes), "frames": sum(len(e) for e in episodes), "horizon": horizon,
                "successes": success, "seconds": time.perf_counter() - began}

    params = {"rollouts": n, "horizon": horizon, "episode_length": cfg.eval.episode_length}
    return run_stage(workdir, "rollouts", params, work, upstream={"train-policy": policy}, force=force)
