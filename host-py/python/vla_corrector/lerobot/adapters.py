"""LeRobot policies as ``ChunkPolicy`` for the adaptive-horizon executor, with Online Gradient
Guidance hooked into the stock sampler for the guided call only (docs/design.md sections 6 and 7).

Nothing of LeRobot is forked or patched at module level. A guided call installs a hook on the
policy *instance* for the duration of that call and removes it in ``finally``:

- Velocity samplers (pi0, pi05, SmolVLA; :class:`LeRobotFlowPolicy`). Their ``sample_actions``
  integrates with ``lerobot.policies.common.flow_matching.euler_integrate``, whose velocity is the
  closure ``lambda input_x_t, current_timestep: self.denoise_step(x_t=..., timestep=..., ...)``;
  the name ``self.denoise_step`` is looked up on every Euler step, so an instance attribute
  ``policy.model.denoise_step`` (a wrapper around the bound stock method) shadows the class method
  for exactly this call. This is the velocity computation RTC wraps too (``RTCProcessor.denoise_step``
  receives the same ``original_denoise_step_partial``), without switching RTC's config on. At
  step ``s`` (``tau = 1 + s * dt``, ``dt = -1/N``, as ``euler_integrate`` computes it, passed as
  the float32 ``timestep`` tensor) the wrapper calls the stock ``denoise_step``, then
  ``guide.velocity(v[0], x_tau[0], tau, s)``, which at guided steps updates in place::

      x0_hat = x_tau - tau * v,   a_hat = x0_hat[0, :A]
      v[0, :A] <- v[0, :A] - eta * (-tau * dloss/da_hat),   loss = 1 - cos(flat(M(Z_t, a_hat)), flat(dZ_corr))

  and returns the modified ``v`` to ``euler_integrate``, whose own update ``x <- x + dt * v``
  continues. ``v`` and ``x_tau`` are ``(C, max_action_dim)``, the policy's normalized and padded
  action space; only row 0 and the corrector's first ``A`` columns change.
- x0 sampler (X-VLA; :class:`XVLAChunkPolicy`). ``XVLAModel.generate_actions`` loops
  ``for i in range(steps, 0, -1)``: ``t = i / steps``, ``x_t = x1 * t + action * (1 - t)``,
  ``action = self.transformer(...)``: the transformer's output *is* the clean-chunk prediction
  ``x0_hat`` at that step, and the last one (after ``action_space.postprocess``, which trims to the
  real action dims) is the returned chunk. A ``register_forward_hook`` on ``policy.model.transformer``
  (removed in ``finally``) applies ``guide.x0`` to that output at every step ``s = steps - i`` with
  ``s % apply_every == 0``: ``x0[0, :A] <- x0[0, :A] - eta * dloss/da_hat``. The guided ``x0`` feeds
  the next step's ``x_t`` and, at the last step, is the returned chunk.

Where, in LeRobot 0.6.1: ``common/flow_matching.py`` ``euler_integrate`` lines 99 (``time = 1.0 +
step * dt``), 115 (``v_t = denoise_step_partial_call(x_t)``, which reaches our wrapper through the
closure), 117 (``x_t = x_t + dt * v_t``); the closures at ``smolvla/modeling_smolvla.py:760``,
``pi05/modeling_pi05.py:656``, ``pi0/modeling_pi0.py:689``; X-VLA ``xvla/modeling_xvla.py:260-271``
(loop, ``action = self.transformer(...)`` at 264, ``postprocess`` at 271).

An unguided call is the stock ``policy.predict_action_chunk`` untouched. Observations go through
the policy's own preprocessor pipeline (the same function for dataset frames at training time and
for env observations at evaluation time); ``to_env`` goes through its postprocessor.
"""

from __future__ import annotations

import contextlib
import inspect
from collections.abc import Callable, Iterator, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import torch

from vla_corrector.guidance import Guide
from vla_corrector.lerobot import latents as _latents

F32 = npt.NDArray[np.float32]

#: ``policy.name`` -> its latent extractor, per sampler kind.
VELOCITY_POLICIES: dict[str, Callable[[Any, dict[str, Any]], torch.Tensor]] = {
    "smolvla": _latents.smolvla_image_tokens,
    "pi05": _latents.pi05_image_tokens,
    "pi0": _latents.paligemma_image_tokens,
}
X0_POLICIES: dict[str, Callable[[Any, dict[str, Any]], torch.Tensor]] = {
    "xvla": _latents.xvla_image_tokens,
}


