"""Training the corrector ``M(Z_t, a_t) -> Z_{t+k} - Z_t`` on frozen policy latents (the paper's
"Training the External Latent Dynamics Corrector" and its appendix "Corrector Training").

Data. From demonstration episodes, each a sequence of latents ``Z_0 .. Z_{T-1}`` (``(T, L, D)``, the
frozen VLA's visual tokens) and executed actions ``a_0 .. a_{T-1}`` (``(T, A)``), the transitions are::

    (Z_t, a_t, dZ*_t = Z_{t+k} - Z_t)      for every t with t + k < T, within one episode only

(:class:`Transitions`). Train and validation sets are split by episode (:meth:`Transitions.split`), so no
episode contributes to both. :func:`extract_episodes` makes the episodes from a LeRobot dataset by
calling the policy's own latent function on every frame (the same preprocessing as at evaluation).

Objective (per sample, over the flattened ``L*D`` numbers ``p = flat(M(Z_t, a_t))``, ``y = flat(dZ*_t)``)::

    loss = mean_j (p_j - y_j)^2 + beta * (1 - cos(p, y)),   cos(p, y) = <p, y> / (max(|p|, 1e-8) max(|y|, 1e-8))

averaged over the batch (:func:`corrector_loss`): "magnitude matching and directional consistency".
The MSE is the mean over the ``L*D`` elements (``torch.nn.functional.mse_loss``), not the sum, so its
size does not grow with ``L*D``; ``beta`` defaults to 1 (:data:`DEFAULT_BETA` says why).

Optimisation (:func:`train_corrector`, the paper's settings as defaults): AdamW (lr 3e-4, weight decay
1e-4), the learning rate annealed per step by a cosine from ``lr`` to ``min_lr_ratio * lr`` over
``epochs * ceil(N_train / batch_size)`` steps, gradient-norm clipping at 1, 30 epochs of batch 512,
early stopping on the validation loss with patience 5, keeping the best epoch's weights. Deterministic
for a given seed (initialisation and shuffling are seeded; run with one torch thread for bit-equal
results across machines).

There is no input or output normalisation: the corrector predicts raw ``dZ``, exactly what the Rust core
computes from the saved weights (the monitor and OGG compare directions only).
"""

from __future__ import annotations

import copy
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from tqdm.auto import tqdm  # type: ignore[import-untyped]

from vla_corrector.model import CorrectorNet

__all__ = [
    "DEFAULT_BETA",
    "DataError",
    "Episode",
    "Evaluation",
    "FrameDataset",
    "History",
    "TrainingDiverged",
    "Transitions",
    "corrector_loss",
    "cosine_lr",
    "evaluate_corrector",
    "extract_episodes",
    "load_episodes_npz",
    "plot_history",
    "save_episodes_npz",
    "train_corrector",
]

COS_EPS = 1e-8
"""The norm clamp of the cosine (as ``torch.nn.functional.cosine_similarity``)."""

DEFAULT_BETA = 1.0
"""Weight of the direction term ``1 - cos``. With the element-mean MSE, a zero prediction costs
``mean(y^2)`` in MSE and exactly 1 in ``1 - cos``, so ``beta = 1`` weighs the two terms equally for
targets of unit RMS; VLA latents move far less than their own scale over ``k`` steps (RMS of ``dZ``
well below 1), so the direction term dominates, which is what the monitor score ``1 - cos`` and OGG's
loss use (the paper's deployed correctors optimise "a cosine-based training loss"), while the MSE term
still anchors the magnitude and keeps the gradient informative where the cosine is flat."""


class DataError(ValueError):
    """Unusable training data: bad shapes or dtypes, non-finite values, too few episodes."""


class TrainingDiverged(RuntimeError):
    """The training loss became non-finite (lower the learning rate)."""


def _f32(x: Any, what: str) -> NDArray[np.float32]:
    """``x`` (numpy array, torch tensor, nested lists) as a float32 numpy array."""
    if isinstance(x, torch.Tensor):
        if x.is_complex():
            raise DataError(f"{what}: expected real numbers, got {x.dtype}")
        x = x.detach().to("cpu", torch.float32).numpy()
    try:
        arr = np.asarray(x)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{what}: not an array ({exc})") from None
    if arr.dtype.kind not in "fiub":
        raise DataError(f"{what}: expected numbers, got dtype {arr.dtype}")
    return arr.astype(np.float32, copy=False)


# ---------------------------------------------------------------------------------------------
# Episodes and transitions


