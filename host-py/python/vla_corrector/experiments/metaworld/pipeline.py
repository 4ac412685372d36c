"""The MetaWorld pipeline after ``collect``: ``train-policy``, ``extract``, ``train-corrector``, ``eval``.

Each stage is cached (:mod:`.stages`): its key hashes its parameters and its upstream runs, so asking
for a late stage runs (or finds) every stage before it, and changing one parameter reruns only what
depends on it. :class:`PipelineConfig` holds every parameter with its default.

- ``train-policy``: a tiny SmolVLA (``vla_corrector.lerobot.train_policy``; chunk 50) trained from
  scratch on the collected demonstrations, all tasks in one language-conditioned policy. SmolVLA because
  its stock LeRobot pipelines build offline and its sampler is a velocity sampler, the paper's main OGG
  path (X-VLA's x0 path is tested in ``tests/test_lerobot.py``; pi05's tiny build needs replacements of
  its constructors).
- ``extract``: every demo frame through the frozen policy's own vision path (``adapter.latents``) and its
  action through the policy's normalizer (``adapter.normalized_action``): the latent episodes.
- ``train-corrector``: the corrector ``M(Z_t, a_t) -> Z_{t+k} - Z_t`` on those episodes
  (``vla_corrector.train``; k = 10).
- ``eval``: the sweep cells (:mod:`.evaluate`), each cell's result stored as it arrives
  (``cells/<cell key>.json``), so an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vla_corrector.experiments.metaworld.disturb import DISTURBABLE_TASKS, KINDS, TASKS_OF
from vla_corrector.experiments.metaworld.collect import EVAL_SEEDS, CollectConfig, open_dataset, run_collect
from vla_corrector.experiments.metaworld.evaluate import (
    ORACLE_VARIANTS,
    VARIANTS,
    EvalCell,
    preset_identity,
    run_cached_cells,
)
from vla_corrector.experiments.metaworld.stages import StageResult, omit_added_defaults, run_stage

if TYPE_CHECKING:
    from vla_corrector.train import Transitions

__all__ = [
    "PolicyParams",
    "CorrectorParams",
    "EvalParams",
    "PipelineConfig",
    "run_train_policy",
    "run_extract",
    "run_train_corrector",
    "run_eval",
    "eval_cells",
]


@dataclass(frozen=True)
class PolicyParams:
    """``train-policy``: the tiny SmolVLA and its training."""

    chunk_size: int = 50
    num_steps: int = 10
    vision_width: int = 64
    text_width: int = 64
    patch_size: int = 8
    steps: int = 3000
    batch_size: int = 32
    lr: float = 1e-3
    warmup: int = 100
    seed: int = 0
    #: Train the tiny VLM with the action expert (:class:`PolicySpec`'s ``train_vlm``); False: the
    #: expert alone, on the random VLM's features.
    train_vlm: bool = False
    #: Weight of the auxiliary scene loss (:class:`~vla_corrector.lerobot.train_policy.SceneHead`: the
    #: object's and the goal's xyz read linearly from the image tokens); 0: none. Needs ``train_vlm``
    #: and the ``object_goal`` state, whose entries are the targets (the policy reads them as input too).
    scene_weight: float = 0.0

    def __post_init__(self) -> None:
        if self.scene_weight < 0.0 or (self.scene_weight > 0.0 and not self.train_vlm):
            raise ValueError(f"scene_weight: expected >= 0, and > 0 only with train_vlm, got {self.scene_weight!r}")


@dataclass(frozen=True)
class CorrectorParams:
    """``train-corrector``: the corrector MLP on the policy's latents (``k`` steps ahead)."""

    k: int = 10
    widths: tuple[int, ...] = (256, 256, 256)
    action_embed_dim: int = 64
    epochs: int = 30
    batch_size: int = 512
    lr: float = 3e-4
    patience: int = 5
    val_fraction: float = 0.1
    seed: int = 0
    #: The policy's own rollouts per task added to the demonstrations (the ``rollouts`` stage); 0: none.
    rollouts: int = 0

    def __post_init__(self) -> None:
        if self.rollouts < 0:
            raise ValueError(f"rollouts: expected >= 0 episodes per task, got {self.rollouts}")



