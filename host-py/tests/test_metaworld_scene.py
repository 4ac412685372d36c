"""Latents that carry the scene (issue 24): the probe's grouped ridge, a counterfactual frame that
leaves the episode untouched, the auxiliary scene head, and the corrector's validation split by source."""

import json
from dataclasses import replace

import numpy as np
import pytest

from vla_corrector.experiments.metaworld.probe import ProbeParams, _folds, grouped_ridge_r2, probe_section


def _episodes(n_eps: int, per: int, features: int, rng: np.random.Generator):
    groups = np.repeat(np.arange(n_eps), per)
    x = rng.normal(size=(n_eps * per, features))
    return x, groups


def test_the_ridge_probe_finds_a_linear_code_and_no_code_in_noise():
    rng = np.random.default_rng(0)
    x, groups = _episodes(10, 20, 40, rng)
    w = rng.normal(size=(40, 3))
    y = x @ w + 0.01 * rng.normal(size=(200, 3))
    alphas = (1e-3, 1e-1, 10.0, 1e3)
    assert grouped_ridge_r2(x, y, groups, 5, alphas) > 0.99
    noise = rng.normal(size=(200, 3))
    assert grouped_ridge_r2(x, noise, groups, 5, alphas) < 0.05


def test_the_probe_never_tests_on_an_episode_it_trained_on():
    """An episode constant that only the episode identity explains: a probe that leaked episodes
    across folds could read it from per-episode features; grouped folds cannot."""
    rng = np.random.default_rng(1)
    n_eps, per = 12, 15
    groups = np.repeat(np.arange(n_eps), per)
    ident = np.eye(n_eps)[groups]  # one feature per episode
    x = np.hstack([ident, rng.normal(size=(n_eps * per, 5))])
    y = rng.normal(size=(n_eps, 2))[groups]
    assert grouped_ridge_r2(x, y, groups, 4, (1e-6, 1e-3, 1.0)) < 0.05
    masks = _folds(groups, 4)
    assert sum(m.sum() for m in masks) == len(groups)
    for m in masks:
        assert not set(groups[m]) & set(groups[~m])


def test_probe_params_are_checked():
    with pytest.raises(ValueError, match="folds"):
        ProbeParams(episodes=2, folds=5)
    with pytest.raises(ValueError, match="jump"):
        ProbeParams(jump=0.0)


def test_the_probe_section_lists_every_task_and_the_mean():
    row = {"r2_hand": 0.9, "r2_object": 0.1, "r2_goal": 0.0, "r2_object_at_reset": 0.2, "r2_goal_at_reset": -0.1,
           "dz_step": 0.05, "dz_goal_jump": 0.01, "dz_object_jump": None}
    text = probe_section({"params": json.loads(json.dumps(ProbeParams().__dict__)), "tasks": {"push-v3": row},
                          "mean": row})
    assert "| push-v3 | 0.900 | 0.100 | 0.000 | 0.200 | -0.100 | 0.050 | 0.010 | - |" in text
    assert "| mean |" in text


def test_the_corrector_validation_holds_rollouts_in_their_share():
    from vla_corrector.experiments.metaworld.pipeline import _split_by_source
    from vla_corrector.experiments.metaworld.rollouts import FIRST_INDEX
    from vla_corrector.train import Transitions

    index = np.concatenate([np.repeat(np.arange(20), 12), np.repeat(FIRST_INDEX + np.arange(10), 12)])
    z = np.zeros((len(index), 1, 2), np.float32)
    a = np.zeros((len(index), 4), np.float32)
    t = Transitions.from_arrays(z, a, index, k=2)
    train, val = _split_by_source(t, 0.2, 0)
    assert set(train.episodes).isdisjoint(val.episodes)
    assert set(train.episodes) | set(val.episodes) == set(t.episodes)
    assert sum(e >= FIRST_INDEX for e in val.episodes) == 2 and sum(e < FIRST_INDEX for e in val.episodes) == 4


metaworld = pytest.importorskip("metaworld", reason="MetaWorld tests need metaworld (requirements-lerobot.txt)")


