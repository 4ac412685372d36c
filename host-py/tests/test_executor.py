"""The adaptive horizon executor (docs/design.md section 7) in a scripted world: queue of H, truncation on an
Interrupt with the replan at the same step and observation, one guided call per Interrupt (with the
monitor's latent and target), realized horizons, recoveries, the trace, open loop, errors, reset."""

import math

import numpy as np
import pandas as pd
import pytest

import vla_corrector as vc
from _golden import GOLDEN
from vla_corrector.executor import (
    AdaptiveHorizonExecutor,
    EpisodeSummary,
    efficiency_gain,
    success_per_call,
    summarize_run,
)
from vla_corrector.guidance import OggSchedule
from vla_corrector.policy import CallablePolicy, ChunkPolicy
from vla_corrector.trace import TRACE_DTYPE

L, D, A, AD, C = 4, 3, 2, 3, 8  # latent tokens x dims, corrector action dims, policy action dims, chunk
DISTURB = 32  # the world's transitions t -> t + 1 for t in DISTURB .. DISTURB + 9 ignore the action
# The first high score is E_{DISTURB+1}; the paper preset (patience 5, hysteresis, past warm-up) counts
# c = 1 .. 5 over E_{DISTURB+1} .. E_{DISTURB+5}: the Interrupt is at DISTURB + 5.
INTERRUPT = DISTURB + 5
TINY = GOLDEN / "corrector" / "tiny"

BASE = np.random.default_rng(0).normal(size=(L, D)).astype(np.float32)


def predictor(z, a):
    """A callable dynamics model: a fixed direction, scaled by the first action dim."""
    return (BASE * (1.0 + 0.1 * np.tanh(a[0]))).astype(np.float32)


class World:
    """``Z_{t+1} = Z_t + M(Z_t, a_t[:A]) + noise`` (5 % relative); during the disturbance the latent moves
    by ``|M| r`` for a fixed random unit direction ``r`` instead. Records every executed ``(Z_t, a_t)``."""

    def __init__(self, model, tokens=L, disturb=range(DISTURB, DISTURB + 10), seed=1):
        self.model, self.disturb = model, set(disturb)
        self.rng = np.random.default_rng(seed)
        r = np.random.default_rng(seed + 7).normal(size=(tokens, D))
        self.r = r / np.linalg.norm(r)
        self.z = np.random.default_rng(seed + 100).normal(size=(tokens, D)).astype(np.float32)
        self.t = 0
        self.executed = []  # (t, Z_t, a_t)

    def obs(self):
        return {"t": self.t, "z": self.z.copy()}

    def step(self, action):
        action = np.asarray(action, np.float32)
        assert action.shape == (AD,)
        self.executed.append((self.t, self.z.copy(), action.copy()))
        d = self.model(self.z, np.ascontiguousarray(action[:A]))
        if self.t in self.disturb:
            d = np.linalg.norm(d) * self.r
        noise = self.rng.normal(size=d.shape) * 0.05 * np.linalg.norm(d) / np.sqrt(d.size)
        self.z = (self.z + d + noise).astype(np.float32)
        self.t += 1


def plan(t):
    """The chunk a policy makes at step ``t``: row i = (sin 0.3(t+i), cos 0.2(t+i), t); column 2 tells
    which call an executed action came from."""
    i = np.arange(C)[:, None] + t
    return np.concatenate([np.sin(0.3 * i), np.cos(0.2 * i), np.full((C, 1), float(t))], axis=1).astype(np.float32)


class ScriptedPolicy:
    """A ChunkPolicy over :func:`plan` that records each call's observation step and guide."""

    def __init__(self, supports_guidance=True, chunk=C):
        self.supports_guidance = supports_guidance
        self.chunk = chunk
        self.calls = []  # (obs t, guide or None)
        self.latent_calls = 0
        self.resets = 0

    def predict_chunk(self, obs, guide):
        self.calls.append((obs["t"], guide))
        return plan(obs["t"])[: self.chunk]

    def latents(self, obs):
        self.latent_calls += 1
        return obs["z"]

    def to_env(self, action):
        return action

    def reset(self):
        self.resets += 1


class ToySampler(ScriptedPolicy):
    """A flow-matching sampler with the straight-line velocity ``v = noise - plan(t)`` (``N = 5`` Euler
    steps from ``tau = 1`` to 0, ``x <- x - v / N``); calls ``guide.velocity`` at every step. The noise
    depends only on the observation, so an unguided call with the same noise can be compared."""

    steps = 5

    def sample(self, obs, guide):
        mu = plan(obs["t"])
        noise = np.random.default_rng(1000 + obs["t"]).normal(size=mu.shape).astype(np.float32)
        x = noise.copy()
        for s in range(self.steps):
            tau = 1.0 - s / self.steps
            v = noise - mu
            if guide is not None:
                guide.velocity(v, x, tau, s)
            x = (x - v / self.steps).astype(np.float32)
        return x

    def predict_chunk(self, obs, guide):
        self.calls.append((obs["t"], guide))
        return self.sample(obs, guide)


