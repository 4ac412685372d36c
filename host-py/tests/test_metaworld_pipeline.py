"""The MetaWorld pipeline end to end at smoke size (the CI version of the sweep): every stage runs, a
rerun is a no-op, the sweep's results are the same whether local worker processes or a local Ray cluster
run the cells, a failing cell is reported (never silently missing), and the report has its tables and
plots."""

import json
from pathlib import Path

import pytest

pytest.importorskip("metaworld", reason="the MetaWorld experiment needs metaworld (requirements-lerobot.txt)")
pytest.importorskip("lerobot", reason="the MetaWorld experiment needs lerobot 0.6.1")

from vla_corrector.experiments.metaworld.env import rendering_available  # noqa: E402
from vla_corrector.experiments.metaworld.evaluate import EvalCell, run_cells  # noqa: E402
from vla_corrector.experiments.metaworld.pipeline import (  # noqa: E402
    eval_cells,
    run_eval,
    run_extract,
    run_train_corrector,
    run_train_policy,
    smoke_config,
)
from vla_corrector.experiments.metaworld.report import run_report  # noqa: E402

if not rendering_available()[0]:
    pytest.skip(f"no OpenGL context for MetaWorld: {rendering_available()[1]}", allow_module_level=True)

#: Result fields that are measured times, not outcomes.
TIMES = ("ms_per_call", "ms_per_guided_call", "wall_s")


def outcome(episode):
    return {k: v for k, v in episode.items() if k not in TIMES and k != "cell"}


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("mw")
    cfg = smoke_config()
    first = run_eval(workdir, cfg, workers=2, progress=False)
    return workdir, cfg, first


def test_every_stage_runs_and_a_rerun_is_a_no_op(smoke):
    workdir, cfg, first = smoke
    assert not first.cached
    assert first.summary["cells"] == len(eval_cells(cfg, workdir, workdir)) == first.summary["ran"]
    again = run_eval(workdir, cfg, workers=2, progress=False)
    assert again.cached and again.key == first.key
    episodes = [json.loads(line) for line in (first.path / "episodes.jsonl").read_text().splitlines()]
    assert len(episodes) == first.summary["episodes"]
    assert {e["variant"] for e in episodes} == {"open_loop", "truncation", "truncation_ogg", "oracle_trigger",
                                                "oracle_trigger_ogg"}
    assert all(e["guided_calls"] == 0 for e in episodes if e["variant"] not in ("truncation_ogg", "oracle_trigger_ogg"))
    assert all(e["guided_calls"] == e["interrupts"] for e in episodes if e["variant"] == "truncation_ogg")
    # the oracle's replan comes a step after its Interrupt: none when the episode ended there
    assert all(e["guided_calls"] <= e["interrupts"] <= 1 for e in episodes if e["variant"] == "oracle_trigger_ogg")
    # frames are rendered only when read: at each policy call in open loop, at every step with a monitor
    assert all(e["frames"] == e["calls"] for e in episodes if e["variant"] == "open_loop")
    assert all(e["frames"] == e["steps"] for e in episodes if e["variant"] != "open_loop")
    assert {e["disturbance"] for e in episodes} == {None, *cfg.eval.disturbances}
    corrector = run_train_corrector(workdir, cfg, progress=False)
    assert corrector.cached and (corrector.path / "loss.png").is_file()
    assert run_train_policy(workdir, cfg, progress=False).cached


def test_ray_runs_the_same_cells_to_the_same_results(smoke):
    pytest.importorskip("ray", reason="the Ray smoke test needs ray (requirements-lerobot.txt)")
    import ray

    workdir, cfg, first = smoke
    policy = run_train_policy(workdir, cfg, progress=False)
    corrector = run_train_corrector(workdir, cfg, progress=False)
    cells = eval_cells(cfg, policy.path, corrector.path)
    try:
        results = run_cells(cells, ray_address="local", progress=False)
    finally:
        ray.shutdown()
    assert all(r.error is None for r in results)
    by_ray = sorted((outcome(e) for r in results for e in r.episodes), key=lambda e: (e["disturbance"] or "", e["horizon"], e["variant"], e["seed"]))
    local = [json.loads(line) for line in (first.path / "episodes.jsonl").read_text().splitlines()]
    local = sorted((outcome(e) for e in local), key=lambda e: (e["disturbance"] or "", e["horizon"], e["variant"], e["seed"]))
    assert by_ray == local