@dataclass(frozen=True)
class Episode:
    """One demonstration: ``latents`` ``(T, L, D)`` float32 (``Z_t``), ``actions`` ``(T, A)`` float32
    (``a_t``, the action executed at step ``t``), and its ``index`` (e.g. LeRobot's ``episode_index``)."""

    latents: NDArray[np.float32]
    actions: NDArray[np.float32]
    index: int = 0

    def __len__(self) -> int:
        return int(self.latents.shape[0])


class Transitions:
    """The transitions ``(Z_t, a_t, Z_{t+k} - Z_t)`` for every ``t`` with ``t + k < T`` inside each
    episode (episodes with ``T <= k`` frames give none).

    The frames are stored once (``frames_latents`` ``(F, L, D)``, ``frames_actions`` ``(F, A)``, all
    episodes back to back) and a transition is the index of its frame ``t``; the target is computed
    per batch (:meth:`batch`), so a subset (:meth:`subset`, :meth:`split`) shares the frames. Make one
    with :meth:`from_episodes` or :meth:`from_arrays`.
    """

    def __init__(
        self,
        frames_latents: NDArray[np.float32],
        frames_actions: NDArray[np.float32],
        starts: NDArray[np.int64],
        sample_episodes: NDArray[np.int64],
        k: int,
    ) -> None:
        self.frames_latents = frames_latents
        self.frames_actions = frames_actions
        self.starts = starts
        self.sample_episodes = sample_episodes
        self.k = k

    @classmethod
    def from_arrays(cls, latents: ArrayLike, actions: ArrayLike, episode_index: ArrayLike, k: int) -> Transitions:
        """Transitions of frames laid out back to back: ``latents`` ``(F, L, D)``, ``actions``
        ``(F, A)``, ``episode_index`` ``(F,)`` integers; each episode's frames are one contiguous run
        in time order (DataError otherwise). float32 inputs are used without a copy."""
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise DataError(f"k: expected an integer >= 1, got {k!r}")
        k = int(k)
        z = _f32(latents, "latents")
        a = _f32(actions, "actions")
        ep = np.asarray(episode_index)
        if z.ndim != 3 or min(z.shape[1:], default=0) < 1:
            raise DataError(f"latents: expected shape (frames, L, D), got {tuple(z.shape)}")
        if a.ndim != 2 or a.shape[1] < 1:
            raise DataError(f"actions: expected shape (frames, A), got {tuple(a.shape)}")
        if ep.ndim != 1 or ep.dtype.kind not in "iu":
            raise DataError(f"episode_index: expected a 1-D integer array, got shape {tuple(ep.shape)} dtype {ep.dtype}")
        if not (z.shape[0] == a.shape[0] == ep.shape[0]):
            raise DataError(f"frame counts differ: latents {z.shape[0]}, actions {a.shape[0]}, episode_index {ep.shape[0]}")
        if z.shape[0] == 0:
            raise DataError("no frames")
        ep = ep.astype(np.int64)
        cuts = np.flatnonzero(np.diff(ep)) + 1
        run_begin = np.concatenate([[0], cuts]).astype(np.int64)
        run_end = np.concatenate([cuts, [ep.shape[0]]]).astype(np.int64)
        run_ids = ep[run_begin]
        if len(np.unique(run_ids)) != len(run_ids):
            ids, counts = np.unique(run_ids, return_counts=True)
            raise DataError(f"episode_index: the frames of episode {int(ids[counts > 1][0])} are not one contiguous run")
        starts: list[NDArray[np.int64]] = []
        owners: list[NDArray[np.int64]] = []
        for b, e, eid in zip(run_begin, run_end, run_ids):
            if not np.isfinite(z[b:e]).all():
                raise DataError(f"episode {int(eid)}: non-finite latents")
            if not np.isfinite(a[b:e]).all():
                raise DataError(f"episode {int(eid)}: non-finite actions")
            if e - b > k:
                starts.append(np.arange(b, e - k, dtype=np.int64))
                owners.append(np.full(e - b - k, eid, dtype=np.int64))
        if not starts:
            raise DataError(f"no transitions: every episode has at most k = {k} frames")
        return cls(z, a, np.concatenate(starts), np.concatenate(owners), k)

    @classmethod
    def from_episodes(cls, episodes: Iterable[Episode | tuple[ArrayLike, ArrayLike]], k: int) -> Transitions:
        """Transitions of ``episodes`` (:class:`Episode` objects, or ``(latents, actions)`` pairs whose
        index is their position): every ``(Z_t, a_t, Z_{t+k} - Z_t)`` with ``t + k < T`` of each
        episode. All episodes must share ``L``, ``D`` and ``A``; indices must be unique."""
        lat: list[NDArray[np.float32]] = []
        act: list[NDArray[np.float32]] = []
        ids: list[NDArray[np.int64]] = []
        seen: set[int] = set()
        for pos, item in enumerate(episodes):
            raw_z: ArrayLike
            raw_a: ArrayLike
            if isinstance(item, Episode):
                raw_z, raw_a, index = item.latents, item.actions, int(item.index)
            else:
                raw_z, raw_a, index = item[0], item[1], pos
            z = _f32(raw_z, f"episode {index}: latents")
            a = _f32(raw_a, f"episode {index}: actions")
            if index in seen:
                raise DataError(f"episode index {index} appears twice")
            seen.add(index)
            if z.ndim != 3 or a.ndim != 2 or z.shape[0] != a.shape[0]:
                raise DataError(
                    f"episode {index}: expected latents (T, L, D) and actions (T, A), got {tuple(z.shape)} and {tuple(a.shape)}"
                )
            if lat and (z.shape[1:] != lat[0].shape[1:] or a.shape[1] != act[0].shape[1]):
                raise DataError(
                    f"episode {index}: latents (T, {', '.join(map(str, z.shape[1:]))}) and actions (T, {a.shape[1]}) do not match "
                    f"the first episode's (T, {', '.join(map(str, lat[0].shape[1:]))}) and (T, {act[0].shape[1]})"
                )
            lat.append(z)
            act.append(a)
            ids.append(np.full(z.shape[0], index, dtype=np.int64))
        if not lat:
            raise DataError("no episodes")
        return cls.from_arrays(np.concatenate(lat), np.concatenate(act), np.concatenate(ids), k)

    def __len__(self) -> int:
        return int(self.starts.shape[0])

    @property
    def tokens(self) -> int:
        """``L``, the number of latent tokens."""
        return int(self.frames_latents.shape[1])

    @property
    def token_dim(self) -> int:
        """``D``, the width of a token."""
        return int(self.frames_latents.shape[2])

    @property
    def action_dim(self) -> int:
        """``A``, the action dims the corrector sees."""
        return int(self.frames_actions.shape[1])

    @property
    def episodes(self) -> list[int]:
        """The indices of the episodes that have transitions here, sorted."""
        return [int(e) for e in np.unique(self.sample_episodes)]

    def batch(self, idx: ArrayLike) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
        """Transitions ``idx``: ``(Z_t (B, L, D), a_t (B, A), Z_{t+k} - Z_t (B, L, D))``, float32 copies."""
        t = self.starts[np.asarray(idx, dtype=np.int64)]
        z = np.ascontiguousarray(self.frames_latents[t])
        dz = np.ascontiguousarray(self.frames_latents[t + self.k]) - z
        return z, np.ascontiguousarray(self.frames_actions[t]), dz

    def subset(self, episodes: Iterable[int]) -> Transitions:
        """The transitions of the given episode indices (sharing the frames)."""
        keep = np.isin(self.sample_episodes, np.asarray(list(episodes), dtype=np.int64))
        return Transitions(self.frames_latents, self.frames_actions, self.starts[keep], self.sample_episodes[keep], self.k)

    def split(self, val_fraction: float = 0.1, seed: int = 0) -> tuple[Transitions, Transitions]:
        """``(train, val)`` by episode: ``n_val = min(n - 1, max(1, round(val_fraction * n)))`` of the
        ``n`` episodes that have transitions, drawn by a permutation seeded with ``seed``; no episode is
        in both. DataError for fewer than 2 such episodes or ``val_fraction`` outside ``(0, 1)``."""
        if not (isinstance(val_fraction, (int, float)) and 0.0 < float(val_fraction) < 1.0):
            raise DataError(f"val_fraction: expected a number in (0, 1), got {val_fraction!r}")
        ids = np.asarray(self.episodes, dtype=np.int64)
        n = len(ids)
        if n < 2:
            raise DataError(
                f"too few episodes for a train/validation split: {n} episode(s) with more than k = {self.k} frames, need at least 2"
            )
        n_val = min(n - 1, max(1, round(float(val_fraction) * n)))
        order = np.random.default_rng(seed).permutation(n)
        val_ids = ids[order[:n_val]]
        train_ids = ids[order[n_val:]]
        return self.subset(train_ids.tolist()), self.subset(val_ids.tolist())


