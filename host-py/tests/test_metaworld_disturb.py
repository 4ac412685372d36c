"""The disturbance suite (vla_corrector.experiments.metaworld.disturb): phase-triggered, once per
episode, the same jump for a seed whatever runs it, within the task's sampling box."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("metaworld")

from vla_corrector.experiments.metaworld.disturb import DISTURBABLE_TASKS, GOAL_BODIES, TASKS_OF, Disturbance  # noqa: E402
from vla_corrector.experiments.metaworld.env import EnvConfig, MetaWorldEnv  # noqa: E402
from vla_corrector.experiments.metaworld.evaluate import EvalCell  # noqa: E402

SEED = 1_000_003


def expert_episode(task: str, kind: str, seed: int = SEED, steps: int = 150) -> tuple[Disturbance, list[Any]]:
    """An expert episode with the disturbance; the phase signals before and after it is called."""
    with MetaWorldEnv(EnvConfig(task, render=False, episode_length=steps)) as env:
        env.reset(seed)
        d = Disturbance(kind, seed)
        seen, phases = [], []
        while env.steps < steps:
            seen.append(env.phase())
            d(env, env.steps)
            phases.append(env.phase())
            env.step(env.expert_action())
        space = env.inner._random_reset_space
        return d, [seen, phases, np.asarray(space.low), np.asarray(space.high)]


@pytest.mark.parametrize(("kind", "task"), [(k, t) for k, tasks in TASKS_OF.items() for t in tasks])
def test_fires_once_at_the_phase_with_the_seeds_jump(kind: str, task: str) -> None:
    d, (seen, phases, low, high) = expert_episode(task, kind)
    assert d.fired_at is not None, "the expert reaches both phases on every disturbable task"
    at, trigger = phases[d.fired_at], seen[d.fired_at]
    # the state it fired on was the phase, and no earlier state was
    near = [p.gripper_obj_dist < d.near for p in seen]
    if kind == "object-at-grasp":
        phase = [n and not p.touching for n, p in zip(near, seen)]
    else:
        phase = [n and np.linalg.norm(p.obj_pos - seen[0].obj_pos) >= d.moved for n, p in zip(near, seen)]
    assert phase.index(True) == d.fired_at
    np.testing.assert_allclose(d.before, trigger.obj_pos if kind == "object-at-grasp" else trigger.goal_pos)
    before, after = np.asarray(d.before), np.asarray(d.after)
    lo, hi = (low[:3], high[:3]) if kind == "object-at-grasp" else (low[3:], high[3:])
    assert np.linalg.norm(after[:2] - before[:2]) >= d.shift  # a real jump in the table plane
    assert np.all(after[:2] >= lo[:2] - 1e-9) and np.all(after[:2] <= hi[:2] + 1e-9)  # within the sampling box
    if kind == "object-at-grasp":
        np.testing.assert_allclose(at.obj_pos, after, atol=1e-6)
        assert at.gripper_obj_dist > trigger.gripper_obj_dist  # it jumped away from the approaching gripper
    else:
        np.testing.assert_allclose(at.goal_pos, after, atol=1e-12)
        if task in GOAL_BODIES:  # the visible goal moved with it
            with MetaWorldEnv(EnvConfig(task, render=False)) as env:
                env.reset(SEED)
                d2 = Disturbance(kind, SEED)
                while d2.fired_at is None and env.steps < 150:
                    d2(env, env.steps)
                    env.step(env.expert_action())
                np.testing.assert_allclose(env.inner.model.body(GOAL_BODIES[task]).pos, after)
        assert all(np.allclose(p.goal_pos, before) for p in seen[: d.fired_at + 1])  # the goal stood still before
    again, _ = expert_episode(task, kind)
    assert (again.fired_at, again.before, again.after) == (d.fired_at, d.before, d.after)


def test_the_jump_is_a_function_of_the_seed_only() -> None:
    a, b = Disturbance("goal-after-grasp", 7), Disturbance("goal-after-grasp", 7)
    low, high = np.zeros(3), np.array([0.1, 0.1, 0.1])
    here = np.array([0.05, 0.05, 0.05])
    np.testing.assert_array_equal(a._target(here, low, high, 2), b._target(here, low, high, 2))
    assert not np.array_equal(a._target(here, low, high, 2), Disturbance("goal-after-grasp", 8)._target(here, low, high, 2))


def test_bad_disturbances_are_refused() -> None:
    with pytest.raises(ValueError, match="expected one of"):
        Disturbance("earthquake", 1)
    with MetaWorldEnv(EnvConfig("plate-slide-v3", render=False)) as env:
        env.reset(SEED)
        with pytest.raises(ValueError, match="has no object-at-grasp"):
            Disturbance("object-at-grasp", SEED)(env, 0)
    common: dict[str, Any] = {"horizon": 10, "variant": "open_loop", "preset": None, "seeds": (SEED,),
                              "policy_dir": "p", "corrector_dir": "c"}
    with pytest.raises(ValueError, match="has no object-at-grasp"):
        EvalCell(task="plate-slide-v3", disturbance="object-at-grasp", **common)
    assert set(DISTURBABLE_TASKS) == {t for tasks in TASKS_OF.values() for t in tasks}
    with pytest.raises(ValueError, match="expected one of"):
        EvalCell(task="push-v3", disturbance="wind", **common)
    assert EvalCell(task="push-v3", disturbance="goal-after-grasp", **common).key.endswith(
        "/open_loop/goal-after-grasp/seeds1000003-1000003")
    with pytest.raises(ValueError, match="None exactly for open_loop"):
        EvalCell(task="push-v3", **(common | {"preset": "reference_eval"}))
    with pytest.raises(ValueError, match="None exactly for open_loop"):
        EvalCell(task="push-v3", **(common | {"variant": "truncation"}))
