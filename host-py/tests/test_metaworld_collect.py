"""MetaWorld experiment layer (issue 8, part 1): env, stage caching, the collect stage.

Needs metaworld + mujoco (and lerobot for the dataset tests); skipped without them.  Rendering tests
need an offscreen GL context (MUJOCO_GL=egl by default) and are skipped with the reason otherwise.
"""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

np = pytest.importorskip("numpy")
pytest.importorskip("metaworld")
pytest.importorskip("mujoco")

from vla_corrector.experiments.metaworld import stages  # noqa: E402
from vla_corrector.experiments.metaworld.env import (  # noqa: E402
    IMAGE_KEY,
    STATE_KEY,
    STATE_LAYOUTS,
    EnvConfig,
    MetaWorldEnv,
    rendering_available,
    state_layout_for_dim,
)
from vla_corrector.experiments.metaworld.tasks import (  # noqa: E402
    ALL_TASKS,
    DEFAULT_TASKS,
    DIFFICULTY_TO_TASKS,
    resolve_tasks,
    split_of,
)

_RENDER_OK, _RENDER_WHY = rendering_available()
needs_render = pytest.mark.skipif(not _RENDER_OK, reason=f"no offscreen MuJoCo rendering: {_RENDER_WHY}")

SIZE = 32


@pytest.fixture(scope="module")
def env() -> Any:
    if not _RENDER_OK:
        pytest.skip(f"no offscreen MuJoCo rendering: {_RENDER_WHY}")
    e = MetaWorldEnv(EnvConfig("coffee-button-v3", image_size=SIZE))
    yield e
    e.close()


@pytest.fixture(scope="module")
def state_env() -> Any:
    """A fast-succeeding task without rendering."""
    e = MetaWorldEnv(EnvConfig("coffee-button-v3", render=False))
    yield e
    e.close()


# ---------------------------------------------------------------------------------------- tasks


def test_task_lists() -> None:
    assert [len(v) for v in DIFFICULTY_TO_TASKS.values()] == [28, 11, 6, 5]
    assert len(set(ALL_TASKS)) == 50
    for split in DIFFICULTY_TO_TASKS:
        assert sum(split_of(t) == split for t in DEFAULT_TASKS) >= 2, split
    assert resolve_tasks("reach,reach-v3,hard") == ("reach-v3",) + DIFFICULTY_TO_TASKS["hard"]
    with pytest.raises(ValueError, match="unknown"):
        resolve_tasks("no-such-task")


# ---------------------------------------------------------------------------------------- env


@needs_render
def test_observation_format(env: Any) -> None:
    obs, info = env.reset(3)
    img = obs[IMAGE_KEY]
    assert img.shape == (3, SIZE, SIZE) and img.dtype == np.float32
    assert 0.0 <= img.min() and img.max() <= 1.0 and img.std() > 0.05
    assert obs[STATE_KEY].shape == (4,) and obs[STATE_KEY].dtype == np.float32
    np.testing.assert_allclose(obs[STATE_KEY], env.raw_obs[:4].astype(np.float32))
    assert obs["task"] == "Push a button on the coffee machine"
    assert env.frame.shape == (SIZE, SIZE, 3) and env.frame.dtype == np.uint8
    np.testing.assert_allclose(img, env.frame.transpose(2, 0, 1) / 255.0, atol=1e-6)
    assert info["seed"] == 3 and len(info["rand_vec"]) >= 3


def test_state_layouts() -> None:
    with MetaWorldEnv(EnvConfig("push-v3", render=False, state="object_goal")) as e:
        for seed in (1, 2):
            obs, _ = e.reset(seed)
            state = obs[STATE_KEY]
            assert state.shape == (10,) and state.dtype == np.float32
            np.testing.assert_array_equal(state[:4], e.raw_obs[:4].astype(np.float32))
            phase = e.phase()  # MetaWorld's own object and goal, not read from the observation
            np.testing.assert_allclose(state[4:7], phase.obj_pos, atol=1e-6)
            np.testing.assert_allclose(state[7:], phase.goal_pos, atol=1e-6)
        obs, *_ = e.step(np.array([1.0, 0.0, 0.0, 0.0]))
        np.testing.assert_array_equal(obs[STATE_KEY], e.raw_obs[list(STATE_LAYOUTS["object_goal"])].astype(np.float32))
    assert state_layout_for_dim(4) == "agent_pos" and state_layout_for_dim(10) == "object_goal"
    with pytest.raises(ValueError, match="no MetaWorld state layout has 7 dims"):
        state_layout_for_dim(7)
    with pytest.raises(ValueError, match="state: expected one of"):
        EnvConfig("push-v3", state="full")
    # the default layout stays out of the dict that stage keys hash, so runs from before the option
    # keep their keys; another layout is in it
    assert "state" not in EnvConfig("push-v3").to_dict()
    assert EnvConfig("push-v3", state="object_goal").to_dict()["state"] == "object_goal"


