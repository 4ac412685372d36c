"""The adaptive horizon executor (docs/design.md section 7): a fixed horizon ``H`` that an Interrupt cuts short.

Each control step ``t`` (one :meth:`AdaptiveHorizonExecutor.select_action`):

1. ``Z_t = policy.latents(obs_t)`` (only when a monitor is in use);
2. if the queue is empty: one policy call on ``obs_t``, ``calls += 1``, its first ``H`` actions queued;
3. ``a_t`` = the next queued action, ``report = monitor.step(Z_t, a_t[:A])``;
4. on an Interrupt at ``t``: the rest of the queue is dropped, the realized horizon ``h`` (actions executed
   from that chunk, ``a_t`` included, so ``1 <= h <= H``) is recorded, and the replan is made **now**, at
   step ``t`` with ``obs_t``, guided by Online Gradient Guidance (``Guide.start(corrector,
   monitor.guidance(), ogg)``); its first ``H`` actions are queued. Only that call is guided;
5. ``policy.to_env(a_t)`` is returned. ``a_t`` came from the old chunk; the replan's first action is
   executed at ``t + 1``. A chunk that runs out has realized horizon ``H``.

Metrics: :class:`EpisodeSummary` per episode (:meth:`AdaptiveHorizonExecutor.summary`),
:class:`RunSummary` per run (:func:`summarize_run`), :func:`success_per_call` and :func:`efficiency_gain`::

    success per call = succ / calls
    efficiency gain  = (succ / calls) / (succ_base / calls_base) - 1
    recovery rate    = recovered interrupts / interrupts, an Interrupt at t being recovered when some
                       step s in t+1 .. t+10 has e_s < T_off,s (the smoothed score, strictly under)
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from vla_corrector._native import Corrector, DetectorConfig, Monitor, Report
from vla_corrector.guidance import Guide, OggSchedule
from vla_corrector.policy import F32, CallablePolicy, ChunkPolicy, as_f32_2d
from vla_corrector.trace import Trace, TraceRow

__all__ = [
    "RECOVERY_WINDOW",
    "AdaptiveHorizonExecutor",
    "EpisodeSummary",
    "RunSummary",
    "efficiency_gain",
    "success_per_call",
    "summarize_run",
]

RECOVERY_WINDOW = 10
"""Steps after an Interrupt in which ``e < T_off`` counts as a recovery (the paper's 10)."""

_DEFAULT_OGG = OggSchedule()


@dataclass(frozen=True)
class EpisodeSummary:
    """What one episode did (docs/design.md section 8).

    - ``steps``: control steps (``select_action`` calls); ``calls``: policy calls, ``guided_calls`` of
      them with OGG; ``interrupts``: Interrupt events (each followed by a replan at the same step).
    - ``realized_horizons``: ``h`` of every chunk that *ended* during the episode, in order: ``H`` when it
      ran out, the actions executed from it (``a_t`` included) when an Interrupt cut it.
      ``mean_realized_horizon = mean(realized_horizons)`` (nan when empty).
    - ``interrupt_steps`` / ``interrupt_horizons``: ``t`` and ``h`` of each Interrupt (a subset of the
      chunks in ``realized_horizons``).
    - ``unfinished_horizon``: actions executed from the chunk still queued when the summary was taken
      (episode end); not in ``realized_horizons`` nor in any mean, since that chunk neither ran out nor
      was interrupted. 0 when the queue is empty.
    - ``recovered[i]``: the Interrupt at ``t_i`` was followed by a step ``s`` with ``t_i < s <= t_i +
      recovery_window`` and ``e_s < T_off,s`` (``e`` the smoothed score, both as reported at ``s``; an
      undefined ``e`` is not under). ``recoveries = sum(recovered)``, ``recovery_rate = recoveries /
      interrupts`` (None without interrupts). ``recovery_censored``: interrupts not recovered whose
      window ran past the episode end (counted as not recovered).
    - ``success``: what the caller passed to ``summary(success=...)``, None if nothing.
    """

    steps: int
    calls: int
    guided_calls: int
    interrupts: int
    realized_horizons: tuple[int, ...]
    mean_realized_horizon: float
    interrupt_steps: tuple[int, ...]
    interrupt_horizons: tuple[int, ...]
    unfinished_horizon: int
    recovered: tuple[bool, ...]
    recoveries: int
    recovery_rate: float | None
    recovery_window: int
    recovery_censored: int
    horizon: int
    monitored: bool
    success: bool | None = None


@dataclass(frozen=True)
class RunSummary:
    """Episodes pooled (docs/design.md section 8): ``success_rate = mean(success)``, ``mean_calls = mean(calls)``,
    ``success_per_call = success_rate / mean_calls`` (= total successes / total calls),
    ``mean_steps``, ``mean_guided_calls``, ``mean_interrupts``, ``mean_realized_horizon`` over all ended
    chunks of all episodes, and ``recovery_rate = sum(recoveries) / sum(interrupts)`` (None without
    interrupts)."""

    episodes: int
    success_rate: float
    mean_calls: float
    success_per_call: float
    mean_steps: float
    mean_guided_calls: float
    mean_interrupts: float
    mean_realized_horizon: float
    recovery_rate: float | None


_NUMBER = (int, float, np.integer, np.floating)


def _count(value: float | int | Sequence[float] | Sequence[int] | Sequence[bool], what: str) -> float:
    """A non-negative finite number, or the sum of a sequence of them (bools count 0 / 1)."""
    if isinstance(value, _NUMBER):
        total = float(value)
    else:
        try:
            total = float(sum(float(v) for v in value))
        except TypeError as e:
            raise TypeError(f"{what}: expected a number or a sequence of numbers, got {type(value).__name__}") from e
    if not math.isfinite(total) or total < 0:
        raise ValueError(f"{what}: expected a finite number >= 0, got {total}")
    return total


def success_per_call(
    successes: float | int | Sequence[float] | Sequence[int] | Sequence[bool],
    calls: float | int | Sequence[float] | Sequence[int],
) -> float:
    """``succ / calls``: a success rate over mean calls per episode, or totals, or per-episode sequences
    (then ``sum(successes) / sum(calls)``, which is the same as rate over mean; both must have the same
    length). ``ValueError`` when the calls are 0 (or the inputs negative / not finite)."""
    if not isinstance(successes, _NUMBER) and not isinstance(calls, _NUMBER):
        if len(successes) != len(calls):
            raise ValueError(f"successes and calls: {len(successes)} and {len(calls)} episodes")
    succ, n = _count(successes, "successes"), _count(calls, "calls")
    if n == 0:
        raise ValueError("calls: 0 policy calls, success per call is undefined")
    return succ / n


def efficiency_gain(
    succ: float | int | Sequence[float] | Sequence[int] | Sequence[bool],
    calls: float | int | Sequence[float] | Sequence[int],
    succ_base: float | int | Sequence[float] | Sequence[int] | Sequence[bool],
    calls_base: float | int | Sequence[float] | Sequence[int],
) -> float:
    """``(succ / calls) / (succ_base / calls_base) - 1`` (each pair as in :func:`success_per_call`);
    e.g. the paper's pi0.5 at H = 50: ``efficiency_gain(0.587, 4.98, 0.4872, 5.15) = 0.246``.
    ``ValueError`` when ``calls`` or ``calls_base`` is 0, or the baseline has no success."""
    ours = success_per_call(succ, calls)
    base = success_per_call(succ_base, calls_base)
    if base == 0:
        raise ValueError("succ_base: the baseline has 0 successes, the efficiency gain is undefined")
    return ours / base - 1.0


def summarize_run(episodes: Sequence[EpisodeSummary]) -> RunSummary:
    """Pools episode summaries (see :class:`RunSummary`); each needs its ``success`` set
    (``executor.summary(success=...)``), else ``ValueError`` (as when the episodes made no calls)."""
    if len(episodes) == 0:
        raise ValueError("episodes: no episodes to summarize")
    missing = [i for i, e in enumerate(episodes) if e.success is None]
    if missing:
        raise ValueError(f"episodes: success is not set for episodes {missing[:10]} (use summary(success=...))")
    n = len(episodes)
    rate = sum(bool(e.success) for e in episodes) / n
    mean_calls = sum(e.calls for e in episodes) / n
    horizons = [h for e in episodes for h in e.realized_horizons]
    interrupts = sum(e.interrupts for e in episodes)
    return RunSummary(
        episodes=n,
        success_rate=rate,
        mean_calls=mean_calls,
        success_per_call=success_per_call(rate, mean_calls),
        mean_steps=sum(e.steps for e in episodes) / n,
        mean_guided_calls=sum(e.guided_calls for e in episodes) / n,
        mean_interrupts=interrupts / n,
        mean_realized_horizon=float(np.mean(horizons)) if horizons else math.nan,
        recovery_rate=sum(e.recoveries for e in episodes) / interrupts if interrupts else None,
    )


@dataclass
class _Step:
    """What the current step has done so far (kept when a step raises, merged into the next row)."""

    calls: int = 0
    replan: bool = False
    guided: bool = False
    policy_s: float = 0.0
    guidance_s: float = 0.0
    guide_updates: int = 0
    losses: list[float] = field(default_factory=list)


def _positive_int(value: Any, what: str) -> int:
    """``value`` as an ``int >= 1``: ``TypeError`` for a non-integer (bools included), ``ValueError`` below 1."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{what}: expected an integer >= 1, got {value!r}")
    if value < 1:
        raise ValueError(f"{what}: expected an integer >= 1, got {value!r}")
    return int(value)


def _check_horizon_fits(horizon: int, policy: Any) -> None:
    """``ValueError`` when the policy says its chunk size (a ``chunk_size`` attribute, as the LeRobot
    adapters have) and ``horizon`` is larger: every call would return too few actions."""
    chunk = getattr(policy, "chunk_size", None)
    if isinstance(chunk, (int, np.integer)) and not isinstance(chunk, bool) and horizon > chunk:
        raise ValueError(
            f"horizon: H = {horizon} is more than the {chunk} actions per call of the policy {policy!r} "
            f"(its chunk_size); use a horizon of 1..{chunk}"
        )


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


class AdaptiveHorizonExecutor:
    """Runs an action-chunking policy with an event-triggered adaptive horizon (docs/design.md section 7).

    ``select_action(obs)`` is a drop-in for a policy's own: it executes the first ``horizon`` (``H``)
    actions of each chunk, feeds ``(Z_t, a_t[:A])`` to the :class:`~vla_corrector.Monitor` (``E_t = 1 -
    cos(dZ_hat, Z_t - Z_{t-k})``, median/MAD thresholds, hysteresis counter), and on an Interrupt at step
    ``t`` drops the rest of the chunk and replans at once, with the same observation, guided by OGG
    (``loss = 1 - cos(M(Z_t, a_hat), dZ_exp - dZ_dev)`` on the first action). The realized horizon of a
    chunk is ``h`` (executed actions, ``a_t`` included) when cut, ``H`` when it ran out.

    Arguments:
        policy: a :class:`~vla_corrector.policy.ChunkPolicy`, or a plain callable ``chunk_fn(obs)`` /
            ``chunk_fn(obs, guide)`` wrapped in a :class:`~vla_corrector.policy.CallablePolicy` with
            ``latents=`` (``obs -> Z_t``, needed with a monitor) and optional ``to_env=``.
        horizon: ``H >= 1``; every chunk must have at least ``H`` actions (checked at construction
            against a policy's ``chunk_size`` when it has one, as the LeRobot adapters do).
        corrector: the :class:`~vla_corrector.Corrector`. Without ``monitor``, the monitor is built on the
            first step from the first latent's shape ``(L, D)``: ``Monitor(k, L, D, A, config,
            corrector)`` with ``k = corrector.k_step`` unless ``k`` is given and ``config`` defaulting to
            ``DetectorConfig.paper()``. Needed for OGG.
        monitor: a ready :class:`~vla_corrector.Monitor` (then ``config`` and ``k`` must be None, and
            ``A`` is ``monitor.action``).
        ogg: the :class:`~vla_corrector.guidance.OggSchedule` of the guided replans (default: the paper's,
            ``eta = 1`` every denoising step); ``None`` = truncation only (replans unguided). A schedule
            with a policy whose ``supports_guidance`` is False, or without a ``corrector``, is a
            ``ValueError`` (pass ``ogg=None``). Open loop (no monitor, no corrector) ignores the default.
        action_dim: ``A``, checked against the corrector's and the monitor's (optional: they know it).

    With neither ``monitor`` nor ``corrector`` it runs **open loop**: a fixed horizon, no latents asked,
    the same bookkeeping (the baseline).

    Example: a world that follows the predictor until ``t = 32``, then moves against it; a ready
    monitor over a callable predictor, truncation only (``ogg=None``), ``H = 10``:

    >>> import numpy as np, vla_corrector as vc
    >>> from vla_corrector.executor import AdaptiveHorizonExecutor
    >>> direction = np.ones((4, 3), np.float32)                  # Z_t: L = 4 tokens of D = 3
    >>> monitor = vc.Monitor(1, 4, 3, 2, vc.DetectorConfig.paper(), lambda z, a: direction)
    >>> ex = AdaptiveHorizonExecutor(
    ...     lambda obs: np.zeros((50, 2), np.float32),           # chunk_fn(obs): C = 50, Ad = 2
    ...     latents=lambda obs: obs, horizon=10,                   # here the observation is Z_t itself
    ...     monitor=monitor, ogg=None)
    >>> rng, z = np.random.default_rng(0), np.zeros((4, 3), np.float32)
    >>> for t in range(60):
    ...     a = ex.select_action(z)                                # the robot would execute a here
    ...     move = direction if t < 32 else -direction
    ...     z = (z + move + 0.05 * rng.normal(size=(4, 3))).astype(np.float32)
    >>> s = ex.summary()
    >>> s.interrupt_steps, s.calls, s.realized_horizons, s.unfinished_horizon
    ((37,), 7, (10, 10, 10, 8, 10, 10), 2)

    ``E_33 .. E_37`` are over ``T_on``: the Interrupt at 37 cuts the chunk from 30 after 8 actions and
    replans at 37. ``pandas.DataFrame(ex.trace.to_dict())`` has one row per step; ``ex.reset()`` starts
    the next episode.

    With a corrector and a guidance-aware policy it is ``AdaptiveHorizonExecutor(policy, horizon=10,
    corrector=vc.Corrector.load(path))``: the policy's sampler gets a ``Guide`` in the one call after each
    Interrupt and calls ``guide.velocity(v, x_tau, tau, step)`` at every denoising step.

    Errors: a policy or monitor error propagates out of ``select_action`` with no action consumed and no
    trace row written (a chunk obtained in that step stays queued and counted; its timing goes into the
    next row). If the replan after an Interrupt fails, that step's row is written (the monitor has seen
    ``a_t``), the exception propagates, and the next ``select_action`` makes the replan (still guided).
    """

    def __init__(
        self,
        policy: ChunkPolicy | Callable[..., Any],
        *,
        horizon: int,
        corrector: Corrector | None = None,
        monitor: Monitor | None = None,
        config: DetectorConfig | None = None,
        ogg: OggSchedule | None = _DEFAULT_OGG,
        k: int | None = None,
        latents: Callable[[Any], Any] | None = None,
        to_env: Callable[[F32], Any] | None = None,
        action_dim: int | None = None,
    ) -> None:
        self._horizon = _positive_int(horizon, "horizon")
        if corrector is not None and not isinstance(corrector, Corrector):
            raise TypeError(f"corrector: expected a vla_corrector.Corrector or None, got {type(corrector).__name__}")
        if monitor is not None and not isinstance(monitor, Monitor):
            raise TypeError(f"monitor: expected a vla_corrector.Monitor or None, got {type(monitor).__name__}")
        if config is not None and not isinstance(config, DetectorConfig):
            raise TypeError(f"config: expected a vla_corrector.DetectorConfig or None, got {type(config).__name__}")
        self._monitored = monitor is not None or corrector is not None
        if monitor is not None and (config is not None or k is not None):
            raise ValueError("config / k: they build the monitor; a ready monitor= already has its own")
        if not self._monitored and (config is not None or k is not None or action_dim is not None):
            raise ValueError("config / k / action_dim: open loop (no monitor, no corrector) uses none of them")
        self._k = None if k is None else _positive_int(k, "k")

        if isinstance(policy, ChunkPolicy):
            if latents is not None or to_env is not None:
                raise ValueError("latents / to_env: for a plain callable policy; a ChunkPolicy has its own")
            self._policy: ChunkPolicy = policy
        elif callable(policy):
            if self._monitored and latents is None:
                raise ValueError("latents: a plain callable policy needs latents=(obs -> Z_t) for the monitor")
            self._policy = CallablePolicy(policy, latents, to_env)
        else:
            raise TypeError(f"policy: expected a ChunkPolicy or a callable, got {type(policy).__name__}")
        _check_horizon_fits(self._horizon, self._policy)

        a_dim: int | None = None
        if action_dim is not None:
            a_dim = _positive_int(action_dim, "action_dim")
        if corrector is not None:
            if a_dim is not None and a_dim != corrector.action_dim:
                raise ValueError(f"action_dim: {a_dim}, but the corrector's action_dim is {corrector.action_dim}")
            a_dim = corrector.action_dim
        if monitor is not None:
            if a_dim is not None and a_dim != monitor.action:
                raise ValueError(f"action_dim: {a_dim}, but the monitor takes A = {monitor.action}")
            a_dim = monitor.action
        self._action_dim = a_dim

        if ogg is _DEFAULT_OGG and not self._monitored:
            ogg = None
        if ogg is not None:
            if not isinstance(ogg, OggSchedule):
                raise TypeError(f"ogg: expected an OggSchedule or None, got {type(ogg).__name__}")
            if corrector is None:
                raise ValueError("ogg: guidance needs a corrector= (its gradient); pass ogg=None for truncation only")
            if not self._policy.supports_guidance:
                raise ValueError(
                    f"ogg: the policy {self._policy!r} does not support guidance (supports_guidance is False); "
                    "pass ogg=None for truncation only"
                )
        self._ogg = ogg
        self._corrector = corrector
        self._config = config
        self._monitor = monitor
        self._trace = Trace()
        self._last_episode: EpisodeSummary | None = None
        self._reset_state()

    # ------------------------------------------------------------------ state

    def _reset_state(self) -> None:
        self._queue: F32 | None = None
        self._next = 0
        self._chunk_index = -1
        self._t = 0
        self._calls = 0
        self._guided_calls = 0
        self._realized: list[int] = []
        self._interrupt_steps: list[int] = []
        self._interrupt_horizons: list[int] = []
        self._pending_guidance: dict[str, Any] | None = None
        self._pending_replan = False
        self._external_guidance = False
        self._history: deque[tuple[F32, F32]] = deque()
        self._step = _Step()
        self._last_report: Report | None = None
        self._trace.clear()

    def reset(self) -> None:
        """Episode start: empties the queue, resets the monitor, the counters and the trace, and calls
        ``policy.reset()``. The summary of the episode it ends (if it had steps) stays in
        :attr:`last_episode` (without ``success``; take :meth:`summary` before to set it)."""
        if self._t > 0:
            self._last_episode = self.summary()
        self._reset_state()
        if self._monitor is not None:
            self._monitor.reset()
        self._policy.reset()

    # ------------------------------------------------------------------ properties

    @property
    def policy(self) -> ChunkPolicy:
        """The policy (a :class:`~vla_corrector.policy.CallablePolicy` when a callable was given)."""
        return self._policy

    @property
    def horizon(self) -> int:
        """``H``."""
        return self._horizon

    @property
    def monitor(self) -> Monitor | None:
        """The monitor (None in open loop, and before the first step when it is built lazily)."""
        return self._monitor

    @property
    def corrector(self) -> Corrector | None:
        """The corrector, if any."""
        return self._corrector

    @property
    def ogg(self) -> OggSchedule | None:
        """The guidance schedule of the replans; None = truncation only (or open loop)."""
        return self._ogg

    @property
    def action_dim(self) -> int | None:
        """``A``, the action dims the monitor sees (``a_t[:A]``); None in open loop."""
        return self._action_dim

    @property
    def monitored(self) -> bool:
        """False in open loop."""
        return self._monitored

    @property
    def steps(self) -> int:
        """Steps so far this episode (the ``t`` of the next ``select_action``)."""
        return self._t

    @property
    def calls(self) -> int:
        """Policy calls so far this episode."""
        return self._calls

    @property
    def queue_left(self) -> int:
        """Actions queued."""
        return 0 if self._queue is None else len(self._queue) - self._next

    @property
    def replan_pending(self) -> bool:
        """An Interrupt's replan has not been made yet (only after a failed replan)."""
        return self._pending_replan

    @property
    def last_report(self) -> Report | None:
        """The monitor's report of the last step (None in open loop and before the first step)."""
        return self._last_report

    @property
    def last_episode(self) -> EpisodeSummary | None:
        """The summary of the episode the last :meth:`reset` ended (None before any)."""
        return self._last_episode

    @property
    def trace(self) -> Trace:
        """The per-step trace of this episode (cleared by :meth:`reset`)."""
        return self._trace

    # ------------------------------------------------------------------ the step

    def _ensure_monitor(self, z: Any) -> Monitor:
        if self._monitor is not None:
            return self._monitor
        corrector = self._corrector
        assert corrector is not None and self._action_dim is not None
        shape = tuple(getattr(z, "shape", ()))
        if len(shape) != 2:
            raise ValueError(f"latents(obs): expected Z_t of shape (L, D) to build the monitor, got shape {shape}")
        tokens, dim = int(shape[0]), int(shape[1])
        if dim != corrector.token_dim:
            raise ValueError(
                f"latents(obs): returned D = {dim} per token, but the corrector's token_dim is {corrector.token_dim}"
            )
        k = corrector.k_step if self._k is None else self._k
        config = self._config if self._config is not None else DetectorConfig.paper()
        self._monitor = Monitor(k, tokens, dim, self._action_dim, config, corrector)
        return self._monitor

    def _validated(self, raw: Any) -> F32:
        chunk = as_f32_2d(raw, "policy.predict_chunk(obs, guide)")
        c, ad = chunk.shape
        if c < self._horizon:
            raise ValueError(
                f"policy.predict_chunk(obs, guide): returned a chunk of C = {c} actions (shape {chunk.shape}), "
                f"fewer than the horizon H = {self._horizon}"
            )
        if self._action_dim is not None and ad < self._action_dim:
            raise ValueError(
                f"policy.predict_chunk(obs, guide): returned {ad} action dims (shape {chunk.shape}), "
                f"fewer than the monitor's A = {self._action_dim}"
            )
        queued = chunk[: self._horizon].copy()
        bad = np.flatnonzero(~np.isfinite(queued))
        if bad.size:
            row, col = divmod(int(bad[0]), ad)
            raise ValueError(f"policy.predict_chunk(obs, guide): action [{row}, {col}] is {queued[row, col]}")
        return queued

    def _call(self, obs: Any) -> None:
        """One policy call on ``obs`` (guided iff guidance is pending); queues its first ``H`` actions."""
        step = self._step
        guide: Guide | None = None
        if self._pending_guidance is not None:
            assert self._corrector is not None and self._ogg is not None
            guide = Guide.start(self._corrector, self._pending_guidance, self._ogg)
        began = time.perf_counter()
        try:
            raw = self._policy.predict_chunk(obs, guide)
        finally:
            step.policy_s += time.perf_counter() - began
            if guide is not None:
                step.guidance_s += guide.seconds
        queued = self._validated(raw)
        self._queue, self._next = queued, 0
        self._calls += 1
        self._chunk_index = self._calls - 1
        step.calls += 1
        if self._pending_replan:
            step.replan = True
            self._pending_replan = False
        if guide is not None:
            self._pending_guidance = None
            self._guided_calls += 1
            step.guided = True
            step.guide_updates += guide.updates
            step.losses.extend(float(v) for v in guide.losses)

    def interrupt(self) -> None:
        """An Interrupt from outside the monitor (an oracle, or the host's own trigger such as a contact
        or a goal change), made between two steps: the rest of the chunk is dropped (the realized
        horizon ``h`` is the actions executed from it), the Interrupt is counted at the last executed
        step, and the next :meth:`select_action` replans on its observation, guided when ``ogg`` is set.

        The guided payload is the monitor's at that next step ``t``: ``Z_t``, and ``dZ_corr = dZ_exp -
        (Z_t - Z_{t-k})`` with ``dZ_exp = M(Z_{t-k}, a_{t-k})`` recomputed from the last ``k + 1`` latents
        and actions the executor keeps while ``ogg`` is set (steps ``t-k .. t-1``) (the monitor's own prediction, the same
        corrector). Before ``t = k`` there is no ``Z_{t-k}``: that replan is unguided.
        ``RuntimeError`` before the first step of an episode."""
        if self._t == 0:
            raise RuntimeError("interrupt(): no step executed yet in this episode")
        if self._queue is not None:
            position = self._next
            self._realized.append(position)
            self._queue, self._next = None, 0
        else:  # the chunk ran out at the last step: its realized horizon is already recorded
            position = self._realized[-1] if self._realized else 0
        self._interrupt_steps.append(self._t - 1)
        self._interrupt_horizons.append(position)
        self._pending_replan = True
        self._external_guidance = self._ogg is not None

    def _external_payload(self, z: F32) -> dict[str, Any] | None:
        """The OGG payload of :meth:`interrupt` at this step from the kept history (None before ``k``)."""
        monitor, corrector = self._monitor, self._corrector
        assert monitor is not None and corrector is not None
        if len(self._history) < monitor.k:
            return None
        lagged, action = self._history[0]
        expected = np.asarray(corrector.forward(lagged, action), dtype=np.float32).reshape(z.shape)
        return {"latent": z, "target": (expected - (z - lagged)).astype(np.float32)}

    def select_action(self, obs: Any) -> Any:
        """One control step ``t`` on ``obs``; returns ``policy.to_env(a_t)``.

        ``Z_t = policy.latents(obs)`` (with a monitor); a policy call if the queue is empty (its first
        ``H`` actions queued); ``a_t`` popped; ``monitor.step(Z_t, a_t[:A])``; on an Interrupt the rest of
        the queue is dropped (``h`` = actions executed from the chunk, ``a_t`` included) and the replan
        is made now on the same ``obs``, with a ``Guide`` when ``ogg`` is set. One trace row per step.
        """
        began = time.perf_counter()
        z: Any = None
        if self._monitored:
            z = self._policy.latents(obs)
        latent_s = time.perf_counter() - began if self._monitored else 0.0
        monitor = self._ensure_monitor(z) if self._monitored else None
        if self._external_guidance and monitor is not None:
            payload = self._external_payload(np.ascontiguousarray(z, dtype=np.float32))
            if payload is not None:
                self._pending_guidance = payload
            self._external_guidance = False
        if self._queue is None:
            self._call(obs)
        assert self._queue is not None
        action = self._queue[self._next].copy()
        report: Report | None = None
        monitor_s = 0.0
        if monitor is not None:
            assert self._action_dim is not None
            began = time.perf_counter()
            report = monitor.step(z, np.ascontiguousarray(action[: self._action_dim]))
            monitor_s = time.perf_counter() - began
            if self._ogg is not None:
                self._history.append((np.array(z, dtype=np.float32), action[: self._action_dim].copy()))
                if len(self._history) > monitor.k:
                    self._history.popleft()

        # The step happened: commit.
        if isinstance(self._policy, CallablePolicy):
            self._policy.accept_shapes()
        t = self._t
        self._next += 1
        position, chunk_index = self._next, self._chunk_index
        dropped = 0
        interrupt = report is not None and report.interrupt
        if interrupt:
            assert monitor is not None
            dropped = len(self._queue) - self._next
            self._realized.append(position)
            self._interrupt_steps.append(t)
            self._interrupt_horizons.append(position)
            self._queue, self._next = None, 0
            self._pending_replan = True
            if self._ogg is not None:
                began = time.perf_counter()
                guidance = monitor.guidance()
                monitor_s += time.perf_counter() - began
                if guidance is None:  # pragma: no cover - the monitor's contract
                    raise RuntimeError("monitor.guidance() returned None after an Interrupt")
                self._pending_guidance = guidance
        elif self._next == len(self._queue):
            self._realized.append(self._horizon)
            self._queue, self._next = None, 0
        self._last_report = report
        try:
            if interrupt:
                self._call(obs)
        finally:
            self._write_row(t, chunk_index, position, dropped, report, latent_s, monitor_s)
        return self._policy.to_env(action)

    def _write_row(
        self, t: int, chunk: int, position: int, dropped: int, report: Report | None, latent_s: float, monitor_s: float
    ) -> None:
        step, self._step = self._step, _Step()
        self._t = t + 1
        self._trace.append(
            TraceRow(
                t=t,
                chunk=chunk,
                called=step.calls > 0,
                calls=step.calls,
                replan=step.replan,
                guided=step.guided,
                position=position,
                queue_left=self.queue_left,
                dropped=dropped,
                score=math.nan if report is None else _nan(report.score),
                smoothed=math.nan if report is None else _nan(report.smoothed),
                t_on=math.nan if report is None else report.t_on,
                t_off=math.nan if report is None else report.t_off,
                motion_norm=math.nan if report is None else _nan(report.motion_norm),
                prediction_norm=math.nan if report is None else _nan(report.prediction_norm),
                counter=-1 if report is None else report.counter,
                state="" if report is None else report.state,
                event="none" if report is None else report.event,
                interrupt=report is not None and report.interrupt,
                latent_ms=latent_s * 1e3,
                policy_ms=step.policy_s * 1e3,
                monitor_ms=monitor_s * 1e3,
                guidance_ms=step.guidance_s * 1e3,
                guide_updates=step.guide_updates,
                guide_loss_first=step.losses[0] if step.losses else math.nan,
                guide_loss_last=step.losses[-1] if step.losses else math.nan,
            )
        )

    # ------------------------------------------------------------------ metrics

    def summary(self, success: bool | None = None, *, recovery_window: int = RECOVERY_WINDOW) -> EpisodeSummary:
        """The :class:`EpisodeSummary` of the episode so far; ``success`` is stored as given. An
        Interrupt at ``t`` is recovered when a step ``s`` with ``t < s <= t + recovery_window`` has
        ``e_s < T_off,s``."""
        window = _positive_int(recovery_window, "recovery_window")
        table = self._trace.to_numpy()
        smoothed, t_off = table["smoothed"], table["t_off"]
        under: npt.NDArray[np.bool_] = np.asarray(smoothed < t_off, dtype=bool)  # nan compares False
        recovered: list[bool] = []
        censored = 0
        n = len(table)
        for t in self._interrupt_steps:
            hit = bool(under[t + 1 : t + 1 + window].any())
            recovered.append(hit)
            if not hit and t + window >= n:
                censored += 1
        interrupts = len(self._interrupt_steps)
        return EpisodeSummary(
            steps=self._t,
            calls=self._calls,
            guided_calls=self._guided_calls,
            interrupts=interrupts,
            realized_horizons=tuple(self._realized),
            mean_realized_horizon=float(np.mean(self._realized)) if self._realized else math.nan,
            interrupt_steps=tuple(self._interrupt_steps),
            interrupt_horizons=tuple(self._interrupt_horizons),
            unfinished_horizon=self._next if self._queue is not None else 0,
            recovered=tuple(recovered),
            recoveries=sum(recovered),
            recovery_rate=sum(recovered) / interrupts if interrupts else None,
            recovery_window=window,
            recovery_censored=censored,
            horizon=self._horizon,
            monitored=self._monitored,
            success=None if success is None else bool(success),
        )

    def __repr__(self) -> str:
        mode = "open loop" if not self._monitored else ("truncation only" if self._ogg is None else "truncation + OGG")
        return f"AdaptiveHorizonExecutor(H={self._horizon}, {mode}, steps={self._t}, calls={self._calls})"