def test_rollouts_add_the_policys_own_episodes_to_the_corrector(smoke):
    from dataclasses import replace

    import numpy as np

    from vla_corrector.experiments.metaworld.collect import ROLLOUT_SEEDS
    from vla_corrector.experiments.metaworld.rollouts import FIRST_INDEX
    from vla_corrector.train import load_episodes_npz

    workdir, cfg, _ = smoke
    plain = run_train_corrector(workdir, cfg, progress=False)
    assert plain.cached  # without rollouts the key is the one it always was
    with_rollouts = replace(cfg, corrector=replace(cfg.corrector, rollouts=2))
    mixed = run_train_corrector(workdir, with_rollouts, progress=False)
    assert not mixed.cached and mixed.key != plain.key
    rollouts = json.loads((workdir / "rollouts" / "latest.json").read_text())
    z, a, index = load_episodes_npz(Path(rollouts["path"]) / "episodes.npz")
    length = cfg.eval.episode_length
    assert z.shape[0] == a.shape[0] == 2 * length * len(cfg.collect.tasks)  # full-length episodes
    assert sorted(set(index.tolist())) == [FIRST_INDEX, FIRST_INDEX + 1] and np.isfinite(z).all()
    demo_z, _, _ = load_episodes_npz(run_extract(workdir, cfg, progress=False).path / "episodes.npz")
    assert z.shape[1:] == demo_z.shape[1:]
    k = cfg.corrector.k
    assert mixed.summary["train"] + mixed.summary["val"] == plain.summary["train"] + plain.summary["val"] + 2 * (length - k)
    assert ROLLOUT_SEEDS.start == 3_000_000  # apart from the evaluation and tuning seeds


def test_an_object_goal_policy_is_evaluated_with_its_own_state(smoke):
    from dataclasses import replace

    from vla_corrector.experiments.metaworld.evaluate import _Loaded, policy_state_layout

    workdir, cfg, _ = smoke
    rich = replace(cfg, collect=replace(cfg.collect, state="object_goal"))
    policy = run_train_policy(workdir, rich, progress=False)
    assert policy.key != run_train_policy(workdir, cfg, progress=False).key
    spec = json.loads((policy.path / "spec.json").read_text())
    assert spec["state_dim"] == 10 and spec["max_state_dim"] == 10
    assert policy_state_layout(_Loaded.get(str(policy.path), "")[1]) == "object_goal"
    corrector = run_train_corrector(workdir, rich, progress=False)
    cells = [c for c in eval_cells(rich, policy.path, corrector.path) if c.horizon == 10 and c.disturbance is None]
    results = run_cells(cells, workers=2, progress=False)
    assert [r.error for r in results] == [None] * len(cells) and len(cells) == 3
    assert all(e["steps"] == cfg.eval.episode_length for r in results for e in r.episodes)


def test_a_policy_with_a_trained_vlm_has_its_own_latents(smoke):
    """``train_vlm`` is another policy (its own key) whose vision tower learned, so its latents (and the
    corrector's data) differ from those of the frozen random tower."""
    from dataclasses import replace

    import numpy as np

    from vla_corrector.train import load_episodes_npz

    workdir, cfg, _ = smoke
    trained = replace(cfg, policy=replace(cfg.policy, train_vlm=True))
    assert run_train_policy(workdir, trained, progress=False).key != run_train_policy(workdir, cfg, progress=False).key
    frozen_z = load_episodes_npz(run_extract(workdir, cfg, progress=False).path / "episodes.npz")[0]
    trained_z = load_episodes_npz(run_extract(workdir, trained, progress=False).path / "episodes.npz")[0]
    assert frozen_z.shape == trained_z.shape and not np.allclose(frozen_z, trained_z)


