"""Determinism of MetaWorld episodes (issue 22, item 2): an episode is a pure function of (task, seed,
variant, horizon), whatever ran before in the same env object (the same worker process).

MetaWorld's ``reset()`` runs the task's ``reset_model()`` twice (once itself, once inside gymnasium's
``MujocoEnv.reset`` after ``mj_resetData``) and several tasks set the goal marker in the *model*
(``model.site("goal").pos``) after their last ``mj_forward``, so the marker drawn in frame 0 came from the
first call: in push-v3 at the height where the previous episode left the puck. These tests compare an
env that ran another (disturbed) episode first with a freshly built one, bit for bit: frame 0, the raw
observation, the physics state, the model's body/site/geom fields and the first steps' frames.

Needs metaworld + mujoco and an offscreen GL context (``MUJOCO_GL=egl``); skipped otherwise.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

np = pytest.importorskip("numpy")
pytest.importorskip("metaworld")
mujoco = pytest.importorskip("mujoco")

from vla_corrector.experiments.metaworld.disturb import DISTURBABLE_TASKS, TASKS_OF, Disturbance  # noqa: E402
from vla_corrector.experiments.metaworld.env import (  # noqa: E402
    STATE_KEY,
    EnvConfig,
    MetaWorldEnv,
    rendering_available,
)

_RENDER_OK, _RENDER_WHY = rendering_available()
pytestmark = pytest.mark.skipif(not _RENDER_OK, reason=f"no offscreen MuJoCo rendering: {_RENDER_WHY}")

SIZE = 64
SEED = 1_000_003
OTHER = 1_000_017  # the episode that runs before, in the same env
#: The disturbable tasks: push, plate-slide, pick-place and pick-place-wall drew a goal marker in frame 0
#: left over from the reset (push-v3's at a height that depended on the previous episode); push-wall's
#: was right all along.
TASKS = DISTURBABLE_TASKS
#: Model fields a disturbance or a reset may move (the goal site, goal bodies such as plate-slide's
#: cabinet) and their rendering counterparts.
MODEL_FIELDS = ("body_pos", "body_quat", "site_pos", "site_quat", "geom_pos", "geom_quat", "geom_rgba",
                "site_rgba", "cam_pos", "qpos0")
DATA_FIELDS = ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart", "xpos", "xquat",
               "geom_xpos", "site_xpos", "cam_xpos")


def config(task: str, episode_length: int = 300) -> EnvConfig:
    return EnvConfig(task, image_size=SIZE, episode_length=episode_length)


def run_before(env: MetaWorldEnv, seed: int = OTHER, steps: int = 100) -> Disturbance:
    """Another episode: the expert for ``steps`` steps with the goal jumping after the grasp."""
    env.reset(seed)
    d = Disturbance("goal-after-grasp", seed)
    while env.steps < steps:
        d(env, env.steps)
        env.step(env.expert_action())
    return d


def snapshot(env: MetaWorldEnv, steps: int = 3) -> dict[str, Any]:
    """Frame 0, observation, model and data fields right after a reset, then ``steps`` expert steps'
    frames and raw observations."""
    inner = env.inner
    model, data = inner.model, inner.data
    out: dict[str, Any] = {"frame0": env.frame.copy(), "raw0": env.raw_obs.copy(),
                           "target0": np.array(inner._target_pos, dtype=np.float64)}
    out.update({f"model.{k}": getattr(model, k).copy() for k in MODEL_FIELDS})
    out.update({f"data.{k}": getattr(data, k).copy() for k in DATA_FIELDS})
    out["data.time"] = np.array(data.time)
    for i in range(1, steps + 1):
        obs, *_ = env.step(env.expert_action())
        out[f"frame{i}"] = env.frame.copy()
        out[f"raw{i}"] = env.raw_obs.copy()
        out[f"state{i}"] = np.asarray(obs[STATE_KEY]).copy()
    return out


def assert_identical(got: dict[str, Any], want: dict[str, Any], what: str) -> None:
    assert got.keys() == want.keys()
    differ = []
    for k in want:
        a, b = np.asarray(got[k]), np.asarray(want[k])
        if a.shape != b.shape or a.tobytes() != b.tobytes():  # bit for bit (also -0.0 vs 0.0, NaN)
            if k.startswith("frame") and a.shape == b.shape:
                differ.append(f"{k}: {int(np.any(a != b, axis=-1).sum())} pixels")
            elif a.shape == b.shape:
                differ.append(f"{k}: max |diff| {float(np.max(np.abs(a.astype(float) - b.astype(float)))):.3g}")
            else:
                differ.append(f"{k}: shape {a.shape} vs {b.shape}")
    assert not differ, f"{what}: differs from a fresh env's: " + "; ".join(differ)


@pytest.fixture(scope="module")
def fresh() -> Iterator[dict[str, dict[str, Any]]]:
    """Each task's snapshot after ``reset(SEED)`` in a freshly built env (once per module)."""
    out = {}
    for task in TASKS:
        with MetaWorldEnv(config(task)) as env:
            env.reset(SEED)
            out[task] = snapshot(env)
    yield out