# ---------------------------------------------------------------------------------------------
# Episodes from a LeRobot dataset, and the npz episode format


class FrameDataset(Protocol):
    """What :func:`extract_episodes` needs of a dataset: ``len()`` and ``ds[i]`` -> a frame dict with
    ``episode_index``, ``frame_index`` and the action key (a ``LeRobotDataset`` is one; if it has
    ``hf_dataset``, those two columns are read from it without decoding any frame)."""

    def __len__(self) -> int: ...

    def __getitem__(self, idx: int, /) -> Any: ...


def _as_int(x: Any) -> int:
    if isinstance(x, torch.Tensor):
        return int(x.item())
    return int(np.asarray(x).item())


def _frame_positions(dataset: FrameDataset) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
    """``(episode_index, frame_index)`` per row, read from ``dataset.hf_dataset`` when it has one."""
    hf = getattr(dataset, "hf_dataset", None)
    if hf is None or not hasattr(hf, "with_format"):
        return None
    plain = hf.with_format(None)
    try:
        ep = np.asarray(list(plain["episode_index"]), dtype=np.int64)
        fr = np.asarray(list(plain["frame_index"]), dtype=np.int64)
    except KeyError:
        return None
    if ep.shape != (len(dataset),) or fr.shape != ep.shape:
        return None
    return ep, fr


