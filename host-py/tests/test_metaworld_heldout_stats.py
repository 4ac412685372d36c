"""The evaluation's statistics without MetaWorld: seed ranges that no two stages share, paired
comparisons (sign test, bootstrap intervals), the AUROC and ROC, and the detection metrics on
hand-made traces."""

import itertools
import math

import numpy as np
import pytest

from vla_corrector.experiments.metaworld.collect import (
    COLLECT_SEEDS,
    EVAL_SEEDS,
    HELDOUT_SEEDS,
    ROLLOUT_SEEDS,
    SEED_RANGES,
    TUNE_SEEDS,
    CollectConfig,
)
from vla_corrector.experiments.metaworld.detection import auroc, detection_summary, roc_curve
from vla_corrector.experiments.metaworld.evaluate import trace_key
from vla_corrector.experiments.metaworld.paired import compare, pair_up, paired_rows, paired_table, sign_test


def test_no_two_seed_ranges_overlap():
    for a, b in itertools.combinations(SEED_RANGES, 2):
        assert a.stop <= b.start or b.stop <= a.start, (a, b)
    assert {r.name for r in SEED_RANGES} == {"collect", "eval", "tune", "rollout", "heldout"}


def test_every_stage_draws_from_its_own_range(tmp_path):
    from vla_corrector.experiments.metaworld.demo import Shipped, demo_cells
    from vla_corrector.experiments.metaworld.heldout import HeldoutParams, heldout_cells
    from vla_corrector.experiments.metaworld.pipeline import EvalParams, PipelineConfig, eval_cells
    from vla_corrector.experiments.metaworld.tune import TuneParams, tune_seeds

    collect = CollectConfig(tasks=("push-v3",), episodes=5)
    drawn = {"collect": set(COLLECT_SEEDS.seeds(collect.max_attempts, collect.seed_base))}
    cfg = PipelineConfig(collect=collect, eval=EvalParams(episodes=12, block=5, seed_offset=3, oracle=True))
    drawn["eval"] = {s for c in eval_cells(cfg, tmp_path, tmp_path) for s in c.seeds}
    plain, shaken = tune_seeds(TuneParams(episodes=3, disturbed_episodes=5))
    assert not set(plain) & set(shaken)
    drawn["tune"] = set(plain) | set(shaken)
    drawn["rollout"] = set(ROLLOUT_SEEDS.seeds(4))
    models = Shipped.load()
    drawn["heldout"] = {s for c in heldout_cells(models, HeldoutParams(episodes=7, block=3), tmp_path) for s in c.seeds}
    drawn["demo"] = {s for c in demo_cells(models, "push-v3", 4, 50, seed_offset=2) for s in c.seeds}
    assert drawn["eval"] == set(range(EVAL_SEEDS.start + 3, EVAL_SEEDS.start + 15))
    ranges = {"collect": COLLECT_SEEDS, "eval": EVAL_SEEDS, "tune": TUNE_SEEDS, "rollout": ROLLOUT_SEEDS,
              "heldout": HELDOUT_SEEDS, "demo": HELDOUT_SEEDS}
    for stage, seeds in drawn.items():
        assert seeds and all(s in ranges[stage] for s in seeds), stage
    for a, b in itertools.combinations([k for k in drawn if k != "demo"], 2):
        assert not drawn[a] & drawn[b], (a, b)
    with pytest.raises(ValueError, match="heldout seeds"):
        HeldoutParams(episodes=10, seed_offset=HELDOUT_SEEDS.stop - HELDOUT_SEEDS.start - 5)


def test_the_demo_checks_its_inputs_before_any_work():
    from vla_corrector.experiments.metaworld.demo import Shipped, demo_cells

    models = Shipped.load()
    with pytest.raises(ValueError, match=r"horizon: expected 1 to 50 \(the shipped policy's chunk size\), got 51"):
        demo_cells(models, "push-v3", 2, 51)
    with pytest.raises(ValueError, match="episodes: expected >= 1, got 0"):
        demo_cells(models, "push-v3", 0, 50)