def test_every_cell_renders_as_the_dataset_was():
    """The sweep's, fit's and tune's cells all take their env from ``cell_env`` (so a coarse-mesh dataset's
    policy is never evaluated on full-mesh frames), and the mesh detail is another collect."""
    from dataclasses import replace

    cfg = smoke_config()
    coarse = replace(cfg, collect=replace(cfg.collect, mesh_faces=1000))
    assert coarse.cell_env() == {"image_size": cfg.collect.image_size, "mesh_faces": 1000,
                                 "episode_length": cfg.eval.episode_length}
    assert {c.mesh_faces for c in eval_cells(coarse, "p", "c")} == {1000}
    assert {c.mesh_faces for c in eval_cells(cfg, "p", "c")} == {None}
    assert coarse.collect.params() != cfg.collect.params()


def test_a_reused_env_gives_the_results_of_a_new_one(smoke):
    import numpy as np

    from vla_corrector.experiments.metaworld.evaluate import _Envs, run_cell

    workdir, cfg, _ = smoke
    policy = run_train_policy(workdir, cfg, progress=False)
    corrector = run_train_corrector(workdir, cfg, progress=False)
    cells = eval_cells(cfg, policy.path, corrector.path)
    cell = next(c for c in cells if c.variant == "truncation" and c.disturbance is None)
    other = next(c for c in cells if c.variant == "open_loop" and c.disturbance is not None)
    for config in list(_Envs.cache):
        _Envs.drop(config)
    fresh = run_cell(cell)
    run_cell(other)  # the same env, through a disturbed episode
    again = run_cell(cell)
    assert len(_Envs.cache) == 1
    assert [outcome(e) for e in again.episodes] == [outcome(e) for e in fresh.episodes]
    for column in fresh.traces[0]:  # NaN where the lag buffers are still filling, in both
        np.testing.assert_array_equal(again.traces[0][column], fresh.traces[0][column], err_msg=column)


def test_a_failing_cell_is_retried_then_reported(tmp_path):
    bad = EvalCell(task="plate-slide-v3", horizon=10, variant="open_loop", preset=None, seeds=(1_000_000,),
                   policy_dir=str(tmp_path / "no-policy"), corrector_dir="", episode_length=10)
    (result,) = run_cells([bad], workers=1, retries=1, progress=False)
    assert result.error is not None and "not a trained policy folder" in result.error
    assert result.attempts == 2 and result.episodes == []


def test_the_report_has_its_tables_and_plots(smoke, tmp_path):
    workdir, cfg, _ = smoke
    report = run_report(workdir, cfg, workers=1, progress=False, docs=tmp_path / "docs", command="smoke")
    for name in ("results.md", "summary.csv", "per_task.csv", "summary.json", "pareto.png", "efficiency_gain.png",
                 "scores.png", "interrupts_phase.png", "eta_sweep.png", "disturbances.png", "paired.csv"):
        assert (report.path / name).is_file() and (tmp_path / "docs" / name).is_file(), name
    text = (report.path / "results.md").read_text()
    assert "Produced by `smoke`" in text and "| 10 | open_loop |" in text and "| 50 | 48.72 |" in text
    assert "state: `agent_pos` (hand_x, hand_y, hand_z, gripper_opening)" in text
    assert "## Disturbance suite" in text and all(f"### {kind}" in text for kind in cfg.eval.disturbances)
    assert "## What changes the outcome here" in text and "**Paired outcomes.**" in text and "**The policy.**" in text
    assert "**Its training data.**" in text and (workdir / "fit" / "latest.json").is_file()
    summary = json.loads((report.path / "summary.json").read_text())
    rows = summary["rows"]
    monitored = sum(r["episodes"] for r in rows if r["variant"] != "open_loop")
    assert summary["diagnosis"]["pairs"] == monitored  # every monitored episode has its open-loop twin
    variants = ("open_loop", "truncation", "truncation_ogg")
    oracle = ("oracle_trigger", "oracle_trigger_ogg")
    assert {(r["disturbance"], r["horizon"], r["variant"]) for r in rows} == {
        (None, h, v) for h in cfg.eval.horizons for v in variants} | {
        (d, h, v) for d in cfg.eval.disturbances for h in cfg.eval.disturbance_horizons for v in variants + oracle}
    # every non-baseline row has its paired comparison, and the evidence sections are there
    assert {(p["disturbance"], p["horizon"], p["variant"]) for p in summary["paired"]} == {
        (r["disturbance"], r["horizon"], r["variant"]) for r in rows if r["variant"] != "open_loop"}
    assert all(p["diff_lo"] <= p["diff"] <= p["diff_hi"] for p in summary["paired"])
    for section in ("## Paired comparisons against open loop", "## Detection", "### Upper bound: the oracle trigger"):
        assert section in text, section
    assert {r["variant"] for r in summary["detection"]["rows"]} == {"truncation", "truncation_ogg"}


