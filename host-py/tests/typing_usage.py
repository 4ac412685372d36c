"""A user's code, type-checked by ``mypy --strict`` against the stubs (``test_stubs.py``); never run."""

import numpy as np
import numpy.typing as npt

import vla_corrector as vc


def predictor(z: npt.NDArray[np.float32], a: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    out: npt.NDArray[np.float32] = np.zeros_like(z)
    out += a[0]
    return out


def episode(corrector: vc.Corrector, latents: list[npt.NDArray[np.float32]]) -> int:
    config = vc.DetectorConfig.reference_eval()
    custom = vc.DetectorConfig(window=20, min_scores=20, jump_trigger=None, hard_retrigger=(0.08, 3))
    assert custom.window == 20
    monitor = vc.Monitor(2, latents[0].shape[0], corrector.token_dim, corrector.action_dim, config, corrector)
    callable_monitor = vc.Monitor(2, 4, 8, 1, config, predictor)
    callable_monitor.reset()
    a = np.zeros(corrector.action_dim, np.float32)
    interrupts = 0
    for z in latents:
        report: vc.Report = monitor.step(z, a)
        if report.interrupt:
            interrupts += 1
            guidance = monitor.guidance()
            if guidance is not None:
                loss, grad = corrector.loss_and_grad(z, a, guidance["target"])
                a = a - np.float32(0.1 * loss) * grad
    score: float | None = vc.deviation_score(latents[-1], latents[0], latents[-1])
    detector = vc.Detector(config)
    detector.step(score)
    return interrupts


def guided_replan(corrector: vc.Corrector, monitor: vc.Monitor, chunk: npt.NDArray[np.float32]) -> float:
    guidance = monitor.guidance()
    if guidance is None:
        return 0.0
    session: vc.GuidedSession = corrector.session(guidance["latent"], guidance["target"])
    v = np.zeros_like(chunk)
    loss: float = session.guide_velocity(v, chunk, 1.0)
    loss += session.guide_x0(chunk, eta=0.5)
    guide = vc.Guide.start(corrector, guidance, vc.OggSchedule(eta=1.0, apply_every=2))
    step_loss: float | None = guide.velocity(v, chunk, 0.9, 0)
    return loss + (step_loss or 0.0) + guide.seconds
