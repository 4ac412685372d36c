"""On-disk stage caching for the MetaWorld pipeline: small, explicit, stdlib only.

A stage is a function ``fn(out_dir) -> summary`` plus its inputs: JSON-able parameters and the
fingerprints of the upstream stages it reads.  The inputs are hashed into a key::

    key = sha256(canonical_json({"stage", "version", "params", "upstream"}))[:16]

and the outputs live in ``<workdir>/<stage>/<key>/``.  A finished run has a ``done.json`` there
(stage, key, inputs, fingerprint, summary, wall time, start/end, machine line).

* Same inputs again: nothing runs; ``[stage] cached <dir>`` is printed and the stored result returned.
* Any changed input (a parameter, an upstream fingerprint, the stage's code ``version``): a new key, so
  the stage runs into a new directory; older runs are kept side by side.
* Interrupted runs leave only ``<workdir>/<stage>/.tmp-<key>-<pid>/`` (the stage writes into a
  temporary directory that is renamed to ``<key>/`` only after ``done.json`` is written), so a rerun
  starts cleanly and removes the leftovers.  A ``flock`` on ``<key>.lock`` keeps two processes from
  running the same stage at once (the lock dies with its process).

The fingerprint a downstream stage hashes is the upstream's key (its complete inputs): the pipeline
is seeded, so the same inputs give the same outputs.  ``<workdir>/<stage>/latest.json`` names the
last finished key, for people reading the workdir.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import platform
import shutil
import socket
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: Options added after the first runs, with their defaults: :func:`omit_added_defaults` leaves them
#: out of the dicts that stage keys hash, so the keys of runs from before them stay valid.
ADDED_DEFAULTS: dict[str, Any] = {"state": "agent_pos", "mesh_faces": None, "train_vlm": False, "rollouts": 0,
                                  "recovery_share": 0.0, "oracle": False, "shift": 0.05, "near": 0.05, "moved": 0.02,
                                  "scene_weight": 0.0}


def omit_added_defaults(fields: dict[str, Any]) -> dict[str, Any]:
    """``fields`` (a config's ``asdict``) without the :data:`ADDED_DEFAULTS` options at their defaults."""
    return {k: v for k, v in fields.items() if not (k in ADDED_DEFAULTS and v == ADDED_DEFAULTS[k])}

__all__ = [
    "DONE_FILE",
    "StageResult",
    "canonical_json",
    "fingerprint",
    "machine_line",
    "run_stage",
    "stage_inputs",
    "stage_key",
    "load_done",
]

#: Name of the marker file of a finished stage run.
DONE_FILE = "done.json"


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: the hashed form of stage inputs.

    Tuples become lists; ``Path`` objects become strings; anything else non-JSON raises ``TypeError``.
    """

    def default(o: object) -> Any:
        if isinstance(o, Path):
            return str(o)
        if isinstance(o, (set, frozenset)):
            return sorted(o)
        raise TypeError(f"stage inputs must be JSON-able, got {type(o).__name__}: {o!r}")

    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=default, allow_nan=False)


def fingerprint(obj: Any, length: int = 16) -> str:
    """Hex sha256 of :func:`canonical_json` of ``obj``, cut to ``length`` characters."""
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:length]


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; the platform's processor string elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def machine_line() -> str:
    """One line naming the machine: host, OS, CPU model and count, Python."""
    return (
        f"{socket.gethostname()} | {platform.system()} {platform.release()} {platform.machine()} | "
        f"{cpu_model()}, {os.cpu_count()} CPUs | Python {platform.python_version()}"
    )


@dataclass(frozen=True)
class StageResult:
    """A finished stage run.

    Attributes:
        stage: Stage name.
        key: Input fingerprint (also the output directory's name and this run's fingerprint).
        path: ``<workdir>/<stage>/<key>``.
        cached: ``True`` if this call found the run already finished and ran nothing.
        done: The contents of ``done.json``.
    """

    stage: str
    key: str
    path: Path
    cached: bool
    done: dict[str, Any]

    @property
    def fingerprint(self) -> str:
        """What downstream stages hash: this run's key."""
        return self.key

    @property
    def summary(self) -> dict[str, Any]:
        """The stage function's summary."""
        summary: dict[str, Any] = self.done.get("summary", {})
        return summary


def stage_inputs(
    stage: str,
    params: Mapping[str, Any],
    upstream: Mapping[str, StageResult | str] | None = None,
    version: str = "1",
) -> dict[str, Any]:
    """The dict that is hashed into a stage key."""
    ups = {
        name: (u.fingerprint if isinstance(u, StageResult) else str(u))
        for name, u in (upstream or {}).items()
    }
    return {"stage": stage, "version": version, "params": dict(params), "upstream": ups}


def stage_key(
    stage: str,
    params: Mapping[str, Any],
    upstream: Mapping[str, StageResult | str] | None = None,
    version: str = "1",
) -> str:
    """The key of a stage run with these inputs (see the module docstring)."""
    return fingerprint(stage_inputs(stage, params, upstream, version))


def load_done(path: Path) -> dict[str, Any] | None:
    """``done.json`` of a stage directory, or ``None`` when the run did not finish."""
    marker = path / DONE_FILE
    if not marker.is_file():
        return None
    try:
        done: dict[str, Any] = json.loads(marker.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return done


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")
    os.replace(tmp, path)


def run_stage(
    workdir: str | Path,
    stage: str,
    params: Mapping[str, Any],
    fn: Callable[[Path], Mapping[str, Any]],
    *,
    upstream: Mapping[str, StageResult | str] | None = None,
    version: str = "1",
    force: bool = False,
    log: Callable[[str], None] | None = None,
) -> StageResult:
    """Run ``fn`` unless a run with the same inputs has finished; return the run.

    Args:
        workdir: Pipeline work directory.
        stage: Stage name (a directory name).
        params: JSON-able parameters; every value that changes the outputs belongs here.
        fn: Called as ``fn(tmp_dir)``; writes its outputs into ``tmp_dir`` and returns a JSON-able
            summary.  Raising leaves no finished run behind (the next call runs again).
        upstream: Upstream runs (or their fingerprints) by name.
        version: The stage's code version: bump it when the code changes what the stage writes.
        force: Run even if a finished run exists (it is replaced).
        log: Where the one-line status goes (default: ``print`` to stderr).
    """
    say = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    if "/" in stage or stage.startswith("."):
        raise ValueError(f"stage: not a plain name: {stage!r}")
    inputs = stage_inputs(stage, params, upstream, version)
    key = fingerprint(inputs)
    stage_dir = Path(workdir) / stage
    out = stage_dir / key
    done = None if force else load_done(out)
    if done is not None:
        say(f"[{stage}] cached {out}")
        return StageResult(stage, key, out, True, done)
    stage_dir.mkdir(parents=True, exist_ok=True)
    with open(stage_dir / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = None if force else load_done(out)
        if done is not None:  # another process finished it while we waited
            say(f"[{stage}] cached {out}")
            return StageResult(stage, key, out, True, done)
        for stale in stage_dir.glob(f".tmp-{key}-*"):
            say(f"[{stage}] removing an interrupted run: {stale}")
            shutil.rmtree(stale, ignore_errors=True)
        tmp = stage_dir / f".tmp-{key}-{os.getpid()}"
        tmp.mkdir()
        say(f"[{stage}] running -> {out}")
        started = time.time()
        t0 = time.perf_counter()
        try:
            summary = dict(fn(tmp))
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        wall = time.perf_counter() - t0
        done = {
            "stage": stage,
            "key": key,
            "fingerprint": key,
            "inputs": inputs,
            "params": inputs["params"],
            "upstream": inputs["upstream"],
            "summary": summary,
            "wall_time_s": round(wall, 3),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "machine": machine_line(),
            "argv": sys.argv,
        }
        _write_json(tmp / DONE_FILE, done)
        if out.exists():  # forced rerun, or a half-removed directory
            shutil.rmtree(out)
        os.rename(tmp, out)
        _write_json(stage_dir / "latest.json", {"key": key, "path": str(out)})
        say(f"[{stage}] done in {wall:.1f} s -> {out}")
        return StageResult(stage, key, out, False, done)
