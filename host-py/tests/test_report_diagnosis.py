"""The report's diagnosis (`report.diagnose`) on hand-made paired episodes: twins, gains and losses,
the open loop's success per horizon, interrupts after the success step, the policy loss's tail, the
`fit` stage's result; `fit.demo_seeds` on a hand-made `episodes.jsonl`."""

import json

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from vla_corrector.experiments.metaworld.fit import FitParams, demo_seeds  # noqa: E402
from vla_corrector.experiments.metaworld.report import _diagnosis_text, diagnose  # noqa: E402


def episode(cell, variant, seed, success, step=None, horizon=50, disturbance=None):
    return {"cell": cell, "task": "push-v3", "horizon": horizon, "variant": variant, "seed": seed,
            "success": success, "success_step": step, "disturbance": disturbance}


def test_paired_outcomes_horizons_and_interrupt_timing():
    episodes = [
        episode("ol", "open_loop", 1, True, 40), episode("t", "truncation", 1, True, 40),  # same step
        episode("ol", "open_loop", 2, False), episode("t", "truncation", 2, True, 90),  # gained
        episode("ol", "open_loop", 3, True, 60), episode("t", "truncation", 3, False),  # lost
        episode("t", "truncation", 4, True, 10),  # no twin: not a pair
        episode("ol10", "open_loop", 1, True, 30, horizon=10), episode("ol10", "open_loop", 2, True, 30, horizon=10),
        episode("old", "open_loop", 1, False, disturbance="goal-after-grasp"),  # not in the trade-off
    ]
    interrupts = np.zeros(100)
    interrupts[[20, 50, 70]] = 1  # in seed 1's run (success at 40): two of three after the success
    traces = {"t/1:interrupt": interrupts, "t/2:interrupt": np.eye(1, 100, 95)[0]}  # seed 2: 95 >= 90
    d = diagnose(episodes, traces, policy_loss=[1.0] * 80 + [0.5] * 10 + [0.25] * 10)
    assert (d["pairs"], d["gained"], d["lost"], d["same_success_step"]) == (3, 1, 1, 1)
    assert d["open_loop_by_horizon"] == {10: 1.0, 50: 2 / 3}
    assert d["interrupts_in_successes"] == 4 and d["interrupts_after_success"] == pytest.approx(3 / 4)
    assert d["policy_loss_tail"] == (0.25, 0.5)
    text = _diagnosis_text(d)
    assert "Of 3 monitored episodes" in text and "1 succeed where the twin fails and 1 fail" in text
    assert "H10 100.0%, H50 66.7%" in text and "there is staleness to remove" in text
    assert "75% of the 4 interrupts" in text and "still falling" in text


def test_a_flat_trade_off_and_a_flat_loss_are_said_so():
    episodes = [episode("a", "open_loop", s, s % 2 == 0, 10, horizon=h) for h in (10, 50) for s in range(4)]
    d = diagnose(episodes, {}, policy_loss=[0.3] * 100)
    assert d["pairs"] == 0 and d["interrupts_after_success"] is None
    text = _diagnosis_text(d)
    assert "not stale chunks" in text and "flat, so more steps alone would not help" in text
    assert "When interrupts fire" not in text
    assert diagnose(episodes, {}, policy_loss=None)["policy_loss_tail"] is None


def test_the_fit_is_reported_and_judged():
    fit = {"horizon": 50, "tasks": {"push-v3": {"seeds": [0, 1, 2, 3], "successes": 1, "success_steps": [9, None]},
                                    "basketball-v3": {"seeds": [0, 2], "successes": 0, "success_steps": []}}}
    text = _diagnosis_text(diagnose([], {}, None, fit))
    assert "succeeds in 1 of 6 episodes (17%: basketball-v3 0/2, push-v3 1/4" in text and "under-fitted" in text
    fit["tasks"]["basketball-v3"]["successes"] = 2
    assert "reproduces most of its training data" in _diagnosis_text(diagnose([], {}, None, fit))


def test_demo_seeds_are_the_kept_ones_in_order(tmp_path):
    records = [{"task": "push-v3", "seed": 0, "kept": False}, {"task": "push-v3", "seed": 1, "kept": True},
               {"task": "pick-place-v3", "seed": 0, "kept": True}, {"task": "push-v3", "seed": 2, "kept": True},
               {"task": "push-v3", "seed": 3, "kept": True}]
    (tmp_path / "episodes.jsonl").write_text("\n".join(json.dumps(r) for r in records) + "\n")
    assert demo_seeds(tmp_path, ("push-v3", "pick-place-v3"), 2) == {"push-v3": (1, 2), "pick-place-v3": (0,)}
    with pytest.raises(ValueError, match="no kept demonstration for shelf-place-v3"):
        demo_seeds(tmp_path, ("push-v3", "shelf-place-v3"), 2)
    with pytest.raises(ValueError, match="episodes"):
        FitParams(episodes=0)