def test_the_cli_refuses_bad_counts_and_empty_tasks(capsys):
    from vla_corrector.experiments.metaworld.cli import build_parser

    parser = build_parser()
    for argv, needle in ((["demo", "--workers", "0"], "expected an integer >= 1, got 0"),
                         (["demo", "--workers", "-1"], "expected an integer >= 1, got -1"),
                         (["demo", "--task", ""], "empty task list"),
                         (["demo", "--horizon", "0"], "expected an integer >= 1, got 0"),
                         (["demo", "--seed-offset", "-2"], "expected an integer >= 0, got -2"),
                         (["heldout", "--workdir", "w", "--jump-min", "0"], "expected a distance > 0")):
        with pytest.raises(SystemExit):
            parser.parse_args(argv)
        assert needle in capsys.readouterr().err, argv


def test_sign_test_is_the_exact_binomial():
    assert sign_test(0, 0) == 1.0
    assert sign_test(5, 0) == pytest.approx(2 / 32)
    assert sign_test(3, 3) == 1.0
    assert sign_test(8, 2) == pytest.approx(2 * sum(math.comb(10, i) for i in range(3)) / 2**10)


def test_a_paired_comparison_counts_flips_and_brackets_the_difference():
    success = [1, 1, 1, 0, 1, 0, 1, 1, 0, 1] * 3
    base = [1, 0, 1, 0, 0, 0, 1, 1, 0, 0] * 3
    calls = [2.0] * 30
    base_calls = [3.0] * 30
    c = compare(success, calls, base, base_calls, resamples=2000)
    assert (c.pairs, c.wins, c.losses) == (30, 9, 0)
    assert c.diff == pytest.approx(0.3) and c.diff_lo <= 0.3 <= c.diff_hi and c.diff_lo > 0
    assert c.gain == pytest.approx((21 / 60) / (12 / 90) - 1)
    assert c.gain_lo is not None and c.gain_lo <= c.gain <= c.gain_hi
    assert c.p_value == pytest.approx(2 / 2**9)
    same = compare([1, 0, 1], [1, 1, 1], [1, 0, 1], [1, 1, 1])
    assert (same.wins, same.losses, same.diff, same.diff_lo, same.diff_hi) == (0, 0, 0.0, 0.0, 0.0)
    never = compare([1, 0], [1, 1], [0, 0], [1, 1])
    assert never.gain is None and never.gain_lo is None and never.gain_defined == 0
    with pytest.raises(ValueError, match="same number"):
        compare([1], [1, 2], [1], [1])


def test_pairs_are_made_by_task_horizon_disturbance_and_seed():
    def ep(variant, seed, success, disturbance=None, calls=2):
        return {"task": "push-v3", "horizon": 50, "variant": variant, "eta": None, "disturbance": disturbance,
                "seed": seed, "success": success, "calls": calls}

    episodes = [ep("open_loop", 1, False), ep("open_loop", 2, True), ep("truncation", 1, True),
                ep("truncation", 2, True), ep("truncation", 3, True),  # seed 3 has no twin: left out
                ep("open_loop", 1, True, "goal-after-grasp"), ep("truncation", 1, False, "goal-after-grasp")]
    groups = pair_up(episodes)
    assert sorted(len(v) for v in groups.values()) == [1, 2]
    rows = {(r["disturbance"], r["variant"]): r for r in paired_rows(episodes, resamples=200)}
    assert (rows[(None, "truncation")]["wins"], rows[(None, "truncation")]["losses"]) == (1, 0)
    assert (rows[("goal-after-grasp", "truncation")]["wins"], rows[("goal-after-grasp", "truncation")]["losses"]) == (0, 1)
    with pytest.raises(ValueError, match="two open_loop episodes"):
        pair_up([*episodes, ep("open_loop", 1, True)])


def test_the_rows_of_an_eta_sweep_are_told_apart():
    def ep(variant, seed, success, eta=None):
        return {"task": "push-v3", "horizon": 50, "variant": variant, "eta": eta, "disturbance": None,
                "seed": seed, "success": success, "calls": 2}

    episodes = [ep("open_loop", 1, False), ep("open_loop", 2, True), ep("truncation", 1, True), ep("truncation", 2, True),
                *(ep("truncation_ogg", s, s == 1, eta) for s in (1, 2) for eta in (0.1, 10.0))]
    table = paired_table(paired_rows(episodes, resamples=200))
    variants = [line.split(" | ")[3] for line in table.splitlines()[2:]]
    assert sorted(variants) == sorted(["truncation", "truncation_ogg (eta 0.1)", "truncation_ogg (eta 10)"])