@dataclass(frozen=True)
class EvalParams:
    """``eval``: the sweep. ``episodes`` per (task, horizon, variant), in cells of ``block`` episodes;
    ``etas`` for OGG at ``eta_horizon`` (the first is used at every horizon). The disturbance suite runs
    each of ``disturbances`` on the tasks of ``disturbance_tasks`` that are in the task set, at
    ``disturbance_horizons``, every variant (and, with ``oracle``, the oracle-trigger variants), the
    same paired seeds. Episodes end at the success unless ``full_length``; ``shift``, ``near`` and
    ``moved`` are the disturbances' least jump and phase thresholds (:class:`~.disturb.Disturbance`)."""

    horizons: tuple[int, ...] = (10, 20, 30, 40, 50)
    variants: tuple[str, ...] = VARIANTS
    episodes: int = 10
    block: int = 5
    etas: tuple[float, ...] = (1.0, 0.1, 10.0)
    eta_horizon: int = 50
    preset: str = "reference_eval"
    seed_offset: int = 0
    episode_length: int = 300
    disturbances: tuple[str, ...] = KINDS
    disturbance_tasks: tuple[str, ...] = DISTURBABLE_TASKS
    disturbance_horizons: tuple[int, ...] = (10, 30, 50)
    oracle: bool = False
    full_length: bool = False
    shift: float = 0.05
    near: float = 0.05
    moved: float = 0.02