def paper_monitor(model=predictor, tokens=L):
    return vc.Monitor(1, tokens, D, A, vc.DetectorConfig.paper(), model)


def run(ex, world, steps):
    """``steps`` control steps; returns the env actions."""
    out = []
    for _ in range(steps):
        a = ex.select_action(world.obs())
        out.append(np.asarray(a).copy())
        world.step(a)
    return out


def chunk_starts(calls):
    return [t for t, _ in calls]


# ---------------------------------------------------------------- open loop and the plain queue


@pytest.mark.parametrize("horizon", [1, 3, 5, 8])
@pytest.mark.parametrize("steps", [0, 1, 7, 16, 23])
def test_open_loop_executes_the_first_h_actions_of_each_chunk(horizon, steps):
    policy = ScriptedPolicy()
    ex = AdaptiveHorizonExecutor(policy, horizon=horizon)
    assert not ex.monitored and ex.ogg is None and ex.monitor is None
    world = World(predictor)
    actions = run(ex, world, steps)
    assert ex.calls == math.ceil(steps / horizon) == len(policy.calls)
    assert chunk_starts(policy.calls) == list(range(0, steps, horizon))
    for t, a in enumerate(actions):
        start = t - t % horizon
        np.testing.assert_array_equal(a, plan(start)[t - start])
    assert policy.latent_calls == 0, "open loop asks for no latents"
    s = ex.summary()
    assert (s.steps, s.calls, s.guided_calls, s.interrupts) == (steps, ex.calls, 0, 0)
    assert s.realized_horizons == (horizon,) * (steps // horizon)
    assert s.unfinished_horizon == steps % horizon
    assert s.recovery_rate is None and s.recovered == () and not s.monitored
    if steps:
        tr = ex.trace.to_numpy()
        assert np.isnan(tr["score"]).all() and np.isnan(tr["t_on"]).all()
        assert (tr["counter"] == -1).all() and (tr["state"] == "").all() and (tr["event"] == "none").all()
        np.testing.assert_array_equal(tr["position"], np.arange(steps) % horizon + 1)
        np.testing.assert_array_equal(tr["chunk"], np.arange(steps) // horizon)
        np.testing.assert_array_equal(tr["called"], np.arange(steps) % horizon == 0)


def test_a_monitored_episode_without_disturbance_has_fixed_horizon():
    policy = ScriptedPolicy()
    ex = AdaptiveHorizonExecutor(policy, horizon=6, monitor=paper_monitor(), action_dim=A, ogg=None)
    run(ex, World(predictor, disturb=()), 50)
    s = ex.summary()
    assert (s.calls, s.interrupts, s.guided_calls) == (math.ceil(50 / 6), 0, 0)
    assert s.realized_horizons == (6,) * 8 and s.unfinished_horizon == 2
    tr = ex.trace.to_numpy()
    assert np.isnan(tr["score"][0]) and not np.isnan(tr["score"][1:]).any(), "k = 1: E_t defined from t = 1"
    assert (tr["event"] == "none").all()
    assert list(tr["state"][:16]) == ["warmup"] * 16 and (tr["state"][16:] == "normal").all()
    assert policy.latent_calls == 50


# ---------------------------------------------------------------- truncation, replan, guidance


def test_interrupt_drops_the_queue_and_replans_at_the_same_step_with_the_same_observation():
    policy = ScriptedPolicy()
    ex = AdaptiveHorizonExecutor(policy, horizon=6, monitor=paper_monitor(), action_dim=A, ogg=None)
    world = World(predictor)
    actions = run(ex, world, 80)
    # Calls at 0, 6, ..., 36 (queue empty), the replan at 37 (= INTERRUPT, a_37 is the 2nd action of the
    # chunk from 36); its 6 actions run at 38 .. 43, so the next calls are at 44, 50, ..., 74.
    want = list(range(0, 37, 6)) + [INTERRUPT] + list(range(INTERRUPT + 7, 80, 6))
    assert chunk_starts(policy.calls) == want
    assert all(g is None for _, g in policy.calls), "ogg=None: no guide"
    # a_37 came from the old chunk; the replan's first action is executed at 38.
    np.testing.assert_array_equal(actions[INTERRUPT], plan(36)[1])
    for t in range(INTERRUPT + 1, INTERRUPT + 7):
        np.testing.assert_array_equal(actions[t], plan(INTERRUPT)[t - INTERRUPT - 1])
    np.testing.assert_array_equal(actions[INTERRUPT + 7], plan(INTERRUPT + 7)[0])

    tr = ex.trace.to_numpy()
    row = tr[INTERRUPT]
    assert row["interrupt"] and row["event"] == "interrupt" and row["state"] == "alert"
    assert (row["called"], row["calls"], row["replan"], row["guided"]) == (True, 1, True, False)
    assert (row["position"], row["dropped"], row["queue_left"], row["chunk"]) == (2, 4, 6, 6)
    assert tr["interrupt"].sum() == 1 and tr["replan"].sum() == 1
    assert tr["calls"].sum() == ex.calls == len(want)
    assert tr[INTERRUPT + 1]["chunk"] == 7 and tr[INTERRUPT + 1]["position"] == 1

    s = ex.summary()
    assert (s.steps, s.calls, s.guided_calls, s.interrupts) == (80, len(want), 0, 1)
    assert s.interrupt_steps == (INTERRUPT,) and s.interrupt_horizons == (2,)
    # The replan's chunk runs at 38 .. 43; the chunk called at 74 runs at 74 .. 79 and ends with the episode.
    assert s.realized_horizons == (6,) * 6 + (2,) + (6,) * 7
    assert s.mean_realized_horizon == pytest.approx((6 * 13 + 2) / 14)
    assert s.unfinished_horizon == 0
    assert s.recoveries == 1 and s.recovery_rate == 1.0 and s.recovery_censored == 0


def test_the_monitor_saw_exactly_the_executed_latents_and_actions():
    ex = AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=6, monitor=paper_monitor(), action_dim=A, ogg=None)
    world = World(predictor)
    run(ex, world, 80)
    replay = paper_monitor()
    tr = ex.trace.to_numpy()
    for (t, z, a), row in zip(world.executed, tr, strict=True):
        r = replay.step(z, np.ascontiguousarray(a[:A]))
        assert row["t"] == t
        assert (row["score"] == r.score) or (np.isnan(row["score"]) and r.score is None)
        assert (row["t_on"], row["t_off"], row["counter"], row["state"], row["event"]) == (
            r.t_on, r.t_off, r.counter, r.state, r.event,
        )


def test_an_interrupt_on_the_first_action_of_a_fresh_chunk_makes_two_calls_in_one_step():
    # H = 5: the chunk from 35 is made at the step of the Interrupt (INTERRUPT = 35 with DISTURB 30).
    policy = ScriptedPolicy()
    ex = AdaptiveHorizonExecutor(policy, horizon=5, monitor=paper_monitor(), action_dim=A, ogg=None)
    run(ex, World(predictor, disturb=range(30, 40)), 45)
    assert chunk_starts(policy.calls) == [0, 5, 10, 15, 20, 25, 30, 35, 35, 41]
    row = ex.trace.to_numpy()[35]
    assert (row["interrupt"], row["calls"], row["replan"], row["position"], row["dropped"]) == (True, 2, True, 1, 4)
    s = ex.summary()
    assert s.interrupt_horizons == (1,) and s.realized_horizons == (5,) * 7 + (1,) + (5,)
    assert s.calls == 10 and s.unfinished_horizon == 4  # the chunk from 41, executed at 41 .. 44


def _ogg_reference(corrector, z, target, noise, mu, eta, steps):
    """The guided sampler rebuilt with ``Corrector.loss_and_grad`` (docs/design.md section 6): at each step
    ``x0_hat = x - tau v``, ``g = -tau dloss/da_hat`` on row 0 cols :A, ``v -= eta g``, ``x -= v / N``."""
    x, losses = noise.copy(), []
    for s in range(steps):
        tau = 1.0 - s / steps
        v = noise - mu
        a_hat = np.ascontiguousarray((x - tau * v)[0, :A])
        loss, grad = corrector.loss_and_grad(z, a_hat, target)
        losses.append(loss)
        v[0, :A] -= eta * (-tau * grad)
        x = (x - v / steps).astype(np.float32)
    return x, losses


def test_the_guided_replan_uses_the_monitor_latent_and_target_and_moves_the_first_action():
    corrector = vc.Corrector.load(TINY)
    assert (corrector.token_dim, corrector.action_dim, corrector.k_step) == (D, A, 1)
    tokens = 5
    policy = ToySampler()
    eta = 50.0
    ex = AdaptiveHorizonExecutor(policy, horizon=6, corrector=corrector, ogg=OggSchedule(eta=eta))
    assert ex.monitor is None, "built on the first step"
    world = World(corrector.forward, tokens=tokens)
    actions = run(ex, world, 60)
    assert ex.monitor is not None and ex.monitor.steps == 60

    guided = [(t, g) for t, g in policy.calls if g is not None]
    assert [t for t, _ in guided] == [INTERRUPT], "one guided call, at the Interrupt, with obs_t"
    assert chunk_starts(policy.calls) == list(range(0, 37, 6)) + [INTERRUPT] + list(range(INTERRUPT + 7, 60, 6))
    guide = guided[0][1]
    assert guide.updates == ToySampler.steps

    # The guide's latent and target, rebuilt from the world: Z_t, dZ_exp = M(Z_{t-1}, a_{t-1}) (k = 1),
    # dZ_dev = Z_t - Z_{t-1}, target = dZ_exp - dZ_dev.
    _, z_prev, a_prev = world.executed[INTERRUPT - 1]
    _, z_t, _ = world.executed[INTERRUPT]
    target = corrector.forward(z_prev, np.ascontiguousarray(a_prev[:A])) - (z_t - z_prev)
    mu = plan(INTERRUPT)
    noise = np.random.default_rng(1000 + INTERRUPT).normal(size=mu.shape).astype(np.float32)
    want, want_losses = _ogg_reference(corrector, z_t, target, noise, mu, eta, ToySampler.steps)
    np.testing.assert_allclose(guide.losses, want_losses, rtol=1e-5, atol=1e-6)
    got = actions[INTERRUPT + 1]  # the guided chunk's first action, executed at t + 1
    np.testing.assert_allclose(got, want[0], rtol=1e-5, atol=1e-6)

    # Against the same sampler and noise unguided: only row 0, columns :A moved, and downhill.
    plain = policy.sample({"t": INTERRUPT}, None)
    moved = got[:A] - plain[0, :A]
    assert np.linalg.norm(moved) > 1e-3
    np.testing.assert_array_equal(got[A:], plain[0, A:])
    for t in range(INTERRUPT + 2, INTERRUPT + 7):
        np.testing.assert_array_equal(actions[t], plain[t - INTERRUPT - 1])
    loss_guided, _ = corrector.loss_and_grad(z_t, np.ascontiguousarray(got[:A]), target)
    loss_plain, grad = corrector.loss_and_grad(z_t, np.ascontiguousarray(plain[0, :A]), target)
    assert loss_guided < loss_plain
    assert float(np.dot(moved, grad)) < -0.9 * np.linalg.norm(moved) * np.linalg.norm(grad)

    tr = ex.trace.to_numpy()
    row = tr[INTERRUPT]
    assert (row["guided"], row["replan"], row["guide_updates"]) == (True, True, ToySampler.steps)
    assert row["guide_loss_first"] == pytest.approx(want_losses[0], rel=1e-5)
    assert row["guide_loss_last"] == pytest.approx(want_losses[-1], rel=1e-5)
    assert row["guidance_ms"] > 0 and row["policy_ms"] > 0
    others = np.arange(60) != INTERRUPT
    assert not tr["guided"][others].any() and (tr["guide_updates"][others] == 0).all()
    assert np.isnan(tr["guide_loss_first"][others]).all() and (tr["guidance_ms"][others] == 0).all()
    s = ex.summary()
    assert (s.calls, s.guided_calls, s.interrupts) == (len(policy.calls), 1, 1)


def test_apply_every_thins_the_guided_updates():
    corrector = vc.Corrector.load(TINY)
    policy = ToySampler()
    ex = AdaptiveHorizonExecutor(policy, horizon=6, corrector=corrector, ogg=OggSchedule(apply_every=2))
    run(ex, World(corrector.forward, tokens=5), 40)
    assert ex.trace.to_numpy()["guide_updates"][INTERRUPT] == 3  # steps 0, 2, 4 of 5


def test_ogg_none_is_truncation_only():
    corrector = vc.Corrector.load(TINY)
    policy = ToySampler()
    ex = AdaptiveHorizonExecutor(policy, horizon=6, corrector=corrector, ogg=None)
    actions = run(ex, World(corrector.forward, tokens=5), 50)
    assert INTERRUPT in chunk_starts(policy.calls)
    assert all(g is None for _, g in policy.calls)
    np.testing.assert_array_equal(actions[INTERRUPT + 1], policy.sample({"t": INTERRUPT}, None)[0])
    tr = ex.trace.to_numpy()
    assert tr["replan"][INTERRUPT] and not tr["guided"].any() and ex.summary().guided_calls == 0


def test_a_ready_monitor_with_a_corrector_guides_and_k_comes_from_it():
    corrector = vc.Corrector.load(TINY)
    policy = ToySampler()
    monitor = vc.Monitor(1, 5, D, A, vc.DetectorConfig.paper(), corrector)
    ex = AdaptiveHorizonExecutor(policy, horizon=6, corrector=corrector, monitor=monitor)
    run(ex, World(corrector.forward, tokens=5), 40)
    assert ex.monitor is monitor and monitor.steps == 40
    assert [t for t, g in policy.calls if g is not None] == [INTERRUPT]


# ---------------------------------------------------------------- recovery and metrics


def test_recovery_is_e_under_t_off_within_the_window():
    ex = AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=6, monitor=paper_monitor(), action_dim=A, ogg=None)
    run(ex, World(predictor), 60)
    tr = ex.trace.to_numpy()
    under = [t for t in range(INTERRUPT + 1, 60) if tr["smoothed"][t] < tr["t_off"][t]]
    first = under[0]
    assert INTERRUPT < first <= INTERRUPT + 10
    assert ex.summary(recovery_window=first - INTERRUPT).recovered == (True,)
    short = ex.summary(recovery_window=first - INTERRUPT - 1) if first > INTERRUPT + 1 else None
    if short is not None:
        assert short.recovered == (False,) and short.recovery_rate == 0.0 and short.recovery_censored == 0
    assert first == INTERRUPT + 3  # this world: the median has turned by then


