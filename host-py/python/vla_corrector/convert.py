"""Convert an authors' corrector checkpoint (``best_*.pt``) into ``model.safetensors`` + ``config.json``.

The authors' training script saves ``torch.save({"state_dict": ..., "model_cfg": ..., "train_cfg": ...})``
(plus, for ``best_mse_model.pt`` / ``best_cosine_model.pt``, ``best_metric``, ``best_metric_value``,
``best_epoch``). ``model_cfg`` is their ``SiglipMLPConfig`` as a dict: ``token_dim``, ``action_dim``,
``action_embed_dim``, ``dropout``, ``scale`` ("4m" | "20m" | "100m" | "custom") and ``custom_widths``;
the block widths follow from ``scale`` (4m: [1024]*3, 20m: [2048]*4, 100m: [4096]*6, custom:
custom_widths). ``k_step`` lives in ``train_cfg``.

The converter is tolerant about where things are:
  * the state dict under ``state_dict``, ``model_state_dict``, ``model`` or the whole file being a
    state dict; ``module.`` (DDP / DataParallel) and ``_orig_mod.`` (torch.compile) prefixes stripped;
  * widths from ``widths``, ``hidden_dims``, ``layer_widths``, ``hidden_widths`` or ``scale`` +
    ``custom_widths``; model keys looked up in ``model_cfg``, then ``train_cfg["model"]``, then
    ``train_cfg``; ``k_step`` in ``model_cfg`` or ``train_cfg``; ``layer_norm_eps`` (or ``ln_eps``)
    defaults to 1e-5 (torch's LayerNorm default, which the authors never change);
  * a key that no config has is inferred from the tensor shapes (and said so on stderr); command-line
    overrides (--k-step etc.) win over everything.
It is strict about the tensors: a missing tensor, an unexpected one, a wrong shape against the
config, a non-floating dtype or a non-finite value is an error naming the key. Tensors are cast to
f32 and written with tensor names exactly as docs/design.md section 5 (Linear weights [out, in]).

Usage:  vlac convert best_model.pt OUT_DIR [--k-step K] [--unsafe-full-load]
        (or ``python fixtures/convert_checkpoint.py``, which runs this module without the package installed)

``vla_corrector.Corrector.load("best_model.pt")`` converts in memory through :func:`to_safetensors`. This
module needs only torch and the standard library, so that it also runs from its file alone.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any, Mapping

import json
import struct
import zipfile
from typing import Sequence

import torch

SCALE_WIDTHS = {"4m": [1024] * 3, "20m": [2048] * 4, "100m": [4096] * 6}
WIDTH_KEYS = ("widths", "hidden_dims", "layer_widths", "hidden_widths")
KEY_ALIASES = {
    "token_dim": ("token_dim", "d_dim", "latent_dim"),
    "action_dim": ("action_dim",),
    "action_embed_dim": ("action_embed_dim", "action_emb_dim", "a_embed_dim"),
    "k_step": ("k_step",),
    "layer_norm_eps": ("layer_norm_eps", "ln_eps", "norm_eps"),
}
STRIP_PREFIXES = ("module.", "_orig_mod.")


def expected_shapes(token_dim: int, action_dim: int, action_embed_dim: int, widths: Sequence[int]) -> dict[str, tuple[int, ...]]:
    """Every tensor name of docs/design.md section 5 with its shape (Linear weights ``[out, in]``)."""
    d, a, ea, w = int(token_dim), int(action_dim), int(action_embed_dim), [int(x) for x in widths]
    s: dict[str, tuple[int, ...]] = {"action_proj.weight": (ea, a), "action_proj.bias": (ea,),
                                     "in_proj.weight": (w[0], d + ea), "in_proj.bias": (w[0],)}
    for i, wi in enumerate(w):
        for part in ("norm.weight", "norm.bias", "fc1.bias", "fc2.bias"):
            s[f"blocks.{i}.{part}"] = (wi,)
        s[f"blocks.{i}.fc1.weight"] = (wi, wi)
        s[f"blocks.{i}.fc2.weight"] = (wi, wi)
        if i + 1 < len(w) and w[i + 1] != wi:
            s[f"transitions.{i}.0.weight"] = (wi,)
            s[f"transitions.{i}.0.bias"] = (wi,)
            s[f"transitions.{i}.1.weight"] = (w[i + 1], wi)
            s[f"transitions.{i}.1.bias"] = (w[i + 1],)
    s.update({"out_norm.weight": (w[-1],), "out_norm.bias": (w[-1],), "out_proj.weight": (d, w[-1]), "out_proj.bias": (d,)})
    return s


def config_json_text(cfg: Mapping[str, Any]) -> str:
    """``config.json`` as the core reads it: token_dim, action_dim, action_embed_dim, widths, k_step,
    layer_norm_eps, in that order."""
    out: dict[str, Any] = {key: int(cfg[key]) for key in ("token_dim", "action_dim", "action_embed_dim")}
    out["widths"] = [int(w) for w in cfg["widths"]]
    out["k_step"] = int(cfg["k_step"])
    out["layer_norm_eps"] = float(cfg["layer_norm_eps"])
    return json.dumps(out, indent=2) + "\n"


def safetensors_bytes(tensors: Mapping[str, torch.Tensor]) -> bytes:
    """f32 tensors as safetensors bytes, deterministic: compact header JSON with the tensors in sorted
    name order, data contiguous in that order, header padded with spaces to a multiple of 8 bytes."""
    header: dict[str, object] = {}
    blobs = []
    off = 0
    for k in sorted(tensors):
        t = tensors[k].detach().to("cpu", torch.float32).contiguous()
        b = t.numpy().astype("<f4", copy=False).tobytes(order="C")
        header[k] = {"dtype": "F32", "shape": list(t.shape), "data_offsets": [off, off + len(b)]}
        off += len(b)
        blobs.append(b)
    h = json.dumps(header, separators=(",", ":")).encode("utf-8")
    h += b" " * ((8 - len(h) % 8) % 8)
    return struct.pack("<Q", len(h)) + h + b"".join(blobs)


class ConversionError(ValueError):
    """A checkpoint that cannot be converted; the message names the offending key."""


def _as_dict(x: Any) -> dict[str, Any] | None:
    if x is None:
        return None
    if isinstance(x, Mapping):
        return dict(x)
    if hasattr(x, "__dict__"):  # a dataclass/namespace pickled as an object (full load only)
        return dict(vars(x))
    return None


def extract_state_dict(ckpt: Any) -> dict[str, torch.Tensor]:
    if isinstance(ckpt, Mapping):
        for k in ("state_dict", "model_state_dict", "model"):
            if k in ckpt and isinstance(ckpt[k], Mapping):
                sd = dict(ckpt[k])
                break
        else:
            if ckpt and all(isinstance(v, torch.Tensor) for v in ckpt.values()):
                sd = dict(ckpt)
            else:
                raise ConversionError(
                    "no state dict in checkpoint: expected a key 'state_dict' (or 'model_state_dict' / 'model'), "
                    f"top-level keys are {sorted(map(str, ckpt.keys()))}"
                )
    else:
        raise ConversionError(f"checkpoint is a {type(ckpt).__name__}, expected a dict")
    out: dict[str, torch.Tensor] = {}
    for k, v in sd.items():
        name = str(k)
        changed = True
        while changed:
            changed = False
            for p in STRIP_PREFIXES:
                if name.startswith(p):
                    name, changed = name[len(p):], True
        if not isinstance(v, torch.Tensor):
            raise ConversionError(f"state dict entry '{k}' is a {type(v).__name__}, not a tensor")
        if name in out:
            raise ConversionError(f"state dict has '{name}' twice (after stripping prefixes from '{k}')")
        out[name] = v
    return out


def _lookup(sources: list[tuple[str, dict[str, Any]]], aliases: tuple[str, ...]) -> tuple[Any, str] | None:
    for where, d in sources:
        for a in aliases:
            if a in d and d[a] is not None:
                return d[a], f"{where}.{a}"
    return None


def _widths_from(sources: list[tuple[str, dict[str, Any]]]) -> tuple[list[int], str] | None:
    for where, d in sources:
        for k in WIDTH_KEYS:
            if k in d and d[k] is not None:
                return [int(w) for w in d[k]], f"{where}.{k}"
        if "scale" in d and d["scale"] is not None:
            scale = str(getattr(d["scale"], "value", d["scale"])).lower()
            if scale.startswith("modelscale."):
                scale = scale.split(".", 1)[1]
            if scale in SCALE_WIDTHS:
                return list(SCALE_WIDTHS[scale]), f"{where}.scale={scale}"
            if scale == "custom":
                if d.get("custom_widths") is None:
                    raise ConversionError(f"{where}.scale is 'custom' but {where}.custom_widths is missing")
                return [int(w) for w in d["custom_widths"]], f"{where}.custom_widths"
            raise ConversionError(f"{where}.scale has an unknown value {d['scale']!r} (expected 4m, 20m, 100m or custom)")
    return None


def infer_from_shapes(sd: Mapping[str, torch.Tensor]) -> dict[str, Any]:
    """What the tensor shapes say (used only for keys that no config holds)."""
    got: dict[str, Any] = {}
    if "out_proj.weight" in sd and sd["out_proj.weight"].ndim == 2:
        got["token_dim"] = int(sd["out_proj.weight"].shape[0])
    if "action_proj.weight" in sd and sd["action_proj.weight"].ndim == 2:
        got["action_embed_dim"] = int(sd["action_proj.weight"].shape[0])
        got["action_dim"] = int(sd["action_proj.weight"].shape[1])
    widths = []
    i = 0
    while f"blocks.{i}.fc1.weight" in sd:
        widths.append(int(sd[f"blocks.{i}.fc1.weight"].shape[0]))
        i += 1
    if widths:
        got["widths"] = widths
    return got


def resolve_config(ckpt: Mapping[str, Any], sd: Mapping[str, torch.Tensor], overrides: Mapping[str, Any] | None = None,
                   notes: list[str] | None = None) -> dict[str, Any]:
    notes = notes if notes is not None else []
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    model_cfg = _as_dict(ckpt.get("model_cfg")) or _as_dict(ckpt.get("config")) or {}
    train_cfg = _as_dict(ckpt.get("train_cfg")) or {}
    nested = _as_dict(train_cfg.get("model")) or {}
    sources = [("model_cfg", model_cfg), ("train_cfg.model", nested), ("train_cfg", train_cfg)]

    for where, d in sources:
        mt = d.get("model_type")
        if mt is not None:
            mt = str(getattr(mt, "value", mt)).lower().split(".")[-1]
            if mt != "mlp":
                raise ConversionError(f"{where}.model_type is {mt!r}: only the residual MLP corrector ('mlp') is supported")
    for where, d in sources:
        hw = d.get("h_window")
        if hw is not None and int(hw) != 1:
            raise ConversionError(f"{where}.h_window is {hw}: the MLP corrector takes a single frame (h_window 1)")

    inferred = infer_from_shapes(sd)
    cfg: dict[str, Any] = {}
    for key in ("token_dim", "action_dim", "action_embed_dim", "k_step", "layer_norm_eps"):
        if key in overrides:
            cfg[key] = overrides[key]
            continue
        hit = _lookup(sources, KEY_ALIASES[key])
        if hit is not None:
            cfg[key] = hit[0]
        elif key == "layer_norm_eps":
            cfg[key] = 1e-5
        elif key == "k_step":
            raise ConversionError("k_step is in neither model_cfg nor train_cfg: pass --k-step")
        elif key in inferred:
            cfg[key] = inferred[key]
            notes.append(f"{key} not in the checkpoint's config; inferred {inferred[key]} from the tensor shapes")
        else:
            raise ConversionError(f"{key} is not in the checkpoint's config and cannot be inferred (tensor missing)")
    if "widths" in overrides:
        cfg["widths"] = [int(w) for w in overrides["widths"]]
    else:
        hit = _widths_from(sources)
        if hit is not None:
            cfg["widths"] = hit[0]
        elif "widths" in inferred:
            cfg["widths"] = inferred["widths"]
            notes.append(f"widths not in the checkpoint's config; inferred {inferred['widths']} from the tensor shapes")
        else:
            raise ConversionError("widths are not in the checkpoint's config (widths / hidden_dims / scale) and cannot be inferred")
    for key in ("token_dim", "action_dim", "action_embed_dim", "k_step"):
        try:
            cfg[key] = int(cfg[key])
        except (TypeError, ValueError):
            raise ConversionError(f"config value {key}={cfg[key]!r} is not an integer") from None
        if cfg[key] < 1:
            raise ConversionError(f"config value {key}={cfg[key]} must be >= 1")
    cfg["layer_norm_eps"] = float(cfg["layer_norm_eps"])
    if not cfg["widths"] or min(cfg["widths"]) < 1:
        raise ConversionError(f"widths={cfg['widths']} must be a non-empty list of positive ints")
    return cfg


def check_tensors(sd: Mapping[str, torch.Tensor], cfg: Mapping[str, Any]) -> dict[str, torch.Tensor]:
    exp = expected_shapes(cfg["token_dim"], cfg["action_dim"], cfg["action_embed_dim"], cfg["widths"])
    missing = [k for k in exp if k not in sd]
    unexpected = sorted(k for k in sd if k not in exp)
    if missing:
        raise ConversionError(
            f"missing tensor '{missing[0]}' (expected shape {list(exp[missing[0]])})"
            + (f" and {len(missing) - 1} more: {missing[1:]}" if len(missing) > 1 else "")
            + f"; config {dict(cfg)}"
        )
    if unexpected:
        raise ConversionError(
            f"unexpected tensor '{unexpected[0]}' (shape {list(sd[unexpected[0]].shape)})"
            + (f" and {len(unexpected) - 1} more: {unexpected[1:]}" if len(unexpected) > 1 else "")
            + f"; config {dict(cfg)}"
        )
    out: dict[str, torch.Tensor] = {}
    for k, shape in exp.items():
        t = sd[k]
        if tuple(t.shape) != shape:
            raise ConversionError(f"tensor '{k}' has shape {list(t.shape)}, expected {list(shape)} for config {dict(cfg)}")
        if not t.is_floating_point():
            raise ConversionError(f"tensor '{k}' has dtype {t.dtype}, expected a floating-point tensor")
        t32 = t.detach().to("cpu", torch.float32).contiguous()
        if not bool(torch.isfinite(t32).all()):
            raise ConversionError(f"tensor '{k}' has non-finite values")
        out[k] = t32
    return out


ZIP_MAGICS = (b"PK\x03\x04", b"PK\x05\x06")
"""The first bytes of a zip archive (``torch.save``'s format since torch 1.6, and ``numpy.savez``'s)."""


def describe_file(path: str | os.PathLike[str]) -> str:
    """What the file at ``path`` is, from its first bytes, for an error message: ``"a zip archive"``,
    ``"a pickle"``, ``"a numpy .npy array"``, ``"a safetensors file"``, ``"an empty file"``, ``"text
    starting 'hello'"`` or ``"binary data starting 00 01 02 03"``. ``OSError`` when it cannot be read."""
    with open(path, "rb") as f:
        head = f.read(64)
    if not head:
        return "an empty file"
    if head.startswith(ZIP_MAGICS):
        return "a zip archive"
    if head[0] == 0x80 and len(head) > 1 and 2 <= head[1] <= 5:
        return "a pickle"
    if head.startswith(b"\x93NUMPY"):
        return "a numpy .npy array"
    if len(head) > 8 and head[8:9] == b"{" and struct.unpack("<Q", head[:8])[0] > 0:
        return "a safetensors file"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        text = "\0"  # a cut multi-byte character is rare beside binary data
    if not all(c.isprintable() or c in "\n\r\t" for c in text):
        return "binary data starting " + " ".join(f"{b:02x}" for b in head[:8])
    first = text.splitlines()[0] if text.strip() else text
    return f"text starting {first[:40]!r}"