@pytest.mark.parametrize("task", TASKS)
def test_reset_after_a_disturbed_episode_is_a_fresh_envs_reset(task: str, fresh: dict[str, Any]) -> None:
    with MetaWorldEnv(config(task)) as env:
        d = run_before(env)
        assert d.fired_at is not None, "the goal jumped (the model's goal site / body moved) before the reset"
        env.reset(SEED)
        assert_identical(snapshot(env), fresh[task], f"{task}, reset({SEED}) after a disturbed episode")
        # and again after a plain episode of yet another seed
        env.reset(OTHER + 1)
        for _ in range(60):
            env.step(env.expert_action())
        env.reset(SEED)
        assert_identical(snapshot(env), fresh[task], f"{task}, reset({SEED}) after an undisturbed episode")


@pytest.mark.parametrize("task", TASKS)
def test_frame0_shows_the_episodes_goal(task: str) -> None:
    """The goal marker of frame 0 is where the episode's goal is: the frame equals one rendered after an
    explicit ``mj_forward`` (no kinematics left over from before the reset's last model edit), and the
    goal site is at ``_target_pos`` (the observation's goal)."""
    with MetaWorldEnv(config(task)) as env:
        run_before(env, steps=60)
        env.reset(SEED)
        frame0 = env.frame.copy()
        inner = env.inner
        site = inner.model.site("goal").id
        np.testing.assert_array_equal(inner.data.site_xpos[site], np.asarray(inner._target_pos))
        np.testing.assert_array_equal(env.raw_obs[36:39], np.asarray(inner._target_pos))
        mujoco.mj_forward(inner.model, inner.data)
        np.testing.assert_array_equal(env.render(), frame0)


def test_model_edits_of_an_episode_are_undone_by_reset() -> None:
    """Whatever an episode changed in the model (here fields no MetaWorld reset sets: a body's place, a
    geom's colour, the goal site's size), the next reset starts from the model as built."""
    task = "push-v3"
    with MetaWorldEnv(config(task)) as ref:
        ref.reset(SEED)
        want = snapshot(ref)
        model0 = {k: getattr(ref.inner.model, k).copy() for k in MODEL_FIELDS + ("site_size", "body_mass")}
    with MetaWorldEnv(config(task)) as env:
        env.reset(OTHER)
        model = env.inner.model
        model.body_pos[1] += 0.01  # the first body under the world (the table or the robot base)
        model.geom_rgba[:, :3] *= 0.5
        model.site("goal").size[:] *= 3.0
        model.body_mass[-1] *= 2.0
        env.inner.data.xfrc_applied[-1, :3] = 1.0  # and a force left applied in the data
        for _ in range(5):
            env.step(env.expert_action())
        env.reset(SEED)
        assert_identical(snapshot(env), want, f"{task}, reset after model edits")
        for k, v in model0.items():
            np.testing.assert_array_equal(getattr(env.inner.model, k), v, err_msg=k)


@pytest.mark.parametrize("task", ["push-v3", "peg-unplug-side-v3"])
def test_the_frame0_forward_changes_no_step(task: str) -> None:
    """The reset's extra ``mj_forward`` (for frame 0's marker) keeps the physics state: without it the
    steps are bit for bit the same (a bare ``mj_forward`` rewrites the solver's warm start and moved
    peg-unplug-side's observations by 2.5e-4 within 100 steps)."""
    traces = []
    for keep in (True, False):
        with MetaWorldEnv(EnvConfig(task, render=False, episode_length=100)) as env:
            if not keep:
                env._forward_keeping_state = lambda: None  # type: ignore[method-assign]
            env.reset(SEED)
            trace = [env.raw_obs.copy()]
            for _ in range(100):
                env.step(env.expert_action())
                trace.append(env.raw_obs.copy())
            traces.append(np.stack(trace))
    assert traces[0].tobytes() == traces[1].tobytes()


def episode_trace(env: MetaWorldEnv, seed: int, task: str) -> list[bytes]:
    """One episode of the cell (the expert, the goal jumping after the grasp where the task has that
    disturbance): every step's frame, raw observation and ``observation.state``, as bytes."""
    obs, _ = env.reset(seed)
    d = Disturbance("goal-after-grasp", seed) if task in TASKS_OF["goal-after-grasp"] else None
    trace = [env.frame.tobytes() + env.raw_obs.tobytes() + np.asarray(obs[STATE_KEY]).tobytes()]
    truncated = False
    while not truncated:
        if d is not None:
            d(env, env.steps)
        obs, _r, _term, truncated, _info = env.step(env.expert_action())
        trace.append(env.frame.tobytes() + env.raw_obs.tobytes() + np.asarray(obs[STATE_KEY]).tobytes())
    return trace


@pytest.mark.parametrize("task", ["push-v3", "pick-place-v3"])
def test_a_cell_in_two_orders_gives_the_same_traces(task: str) -> None:
    """The same two episodes run in the order A, B and B, A in one env each: per-step traces equal."""
    seeds = (SEED, OTHER)
    traces: list[dict[int, list[bytes]]] = []
    for order in (seeds, seeds[::-1]):
        with MetaWorldEnv(config(task, episode_length=60)) as env:
            traces.append({s: episode_trace(env, s, task) for s in order})
    for s in seeds:
        a, b = traces[0][s], traces[1][s]
        assert len(a) == len(b) == 61
        first = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), None)
        assert first is None, f"{task} seed {s}: the traces of the two orders differ from step {first} on"