def test_a_window_cut_by_the_episode_end_counts_as_not_recovered_and_censored():
    ex = AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=6, monitor=paper_monitor(), action_dim=A, ogg=None)
    world = World(predictor)
    run(ex, world, INTERRUPT + 2)  # the episode ends 1 step after the Interrupt
    s = ex.summary()
    assert s.interrupts == 1 and s.recovered == (False,) and s.recovery_censored == 1 and s.recovery_rate == 0.0
    assert s.unfinished_horizon == 1, "the replan's chunk, 1 action executed, is no realized horizon"
    assert s.realized_horizons[-1] == 2 and len(s.realized_horizons) == 7
    # A 2-step window (t+1, t+2; no recovery before t+3) is cut by an end at t+1, complete at t+2.
    cut = ex.summary(recovery_window=2)
    assert cut.recovered == (False,) and cut.recovery_censored == 1
    run(ex, world, 1)  # one more step: t + 2 exists now
    full = ex.summary(recovery_window=2)
    assert full.steps == INTERRUPT + 3 and full.recovered == (False,) and full.recovery_censored == 0


def test_summary_is_frozen_and_records_success():
    ex = AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=4)
    run(ex, World(predictor), 10)
    s = ex.summary(success=True)
    assert isinstance(s, EpisodeSummary) and s.success is True and ex.summary().success is None
    with pytest.raises(AttributeError):
        s.calls = 0  # type: ignore[misc]


