"""The corrector MLP ``M(Z, a) -> dZ`` as a torch module, for training (docs/design.md section 5).

Applied to each of the ``L`` tokens of ``Z`` (``[L, D]``) independently, with the same action::

    e  = action_proj(a)                        Linear(A -> Ea), broadcast to every token
    x  = in_proj(concat(z_l, e))               Linear(D + Ea -> W0); z_l first, then e
    for i in 0 .. n-1 (n = len(widths)):
        x = x + blocks.{i}.fc2(SiLU(blocks.{i}.fc1(blocks.{i}.norm(x))))     Linear(Wi -> Wi) twice
        if i < n-1 and widths[i] != widths[i+1]:
            x = SiLU(transitions.{i}.1(transitions.{i}.0(x)))   LayerNorm(Wi), Linear(Wi -> W{i+1})
    dz_l = out_proj(out_norm(x))               Linear(W_last -> D)

``LN(x) = (x - mean(x)) / sqrt(var(x) + eps) * weight + bias`` (biased variance, eps 1e-5) and
``SiLU(x) = x * sigmoid(x)``. There is no dropout and no normaliser: the module predicts raw ``dZ``,
exactly what the Rust core computes from the saved weights.

Transitions: ``transitions`` is a ``ModuleList`` of ``n - 1`` entries; entry ``i`` sits between block
``i`` and block ``i + 1`` and is ``Sequential(LayerNorm, Linear, SiLU)`` where the widths differ,
``Identity`` (no tensors) where they are equal, so the state-dict keys are exactly the tensor names of
docs/design.md section 5 (``transitions.{i}.0.*`` the LayerNorm, ``transitions.{i}.1.*`` the Linear, ``i`` never
renumbered) and the authors' checkpoints map key for key.

On disk (:func:`save_corrector`, read back by ``vla_corrector.Corrector.load`` and
:func:`load_corrector`): ``model.safetensors`` (every tensor f32, little-endian, sorted by name, no
``__metadata__``) and ``config.json`` with the keys ``token_dim, action_dim, action_embed_dim, widths,
k_step, layer_norm_eps`` in that order.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

__all__ = [
    "CONFIG_KEYS",
    "CorrectorNet",
    "expected_tensor_shapes",
    "load_corrector",
    "read_safetensors",
    "save_corrector",
    "write_safetensors",
]

CONFIG_KEYS = ("token_dim", "action_dim", "action_embed_dim", "widths", "k_step", "layer_norm_eps")
"""The keys of ``config.json``, in the order they are written."""

MODEL_FILE = "model.safetensors"
CONFIG_FILE = "config.json"


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < 1:
        raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
    return int(value)


class _Block(nn.Module):
    """Residual block of width ``W``: ``x + fc2(SiLU(fc1(norm(x))))``, ``fc1``/``fc2`` Linear(W -> W)."""

    def __init__(self, width: int, eps: float) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(width, eps=eps)
        self.fc1 = nn.Linear(width, width)
        self.fc2 = nn.Linear(width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = x + self.fc2(nn.functional.silu(self.fc1(self.norm(x))))
        return out


def expected_tensor_shapes(
    token_dim: int, action_dim: int, action_embed_dim: int, widths: Sequence[int]
) -> dict[str, tuple[int, ...]]:
    """Every tensor name of docs/design.md section 5 with its shape (Linear weights ``[out, in]``):
    ``action_proj`` ``[Ea, A]``, ``in_proj`` ``[W0, D + Ea]``, per block ``norm``
    ``[Wi]``, ``fc1``/``fc2`` ``[Wi, Wi]``, per width change ``transitions.{i}.0`` ``[Wi]`` and
    ``transitions.{i}.1`` ``[W{i+1}, Wi]``, ``out_norm`` ``[W_last]``, ``out_proj`` ``[D, W_last]``."""
    d, a, ea = token_dim, action_dim, action_embed_dim
    w = [int(x) for x in widths]
    shapes: dict[str, tuple[int, ...]] = {
        "action_proj.weight": (ea, a),
        "action_proj.bias": (ea,),
        "in_proj.weight": (w[0], d + ea),
        "in_proj.bias": (w[0],),
    }
    for i, wi in enumerate(w):
        shapes[f"blocks.{i}.norm.weight"] = (wi,)
        shapes[f"blocks.{i}.norm.bias"] = (wi,)
        shapes[f"blocks.{i}.fc1.weight"] = (wi, wi)
        shapes[f"blocks.{i}.fc1.bias"] = (wi,)
        shapes[f"blocks.{i}.fc2.weight"] = (wi, wi)
        shapes[f"blocks.{i}.fc2.bias"] = (wi,)
    for i in range(len(w) - 1):
        if w[i] != w[i + 1]:
            shapes[f"transitions.{i}.0.weight"] = (w[i],)
            shapes[f"transitions.{i}.0.bias"] = (w[i],)
            shapes[f"transitions.{i}.1.weight"] = (w[i + 1], w[i])
            shapes[f"transitions.{i}.1.bias"] = (w[i + 1],)
    shapes["out_norm.weight"] = (w[-1],)
    shapes["out_norm.bias"] = (w[-1],)
    shapes["out_proj.weight"] = (d, w[-1])
    shapes["out_proj.bias"] = (d,)
    return shapes


class CorrectorNet(nn.Module):
    """The corrector ``M(Z, a) -> dZ`` of docs/design.md section 5 (module docstring for the formulas).

    Args:
        token_dim: ``D``, the width of one latent token.
        action_dim: ``A``, the number of action dims the corrector sees.
        action_embed_dim: ``Ea`` (the paper: 256).
        widths: block widths ``[W0, ..., W_{n-1}]``, ``n >= 1`` (the paper: ``[2048] * 4``).
        layer_norm_eps: the eps of every LayerNorm (1e-5).

    ``forward(z, a)``: ``z`` ``[L, D]`` with ``a`` ``[A]``, or ``z`` ``[B, L, D]`` with ``a`` ``[B, A]``;
    returns ``dz`` of ``z``'s shape. Parameters are initialised by torch's defaults (seed torch's RNG
    first for a reproducible init).
    """

    def __init__(
        self,
        token_dim: int,
        action_dim: int,
        action_embed_dim: int,
        widths: Sequence[int],
        layer_norm_eps: float = 1e-5,
    ) -> None:
        super().__init__()
        self.token_dim = _positive_int("token_dim", token_dim)
        self.action_dim = _positive_int("action_dim", action_dim)
        self.action_embed_dim = _positive_int("action_embed_dim", action_embed_dim)
        if isinstance(widths, (str, bytes)) or len(widths) < 1:
            raise ValueError(f"widths: expected a non-empty list of integers >= 1, got {widths!r}")
        self.widths = [_positive_int("widths", w) for w in widths]
        eps = float(layer_norm_eps)
        if not (np.isfinite(eps) and eps > 0):
            raise ValueError(f"layer_norm_eps: expected a finite number > 0, got {layer_norm_eps!r}")
        self.layer_norm_eps = eps

        w = self.widths
        self.action_proj = nn.Linear(self.action_dim, self.action_embed_dim)
        self.in_proj = nn.Linear(self.token_dim + self.action_embed_dim, w[0])
        self.blocks = nn.ModuleList([_Block(wi, eps) for wi in w])
        transitions: list[nn.Module] = []
        for i in range(len(w) - 1):
            if w[i] != w[i + 1]:
                transitions.append(nn.Sequential(nn.LayerNorm(w[i], eps=eps), nn.Linear(w[i], w[i + 1]), nn.SiLU()))
            else:
                transitions.append(nn.Identity())
        self.transitions = nn.ModuleList(transitions)
        self.out_norm = nn.LayerNorm(w[-1], eps=eps)
        self.out_proj = nn.Linear(w[-1], self.token_dim)

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """``dz_l = M(z_l, a)`` for every token ``l`` (formulas in the module docstring)."""
        single = z.ndim == 2
        if single:
            z = z.unsqueeze(0)
            if a.ndim == 1:
                a = a.unsqueeze(0)
        if z.ndim != 3 or z.shape[-1] != self.token_dim:
            raise ValueError(f"z: expected [L, {self.token_dim}] or [B, L, {self.token_dim}], got {tuple(z.shape)}")
        if a.ndim != 2 or a.shape[0] != z.shape[0] or a.shape[1] != self.action_dim:
            want = f"[{self.action_dim}]" if single else f"[{z.shape[0]}, {self.action_dim}]"
            raise ValueError(f"a: expected {want}, got {tuple(a.shape)}")
        b, tokens, _ = z.shape
        e = self.action_proj(a).unsqueeze(1).expand(b, tokens, self.action_embed_dim)
        x = self.in_proj(torch.cat([z, e], dim=-1))
        for i, block in enumerate(self.blocks):
            x = block(x)
            if i < len(self.transitions):
                x = self.transitions[i](x)
        dz: torch.Tensor = self.out_proj(self.out_norm(x))
        return dz[0] if single else dz

    def config(self, k_step: int) -> dict[str, Any]:
        """``config.json``'s content: ``token_dim, action_dim, action_embed_dim, widths, k_step,
        layer_norm_eps`` in that order (``k_step`` is the prediction interval ``k`` the monitor needs;
        it does not change the MLP)."""
        return {
            "token_dim": self.token_dim,
            "action_dim": self.action_dim,
            "action_embed_dim": self.action_embed_dim,
            "widths": list(self.widths),
            "k_step": _positive_int("k_step", k_step),
            "layer_norm_eps": self.layer_norm_eps,
        }

    def num_parameters(self) -> int:
        """The parameter count: ``(A+1)Ea + (D+Ea+1)W0 + sum_i [2Wi + 2(Wi^2+Wi)] + sum_{Wi != Wi+1}
        [2Wi + (Wi+1)W{i+1}] + 2W_last + (W_last+1)D``."""
        return sum(p.numel() for p in self.parameters())

    def save(self, out_dir: str | os.PathLike[str], k_step: int) -> Path:
        """Same as :func:`save_corrector` ``(self, out_dir, k_step)``."""
        return save_corrector(self, out_dir, k_step)

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> CorrectorNet:
        """A freshly initialised module with ``config``'s shape (``layer_norm_eps`` defaults to 1e-5)."""
        missing = [k for k in ("token_dim", "action_dim", "action_embed_dim", "widths") if k not in config]
        if missing:
            raise ValueError(f"config: missing key(s) {', '.join(missing)}")
        return cls(
            config["token_dim"],
            config["action_dim"],
            config["action_embed_dim"],
            config["widths"],
            float(config.get("layer_norm_eps", 1e-5)),
        )