@needs_render
def test_frames_are_rendered_only_when_read(env: Any) -> None:
    obs, _ = env.reset(4)
    before = env.timing.frames
    for _ in range(3):  # an open-loop executor between policy calls: observations never looked at
        obs, *_ = env.step(np.zeros(4))
    assert env.timing.frames == before
    assert set(obs) == {IMAGE_KEY, STATE_KEY, "task"} and len(obs) == 3
    first = obs[IMAGE_KEY]
    assert obs[IMAGE_KEY] is first and env.timing.frames == before + 1  # rendered once, then kept
    np.testing.assert_array_equal(env.frame.transpose(2, 0, 1) / np.float32(255.0), first)
    assert env.timing.frames == before + 1  # env.frame shares the observation's render
    stale, *_ = env.step(np.zeros(4))
    env.step(np.zeros(4))
    with pytest.raises(RuntimeError, match="moved on"):
        stale[IMAGE_KEY]
    np.testing.assert_array_equal(obs[STATE_KEY], obs[STATE_KEY])  # the state stays readable
    with pytest.raises(KeyError):
        obs["observation.images.other"]


@needs_render
def test_determinism(env: Any) -> None:
    obs_a, info_a = env.reset(11)
    frame_a, state_a = env.frame.copy(), obs_a[STATE_KEY].copy()
    for _ in range(5):
        env.step(env.expert_action())
    after_a = env.frame.copy()
    obs_b, info_b = env.reset(11)
    np.testing.assert_array_equal(env.frame, frame_a)
    np.testing.assert_array_equal(obs_b[STATE_KEY], state_a)
    assert info_a["rand_vec"] == info_b["rand_vec"]
    for _ in range(5):
        env.step(env.expert_action())
    np.testing.assert_array_equal(env.frame, after_a)
    # a second instance (a fresh process would build the same) agrees, and another seed differs
    with MetaWorldEnv(EnvConfig("coffee-button-v3", image_size=SIZE)) as other:
        obs_c, info_c = other.reset(11)
        np.testing.assert_array_equal(other.frame, frame_a)
        assert info_c["rand_vec"] == info_a["rand_vec"]
        _, info_d = other.reset(12)
        assert info_d["rand_vec"] != info_a["rand_vec"]
        assert not np.array_equal(other.frame, frame_a)
    # the fixture env still renders after the other env's GL context was freed
    env.reset(11)
    np.testing.assert_array_equal(env.frame, frame_a)


@needs_render
def test_flip_orientation(env: Any) -> None:
    env.reset(0)
    raw = env.render_raw()
    flipped = env.render()
    np.testing.assert_array_equal(flipped, raw[::-1, ::-1])
    # The red robot arm stands on the left, upper part of the corrected corner2 view (LeRobot pose);
    # gymnasium's raw corner2 frame has it bottom right.
    def red_centroid(img: Any) -> tuple[float, float]:
        r, g, b = (img[..., i].astype(int) for i in range(3))
        ys, xs = np.nonzero((r > 100) & (r > 2 * g) & (r > 2 * b))
        assert len(xs) > 10
        return float(ys.mean()), float(xs.mean())

    fy, fx = red_centroid(flipped)
    ry, rx = red_centroid(raw)
    assert fx < SIZE / 2 < rx
    assert fy < SIZE / 2 < ry


def test_no_early_stop(state_env: Any) -> None:
    state_env.reset(0)
    terminated_any = False
    truncated_at = None
    for t in range(1, 301):
        _, _, terminated, truncated, info = state_env.step(state_env.expert_action())
        terminated_any |= terminated
        if truncated:
            truncated_at = t
            break
    assert not terminated_any
    assert truncated_at == 300 and state_env.steps == 300
    assert state_env.ever_succeeded and state_env.success_step is not None
    assert state_env.success_step < 150  # succeeded long before the end, and it kept running
    assert info["ever_success"] and info["success_step"] == state_env.success_step
    with pytest.raises(RuntimeError, match="reset"):
        state_env.step(np.zeros(4))