def _default_action(action_key: str) -> Callable[[Mapping[str, Any]], Any]:
    def action(frame: Mapping[str, Any]) -> Any:
        if action_key not in frame:
            raise DataError(f"the frames have no {action_key!r} (keys: {', '.join(sorted(map(str, frame)))})")
        return frame[action_key]

    return action


def extract_episodes(
    dataset: FrameDataset,
    latents_fn: Callable[[Mapping[str, Any]], Any],
    action_key: str = "action",
    episodes: Sequence[int] | None = None,
    progress: bool = True,
    action_fn: Callable[[Mapping[str, Any]], Any] | None = None,
) -> list[Episode]:
    """The episodes of a LeRobot dataset as latents and actions, frame by frame::

        Z_t = latents_fn(frame_t)        (L, D) float32, e.g. the policy adapter's ``latents(obs)``
        a_t = action_fn(frame_t)         (A,), default ``frame_t[action_key]`` as float32

    ``frame`` is the dataset item (``dataset[i]``, a dict with the keys the policy's preprocessor takes:
    images ``(C, H, W)`` float in [0, 1], ``observation.state``, ``task``, ...), so the latents come out
    of the same preprocessing as at evaluation. ``latents_fn`` runs under ``torch.no_grad``; it may return
    a numpy array or a tensor. The actions must be in the space the monitor and OGG will see at run time
    (for a flow-matching policy: its normalised action space, so pass the policy's normaliser as
    ``action_fn``).

    ``episodes`` selects episode indices (default: all, in dataset order). Frames are ordered by
    ``frame_index`` within an episode, which must be consecutive. Returns one :class:`Episode` per episode,
    ``index`` = its ``episode_index``. Shape changes between frames, non-finite values, 2-D actions (a
    dataset opened with ``delta_timestamps``) and missing episodes are DataError.
    """
    get_action = action_fn if action_fn is not None else _default_action(action_key)
    known = _frame_positions(dataset)
    wanted = None if episodes is None else {int(e) for e in episodes}
    rows: NDArray[np.int64]
    if known is not None:
        ep_col, _ = known
        rows = np.arange(len(dataset), dtype=np.int64)
        if wanted is not None:
            rows = rows[np.isin(ep_col, np.asarray(sorted(wanted), dtype=np.int64))]
    else:
        rows = np.arange(len(dataset), dtype=np.int64)

    frames: dict[int, list[tuple[int, NDArray[np.float32], NDArray[np.float32]]]] = {}
    shape_z: tuple[int, ...] | None = None
    shape_a: tuple[int, ...] | None = None
    with torch.no_grad(), tqdm(total=len(rows), desc="latents", unit="frame", disable=not progress) as bar:
        for row in rows:
            item = dataset[int(row)]
            ep = _as_int(item["episode_index"])
            if wanted is not None and ep not in wanted:
                bar.update(1)
                continue
            fi = _as_int(item["frame_index"])
            z = _f32(latents_fn(item), f"latents of episode {ep} frame {fi}")
            a = _f32(get_action(item), f"action of episode {ep} frame {fi}")
            if z.ndim != 2:
                raise DataError(f"latents of episode {ep} frame {fi}: expected shape (L, D), got {tuple(z.shape)}")
            if a.ndim != 1:
                raise DataError(
                    f"action of episode {ep} frame {fi}: expected shape (A,), got {tuple(a.shape)} "
                    "(open the dataset without delta_timestamps)"
                )
            if shape_z is None:
                shape_z, shape_a = z.shape, a.shape
            elif z.shape != shape_z or a.shape != shape_a:
                raise DataError(
                    f"episode {ep} frame {fi}: latents {tuple(z.shape)} / action {tuple(a.shape)}, "
                    f"but the first frame had {shape_z} / {shape_a}"
                )
            if not (np.isfinite(z).all() and np.isfinite(a).all()):
                raise DataError(f"episode {ep} frame {fi}: non-finite latents or action")
            frames.setdefault(ep, []).append((fi, z.copy(), a.copy()))
            bar.update(1)

    if wanted is not None:
        absent = sorted(wanted - set(frames))
        if absent:
            raise DataError(f"episodes not in the dataset: {absent}")
    out: list[Episode] = []
    for ep, items in frames.items():
        items.sort(key=lambda x: x[0])
        index = np.asarray([x[0] for x in items])
        if np.any(np.diff(index) != 1):
            raise DataError(f"episode {ep}: frame_index is not consecutive ({index[0]}..{index[-1]}, {len(index)} frames)")
        out.append(Episode(np.stack([x[1] for x in items]), np.stack([x[2] for x in items]), ep))
    if not out:
        raise DataError("no frames extracted")
    return out


