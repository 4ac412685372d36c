"""The disturbance suite: the paper's real-robot disturbance group, in simulation.

Two disturbances, each applied **once per episode**, **triggered by the task phase** (never a fixed
time) read from :meth:`~.env.MetaWorldEnv.phase`:

- ``object-at-grasp``: when the gripper is about to grasp the object (the finger centre within
  :attr:`Disturbance.near` of it, not yet touching it), the object jumps to a new place on the table;
- ``goal-after-grasp``: once the gripper has the object (it moved it by at least
  :attr:`Disturbance.moved` from where it started, with the fingers within :attr:`Disturbance.near`:
  lifted in pick tasks, pushed in push tasks), the goal jumps.

Where it jumps is a pure function of the episode seed (``numpy.random.default_rng([seed, kind])``):
the first of up to 1,000 uniform draws from the task's own sampling box for that object (MetaWorld's
``_random_reset_space``: places the expert and the policy have seen, so within reach) that lies at
least :attr:`Disturbance.shift` away in the table plane (the farthest draw when none does). Variants
and horizons of a seed therefore see the same jump, at the moment their own execution reaches the
phase.

Tasks (:data:`TASKS_OF`): ``object-at-grasp`` where the object is a free body at ``qpos[9:12]``
(``_set_obj_xyz``) sampled from a box; ``goal-after-grasp`` where the goal is ``_target_pos`` with a
visible marker (the ``goal`` site, and in plate-slide the ``puck_goal`` cabinet body, :data:`GOAL_BODIES`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from vla_corrector.experiments.metaworld.env import MetaWorldEnv

__all__ = ["KINDS", "DISTURBABLE_TASKS", "TASKS_OF", "GOAL_BODIES", "DETECTION_STEPS", "Disturbance", "place_goal",
           "place_object"]

FloatArray = npt.NDArray[np.float64]

#: The disturbances, in report order.
KINDS: Final = ("object-at-grasp", "goal-after-grasp")

#: Tasks whose object is a free body at ``qpos[9:12]`` and whose goal is the visible ``goal`` site.
_FREE_OBJECT: Final = ("push-wall-v3", "pick-place-v3", "push-v3", "pick-place-wall-v3")

#: The tasks each disturbance applies to (plate-slide's puck starts at a fixed place, so it has no
#: sampling box to jump within; its goal, the cabinet, has one).
TASKS_OF: Final = {"object-at-grasp": _FREE_OBJECT, "goal-after-grasp": ("plate-slide-v3", *_FREE_OBJECT)}

#: Every task with at least one disturbance.
DISTURBABLE_TASKS: Final = ("plate-slide-v3", *_FREE_OBJECT)

#: Steps after a disturbance's jump within which an Interrupt counts as detecting it (half a chunk of 50):
#: the ``tune`` stage calibrates the detector on it and the report measures it.
DETECTION_STEPS: Final = 25

#: Bodies that carry a task's visible goal and move with it.
GOAL_BODIES: Final = {"plate-slide-v3": "puck_goal"}


@dataclass
class Disturbance:
    """One episode's disturbance: call :meth:`__call__` before every step; it fires at most once.

    Attributes:
        kind: one of :data:`KINDS`.
        seed: the episode's env seed (it decides where the object or goal goes).
        near: finger-centre to object distance that counts as "about to grasp" / "holding", metres.
        moved: object displacement from its initial place that counts as "has it", metres.
        shift: least jump in the table plane, metres.
        fired_at: the step it fired at (``None``: not yet), and ``before`` / ``after`` the positions.
    """

    kind: str
    seed: int
    near: float = 0.05
    moved: float = 0.02
    shift: float = 0.05
    fired_at: int | None = None
    before: list[float] = field(default_factory=list)
    after: list[float] = field(default_factory=list)
    _start: Any = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"disturbance: expected one of {KINDS}, got {self.kind!r}")

    def __call__(self, env: MetaWorldEnv, step: int) -> None:
        """Fire if this is the phase (and it has not fired yet)."""
        if env.config.task not in TASKS_OF[self.kind]:
            raise ValueError(f"disturbance: {env.config.task} has no {self.kind} (only {TASKS_OF[self.kind]})")
        if self.fired_at is not None:
            return
        phase = env.phase()
        if self._start is None:
            self._start = phase.obj_pos.copy()
        if self.kind == "object-at-grasp":
            if phase.gripper_obj_dist < self.near and not phase.touching:
                self._move_object(env, phase.obj_pos)
                self.fired_at = step
        else:
            held = float(np.linalg.norm(phase.obj_pos - self._start)) >= self.moved
            if held and phase.gripper_obj_dist < self.near:
                self._move_goal(env, phase.goal_pos)
                self.fired_at = step

    def _target(self, current: FloatArray, low: FloatArray, high: FloatArray, salt: int) -> FloatArray:
        rng = np.random.default_rng([self.seed, salt])
        draws = rng.uniform(low, high, size=(1000, 3))
        dist = np.linalg.norm(draws[:, :2] - current[:2], axis=1)
        far = np.flatnonzero(dist >= self.shift)
        return np.asarray(draws[far[0]] if len(far) else draws[int(np.argmax(dist))], dtype=np.float64)

    def _move_object(self, env: MetaWorldEnv, pos: FloatArray) -> None:
        space = env.inner._random_reset_space
        target = self._target(pos, space.low[:3], space.high[:3], 1)
        target[2] = pos[2]  # it stays on the table
        place_object(env.inner, target)
        self.before, self.after = pos.tolist(), env.phase().obj_pos.tolist()

    def _move_goal(self, env: MetaWorldEnv, goal: FloatArray) -> None:
        import mujoco  # type: ignore[import-untyped]

        inner = env.inner
        space = inner._random_reset_space
        place_goal(inner, env.config.task, self._target(goal, space.low[3:], space.high[3:], 2))
        mujoco.mj_forward(inner.model, inner.data)
        self.before, self.after = goal.tolist(), env.phase().goal_pos.tolist()


def place_object(inner: Any, pos: FloatArray) -> None:
    """Puts the task's free object at ``pos`` (``qpos[9:12]``, at rest: MetaWorld's ``_set_obj_xyz``)."""
    inner._set_obj_xyz(pos)


def place_goal(inner: Any, task: str, pos: FloatArray) -> None:
    """Moves the task's goal to ``pos``: ``_target_pos``, the visible ``goal`` site and the bodies
    that carry it (:data:`GOAL_BODIES`); the caller runs ``mj_forward``."""
    inner._target_pos = pos
    inner.model.site("goal").pos = pos
    if task in GOAL_BODIES:
        inner.model.body(GOAL_BODIES[task]).pos = pos
