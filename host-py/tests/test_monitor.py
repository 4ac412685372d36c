"""The monitor with Python callables and with the corrector: the golden monitor traces, the guidance
payload, and every bad input leaving the monitor as it was."""

import numpy as np
import pytest

import vla_corrector as vc
from _golden import GOLDEN, check_norms, check_report, traces


class Replay:
    """A callable predictor returning the ``p`` vector recorded for the current step."""

    def __init__(self, shape):
        self.shape, self.next, self.calls = shape, None, 0

    def __call__(self, z, a):
        assert z.dtype == np.float32 and z.shape == self.shape and a.dtype == np.float32
        self.calls += 1
        return self.next.reshape(self.shape)


@pytest.mark.parametrize("path,header,steps", traces("monitor"), ids=lambda v: getattr(v, "stem", ""))
def test_monitor_trace_with_a_callable_predictor(path, header, steps):
    k, l, d, a_dim = header["dims"]
    replay = Replay((l, d))
    monitor = vc.Monitor(k, l, d, a_dim, header["config"], replay)
    for i, step in enumerate(steps):
        replay.next = step["p"]
        z = step["z"].reshape(l, d)
        before = monitor.steps
        if "x" in step:
            calls = replay.calls
            name = {"nonfinite_latent": "z", "nonfinite_action": "a"}[step["x"]]
            with pytest.raises(ValueError, match=rf"{name}\[.*\].* is not finite"):
                monitor.step(z, step["a"])
            assert monitor.steps == before and replay.calls == calls, "a rejected step changed the monitor"
            continue
        report = monitor.step(z, step["a"])
        check_report(f"{path.name} step {i}", report, step["r"], 1e-9)
        if header["config"].motion_floor is not None:
            check_norms(f"{path.name} step {i}", report, step["n"], header["config"].motion_floor)
        assert monitor.steps == before + 1
        g = monitor.guidance()
        if "g" in step:
            want = step["g"].reshape(l, d)
            assert set(g) == {"latent", "expected", "deviation", "target"}
            scale = max(float(np.max(np.abs(want))), np.finfo(np.float32).tiny)
            assert float(np.max(np.abs(g["target"] - want))) <= 1e-6 * scale
            np.testing.assert_array_equal(g["latent"], z)
            np.testing.assert_array_equal(g["target"], g["expected"] - g["deviation"])
        else:
            assert g is None


def test_some_monitor_trace_exercises_the_guidance():
    assert any("g" in s for _, _, steps in traces("monitor") for s in steps)


def test_some_monitor_trace_has_a_motion_floor_that_cuts_steps():
    floored = [steps for _, h, steps in traces("monitor") if h["config"].motion_floor]
    cut = [s for steps in floored for s in steps if s.get("n", [None])[-1] == "still"]
    assert len(cut) > 10


def test_the_motion_floor_cuts_still_steps_and_the_report_has_the_norms():
    """``motion_floor=m``: a step whose ``|Z_t - Z_{t-1}|`` and ``|dZ_hat|`` are both under ``m`` has no
    score and changes nothing; the norms are numpy's (f64); ``None`` equals no floor, 0 cuts nothing."""
    rng = np.random.default_rng(8)
    zs = np.cumsum(rng.standard_normal((40, 2, 3)), axis=0).astype(np.float32)
    zs[15:25] = zs[14] + (1e-3 * rng.standard_normal((10, 2, 3))).astype(np.float32)  # standing still
    preds = [(zs[min(t + 1, 39)] - zs[t] + 1e-3 * rng.standard_normal((2, 3))).astype(np.float32) for t in range(40)]
    runs = {}
    for floor in (None, 0.0, 0.05):
        it = iter(preds)
        config = vc.DetectorConfig(min_scores=5, motion_floor=floor)
        monitor = vc.Monitor(1, 2, 3, 1, config, lambda z, a: next(it))
        runs[floor] = [monitor.step(z, np.zeros(1, np.float32)) for z in zs]
    assert runs[None][0].motion_norm is None and runs[None][0].prediction_norm is None
    for t in range(1, 40):
        r = runs[None][t]
        assert r.motion_norm == pytest.approx(np.linalg.norm(zs[t].astype(np.float64) - zs[t - 1]), rel=1e-12)
        assert r.prediction_norm == pytest.approx(np.linalg.norm(preds[t - 1].astype(np.float64)), rel=1e-12)
    assert [repr(r) for r in runs[0.0]] == [repr(r) for r in runs[None]]
    cut = [t for t, r in enumerate(runs[0.05]) if r.score is None and t >= 1]
    assert cut == [t for t, r in enumerate(runs[None]) if t >= 1 and max(r.motion_norm, r.prediction_norm) < 0.05]
    assert len(cut) >= 5
    # The cut steps change nothing: the floored run is a detector fed the plain scores, cut ones as None.
    detector = vc.Detector(vc.DetectorConfig(min_scores=5))
    want = [detector.step(None if t in cut else r.score) for t, r in enumerate(runs[None])]
    strip = lambda r: (r.score, r.smoothed, r.t_on, r.t_off, r.counter, r.state, r.event)  # noqa: E731
    assert [strip(r) for r in runs[0.05]] == [strip(r) for r in want]
    assert all(r.motion_norm is None for r in want)


