"""The oracle-latent bound: the same corrector MLP and the same detector, on privileged state.

The monitor can only flag what its latents carry. To measure how well a dynamics monitor separates
disturbed from undisturbed steps when its input *does* carry the scene, the ``oracle_latent`` variant
replaces the policy's image tokens by the privileged state ``Z_t = [tcp_xyz, object_xyz, goal_xyz]``
(one token of :data:`PRIVILEGED_DIM` numbers, metres, read from the simulator after each step) and
the corrector by one of the same architecture trained on that state (:func:`run_oracle_corrector`):
``M(Z_t, a_t) -> Z_{t+k} - Z_t`` on scripted-expert episodes of the collection seeds (from
:data:`SEED_OFFSET` on, never the policy's demonstrations, evaluation or tuning seeds), with ``a_t`` in
the policy's normalized action space, as the monitor sees it. The policy still acts on its own
observation; only the monitor's view changes, and its replans are plain (truncation only).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from vla_corrector.experiments.metaworld.collect import COLLECT_SEEDS

__all__ = ["PRIVILEGED_DIM", "SEED_OFFSET", "OracleParams", "privileged_latent", "PrivilegedPolicy",
           "expert_transitions", "run_oracle_corrector"]

F32 = npt.NDArray[np.float32]

#: Numbers of the privileged latent: finger centre, main object and goal positions.
PRIVILEGED_DIM: Final = 9
#: The oracle corrector's expert episodes start at ``COLLECT_SEEDS.start + SEED_OFFSET``: far past the
#: policy's demonstration attempts (``2 * episodes + 10`` seeds from 0).
SEED_OFFSET: Final = 500_000


def privileged_latent(env: Any) -> F32:
    """``Z_t`` of the oracle: ``[tcp_center, obj_pos, goal_pos]`` of ``env``'s current state, ``(1, 9)``."""
    phase = env.phase()
    z: F32 = np.concatenate([phase.tcp_center, phase.obj_pos, phase.goal_pos]).astype(np.float32)[None, :]
    return z


class PrivilegedPolicy:
    """A chunk policy whose latents are the env's privileged state and everything else ``policy``'s
    (a :class:`~vla_corrector.policy.ChunkPolicy`): the oracle-latent monitor's view."""

    def __init__(self, policy: Any, env: Any) -> None:
        self._policy = policy
        self._env = env

    @property
    def supports_guidance(self) -> bool:
        """The wrapped policy's."""
        return bool(self._policy.supports_guidance)

    @property
    def chunk_size(self) -> int:
        """The wrapped policy's."""
        return int(self._policy.chunk_size)

    def predict_chunk(self, obs: Any, guide: Any) -> F32:
        """The wrapped policy's chunk."""
        return self._policy.predict_chunk(obs, guide)  # type: ignore[no-any-return]

    def latents(self, obs: Any) -> F32:
        """The privileged state of the env's current step (``obs`` is its observation)."""
        return privileged_latent(self._env)

    def to_env(self, action: F32) -> Any:
        """The wrapped policy's."""
        return self._policy.to_env(action)

    def reset(self) -> None:
        """The wrapped policy's."""
        self._policy.reset()


@dataclass(frozen=True)
class OracleParams:
    """The oracle corrector: ``episodes`` expert episodes per task (at most ``max_steps`` steps, each
    ending ``tail_steps`` after the expert's success), then training as ``train-corrector`` does."""

    episodes: int = 40
    max_steps: int = 300
    tail_steps: int = 10
    widths: tuple[int, ...] = (128, 128)
    action_embed_dim: int = 32
    epochs: int = 40
    batch_size: int = 256
    lr: float = 1e-3
    val_fraction: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.episodes < 2 or self.max_steps < 1 or self.tail_steps < 0:
            raise ValueError(f"episodes >= 2, max_steps >= 1, tail_steps >= 0: got {self.episodes}, "
                             f"{self.max_steps}, {self.tail_steps}")
        COLLECT_SEEDS.seeds(self.episodes, SEED_OFFSET)