def save_episodes_npz(path: str | os.PathLike[str], episodes: Sequence[Episode]) -> None:
    """Writes the episode file format read by :func:`load_episodes_npz` and ``vlac train-corrector
    --transitions``: an uncompressed ``.npz`` with

    - ``latents`` ``(F, L, D)`` float32: every episode's ``Z_t``, episodes back to back, in time order;
    - ``actions`` ``(F, A)`` float32: the executed ``a_t`` of the same frames;
    - ``episode_index`` ``(F,)`` int64: the episode of each frame (each episode one contiguous run).
    """
    if not episodes:
        raise DataError("no episodes to save")
    np.savez(
        path,
        latents=np.concatenate([e.latents for e in episodes]).astype(np.float32, copy=False),
        actions=np.concatenate([e.actions for e in episodes]).astype(np.float32, copy=False),
        episode_index=np.concatenate([np.full(len(e), e.index, dtype=np.int64) for e in episodes]),
    )


def load_episodes_npz(path: str | os.PathLike[str]) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.int64]]:
    """Reads the ``.npz`` of :func:`save_episodes_npz`: ``(latents (F, L, D), actions (F, A),
    episode_index (F,))`` (float16/float64 latents and actions are cast to float32). Missing arrays are
    DataError; pass the result to :meth:`Transitions.from_arrays`, which checks the shapes."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in ("latents", "actions", "episode_index") if k not in npz.files]
            if missing:
                raise DataError(f"{path}: missing array(s) {', '.join(missing)} (has: {', '.join(npz.files) or 'none'})")
            latents, actions, episode_index = npz["latents"], npz["actions"], npz["episode_index"]
    except (OSError, ValueError) as exc:
        if isinstance(exc, DataError):
            raise
        raise DataError(f"{path}: not a readable .npz file ({exc})") from None
    if episode_index.dtype.kind not in "iu":
        raise DataError(f"{path}: episode_index must be integers, got dtype {episode_index.dtype}")
    return _f32(latents, "latents"), _f32(actions, "actions"), episode_index.astype(np.int64, copy=False)


# ---------------------------------------------------------------------------------------------
# Loss, evaluation, training


def corrector_loss(pred: torch.Tensor, target: torch.Tensor, beta: float = DEFAULT_BETA) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(loss, mse, cos)`` of a batch ``pred``, ``target`` ``(B, L, D)``, per sample over the
    flattened ``L*D`` numbers ``p``, ``y``::

        mse_i = mean_j (p_j - y_j)^2
        cos_i = <p, y> / (max(|p|, 1e-8) * max(|y|, 1e-8))
        loss  = mean_i [mse_i + beta * (1 - cos_i)]

    ``mse`` and ``cos`` are the per-sample values, shape ``(B,)``, still attached to the autograd graph."""
    p = pred.reshape(pred.shape[0], -1)
    y = target.reshape(target.shape[0], -1)
    mse = (p - y).pow(2).mean(dim=1)
    cos = torch.nn.functional.cosine_similarity(p, y, dim=1, eps=COS_EPS)
    loss = (mse + beta * (1.0 - cos)).mean()
    return loss, mse, cos