def test_episodes_end_at_the_success_and_the_oracle_interrupts_at_the_jump(smoke):
    workdir, cfg, first = smoke
    episodes = [json.loads(line) for line in (first.path / "episodes.jsonl").read_text().splitlines()]
    for e in episodes:
        assert e["steps"] == (e["success_step"] if e["success"] else cfg.eval.episode_length), e["cell"]
        if e["variant"].startswith("oracle"):
            # the muted detector never fires: the one Interrupt is the oracle's, at the jump's step
            want = [] if e["disturbed_at"] is None else [e["disturbed_at"]]
            assert e["interrupt_steps"] == want, e["cell"]


def test_a_shipped_run_drives_the_demo(smoke, tmp_path):
    from vla_corrector.experiments.metaworld.demo import Shipped, run_demo, ship

    workdir, cfg, _ = smoke
    policy = run_train_policy(workdir, cfg, progress=False)
    corrector = run_train_corrector(workdir, cfg, progress=False)
    provenance = {"task": cfg.collect.tasks[0], "horizon": 10, "eta": 1.0, "image_size": cfg.collect.image_size,
                  "episode_length": cfg.eval.episode_length}
    root = ship(policy.path, corrector.path, provenance, cfg.eval.preset, tmp_path / "shipped")
    shipped = Shipped.load(root)
    assert shipped.preset == cfg.eval.preset
    rows, paired = run_demo(episodes=1, workers=1, progress=False, shipped=shipped)
    assert [r["variant"] for r in rows] == ["open_loop", "truncation", "truncation_ogg"]
    assert [(p["variant"], p["pairs"]) for p in paired] == [("truncation", 1), ("truncation_ogg", 1)]
    # the demo's episodes are the held-out report's (same held-out seeds, models and settings)
    from vla_corrector.experiments.metaworld.heldout import HeldoutParams, run_heldout

    params = HeldoutParams(tasks=cfg.collect.tasks, horizons=(10,), episodes=1, block=1, disturbances=(),
                           episode_length=cfg.eval.episode_length)
    held = run_heldout(tmp_path / "heldout", params, workers=1, progress=False, models=shipped)
    assert "## Paired comparisons against open loop" in (held.path / "results.md").read_text()
    heldout = [json.loads(line) for line in (held.path / "episodes.jsonl").read_text().splitlines()]
    for row in rows:
        (same,) = [e for e in heldout if e["variant"] == row["variant"]]
        assert row["success_rate"] == float(same["success"]) and row["mean_calls"] == same["calls"]
    (root / "corrector" / "config.json").unlink()
    with pytest.raises(FileNotFoundError, match="incomplete"):
        Shipped.load(root)