def action_normalizer(policy_dir: Path) -> tuple[F32, F32]:
    """The policy's ``MEAN_STD`` action normalization ``(mean, std)`` from its ``stats.json``:
    ``a_norm = (a - mean) / std``, the inverse of the adapter's ``to_env``."""
    stats = json.loads((policy_dir / "stats.json").read_text())["action"]
    return np.asarray(stats["mean"], np.float32), np.asarray(stats["std"], np.float32)


def expert_transitions(tasks: Sequence[str], params: OracleParams, normalizer: tuple[F32, F32], *,
                       progress: bool = False) -> tuple[F32, F32, npt.NDArray[np.int64]]:
    """Scripted-expert episodes (no rendering) as ``(latents (F, 1, 9), normalized actions (F, 4),
    episode index (F,))``: the state before each action and the action."""
    from tqdm.auto import tqdm  # type: ignore[import-untyped]

    from vla_corrector.experiments.metaworld.env import EnvConfig, MetaWorldEnv

    mean, std = normalizer
    zs, acts, index = [], [], []
    seeds = COLLECT_SEEDS.seeds(params.episodes, SEED_OFFSET)
    bar = tqdm(total=len(tasks) * len(seeds), desc="oracle expert episodes", unit="ep", disable=not progress)
    episode = 0
    for task in tasks:
        env = MetaWorldEnv(EnvConfig(task, render=False, episode_length=params.max_steps))
        try:
            for seed in seeds:
                env.reset(seed)
                left = None
                truncated = False
                while not truncated and (left is None or left > 0):
                    z = privileged_latent(env)
                    action = env.expert_action()
                    zs.append(z)
                    acts.append(((action - mean) / std).astype(np.float32))
                    index.append(episode)
                    _, _, _, truncated, _ = env.step(action)
                    if left is not None:
                        left -= 1
                    elif env.ever_succeeded:
                        left = params.tail_steps
                episode += 1
                bar.update(1)
        finally:
            env.close()
    bar.close()
    return np.stack(zs), np.stack(acts), np.asarray(index, np.int64)


def run_oracle_corrector(workdir: str | Path, tasks: Sequence[str], policy_dir: Path, k: int,
                         params: OracleParams = OracleParams(), *, progress: bool = True, force: bool = False) -> Any:
    """The cached ``oracle-corrector`` stage: ``model.safetensors`` + ``config.json`` of the corrector on
    privileged state, and ``history.json``; its summary has the validation cosine."""
    from vla_corrector.experiments.metaworld.stages import run_stage

    normalizer = action_normalizer(Path(policy_dir))

    def work(out: Path) -> dict[str, Any]:
        import torch

        from vla_corrector.train import Transitions, train_corrector

        torch.set_num_threads(1)
        began = time.perf_counter()
        latents, actions, index = expert_transitions(tasks, params, normalizer, progress=progress)
        transitions = Transitions.from_arrays(latents, actions, index, k=k)
        train, val = transitions.split(params.val_fraction, seed=params.seed)
        model, history = train_corrector(train, val, widths=params.widths, action_embed_dim=params.action_embed_dim,
                                         k_step=k, epochs=params.epochs, batch_size=params.batch_size, lr=params.lr,
                                         seed=params.seed, progress=progress)
        model.save(out, k_step=k)
        history.save_json(out / "history.json")
        return {"frames": int(len(latents)), "train": len(train), "val": len(val),
                "best_val_cos": history.val_cos[history.best_epoch - 1] if history.best_epoch else None,
                "initial_val_cos": history.initial_val_cos, "seconds": time.perf_counter() - began}

    key = {"tasks": list(tasks), "k": k, "normalizer": [v.tolist() for v in normalizer]} | asdict(params)
    return run_stage(workdir, "oracle-corrector", key, work, force=force)
