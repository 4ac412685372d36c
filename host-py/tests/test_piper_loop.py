"""``PiperLoop``: the Rust PiPER loop driven from Python, against the Rust arm emulator ``piper-emulator``
over python-can's ``udp_multicast`` wire format, inside a loopback-only network namespace this test makes
and deletes (also on failure; multicast never leaves it).

Why a namespace and not an in-memory bus: the test runs the very path a user runs (the loop's own
thread, its UDP transport, the emulator as a separate process), nothing exposed only for tests. The
pytest process cannot enter a namespace itself, so the test re-runs this file inside it
(``ip netns exec NAME python test_piper_loop.py``, ``VLAC_PIPER_LOOP_CHILD=1``); that child starts the
emulator, drives a ``PiperLoop`` and prints a JSON summary the test checks.

The emulator binary: ``$VLAC_PIPER_EMULATOR`` if set, else built (incrementally) by
``cargo build -p vla-corrector-can --bin piper-emulator`` in this workspace, its path taken from cargo's
JSON messages (so ``CARGO_TARGET_DIR`` is honoured). Skipped, with the reason, when not root, without
``ip``, or without cargo and ``$VLAC_PIPER_EMULATOR``.
"""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
CHILD = "VLAC_PIPER_LOOP_CHILD"
HOME = [0.0, 30.0, -45.0, 0.0, 15.0, 0.0]  # piper-emulator's start pose


