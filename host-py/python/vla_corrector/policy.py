"""The policy side of the adaptive horizon executor: what a chunking policy must offer (docs/design.md section 7).

An action-chunking policy, seen from :class:`~vla_corrector.executor.AdaptiveHorizonExecutor`, does four
things:

- ``predict_chunk(obs, guide)``: one policy call, a float32 chunk of shape ``(C, Ad)`` in the corrector's
  action space (for LeRobot the policy's normalized action space); its first ``A`` columns are the
  corrector's action dimensions. ``guide`` is a :class:`~vla_corrector.guidance.Guide` for the single call
  that follows an Interrupt (the sampler calls ``guide.velocity(v, x_tau, tau, step)`` at every denoising
  step, or ``guide.x0(x0)``), ``None`` for every other call.
- ``latents(obs)``: the frozen encoder's visual latent ``Z_t``, float32 ``(L, D)``.
- ``to_env(action)``: one queued action ``(Ad,)`` as the environment wants it (LeRobot: unnormalized).
- ``reset()``: episode start.

plus ``supports_guidance``, whether ``predict_chunk`` honours a ``guide``. :class:`CallablePolicy` builds
one from plain functions.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from vla_corrector.guidance import Guide

F32 = npt.NDArray[np.float32]

__all__ = ["CallablePolicy", "ChunkPolicy", "as_f32_2d"]


@runtime_checkable
class ChunkPolicy(Protocol):
    """An action-chunking policy as the executor drives it.

    Shapes: ``C`` chunk length, ``Ad`` the policy's action dims (``Ad >= A``, the corrector's action
    dims, which are the first ``A`` columns), ``L x D`` the latent. ``isinstance(p, ChunkPolicy)`` checks
    that the members exist (not their signatures).
    """

    @property
    def supports_guidance(self) -> bool:
        """Whether :meth:`predict_chunk` applies a ``guide`` (Online Gradient Guidance)."""
        ...

    def predict_chunk(self, obs: Any, guide: Guide | None) -> F32:
        """One policy call on ``obs``: the chunk, float32 ``(C, Ad)``. With a ``guide``, the sampler
        calls ``guide.velocity(v, x_tau, tau, step)`` at each denoising step (``x <- x + dt v``,
        ``dt = -1/N``, ``tau`` from 1 to 0) or ``guide.x0(x0)`` on its clean-chunk estimate."""
        ...

    def latents(self, obs: Any) -> F32:
        """``Z_t`` of ``obs``: float32 ``(L, D)``."""
        ...

    def to_env(self, action: F32) -> Any:
        """One executed action ``a_t`` (float32 ``(Ad,)``, a copy) as the environment takes it."""
        ...

    def reset(self) -> None:
        """Episode start (clear the policy's own caches)."""
        ...


def as_f32_2d(value: Any, what: str) -> F32:
    """``value`` as a C-contiguous float32 2-D array, or ``TypeError`` / ``ValueError`` naming ``what``
    (e.g. ``"chunk_fn(obs)"``) and what it returned. Torch tensors must be on the CPU (``np.asarray``
    is what converts them)."""
    if value is None:
        raise TypeError(f"{what}: expected a float32 2-D array, got None")
    try:
        array = np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError, RuntimeError) as e:
        raise TypeError(f"{what}: expected a float32 2-D array, got {type(value).__name__} ({e})") from e
    if array.ndim != 2:
        raise ValueError(f"{what}: expected a 2-D array, got shape {tuple(array.shape)} ({type(value).__name__})")
    if array.shape[0] == 0 or array.shape[1] == 0:
        raise ValueError(f"{what}: expected a non-empty 2-D array, got shape {tuple(array.shape)}")
    return np.ascontiguousarray(array)


