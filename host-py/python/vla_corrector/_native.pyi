"""Type stubs of the extension module ``vla_corrector._native`` (the Rust core through PyO3)."""

from collections.abc import Callable
from typing import Any, Literal
from os import PathLike

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]

DETECTOR_CAPACITY: int
"""The largest ``window`` a detector made from Python accepts (64)."""

class DetectorConfig:
    """Every option of the detector (docs/design.md section 3); the defaults are the ``paper`` preset.

    ``T_on = max(floor, M + lambda_on * MAD)``, ``T_off = min(T_on, max(floor, M + lambda_off * MAD))``,
    ``MAD = max(mad_min, mad_scale * median(|x - M|))``, ``e_t = ewma_alpha * E_t + (1 - ewma_alpha) * e_{t-1}``.
    ``motion_floor=m``: a monitor step with ``|Z_t - Z_{t-k}| < m`` and ``|dZ_hat| < m`` has no score
    (``None``, the default, is off).  Invalid values raise ``ValueError`` naming the option.
    """

    def __init__(
        self,
        *,
        window: int = 15,
        lambda_on: float = 3.0,
        lambda_off: float = 2.0,
        mad_scale: float = 1.0,
        mad_min: float = 0.0,
        floor: float = 0.0,
        min_scores: int = 15,
        warmup_threshold: float = ...,
        ewma_alpha: float = 1.0,
        window_includes_current: bool = True,
        clip_history_in_alert: bool = False,
        counter_rule: str = "hysteresis",
        trigger_margin: float = 0.0,
        patience: int = 5,
        jump_trigger: float | None = None,
        reset_steps: int = 5,
        cooldown: int = 10,
        hard_retrigger: tuple[float, int] | None = None,
        motion_floor: float | None = None,
    ) -> None: ...
    @classmethod
    def paper(cls) -> DetectorConfig:
        """The paper's preset."""
    @classmethod
    def reference_eval(cls) -> DetectorConfig:
        """The preset of the authors' evaluation code (floor 0.25, EWMA 0.35, jump and hard rules)."""
    @property
    def window(self) -> int: ...
    @property
    def lambda_on(self) -> float: ...
    @property
    def lambda_off(self) -> float: ...
    @property
    def mad_scale(self) -> float: ...
    @property
    def mad_min(self) -> float: ...
    @property
    def floor(self) -> float: ...
    @property
    def min_scores(self) -> int: ...
    @property
    def warmup_threshold(self) -> float: ...
    @property
    def ewma_alpha(self) -> float: ...
    @property
    def window_includes_current(self) -> bool: ...
    @property
    def clip_history_in_alert(self) -> bool: ...
    @property
    def counter_rule(self) -> str: ...
    @property
    def trigger_margin(self) -> float: ...
    @property
    def patience(self) -> int: ...
    @property
    def jump_trigger(self) -> float | None: ...
    @property
    def reset_steps(self) -> int: ...
    @property
    def cooldown(self) -> int: ...
    @property
    def hard_retrigger(self) -> tuple[float, int] | None: ...
    @property
    def motion_floor(self) -> float | None: ...

class Report:
    """What one step decided: ``E_t`` (None if undefined), ``e_t``, ``T_on``, ``T_off``, ``c``, state, event,
    and from a monitor the norms ``|Z_t - Z_{t-k}|`` and ``|dZ_hat|`` of the score."""

    @property
    def score(self) -> float | None: ...
    @property
    def smoothed(self) -> float | None: ...
    @property
    def t_on(self) -> float: ...
    @property
    def t_off(self) -> float: ...
    @property
    def counter(self) -> int: ...
    @property
    def state(self) -> str:
        """``"warmup"``, ``"normal"`` or ``"alert"``."""
    @property
    def event(self) -> str:
        """``"none"``, ``"interrupt"`` or ``"recovered"``."""
    @property
    def interrupt(self) -> bool:
        """``event == "interrupt"``."""
    @property
    def motion_norm(self) -> float | None:
        """``|Z_t - Z_{t-k}|`` (f64); ``None`` before ``t = k`` and from a ``Detector``."""
    @property
    def prediction_norm(self) -> float | None:
        """``|dZ_hat|`` of the prediction made at ``t - k``; ``None`` before ``t = k`` and from a ``Detector``."""