def test_success_per_call_and_efficiency_gain():
    assert success_per_call(3, 12) == 0.25
    assert success_per_call([True, False, True], [4, 5, 3]) == pytest.approx(2 / 12)
    # The paper's pi0.5 at H = 50: 58.7 % at 4.98 calls against 48.72 % at 5.15 calls: +24.6 %.
    assert efficiency_gain(0.587, 4.98, 0.4872, 5.15) == pytest.approx(0.2460, abs=5e-4)
    assert efficiency_gain(0.5, 5, 0.5, 5) == 0.0
    with pytest.raises(ValueError, match="calls: 0 policy calls"):
        success_per_call(1, 0)
    with pytest.raises(ValueError, match="calls: 0 policy calls"):
        efficiency_gain(1, 2, 1, 0)
    with pytest.raises(ValueError, match="succ_base: the baseline has 0 successes"):
        efficiency_gain(1, 2, 0, 3)
    with pytest.raises(ValueError, match="successes and calls: 2 and 3 episodes"):
        success_per_call([1, 0], [1, 2, 3])
    with pytest.raises(ValueError, match="finite number >= 0"):
        success_per_call(-1, 3)


def test_summarize_run_pools_episodes():
    episodes = []
    for success, steps in [(True, 10), (False, 7), (True, 4)]:
        ex = AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=4)
        run(ex, World(predictor), steps)
        episodes.append(ex.summary(success=success))
    r = summarize_run(episodes)
    assert (r.episodes, r.success_rate, r.mean_calls) == (3, pytest.approx(2 / 3), pytest.approx((3 + 2 + 1) / 3))
    assert r.success_per_call == pytest.approx(2 / 6) and r.recovery_rate is None
    assert r.mean_realized_horizon == 4.0 and r.mean_steps == pytest.approx(7.0)
    with pytest.raises(ValueError, match="success is not set"):
        summarize_run([ex.summary()])