def _as_f32_numpy(t: torch.Tensor) -> F32:
    """``t`` as a float32 C-contiguous numpy array on the CPU (a view of ``t`` when it already is one)."""
    out: F32 = np.ascontiguousarray(t.detach().to(device="cpu", dtype=torch.float32).numpy(), dtype=np.float32)
    return out


def _update_in_place(chunk: torch.Tensor, update: Callable[[F32], float | None]) -> float | None:
    """Runs ``update`` on ``chunk`` (``(C, Ad)``) in place: directly on its memory when it is a
    float32 C-contiguous CPU tensor, else on a float32 copy written back when ``update`` changed it."""
    if chunk.dtype == torch.float32 and chunk.device.type == "cpu" and chunk.is_contiguous():
        view: F32 = chunk.detach().numpy()
        return update(view)
    work = _as_f32_numpy(chunk).copy()
    loss = update(work)
    if loss is not None:
        with torch.no_grad():
            chunk.copy_(torch.from_numpy(work).to(dtype=chunk.dtype, device=chunk.device))
    return loss


def _check_finite(key: str, value: Any) -> None:
    """``ValueError`` when the observation value ``obs[key]`` (a tensor or an array) holds a NaN or an
    infinity, naming the key, the first such index and the value."""
    tensor = torch.as_tensor(value)
    if not (tensor.is_floating_point() or tensor.is_complex()):
        return
    bad = (~torch.isfinite(tensor)).nonzero()
    if bad.shape[0]:
        index = tuple(int(i) for i in bad[0])
        raise ValueError(
            f"obs[{key!r}]: {float(tensor[index])} at index {list(index)} (of shape {tuple(tensor.shape)}); "
            "an observation must hold finite values"
        )