@dataclass(frozen=True)
class PipelineConfig:
    """Every parameter of the pipeline (the stage keys come from these)."""

    collect: CollectConfig
    policy: PolicyParams = field(default_factory=PolicyParams)
    corrector: CorrectorParams = field(default_factory=CorrectorParams)
    eval: EvalParams = field(default_factory=EvalParams)

    def __post_init__(self) -> None:
        size, patch = self.collect.image_size, self.policy.patch_size
        if patch < 1 or size % patch:
            raise ValueError(f"patch_size: expected a divisor of the image size {size} px (the vision tower "
                             f"cuts the frame into (size / patch)^2 tokens), got {patch}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able."""
        return asdict(self)

    def cell_env(self) -> dict[str, Any]:
        """The env fields of every :class:`~.evaluate.EvalCell` this pipeline runs (sweep, fit, tune):
        the episode length of the sweep, rendered as the dataset was (image size, mesh detail)."""
        return {"image_size": self.collect.image_size, "mesh_faces": self.collect.mesh_faces,
                "episode_length": self.eval.episode_length}


def _collect(workdir: Path, cfg: PipelineConfig, progress: bool) -> StageResult:
    return run_collect(workdir, cfg.collect, progress=progress)


def run_train_policy(workdir: str | Path, cfg: PipelineConfig, *, progress: bool = True, force: bool = False) -> StageResult:
    """The cached ``train-policy`` stage (after ``collect``)."""
    from vla_corrector.lerobot.train_policy import PolicySpec, action_chunk_timestamps, train_policy

    workdir = Path(workdir)
    collected = _collect(workdir, cfg, progress)
    p = cfg.policy

    def work(out: Path) -> dict[str, Any]:
        import torch

        torch.set_num_threads(1)
        meta_ds = open_dataset(collected)
        image_keys = tuple(meta_ds.meta.camera_keys)
        shape = meta_ds.meta.features[image_keys[0]]["shape"]  # (H, W, C)
        state_dim = int(meta_ds.meta.features["observation.state"]["shape"][0])
        spec = PolicySpec(kind="smolvla", image_keys=image_keys, image_shape=(int(shape[2]), int(shape[0]), int(shape[1])),
                          state_dim=state_dim, action_dim=int(meta_ds.meta.features["action"]["shape"][0]),
                          chunk_size=p.chunk_size, num_steps=p.num_steps, vision_width=p.vision_width,
                          text_width=p.text_width, patch_size=p.patch_size,
                          max_state_dim=max(PolicySpec.max_state_dim, state_dim), train_vlm=p.train_vlm)
        dataset = open_dataset(collected, delta_timestamps=action_chunk_timestamps(spec, meta_ds.meta.fps))
        _, history = train_policy(dataset, spec, out, steps=p.steps, batch_size=p.batch_size, lr=p.lr,
                                  warmup=p.warmup, seed=p.seed, progress=progress, scene_dims=_scene_dims(cfg),
                                  scene_weight=p.scene_weight)
        n = max(1, len(history.loss) // 10)
        summary = {"first_loss": sum(history.loss[:n]) / n, "last_loss": sum(history.loss[-n:]) / n,
                   "train_seconds": history.seconds, "frames": len(dataset)}
        if history.aux_loss:
            summary |= {"first_scene_loss": sum(history.aux_loss[:n]) / n, "last_scene_loss": sum(history.aux_loss[-n:]) / n}
        return summary

    return run_stage(workdir, "train-policy", omit_added_defaults(asdict(p)), work, upstream={"collect": collected}, force=force)


def _scene_dims(cfg: PipelineConfig) -> tuple[int, ...]:
    """The state entries the scene head predicts: the object's and the goal's coordinates of the
    collected state layout (none without ``scene_weight``)."""
    from vla_corrector.experiments.metaworld.env import STATE_NAMES

    if not cfg.policy.scene_weight:
        return ()
    names = STATE_NAMES[cfg.collect.state]
    dims = tuple(i for i, n in enumerate(names) if n.startswith(("object_", "goal_")))
    if not dims:
        raise ValueError(f"scene_weight: the state layout {cfg.collect.state!r} has no object or goal entries "
                         "to predict (collect with --state object_goal)")
    return dims


def run_extract(workdir: str | Path, cfg: PipelineConfig, *, progress: bool = True, force: bool = False) -> StageResult:
    """The cached ``extract`` stage: latent episodes of the demonstrations (``episodes.npz``)."""
    from vla_corrector.lerobot import adapt
    from vla_corrector.lerobot.train_policy import load_policy
    from vla_corrector.train import extract_episodes, save_episodes_npz

    workdir = Path(workdir)
    collected = _collect(workdir, cfg, progress)
    policy = run_train_policy(workdir, cfg, progress=progress)

    def work(out: Path) -> dict[str, Any]:
        import torch

        torch.set_num_threads(1)
        tiny = load_policy(policy.path, workdir=out / "vlm")
        adapter = adapt(tiny.policy, tiny.preprocessor, tiny.postprocessor)
        began = time.perf_counter()
        episodes = extract_episodes(open_dataset(collected), adapter.latents, action_fn=adapter.normalized_action,
                                    progress=progress)
        save_episodes_npz(out / "episodes.npz", episodes)
        frames = sum(len(e) for e in episodes)
        return {"episodes": len(episodes), "frames": frames, "latent_shape": list(episodes[0].latents.shape[1:]),
                "seconds": time.perf_counter() - began}

    return run_stage(workdir, "extract", {}, work, upstream={"collect": collected, "train-policy": policy}, force=force)


def run_train_corrector(workdir: str | Path, cfg: PipelineConfig, *, progress: bool = True, force: bool = False) -> StageResult:
    """The cached ``train-corrector`` stage: ``model.safetensors`` + ``config.json`` + ``loss.png``."""
    from vla_corrector.train import Transitions, load_episodes_npz, plot_history, train_corrector

    workdir = Path(workdir)
    extracted = run_extract(workdir, cfg, progress=progress)
    c = cfg.corrector
    upstream: dict[str, StageResult] = {"extract": extracted}
    if c.rollouts:
        from vla_corrector.experiments.metaworld.rollouts import run_rollouts

        upstream["rollouts"] = run_rollouts(workdir, cfg, progress=progress)

    def work(out: Path) -> dict[str, Any]:
        import numpy as np
        import torch

        torch.set_num_threads(1)
        parts = [load_episodes_npz(run.path / "episodes.npz") for run in upstream.values()]
        latents, actions, episode_index = (np.concatenate(arrays) for arrays in zip(*parts, strict=True))
        transitions = Transitions.from_arrays(latents, actions, episode_index, k=c.k)
        train, val = _split_by_source(transitions, c.val_fraction, c.seed)
        model, history = train_corrector(train, val, widths=c.widths, action_embed_dim=c.action_embed_dim, k_step=c.k,
                                         epochs=c.epochs, batch_size=c.batch_size, lr=c.lr, patience=c.patience,
                                         seed=c.seed, progress=progress)
        model.save(out, k_step=c.k)
        history.save_json(out / "history.json")
        plot_history(history, out / "loss.png")
        return {"train": len(train), "val": len(val), "initial_val_loss": history.initial_val_loss,
                "best_val_loss": history.best_val_loss, "initial_val_cos": history.initial_val_cos,
                "best_val_cos": history.val_cos[history.best_epoch - 1] if history.best_epoch else None,
                "best_epoch": history.best_epoch, "seconds": history.total_seconds} | _val_cos_by_source(model, val)

    return run_stage(workdir, "train-corrector", omit_added_defaults(asdict(c)), work, upstream=upstream, force=force)


def _split_by_source(transitions: Transitions, fraction: float, seed: int) -> tuple[Transitions, Transitions]:
    """``(train, val)`` by episode, the demonstrations and the rollouts split apart (each
    ``Transitions.split(fraction, seed)``), so that the validation holds rollouts in their share."""
    from vla_corrector.experiments.metaworld.rollouts import FIRST_INDEX

    ids = [int(e) for e in transitions.episodes]
    sources = [[e for e in ids if e < FIRST_INDEX], [e for e in ids if e >= FIRST_INDEX]]
    if not all(sources):
        return transitions.split(fraction, seed=seed)
    train: list[int] = []
    val: list[int] = []
    for source in sources:
        t, v = transitions.subset(source).split(fraction, seed=seed)
        train += [int(e) for e in t.episodes]
        val += [int(e) for e in v.episodes]
    return transitions.subset(train), transitions.subset(val)


def _val_cos_by_source(model: Any, val: Any) -> dict[str, Any]:
    """The validation cosine on the held-out demonstration episodes and on the held-out rollouts
    (episode index from :data:`~.rollouts.FIRST_INDEX`) apart, with their episode counts."""
    from vla_corrector.experiments.metaworld.rollouts import FIRST_INDEX
    from vla_corrector.train import evaluate_corrector

    out: dict[str, Any] = {}
    for name, rollout in (("demos", False), ("rollouts", True)):
        ids = [int(e) for e in val.episodes if (int(e) >= FIRST_INDEX) == rollout]
        out[f"val_{name}_episodes"] = len(ids)
        out[f"val_{name}_cos"] = evaluate_corrector(model, val.subset(ids)).cos if ids else None
    return out


def eval_cells(cfg: PipelineConfig, policy_dir: Path, corrector_dir: Path, tasks: tuple[str, ...] | None = None) -> list[EvalCell]:
    """The sweep: every task x horizon x variant (OGG at ``etas[0]``, and the other etas at
    ``eta_horizon``), then the disturbance suite (OGG at ``etas[0]``), in blocks of paired seeds."""
    e = cfg.eval
    seeds = EVAL_SEEDS.seeds(e.episodes, e.seed_offset)
    blocks = [tuple(seeds[i : i + e.block]) for i in range(0, len(seeds), e.block)]
    task_set = tasks or cfg.collect.tasks
    runs: list[tuple[str, int, str, float, str | None]] = []
    for task in task_set:
        for horizon in e.horizons:
            for variant in e.variants:
                etas = (e.etas[0],) if variant != "truncation_ogg" else (
                    e.etas if horizon == e.eta_horizon else e.etas[:1])
                runs.extend((task, horizon, variant, eta, None) for eta in etas)
    for disturbance in e.disturbances:
        for task in (t for t in task_set if t in e.disturbance_tasks and t in TASKS_OF[disturbance]):
            for horizon in e.disturbance_horizons:
                variants = (*e.variants, *ORACLE_VARIANTS) if e.oracle else e.variants
                runs.extend((task, horizon, variant, e.etas[0], disturbance) for variant in variants)
    return [EvalCell(task=task, horizon=horizon, variant=variant, seeds=block, policy_dir=str(policy_dir),
                     corrector_dir=str(corrector_dir), preset=None if variant == "open_loop" else e.preset, eta=eta,
                     disturbance=disturbance, full_length=e.full_length, shift=e.shift, near=e.near, moved=e.moved,
                     **cfg.cell_env())
            for task, horizon, variant, eta, disturbance in runs for block in blocks]


def run_eval(
    workdir: str | Path,
    cfg: PipelineConfig,
    *,
    workers: int = 2,
    ray_address: str | None = None,
    progress: bool = True,
    force: bool = False,
) -> StageResult:
    """The cached ``eval`` stage: ``episodes.jsonl`` (one line per episode), ``traces.npz`` (per-step
    score, thresholds and events of every episode) and ``cells.json`` (every cell with its status).
    Finished cells are kept in ``<workdir>/eval-cells/`` across interrupted runs."""
    workdir = Path(workdir)
    policy = run_train_policy(workdir, cfg, progress=progress)
    corrector = run_train_corrector(workdir, cfg, progress=progress)
    upstream = {"train-policy": policy, "train-corrector": corrector}
    cell_dir = workdir / "eval-cells"

    def work(out: Path) -> dict[str, Any]:
        cells = eval_cells(cfg, policy.path, corrector.path)
        began = time.perf_counter()
        ran = run_cached_cells(cells, cell_dir, [policy.key, corrector.key], out, workers=workers,
                               ray_address=ray_address, progress=progress, stage="eval")
        return ran | {"seconds": time.perf_counter() - began}

    params = asdict(cfg.eval) | {"tasks": list(cfg.collect.tasks), "preset": preset_identity(cfg.eval.preset)}
    return run_stage(workdir, "eval", params, work, upstream=upstream, force=force)


def smoke_config(tasks: tuple[str, ...] = ("push-v3",)) -> PipelineConfig:
    """A pipeline that runs end to end in minutes (the CI smoke run): one task, a few demos, a short
    training, two horizons, one paired episode per variant, and both disturbances at one horizon with the
    oracle-trigger variants."""
    return PipelineConfig(
        collect=CollectConfig(tasks=tasks, episodes=3, image_size=32, max_steps=150, tail_steps=20),
        policy=PolicyParams(chunk_size=20, num_steps=4, vision_width=32, text_width=32, steps=40, batch_size=16,
                            warmup=5),
        corrector=CorrectorParams(k=5, widths=(64, 64), action_embed_dim=16, epochs=3, batch_size=64),
        eval=EvalParams(horizons=(10, 20), episodes=1, block=1, etas=(1.0,), eta_horizon=20, episode_length=60,
                        disturbance_horizons=(20,), oracle=True),
    )


def with_tasks(cfg: PipelineConfig, tasks: tuple[str, ...]) -> PipelineConfig:
    """``cfg`` on other tasks."""
    return replace(cfg, collect=replace(cfg.collect, tasks=tasks))