def test_tune_calibrates_the_detector_on_observe_only_tuning_episodes(smoke):
    import numpy as np

    from vla_corrector.experiments.metaworld.collect import TUNE_SEEDS
    from vla_corrector.experiments.metaworld.disturb import KINDS
    from vla_corrector.experiments.metaworld.evaluate import config_from_dict, detector_config
    from vla_corrector.experiments.metaworld.tune import Stream, TuneParams, assess, config_to_dict, run_tune

    workdir, cfg, _ = smoke
    params = TuneParams(horizon=10, episodes=1, disturbed_episodes=1, budget=1.0, motion_quantiles=(0.2,))
    tuned = run_tune(workdir, cfg, params, workers=1, progress=False)
    data = np.load(tuned.path / "tune_data.npz")
    assert all(s in TUNE_SEEDS for s in data["seed"].tolist())  # never an evaluation seed
    plain, shaken = data["disturbance"] == "", data["disturbance"] != ""
    assert plain.sum() == len(cfg.collect.tasks) * params.episodes
    assert shaken.sum() == len(cfg.collect.tasks) * len(KINDS) * params.disturbed_episodes  # push-v3 has both
    assert not set(data["seed"][plain].tolist()) & set(data["seed"][shaken].tolist())  # seeds of their own
    # the choice is the best candidate within the budget, and replays to what the stage reported
    # episodes end at their success: each stream is its first `steps` values (NaN padding after them)
    assert all(1 <= n <= cfg.eval.episode_length and np.isnan(s[n:]).all()
               for s, n in zip(data["score"], data["steps"], strict=True))
    streams = [Stream(s[:n], e[:n], None if j < 0 else int(j), m[:n])
               for s, e, j, n, m in zip(data["score"], data["smoothed"], data["jump"], data["steps"], data["motion"],
                                        strict=True)]
    candidates = json.loads((tuned.path / "candidates.json").read_text())
    preset = detector_config(str(tuned.path / "preset.json"))
    mine = assess(config_to_dict(preset), streams)
    assert mine.options in [config_to_dict(config_from_dict(c["options"])) for c in candidates]
    assert (mine.rate, mine.detected) == (tuned.summary["chosen"]["rate"], tuned.summary["chosen"]["detected"])
    within = [c for c in candidates if c["rate"] <= params.budget]
    if within:
        assert mine.rate <= params.budget
        assert mine.detected == max(c["detected"] for c in within)
    expected = "disturbances" if (data["jump"] >= 0).any() else "floor within the alarm budget"
    assert tuned.summary["calibration"] == expected
    assert (tuned.path / "tune.png").stat().st_size > 0
    assert run_tune(workdir, cfg, params, workers=1, progress=False).cached
    # the motion floor: tuned apart among the candidates that have one, written beside the preset
    moving = detector_config(str(tuned.path / "preset_motion.json"))
    assert moving.motion_floor is not None and preset.motion_floor is None
    assert moving.motion_floor == pytest.approx(float(np.nanquantile(
        np.concatenate([m[: (n if j < 0 else j)] for m, n, j in zip(data["motion"], data["steps"], data["jump"],
                                                                     strict=True)]), 0.2)))
    again = assess(config_to_dict(moving), streams)
    assert (again.rate, again.detected) == (tuned.summary["motion"]["rate"], tuned.summary["motion"]["detected"])
    # the frontier reads the stage back and replays its presets as the stage did
    from vla_corrector.experiments.metaworld.frontier import SMOKE as FRONTIER_SMOKE
    from vla_corrector.experiments.metaworld.frontier import run_frontier

    bound = run_frontier(tuned.path, within=params.within, g=FRONTIER_SMOKE, progress=False)
    for name, key in (("preset.json", "chosen"), ("preset_motion.json", "motion")):
        replayed = bound["presets"][name]
        assert (replayed["rate"], replayed["detected"]) == (tuned.summary[key]["rate"], tuned.summary[key]["detected"])
    assert bound["candidates"] == FRONTIER_SMOKE.size and bound["streams"] == len(streams)
    # a shipped run with it evaluates the motion-floor variants beside the ablation's
    from vla_corrector.experiments.metaworld.demo import Shipped, ship
    from vla_corrector.experiments.metaworld.heldout import HeldoutParams, heldout_cells

    policy = run_train_policy(workdir, cfg, progress=False)
    corrector = run_train_corrector(workdir, cfg, progress=False)
    provenance = {"task": cfg.collect.tasks[0], "horizon": 10, "eta": 1.0, "image_size": cfg.collect.image_size,
                  "episode_length": cfg.eval.episode_length}
    shipped = Shipped.load(ship(policy.path, corrector.path, provenance, tuned.path / "preset.json",
                                workdir / "shipped-motion"))
    assert shipped.motion_preset is not None
    cells = heldout_cells(shipped, HeldoutParams(tasks=cfg.collect.tasks, episodes=1, block=1, oracle_latent=False))
    variants = {(c.variant, c.disturbance) for c in cells}
    assert {("truncation_motion", None), ("truncation_ogg_motion", "goal-after-grasp")} <= variants
    assert all(c.preset == shipped.motion_preset for c in cells if c.variant.endswith("_motion"))
    plain = heldout_cells(shipped, HeldoutParams(tasks=cfg.collect.tasks, episodes=1, block=1, oracle_latent=False,
                                                 variants=("open_loop", "truncation")))
    assert {c.variant for c in plain} == {"open_loop", "truncation", "truncation_motion", "oracle_trigger"}