def drift_world(monitor, step_fn, steps=60, seed=5, l=3, d=12, a_dim=4, flip=40):
    """Runs a world that follows ``step_fn``'s prediction until ``flip``, then moves against it."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(-1, 1, (l, d)).astype(np.float32)
    reports = []
    for t in range(steps):
        a = np.sin(0.2 * t + np.arange(a_dim)).astype(np.float32)
        reports.append(monitor.step(z, a))
        sign = 1.0 if t < flip else -1.0
        z = (z + sign * step_fn(z, a) + 0.01 * rng.uniform(-1, 1, z.shape)).astype(np.float32)
    return reports


def test_monitor_with_the_corrector_interrupts_on_the_disturbance():
    corrector = vc.Corrector.load(GOLDEN / "corrector" / "w_change")
    monitor = vc.Monitor(1, 3, 12, 4, vc.DetectorConfig.paper(), corrector)
    reports = drift_world(monitor, corrector.forward)
    interrupts = [t for t, r in enumerate(reports) if r.interrupt]
    assert interrupts and interrupts[0] > 40, interrupts
    assert monitor.steps == 60
    monitor.reset()
    assert monitor.steps == 0 and monitor.guidance() is None


def test_a_callable_predictor_gives_the_same_reports_as_the_corrector():
    corrector = vc.Corrector.load(GOLDEN / "corrector" / "w_change")
    config = vc.DetectorConfig.reference_eval()
    native = drift_world(vc.Monitor(2, 3, 12, 4, config, corrector), corrector.forward)
    python = drift_world(vc.Monitor(2, 3, 12, 4, config, lambda z, a: corrector.forward(z, a)), corrector.forward)
    assert [repr(r) for r in native] == [repr(r) for r in python]
    assert any(r.interrupt for r in native)


def linear_monitor(predictor=None):
    config = vc.DetectorConfig.reference_eval()
    return vc.Monitor(2, 2, 3, 2, config, predictor or (lambda z, a: np.full((2, 3), a[0], np.float32)))


def test_bad_inputs_raise_and_change_nothing():
    good, twin = linear_monitor(), linear_monitor()
    rng = np.random.default_rng(1)
    for t in range(30):
        z = rng.standard_normal((2, 3)).astype(np.float32)
        a = np.array([1.0, -1.0], np.float32)
        cases = [
            (TypeError, r"z: expected a numpy float32 array of shape \(L, D\) = \(2, 3\), got dtype float64", z.astype(np.float64), a),
            (TypeError, r"z: expected .*got list", z.tolist(), a),
            (ValueError, r"z: expected shape \(L\*D,\) = \(6,\), got shape \(5,\)", np.ascontiguousarray(z.ravel()[:5]), a),
            (ValueError, r"z\[4\] = nan is not finite", np.where(np.arange(6) == 4, np.nan, z.ravel()).astype(np.float32), a),
            (ValueError, r"z: expected shape \(L, D\) = \(2, 3\), got shape \(3, 2\)", z.reshape(3, 2), a),
            (ValueError, r"z: expected a C-contiguous", np.asfortranarray(z), a),
            (ValueError, r"z\[1, 2\] = nan is not finite", np.where(np.arange(6).reshape(2, 3) == 5, np.nan, z).astype(np.float32), a),
            (TypeError, r"a: expected .*float32.*\(A,\) = \(2,\).*int64", z, np.array([1, 2])),
            (ValueError, r"a: expected shape \(A,\) = \(2,\), got shape \(3,\)", z, np.zeros(3, np.float32)),
            (ValueError, r"a\[0\] = inf is not finite", z, np.array([np.inf, 0.0], np.float32)),
        ]
        for error, message, bad_z, bad_a in cases:
            before = good.steps
            with pytest.raises(error, match=message):
                good.step(bad_z, bad_a)
            assert good.steps == before
        assert repr(good.step(z, a)) == repr(twin.step(z, a))
        g1, g2 = good.guidance(), twin.guidance()
        assert (g1 is None) == (g2 is None)


def test_a_failing_callable_changes_nothing():
    state = {"mode": "ok"}

    def predictor(z, a):
        if state["mode"] == "raise":
            raise RuntimeError("model crashed")
        if state["mode"] == "float64":
            return np.zeros((2, 3))
        if state["mode"] == "shape":
            return np.zeros((3, 2), np.float32)
        if state["mode"] == "list":
            return [[0.0] * 3] * 2
        return (z * 0.5 + a[0]).astype(np.float32)

    flaky, twin = linear_monitor(predictor), linear_monitor(lambda z, a: (z * 0.5 + a[0]).astype(np.float32))
    rng = np.random.default_rng(2)
    for t in range(25):
        z = rng.standard_normal((2, 3)).astype(np.float32)
        a = np.array([0.3, 0.1], np.float32)
        for mode, error, message in [
            ("raise", RuntimeError, "model crashed"),
            ("float64", TypeError, r"predictor: .*float32.*\(2, 3\).*float64"),
            ("shape", ValueError, r"predictor: expected it to return shape \(2, 3\), got shape \(3, 2\)"),
            ("list", TypeError, r"predictor: .*got list"),
        ]:
            state["mode"] = mode
            before = flaky.steps
            with pytest.raises(error, match=message):
                flaky.step(z, a)
            assert flaky.steps == before
        state["mode"] = "ok"
        assert repr(flaky.step(z, a)) == repr(twin.step(z, a))


def test_constructor_errors():
    config = vc.DetectorConfig.paper()
    corrector = vc.Corrector.load(GOLDEN / "corrector" / "w_change")
    with pytest.raises(ValueError, match="k must be at least 1"):
        vc.Monitor(0, 2, 3, 2, config, lambda z, a: z)
    with pytest.raises(ValueError, match="token_dim 12"):
        vc.Monitor(1, 2, 3, 4, config, corrector)
    with pytest.raises(TypeError, match="predictor: expected a Corrector or a callable"):
        vc.Monitor(1, 2, 3, 2, config, 42)
    assert vc.Monitor(1, 2, 12, 4, config, corrector).config == config