# ---------------------------------------------------------------- the trace


def test_trace_columns_dtypes_and_pandas_round_trip():
    corrector = vc.Corrector.load(TINY)
    ex = AdaptiveHorizonExecutor(ToySampler(), horizon=6, corrector=corrector)
    run(ex, World(corrector.forward, tokens=5), 45)
    trace = ex.trace
    assert len(trace) == 45 and trace[INTERRUPT].guided
    table = trace.to_numpy()
    assert table.dtype == TRACE_DTYPE and table.shape == (45,)
    assert table.dtype["state"] == np.dtype("<U6") and table.dtype["event"] == np.dtype("<U9")
    assert table.dtype["score"] == np.float64 and table.dtype["interrupt"] == np.bool_
    assert table.dtype["t"] == np.int64 and table.dtype["counter"] == np.int32
    np.testing.assert_array_equal(table["t"], np.arange(45))
    assert set(table["state"]) == {"warmup", "normal", "alert"}
    assert set(table["event"]) <= {"none", "interrupt", "recovered"} and "recovered" in set(table["event"])
    assert (table["latent_ms"] >= 0).all() and (table["monitor_ms"] > 0).all()
    assert (table["policy_ms"][table["called"]] > 0).all() and (table["policy_ms"][~table["called"]] == 0).all()

    columns = trace.to_dict()
    assert list(columns) == list(TRACE_DTYPE.names)
    for name, col in columns.items():
        assert col.shape == (45,) and col.dtype == TRACE_DTYPE[name], name
    frame = pd.DataFrame(columns)
    assert list(frame.columns) == list(TRACE_DTYPE.names) and len(frame) == 45
    assert frame.loc[INTERRUPT, "event"] == "interrupt" and bool(frame.loc[INTERRUPT, "guided"])
    np.testing.assert_array_equal(frame["smoothed"].to_numpy(), table["smoothed"])
    from_numpy = pd.DataFrame(table)
    assert list(from_numpy.columns) == list(TRACE_DTYPE.names)
    pd.testing.assert_frame_equal(from_numpy, frame, check_dtype=False)
    np.testing.assert_array_equal(trace.column("queue_left"), table["queue_left"])
    with pytest.raises(KeyError, match="no trace column 'nope'"):
        trace.column("nope")


