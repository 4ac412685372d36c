"""The detector against the numpy reference's golden traces, and its configuration errors."""

import math

import numpy as np
import pytest

import vla_corrector as vc
from _golden import check_report, traces


@pytest.mark.parametrize("path,header,steps", traces("detector"), ids=lambda v: getattr(v, "stem", ""))
def test_detector_trace_matches_the_numpy_reference(path, header, steps):
    config = header["config"]
    if header["preset"] == "paper":
        assert config == vc.DetectorConfig.paper()
    elif header["preset"] == "reference_eval":
        assert config == vc.DetectorConfig.reference_eval()
    detector = vc.Detector(config)
    for i, step in enumerate(steps):
        if "x" in step:
            assert step["x"] == "nonfinite"
            with pytest.raises(ValueError, match="score"):
                detector.step(step["s"])
        else:
            check_report(f"{path.name} step {i}", detector.step(step["s"]), step["r"], 1e-12)


def test_both_presets_have_traces():
    presets = {h["preset"] for _, h, _ in traces("detector")}
    assert {"paper", "reference_eval"} <= presets


def test_presets_and_defaults():
    paper = vc.DetectorConfig.paper()
    assert vc.DetectorConfig() == paper
    assert (paper.window, paper.lambda_on, paper.lambda_off, paper.patience) == (15, 3.0, 2.0, 5)
    assert math.isinf(paper.warmup_threshold) and paper.jump_trigger is None and paper.hard_retrigger is None
    ref = vc.DetectorConfig.reference_eval()
    assert (ref.floor, ref.ewma_alpha, ref.mad_min, ref.counter_rule) == (0.25, 0.35, 1e-6, "consecutive")
    assert (ref.window_includes_current, ref.clip_history_in_alert) == (False, True)
    assert ref.jump_trigger == 0.06 and ref.hard_retrigger == (0.08, 3)
    assert paper.motion_floor is None and ref.motion_floor is None
    rebuilt = eval(repr(ref), {"DetectorConfig": vc.DetectorConfig})
    assert rebuilt == ref
    floored = vc.DetectorConfig(motion_floor=0.125)
    assert floored.motion_floor == 0.125 and "motion_floor=0.125" in repr(floored)
    assert eval(repr(floored), {"DetectorConfig": vc.DetectorConfig}) == floored != paper
    assert vc.DetectorConfig(motion_floor=0) != paper and vc.DetectorConfig(motion_floor=0).motion_floor == 0.0
    with pytest.raises(TypeError, match="motion_floor"):
        vc.DetectorConfig(motion_floor="0.1")


@pytest.mark.parametrize(
    "option,value",
    [
        ("window", 0),
        ("window", 65),
        ("window", -1),
        ("lambda_on", float("nan")),
        ("lambda_off", 4.0),
        ("mad_scale", -1.0),
        ("mad_min", float("inf")),
        ("floor", -0.5),
        ("min_scores", -3),
        ("warmup_threshold", -1.0),
        ("ewma_alpha", 0.0),
        ("ewma_alpha", 1.5),
        ("clip_history_in_alert", True),
        ("counter_rule", "sometimes"),
        ("trigger_margin", -0.1),
        ("patience", 0),
        ("jump_trigger", -1.0),
        ("reset_steps", 0),
        ("cooldown", -2),
        ("hard_retrigger", (0.1, 0)),
        ("hard_retrigger", (float("nan"), 3)),
        ("motion_floor", -0.1),
        ("motion_floor", float("nan")),
        ("motion_floor", float("inf")),
        ("motion_floor", 1e101),
    ],
)
def test_invalid_option_is_a_value_error_naming_it(option, value):
    with pytest.raises(ValueError, match=option):
        vc.DetectorConfig(**{option: value})


def test_undefined_and_rejected_scores_change_nothing():
    config = vc.DetectorConfig.reference_eval()
    a, b = vc.Detector(config), vc.Detector(config)
    rng = np.random.default_rng(3)
    for i in range(80):
        score = float(0.1 + 0.05 * rng.random()) if i < 50 else 0.9
        if i % 7 == 3:
            for bad in (float("nan"), float("inf"), -float("inf"), 1e300):
                with pytest.raises(ValueError):
                    a.step(bad)
        ra, rb = a.step(score), b.step(score)
        assert repr(ra) == repr(rb)
    interrupts = 0
    a.reset()
    for i in range(60):
        r = a.step(0.1 + 0.001 * (i % 5) if i < 30 else 0.95)
        interrupts += r.interrupt
    assert interrupts >= 1
    u = a.step(None)
    assert u.score is None and u.event == "none"


def test_report_repr_is_readable():
    r = vc.Detector(vc.DetectorConfig.paper()).step(0.25)
    assert repr(r) == (
        "Report(score=0.25, smoothed=0.25, t_on=float('inf'), t_off=float('inf'), counter=0, "
        "state='warmup', event='none', motion_norm=None, prediction_norm=None)"
    )
    with pytest.raises(AttributeError):
        r.score = 1.0


def test_deviation_score_matches_numpy():
    rng = np.random.default_rng(0)
    cur, lag, pred = (rng.standard_normal((16, 64)).astype(np.float32) for _ in range(3))
    u, v = cur.astype(np.float64) - lag.astype(np.float64), pred.astype(np.float64)
    want = 1.0 - np.dot(u.ravel(), v.ravel()) / (np.linalg.norm(u) * np.linalg.norm(v))
    assert abs(vc.deviation_score(cur, lag, pred) - want) < 1e-12
    assert vc.deviation_score(cur, cur, pred) is None  # no motion: undefined
    with pytest.raises(ValueError, match=r"lagged: expected shape \(16, 64\), got shape \(16, 63\)"):
        vc.deviation_score(cur, lag[:, :63], pred)
    with pytest.raises(TypeError, match="predicted.*float64"):
        vc.deviation_score(cur, lag, pred.astype(np.float64))