def emulator_binary():
    given = os.environ.get("VLAC_PIPER_EMULATOR")
    if given:
        return given, None
    cargo = shutil.which("cargo") or str(Path.home() / ".cargo/bin/cargo")
    if not Path(cargo).exists():
        return None, "no cargo to build piper-emulator and no $VLAC_PIPER_EMULATOR"
    out = subprocess.run(
        [cargo, "build", "-p", "vla-corrector-can", "--bin", "piper-emulator", "--message-format=json"],
        cwd=ROOT, capture_output=True, text=True,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    for line in out.stdout.splitlines():
        msg = json.loads(line)
        if msg.get("reason") == "compiler-artifact" and (msg.get("executable") or "").endswith("piper-emulator"):
            return msg["executable"], None
    raise AssertionError("cargo built no piper-emulator")


def skip_reason():
    if os.geteuid() != 0:
        return "needs root to create a network namespace"
    if shutil.which("ip") is None:
        return "no `ip` (iproute2)"
    return None


def test_piper_loop_against_the_emulator_in_a_netns():
    import pytest

    why = skip_reason()
    if why:
        pytest.skip(why)
    exe, why = emulator_binary()
    if why:
        pytest.skip(why)
    name = f"vlac-pyloop-{os.getpid()}"
    subprocess.run(["ip", "netns", "add", name], check=True)
    try:
        for cmd in (["ip", "link", "set", "lo", "up"], ["ip", "link", "set", "lo", "multicast", "on"],
                    ["ip", "route", "add", "224.0.0.0/4", "dev", "lo"]):
            subprocess.run(["ip", "netns", "exec", name, *cmd], check=True)
        env = dict(os.environ, **{CHILD: "1", "VLAC_PIPER_EMULATOR": exe})
        out = subprocess.run(["ip", "netns", "exec", name, sys.executable, __file__], env=env,
                             capture_output=True, text=True, timeout=120)
    finally:
        subprocess.run(["ip", "netns", "del", name], check=False)
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert name not in listed, f"namespace {name} left behind"
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-4000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    print(json.dumps(r, indent=1))
    assert r["start"]["reason"] == "start" and r["start"]["guidance"] is None
    assert np.allclose(r["start"]["hold_deg"], HOME, atol=0.01)
    assert abs(r["after_first_chunk"][0] - (HOME[0] + 10.0)) < 0.5, r["after_first_chunk"]
    assert r["interrupt"]["reason"] == "interrupt"
    assert r["interrupt"]["guidance_shapes"] == [[3, 12]] * 4
    assert r["interrupt"]["latent_is_a_pushed_one"]
    assert r["interrupt"]["monitor_steps_before"] >= 40, "the Interrupt came after the flip"
    assert r["interrupt"]["state_after"] == "Holding" and r["interrupt"]["chunk_len_after"] == 0
    assert r["resumed"] == "chunk_done"
    assert r["workspace"]["reason"] == "chunk_refused" and r["workspace"]["event"]
    assert r["estop"]["state"] == "Stopped" and "EmergencyStop" in r["estop"]["detail"]
    assert r["timing"]["ticks"] > 200 and r["timing"]["period_error"]["p50_us"] < 5000  # a sanity bound, not a benchmark (debug builds)
    assert r["stats"]["interrupts"] >= 1 and r["stats"]["chunks"] == 3 and r["stats"]["chunks_refused"] == 1


# ---- the child, inside the namespace ----------------------------------------------------------------

def wait(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.002)
    raise AssertionError(f"{what}: not within {timeout} s")


def child():
    assert sorted(os.listdir("/sys/class/net")) == ["lo"], "refusing to run outside a loopback-only namespace"
    import vla_corrector as vc

    emu = subprocess.Popen([os.environ["VLAC_PIPER_EMULATOR"], "--quiet", "--duration", "60"])
    out = {}
    try:
        corrector = vc.Corrector.load(ROOT / "fixtures/golden/corrector/w_change")  # D = 12, A = 4
        loop = vc.PiperLoop("udp_multicast", policy_hz=20.0, corrector=corrector, k=1, tokens=3,
                            detector=vc.DetectorConfig.paper())
        assert loop.latent_shape == (3, 12) and loop.monitor_action_len == 4 and loop.running
        q = loop.poll_replan(timeout=3.0)
        assert q is not None, "no start request"
        out["start"] = {"reason": q["reason"], "hold_deg": q["hold_deg"].tolist(), "guidance": q["guidance"]}
        hold = q["hold_deg"]

        # A chunk run to its end (no latents: the monitor is not fed, counted).
        first = np.array([hold + np.array([i + 1.0, 0, 0, 0, 0, 0]) for i in range(10)])
        loop.submit_chunk(first)
        q = loop.poll_replan(timeout=3.0)
        assert q is not None and q["reason"] == "chunk_done", q
        time.sleep(0.4)
        out["after_first_chunk"] = loop.state()["measured_deg"].tolist()

        # The monitor: hold still (a constant action), latents that follow the corrector's prediction
        # for 40 steps, then move against it: an Interrupt, the chunk dropped, a guided replan.
        hold = q["hold_deg"]
        a = hold[:4].astype(np.float32)
        rng = np.random.default_rng(5)
        z = rng.uniform(-1, 1, (3, 12)).astype(np.float32)
        pushed = []
        base = loop.state()["stats"]["monitor_steps"]
        loop.push_latent(z)
        pushed.append(z)
        loop.submit_chunk(np.tile(hold, (200, 1)))
        request = None
        for t in range(150):
            fed = wait(lambda: loop.state()["stats"]["monitor_steps"] > base + t or loop.poll_replan(0.0),
                       2.0, f"policy step {t}")
            if isinstance(fed, dict):
                request = fed
                break
            sign = 1.0 if t < 40 else -1.0
            z = (z + sign * corrector.forward(z, a) + 0.01 * rng.uniform(-1, 1, z.shape)).astype(np.float32)
            loop.push_latent(z)
            pushed.append(z)
        if request is None:
            request = loop.poll_replan(timeout=1.0)
        assert request is not None, f"no Interrupt: {loop.state()}"
        while request["reason"] != "interrupt":
            request = loop.poll_replan(timeout=1.0)
            assert request is not None, "no interrupt request"
        # The snapshot is refreshed after the tick that sent the request: wait for that tick's.
        st = wait(lambda: (s := loop.state())["state"] != "Streaming" and s, 0.5, "the hold after the Interrupt")
        g = request["guidance"]
        out["interrupt"] = {
            "reason": request["reason"],
            "guidance_shapes": [list(g[k].shape) for k in ("latent", "expected", "deviation", "target")],
            "latent_is_a_pushed_one": any(np.array_equal(g["latent"], p) for p in pushed[-3:]),
            "target_is_expected_minus_deviation": bool(np.allclose(g["target"], g["expected"] - g["deviation"],
                                                                   atol=1e-5)),
            "monitor_steps_before": st["stats"]["monitor_steps"] - base,
            "state_after": st["state"],
            "chunk_len_after": st["chunk_len"],
        }
        assert out["interrupt"]["target_is_expected_minus_deviation"]

        # Resume with a new chunk from the held pose.
        resume = np.array([request["hold_deg"] + np.array([0, 0.5 * (i + 1), 0, 0, 0, 0]) for i in range(5)])
        loop.submit_chunk(resume)
        q = loop.poll_replan(timeout=3.0)
        out["resumed"] = q["reason"] if q else None

        # A chunk whose flange would go below the mounting plane (z = -137 mm): refused whole.
        loop.poll_events()
        loop.submit_chunk(np.array([[0.0, 170.0, -60.0, 0.0, 60.0, 0.0]]))
        q = loop.poll_replan(timeout=3.0)
        # Events leave after the tick that sent the request: collect them for a moment.
        events = []
        wait(lambda: events.extend(n for _, n, _ in loop.poll_events()) or "ChunkOutsideWorkspace" in events,
             0.5, "the ChunkOutsideWorkspace event")
        out["workspace"] = {"reason": q["reason"] if q else None, "event": "ChunkOutsideWorkspace" in events}

        loop.emergency_stop()
        st = wait(lambda: (s := loop.state()) and s["terminal"] and s, 1.0, "emergency stop")
        out["estop"] = {"state": st["state"], "detail": st["detail"]}
        out["stats"] = st["stats"]
        out["timing"] = loop.stop()
        assert not loop.running
    finally:
        emu.kill()
        emu.wait()
    print(json.dumps(out), flush=True)


if __name__ == "__main__" and os.environ.get(CHILD):
    child()