def _check_torch_zip(path: str | os.PathLike[str]) -> None:
    """``ConversionError`` unless the zip archive at ``path`` is one of ``torch.save`` (it holds a
    ``data.pkl``): an ``.npz`` or any other zip is named as what it is."""
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except zipfile.BadZipFile as e:
        raise ConversionError(f"{path} is a damaged zip archive ({e}), not a torch checkpoint") from None
    if not any(n == "data.pkl" or n.endswith("/data.pkl") for n in names):
        shown = ", ".join(names[:5]) + (", ..." if len(names) > 5 else "")
        raise ConversionError(
            f"{path} is a zip archive of {shown or 'nothing'}, not a torch checkpoint (torch.save writes a "
            "zip holding data.pkl)"
        )


def load_checkpoint(path: str | os.PathLike[str], unsafe_full_load: bool = False) -> Any:
    """``torch.load`` of the checkpoint at ``path`` (``weights_only`` unless ``unsafe_full_load``).

    ``FileNotFoundError`` (an ``OSError``) when there is no such file; ``ConversionError`` saying what
    the file is when it is not a ``torch.save`` file (a zip archive or a legacy pickle), and when
    ``torch.load`` fails on one (then, and only then, pointing at ``--unsafe-full-load``)."""
    if not Path(path).is_file():
        what = "is a folder, not a checkpoint file" if Path(path).is_dir() else "no such file"
        raise FileNotFoundError(f"{path}: {what}")
    kind = describe_file(path)
    if kind not in ("a zip archive", "a pickle"):
        raise ConversionError(
            f"{path} is {kind}, not a torch checkpoint: expected the file of torch.save (a zip archive, or a "
            "pickle from torch < 1.6) holding state_dict, model_cfg and train_cfg"
        )
    if kind == "a zip archive":
        _check_torch_zip(path)
    try:
        return torch.load(str(path), map_location="cpu", weights_only=not unsafe_full_load)
    except Exception as e:  # noqa: BLE001
        if unsafe_full_load:
            raise
        raise ConversionError(
            f"could not load {path} ({kind}) with torch.load(weights_only=True): {e}. If the file comes from a "
            "source you trust and pickles other objects, rerun with --unsafe-full-load"
        ) from e