def test_calls_are_counted_up_to_the_success_step():
    from vla_corrector.experiments.metaworld.report import aggregate, calls_until_success

    calls = np.zeros(100)
    calls[[0, 10, 20, 30, 40]] = 1  # a call every 10 steps
    traces = {"c/1:calls": calls, "c/2:calls": calls}
    won = episode("c", "open_loop", 1, True, 21) | {"calls": 5}  # 21 steps: 0 .. 20, three calls
    lost = episode("c", "open_loop", 2, False) | {"calls": 5}
    assert calls_until_success(won, traces) == 3 and calls_until_success(lost, traces) == 5
    with pytest.raises(KeyError, match="no calls trace for c/3"):
        calls_until_success(episode("c", "open_loop", 3, True, 5), traces)
    base = {"guided_calls": 0, "interrupts": 0, "recoveries": 0, "realized_horizons": [10], "ms_per_call": 1.0,
            "ms_per_guided_call": None, "wall_s": 1.0, "eta": None}
    eps = [e | base | {"calls_to_success": calls_until_success(e, traces)} for e in (won, lost)]
    (row,) = aggregate(eps)
    assert row["mean_calls"] == 5 and row["mean_calls_to_success"] == 4
    assert row["success_per_call_to_success"] == pytest.approx(0.5 / 4) and row["efficiency_gain_to_success"] == 0


def test_disturbance_detection_delay_and_score_response():
    def disturbed(seed, jump):
        return episode("d", "truncation", seed, False, disturbance="object-at-grasp") | {"disturbed_at": jump}

    smoothed = np.full(100, 0.1)
    smoothed[40:] = 0.4  # the score responds to the jump at 40
    smoothed[:10] = np.nan  # undefined before the first k steps
    hit, late, missed = np.zeros(100), np.zeros(100), np.zeros(100)
    hit[[5, 50]] = 1  # an early alarm before the jump, then 10 steps after it
    late[[95]] = 1  # 55 steps after the jump
    traces = {"d/1:interrupt": hit, "d/2:interrupt": late, "d/3:interrupt": missed,
              "d/1:smoothed": smoothed, "d/2:smoothed": smoothed, "d/3:smoothed": smoothed}
    eps = [disturbed(1, 40), disturbed(2, 40), disturbed(3, 40),
           episode("d", "open_loop", 1, False, disturbance="object-at-grasp") | {"disturbed_at": 40}]
    det = diagnose(eps, traces)["detection"]
    assert det == {"episodes": 3, "within": 1, "median_delay": 32.5, "never": 1,
                   "score_before": pytest.approx(0.1), "score_after": pytest.approx(0.4)}
    text = _diagnosis_text(diagnose(eps, traces))
    assert "Of 3 disturbed monitored episodes, 1 get an Interrupt within 25 steps" in text
    assert "median 32 steps later, and 1 get none" in text and "0.100 over the 25 steps before" in text
    assert diagnose([episode("a", "open_loop", 1, True, 3)], {})["detection"] is None


def test_the_preset_line_names_what_the_tune_run_measured(tmp_path):
    from vla_corrector.experiments.metaworld.report import _copy_tune_run, _preset_line, tune_run

    run = tmp_path / "tune" / "abc"
    run.mkdir(parents=True)
    (run / "preset.json").write_text(json.dumps({"floor": 0.2, "window": 30}))
    (run / "tune.png").write_bytes(b"png")
    summary = {"calibration": "disturbances", "options": {"floor": 0.2, "window": 30, "lambda_on": 8.0},
               "episodes": 69, "budget": 2.0, "chosen": {"detected": 12, "disturbed": 19, "rate": 1.91},
               "base": {"detected": 16, "disturbed": 19, "rate": 6.5}}
    (run / "done.json").write_text(json.dumps({"stage": "tune", "argv": ["vlac", "metaworld", "tune"], "summary": summary,
                                               "wall_time_s": 5.0, "machine": "m", "finished": "t", "key": "abc"}))
    line = _preset_line([{"preset": str(run / "preset.json")}])
    assert line.startswith("`preset.json` (floor 0.200; other options changed: window 30, lambda_on 8.")
    assert "detects 12 of 19 disturbances within 25 steps, at 1.91 Interrupts per 300 undisturbed steps" in line
    assert f"the base preset 16 at 6.50. Its run: `{run}`, which `report --docs DIR` copies into `DIR/tune/`)" in line
    docs = tmp_path / "docs" / "tune"
    docs.mkdir(parents=True)
    (docs / "stale.json").write_text("{}")
    _copy_tune_run(run, tune_run(str(run / "preset.json")), docs)
    assert sorted(p.name for p in docs.iterdir()) == ["preset.json", "summary.json", "tune.png"]
    assert json.loads((docs / "summary.json").read_text())["summary"] == summary
    # a preset file of another origin, and a name
    other = tmp_path / "mine.json"
    other.write_text(json.dumps({"floor": 0.3}))
    assert tune_run(str(other)) is None
    assert _preset_line([{"preset": str(other)}, {"preset": "paper"}]).startswith("`mine.json` (floor 0.300; ")
    assert _preset_line([{"preset": None}]) == "none (open loop only)"


def test_the_oracle_triggers_interrupt_is_no_detection():
    jump = np.zeros(60)
    jump[20] = 1
    eps = [episode("o", "oracle_trigger", 1, False, disturbance="goal-after-grasp") | {"disturbed_at": 20},
           episode("o", "open_loop", 1, False, disturbance="goal-after-grasp") | {"disturbed_at": 20}]
    assert diagnose(eps, {"o/1:interrupt": jump, "o/1:smoothed": np.full(60, 0.2)})["detection"] is None
