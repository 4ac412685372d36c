"""Readers of the golden files in ``fixtures/golden`` (formats: ``fixtures/TRACE_FORMAT.md`` and
``fixtures/CORRECTOR_GOLDEN.md``), with numpy only."""

import json
import math
import struct
from pathlib import Path

import numpy as np

import vla_corrector as vc

GOLDEN = Path(__file__).resolve().parents[2] / "fixtures" / "golden"

CONFIG_KEYS = [
    "window", "lambda_on", "lambda_off", "mad_scale", "mad_min", "floor", "min_scores", "warmup_threshold",
    "ewma_alpha", "window_includes_current", "clip_history_in_alert", "counter_rule", "trigger_margin",
    "patience", "jump_trigger", "reset_steps", "cooldown", "hard_margin", "hard_steps",
]
#: The 20th key, present only in traces whose motion floor is on.
FLOOR_KEY = "motion_floor"


def trace_config(tokens):
    """The ``DetectorConfig`` of a trace's ``config`` line (its tokens after ``config``)."""
    pairs = list(zip(tokens[0::2], tokens[1::2]))
    v = dict(pairs)
    assert [k for k, _ in pairs] == CONFIG_KEYS + ([FLOOR_KEY] if FLOOR_KEY in v else [])
    hard_steps = int(v["hard_steps"])
    return vc.DetectorConfig(
        window=int(v["window"]),
        lambda_on=float(v["lambda_on"]),
        lambda_off=float(v["lambda_off"]),
        mad_scale=float(v["mad_scale"]),
        mad_min=float(v["mad_min"]),
        floor=float(v["floor"]),
        min_scores=int(v["min_scores"]),
        warmup_threshold=float(v["warmup_threshold"]),
        ewma_alpha=float(v["ewma_alpha"]),
        window_includes_current=v["window_includes_current"] == "1",
        clip_history_in_alert=v["clip_history_in_alert"] == "1",
        counter_rule=v["counter_rule"],
        trigger_margin=float(v["trigger_margin"]),
        patience=int(v["patience"]),
        jump_trigger=float(v["jump_trigger"]),  # inf = off
        reset_steps=int(v["reset_steps"]),
        cooldown=int(v["cooldown"]),
        hard_retrigger=(float(v["hard_margin"]), hard_steps) if hard_steps > 0 else None,
        motion_floor=float(v[FLOOR_KEY]) if FLOOR_KEY in v else None,
    )


def read_trace(path):
    """``(header, steps)``: header has ``kind``, ``preset``, ``config``, ``dims``; each step is a dict
    with the input (``s`` or ``z``/``a``/``p``), ``r`` (the report tokens) or ``x`` (the error kind),
    ``g`` (the guidance target) and ``n`` (the norms tokens, traces with a motion floor) when present."""
    lines = [l.split() for l in Path(path).read_text().splitlines() if l.strip() and not l.lstrip().startswith("#")]
    assert lines[0] == ["vlac-trace", "1"]
    it = iter(lines[1:])
    header = {"kind": next(it)[1], "name": next(it)[1]}
    config_line = next(it)
    assert config_line[0] == "config"
    header["config"] = trace_config(config_line[1:])
    header["preset"] = next(it)[1]
    header["dims"] = [int(t) for t in next(it)[1:]] if header["kind"] == "monitor" else None
    count = int(next(it)[1])
    steps = []
    for line in it:
        tag, rest = line[0], line[1:]
        if tag in ("s", "z"):
            steps.append({})
        if tag == "s":
            steps[-1]["s"] = None if rest[0] == "u" else float(rest[0])
        elif tag in ("z", "a", "p", "g"):
            steps[-1][tag] = np.array([float(t) for t in rest], dtype=np.float32)
        elif tag in ("r", "n"):
            steps[-1][tag] = rest
        elif tag == "x":
            steps[-1]["x"] = rest[0]
        else:
            raise AssertionError(f"{path}: unknown record {tag}")
    assert len(steps) == count
    return header, steps


def traces(kind):
    """Every golden trace of ``kind`` (``detector`` or ``monitor``), sorted by file name."""
    out = [(p,) + read_trace(p) for p in sorted((GOLDEN / "monitor").glob("*.trace"))]
    out = [t for t in out if t[1]["kind"] == kind]
    assert out, f"no {kind} traces"
    return out


def close(a, b, tol):
    """Equal within ``tol``, NaN equal to NaN, inf equal to inf."""
    return (math.isnan(a) and math.isnan(b)) or a == b or abs(a - b) <= tol


def check_report(where, got, want, tol):
    """Compares a ``Report`` with the tokens of an ``r`` line, as ``core/tests/golden.rs`` does."""
    e_in, e, t_on, t_off, c, state, event = want
    if e_in == "u":
        assert got.score is None, f"{where}: score {got.score} vs undefined"
    else:
        assert got.score is not None and close(got.score, float(e_in), tol), f"{where}: E {got.score} vs {e_in}"
    smoothed = math.nan if got.smoothed is None else got.smoothed
    assert close(smoothed, float(e), tol), f"{where}: e {smoothed} vs {e}"
    assert close(got.t_on, float(t_on), tol), f"{where}: T_on {got.t_on} vs {t_on}"
    assert close(got.t_off, float(t_off), tol), f"{where}: T_off {got.t_off} vs {t_off}"
    assert (got.counter, got.state, got.event) == (int(c), state, event), f"{where}: {got!r} vs {want}"


def check_norms(where, got, want, floor):
    """Compares a monitor ``Report``'s norms with the tokens of an ``n`` line (1e-12 relative), and that
    the step was cut (``score`` None with both norms under ``floor``) exactly when the line says ``still``."""
    nu, nv, still = want
    if nu == "u":
        assert got.motion_norm is None and got.prediction_norm is None, f"{where}: norms before t = k"
        return
    for name, value, token in (("|u|", got.motion_norm, nu), ("|v|", got.prediction_norm, nv)):
        want_value = float(token)
        assert value is not None and close(value, want_value, 1e-12 * abs(want_value)), f"{where}: {name} {value} vs {token}"
    cut = got.score is None and got.motion_norm < floor and got.prediction_norm < floor
    assert cut == (still == "still"), f"{where}: cut {cut} vs {still}"


def read_safetensors(path):
    """``{name: float32 array}`` of a safetensors file (little-endian F32 tensors only)."""
    raw = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    data = raw[8 + n :]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        assert info["dtype"] == "F32", name
        start, end = info["data_offsets"]
        out[name] = np.frombuffer(data[start:end], dtype="<f4").reshape(info["shape"]).astype(np.float32)
    return out


def rel_err(got, want):
    """``max |got - want| / max |want|``, the golden tolerance measure."""
    got, want = np.asarray(got, dtype=np.float64), np.asarray(want, dtype=np.float64)
    return float(np.max(np.abs(got - want)) / max(float(np.max(np.abs(want))), 1e-30))


def corrector_index():
    """``fixtures/golden/corrector/index.json``."""
    return json.loads((GOLDEN / "corrector" / "index.json").read_text())