class Detector:
    """The median/MAD hysteresis detector (window capacity 64)."""

    def __init__(self, config: DetectorConfig) -> None: ...
    def step(self, score: float | None, /) -> Report:
        """One step with ``E_t`` (``None``: undefined, changes nothing). NaN/inf raise ``ValueError``."""
    def reset(self) -> None:
        """Episode start: a fresh detector."""
    @property
    def config(self) -> DetectorConfig: ...

def deviation_score(current: F32, lagged: F32, predicted: F32) -> float | None:
    """``E = 1 - cos(predicted, current - lagged)`` over all numbers, in f64; ``None`` when a norm is 0.

    A NaN or infinity in any input raises ``ValueError`` naming the input (and the index).
    """

class Corrector:
    """The corrector MLP ``dZ_hat = M(Z, a)``; ``z`` is ``(L, D)`` (or flat ``(L*D,)``) float32, ``a`` is ``(A,)``.

    A workspace is kept between calls; the GIL is released while the corrector runs.
    """

    @classmethod
    def load(
        cls,
        path: str | PathLike[str],
        *,
        k_step: int | None = None,
        unsafe_full_load: bool = False,
        kernel: Literal["auto", "avx512", "avx2", "portable"] = "auto",
    ) -> Corrector:
        """Loads ``path/model.safetensors`` + ``path/config.json``, or an authors' ``best_*.pt`` (converted
        in memory; needs torch; ``k_step`` supplies or overrides its ``k_step``). ``kernel`` forces a
        matrix-product path (``ValueError`` if this CPU lacks it); every path is exact fp32."""
    @property
    def token_dim(self) -> int: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def action_embed_dim(self) -> int: ...
    @property
    def widths(self) -> list[int]: ...
    @property
    def k_step(self) -> int: ...
    @property
    def kernel(self) -> Literal["avx512", "avx2", "portable"]:
        """The matrix-product path this corrector runs."""
    def forward(self, z: F32, a: F32) -> F32:
        """``M(z, a)``, of the shape of ``z``."""
    def loss_and_grad(self, z: F32, a: F32, target: F32) -> tuple[float, F32]:
        """``loss = 1 - cos(flat(M(z, a)), flat(target))`` and ``dloss/da`` (shape ``(A,)``)."""
    def session(self, z: F32, target: F32) -> GuidedSession:
        """A guided call over ``Z_t`` and ``dZ_corr``: the action-free half of ``in_proj`` computed once."""

class GuidedSession:
    """One guided replan (``Corrector.session``): updates chunks ``(C, Ad)``, ``Ad >= A``, in place.

    ``guide_velocity``: ``a_hat = (x_tau - tau v)[0, :A]``, ``v[0, :A] -= eta * (-tau * dloss/da_hat)``.
    ``guide_x0``: ``x0[0, :A] -= eta * dloss/da_hat`` with ``a_hat = x0[0, :A]``. Both return the loss
    ``1 - cos(flat(M(Z, a_hat)), flat(target))`` before the update.
    """

    @property
    def tokens(self) -> int: ...
    def predict(self, a: F32) -> F32:
        """``M(Z, a)`` for this call's ``Z``."""
    def loss_and_grad(self, a: F32) -> tuple[float, F32]:
        """``(loss, dloss/da)`` at ``a`` against this call's target."""
    def guide_velocity(self, v: F32, x_tau: F32, tau: float, eta: float = 1.0) -> float:
        """One velocity update at time ``tau``, in place on ``v``."""
    def guide_x0(self, x0: F32, eta: float = 1.0) -> float:
        """One clean-chunk update, in place on ``x0``."""

