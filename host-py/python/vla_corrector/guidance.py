"""Online Gradient Guidance for one policy call (docs/design.md section 6): the schedule and the per-call guide.

A guided replan hands its sampler a :class:`Guide`. A velocity sampler (pi0, pi05, SmolVLA; flow
matching from ``tau = 1``, noise, to ``0``, data, ``x <- x + dt * v``) calls ``guide.velocity(v, x_tau,
tau, step)`` at every denoising step; the guide applies the update at steps ``step % apply_every == 0``::

    x0_hat = x_tau - tau * v,   a_hat = x0_hat[0, :A]
    loss   = 1 - cos(flat(M(Z_t, a_hat)), flat(dZ_corr)),   dZ_corr = dZ_exp - dZ_dev
    v[0, :A] -= eta * (-tau * dloss/da_hat)

An x0 sampler (X-VLA) calls ``guide.x0(x0)`` on its clean-chunk prediction: ``x0[0, :A] -= eta *
dloss/da_hat``. Only row 0 (the first action) and the corrector's ``A`` action dimensions move.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from vla_corrector._native import Corrector, GuidedSession


@dataclass(frozen=True)
class OggSchedule:
    """When and how strongly to guide: strength ``eta`` at denoising steps ``s % apply_every == 0``.

    The paper's setting is ``eta = 1``, every step (``OggSchedule()``).
    """

    eta: float = 1.0
    apply_every: int = 1

    def __post_init__(self) -> None:
        if not (isinstance(self.eta, (int, float)) and float(self.eta) == float(self.eta) and abs(self.eta) != float("inf")):
            raise ValueError(f"eta: expected a finite number, got {self.eta!r}")
        if not isinstance(self.apply_every, int) or isinstance(self.apply_every, bool) or self.apply_every < 1:
            raise ValueError(f"apply_every: expected an integer >= 1, got {self.apply_every!r}")


@dataclass
class Guide:
    """One guided call: the corrector session (``Z_t``, target, cached ``Z`` half), the schedule, and
    what the updates did (``losses`` before each update, ``updates``, ``seconds`` spent in them).

    Make one with :meth:`Guide.start` from the monitor's guidance payload after an Interrupt.
    """

    session: GuidedSession
    schedule: OggSchedule = field(default_factory=OggSchedule)
    action_dim: int = 0
    losses: list[float] = field(default_factory=list)
    seconds: float = 0.0

    @classmethod
    def start(cls, corrector: Corrector, guidance: dict[str, Any], schedule: OggSchedule | None = None) -> Guide:
        """The guide for the call after an Interrupt: ``guidance`` is ``Monitor.guidance()`` (its
        ``"latent"`` ``Z_t`` and ``"target"`` ``dZ_corr``). The session setup is timed too."""
        began = time.perf_counter()
        session = corrector.session(guidance["latent"], guidance["target"])
        guide = cls(session=session, schedule=schedule or OggSchedule(), action_dim=corrector.action_dim)
        guide.seconds = time.perf_counter() - began
        return guide

    @property
    def updates(self) -> int:
        """Updates applied so far."""
        return len(self.losses)

    def applies_at(self, step: int) -> bool:
        """Whether denoising step ``step`` (0 at ``tau = 1``) is guided."""
        return step % self.schedule.apply_every == 0

    def velocity(self, v: Any, x_tau: Any, tau: float, step: int) -> float | None:
        """At a guided ``step``, updates ``v`` (float32 ``(C, Ad)``, numpy or CPU tensor, ``Ad >= A``) in
        place and returns the loss at ``a_hat``; ``None`` (and ``v`` untouched) at other steps."""
        if not self.applies_at(step):
            return None
        began = time.perf_counter()
        loss = self.session.guide_velocity(v, x_tau, float(tau), self.schedule.eta)
        self.seconds += time.perf_counter() - began
        self.losses.append(loss)
        return loss

    def x0(self, x0: Any) -> float:
        """Updates a clean-chunk prediction ``x0`` (float32 ``(C, Ad)``) in place; returns the loss."""
        began = time.perf_counter()
        loss = self.session.guide_x0(x0, self.schedule.eta)
        self.seconds += time.perf_counter() - began
        self.losses.append(loss)
        return loss
