"""Training a tiny SmolVLA from scratch on a local LeRobotDataset (vla_corrector.lerobot.train_policy):
the loss falls, training is deterministic for a seed, and a saved policy reloads to the same chunks."""

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="policy training needs torch")
lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset", reason="needs lerobot 0.6.1")

from vla_corrector.lerobot import adapt  # noqa: E402
from vla_corrector.lerobot.train_policy import (  # noqa: E402
    PolicySpec,
    action_chunk_timestamps,
    cosine_with_warmup,
    load_policy,
    train_policy,
)

torch.set_num_threads(1)
CAM = "observation.images.cam"
SPEC = PolicySpec(kind="smolvla", image_keys=(CAM,), image_shape=(3, 32, 32), state_dim=4, action_dim=4,
                  chunk_size=8, num_steps=4, vision_width=32, text_width=32)


def make_dataset(root, episodes=4, length=24):
    """Actions follow the state (a_t = 0.5 * s_t + 0.1), states move on a line: a learnable task."""
    features = {
        "observation.state": {"dtype": "float32", "shape": (4,), "names": None},
        CAM: {"dtype": "image", "shape": (32, 32, 3), "names": ["height", "width", "channels"]},
        "action": {"dtype": "float32", "shape": (4,), "names": None},
    }
    ds = lerobot_dataset.LeRobotDataset.create(repo_id="local/policy", root=root, fps=10, features=features,
                                               use_videos=False)
    for e in range(episodes):
        for t in range(length):
            s = np.array([np.sin(0.2 * t + e), np.cos(0.1 * t), 0.05 * t, e / episodes], np.float32)
            image = np.zeros((32, 32, 3), np.uint8)
            image[:, : 1 + t % 32] = 40 * e
            ds.add_frame({"observation.state": s, CAM: image, "action": 0.5 * s + 0.1, "task": "reach the goal"})
        ds.save_episode()
    ds.finalize()
    return lerobot_dataset.LeRobotDataset("local/policy", root=root,
                                          delta_timestamps=action_chunk_timestamps(SPEC, 10))


def test_training_lowers_the_loss_and_reloads(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    dataset = make_dataset(tmp_path / "ds")
    tiny, history = train_policy(dataset, SPEC, tmp_path / "p", steps=60, batch_size=16, lr=3e-3, warmup=5,
                                 progress=False)
    first, last = np.mean(history.loss[:10]), np.mean(history.loss[-10:])
    assert last < 0.6 * first, (first, last)
    for name in ("policy.safetensors", "spec.json", "stats.json", "history.json"):
        assert (tmp_path / "p" / name).is_file()
    again = load_policy(tmp_path / "p", workdir=tmp_path / "vlm2")
    frame = dataset[5]
    obs = {CAM: frame[CAM], "observation.state": frame["observation.state"], "task": frame["task"]}
    a, b = adapt(tiny.policy, tiny.preprocessor, tiny.postprocessor), adapt(again.policy, again.preprocessor,
                                                                           again.postprocessor)
    np.testing.assert_array_equal(a.predict_chunk(obs, seed=3), b.predict_chunk(obs, seed=3))
    # The dataset's statistics normalize the actions: the normalized frame action has mean ~0 over frames.
    stats = dataset.meta.stats["action"]
    np.testing.assert_allclose(b.normalized_action(dict(obs, action=frame["action"][0])),
                               (frame["action"][0].numpy() - stats["mean"]) / stats["std"], rtol=1e-4, atol=1e-5)


def test_training_is_deterministic_for_a_seed(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    dataset = make_dataset(tmp_path / "ds", episodes=2, length=12)
    _, h1 = train_policy(dataset, SPEC, tmp_path / "a", steps=6, batch_size=8, progress=False, seed=4)
    _, h2 = train_policy(dataset, SPEC, tmp_path / "b", steps=6, batch_size=8, progress=False, seed=4)
    _, h3 = train_policy(dataset, SPEC, tmp_path / "c", steps=6, batch_size=8, progress=False, seed=5)
    assert h1.loss == h2.loss and h1.loss != h3.loss
    assert (tmp_path / "a" / "policy.safetensors").read_bytes() == (tmp_path / "b" / "policy.safetensors").read_bytes()


def test_schedule_and_errors(tmp_path):
    assert cosine_with_warmup(0, 100, 10) == pytest.approx(0.1)
    assert cosine_with_warmup(10, 100, 10) == pytest.approx(1.0)
    assert cosine_with_warmup(100, 100, 10) == pytest.approx(0.05)
    with pytest.raises(ValueError, match="kind"):
        PolicySpec(kind="act", image_keys=(CAM,), image_shape=(3, 32, 32), state_dim=4, action_dim=4)
    with pytest.raises(FileNotFoundError, match="not a trained policy folder"):
        load_policy(tmp_path)


def _vision(policy):
    vision = policy.model.vlm_with_expert.get_vlm_model().vision_model
    return {name: p.detach().clone() for name, p in vision.named_parameters()}


@pytest.mark.parametrize("train_vlm", [False, True])
def test_train_vlm_decides_whether_the_vision_tower_learns(tmp_path, monkeypatch, train_vlm):
    """SmolVLA's defaults freeze the (here random) VLM; ``train_vlm`` trains it with the expert, and the
    choice survives ``spec.json``."""
    from dataclasses import replace

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    dataset = make_dataset(tmp_path / "ds", episodes=2, length=12)
    spec = replace(SPEC, train_vlm=train_vlm)
    initial = _vision(spec.build(dict(dataset_stats_of(dataset)), tmp_path / "init").policy)
    tiny, _ = train_policy(dataset, spec, tmp_path / "p", steps=4, batch_size=8, lr=1e-2, warmup=1, progress=False)
    trained = _vision(tiny.policy)
    changed = [name for name in initial if not torch.equal(initial[name], trained[name])]
    assert (len(changed) == len(initial)) if train_vlm else not changed, changed
    assert PolicySpec.from_json((tmp_path / "p" / "spec.json").read_text()).train_vlm is train_vlm


def test_a_spec_from_before_train_vlm_loads_as_frozen():
    raw = SPEC.to_json().replace(',\n  "train_vlm": false', "")
    assert "train_vlm" not in raw
    assert PolicySpec.from_json(raw) == SPEC and not SPEC.train_vlm


def dataset_stats_of(dataset):
    from vla_corrector.lerobot.train_policy import dataset_stats

    return dataset_stats(dataset.meta.stats, ("observation.state", "action"))