def _guide_mode(fn: Callable[..., Any]) -> str:
    """How ``fn`` takes a guide: ``"keyword"`` (a parameter named ``guide``), ``"positional"`` (a second
    positional parameter or ``*args``) or ``"none"``."""
    try:
        params = list(inspect.signature(fn).parameters.values())
    except (TypeError, ValueError):
        return "none"
    if any(p.name == "guide" and p.kind is not inspect.Parameter.POSITIONAL_ONLY for p in params):
        return "keyword"
    positional = [
        p for p in params if p.kind in (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    ]
    if len(positional) >= 2 or any(p.kind is inspect.Parameter.VAR_POSITIONAL for p in params):
        return "positional"
    return "none"


class CallablePolicy:
    """A :class:`ChunkPolicy` from plain functions.

    - ``chunk_fn(obs) -> chunk``: no guidance (``supports_guidance`` is False); or ``chunk_fn(obs, guide)``
      / ``chunk_fn(obs, *, guide)``, found from the signature (a parameter named ``guide``, else a second
      positional parameter): ``supports_guidance`` is True and ``guide`` is ``None`` in unguided calls.
    - ``latents_fn(obs) -> Z_t`` (``(L, D)``); may be ``None`` for an open-loop executor, which never asks.
    - ``to_env(action) -> env action``; the identity (the float32 ``(Ad,)`` copy) by default.

    Returned arrays go through ``np.asarray(..., float32)``; anything that is not 2-D, or whose shape
    differs from the one accepted before, raises ``TypeError`` / ``ValueError`` naming the function and
    what it returned. A shape is accepted by :meth:`accept_shapes` (the executor calls it once a step has
    succeeded, so a failed first step fixes no shape); :meth:`reset` forgets the accepted shapes.

    >>> import numpy as np
    >>> p = CallablePolicy(lambda obs: np.zeros((4, 2)), lambda obs: np.ones((3, 5)))
    >>> p.predict_chunk(None, None).shape, p.supports_guidance
    ((4, 2), False)
    """

    def __init__(
        self,
        chunk_fn: Callable[..., Any],
        latents_fn: Callable[[Any], Any] | None = None,
        to_env: Callable[[F32], Any] | None = None,
    ) -> None:
        if not callable(chunk_fn):
            raise TypeError(f"chunk_fn: expected a callable, got {type(chunk_fn).__name__}")
        if latents_fn is not None and not callable(latents_fn):
            raise TypeError(f"latents_fn: expected a callable or None, got {type(latents_fn).__name__}")
        if to_env is not None and not callable(to_env):
            raise TypeError(f"to_env: expected a callable or None, got {type(to_env).__name__}")
        self.chunk_fn = chunk_fn
        self.latents_fn = latents_fn
        self.to_env_fn = to_env
        self._mode = _guide_mode(chunk_fn)
        # The shapes accepted (by accept_shapes), and those returned since then.
        self._chunk_shape: tuple[int, ...] | None = None
        self._latent_shape: tuple[int, ...] | None = None
        self._new_chunk_shape: tuple[int, ...] | None = None
        self._new_latent_shape: tuple[int, ...] | None = None

    @property
    def supports_guidance(self) -> bool:
        """True when ``chunk_fn`` takes a ``guide`` (keyword ``guide`` or a second positional parameter)."""
        return self._mode != "none"

    def predict_chunk(self, obs: Any, guide: Guide | None) -> F32:
        """``chunk_fn(obs)`` or ``chunk_fn(obs, guide)`` as float32 ``(C, Ad)``; a ``guide`` given to a
        ``chunk_fn`` that cannot take one raises ``TypeError`` (it would be silently lost)."""
        if self._mode == "keyword":
            raw = self.chunk_fn(obs, guide=guide)
        elif self._mode == "positional":
            raw = self.chunk_fn(obs, guide)
        elif guide is not None:
            raise TypeError("chunk_fn: takes no guide (neither a `guide` parameter nor a second positional one)")
        else:
            raw = self.chunk_fn(obs)
        chunk = as_f32_2d(raw, "chunk_fn(obs)")
        self._new_chunk_shape = _same_shape(self._chunk_shape, chunk.shape, "chunk_fn(obs)")
        return chunk

    def latents(self, obs: Any) -> F32:
        """``latents_fn(obs)`` as float32 ``(L, D)``."""
        if self.latents_fn is None:
            raise TypeError("latents: this CallablePolicy has no latents_fn (pass latents_fn / latents=)")
        z = as_f32_2d(self.latents_fn(obs), "latents_fn(obs)")
        self._new_latent_shape = _same_shape(self._latent_shape, z.shape, "latents_fn(obs)")
        return z

    def to_env(self, action: F32) -> Any:
        """``to_env(action)``, or ``action`` itself without one."""
        return action if self.to_env_fn is None else self.to_env_fn(action)

    def accept_shapes(self) -> None:
        """The shapes returned since the last call become the rule for the calls after (the executor
        calls this when a step has succeeded)."""
        if self._new_chunk_shape is not None:
            self._chunk_shape, self._new_chunk_shape = self._new_chunk_shape, None
        if self._new_latent_shape is not None:
            self._latent_shape, self._new_latent_shape = self._new_latent_shape, None

    def reset(self) -> None:
        """Forgets the shapes accepted so far: the next episode may return others."""
        self._chunk_shape = self._latent_shape = None
        self._new_chunk_shape = self._new_latent_shape = None

    def __repr__(self) -> str:
        name = getattr(self.chunk_fn, "__qualname__", type(self.chunk_fn).__name__)
        return f"CallablePolicy({name}, supports_guidance={self.supports_guidance})"


def _same_shape(seen: tuple[int, ...] | None, shape: tuple[int, ...], what: str) -> tuple[int, ...]:
    """``shape`` if it equals the one seen before (or none was), else ``ValueError``."""
    if seen is not None and seen != shape:
        raise ValueError(f"{what}: returned shape {shape}, but shape {seen} before")
    return tuple(shape)
