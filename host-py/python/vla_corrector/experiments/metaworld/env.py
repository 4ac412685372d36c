"""A MetaWorld v3 task environment for the VLA-Corrector experiments.

One :class:`MetaWorldEnv` is one MetaWorld task (MT1), built as LeRobot's ``lerobot/envs/metaworld.py``
does, with the rendering settings measured on the project's CPU-only machines:

* ``metaworld.MT1(task, seed=benchmark_seed)``, ``mt1.train_classes[task](render_mode="rgb_array",
  camera_name="corner2", width=W, height=H)``, ``set_task(mt1.train_tasks[0])``, then
  ``_freeze_rand_vec = False`` and ``seeded_rand_vec = True``, and ``env.seed(s)`` right before every
  ``reset()`` (MetaWorld ignores ``reset(seed=...)``).  The initial object and goal placement (the
  task's "rand vec") is then a pure function of ``s``: same seed, same initial state, same frames.
* The corner2 camera, moved closer to the table as LeRobot does (``cam_pos = [0.75, 0.075, 0.7]``,
  :attr:`EnvConfig.lerobot_camera_pose`), rendered at a small size (64 x 64 by default) with shadows
  and reflections off in the renderer's scene flags, and multi-sample anti-aliasing off (both cost
  most of the frame time on Mesa's llvmpipe).  corner2 frames come out upside down *and* mirrored:
  they are flipped on both axes (``np.flip(frame, (0, 1))``), as LeRobot does.
* Every episode is a pure function of its seed, whatever ran before in the same env object:
  :meth:`MetaWorldEnv.reset` first puts back the model fields a disturbance or a task's reset can move
  (bodies, geoms, sites, ..., :data:`RESTORED_MODEL_PREFIXES`) and the physics state as they were when
  the env was built, so MetaWorld's reset starts where a fresh env's first reset does; after it, one
  ``mj_forward`` makes the frame-0 kinematics those of the model the reset left.  (MetaWorld's
  ``reset()`` runs the task's ``reset_model()`` twice, the second time after ``mj_resetData``, and
  push / pick-place / pick-place-wall / plate-slide / peg-unplug-side set ``model.site("goal").pos``
  after their last ``mj_forward``: frame 0 drew the marker where the *first* call put it, 0.06-0.16 m
  from the goal, and in push-v3 at the height the previous episode had left the puck at.)
* Episodes run for exactly :attr:`EnvConfig.episode_length` steps (300 by default).  There is no early
  stop on success: :meth:`MetaWorldEnv.step` never returns ``terminated=True``; it returns
  ``truncated=True`` on the last step and refuses further steps.  Success is recorded as
  :attr:`MetaWorldEnv.ever_succeeded` and :attr:`MetaWorldEnv.success_step` (the 1-based number of
  actions executed when ``info["success"]`` was first true), so every variant runs the same length.
* Actions are 4-D (``dx, dy, dz`` of the mocap target, scaled by 1/100 inside MetaWorld, and the gripper
  effort), bounded to ``[-1, 1]``.  Out-of-range components are clipped and *counted*
  (:attr:`MetaWorldEnv.clip_steps`, :attr:`MetaWorldEnv.clipped_components`,
  :attr:`MetaWorldEnv.max_clip_excess`, and per step ``info["clipped"]``); non-finite actions raise.

Observations are LeRobot observation dicts (:class:`Observation`, a read-only mapping with
:data:`IMAGE_KEY`, :data:`STATE_KEY`, ``"task"``; its frame is rendered when first read):

* ``observation.images.corner2``: float32 ``(3, H, W)`` in ``[0, 1]`` (absent with ``render=False``);
* ``observation.state``: float32, the MetaWorld obs dims of the :attr:`EnvConfig.state` layout
  (:data:`STATE_LAYOUTS`).  ``"agent_pos"`` (the default) is LeRobot's: the first 4 dims, the
  end-effector xyz and the normalized gripper opening (0 closed .. 1 open).  ``"object_goal"`` adds the
  main object's xyz (dims 4..6) and the goal's (dims 36..38): a 64-px frame shows the goal as about
  one pixel, which a tiny CPU-trained policy cannot read, while the paper's 224-px policies can;
* ``task``: the task text (LeRobot's ``TASK_DESCRIPTIONS``).

The uint8 ``(H, W, 3)`` frame (what a dataset stores) is :attr:`MetaWorldEnv.frame`, and the raw
39-dim MetaWorld observation (what the scripted experts read) is :attr:`MetaWorldEnv.raw_obs`.

Task-phase signals for a disturbance suite (:meth:`MetaWorldEnv.phase`, :class:`PhaseSignals`) are
read from MetaWorld's internals: ``_get_pos_objects()``, ``_target_pos``, ``tcp_center``,
``touching_main_object`` and the step's ``info`` (``grasp_success``, ``near_object``).

Rendering needs an OpenGL backend: ``MUJOCO_GL`` defaults to ``egl`` here (set before mujoco is
imported); :func:`rendering_available` says whether a context can be made.

A note on EGL contexts, measured here: gymnasium frees a renderer's ``MjrContext`` from its
``__del__`` with whatever GL context is current, which deletes the *current* context's framebuffers:
every later frame of another live env is silently black.  :meth:`MetaWorldEnv.close` therefore frees
the ``MjrContext`` with its own context current, and every render makes its own context current first.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import importlib
import time
import weakref
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from vla_corrector.experiments.metaworld.meshes import MeshReport, render_model
from vla_corrector.experiments.metaworld.stages import omit_added_defaults
from vla_corrector.experiments.metaworld.tasks import ALL_TASKS, task_text

__all__ = [
    "IMAGE_KEY",
    "STATE_KEY",
    "ACTION_DIM",
    "STATE_LAYOUTS",
    "STATE_NAMES",
    "check_state_layout",
    "check_mesh_faces",
    "state_layout_for_dim",
    "LEROBOT_CORNER2_POS",
    "RESTORED_MODEL_PREFIXES",
    "EnvConfig",
    "PhaseSignals",
    "Observation",
    "MetaWorldEnv",
    "rendering_available",
    "make_expert",
    "benchmark",
]

#: LeRobot observation key of the camera image.
IMAGE_KEY: Final = "observation.images.corner2"
#: LeRobot observation key of the proprioceptive state (``agent_pos``).
STATE_KEY: Final = "observation.state"
#: MetaWorld action size: xyz of the mocap target and the gripper effort.
ACTION_DIM: Final = 4
#: State layouts of ``observation.state``: name -> indices into the 39-dim MetaWorld observation
#: (``[0:3]`` hand xyz, ``[3]`` gripper opening, ``[4:7]`` main object xyz, ``[36:39]`` goal xyz).
STATE_LAYOUTS: Final[dict[str, tuple[int, ...]]] = {
    "agent_pos": (0, 1, 2, 3),
    "object_goal": (0, 1, 2, 3, 4, 5, 6, 36, 37, 38),
}
#: The feature names of each layout's dims, as a dataset stores them.
STATE_NAMES: Final[dict[str, tuple[str, ...]]] = {
    "agent_pos": ("hand_x", "hand_y", "hand_z", "gripper_opening"),
    "object_goal": ("hand_x", "hand_y", "hand_z", "gripper_opening", "object_x", "object_y", "object_z",
                    "goal_x", "goal_y", "goal_z"),
}


def check_state_layout(state: str) -> None:
    """Raises ``ValueError`` unless ``state`` names a layout of :data:`STATE_LAYOUTS`."""
    if state not in STATE_LAYOUTS:
        raise ValueError(f"state: expected one of {tuple(STATE_LAYOUTS)}, got {state!r}")


def check_mesh_faces(mesh_faces: int | None) -> None:
    """Raises ``ValueError`` unless ``mesh_faces`` is ``None`` or an int >= 100 (fewer faces would
    leave the arm's links visibly faceted at 64 px)."""
    if mesh_faces is not None and (isinstance(mesh_faces, bool) or not isinstance(mesh_faces, int) or mesh_faces < 100):
        raise ValueError(f"mesh_faces: expected None or an int >= 100, got {mesh_faces!r}")


def state_layout_for_dim(dim: int) -> str:
    """The layout of :data:`STATE_LAYOUTS` with ``dim`` dims (a trained policy's state size).

    Raises ``ValueError`` when no layout has that size."""
    for name, indices in STATE_LAYOUTS.items():
        if len(indices) == dim:
            return name
    sizes = {name: len(ix) for name, ix in STATE_LAYOUTS.items()}
    raise ValueError(f"state: no MetaWorld state layout has {dim} dims (layouts: {sizes})")


#: Prefixes of the ``MjModel`` arrays :meth:`MetaWorldEnv.reset` restores to their values at construction
#: (about 30 kB: every body, joint, dof, geom, site, camera, light, material, equality, actuator and tendon
#: field and ``qpos0``; not the meshes, textures and BVH).  Tasks' resets move bodies and the goal site
#: (``model.body("puck_goal").pos``, ``model.site("goal").pos``) and so does the disturbance suite.
RESTORED_MODEL_PREFIXES: Final = ("body_", "jnt_", "dof_", "geom_", "site_", "cam_", "light_", "mat_", "eq_",
                                  "actuator_", "tendon_", "qpos0", "qpos_spring")
#: The corner2 camera position LeRobot's MetaWorld env sets (``env.model.cam_pos[2]``).
LEROBOT_CORNER2_POS: Final = (0.75, 0.075, 0.7)

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EnvConfig:
    """How to build a :class:`MetaWorldEnv`.  Every field enters the stage fingerprints.

    Attributes:
        task: MetaWorld v3 task name, e.g. ``"pick-place-v3"``.
        image_size: Square frame size in pixels (``width = height``).
        episode_length: Steps per episode; no early stop on success.
        camera: MetaWorld camera name.
        lerobot_camera_pose: Move corner2 to LeRobot's pose (closer to the table).
        flip: Flip frames on both axes; ``None`` = only for corner2 (whose frames need it).
        shadows: Render shadows (about 4x slower on llvmpipe, so off).
        reflections: Render reflections (off: they cost frame time on llvmpipe).
        msaa_samples: Multi-sample anti-aliasing samples of the offscreen buffer (MuJoCo's default is 4;
            0 here: resolving it costs ~2x the frame on llvmpipe at 64 px).
        render: Render frames at all (``False`` for state-only uses such as expert checks).
        benchmark_seed: Seed of ``metaworld.MT1`` (the task object; episodes are seeded separately).
        state: The ``observation.state`` layout, a key of :data:`STATE_LAYOUTS`.
        mesh_faces: Render every mesh with at most about this many faces (:mod:`.meshes`; the physics
            keeps the full meshes); ``None``: the full meshes. At 1000 the Sawyer's 72,000 faces
            become about 14,000, and a 64 px frame renders in 10.8 ms instead of 23.1 on llvmpipe on an
            Intel Xeon 2.0 GHz (the collect stage's ``render_ms_per_frame``; 4.3 ms on an AMD EPYC).
    """

    task: str
    image_size: int = 64
    episode_length: int = 300
    camera: str = "corner2"
    lerobot_camera_pose: bool = True
    flip: bool | None = None
    shadows: bool = False
    reflections: bool = False
    msaa_samples: int = 0
    render: bool = True
    benchmark_seed: int = 0
    state: str = "agent_pos"
    mesh_faces: int | None = None

    def __post_init__(self) -> None:
        check_state_layout(self.state)
        check_mesh_faces(self.mesh_faces)
        if self.task not in ALL_TASKS:
            raise ValueError(f"task: unknown MetaWorld v3 task {self.task!r}")
        if not 8 <= self.image_size <= 1024:
            raise ValueError(f"image_size: expected 8..1024 pixels, got {self.image_size}")
        if self.episode_length < 1:
            raise ValueError(f"episode_length: expected >= 1, got {self.episode_length}")
        if self.msaa_samples < 0:
            raise ValueError(f"msaa_samples: expected >= 0, got {self.msaa_samples}")

    @property
    def flips(self) -> bool:
        """Whether frames are flipped on both axes."""
        return self.camera == "corner2" if self.flip is None else self.flip

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-able dict (:func:`~.stages.omit_added_defaults`)."""
        return omit_added_defaults(asdict(self))


@dataclass(frozen=True)
class PhaseSignals:
    """Task-phase signals read from MetaWorld's internals after the last reset or step.

    Attributes:
        step: Actions executed so far in this episode.
        hand_pos: End-effector position (``obs[:3]``), metres, world frame.
        tcp_center: Centre between the two finger pads (``env.tcp_center``), metres.
        gripper_opening: Normalized finger distance (``obs[3]``): 0 closed .. 1 open.
        obj_pos: Position of the main object (the first 3 numbers of ``_get_pos_objects()``).
        objects_pos: All object positions ``_get_pos_objects()`` (3 per object, e.g. stick + box).
        goal_pos: The goal (``_target_pos``); for pressing / turning tasks the point to press or reach.
        gripper_obj_dist: ``|tcp_center - obj_pos|``.
        obj_goal_dist: ``|obj_pos - goal_pos|``.
        touching: Both finger pads push on the main object (``touching_main_object``); ``None`` when
            the task's ``_get_id_main_object`` is broken (some v3 tasks still call mujoco-py APIs).
        grasped: ``touching`` and the gripper not fully open (``gripper_opening < 0.95``); ``False``
            when ``touching`` is ``None``.
        grasp_success: The task's own ``info["grasp_success"]`` of the last step (``False`` at reset).
        near_object: The task's own ``info["near_object"]`` of the last step (0 at reset).
        success: ``info["success"]`` of the last step.
    """

    step: int
    hand_pos: FloatArray
    tcp_center: FloatArray
    gripper_opening: float
    obj_pos: FloatArray
    objects_pos: FloatArray
    goal_pos: FloatArray
    gripper_obj_dist: float
    obj_goal_dist: float
    touching: bool | None
    grasped: bool
    grasp_success: bool
    near_object: float
    success: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (arrays as lists)."""
        out: dict[str, Any] = {}
        for k, v in asdict(self).items():
            out[k] = v.tolist() if isinstance(v, np.ndarray) else v
        return out


def make_expert(task: str) -> Any:
    """The scripted MetaWorld expert of ``task`` (``metaworld.policies.ENV_POLICY_MAP[task]()``).

    Its ``get_action(raw_obs)`` reads the 39-dim MetaWorld observation (:attr:`MetaWorldEnv.raw_obs`).
    """
    from metaworld.policies import ENV_POLICY_MAP

    cls: Any = ENV_POLICY_MAP[task]
    return cls()


_RENDER_PROBE: dict[str, bool | str] = {}


def rendering_available() -> tuple[bool, str]:
    """Whether an offscreen MuJoCo GL context can be created (``MUJOCO_GL``, default ``egl``).

    Returns ``(ok, reason)``; the probe runs once per process.
    """
    if "ok" not in _RENDER_PROBE:
        backend = os.environ.get("MUJOCO_GL", "egl")
        try:
            module: Any = importlib.import_module(f"mujoco.{backend}")
            ctx = module.GLContext(8, 8)
            ctx.make_current()
            ctx.free()
            _RENDER_PROBE.update(ok=True, reason=f"MUJOCO_GL={backend} works")
        except Exception as exc:  # noqa: BLE001 - any failure means no rendering
            _RENDER_PROBE.update(ok=False, reason=f"MUJOCO_GL={backend}: {type(exc).__name__}: {exc}")
    return bool(_RENDER_PROBE["ok"]), str(_RENDER_PROBE["reason"])


def _free_renderer(renderer: Any) -> None:
    """Free a gymnasium ``MujocoRenderer``'s GL resources, each with its own context current."""
    viewers = getattr(renderer, "_viewers", {})
    for viewer in list(viewers.values()):
        ctx = getattr(viewer, "opengl_context", None)
        try:
            if ctx is not None and getattr(ctx, "_context", None):
                ctx.make_current()
                viewer.con.free()
                ctx.free()
        except Exception:  # noqa: BLE001, S110 - best effort at shutdown
            pass
    viewers.clear()
    renderer.viewer = None


@dataclass
class _Timing:
    physics_s: float = 0.0
    physics_steps: int = 0
    render_s: float = 0.0
    frames: int = 0
    extra: dict[str, float] = field(default_factory=dict)


class Observation(Mapping[str, Any]):
    """LeRobot's observation dict of one env state, whose frame is rendered when first read.

    Keys: :data:`STATE_KEY`, ``"task"`` and, when the env renders, :data:`IMAGE_KEY` (float32
    ``(3, H, W)`` in ``[0, 1]``). Rendering costs ~20 ms a frame on llvmpipe, and an open-loop executor
    reads the image only when it calls the policy, so unread frames are never rendered. The frame must
    be read before the env's next ``step`` / ``reset``; a later read raises ``RuntimeError`` (it would be
    another state's frame).
    """

    def __init__(self, env: MetaWorldEnv, moment: int, state: npt.NDArray[np.float32]) -> None:
        self._env = env
        self._moment = moment
        self._state = state
        self._image: npt.NDArray[np.float32] | None = None
        self._keys = (STATE_KEY, "task", IMAGE_KEY) if env._viewer is not None else (STATE_KEY, "task")

    def __getitem__(self, key: str) -> Any:
        if key == STATE_KEY:
            return self._state
        if key == "task":
            return self._env.task_text
        if key == IMAGE_KEY and len(self._keys) == 3:
            if self._image is None:
                frame = self._env._frame_at(self._moment)
                self._image = np.ascontiguousarray(frame.transpose(2, 0, 1), dtype=np.float32) / np.float32(255.0)
            return self._image
        raise KeyError(key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys)

    def __len__(self) -> int:
        return len(self._keys)


class MetaWorldEnv:
    """One MetaWorld v3 task with seeded resets, corner2 frames and LeRobot observation dicts.

    Example::

        env = MetaWorldEnv(EnvConfig("pick-place-v3"))
        obs, info = env.reset(seed=1_000_000)
        expert = make_expert("pick-place-v3")
        while True:
            obs, reward, terminated, truncated, info = env.step(expert.get_action(env.raw_obs))
            if truncated:
                break
        print(env.ever_succeeded, env.success_step, env.clip_steps)
        env.close()
    """

    def __init__(self, config: EnvConfig) -> None:
        import metaworld
        import mujoco  # type: ignore[import-untyped]

        self.config = config
        self._mujoco = mujoco
        mt1 = metaworld.MT1(config.task, seed=config.benchmark_seed)  # type: ignore[no-untyped-call]
        size = config.image_size
        env = mt1.train_classes[config.task](
            render_mode="rgb_array" if config.render else None,
            camera_name=config.camera,
            width=size,
            height=size,
        )
        env.set_task(mt1.train_tasks[0])
        env._freeze_rand_vec = False
        env.seeded_rand_vec = True
        env.max_path_length = max(config.episode_length, 1)
        model = env.model
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, config.camera)
        if cam_id < 0:
            raise ValueError(f"camera: no camera {config.camera!r} in {config.task}")
        if config.camera == "corner2" and config.lerobot_camera_pose:
            model.cam_pos[cam_id] = LEROBOT_CORNER2_POS
        # The MjrContext copies these when the (lazy) offscreen viewer is created.
        model.vis.global_.offwidth = size
        model.vis.global_.offheight = size
        model.vis.quality.offsamples = config.msaa_samples
        self._env: Any = env
        self._viewer: Any = None
        #: The renderer's mesh simplification (``EnvConfig.mesh_faces``); ``None``: full meshes.
        self.mesh_report: MeshReport | None = None
        if config.render:
            ok, reason = rendering_available()
            if not ok:
                raise RuntimeError(f"rendering unavailable ({reason}); use EnvConfig(render=False)")
            viewer = env.mujoco_renderer._get_viewer("rgb_array")
            viewer.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(config.shadows)
            viewer.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(config.reflections)
            if config.mesh_faces is not None:
                coarse, self.mesh_report = render_model(model, config.mesh_faces)
                viewer.make_context_current()
                viewer.con.free()
                viewer.con = mujoco.MjrContext(coarse, mujoco.mjtFontScale.mjFONTSCALE_150)
                viewer._set_mujoco_buffer()
            self._viewer = viewer
            self._finalizer = weakref.finalize(self, _free_renderer, env.mujoco_renderer)
        self.task_text: str = task_text(config.task)
        self._expert: Any = None
        self._state_indices = list(STATE_LAYOUTS[config.state])
        self._raw_obs: FloatArray = np.zeros(39)
        self._frame: npt.NDArray[np.uint8] | None = None
        self._moment = 0  # counts observations handed out; 0: none yet
        self._last_info: dict[str, Any] = {}
        self._seed: int | None = None
        self._steps = 0
        self._done = True
        self._success_step: int | None = None
        self.clip_steps = 0
        self.clipped_components = 0
        self.max_clip_excess = 0.0
        self.timing = _Timing()
        # What reset() puts back before every MetaWorld reset: the model fields and the physics state as
        # built (after the camera move above), so no episode sees what an earlier one left.
        self._model0: dict[str, npt.NDArray[Any]] = {
            name: np.array(value, copy=True)
            for name in dir(model)
            if name.startswith(RESTORED_MODEL_PREFIXES)
            and isinstance(value := getattr(model, name), np.ndarray)
            and value.flags.writeable
        }
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._state0 = np.empty(mujoco.mj_stateSize(model, self._state_spec))
        mujoco.mj_getState(model, env.data, self._state0, self._state_spec)

    # ------------------------------------------------------------------ properties

    @property
    def inner(self) -> Any:
        """The underlying MetaWorld env (``SawyerXYZEnv``), for phase-triggered disturbances."""
        return self._env

    @property
    def raw_obs(self) -> FloatArray:
        """The last raw 39-dim MetaWorld observation (what the scripted experts read)."""
        return self._raw_obs

    @property
    def frame(self) -> npt.NDArray[np.uint8]:
        """The frame of the current state (rendered on first read), uint8 ``(H, W, 3)``, flipped per
        :attr:`EnvConfig.flips`."""
        if self._viewer is None or self._moment == 0:
            raise RuntimeError("no frame: rendering is off or reset() was not called")
        return self._frame_at(self._moment)

    @property
    def seed(self) -> int | None:
        """The seed of the current episode."""
        return self._seed

    @property
    def steps(self) -> int:
        """Actions executed in the current episode."""
        return self._steps

    @property
    def ever_succeeded(self) -> bool:
        """Whether ``info["success"]`` was true at any step of the current episode."""
        return self._success_step is not None

    @property
    def success_step(self) -> int | None:
        """1-based step count at the first success of this episode (``None``: not yet)."""
        return self._success_step

    @property
    def rand_vec(self) -> FloatArray:
        """The episode's initial object/goal placement vector (pure function of the seed)."""
        return np.array(self._env._last_rand_vec, dtype=np.float64)

    # ------------------------------------------------------------------ rendering

    def render_raw(self) -> npt.NDArray[np.uint8]:
        """Render the camera as gymnasium returns it (no flip), uint8 ``(H, W, 3)``."""
        if self._viewer is None:
            raise RuntimeError("rendering is off (EnvConfig.render=False)")
        t0 = time.perf_counter()
        self._viewer.make_context_current()
        img = np.asarray(self._env.render(), dtype=np.uint8)
        self.timing.render_s += time.perf_counter() - t0
        self.timing.frames += 1
        return img

    def render(self) -> npt.NDArray[np.uint8]:
        """Render the camera, flipped per :attr:`EnvConfig.flips`, uint8 ``(H, W, 3)`` (C-contiguous)."""
        img = self.render_raw()
        if self.config.flips:
            img = np.flip(img, (0, 1))
        return np.ascontiguousarray(img)

    # ------------------------------------------------------------------ episode

    def _observation(self) -> Observation:
        self._moment += 1
        self._frame = None
        return Observation(self, self._moment, self._raw_obs[self._state_indices].astype(np.float32))

    def _frame_at(self, moment: int) -> npt.NDArray[np.uint8]:
        """The frame of observation ``moment``, rendered on first use; the env must not have moved since."""
        if moment != self._moment:
            raise RuntimeError("observation read after the env moved on: its frame can no longer be rendered "
                               "(read the image before the next step or reset)")
        if self._frame is None:
            self._frame = self.render()
        return self._frame

    def reset(self, seed: int) -> tuple[Observation, dict[str, Any]]:
        """Start an episode whose initial state is a pure function of ``seed``.

        Restores the model fields and the physics state the env was built with (whatever an earlier
        episode or a disturbance changed), calls ``env.seed(seed)`` then ``env.reset()`` (MetaWorld
        ignores a seed passed to reset), runs ``mj_forward`` (so frame 0 shows the goal marker where the
        reset put it; the physics state is kept, so the steps are those without it) and clears the
        success and clipping counters.  The result is bit for bit that of a freshly built env's
        ``reset(seed)``.  Returns ``(observation, info)``; ``info`` has ``seed``, ``rand_vec`` (the
        initial placement) and ``is_success=False``.
        """
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed: expected a non-negative int, got {seed!r}")
        self._seed = int(seed)
        self._restore_as_built()
        self._env.seed(self._seed)
        raw, _ = self._env.reset()
        # Tasks set the goal marker (model.site("goal").pos) after their last mj_forward: compute the
        # kinematics of the model as reset left it, so frame 0 draws this episode's goal.
        self._forward_keeping_state()
        self._raw_obs = np.asarray(raw, dtype=np.float64)
        self._steps = 0
        self._done = False
        self._success_step = None
        self._last_info = {}
        self.clip_steps = 0
        self.clipped_components = 0
        self.max_clip_excess = 0.0
        obs = self._observation()
        info = {"seed": self._seed, "rand_vec": self.rand_vec.tolist(), "is_success": False}
        return obs, info

    def _restore_as_built(self) -> None:
        """Put the model fields of :data:`RESTORED_MODEL_PREFIXES` and the physics state (MuJoCo's
        ``mjSTATE_INTEGRATION``: time, qpos, qvel, act, warm start, controls, applied forces, mocap) back
        to their values at construction, and recompute what derives from them: what a fresh env's first
        reset starts from."""
        model, data = self._env.model, self._env.data
        for name, value in self._model0.items():
            np.copyto(getattr(model, name), value)
        self._mujoco.mj_setState(model, data, self._state0, self._state_spec)
        self._forward_keeping_state()

    def _forward_keeping_state(self) -> None:
        """``mj_forward`` (positions of bodies, sites, cameras ... from the model and qpos), then the
        integration state put back as it was: ``mj_forward`` also overwrites the solver's warm start
        (``qacc_warmstart``), which would move every later step by up to ~1e-4."""
        mujoco = self._mujoco
        model, data = self._env.model, self._env.data
        state = np.empty_like(self._state0)
        mujoco.mj_getState(model, data, state, self._state_spec)
        mujoco.mj_forward(model, data)
        mujoco.mj_setState(model, data, state, self._state_spec)

    def step(
        self, action: npt.ArrayLike
    ) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        """Execute one 4-D action; gymnasium's ``(obs, reward, terminated, truncated, info)``.

        ``terminated`` is always ``False`` (no early stop on success); ``truncated`` is ``True`` on
        step :attr:`EnvConfig.episode_length`, after which stepping raises until the next reset.
        Components outside ``[-1, 1]`` are clipped and counted (``info["clipped"]`` = number of
        clipped components this step); NaN/inf raises ``ValueError``.

        ``info`` holds MetaWorld's step info plus ``is_success`` (this step), ``ever_success``,
        ``success_step``, ``clipped`` and ``step``.
        """
        if self._done:
            raise RuntimeError("episode over (or never started): call reset(seed) first")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action: expected shape ({ACTION_DIM},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action: non-finite values {a.tolist()}")
        excess = np.abs(a) - 1.0
        n_clipped = int(np.count_nonzero(excess > 0.0))
        if n_clipped:
            self.clip_steps += 1
            self.clipped_components += n_clipped
            self.max_clip_excess = max(self.max_clip_excess, float(excess.max()))
            a = np.clip(a, -1.0, 1.0)
        t0 = time.perf_counter()
        raw, reward, _terminated, _truncated, info = self._env.step(a.astype(np.float32))
        self.timing.physics_s += time.perf_counter() - t0
        self.timing.physics_steps += 1
        self._raw_obs = np.asarray(raw, dtype=np.float64)
        self._steps += 1
        success = bool(info.get("success", 0.0))
        if success and self._success_step is None:
            self._success_step = self._steps
        truncated = self._steps >= self.config.episode_length
        self._done = truncated
        self._last_info = dict(info)
        out = dict(info)
        out.update(
            is_success=success,
            ever_success=self.ever_succeeded,
            success_step=self._success_step,
            clipped=n_clipped,
            step=self._steps,
        )
        return self._observation(), float(reward), False, truncated, out

    def expert_action(self) -> npt.NDArray[np.float32]:
        """The scripted expert's action for the current raw observation (built on first use)."""
        if self._expert is None:
            self._expert = make_expert(self.config.task)
        return np.asarray(self._expert.get_action(self._raw_obs), dtype=np.float32)

    def frame_if(self, change: Callable[[Any], None]) -> npt.NDArray[np.uint8]:
        """The frame :meth:`render` would give if ``change(inner_env)`` had happened now (for example
        the goal or the object moved), with everything put back afterwards: the model fields of
        :data:`RESTORED_MODEL_PREFIXES`, the physics state (``mjSTATE_INTEGRATION``), the task's
        ``_target_pos`` and the kinematics. The episode then goes on bit for bit as without the call."""
        model, data, inner = self._env.model, self._env.data, self._env
        fields = {name: getattr(model, name).copy() for name in self._model0}
        state = np.empty_like(self._state0)
        self._mujoco.mj_getState(model, data, state, self._state_spec)
        target = None if inner._target_pos is None else np.array(inner._target_pos, copy=True)
        try:
            change(inner)
            self._forward_keeping_state()
            return self.render()
        finally:
            for name, value in fields.items():
                np.copyto(getattr(model, name), value)
            inner._target_pos = target
            self._mujoco.mj_setState(model, data, state, self._state_spec)
            self._forward_keeping_state()

    # ------------------------------------------------------------------ phase signals

    def phase(self) -> PhaseSignals:
        """Task-phase signals of the current state (see :class:`PhaseSignals`)."""
        env = self._env
        raw = self._raw_obs
        objects = np.asarray(env._get_pos_objects(), dtype=np.float64).ravel().copy()
        obj = objects[:3].copy()
        goal_src = env._target_pos
        goal = np.asarray(goal_src if goal_src is not None else raw[-3:], dtype=np.float64).copy()
        tcp = np.asarray(env.tcp_center, dtype=np.float64).copy()
        touching: bool | None
        try:
            touching = bool(env.touching_main_object)
        except Exception:  # noqa: BLE001 - e.g. mujoco-py calls left in some v3 tasks
            touching = None
        opening = float(raw[3])
        info = self._last_info
        return PhaseSignals(
            step=self._steps,
            hand_pos=raw[:3].copy(),
            tcp_center=tcp,
            gripper_opening=opening,
            obj_pos=obj,
            objects_pos=objects,
            goal_pos=goal,
            gripper_obj_dist=float(np.linalg.norm(tcp - obj)),
            obj_goal_dist=float(np.linalg.norm(obj - goal)),
            touching=touching,
            grasped=bool(touching) and opening < 0.95,
            grasp_success=bool(info.get("grasp_success", False)),
            near_object=float(info.get("near_object", 0.0)),
            success=bool(info.get("success", 0.0)),
        )

    # ------------------------------------------------------------------ lifetime

    def close(self) -> None:
        """Free the GL context (safely, see the module docstring) and the MuJoCo env."""
        if self._viewer is not None:
            self._finalizer()
            self._viewer = None
        self._done = True

    def __enter__(self) -> MetaWorldEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def benchmark(
    task: str = "pick-place-v3", image_size: int = 64, frames: int = 100, steps: int = 500
) -> dict[str, float]:
    """Milliseconds per frame for the render settings (shadows/reflections, MSAA, the renderer's mesh
    detail) and physics steps/s.

    Every setting renders the frame of one seeded reset, after one warm-up frame, ``frames`` times in
    all: in 10 rounds that visit the settings in turn (interleaved, so a machine's drift moves them
    alike). Returns ``{"<shadows>_msaa<n>[_faces<m>]_ms": ..., "physics_steps_per_s": ...}``.
    """
    settings = [(True, 4, None), (True, 0, None), (False, 4, None), (False, 0, None),
                (False, 0, 2000), (False, 0, 1000), (False, 0, 500)]
    envs, seconds = [], [0.0] * len(settings)
    try:
        for shadows, msaa, faces in settings:
            env = MetaWorldEnv(EnvConfig(task, image_size=image_size, shadows=shadows, reflections=shadows,
                                         msaa_samples=msaa, mesh_faces=faces))
            envs.append(env)
            env.reset(0)
            env.render()
        rounds = 10
        for r in range(rounds):
            n = frames // rounds + (1 if r < frames % rounds else 0)
            for i, env in enumerate(envs):
                t0 = time.perf_counter()
                for _ in range(n):
                    env.render()
                seconds[i] += time.perf_counter() - t0
    finally:
        for env in envs:
            env.close()
    out: dict[str, float] = {}
    for (shadows, msaa, faces), dt in zip(settings, seconds, strict=True):
        key = f"{'shadows' if shadows else 'noshadows'}_msaa{msaa}" + (f"_faces{faces}" if faces else "") + "_ms"
        out[key] = round(1000 * dt / max(frames, 1), 2)
    with MetaWorldEnv(EnvConfig(task, render=False, episode_length=steps)) as env:
        env.reset(0)
        for _ in range(steps):
            env.step(env.expert_action())
        out["physics_steps_per_s"] = round(env.timing.physics_steps / env.timing.physics_s, 1)
    return out