def test_action_clipping_counted(state_env: Any) -> None:
    state_env.reset(1)
    _, _, _, _, info = state_env.step(np.array([2.0, -3.0, 0.5, 1.5]))
    assert info["clipped"] == 3
    _, _, _, _, info = state_env.step(np.array([0.1, 0.2, -0.3, 1.0]))
    assert info["clipped"] == 0
    assert state_env.clip_steps == 1 and state_env.clipped_components == 3
    assert state_env.max_clip_excess == pytest.approx(2.0)
    with pytest.raises(ValueError, match="non-finite"):
        state_env.step(np.array([np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        state_env.step(np.zeros(3))
    state_env.reset(1)
    assert state_env.clip_steps == 0  # counters are per episode


def test_phase_signals() -> None:
    with MetaWorldEnv(EnvConfig("pick-place-v3", render=False, episode_length=200)) as e:
        e.reset(4)
        p0 = e.phase()
        assert p0.obj_pos.shape == (3,) and p0.goal_pos.shape == (3,)
        assert p0.hand_pos.shape == (3,) and p0.tcp_center.shape == (3,)
        np.testing.assert_allclose(p0.goal_pos, e.raw_obs[-3:])  # MT1 is fully observable
        np.testing.assert_allclose(p0.obj_pos, e.raw_obs[4:7])
        assert p0.touching is False and not p0.grasped and p0.step == 0
        json.dumps(p0.to_dict())
        grasp_step = None
        dists = []
        while e.steps < 200:
            e.step(e.expert_action())
            p = e.phase()
            dists.append(p.gripper_obj_dist)
            if p.grasped and grasp_step is None:
                grasp_step = p.step
        assert grasp_step is not None and grasp_step < 120
        assert min(dists[:grasp_step]) < 0.5 * p0.gripper_obj_dist
        assert e.ever_succeeded and p.obj_goal_dist < 0.07


# ---------------------------------------------------------------------------------------- stages


def _count_calls() -> tuple[list[int], Any]:
    calls: list[int] = []

    def fn(out: Path) -> dict[str, Any]:
        calls.append(1)
        (out / "result.txt").write_text("x")
        return {"n": len(calls)}

    return calls, fn


def test_stage_cache_noop_and_rerun(tmp_path: Path, capsys: Any) -> None:
    calls, fn = _count_calls()
    r1 = stages.run_stage(tmp_path, "demo", {"a": 1, "b": [1, 2]}, fn)
    assert not r1.cached and calls == [1]
    assert (r1.path / "result.txt").read_text() == "x"
    done = json.loads((r1.path / "done.json").read_text())
    assert done["params"] == {"a": 1, "b": [1, 2]} and done["fingerprint"] == r1.key
    assert done["wall_time_s"] >= 0 and "CPUs" in done["machine"]
    r2 = stages.run_stage(tmp_path, "demo", {"b": [1, 2], "a": 1}, fn)  # same inputs, other order
    assert r2.cached and r2.key == r1.key and calls == [1]
    assert "cached" in capsys.readouterr().err
    r3 = stages.run_stage(tmp_path, "demo", {"a": 2, "b": [1, 2]}, fn)
    assert not r3.cached and r3.key != r1.key and calls == [1, 1]
    r4 = stages.run_stage(tmp_path, "next", {}, fn, upstream={"demo": r1})
    r5 = stages.run_stage(tmp_path, "next", {}, fn, upstream={"demo": r3})
    assert r4.key != r5.key and not r5.cached  # an upstream change reruns downstream
    r6 = stages.run_stage(tmp_path, "demo", {"a": 1, "b": [1, 2]}, fn, version="2")
    assert not r6.cached  # a code version bump reruns
    r7 = stages.run_stage(tmp_path, "demo", {"a": 1, "b": [1, 2]}, fn, force=True)
    assert not r7.cached and r7.key == r1.key


def test_stage_interrupted_reruns(tmp_path: Path) -> None:
    def crash(out: Path) -> dict[str, Any]:
        (out / "partial.bin").write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        stages.run_stage(tmp_path, "demo", {"a": 1}, crash)
    key = stages.stage_key("demo", {"a": 1})
    assert not (tmp_path / "demo" / key).exists()
    # a hard kill leaves a temporary directory behind: it is removed and the stage runs cleanly
    stale = tmp_path / "demo" / f".tmp-{key}-999999"
    stale.mkdir()
    (stale / "partial.bin").write_text("half")
    calls, fn = _count_calls()
    r = stages.run_stage(tmp_path, "demo", {"a": 1}, fn)
    assert not r.cached and calls == [1] and not stale.exists()
    assert sorted(p.name for p in r.path.iterdir()) == ["done.json", "result.txt"]
    assert stages.run_stage(tmp_path, "demo", {"a": 1}, fn).cached


def test_stage_rejects_non_json(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match="JSON"):
        stages.run_stage(tmp_path, "demo", {"a": object()}, lambda out: {})


# ---------------------------------------------------------------------------------------- collect


@needs_render
def test_collect_tiny_dataset(env: Any, tmp_path: Path, capsys: Any) -> None:
    pytest.importorskip("lerobot")
    from vla_corrector.experiments.metaworld import cli
    from vla_corrector.experiments.metaworld.collect import (
        CollectConfig,
        open_dataset,
        run_collect,
    )

    cfg = CollectConfig(
        tasks=("coffee-button-v3",), episodes=2, image_size=SIZE, max_steps=60, tail_steps=5
    )
    res = run_collect(tmp_path, cfg, progress=False)
    assert not res.cached
    s = res.summary
    assert s["episodes"] == 2 and s["tasks"]["coffee-button-v3"]["kept"] == 2
    records = [json.loads(line) for line in (res.path / "episodes.jsonl").read_text().splitlines()]
    kept = [r for r in records if r["kept"]]
    assert [r["seed"] for r in kept] == [0, 1]
    for r in kept:
        assert r["length"] == r["success_step"] + 5
    assert s["frames"] == sum(r["length"] for r in kept)

    ds = open_dataset(res)
    assert ds.num_episodes == 2 and len(ds) == s["frames"]
    eps = ds.meta.episodes
    assert eps[0]["dataset_from_index"] == 0
    assert eps[0]["dataset_to_index"] == kept[0]["length"] == eps[1]["dataset_from_index"]
    assert eps[1]["dataset_to_index"] == s["frames"]
    first = ds[0]
    last = ds[kept[0]["length"] - 1]
    second = ds[kept[0]["length"]]
    assert first["task"] == "Push a button on the coffee machine"
    assert int(first["episode_index"]) == 0 and int(second["episode_index"]) == 1
    assert int(second["frame_index"]) == 0 and int(last["frame_index"]) == kept[0]["length"] - 1
    assert tuple(first[IMAGE_KEY].shape) == (3, SIZE, SIZE)
    assert tuple(first["action"].shape) == (4,)
    assert bool(last["next.success"])
    acts = np.stack([ds[i]["action"].numpy() for i in range(len(ds))])
    assert np.abs(acts).max() <= 1.0

    # the stored first frame and state are the env's reset for seed 0 (PNG is lossless); the fixture
    # env has the same settings (episode length does not change frames)
    assert env.config.task == "coffee-button-v3" and env.config.image_size == SIZE
    obs, _ = env.reset(0)
    np.testing.assert_allclose(first[IMAGE_KEY].numpy(), obs[IMAGE_KEY], atol=1e-6)
    np.testing.assert_allclose(first[STATE_KEY].numpy(), obs[STATE_KEY], atol=1e-6)
    np.testing.assert_allclose(first["action"].numpy(), np.clip(env.expert_action(), -1, 1), atol=1e-6)

    # the same stage through the CLI is a no-op
    argv = ["collect", "--workdir", str(tmp_path), "--tasks", "coffee-button", "--episodes", "2",
            "--image-size", str(SIZE), "--max-steps", "60", "--tail-steps", "5", "--no-progress"]
    capsys.readouterr()
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    assert "cached" in captured.err and "coffee-button-v3" in captured.out
    assert len(list((tmp_path / "collect").glob("*/done.json"))) == 1

    # the object_goal layout: another key, and a 10-dim state with its names
    assert "state" not in cfg.params()["config"] and "state" not in cfg.params()["env"]
    rich = run_collect(tmp_path, replace(cfg, episodes=1, state="object_goal"), progress=False)
    assert rich.key != res.key and rich.summary["episodes"] == 1
    feature = open_dataset(rich).meta.features[STATE_KEY]
    assert tuple(feature["shape"]) == (10,) and feature["names"][4:] == ["object_x", "object_y", "object_z",
                                                                          "goal_x", "goal_y", "goal_z"]
    with MetaWorldEnv(EnvConfig("coffee-button-v3", render=False, state="object_goal")) as e:
        obs, _ = e.reset(0)
        np.testing.assert_allclose(open_dataset(rich)[0][STATE_KEY].numpy(), obs[STATE_KEY], atol=1e-6)
    # the collect command passes --state on: it finds that run
    capsys.readouterr()
    assert cli.main([*argv[:6], "1", *argv[7:], "--state", "object_goal"]) == 0
    assert f"cached {rich.path}" in capsys.readouterr().err
    assert len(list((tmp_path / "collect").glob("*/done.json"))) == 2


def test_seed_ranges_and_cli_help(capsys: Any) -> None:
    from vla_corrector.experiments.metaworld import cli
    from vla_corrector.experiments.metaworld.collect import (
        COLLECT_SEEDS,
        EVAL_SEEDS,
        TUNE_SEEDS,
        CollectConfig,
    )

    ranges = sorted([COLLECT_SEEDS, EVAL_SEEDS, TUNE_SEEDS], key=lambda r: r.start)
    for a, b in zip(ranges, ranges[1:]):
        assert a.stop <= b.start
    assert EVAL_SEEDS.seeds(3) == [1_000_000, 1_000_001, 1_000_002]
    with pytest.raises(ValueError, match="outside"):
        CollectConfig(tasks=("reach-v3",), episodes=10, seed_base=EVAL_SEEDS.start)
    for stage in ("collect", "expert-check"):
        with pytest.raises(SystemExit) as exc:
            cli.main([stage, "--help"])
        assert exc.value.code == 0
        assert "--workdir" in capsys.readouterr().out
    assert cli.main([]) == 2


def test_recovery_demos_schedule() -> None:
    from vla_corrector.experiments.metaworld.collect import CollectConfig

    half = CollectConfig(tasks=("push-wall-v3",), episodes=2, recovery_share=0.5)
    assert [half.recovery_kind("push-wall-v3", j) for j in range(6)] == [
        None, "object-at-grasp", None, "goal-after-grasp", None, "object-at-grasp"]
    # plate-slide has only the goal disturbance; basketball none
    assert [half.recovery_kind("plate-slide-v3", j) for j in range(4)] == [None, "goal-after-grasp", None,
                                                                            "goal-after-grasp"]
    assert all(half.recovery_kind("basketball-v3", j) is None for j in range(10))
    third = CollectConfig(tasks=("push-v3",), episodes=2, recovery_share=1 / 3)
    assert sum(third.recovery_kind("push-v3", j) is not None for j in range(30)) == 10
    none = CollectConfig(tasks=("push-v3",), episodes=2)
    assert all(none.recovery_kind("push-v3", j) is None for j in range(10))
    # the option is left out of the key at its default (old runs keep their keys), in it otherwise
    assert "recovery_share" not in none.params()["config"] and half.params()["config"]["recovery_share"] == 0.5
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="recovery_share"):
            CollectConfig(tasks=("push-v3",), episodes=2, recovery_share=bad)


@needs_render
def test_recovery_demos_are_disturbed_and_recovered(tmp_path: Path) -> None:
    pytest.importorskip("lerobot")
    from vla_corrector.experiments.metaworld.collect import CollectConfig, run_collect

    cfg = CollectConfig(tasks=("push-wall-v3",), episodes=2, image_size=SIZE, tail_steps=5, state="object_goal",
                        recovery_share=1.0)
    res = run_collect(tmp_path, cfg, progress=False)
    records = [json.loads(line) for line in (res.path / "episodes.jsonl").read_text().splitlines()]
    kept = [r for r in records if r["kept"]]
    assert [r["disturbance"] for r in records[:2]] == ["object-at-grasp", "goal-after-grasp"]
    assert len(kept) == 2 and res.summary["tasks"]["push-wall-v3"]["kept_disturbed"] == 2
    for r in kept:  # the expert saw the jump and still succeeded after it
        assert r["disturbed_at"] is not None and r["success_step"] > r["disturbed_at"]