@dataclass(frozen=True)
class Evaluation:
    """Means over ``n`` samples: ``loss`` (``mse + beta * (1 - cos)``), ``mse``, ``cos``."""

    loss: float
    mse: float
    cos: float
    n: int


def evaluate_corrector(
    model: CorrectorNet,
    data: Transitions,
    beta: float = DEFAULT_BETA,
    batch_size: int = 1024,
    device: str | torch.device = "cpu",
) -> Evaluation:
    """The model's mean loss, MSE and cosine (:func:`corrector_loss`) over all of ``data``, in eval
    mode without gradients (the model's train/eval mode is restored)."""
    was_training = model.training
    model.eval()
    mse_sum = cos_sum = 0.0
    n = len(data)
    with torch.no_grad():
        for begin in range(0, n, batch_size):
            z, a, dz = (torch.from_numpy(x).to(device) for x in data.batch(np.arange(begin, min(n, begin + batch_size))))
            _, mse, cos = corrector_loss(model(z, a), dz, beta)
            mse_sum += float(mse.double().sum())
            cos_sum += float(cos.double().sum())
    model.train(was_training)
    m = max(n, 1)
    return Evaluation((mse_sum + beta * (n - cos_sum)) / m, mse_sum / m, cos_sum / m, n)


@dataclass
class History:
    """What :func:`train_corrector` did, one entry per epoch run (``epoch`` counts from 1):
    ``train_loss``/``train_cos`` (sample means over the epoch, while training), ``val_loss``,
    ``val_mse``, ``val_cos`` (after the epoch), ``lr`` (of the epoch's last step), ``seconds`` (wall
    time of the epoch incl. validation); ``initial_val_*`` before any step; ``best_epoch`` (the epoch
    whose weights were kept, lowest ``val_loss``), ``stopped_early``, ``total_seconds``, and
    ``settings`` (hyper-parameters and data sizes)."""

    epoch: list[int] = field(default_factory=list)
    train_loss: list[float] = field(default_factory=list)
    train_cos: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    val_mse: list[float] = field(default_factory=list)
    val_cos: list[float] = field(default_factory=list)
    lr: list[float] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    initial_val_loss: float = float("nan")
    initial_val_mse: float = float("nan")
    initial_val_cos: float = float("nan")
    best_epoch: int = 0
    stopped_early: bool = False
    total_seconds: float = 0.0
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def best_val_loss(self) -> float:
        """``val_loss`` of the best epoch (nan before any epoch)."""
        return self.val_loss[self.best_epoch - 1] if self.best_epoch else float("nan")

    @property
    def best_val_cos(self) -> float:
        """``val_cos`` of the best epoch (nan before any epoch)."""
        return self.val_cos[self.best_epoch - 1] if self.best_epoch else float("nan")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every field plus ``best_val_loss`` and ``best_val_cos``."""
        d = asdict(self)
        d["best_val_loss"] = self.best_val_loss
        d["best_val_cos"] = self.best_val_cos
        return d

    def save_json(self, path: str | os.PathLike[str]) -> None:
        """Writes :meth:`to_dict` as indented JSON (non-finite numbers as ``NaN``/``Infinity``)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> History:
        """The inverse of :meth:`to_dict` (derived keys are ignored)."""
        names = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in d.items() if k in names})


def _check_positive(name: str, value: float, integer: bool = False, allow_zero: bool = False) -> None:
    ok = isinstance(value, (int, np.integer)) if integer else isinstance(value, (int, float, np.floating, np.integer))
    if isinstance(value, bool) or not ok or not math.isfinite(float(value)) or (value < 0 if allow_zero else value <= 0):
        kind = "an integer" if integer else "a finite number"
        raise ValueError(f"{name}: expected {kind} {'>= 0' if allow_zero else '> 0'}, got {value!r}")


def cosine_lr(step: int, total_steps: int, lr: float, min_lr: float) -> float:
    """``lr_s = min_lr + (lr - min_lr) * (1 + cos(pi * s / S)) / 2`` for step ``s`` of ``S`` (the
    per-step form of ``torch.optim.lr_scheduler.CosineAnnealingLR(T_max=S, eta_min=min_lr)``)."""
    return min_lr + (lr - min_lr) * 0.5 * (1.0 + math.cos(math.pi * step / max(total_steps, 1)))