def convert_dict(ckpt: Any, overrides: Mapping[str, Any] | None = None, notes: list[str] | None = None) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(f32 tensors by their docs/design.md section 5 names, config) from a loaded checkpoint object."""
    sd = extract_state_dict(ckpt)
    cfg = resolve_config(ckpt if isinstance(ckpt, Mapping) else {}, sd, overrides, notes)
    return check_tensors(sd, cfg), cfg


def to_safetensors(path: str | os.PathLike[str], overrides: Mapping[str, Any] | None = None,
                   unsafe_full_load: bool = False, notes: list[str] | None = None) -> tuple[bytes, str]:
    """``(model.safetensors bytes, config.json text)`` of the checkpoint at ``path``, in memory."""
    tensors, cfg = convert_dict(load_checkpoint(path, unsafe_full_load), overrides, notes)
    return safetensors_bytes(tensors), config_json_text(cfg)


def convert(path: str | os.PathLike[str], out_dir: str | os.PathLike[str], overrides: Mapping[str, Any] | None = None,
            unsafe_full_load: bool = False, notes: list[str] | None = None) -> dict[str, Any]:
    """Convert ``path`` into ``out_dir/model.safetensors`` and ``out_dir/config.json``; returns the config."""
    tensors, cfg = convert_dict(load_checkpoint(path, unsafe_full_load), overrides, notes)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "model.safetensors").write_bytes(safetensors_bytes(tensors))
    (out / "config.json").write_text(config_json_text(cfg))
    return cfg


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The converter's options (shared by ``vlac convert`` and ``fixtures/convert_checkpoint.py``)."""
    ap.add_argument("checkpoint", help="best_*.pt (torch.save'd dict with state_dict, model_cfg, train_cfg)")
    ap.add_argument("out_dir", help="directory for model.safetensors and config.json")
    ap.add_argument("--k-step", type=int, default=None, help="supply or override k_step (the prediction interval)")
    ap.add_argument("--token-dim", type=int, default=None, help="supply or override D")
    ap.add_argument("--action-dim", type=int, default=None, help="supply or override A")
    ap.add_argument("--action-embed-dim", type=int, default=None, help="supply or override Ea")
    ap.add_argument("--widths", type=int, nargs="+", default=None, help="supply or override the block widths")
    ap.add_argument("--layer-norm-eps", type=float, default=None, help="supply or override the LayerNorm eps")
    ap.add_argument("--unsafe-full-load", action="store_true",
                    help="torch.load with weights_only=False (runs pickled code: trusted files only)")


def run(args: argparse.Namespace, prog: str = "convert") -> int:
    """Converts as ``args`` say; notes and errors on stderr as ``PROG: note|error: ...``; 0, or 2 for a
    checkpoint that cannot be converted."""
    overrides = {
        "k_step": args.k_step, "token_dim": args.token_dim, "action_dim": args.action_dim,
        "action_embed_dim": args.action_embed_dim, "widths": args.widths, "layer_norm_eps": args.layer_norm_eps,
    }
    notes: list[str] = []
    try:
        cfg = convert(args.checkpoint, args.out_dir, overrides, args.unsafe_full_load, notes)
    except (ConversionError, OSError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    for n in notes:
        print(f"{prog}: note: {n}", file=sys.stderr)
    print(f"wrote {Path(args.out_dir) / 'model.safetensors'} and config.json: {cfg}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """The converter as a script."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