# ---------------------------------------------------------------- errors


def test_a_chunk_shorter_than_the_horizon_is_an_error_and_consumes_nothing():
    ex = AdaptiveHorizonExecutor(ScriptedPolicy(chunk=3), horizon=4)
    with pytest.raises(ValueError, match=r"C = 3 actions \(shape \(3, 3\)\), fewer than the horizon H = 4"):
        ex.select_action({"t": 0, "z": None})
    assert (ex.steps, ex.calls, len(ex.trace), ex.queue_left) == (0, 0, 0, 0)


def test_wrong_shapes_from_the_policy_are_named():
    def flat(obs):
        return np.zeros(C)

    with pytest.raises(ValueError, match=r"chunk_fn\(obs\): expected a 2-D array, got shape \(8,\)"):
        AdaptiveHorizonExecutor(flat, horizon=2).select_action(None)
    with pytest.raises(TypeError, match=r"chunk_fn\(obs\): expected a float32 2-D array, got None"):
        AdaptiveHorizonExecutor(lambda obs: None, horizon=2).select_action(None)
    with pytest.raises(ValueError, match=r"latents_fn\(obs\): expected a 2-D array, got shape \(2, 2, 3\)"):
        ex = AdaptiveHorizonExecutor(
            lambda obs: plan(0), latents=lambda obs: np.zeros((2, 2, 3)), horizon=2,
            monitor=paper_monitor(), action_dim=A, ogg=None,
        )
        ex.select_action(None)
    narrow = AdaptiveHorizonExecutor(
        lambda obs: plan(0)[:, :1], latents=lambda obs: np.ones((L, D)), horizon=2,
        monitor=paper_monitor(), action_dim=A, ogg=None,
    )
    with pytest.raises(ValueError, match=r"returned 1 action dims \(shape \(8, 1\)\), fewer than the monitor's A = 2"):
        narrow.select_action(None)
    nan_chunk = plan(0)
    nan_chunk[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"action \[1, 2\] is nan"):
        AdaptiveHorizonExecutor(lambda obs: nan_chunk, horizon=2).select_action(None)
    # The lazily built monitor checks D against the corrector.
    corrector = vc.Corrector.load(TINY)
    wrong_d = AdaptiveHorizonExecutor(ToySampler(), horizon=2, corrector=corrector)
    with pytest.raises(ValueError, match="returned D = 4 per token, but the corrector's token_dim is 3"):
        wrong_d.select_action({"t": 0, "z": np.zeros((5, 4), np.float32)})
    changing = CallablePolicy(lambda obs: np.zeros((obs, 2)))
    changing.predict_chunk(4, None)
    changing.accept_shapes()  # as the executor does once a step succeeded
    with pytest.raises(ValueError, match=r"chunk_fn\(obs\): returned shape \(5, 2\), but shape \(4, 2\) before"):
        changing.predict_chunk(5, None)


