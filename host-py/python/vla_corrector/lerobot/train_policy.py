"""Training a tiny LeRobot flow-matching policy from scratch on a LeRobotDataset, on the CPU.

The loop is LeRobot's own (``lerobot_train.update_policy``): a batch of dataset items with the action
chunk of ``chunk_size`` steps (``delta_timestamps`` from the policy config, padded past an episode's end
with ``action_is_pad``), the policy's preprocessor, ``loss, _ = policy.forward(batch)`` (flow matching:
``x_t = t * noise + (1 - t) * actions``, target ``noise - actions``), AdamW, gradient clipping, a
linear warm-up then cosine decay. The normalization statistics are the dataset's (``meta.stats``), so
the policy works in the same normalized action space at training, at evaluation and for the corrector.

A trained policy is a folder: ``policy.safetensors`` (the weights), ``spec.json`` (how to rebuild the
tiny architecture, :class:`PolicySpec`), ``stats.json`` (the normalization statistics) and
``history.json`` (loss per step). :func:`load_policy` rebuilds it offline.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from vla_corrector.lerobot.tiny import TinyPolicy, tiny_smolvla

#: The policy kinds :class:`PolicySpec` can rebuild.
KINDS = ("smolvla",)


@dataclass(frozen=True)
class PolicySpec:
    """The tiny architecture of a trained policy: everything :func:`tiny_smolvla` needs to rebuild it.

    ``image_keys`` in the dataset's camera order, ``image_shape`` ``(3, H, W)``, ``state_dim`` /
    ``action_dim`` the dataset's, ``chunk_size`` ``C``, ``num_steps`` ``N`` (denoising steps),
    ``vision_width`` / ``text_width`` (the latents' ``D``) / ``patch_size`` of the tiny SmolVLM;
    ``train_vlm``: train the VLM (vision tower, connector, text layers) with the action expert.
    SmolVLA's defaults (``freeze_vision_encoder``, ``train_expert_only``) train the expert alone,
    which suits a pretrained VLM; the tiny VLM is random, so frozen it stays a random feature map.
    """

    kind: str
    image_keys: tuple[str, ...]
    image_shape: tuple[int, int, int]
    state_dim: int
    action_dim: int
    chunk_size: int = 50
    num_steps: int = 10
    vision_width: int = 64
    text_width: int = 64
    patch_size: int = 8
    max_state_dim: int = 8
    max_action_dim: int = 8
    train_vlm: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind: expected one of {KINDS}, got {self.kind!r}")
        for name in ("state_dim", "action_dim", "chunk_size", "num_steps", "vision_width", "text_width"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)!r}")

    def build(self, stats: Mapping[str, Mapping[str, torch.Tensor]], workdir: Path, seed: int = 0) -> TinyPolicy:
        """The policy with random weights (drawn after ``torch.manual_seed(seed)``) and its pipelines
        over ``stats``; the tiny VLM's files go to ``workdir``."""
        return tiny_smolvla(
            image_keys=self.image_keys, image_shape=self.image_shape, state_dim=self.state_dim,
            action_dim=self.action_dim, chunk_size=self.chunk_size, num_steps=self.num_steps,
            max_state_dim=self.max_state_dim, max_action_dim=self.max_action_dim, dataset_stats=stats,
            workdir=workdir, seed=seed, vision_width=self.vision_width, text_width=self.text_width,
            patch_size=self.patch_size, freeze_vision_encoder=not self.train_vlm,
            train_expert_only=not self.train_vlm,
        )

    def to_json(self) -> str:
        """``spec.json``."""
        return json.dumps(asdict(self), indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str) -> PolicySpec:
        """The spec of ``spec.json``."""
        raw = json.loads(text)
        raw["image_keys"] = tuple(raw["image_keys"])
        raw["image_shape"] = tuple(raw["image_shape"])
        return cls(**raw)


@dataclass
class PolicyHistory:
    """Loss per optimizer step, the learning rate per step, and the wall time."""

    loss: list[float] = field(default_factory=list)
    lr: list[float] = field(default_factory=list)
    seconds: float = 0.0
    #: The auxiliary scene loss per step (:class:`SceneHead`; empty without it). ``loss`` holds the
    #: flow-matching loss alone, so runs with and without the head compare.
    aux_loss: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """For ``history.json``."""
        out: dict[str, Any] = {"loss": self.loss, "lr": self.lr, "seconds": self.seconds}
        if self.aux_loss:
            out["aux_loss"] = self.aux_loss
        return out


class SceneHead(torch.nn.Module):
    """An auxiliary linear head that reads scene coordinates from the policy's image tokens.

    ``y_hat = W vec(E) + b`` with ``E = embed_image(img)`` (``(L, D)``, the tokens the latents ``Z_t``
    are ``sqrt(D)`` times; :func:`vla_corrector.lerobot.latents.smolvla_image_tokens`) and ``y`` the
    normalized ``observation.state`` entries ``dims`` (for example the object's and the goal's xyz).
    Its loss ``weight * mean((y_hat - y)^2)`` is added to the flow-matching loss while the VLM trains,
    so the vision tower must make those coordinates linearly readable from the tokens the monitor
    watches; the policy itself never uses the head (it is saved beside it, ``scene_head.safetensors``).
    """

    def __init__(self, tokens: int, width: int, dims: tuple[int, ...], weight: float) -> None:
        super().__init__()
        if not dims or weight <= 0.0:
            raise ValueError(f"SceneHead: expected state dims and a positive weight, got {dims!r} and {weight!r}")
        self.dims = dims
        self.weight = float(weight)
        self.linear = torch.nn.Linear(tokens * width, len(dims))

    def loss(self, policy: Any, batch: Mapping[str, Any]) -> torch.Tensor:
        """``mean((y_hat - y)^2)`` over the batch and the dims (unweighted), with gradients into the VLM."""
        images, masks = policy.prepare_images(batch)
        vlm = policy.model.vlm_with_expert
        tokens = torch.cat([vlm.embed_image(img) for img, m in zip(images, masks, strict=True) if bool(m.all())], dim=1)
        target = batch["observation.state"][:, list(self.dims)].to(tokens.dtype)
        return torch.nn.functional.mse_loss(self.linear(tokens.flatten(1)), target)


def dataset_stats(meta_stats: Mapping[str, Mapping[str, Any]], keys: tuple[str, ...]) -> dict[str, dict[str, torch.Tensor]]:
    """The normalization statistics of ``keys`` from a dataset's ``meta.stats``, as float32 tensors."""
    out: dict[str, dict[str, torch.Tensor]] = {}
    for key in keys:
        if key not in meta_stats:
            raise ValueError(f"the dataset has no statistics for {key!r} (it has {sorted(meta_stats)})")
        out[key] = {
            name: torch.as_tensor(value, dtype=torch.float32).reshape(-1)
            for name, value in meta_stats[key].items()
            if name in ("mean", "std", "min", "max", "q01", "q99")
        }
    return out


class InMemoryChunks(torch.utils.data.Dataset):  # type: ignore[type-arg]  # torch's Dataset is generic
    """A ``LeRobotDataset`` opened with ``delta_timestamps``, held in memory: the same items, read once.

    LeRobot 0.6.1 reads a delta-timestamp window as ``hf_dataset[key][indices]``, which materializes
    the whole column on every item (about 30 ms an item on 10k frames, 97% of a training step's time on
    this CPU). Here each row is read once (images decoded once) and each windowed column is stacked
    once; an item is then its row, the window ``column[q]`` with
    ``q_j = clamp(i + delta_j, episode_from, episode_to - 1)`` and ``<key>_is_pad`` where
    ``i + delta_j`` falls outside the episode, and the task text: LeRobot's ``DatasetReader.get_item``.

    ``check`` items (spread over the dataset) are compared with the dataset's own ``__getitem__`` at
    construction, key for key with ``torch.equal``; a difference raises ``ValueError``. Video datasets
    and image transforms are refused (their items would not be the rows).
    """

    def __init__(self, dataset: Any, check: int = 16) -> None:
        reader = dataset._ensure_reader()
        if reader.hf_dataset is None:
            reader.load_and_activate()
        if dataset.meta.video_keys:
            raise ValueError(f"InMemoryChunks: video features {dataset.meta.video_keys} are not supported")
        if reader._image_transforms is not None:
            raise ValueError("InMemoryChunks: image transforms are not supported (they are random per item)")
        if reader._absolute_to_relative_idx is not None:
            raise ValueError("InMemoryChunks: an episode-filtered dataset is not supported")
        hf = reader.hf_dataset
        self.meta = dataset.meta
        self._deltas: dict[str, list[int]] = dict(reader.delta_indices or {})
        self._rows = [hf[i] for i in range(len(hf))]
        self._windows = {key: torch.stack(list(hf[key])) for key in self._deltas}
        self._episodes = {int(e["episode_index"]): (int(e["dataset_from_index"]), int(e["dataset_to_index"]))
                          for e in self.meta.episodes}
        self._tasks = [str(name) for name in self.meta.tasks.index]
        for i in torch.linspace(0, len(self) - 1, min(check, len(self))).round().long().tolist():
            mine, theirs = self[i], dataset[i]
            same = mine.keys() == theirs.keys() and all(
                torch.equal(v, theirs[k]) if isinstance(v, torch.Tensor) else v == theirs[k] for k, v in mine.items())
            if not same:
                raise ValueError(f"InMemoryChunks: item {i} differs from the dataset's own")

    def __len__(self) -> int:
        return len(self._rows)

    def __getitem__(self, idx: int) -> dict[str, Any]:
        item = dict(self._rows[idx])
        start, end = self._episodes[int(item["episode_index"])]
        here = int(item["index"])
        for key, deltas in self._deltas.items():
            item[f"{key}_is_pad"] = torch.BoolTensor([(here + d < start) | (here + d >= end) for d in deltas])
            item[key] = self._windows[key][[max(start, min(end - 1, here + d)) for d in deltas]]
        item["task"] = self._tasks[int(item["task_index"])]
        return item


def cosine_with_warmup(step: int, total: int, warmup: int, floor: float = 0.05) -> float:
    """The learning-rate factor at ``step``: ``step / warmup`` during the warm-up, then
    ``floor + (1 - floor) (1 + cos(pi p)) / 2`` with ``p`` the fraction of the rest done."""
    if step < warmup:
        return (step + 1) / warmup
    p = (step - warmup) / max(1, total - warmup)
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * min(1.0, p)))


