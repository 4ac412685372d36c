"""The per-step trace of an :class:`~vla_corrector.executor.AdaptiveHorizonExecutor` episode.

One :class:`TraceRow` per control step ``t`` (one ``select_action`` call). :meth:`Trace.to_numpy` gives a
numpy structured array of dtype :data:`TRACE_DTYPE`, :meth:`Trace.to_dict` a ``{column: 1-D array}``
dict; both load into pandas (``pandas.DataFrame(trace.to_dict())``, ``pandas.DataFrame(trace.to_numpy())``).

Columns (``nan`` marks "not defined" in float columns):

- ``t`` (int64): the step index, 0 at the episode start
- ``chunk`` (int32): the policy call (0-based) whose chunk ``a_t`` came from
- ``called`` (bool): a policy call was made during this step
- ``calls`` (int8): policy calls made during this step: 0, 1 (queue empty, or replan) or 2 (both)
- ``replan`` (bool): a call made because this step fired an Interrupt (same step, same observation)
- ``guided`` (bool): that replan ran with Online Gradient Guidance
- ``position`` (int32): 1-based position of ``a_t`` in its chunk: actions executed from it so far
- ``queue_left`` (int32): actions queued when ``select_action`` returned (after truncation and replan)
- ``dropped`` (int32): queued actions of the old chunk discarded by this step's Interrupt
- ``score`` (float64): ``E_t = 1 - cos(dZ_hat, Z_t - Z_{t-k})``; nan if undefined or no monitor
- ``smoothed`` (float64): ``e_t = alpha E_t + (1 - alpha) e_{t-1}``; nan before any score or no monitor
- ``t_on`` (float64): ``T_on`` reported at this step (``+inf`` in the paper preset's warm-up); nan: no monitor
- ``t_off`` (float64): ``T_off``, likewise
- ``motion_norm`` (float64): ``|Z_t - Z_{t-k}|``, the norm the score divides by; nan before ``t = k`` or no monitor
- ``prediction_norm`` (float64): ``|dZ_hat|`` of the prediction made at ``t - k``, likewise (a motion floor
  leaves a step unscored when both are below it)
- ``counter`` (int32): the over-counter ``c`` after the step; -1 without a monitor
- ``state`` (<U6): ``"warmup"``, ``"normal"``, ``"alert"``; ``""`` without a monitor
- ``event`` (<U9): ``"none"``, ``"interrupt"``, ``"recovered"``
- ``interrupt`` (bool): ``event == "interrupt"``
- ``latent_ms`` (float64): time in ``policy.latents(obs)`` (0 without a monitor)
- ``policy_ms`` (float64): time in ``policy.predict_chunk`` this step (all its calls, guidance included)
- ``monitor_ms`` (float64): time in ``monitor.step`` (and ``monitor.guidance()`` after an Interrupt)
- ``guidance_ms`` (float64): time in the guided call's :class:`~vla_corrector.guidance.Guide`, its
  session setup plus its updates (``Guide.seconds``); the updates are also part of ``policy_ms``
- ``guide_updates`` (int32): guidance updates applied in this step's guided call (0 if none)
- ``guide_loss_first`` (float64): the OGG loss before the first update (nan when unguided)
- ``guide_loss_last`` (float64): the OGG loss before the last update (nan when unguided)

Times are ``time.perf_counter`` differences in milliseconds.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, fields
from operator import attrgetter
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["TRACE_DTYPE", "STATES", "EVENTS", "Trace", "TraceRow"]

STATES: tuple[str, ...] = ("warmup", "normal", "alert")
"""The monitor states as the ``state`` column spells them (``""``: no monitor)."""

EVENTS: tuple[str, ...] = ("none", "interrupt", "recovered")
"""The events as the ``event`` column spells them."""

TRACE_DTYPE: np.dtype[Any] = np.dtype(
    [
        ("t", np.int64),
        ("chunk", np.int32),
        ("called", np.bool_),
        ("calls", np.int8),
        ("replan", np.bool_),
        ("guided", np.bool_),
        ("position", np.int32),
        ("queue_left", np.int32),
        ("dropped", np.int32),
        ("score", np.float64),
        ("smoothed", np.float64),
        ("t_on", np.float64),
        ("t_off", np.float64),
        ("motion_norm", np.float64),
        ("prediction_norm", np.float64),
        ("counter", np.int32),
        ("state", "<U6"),
        ("event", "<U9"),
        ("interrupt", np.bool_),
        ("latent_ms", np.float64),
        ("policy_ms", np.float64),
        ("monitor_ms", np.float64),
        ("guidance_ms", np.float64),
        ("guide_updates", np.int32),
        ("guide_loss_first", np.float64),
        ("guide_loss_last", np.float64),
    ]
)
"""The structured dtype of :meth:`Trace.to_numpy` (column order = :class:`TraceRow` field order)."""


@dataclass(frozen=True, slots=True)
class TraceRow:
    """One control step; the fields are the columns of :data:`TRACE_DTYPE` (see the module docstring)."""

    t: int
    chunk: int
    called: bool
    calls: int
    replan: bool
    guided: bool
    position: int
    queue_left: int
    dropped: int
    score: float
    smoothed: float
    t_on: float
    t_off: float
    motion_norm: float
    prediction_norm: float
    counter: int
    state: str
    event: str
    interrupt: bool
    latent_ms: float
    policy_ms: float
    monitor_ms: float
    guidance_ms: float
    guide_updates: int
    guide_loss_first: float
    guide_loss_last: float


if tuple(f.name for f in fields(TraceRow)) != TRACE_DTYPE.names:  # pragma: no cover - a coding error
    raise AssertionError("TraceRow fields and TRACE_DTYPE disagree")


_ROW_VALUES = attrgetter(*(f.name for f in fields(TraceRow)))


class Trace:
    """The rows of one episode, in step order. ``len(trace)`` is the number of steps, ``trace[i]`` a
    :class:`TraceRow`, ``trace.column("score")`` one column as a 1-D array."""

    def __init__(self) -> None:
        self._rows: list[TraceRow] = []

    def append(self, row: TraceRow) -> None:
        """Adds the row of the next step (the executor does this)."""
        self._rows.append(row)

    def clear(self) -> None:
        """Forgets every row (episode start)."""
        self._rows.clear()

    def __len__(self) -> int:
        return len(self._rows)

    def __getitem__(self, index: int) -> TraceRow:
        return self._rows[index]

    def __iter__(self) -> Iterator[TraceRow]:
        return iter(self._rows)

    @property
    def rows(self) -> tuple[TraceRow, ...]:
        """Every row, in step order."""
        return tuple(self._rows)

    def to_numpy(self) -> npt.NDArray[Any]:
        """A structured array of dtype :data:`TRACE_DTYPE`, one record per step (a copy)."""
        return np.array([_ROW_VALUES(r) for r in self._rows], dtype=TRACE_DTYPE)

    def to_dict(self) -> dict[str, npt.NDArray[Any]]:
        """``{column: 1-D array}`` in :data:`TRACE_DTYPE` order, each of that column's dtype (copies)."""
        table = self.to_numpy()
        names = TRACE_DTYPE.names or ()
        return {name: np.ascontiguousarray(table[name]) for name in names}

    def column(self, name: str) -> npt.NDArray[Any]:
        """One column as a 1-D array (``KeyError`` for an unknown name)."""
        if name not in (TRACE_DTYPE.names or ()):
            raise KeyError(f"no trace column {name!r}; columns: {', '.join(TRACE_DTYPE.names or ())}")
        return np.ascontiguousarray(self.to_numpy()[name])

    def __repr__(self) -> str:
        return f"Trace({len(self._rows)} steps)"