def test_construction_errors():
    corrector = vc.Corrector.load(TINY)
    with pytest.raises(ValueError, match="ogg: the policy .* does not support guidance"):
        AdaptiveHorizonExecutor(ScriptedPolicy(supports_guidance=False), horizon=4, corrector=corrector)
    with pytest.raises(ValueError, match="ogg: the policy .* does not support guidance"):
        AdaptiveHorizonExecutor(lambda obs: plan(0), latents=lambda o: o["z"], horizon=4, corrector=corrector)
    with pytest.raises(ValueError, match="ogg: guidance needs a corrector"):
        AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=4, monitor=paper_monitor(), action_dim=A)
    with pytest.raises(ValueError, match="ogg: guidance needs a corrector"):
        AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=4, ogg=OggSchedule(eta=2.0))
    with pytest.raises(ValueError, match="latents: a plain callable policy needs latents="):
        AdaptiveHorizonExecutor(lambda obs: plan(0), horizon=4, corrector=corrector, ogg=None)
    with pytest.raises(ValueError, match=f"action_dim: {A + 1}, but the monitor takes A = {A}"):
        AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=4, monitor=paper_monitor(), action_dim=A + 1, ogg=None)
    assert AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=4, monitor=paper_monitor(), ogg=None).action_dim == A
    with pytest.raises(ValueError, match="action_dim: 3, but the corrector's action_dim is 2"):
        AdaptiveHorizonExecutor(ToySampler(), horizon=4, corrector=corrector, action_dim=3)
    with pytest.raises(ValueError, match="config / k: they build the monitor"):
        AdaptiveHorizonExecutor(ToySampler(), horizon=4, corrector=corrector, monitor=paper_monitor(), k=2)
    with pytest.raises(ValueError, match="open loop"):
        AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=4, config=vc.DetectorConfig.paper())
    with pytest.raises(ValueError, match="horizon: expected an integer >= 1, got 0"):
        AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=0)
    with pytest.raises(TypeError, match="horizon: expected an integer >= 1, got 2.5"):
        AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=2.5)
    with pytest.raises(TypeError, match="policy: expected a ChunkPolicy or a callable"):
        AdaptiveHorizonExecutor(42, horizon=2)
    with pytest.raises(TypeError, match="monitor: expected a vla_corrector.Monitor"):
        AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=2, monitor=lambda z, a: z)
    with pytest.raises(ValueError, match="latents / to_env: for a plain callable"):
        AdaptiveHorizonExecutor(ScriptedPolicy(), horizon=2, latents=lambda o: o)


def test_a_failing_call_consumes_nothing_and_its_time_goes_into_the_next_row():
    class Flaky(ScriptedPolicy):
        fail_at = {6}

        def predict_chunk(self, obs, guide):
            if obs["t"] in self.fail_at:
                self.fail_at = set()
                raise RuntimeError("sampler crashed")
            return super().predict_chunk(obs, guide)

    policy = Flaky()
    ex = AdaptiveHorizonExecutor(policy, horizon=6, monitor=paper_monitor(), action_dim=A, ogg=None)
    world = World(predictor, disturb=())
    run(ex, world, 6)
    with pytest.raises(RuntimeError, match="sampler crashed"):
        ex.select_action(world.obs())
    assert (ex.steps, ex.calls, len(ex.trace), ex.monitor.steps) == (6, 1, 6, 6)
    run(ex, world, 4)
    tr = ex.trace.to_numpy()
    assert tr["calls"].sum() == ex.calls == 2 and tr[6]["called"] and tr[6]["chunk"] == 1
    assert ex.monitor.steps == 10


