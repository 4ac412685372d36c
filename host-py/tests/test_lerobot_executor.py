"""End to end: a tiny LeRobot SmolVLA policy under the AdaptiveHorizonExecutor with a corrector. An
Interrupt's replan goes through the adapter's denoise_step hook (every Euler step guided), and every
other call is the stock one."""

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the LeRobot adapters need torch")
pytest.importorskip("lerobot", reason="the LeRobot adapters need lerobot 0.6.1 (requirements-lerobot.txt)")

import _tiny_policies as tp  # noqa: E402

import vla_corrector as vc  # noqa: E402
from vla_corrector.lerobot import adapt, tiny_smolvla  # noqa: E402

torch.set_num_threads(1)
CAM = "observation.images.cam"


def test_interrupts_replan_guided_through_the_policys_sampler(tmp_path):
    tiny = tiny_smolvla(image_shape=(3, 32, 32), chunk_size=12, num_steps=4, workdir=tmp_path / "policy")
    policy = adapt(tiny.policy, tiny.preprocessor, tiny.postprocessor)
    gen = torch.Generator().manual_seed(0)
    obs = {CAM: torch.rand(3, 32, 32, generator=gen), "observation.state": torch.zeros(4), "task": "pick the cube"}
    d = policy.latents(obs).shape[1]
    corrector, _ = tp.make_corrector(tmp_path / "corrector", d, 4, seed=1)
    # A detector on a hair trigger (threshold = the running median, one step over it fires), so that a
    # random policy in a random world interrupts within a few dozen steps.
    config = vc.DetectorConfig(window=3, min_scores=3, lambda_on=0.0, lambda_off=0.0, patience=1, cooldown=0,
                               reset_steps=1)
    executor = vc.AdaptiveHorizonExecutor(policy, horizon=10, corrector=corrector, config=config, k=1)
    hooked = []
    original = policy.velocity_hook

    def spy(guide):
        hooked.append(guide)
        return original(guide)

    policy.velocity_hook = spy
    for _ in range(60):
        action = executor.select_action(obs)
        assert action.shape == (4,) and action.dtype == np.float32
        obs[CAM] = (obs[CAM] + 0.1 * torch.randn(3, 32, 32, generator=gen)).clamp(0, 1)
    summary = executor.summary()
    trace = executor.trace.to_numpy()
    assert summary.interrupts >= 1 and summary.guided_calls == summary.interrupts == len(hooked)
    guided = trace[trace["guided"]]
    # Every Euler step of each guided call was guided (apply_every 1): num_steps updates, finite losses.
    assert (guided["guide_updates"] == 4).all() and np.isfinite(guided["guide_loss_first"]).all()
    assert (trace[~trace["guided"]]["guide_updates"] == 0).all()
    # calls per step (0, 1, or 2 when an empty queue's first action already interrupts) add up, and each
    # guided call is the replan at an Interrupt step.
    assert summary.calls == int(trace["calls"].sum())
    assert (trace["interrupt"] == trace["guided"]).all()
    assert all(g.updates == 4 for g in hooked)