def test_detection_counts_each_seed_once_in_an_eta_sweep():
    from vla_corrector.experiments.metaworld.heldout import at_own_eta

    episodes = [{"variant": "truncation", "eta": None, "seed": 1},
                *({"variant": "truncation_ogg", "eta": eta, "seed": 1} for eta in (0.1, 1.0, 10.0))]
    assert [e["eta"] for e in at_own_eta(episodes, 1.0)] == [None, 1.0]
    assert [e["eta"] for e in at_own_eta(episodes, 10.0)] == [None, 10.0]


def test_auroc_is_the_share_of_ordered_pairs():
    rng = np.random.default_rng(3)
    pos, neg = rng.normal(1.0, 1.0, 40).round(1), rng.normal(0.0, 1.0, 50).round(1)
    brute = np.mean([(p > n) + 0.5 * (p == n) for p in pos for n in neg])
    assert auroc(pos, neg) == pytest.approx(brute)
    assert auroc([1.0, 2.0], [0.0]) == 1.0 and auroc([0.0], [1.0, 2.0]) == 0.0 and auroc([], [1.0]) is None
    fpr, tpr = roc_curve(pos, neg)
    assert (fpr[0], tpr[0], fpr[-1], tpr[-1]) == (0.0, 0.0, 1.0, 1.0)
    assert np.all(np.diff(fpr) >= 0) and np.all(np.diff(tpr) >= 0)
    assert np.trapezoid(tpr, fpr) == pytest.approx(brute)


def test_detection_counts_delays_and_false_alarms_before_the_success():
    n = 60
    traces = {}

    def ep(seed, disturbance, jump, interrupts, success_step=None):
        e = {"cell": "c", "seed": seed, "task": "push-v3", "variant": "truncation", "disturbance": disturbance,
             "disturbed_at": jump, "success": success_step is not None, "success_step": success_step}
        flags = np.zeros(n, bool)
        flags[list(interrupts)] = True
        smoothed = np.full(n, 0.2)
        if jump is not None:
            smoothed[jump:jump + 5] = 0.9
        for col, values in (("interrupt", flags), ("smoothed", smoothed), ("score", smoothed),
                            ("gripper_obj_dist", np.full(n, 0.01)), ("obj_goal_dist", np.full(n, 0.3))):
            traces[trace_key(e, col)] = values
        return e

    episodes = [ep(1, "goal-after-grasp", 20, [24]), ep(2, "goal-after-grasp", 20, [10, 41]),
                ep(3, "goal-after-grasp", 20, []), ep(4, None, None, [5, 30, 50], success_step=40),
                ep(5, None, None, [], success_step=None)]
    summary = detection_summary(episodes, traces, variants=("truncation",))
    rows = {r["disturbance"]: r for r in summary["rows"]}
    d = rows["goal-after-grasp"]
    assert (d["disturbed"], d["within_fast"], d["within"], d["never"], d["median_delay"]) == (3, 1, 2, 1, 12.5)
    u = rows[None]
    assert u["false_alarms"] == pytest.approx(1.0) and u["episodes_with_alarm"] == 1  # 5 and 30 before step 40
    assert summary["roc"]["truncation"]["auroc"] > 0.5
    assert summary["critical"]["truncation"] == {"interrupts": 6, "near_object": 1.0, "near_goal": 0.0}


def test_the_demo_verdict_says_what_the_intervals_support():
    from vla_corrector.experiments.metaworld.demo import verdict

    flat = {"variant": "truncation", "diff": 0.0, "diff_lo": 0.0, "diff_hi": 0.0, "wins": 0, "losses": 0,
            "gain": -0.1, "gain_lo": -0.2, "gain_hi": -0.05}
    up = flat | {"variant": "truncation_ogg", "diff": 0.2, "diff_lo": 0.05, "diff_hi": 0.35, "wins": 5, "gain": None,
                 "gain_lo": None, "gain_hi": None}
    assert verdict([flat]) == ("Verdict (95 % paired intervals): the shipped models gain nothing here: truncation "
                               "+0.0 points [+0.0, +0.0] (0 won / 0 lost), efficiency gain -0.100 [-0.200, -0.050].")
    assert verdict([flat, up]).startswith("Verdict (95 % paired intervals): the shipped models gain success here:")
    assert "truncation_ogg +20.0 points [+5.0, +35.0] (5 won / 0 lost)." in verdict([flat, up])