# ---------------------------------------------------------------------------------------------
# safetensors, written and read with numpy only (deterministic bytes; no extra dependency)


def write_safetensors(path: str | os.PathLike[str], tensors: Mapping[str, NDArray[Any] | torch.Tensor]) -> None:
    """Writes f32 tensors as a safetensors file: an 8-byte little-endian header length, the header
    JSON (compact, tensors sorted by name, ``data_offsets`` contiguous in that order, no
    ``__metadata__``, padded with spaces to a multiple of 8 bytes), then the little-endian f32 data.
    The same tensors always give the same bytes."""
    arrays: dict[str, NDArray[np.float32]] = {}
    for name, value in tensors.items():
        if isinstance(value, torch.Tensor):
            value = value.detach().to("cpu", torch.float32).contiguous().numpy()
        arrays[name] = np.ascontiguousarray(np.asarray(value, dtype="<f4"))
    header: dict[str, Any] = {}
    blobs: list[bytes] = []
    offset = 0
    for name in sorted(arrays):
        blob = arrays[name].tobytes(order="C")
        header[name] = {"dtype": "F32", "shape": list(arrays[name].shape), "data_offsets": [offset, offset + len(blob)]}
        offset += len(blob)
        blobs.append(blob)
    text = json.dumps(header, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for blob in blobs:
            f.write(blob)


def read_safetensors(path: str | os.PathLike[str]) -> dict[str, NDArray[np.float32]]:
    """Reads a safetensors file of F32 tensors (other dtypes are refused by name) into numpy arrays."""
    data = Path(path).read_bytes()
    if len(data) < 8:
        raise ValueError(f"{path}: not a safetensors file (too short)")
    (n,) = struct.unpack("<Q", data[:8])
    if 8 + n > len(data):
        raise ValueError(f"{path}: not a safetensors file (header length {n} beyond the file)")
    try:
        header = json.loads(data[8 : 8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a safetensors file ({exc})") from None
    body = data[8 + n :]
    out: dict[str, NDArray[np.float32]] = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        if info.get("dtype") != "F32":
            raise ValueError(f"{path}: tensor {name} has dtype {info.get('dtype')}, expected F32")
        begin, end = (int(x) for x in info["data_offsets"])
        shape = tuple(int(s) for s in info["shape"])
        count = int(np.prod(shape, dtype=np.int64))
        if end - begin != 4 * count or end > len(body):
            raise ValueError(f"{path}: tensor {name} has {end - begin} bytes for shape {list(shape)}")
        out[name] = np.frombuffer(body, dtype="<f4", count=count, offset=begin).reshape(shape).astype(np.float32)
    return out


def save_corrector(model: CorrectorNet, out_dir: str | os.PathLike[str], k_step: int) -> Path:
    """Writes ``out_dir/model.safetensors`` (every parameter as f32 under its docs/design.md section 5 name) and
    ``out_dir/config.json`` (``model.config(k_step)``, indented JSON), creating ``out_dir``; returns it.

    The folder loads with ``vla_corrector.Corrector.load(out_dir)`` (the Rust core) and
    :func:`load_corrector`. Non-finite weights are refused (ValueError naming the tensor)."""
    config = model.config(k_step)
    state = {k: v.detach().to("cpu", torch.float32) for k, v in model.state_dict().items()}
    expected = expected_tensor_shapes(model.token_dim, model.action_dim, model.action_embed_dim, model.widths)
    if set(state) != set(expected):
        raise ValueError("state dict keys differ from the tensor names of docs/design.md section 5: "
                         f"{sorted(set(state) ^ set(expected))}")
    for name, tensor in state.items():
        if not bool(torch.isfinite(tensor).all()):
            raise ValueError(f"{name}: non-finite weights, refusing to save")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_safetensors(out / MODEL_FILE, state)
    (out / CONFIG_FILE).write_text(json.dumps(config, indent=2) + "\n", encoding="utf-8")
    return out


def load_corrector(path: str | os.PathLike[str]) -> tuple[CorrectorNet, int]:
    """Reads a folder written by :func:`save_corrector` (or ``fixtures/convert_checkpoint.py``) into a
    :class:`CorrectorNet` in eval mode; returns ``(model, k_step)`` (``k_step`` 1 when absent, as the
    core). Missing, extra or misshaped tensors are refused by name."""
    folder = Path(path)
    try:
        config = json.loads((folder / CONFIG_FILE).read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{folder / CONFIG_FILE}: not JSON ({exc})") from None
    model = CorrectorNet.from_config(config)
    k_step = _positive_int("k_step", config.get("k_step", 1))
    tensors = read_safetensors(folder / MODEL_FILE)
    expected = expected_tensor_shapes(model.token_dim, model.action_dim, model.action_embed_dim, model.widths)
    missing = sorted(set(expected) - set(tensors))
    extra = sorted(set(tensors) - set(expected))
    if missing or extra:
        raise ValueError(f"{folder / MODEL_FILE}: missing tensors {missing}, unexpected tensors {extra}")
    for name, shape in expected.items():
        if tensors[name].shape != shape:
            raise ValueError(f"{folder / MODEL_FILE}: {name} has shape {list(tensors[name].shape)}, expected {list(shape)}")
    model.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in tensors.items()})
    model.eval()
    return model, k_step