def train_policy(
    dataset: Any,
    spec: PolicySpec,
    out_dir: str | Path,
    *,
    steps: int = 2000,
    batch_size: int = 32,
    lr: float = 1e-3,
    weight_decay: float = 1e-4,
    grad_clip: float = 10.0,
    warmup: int = 100,
    seed: int = 0,
    progress: bool = True,
    scene_dims: tuple[int, ...] = (),
    scene_weight: float = 0.0,
) -> tuple[TinyPolicy, PolicyHistory]:
    """Trains ``spec``'s policy on ``dataset`` (a ``LeRobotDataset`` opened with
    :func:`action_chunk_timestamps`) for ``steps`` optimizer steps and saves it to ``out_dir``.

    With ``scene_weight > 0`` a :class:`SceneHead` on the state entries ``scene_dims`` trains with it
    (the loss is ``flow + scene_weight * scene``); it needs ``spec.train_vlm``, since a frozen VLM
    cannot learn to show the scene.

    Deterministic for a seed on one thread: the weights, the batch order and the flow-matching noise
    all come from generators seeded from ``seed``."""
    from torch.utils.data import DataLoader
    from tqdm import tqdm  # type: ignore[import-untyped]

    if steps < 1 or batch_size < 1:
        raise ValueError("steps and batch_size must be >= 1")
    if scene_weight < 0.0 or (scene_weight > 0.0 and not spec.train_vlm):
        raise ValueError(f"scene_weight: expected >= 0, and > 0 only with train_vlm, got {scene_weight!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stats = dataset_stats(dataset.meta.stats, ("observation.state", "action"))
    tiny = spec.build(stats, out / "vlm", seed=seed)
    policy = tiny.policy
    policy.train()
    head: SceneHead | None = None
    params = list(policy.parameters())
    if scene_weight > 0.0:
        bad = [d for d in scene_dims if not 0 <= d < spec.state_dim]
        if bad:
            raise ValueError(f"scene_dims: expected indices below the state size {spec.state_dim}, got {bad}")
        with torch.no_grad():  # the tokens' shape per camera, (1, L, D)
            shape = policy.model.vlm_with_expert.embed_image(torch.zeros(1, *spec.image_shape)).shape
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed + 2)
            head = SceneHead(len(spec.image_keys) * shape[1], shape[2], tuple(scene_dims), scene_weight)
        params += list(head.parameters())
    optimizer = torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: cosine_with_warmup(s, steps, warmup))
    loader_gen = torch.Generator().manual_seed(seed)
    loader = DataLoader(InMemoryChunks(dataset), batch_size=batch_size, shuffle=True, drop_last=False, generator=loader_gen,
                        num_workers=0)
    history = PolicyHistory()
    began = time.perf_counter()
    # disable=None: tqdm's own rule, a bar only on a terminal (none written into a log file).
    bar = tqdm(total=steps, desc="train-policy", unit="step", disable=None if progress else True)
    step = 0
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed + 1)
        while step < steps:
            for raw in loader:
                batch = tiny.preprocessor(raw)
                loss, _ = policy.forward(batch)
                total = loss
                if head is not None:
                    aux = head.loss(policy, batch)
                    total = loss + head.weight * aux
                    history.aux_loss.append(float(aux.item()))
                if not torch.isfinite(total):
                    raise FloatingPointError(f"train-policy: the loss is {total.item()} at step {step}")
                optimizer.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(params, grad_clip)
                optimizer.step()
                history.loss.append(float(loss.item()))
                history.lr.append(float(scheduler.get_last_lr()[0]))
                scheduler.step()
                step += 1
                bar.update(1)
                bar.set_postfix(loss=f"{history.loss[-1]:.4f}")
                if step >= steps:
                    break
    bar.close()
    history.seconds = time.perf_counter() - began
    policy.eval()
    save_policy(tiny, spec, stats, out, history)
    if head is not None:
        from safetensors.torch import save_model

        save_model(head, str(out / "scene_head.safetensors"))
    return tiny, history


