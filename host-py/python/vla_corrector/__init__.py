"""VLA-Corrector for Python: detect when an action chunk has gone stale, and guide the replan.

A policy's visual latents ``Z_t`` (``L`` tokens of ``D`` dims, float32 arrays of shape ``(L, D)``) are
compared against what a dynamics model predicted ``k`` steps earlier::

    E_t = 1 - cos(dZ_hat, Z_t - Z_{t-k})            over all L*D numbers (``deviation_score``)
    e_t = alpha * E_t + (1 - alpha) * e_{t-1}       smoothing (``ewma_alpha``)
    T_on  = max(floor, M + lambda_on * MAD)         M, MAD: median / MAD of the last ``window`` values
    T_off = min(T_on, max(floor, M + lambda_off * MAD))

``patience`` smoothed scores over ``T_on`` fire an Interrupt (``Detector``, ``Monitor``): drop the rest
of the chunk and replan, guided by ``Monitor.guidance()["target"] = dZ_exp - dZ_dev``. The corrector MLP
``M(Z, a) = dZ_hat`` (``Corrector``) gives the Online Gradient Guidance loss
``1 - cos(flat(M(Z, a_hat)), flat(target))`` and its gradient with respect to the action.

Everything is the Rust core ``vla-corrector-core``; arrays are float32, C-contiguous, read in place or
copied once where the GIL is released (monitor and corrector calls), and every bad input raises ``TypeError`` / ``ValueError`` naming the argument, changing no state.
"""

import logging as _logging

from vla_corrector._native import (
    DETECTOR_CAPACITY,
    Corrector,
    Detector,
    DetectorConfig,
    GuidedSession,
    Monitor,
    PiperLoop,
    Report,
    deviation_score,
)
from vla_corrector.executor import (
    RECOVERY_WINDOW,
    AdaptiveHorizonExecutor,
    EpisodeSummary,
    RunSummary,
    efficiency_gain,
    success_per_call,
    summarize_run,
)
from vla_corrector.guidance import Guide, OggSchedule
from vla_corrector.policy import CallablePolicy, ChunkPolicy
from vla_corrector.trace import TRACE_DTYPE, Trace, TraceRow

__all__ = [
    "DETECTOR_CAPACITY",
    "RECOVERY_WINDOW",
    "TRACE_DTYPE",
    "AdaptiveHorizonExecutor",
    "CallablePolicy",
    "ChunkPolicy",
    "EpisodeSummary",
    "RunSummary",
    "Trace",
    "TraceRow",
    "efficiency_gain",
    "success_per_call",
    "summarize_run",
    "Corrector",
    "Detector",
    "DetectorConfig",
    "Guide",
    "GuidedSession",
    "Monitor",
    "OggSchedule",
    "PiperLoop",
    "Report",
    "deviation_score",
]


class _TorchcodecProbeFilter(_logging.Filter):
    """Drops LeRobot's warning that torchcodec cannot be loaded, a ~60-line traceback of FFmpeg
    libraries that LeRobot logs each time it picks a video backend (``get_safe_default_video_backend``,
    when a dataset opens) and recovers from by decoding with pyav. Every other record passes."""

    def filter(self, record: _logging.LogRecord) -> bool:
        return "'torchcodec' is installed but cannot be loaded" not in record.getMessage()


def _quiet_torchcodec_probe() -> None:
    """Installs :class:`_TorchcodecProbeFilter` on LeRobot's logger ``lerobot.utils.import_utils``
    (once; LeRobot need not be imported). ``import vla_corrector`` calls it, so every process that uses
    the package, Ray workers included, is spared that traceback."""
    logger = _logging.getLogger("lerobot.utils.import_utils")
    if not any(isinstance(f, _TorchcodecProbeFilter) for f in logger.filters):
        logger.addFilter(_TorchcodecProbeFilter())


_quiet_torchcodec_probe()
