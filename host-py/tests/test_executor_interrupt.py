"""``AdaptiveHorizonExecutor.interrupt()``: an Interrupt from outside the monitor (the oracle trigger
of the MetaWorld bounds, or a host's own trigger) cuts the chunk, counts as an Interrupt, and the next
step replans, guided with the payload the monitor would have given."""

import numpy as np
import pytest

import vla_corrector as vc
from vla_corrector.executor import AdaptiveHorizonExecutor
from vla_corrector.guidance import OggSchedule
from _golden import GOLDEN  # type: ignore[import-not-found]

TINY = GOLDEN / "corrector" / "tiny"
A_HAT = np.array([0.3, -0.2], np.float32)


class Recorder:
    """A guidance-aware chunk policy: on a guided call it applies one velocity update at ``tau = 1`` with
    ``x_tau = 0`` and ``v = -a_hat`` (so the guide's ``a_hat`` is :data:`A_HAT`) and records the loss."""

    supports_guidance = True

    def __init__(self, action_dim: int) -> None:
        self.action_dim = action_dim
        self.losses: list[tuple[int, float]] = []

    def __call__(self, obs, guide=None):
        chunk = np.zeros((6, self.action_dim), np.float32)
        if guide is not None:
            v = np.zeros_like(chunk)
            v[0, :2] = -A_HAT
            self.losses.append((obs, guide.velocity(v, np.zeros_like(chunk), 1.0, 0)))
        return chunk


def test_an_external_interrupt_cuts_the_chunk_and_replans_next_step():
    calls = []

    def policy(obs):
        calls.append(obs)
        return np.zeros((6, 2), np.float32)

    ex = AdaptiveHorizonExecutor(policy, horizon=5)
    with pytest.raises(RuntimeError, match="no step executed yet"):
        ex.interrupt()
    for t in range(3):
        ex.select_action(t)
    ex.interrupt()
    assert ex.queue_left == 0 and ex.replan_pending
    ex.select_action(3)
    s = ex.summary()
    assert calls == [0, 3] and s.interrupt_steps == (2,) and s.realized_horizons[:1] == (3,)
    assert s.calls == 2 and s.guided_calls == 0
    ex.reset()
    ex.select_action(0)
    assert ex.summary().interrupts == 0


def test_a_guided_external_interrupt_guides_with_the_monitors_target():
    """The guided replan after ``interrupt()`` at step ``t`` scores ``a_hat`` against ``dZ_exp - (Z_t -
    Z_{t-k})`` with ``dZ_exp = M(Z_{t-k}, a_{t-k})``, while the muted detector never fires."""
    from vla_corrector.experiments.metaworld.evaluate import muted

    corrector = vc.Corrector.load(TINY)
    d, a_dim, k = corrector.token_dim, corrector.action_dim, corrector.k_step
    rng = np.random.default_rng(7)
    latents = rng.normal(size=(30, 3, d)).astype(np.float32)
    policy = Recorder(a_dim)
    ex = AdaptiveHorizonExecutor(policy, latents=lambda t: latents[t], horizon=6, corrector=corrector,
                                 config=muted(vc.DetectorConfig.paper()), ogg=OggSchedule(eta=1.0))
    actions = {}
    for t in range(20):
        if t == 13:
            ex.interrupt()
        actions[t] = ex.select_action(t)
    assert ex.summary().interrupt_steps == (12,) and ex.summary().guided_calls == 1
    (t, loss), = policy.losses
    assert t == 13
    z, lagged = latents[13], latents[13 - k]
    expected = corrector.forward(lagged, np.ascontiguousarray(actions[13 - k][:a_dim]))
    want, _ = corrector.loss_and_grad(z, A_HAT, expected - (z - lagged))
    assert loss == pytest.approx(want, rel=1e-6)


def test_an_external_interrupt_before_k_steps_replans_unguided():
    corrector = vc.Corrector.load(TINY)
    policy = Recorder(corrector.action_dim)
    ex = AdaptiveHorizonExecutor(policy, latents=lambda t: np.ones((3, corrector.token_dim), np.float32) * t,
                                 horizon=6, corrector=corrector, ogg=OggSchedule(), k=2)
    ex.select_action(0)
    ex.interrupt()
    ex.select_action(1)
    assert policy.losses == [] and ex.summary().guided_calls == 0 and ex.summary().interrupts == 1