def test_a_failing_replan_is_made_by_the_next_step_still_guided():
    corrector = vc.Corrector.load(TINY)

    class FlakyReplan(ToySampler):
        failed = False

        def predict_chunk(self, obs, guide):
            if guide is not None and not self.failed:
                self.failed = True
                raise RuntimeError("guided sampler crashed")
            return super().predict_chunk(obs, guide)

    policy = FlakyReplan()
    ex = AdaptiveHorizonExecutor(policy, horizon=6, corrector=corrector)
    world = World(corrector.forward, tokens=5)
    run(ex, world, INTERRUPT)
    with pytest.raises(RuntimeError, match="guided sampler crashed"):
        ex.select_action(world.obs())
    assert ex.steps == INTERRUPT + 1 and ex.replan_pending and ex.queue_left == 0
    world.step(plan(36)[1])  # the action the caller would have executed
    run(ex, world, 3)
    assert [t for t, g in policy.calls if g is not None] == [INTERRUPT + 1]
    tr = ex.trace.to_numpy()
    assert tr[INTERRUPT]["interrupt"] and not tr[INTERRUPT]["called"]
    assert tr[INTERRUPT + 1]["guided"] and tr[INTERRUPT + 1]["replan"] and not ex.replan_pending


# ---------------------------------------------------------------- reset and CallablePolicy


def test_reset_starts_a_fresh_episode_that_replays_the_first():
    corrector = vc.Corrector.load(TINY)
    policy = ToySampler()
    ex = AdaptiveHorizonExecutor(policy, horizon=6, corrector=corrector)
    run(ex, World(corrector.forward, tokens=5), 45)
    first, first_summary = ex.trace.to_numpy(), ex.summary()
    monitor = ex.monitor
    assert ex.last_episode is None
    ex.reset()
    assert ex.last_episode == first_summary
    assert (ex.steps, ex.calls, len(ex.trace), ex.queue_left, policy.resets) == (0, 0, 0, 0, 1)
    assert ex.monitor is monitor and monitor.steps == 0 and ex.last_report is None
    assert ex.summary().realized_horizons == () and ex.summary().interrupts == 0
    run(ex, World(corrector.forward, tokens=5), 45)
    second = ex.trace.to_numpy()
    for name in ("score", "smoothed", "t_on", "t_off", "counter", "state", "event", "chunk", "guided"):
        np.testing.assert_array_equal(second[name], first[name], err_msg=name)
    assert ex.summary() == first_summary


def test_callable_policy_finds_the_guide_parameter():
    seen = []
    chunk = np.zeros((4, 3))

    def one(obs):
        return chunk

    def two(obs, g):
        seen.append(("two", g))
        return chunk

    def keyword(obs, *, guide=None):
        seen.append(("keyword", guide))
        return chunk

    def star(*args):
        seen.append(("star", args[1]))
        return chunk

    assert not CallablePolicy(one).supports_guidance
    for fn in (two, keyword, star):
        p = CallablePolicy(fn, lambda obs: np.ones((2, 3)))
        assert p.supports_guidance and isinstance(p, ChunkPolicy)
        out = p.predict_chunk("obs", "GUIDE")
        assert out.dtype == np.float32 and out.shape == (4, 3) and out.flags.c_contiguous
    assert seen == [("two", "GUIDE"), ("keyword", "GUIDE"), ("star", "GUIDE")]
    with pytest.raises(TypeError, match="chunk_fn: takes no guide"):
        CallablePolicy(one).predict_chunk("obs", "GUIDE")
    with pytest.raises(TypeError, match="this CallablePolicy has no latents_fn"):
        CallablePolicy(one).latents("obs")
    p = CallablePolicy(one, lambda obs: [[1, 2, 3]], to_env=lambda a: ("env", a.tolist()))
    assert p.latents(None).dtype == np.float32 and p.to_env(np.ones(2, np.float32)) == ("env", [1.0, 1.0])
    assert isinstance(ScriptedPolicy(), ChunkPolicy) and not isinstance(object(), ChunkPolicy)


def test_a_plain_callable_with_a_guide_parameter_gets_the_guide_once():
    corrector = vc.Corrector.load(TINY)
    sampler = ToySampler()
    guides = []

    def chunk_fn(obs, guide):
        guides.append((obs["t"], guide is not None))
        return sampler.sample(obs, guide)

    ex = AdaptiveHorizonExecutor(
        chunk_fn, latents=lambda o: o["z"], to_env=lambda a: a * 1.0, horizon=6, corrector=corrector
    )
    run(ex, World(corrector.forward, tokens=5), 45)
    assert [t for t, g in guides if g] == [INTERRUPT] and len(guides) == ex.calls
    assert ex.summary().guided_calls == 1


def test_the_docstring_examples_hold():
    import doctest

    import vla_corrector.executor
    import vla_corrector.policy

    for module in (vla_corrector.executor, vla_corrector.policy):
        result = doctest.testmod(module)
        assert result.attempted > 0 and result.failed == 0, module.__name__