def train_corrector(
    train: Transitions,
    val: Transitions,
    *,
    widths: Sequence[int],
    action_embed_dim: int,
    k_step: int | None = None,
    epochs: int = 30,
    batch_size: int = 512,
    eval_batch_size: int | None = None,
    lr: float = 3e-4,
    weight_decay: float = 1e-4,
    min_lr_ratio: float = 0.01,
    beta: float = DEFAULT_BETA,
    grad_clip: float | None = 1.0,
    patience: int | None = 5,
    seed: int = 0,
    layer_norm_eps: float = 1e-5,
    device: str | torch.device = "cpu",
    progress: bool = True,
) -> tuple[CorrectorNet, History]:
    """Trains a :class:`CorrectorNet` (``D``, ``A`` from ``train``; ``widths``, ``action_embed_dim``)
    to predict ``Z_{t+k} - Z_t`` from ``(Z_t, a_t)``; returns ``(model in eval mode, history)``.

    Per epoch: the training transitions in a fresh permutation (numpy ``default_rng(seed)``), batches of
    ``batch_size`` (the last one smaller), ``steps = epochs * ceil(N_train / batch_size)`` steps in all;
    each step minimises ``loss = mean_i [mse_i + beta * (1 - cos_i)]`` (:func:`corrector_loss`) with
    AdamW(``lr``, ``weight_decay``), gradient norm clipped to ``grad_clip`` (None: off) and learning
    rate :func:`cosine_lr` from ``lr`` down to ``min_lr_ratio * lr``. After each epoch the validation
    loss is computed; the weights of the epoch with the lowest one are kept, and training stops after
    ``patience`` epochs without a strictly lower one (None: never). The initialisation is torch's default
    drawn from ``torch.manual_seed(seed)`` (the global RNG is restored afterwards): the same seed, data and
    thread count give the same weights.

    ``k_step``, when given, must equal ``train.k`` (it is recorded for ``config.json``). Non-finite
    training loss raises TrainingDiverged; bad settings raise ValueError, mismatched data DataError.
    """
    if len(train) == 0 or len(val) == 0:
        raise DataError(f"empty data: {len(train)} training and {len(val)} validation transitions")
    if train.k != val.k:
        raise DataError(f"train has k = {train.k} but val has k = {val.k}")
    if (train.tokens, train.token_dim, train.action_dim) != (val.tokens, val.token_dim, val.action_dim):
        raise DataError(
            f"train (L, D, A) = {(train.tokens, train.token_dim, train.action_dim)} differs from val "
            f"{(val.tokens, val.token_dim, val.action_dim)}"
        )
    if k_step is not None and k_step != train.k:
        raise DataError(f"k_step = {k_step} but the transitions were made with k = {train.k}")
    _check_positive("epochs", epochs, integer=True)
    _check_positive("batch_size", batch_size, integer=True)
    if eval_batch_size is not None:
        _check_positive("eval_batch_size", eval_batch_size, integer=True)
    _check_positive("lr", lr)
    _check_positive("weight_decay", weight_decay, allow_zero=True)
    _check_positive("min_lr_ratio", min_lr_ratio, allow_zero=True)
    _check_positive("beta", beta, allow_zero=True)
    if grad_clip is not None:
        _check_positive("grad_clip", grad_clip)
    if patience is not None:
        _check_positive("patience", patience, integer=True)
    eval_bs = eval_batch_size or batch_size

    began = time.perf_counter()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = CorrectorNet(train.token_dim, train.action_dim, action_embed_dim, widths, layer_norm_eps)
    model.to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    n = len(train)
    steps_per_epoch = math.ceil(n / batch_size)
    total_steps = epochs * steps_per_epoch
    min_lr = min_lr_ratio * lr
    rng = np.random.default_rng(seed)

    history = History(
        settings={
            "token_dim": train.token_dim,
            "tokens": train.tokens,
            "action_dim": train.action_dim,
            "action_embed_dim": int(action_embed_dim),
            "widths": [int(w) for w in widths],
            "k_step": train.k,
            "parameters": model.num_parameters(),
            "epochs": epochs,
            "batch_size": batch_size,
            "eval_batch_size": eval_bs,
            "lr": lr,
            "weight_decay": weight_decay,
            "min_lr_ratio": min_lr_ratio,
            "beta": beta,
            "grad_clip": grad_clip,
            "patience": patience,
            "seed": seed,
            "n_train": n,
            "n_val": len(val),
            "train_episodes": train.episodes,
            "val_episodes": val.episodes,
            "steps_per_epoch": steps_per_epoch,
            "device": str(device),
        }
    )
    initial = evaluate_corrector(model, val, beta, eval_bs, device)
    history.initial_val_loss, history.initial_val_mse, history.initial_val_cos = initial.loss, initial.mse, initial.cos

    best_state: dict[str, torch.Tensor] | None = None
    best_loss = math.inf
    bad_epochs = 0
    step = 0
    with tqdm(total=epochs, desc="corrector", unit="epoch", disable=not progress) as epoch_bar:
        for epoch in range(1, epochs + 1):
            t0 = time.perf_counter()
            model.train()
            order = rng.permutation(n)
            loss_sum = cos_sum = 0.0
            current_lr = lr
            with tqdm(total=steps_per_epoch, desc=f"epoch {epoch}", unit="step", leave=False, disable=not progress) as bar:
                for begin in range(0, n, batch_size):
                    idx = order[begin : begin + batch_size]
                    z, a, dz = (torch.from_numpy(x).to(device) for x in train.batch(idx))
                    current_lr = cosine_lr(step, total_steps, lr, min_lr)
                    for group in optimizer.param_groups:
                        group["lr"] = current_lr
                    loss, _, cos = corrector_loss(model(z, a), dz, beta)
                    if not bool(torch.isfinite(loss)):
                        raise TrainingDiverged(f"non-finite training loss at epoch {epoch}, step {step}; lower the learning rate")
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()  # type: ignore[no-untyped-call]
                    if grad_clip is not None:
                        torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
                    optimizer.step()
                    step += 1
                    loss_sum += float(loss.detach()) * len(idx)
                    cos_sum += float(cos.detach().double().sum())
                    bar.update(1)
            ev = evaluate_corrector(model, val, beta, eval_bs, device)
            history.epoch.append(epoch)
            history.train_loss.append(loss_sum / n)
            history.train_cos.append(cos_sum / n)
            history.val_loss.append(ev.loss)
            history.val_mse.append(ev.mse)
            history.val_cos.append(ev.cos)
            history.lr.append(current_lr)
            history.seconds.append(time.perf_counter() - t0)
            if ev.loss < best_loss:
                best_loss = ev.loss
                history.best_epoch = epoch
                best_state = copy.deepcopy(model.state_dict())
                bad_epochs = 0
            else:
                bad_epochs += 1
            epoch_bar.set_postfix(train=f"{loss_sum / n:.4g}", val=f"{ev.loss:.4g}", cos=f"{ev.cos:.3f}", best=history.best_epoch)
            epoch_bar.update(1)
            if patience is not None and bad_epochs >= patience:
                history.stopped_early = epoch < epochs
                break
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    history.total_seconds = time.perf_counter() - began
    return model, history