class LeRobotChunkPolicy:
    """What every LeRobot adapter shares: preprocessing, latents, ``to_env``, ``reset``, checks.

    Args:
        policy: a stock LeRobot ``PreTrainedPolicy`` (batch size 1 is used).
        preprocessor: its preprocessor pipeline (``make_<policy>_pre_post_processors(...)[0]``):
            observation dict -> model batch (batch dim, tokenized task, normalized state).
        postprocessor: its postprocessor pipeline: normalized action -> env action.
    """

    supports_guidance: bool = True

    def __init__(self, policy: Any, preprocessor: Any, postprocessor: Any) -> None:
        self.policy = policy
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        self._latent_shape: tuple[int, int] | None = None
        policy.eval()

    # -- shapes -----------------------------------------------------------------------------

    @property
    def name(self) -> str:
        """``policy.name`` (``"smolvla"``, ``"pi05"``, ``"pi0"``, ``"xvla"``)."""
        return str(self.policy.name)

    @property
    def action_dim(self) -> int:
        """The real action dims (``config.output_features["action"].shape[0]``): the width of
        :meth:`predict_chunk`'s output."""
        return int(self.policy.config.output_features["action"].shape[0])

    @property
    def model_action_dim(self) -> int:
        """The padded width the sampler works on (``config.max_action_dim``)."""
        return int(self.policy.config.max_action_dim)

    @property
    def chunk_size(self) -> int:
        """``C``, actions per call."""
        return int(self.policy.config.chunk_size)

    @property
    def image_keys(self) -> list[str]:
        """The camera keys an observation must hold (``config.image_features`` without the
        ``empty_camera_*`` placeholders the policy pads in itself)."""
        return [k for k in self.policy.config.image_features if ".empty_camera_" not in k]

    @property
    def latent_shape(self) -> tuple[int, int]:
        """``(L, D)`` of :meth:`latents`, measured once on a blank observation (zeros images and
        state, task ``"task"``) and cached."""
        if self._latent_shape is None:
            cfg = self.policy.config
            obs: dict[str, Any] = {k: torch.zeros(tuple(cfg.input_features[k].shape)) for k in self.image_keys}
            if cfg.robot_state_feature is not None:
                obs["observation.state"] = torch.zeros(tuple(cfg.robot_state_feature.shape))
            obs["task"] = "task"
            z = self.latents(obs)
            self._latent_shape = (int(z.shape[0]), int(z.shape[1]))
        return self._latent_shape

    # -- observation path -------------------------------------------------------------------

    def preprocess(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        """The model batch for one observation: ``obs`` (keys ``observation.images.*`` as
        ``(3, H, W)`` float in [0, 1], ``observation.state``, ``task``, as a ``LeRobotDataset`` frame or
        LeRobot's ``preprocess_observation`` of an env observation gives them; numpy arrays are taken
        as tensors as they are, no layout change) through the policy's preprocessor. Raises ``ValueError`` naming a missing camera,
        state or task, a camera or state holding a NaN or infinity, and a state whose shape is not the
        policy's ``input_features`` one, before the policy runs."""
        if not isinstance(obs, Mapping):
            raise TypeError(f"obs: expected a mapping (a LeRobot observation dict), got {type(obs).__name__}")
        missing = [k for k in self.image_keys if k not in obs]
        if missing:
            raise ValueError(
                f"obs is missing the camera(s) {missing} that this {self.name} policy expects "
                f"(image features {self.image_keys}; obs has {sorted(obs)})"
            )
        if self.policy.config.robot_state_feature is not None and "observation.state" not in obs:
            raise ValueError(f"obs is missing 'observation.state' (obs has {sorted(obs)})")
        if "task" not in obs:
            raise ValueError(f"obs is missing 'task', the language instruction (obs has {sorted(obs)})")
        raw = {k: torch.from_numpy(np.asarray(v)) if isinstance(v, np.ndarray) else v for k, v in obs.items()}
        self._check_observation(raw)
        batch: dict[str, Any] = self.preprocessor(raw)
        return batch

    def _check_observation(self, raw: Mapping[str, Any]) -> None:
        """``ValueError`` naming the key of a camera or state that is not finite, or of a state whose
        shape is not ``config.robot_state_feature.shape`` (a bad observation, before the policy sees it)."""
        state = self.policy.config.robot_state_feature
        if state is not None:
            got = tuple(torch.as_tensor(raw["observation.state"]).shape)
            want = tuple(int(n) for n in state.shape)
            if got != want:
                raise ValueError(
                    f"obs['observation.state']: expected shape {want} (this {self.name} policy's input "
                    f"feature observation.state), got shape {got}"
                )
        keys = [*self.image_keys, *(["observation.state"] if state is not None else [])]
        for key in keys:
            _check_finite(key, raw[key])

    def latents(self, obs: Mapping[str, Any]) -> F32:
        """``Z_t``, float32 ``(L, D)``: the policy's image tokens for ``obs`` (see
        :mod:`vla_corrector.lerobot.latents` for which module output, per backbone)."""
        return self.latents_of_batch(self.preprocess(obs))

    def latents_of_batch(self, batch: dict[str, Any]) -> F32:
        """:meth:`latents` of an already preprocessed batch (batch size 1)."""
        with torch.no_grad():
            z = self._image_tokens(batch)
        if z.ndim != 3 or z.shape[0] != 1:
            raise ValueError(f"latents: expected batch size 1, got a batch of shape {tuple(z.shape)}")
        if self._latent_shape is None:
            self._latent_shape = (int(z.shape[1]), int(z.shape[2]))
        return _as_f32_numpy(z[0])

    def _image_tokens(self, batch: dict[str, Any]) -> torch.Tensor:
        """``(1, L, D)`` image tokens of a preprocessed batch (per backbone)."""
        raise NotImplementedError

    def normalized_action(self, obs: Mapping[str, Any]) -> F32:
        """The ``action`` of a dataset frame in the policy's normalized action space (the policy's
        preprocessor, ``MEAN_STD``: ``(a - mean) / std``): what :meth:`predict_chunk` returns and so
        what the corrector takes, at training (``train.extract_episodes(..., action_fn=this)``) and at
        run time alike. float32 ``(action_dim,)``."""
        if not isinstance(obs, Mapping) or "action" not in obs:
            raise ValueError("obs: expected a frame with an 'action' (a LeRobotDataset item)")
        action = self.preprocess(obs)["action"]
        flat = _as_f32_numpy(torch.as_tensor(action)).reshape(-1)
        if flat.shape[0] < self.action_dim:
            raise ValueError(f"action: expected {self.action_dim} values, got {flat.shape[0]}")
        return np.ascontiguousarray(flat[: self.action_dim])

    def to_env(self, action: Any) -> F32:
        """One normalized action ``(action_dim,)`` (a row of :meth:`predict_chunk`) -> the env action
        through the policy's postprocessor (``MEAN_STD``: ``a * std + mean``), float32 ``(action_dim,)``."""
        a = torch.as_tensor(np.asarray(action, dtype=np.float32))
        if a.shape != (self.action_dim,):
            raise ValueError(f"action: expected shape ({self.action_dim},), got {tuple(a.shape)}")
        out = self.postprocessor(a[None])
        return _as_f32_numpy(torch.as_tensor(out)).reshape(self.action_dim)

    def reset(self) -> None:
        """Episode start: the policy's queues and any stateful pipeline step."""
        self.policy.reset()
        for pipeline in (self.preprocessor, self.postprocessor):
            reset = getattr(pipeline, "reset", None)
            if callable(reset):
                reset()

    def check_corrector(self, corrector: Any) -> None:
        """Raises ``ValueError`` unless ``corrector`` (``vla_corrector.Corrector``) fits this policy:
        ``token_dim == D`` of :meth:`latents` and ``action_dim <= ``:attr:`action_dim`."""
        _, d = self.latent_shape
        if int(corrector.token_dim) != d:
            raise ValueError(
                f"corrector token_dim {corrector.token_dim} != {d}, the width of this {self.name} policy's "
                f"image tokens (latents are {self.latent_shape})"
            )
        if int(corrector.action_dim) > self.action_dim:
            raise ValueError(
                f"corrector action_dim {corrector.action_dim} > {self.action_dim}, the action dims of this "
                f"{self.name} policy"
            )

    def _check_guide(self, guide: Guide) -> None:
        if not isinstance(guide, Guide):
            raise TypeError(f"guide: expected a vla_corrector.Guide or None, got {type(guide).__name__}")
        if guide.action_dim < 1 or guide.action_dim > self.action_dim:
            raise ValueError(
                f"guide.action_dim {guide.action_dim}: the corrector must act on 1..{self.action_dim} "
                f"action dims of this {self.name} policy"
            )
        tokens = getattr(guide.session, "tokens", None)
        if isinstance(tokens, int) and self._latent_shape is not None and tokens != self._latent_shape[0]:
            raise ValueError(f"guide session holds {tokens} tokens, this policy's latents have {self._latent_shape[0]}")

    @staticmethod
    def _chunk(actions: torch.Tensor) -> F32:
        if actions.ndim != 3 or actions.shape[0] != 1:
            raise ValueError(f"expected a (1, C, A) chunk, got {tuple(actions.shape)}")
        return _as_f32_numpy(actions[0])


class LeRobotFlowPolicy(LeRobotChunkPolicy):
    """A LeRobot velocity (flow-matching, Euler) policy: SmolVLA, pi05, pi0, as ``ChunkPolicy``.

    ``predict_chunk(obs, guide)`` returns float32 ``(C, action_dim)`` in the normalized action
    space; with a guide, OGG runs inside the stock Euler loop (module doc). ``noise``: a fixed
    ``x_1`` (``(C, max_action_dim)`` or ``(1, C, max_action_dim)``), or ``seed`` for
    ``torch.randn(..., generator=torch.Generator().manual_seed(seed))``; neither: LeRobot samples it.
    """

    def __init__(self, policy: Any, preprocessor: Any, postprocessor: Any) -> None:
        name = str(getattr(policy, "name", ""))
        if name not in VELOCITY_POLICIES:
            raise ValueError(f"LeRobotFlowPolicy wraps {sorted(VELOCITY_POLICIES)} policies, got {name!r}")
        super().__init__(policy, preprocessor, postprocessor)
        self._extractor = VELOCITY_POLICIES[name]

    @property
    def num_steps(self) -> int:
        """``N``, the Euler steps (``num_steps`` for SmolVLA, ``num_inference_steps`` for pi0/pi05)."""
        cfg = self.policy.config
        return int(cfg.num_steps if hasattr(cfg, "num_steps") else cfg.num_inference_steps)

    def _image_tokens(self, batch: dict[str, Any]) -> torch.Tensor:
        return self._extractor(self.policy, batch)

    def noise(self, noise: Any = None, seed: int | None = None) -> torch.Tensor | None:
        """The ``x_1`` passed to ``predict_action_chunk``: float32 ``(1, C, max_action_dim)`` on the
        policy's device (``seed``: drawn on the CPU from ``torch.Generator().manual_seed(seed)``, so
        the same on every device), or ``None`` (LeRobot's own ``sample_noise``)."""
        shape = (1, self.chunk_size, self.model_action_dim)
        if noise is not None and seed is not None:
            raise ValueError("pass either noise or seed, not both")
        device = next(self.policy.parameters()).device
        if seed is not None:
            gen = torch.Generator().manual_seed(int(seed))
            return torch.randn(shape, generator=gen, dtype=torch.float32).to(device)
        if noise is None:
            return None
        t = torch.as_tensor(np.asarray(noise, dtype=np.float32) if not isinstance(noise, torch.Tensor) else noise)
        t = t.to(dtype=torch.float32, device=device)
        if t.ndim == 2:
            t = t[None]
        if tuple(t.shape) != shape:
            raise ValueError(f"noise: expected shape {shape[1:]} or {shape}, got {tuple(t.shape)}")
        return t

    def predict_chunk(
        self, obs: Mapping[str, Any], guide: Guide | None = None, *, noise: Any = None, seed: int | None = None
    ) -> F32:
        """One policy call: ``(C, action_dim)`` float32, normalized; guided by ``guide`` if given."""
        return self.predict_chunk_of_batch(self.preprocess(obs), guide, noise=noise, seed=seed)

    def predict_chunk_of_batch(
        self, batch: dict[str, Any], guide: Guide | None = None, *, noise: Any = None, seed: int | None = None
    ) -> F32:
        """:meth:`predict_chunk` of an already preprocessed batch."""
        x1 = self.noise(noise, seed)
        kwargs: dict[str, Any] = {} if x1 is None else {"noise": x1}
        if guide is None:
            return self._chunk(self.policy.predict_action_chunk(batch, **kwargs))
        self._check_guide(guide)
        if self.policy._rtc_enabled():  # noqa: SLF001
            raise ValueError("guided calls with RTC enabled are not supported (both steer denoise_step)")
        with self.velocity_hook(guide):
            actions = self.policy.predict_action_chunk(batch, **kwargs)
        return self._chunk(actions)

    @contextlib.contextmanager
    def velocity_hook(self, guide: Guide) -> Iterator[list[float]]:
        """Within the block, ``policy.model.denoise_step`` (instance attribute) is the stock method
        followed by ``guide.velocity(v[0], x_t[0], tau, s)``; the yielded list receives every
        ``tau`` seen. Removed on exit (also on error); an instance attribute that was there before
        is put back."""
        model = self.policy.model
        original = model.denoise_step
        signature = inspect.signature(original)
        previous = model.__dict__.get("denoise_step", _MISSING)
        taus: list[float] = []

        def denoise_step(*args: Any, **kwargs: Any) -> Any:
            v = original(*args, **kwargs)
            bound = signature.bind(*args, **kwargs)
            x_t: torch.Tensor = bound.arguments["x_t"]
            timestep: torch.Tensor = bound.arguments["timestep"]
            if v.shape[0] != 1 or x_t.shape != v.shape:
                raise ValueError(f"guided sampling needs batch size 1, got v {tuple(v.shape)}, x_t {tuple(x_t.shape)}")
            tau = float(timestep.reshape(-1)[0])
            step = len(taus)
            taus.append(tau)
            x_np = _as_f32_numpy(x_t[0])
            _update_in_place(v[0], lambda view: guide.velocity(view, x_np, tau, step))
            return v

        object.__setattr__(model, "denoise_step", denoise_step)
        try:
            yield taus
        finally:
            if previous is _MISSING:
                del model.__dict__["denoise_step"]
            else:
                model.__dict__["denoise_step"] = previous


_MISSING = object()


class XVLAChunkPolicy(LeRobotChunkPolicy):
    """X-VLA (an x0 sampler) as ``ChunkPolicy``; guided calls apply ``guide.x0`` to the
    transformer's clean-chunk prediction at every guided denoising step (module doc).

    X-VLA draws its ``x_1`` with ``torch.randn`` inside ``generate_actions`` (its
    ``predict_action_chunk`` ignores ``noise``), so a fixed noise is given as ``seed``: the call runs
    under ``torch.random.fork_rng()`` after ``torch.manual_seed(seed)`` (the global RNG state is
    left as it was)."""

    def __init__(self, policy: Any, preprocessor: Any, postprocessor: Any) -> None:
        name = str(getattr(policy, "name", ""))
        if name not in X0_POLICIES:
            raise ValueError(f"XVLAChunkPolicy wraps {sorted(X0_POLICIES)} policies, got {name!r}")
        super().__init__(policy, preprocessor, postprocessor)

    @property
    def num_steps(self) -> int:
        """Denoising steps (``num_denoising_steps``)."""
        return max(1, int(self.policy.config.num_denoising_steps))

    def _image_tokens(self, batch: dict[str, Any]) -> torch.Tensor:
        return _latents.xvla_image_tokens(self.policy, batch)

    def predict_chunk(
        self, obs: Mapping[str, Any], guide: Guide | None = None, *, noise: Any = None, seed: int | None = None
    ) -> F32:
        """One policy call: ``(C, action_dim)`` float32, normalized; guided by ``guide`` if given."""
        return self.predict_chunk_of_batch(self.preprocess(obs), guide, noise=noise, seed=seed)

    def predict_chunk_of_batch(
        self, batch: dict[str, Any], guide: Guide | None = None, *, noise: Any = None, seed: int | None = None
    ) -> F32:
        """:meth:`predict_chunk` of an already preprocessed batch."""
        if noise is not None:
            raise ValueError("X-VLA samples its noise inside generate_actions; pass seed= for a fixed noise")
        if guide is not None:
            self._check_guide(guide)
        with contextlib.ExitStack() as stack:
            if seed is not None:
                stack.enter_context(torch.random.fork_rng(devices=[]))
                torch.manual_seed(int(seed))
            if guide is not None:
                stack.enter_context(self.x0_hook(guide))
            actions = self.policy.predict_action_chunk(batch)
        return self._chunk(actions)

    @contextlib.contextmanager
    def x0_hook(self, guide: Guide) -> Iterator[list[int]]:
        """Within the block, a forward hook on ``policy.model.transformer`` applies ``guide.x0`` to
        its output (``(1, C, max_action_dim)``, the clean-chunk prediction) at steps
        ``s % apply_every == 0`` (``s = 0`` at ``t = 1``); the yielded list receives the guided steps."""
        guided: list[int] = []
        calls = [0]

        def hook(module: torch.nn.Module, inputs: Any, output: torch.Tensor) -> torch.Tensor:
            step = calls[0]
            calls[0] += 1
            if output.ndim != 3 or output.shape[0] != 1:
                raise ValueError(f"guided sampling needs batch size 1, got {tuple(output.shape)}")
            if guide.applies_at(step):
                _update_in_place(output[0], guide.x0)
                guided.append(step)
            return output

        handle = self.policy.model.transformer.register_forward_hook(hook)
        try:
            yield guided
        finally:
            handle.remove()


def adapt(policy: Any, preprocessor: Any, postprocessor: Any) -> LeRobotFlowPolicy | XVLAChunkPolicy:
    """The adapter for a stock LeRobot policy: :class:`LeRobotFlowPolicy` for ``smolvla``, ``pi05``,
    ``pi0``; :class:`XVLAChunkPolicy` for ``xvla``."""
    name = str(getattr(policy, "name", ""))
    if name in VELOCITY_POLICIES:
        return LeRobotFlowPolicy(policy, preprocessor, postprocessor)
    if name in X0_POLICIES:
        return XVLAChunkPolicy(policy, preprocessor, postprocessor)
    raise ValueError(f"no adapter for policy {name!r}; supported: {sorted(VELOCITY_POLICIES) + sorted(X0_POLICIES)}")


if TYPE_CHECKING:
    from vla_corrector.policy import ChunkPolicy

    def _conforms(flow: LeRobotFlowPolicy, x0: XVLAChunkPolicy) -> list[ChunkPolicy]:
        """mypy checks that both adapters satisfy the executor's ``ChunkPolicy`` protocol."""
        return [flow, x0]