def test_a_counterfactual_frame_leaves_the_episode_untouched():
    from vla_corrector.experiments.metaworld.disturb import place_goal, place_object
    from vla_corrector.experiments.metaworld.env import EnvConfig, MetaWorldEnv, rendering_available

    if not rendering_available()[0]:
        pytest.skip(f"no OpenGL context for MetaWorld: {rendering_available()[1]}")

    def run(probe: bool):
        env = MetaWorldEnv(EnvConfig("push-v3", image_size=32, episode_length=30))
        frames, moved = [], []
        try:
            env.reset(4_500_000)
            for t in range(25):
                if probe and t % 5 == 0:
                    goal = env.phase().goal_pos + np.array([0.1, 0.0, 0.0])
                    moved.append(env.frame_if(lambda e, g=goal: place_goal(e, "push-v3", g)))
                    obj = env.phase().obj_pos + np.array([0.0, 0.1, 0.0])
                    moved.append(env.frame_if(lambda e, o=obj: place_object(e, o)))
                frames.append(env.render())
                env.step(env.expert_action())
            return np.stack(frames), env.raw_obs.copy(), moved
        finally:
            env.close()

    plain, end_plain, _ = run(False)
    probed, end_probed, moved = run(True)
    np.testing.assert_array_equal(plain, probed)
    np.testing.assert_array_equal(end_plain, end_probed)
    # and the counterfactual frames do show the change
    assert all(not np.array_equal(m, plain[5 * (i // 2)]) for i, m in enumerate(moved))


def test_the_scene_head_trains_with_the_policy(tmp_path):
    pytest.importorskip("lerobot", reason="the policy needs lerobot 0.6.1")
    from vla_corrector.experiments.metaworld.pipeline import PolicyParams, _scene_dims, run_train_policy, smoke_config

    with pytest.raises(ValueError, match="train_vlm"):
        PolicyParams(scene_weight=1.0)
    cfg = smoke_config()
    with pytest.raises(ValueError, match="object or goal"):
        _scene_dims(replace(cfg, policy=replace(cfg.policy, train_vlm=True, scene_weight=1.0)))
    cfg = replace(cfg, collect=replace(cfg.collect, state="object_goal"),
                  policy=replace(cfg.policy, train_vlm=True, scene_weight=1.0))
    assert _scene_dims(cfg) == (4, 5, 6, 7, 8, 9)
    res = run_train_policy(tmp_path, cfg, progress=False)
    history = json.loads((res.path / "history.json").read_text())
    assert len(history["aux_loss"]) == cfg.policy.steps
    assert (res.path / "scene_head.safetensors").is_file()
    assert res.summary["last_scene_loss"] < res.summary["first_scene_loss"]


def test_compare_names_what_is_not_a_report(tmp_path, capsys):
    from vla_corrector.experiments.metaworld.cli import main

    assert main(["compare", str(tmp_path)]) == 2
    assert "not a held-out report" in capsys.readouterr().err
    assert main(["compare", str(tmp_path), str(tmp_path), "--names", "one"]) == 2
    assert "one per report folder" in capsys.readouterr().err
    assert main(["heldout", "--workdir", str(tmp_path / "w"), "--models", str(tmp_path)]) == 2
    assert "incomplete" in capsys.readouterr().err


def test_the_patch_size_must_divide_the_frame(tmp_path, capsys):
    from vla_corrector.experiments.metaworld.cli import main
    from vla_corrector.experiments.metaworld.collect import CollectConfig
    from vla_corrector.experiments.metaworld.pipeline import PipelineConfig, PolicyParams

    assert main(["train-policy", "--workdir", str(tmp_path), "--image-size", "96",
                 "--patch-size", "10"]) == 2
    assert "patch_size: expected a divisor of the image size 96 px" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # refused before any stage ran
    larger = PipelineConfig(collect=CollectConfig(tasks=("push-v3",), image_size=96), policy=PolicyParams(patch_size=12))
    assert (larger.collect.image_size // larger.policy.patch_size) ** 2 == 64  # the 64 px frame's token count