# ---------------------------------------------------------------------------------------------
# Plot


def plot_history(history: History, path: str | os.PathLike[str]) -> None:
    """A PNG of the run: left, training and validation loss per epoch (log scale when it spans more than
    20x; epoch 0 is the validation loss before training), the best epoch marked; right, the validation cosine per
    epoch (epoch 0 likewise). Drawn with matplotlib's Agg canvas directly (no pyplot, no global backend
    change)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    fig = Figure(figsize=(10, 4), layout="constrained")
    FigureCanvasAgg(fig)
    ax_loss, ax_cos = fig.subplots(1, 2)
    epochs = [0, *history.epoch]
    ax_loss.plot(history.epoch, history.train_loss, "o-", ms=3, label="train")
    ax_loss.plot(epochs, [history.initial_val_loss, *history.val_loss], "s-", ms=3, label="validation")
    ax_cos.plot(epochs, [history.initial_val_cos, *history.val_cos], "s-", ms=3, color="C1", label="validation")
    if history.train_cos:
        ax_cos.plot(history.epoch, history.train_cos, "o-", ms=3, color="C0", alpha=0.6, label="train")
    if history.best_epoch:
        for ax, value in ((ax_loss, history.best_val_loss), (ax_cos, history.best_val_cos)):
            ax.axvline(history.best_epoch, color="0.5", ls="--", lw=1)
            ax.plot([history.best_epoch], [value], "*", ms=12, color="C3", label=f"best (epoch {history.best_epoch})")
    values = [v for v in [*history.train_loss, history.initial_val_loss, *history.val_loss] if math.isfinite(v)]
    if values and min(values) > 0 and max(values) > 20 * min(values):
        ax_loss.set_yscale("log")
    beta = history.settings.get("beta", "?")
    ax_loss.set(xlabel="epoch", ylabel=f"loss = MSE + {beta} (1 - cos)", title="corrector loss")
    ax_cos.set(xlabel="epoch", ylabel="mean cos(dZ_hat, dZ)", title="direction")
    for ax in (ax_loss, ax_cos):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.savefig(os.fspath(path), dpi=110)