def action_chunk_timestamps(spec: PolicySpec, fps: float) -> dict[str, list[float]]:
    """``delta_timestamps`` for a dataset that trains ``spec``: the action chunk ``a_t .. a_{t+C-1}``."""
    return {"action": [i / fps for i in range(spec.chunk_size)]}


def save_policy(
    tiny: TinyPolicy,
    spec: PolicySpec,
    stats: Mapping[str, Mapping[str, torch.Tensor]],
    out_dir: Path,
    history: PolicyHistory | None = None,
) -> None:
    """Writes ``policy.safetensors``, ``spec.json``, ``stats.json`` (and ``history.json``) to ``out_dir``."""
    from safetensors.torch import save_model

    out_dir.mkdir(parents=True, exist_ok=True)
    save_model(tiny.policy, str(out_dir / "policy.safetensors"))
    (out_dir / "spec.json").write_text(spec.to_json())
    plain = {k: {n: v.tolist() for n, v in d.items()} for k, d in stats.items()}
    (out_dir / "stats.json").write_text(json.dumps(plain, indent=1) + "\n")
    if history is not None:
        (out_dir / "history.json").write_text(json.dumps(history.to_dict()) + "\n")


def load_policy(folder: str | Path, workdir: str | Path | None = None) -> TinyPolicy:
    """The policy :func:`train_policy` saved in ``folder`` (evaluation mode), rebuilt offline; the tiny
    VLM's files go to ``workdir`` (default ``folder/vlm``)."""
    from safetensors.torch import load_model

    path = Path(folder)
    for name in ("policy.safetensors", "spec.json", "stats.json"):
        if not (path / name).is_file():
            raise FileNotFoundError(f"{path / name}: not a trained policy folder (train_policy writes it)")
    spec = PolicySpec.from_json((path / "spec.json").read_text())
    raw = json.loads((path / "stats.json").read_text())
    stats = {k: {n: torch.tensor(v, dtype=torch.float32) for n, v in d.items()} for k, d in raw.items()}
    tiny = spec.build(stats, Path(workdir) if workdir is not None else path / "vlm")
    load_model(tiny.policy, str(path / "policy.safetensors"))
    tiny.policy.eval()
    return tiny