class Monitor:
    """Lag + score + detector + predictor: ``E_t = 1 - cos(dZ_hat, Z_t - Z_{t-k})`` per step."""

    def __init__(
        self,
        k: int,
        tokens: int,
        dim: int,
        action: int,
        config: DetectorConfig,
        predictor: Corrector | Callable[[F32, F32], F32],
    ) -> None: ...
    def step(self, z: F32, a: F32) -> Report:
        """One control step: ``z`` is ``Z_t`` ``(L, D)`` or flat ``(L*D,)``, ``a`` is ``a_t`` ``(A,)``."""
    def guidance(self) -> dict[str, F32] | None:
        """After an Interrupt: ``latent``, ``expected``, ``deviation``, ``target`` (each ``(L, D)``)."""
    def reset(self) -> None:
        """Episode start."""
    @property
    def steps(self) -> int: ...
    @property
    def k(self) -> int:
        """``k``, the prediction interval."""
    @property
    def tokens(self) -> int:
        """``L``."""
    @property
    def dim(self) -> int:
        """``D``."""
    @property
    def action(self) -> int:
        """``A``."""
    @property
    def config(self) -> DetectorConfig: ...

class PiperLoop:
    """The AgileX PiPER chunk executor (``vla-corrector-can``) on its own Rust thread: the loop keeps the
    timing (``tick_hz``, no GIL in the tick), Python feeds chunks and latents and serves replans.

    ``transport="udp_multicast"`` (``channel`` the IPv4 group, default ``239.74.163.2``; the emulator
    ``piper-emulator``) or ``"socketcan"`` (``channel`` the interface, default ``can0``: a real arm).
    ``workspace``: ``None`` (the default cylinder r <= 700 mm, 0 <= z <= 800 mm), ``"off"``,
    ``("box", min_xyz, max_xyz)`` or ``("cylinder", radius, z_min, z_max)``, mm in the base frame.
    With a ``corrector`` the core monitor (``k``, ``tokens``, ``detector``) watches every policy step.
    """

    def __init__(
        self,
        transport: str = "udp_multicast",
        *,
        channel: str | None = None,
        port: int = 43113,
        tick_hz: float = 200.0,
        policy_hz: float = 10.0,
        speed_percent: int = 50,
        max_step_deg: float = 0.5,
        workspace: str | tuple[str, tuple[float, float, float], tuple[float, float, float]] | tuple[str, float, float, float] | None = None,
        stop_action: str = "emergency_stop",
        corrector: Corrector | None = None,
        k: int = 1,
        tokens: int = 1,
        detector: DetectorConfig | None = None,
    ) -> None: ...
    def submit_chunk(self, chunk: npt.ArrayLike, *, radians: bool = False) -> None:
        """Queues a chunk ``(n, 6)`` joints in degrees, or ``(n, 7)`` with the gripper stroke in mm."""
    def push_latent(self, z: F32) -> None:
        """The newest latent ``Z_t`` ``(L, D)`` or ``(L*D,)``; fed to the monitor at the next policy step."""
    def poll_replan(self, timeout: float = 0.0) -> dict[str, Any] | None:
        """The next replan request (``reason``, ``policy_step``, ``at``, ``measured_deg``, ``hold_deg``,
        ``guidance``: ``None`` or ``latent``/``expected``/``deviation``/``target`` arrays ``(L, D)``)."""
    def poll_events(self, max: int = 4096) -> list[tuple[float, str, str]]:
        """Events since the last call: ``(at, name, detail)``."""
    def state(self) -> dict[str, Any] | None:
        """State, counters, targets, feedback, bus; ``None`` before the first tick."""
    def emergency_stop(self) -> None:
        """0x150 quick stop at the next tick; the loop enters ``Stopped``."""
    def stop(self) -> dict[str, Any]:
        """Stops the loop, joins its thread; the driver's timing (``period_error`` is the jitter)."""
    @property
    def running(self) -> bool: ...
    @property
    def chunk_capacity(self) -> int: ...
    @property
    def latent_shape(self) -> tuple[int, int]: ...
    @property
    def monitor_action_len(self) -> int: ...
