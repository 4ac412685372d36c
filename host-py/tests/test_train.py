"""Corrector training (vla_corrector.model, .train, .cli train-corrector): the torch module matches the
docs/design.md section 5 names and the golden forward outputs, a saved folder loads in the Rust core with the same
forward, transitions stay inside episodes, the split is by episode, training learns a synthetic latent
dynamics, early stopping keeps the best weights, runs are deterministic, the CLI works end to end and
reports user errors in one line, and episodes come out of a local LeRobot dataset."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import vla_corrector as vc  # noqa: E402
from _golden import GOLDEN, read_safetensors, rel_err  # noqa: E402
from vla_corrector import cli  # noqa: E402
from vla_corrector.model import CorrectorNet, load_corrector, save_corrector  # noqa: E402
from vla_corrector.train import (  # noqa: E402
    DataError,
    Episode,
    History,
    Transitions,
    cosine_lr,
    evaluate_corrector,
    extract_episodes,
    load_episodes_npz,
    plot_history,
    save_episodes_npz,
    train_corrector,
)

torch.set_num_threads(1)

L, D, A = 3, 6, 2
FAST = dict(widths=[32, 32], action_embed_dim=8, batch_size=32, lr=3e-3, progress=False)


def dynamics_episodes(n=12, T=30, sign=1.0, seed=0, first_index=0):
    """``Z_{t+1} = 0.9 Z_t + sign * B a_t`` per token (B fixed, (D, A)), random Z_0 and actions."""
    g = np.random.default_rng(seed)
    B = np.random.default_rng(123).normal(size=(D, A)).astype(np.float32) * 0.5
    out = []
    for e in range(n):
        z = np.zeros((T, L, D), np.float32)
        z[0] = g.normal(size=(L, D))
        a = g.normal(size=(T, A)).astype(np.float32)
        for t in range(T - 1):
            z[t + 1] = 0.9 * z[t] + sign * (B @ a[t])[None, :]
        out.append(Episode(z, a, first_index + e))
    return out


def write_npz(path, episodes):
    save_episodes_npz(path, episodes)
    return path


# ---------------------------------------------------------------------------------------------
# The module and its files


def test_module_names_are_the_spec_tensors_and_it_reproduces_the_golden_forward():
    for case in ["w_change", "l1", "a7", "tiny", "ckpt"]:
        folder = GOLDEN / "corrector" / case
        golden = read_safetensors(folder / "model.safetensors")
        config = json.loads((folder / "config.json").read_text())
        fresh = CorrectorNet(config["token_dim"], config["action_dim"], config["action_embed_dim"], config["widths"])
        assert sorted(fresh.state_dict()) == sorted(golden), case  # the key set, independently of the loader
        assert {k: tuple(v.shape) for k, v in fresh.state_dict().items()} == {k: v.shape for k, v in golden.items()}
        model, k_step = load_corrector(folder)
        assert k_step == config["k_step"]
        io = read_safetensors(folder / "io.safetensors")
        with torch.no_grad():
            out = model(torch.from_numpy(io["z"]), torch.from_numpy(io["a"])).numpy()
        assert rel_err(out, io["forward_out"]) < 1e-5, case
        # a batch of one gives the same numbers as the unbatched call
        with torch.no_grad():
            batched = model(torch.from_numpy(io["z"])[None], torch.from_numpy(io["a"])[None]).numpy()[0]
        np.testing.assert_allclose(batched, out, rtol=0, atol=1e-6)


def test_saved_golden_weights_are_byte_identical_to_the_golden_files(tmp_path):
    folder = GOLDEN / "corrector" / "w_change"
    model, k_step = load_corrector(folder)
    save_corrector(model, tmp_path, k_step)
    assert (tmp_path / "model.safetensors").read_bytes() == (folder / "model.safetensors").read_bytes()
    assert (tmp_path / "config.json").read_text() == (folder / "config.json").read_text()


def test_a_saved_model_loads_in_the_core_and_gives_the_torch_forward(tmp_path):
    torch.manual_seed(3)
    model = CorrectorNet(D, A, 5, [8, 12, 12, 6])  # transitions 0 (8 -> 12) and 2 (12 -> 6), not 1
    with torch.no_grad():  # move the LayerNorms away from their identity init
        for name, p in model.named_parameters():
            if p.ndim == 1:
                p.add_(0.1 * torch.randn(p.shape))
    assert {k for k in model.state_dict() if k.startswith("transitions.")} == {
        "transitions.0.0.weight", "transitions.0.0.bias", "transitions.0.1.weight", "transitions.0.1.bias",
        "transitions.2.0.weight", "transitions.2.0.bias", "transitions.2.1.weight", "transitions.2.1.bias",
    }
    model.eval()
    save_corrector(model, tmp_path / "m", 4)
    text = (tmp_path / "m" / "config.json").read_text()
    assert list(json.loads(text)) == ["token_dim", "action_dim", "action_embed_dim", "widths", "k_step", "layer_norm_eps"]
    assert json.loads(text) == {"token_dim": D, "action_dim": A, "action_embed_dim": 5, "widths": [8, 12, 12, 6],
                                "k_step": 4, "layer_norm_eps": 1e-5}
    from safetensors.numpy import load_file  # an independent reader of the file

    stored = load_file(str(tmp_path / "m" / "model.safetensors"))
    for name, tensor in model.state_dict().items():
        assert stored[name].dtype == np.float32
        np.testing.assert_array_equal(stored[name], tensor.numpy())

    core = vc.Corrector.load(tmp_path / "m")
    assert (core.token_dim, core.action_dim, core.action_embed_dim, core.widths, core.k_step) == (D, A, 5, [8, 12, 12, 6], 4)
    g = np.random.default_rng(0)
    for tokens in (1, 4):
        z = g.normal(size=(tokens, D)).astype(np.float32)
        a = g.normal(size=A).astype(np.float32)
        with torch.no_grad():
            want = model(torch.from_numpy(z), torch.from_numpy(a)).numpy()
        got = core.forward(z, a)
        assert np.abs(want).max() > 0.1
        assert rel_err(got, want) < 1e-5


def test_non_finite_weights_are_not_saved(tmp_path):
    model = CorrectorNet(D, A, 4, [8])
    with torch.no_grad():
        model.out_proj.bias[0] = float("nan")
    with pytest.raises(ValueError, match="out_proj.bias"):
        save_corrector(model, tmp_path, 1)
    assert not (tmp_path / "model.safetensors").exists()


# ---------------------------------------------------------------------------------------------
# Transitions and the split


def test_transitions_stay_inside_episodes():
    g = np.random.default_rng(1)
    lengths = {10: 5, 11: 1, 13: 2, 12: 7}  # episodes 11 and 13 have T <= k: no transitions
    eps = [Episode(g.normal(size=(T, L, D)).astype(np.float32), g.normal(size=(T, A)).astype(np.float32), i)
           for i, T in lengths.items()]
    tr = Transitions.from_episodes(eps, k=2)
    assert len(tr) == (5 - 2) + 0 + 0 + (7 - 2)
    assert tr.episodes == [10, 12]
    assert (tr.tokens, tr.token_dim, tr.action_dim, tr.k) == (L, D, A, 2)
    z, a, dz = tr.batch(np.arange(len(tr)))
    want = [(e.latents[t], e.actions[t], e.latents[t + 2] - e.latents[t]) for e in eps for t in range(len(e) - 2)]
    for i, (wz, wa, wdz) in enumerate(want):
        np.testing.assert_array_equal(z[i], wz)
        np.testing.assert_array_equal(a[i], wa)
        np.testing.assert_allclose(dz[i], wdz, rtol=0, atol=1e-6)
    assert list(tr.sample_episodes) == [10] * 3 + [12] * 5


def test_bad_episode_data_is_refused_by_name():
    good = dynamics_episodes(2, 6)
    with pytest.raises(DataError, match="episode 1"):
        Transitions.from_episodes([good[0], Episode(good[1].latents, good[1].actions[:-1], 1)], 1)
    with pytest.raises(DataError, match="do not match"):
        Transitions.from_episodes([good[0], Episode(good[1].latents[:, :, :-1], good[1].actions, 1)], 1)
    bad = good[1].latents.copy()
    bad[2, 0, 0] = np.nan
    with pytest.raises(DataError, match="episode 1: non-finite latents"):
        Transitions.from_episodes([good[0], Episode(bad, good[1].actions, 1)], 1)
    with pytest.raises(DataError, match="appears twice"):
        Transitions.from_episodes([good[0], good[0]], 1)
    with pytest.raises(DataError, match="episode 0 are not one contiguous run"):
        Transitions.from_arrays(np.zeros((6, L, D)), np.zeros((6, A)), np.array([0, 0, 1, 1, 0, 0]), 1)
    with pytest.raises(DataError, match="no transitions"):
        Transitions.from_episodes(good, 6)


def test_the_split_is_by_episode_seeded_and_needs_two_episodes():
    tr = Transitions.from_episodes(dynamics_episodes(20, 6), 1)
    train, val = tr.split(0.25, seed=7)
    assert len(val.episodes) == 5 and len(train.episodes) == 15
    assert not set(train.episodes) & set(val.episodes)
    assert set(train.episodes) | set(val.episodes) == set(range(20))
    assert set(val.sample_episodes) == set(val.episodes) and set(train.sample_episodes) == set(train.episodes)
    assert len(train) + len(val) == len(tr)
    assert tr.split(0.25, seed=7)[1].episodes == val.episodes
    assert tr.split(0.25, seed=8)[1].episodes != val.episodes
    assert len(tr.split(0.01, 0)[1].episodes) == 1  # at least one validation episode
    assert len(tr.split(0.99, 0)[0].episodes) == 1  # and at least one training episode
    one = Transitions.from_episodes(dynamics_episodes(1, 6), 1)
    with pytest.raises(DataError, match="too few episodes"):
        one.split(0.1, 0)
    with pytest.raises(DataError, match="val_fraction"):
        tr.split(1.0, 0)


# ---------------------------------------------------------------------------------------------
# Training


@pytest.fixture(scope="module")
def trained():
    tr = Transitions.from_episodes(dynamics_episodes(12, 30), 1)
    train, val = tr.split(0.25, seed=0)
    model, history = train_corrector(train, val, epochs=8, k_step=1, **FAST)
    return train, val, model, history


def test_training_learns_the_dynamics(trained):
    train, val, model, history = trained
    assert history.best_val_loss < 0.2 * history.initial_val_loss, (history.initial_val_loss, history.val_loss)
    assert history.initial_val_cos < 0.5 < 0.9 < history.best_val_cos
    assert history.val_loss[-1] < history.val_loss[0]
    assert len(history.epoch) == len(history.train_loss) == len(history.val_loss) == len(history.val_cos) == len(history.lr) == 8
    assert history.epoch == list(range(1, 9)) and history.best_epoch == int(np.argmin(history.val_loss)) + 1
    # the returned model is the best epoch's, and the recorded numbers are its
    ev = evaluate_corrector(model, val, beta=1.0)
    assert ev.loss == pytest.approx(history.best_val_loss, rel=1e-5)
    assert ev.cos == pytest.approx(history.best_val_cos, rel=1e-5)
    assert not model.training
    # cosine annealing per step, from lr down towards 0.01 * lr
    steps = history.settings["steps_per_epoch"]
    assert steps == -(-len(train) // 32)
    assert history.lr == [pytest.approx(cosine_lr(e * steps - 1, 8 * steps, 3e-3, 3e-5)) for e in range(1, 9)]
    assert all(x > y for x, y in zip(history.lr, history.lr[1:]))
    assert cosine_lr(0, 10, 1.0, 0.01) == 1.0 and cosine_lr(10, 10, 1.0, 0.01) == pytest.approx(0.01)
    assert history.settings["train_episodes"] == train.episodes and history.settings["val_episodes"] == val.episodes
    assert History.from_dict(json.loads(json.dumps(history.to_dict()))) == history


def test_the_same_seed_gives_the_same_weights_and_another_seed_does_not(trained):
    train, val, model, history = trained
    again, h2 = train_corrector(train, val, epochs=8, **FAST)
    for name, tensor in model.state_dict().items():
        assert torch.equal(tensor, again.state_dict()[name]), name
    assert h2.val_loss == history.val_loss
    # the seed alone decides: torch's global RNG neither matters nor changes
    torch.manual_seed(5)
    before = torch.get_rng_state()
    first, _ = train_corrector(train, val, epochs=1, seed=0, **FAST)
    assert torch.equal(torch.get_rng_state(), before)
    torch.manual_seed(6)
    second, _ = train_corrector(train, val, epochs=1, seed=0, **FAST)
    assert torch.equal(first.in_proj.weight, second.in_proj.weight)
    other, _ = train_corrector(train, val, epochs=1, seed=1, **FAST)
    assert not torch.equal(other.in_proj.weight, first.in_proj.weight)


def test_early_stopping_stops_and_keeps_the_best_weights():
    train = Transitions.from_episodes(dynamics_episodes(6, 30, sign=1.0, seed=0), 1)
    val = Transitions.from_episodes(dynamics_episodes(3, 30, sign=-1.0, seed=1), 1)  # the opposite action effect
    model, history = train_corrector(train, val, epochs=30, patience=3, **FAST)
    assert history.stopped_early
    assert len(history.epoch) == history.best_epoch + 3 < 30
    assert min(history.val_loss[history.best_epoch:]) >= history.best_val_loss
    assert history.val_loss[-1] > history.best_val_loss
    assert evaluate_corrector(model, val).loss == pytest.approx(history.best_val_loss, rel=1e-5)
    # without patience it runs every epoch
    _, full = train_corrector(train, val, epochs=len(history.epoch) + 1, patience=None, **FAST)
    assert len(full.epoch) == len(history.epoch) + 1 and not full.stopped_early


def test_bad_settings_are_refused():
    tr = Transitions.from_episodes(dynamics_episodes(3, 6), 1)
    train, val = tr.split(0.3, 0)
    with pytest.raises(ValueError, match="lr"):
        train_corrector(train, val, widths=[8], action_embed_dim=2, lr=0.0, progress=False)
    with pytest.raises(DataError, match="k_step = 2"):
        train_corrector(train, val, widths=[8], action_embed_dim=2, k_step=2, progress=False)
    other = Transitions.from_episodes(dynamics_episodes(2, 6), 2)
    with pytest.raises(DataError, match="k = 2"):
        train_corrector(train, other, widths=[8], action_embed_dim=2, progress=False)


def test_the_loss_plot_is_a_png(trained, tmp_path):
    plot_history(trained[3], tmp_path / "loss.png")
    data = (tmp_path / "loss.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


# ---------------------------------------------------------------------------------------------
# CLI


def run_cli(*args):
    """``python -m vla_corrector.cli ARGS`` in a fresh interpreter."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "vla_corrector.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=300)


def test_cli_trains_from_an_npz_end_to_end(tmp_path):
    npz = write_npz(tmp_path / "eps.npz", dynamics_episodes(8, 25))
    out = tmp_path / "run"
    r = run_cli("train-corrector", "--transitions", npz, "--k", 2, "--widths", "16,24", "--action-embed-dim", 4,
                "--epochs", 3, "--batch-size", 64, "--lr", "3e-3", "--val-fraction", 0.25, "--out", out,
                "--no-progress", "--threads", 1)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""  # --no-progress: no bars
    assert "best epoch" in r.stdout and "val cos" in r.stdout and str(out / "model.safetensors") in r.stdout
    assert (out / "loss.png").read_bytes()[:4] == b"\x89PNG"
    history = json.loads((out / "history.json").read_text())
    assert history["epoch"] == [1, 2, 3] and history["settings"]["k_step"] == 2
    assert len(history["settings"]["val_episodes"]) == 2
    config = json.loads((out / "config.json").read_text())
    assert config == {"token_dim": D, "action_dim": A, "action_embed_dim": 4, "widths": [16, 24], "k_step": 2,
                      "layer_norm_eps": 1e-5}
    core = vc.Corrector.load(out)
    model, k_step = load_corrector(out)
    assert k_step == 2
    z = np.random.default_rng(0).normal(size=(L, D)).astype(np.float32)
    a = np.ones(A, np.float32)
    with torch.no_grad():
        assert rel_err(core.forward(z, a), model(torch.from_numpy(z), torch.from_numpy(a)).numpy()) < 1e-5
    # a second run into the same folder needs --overwrite
    again = run_cli("train-corrector", "--transitions", npz, "--out", out)
    assert again.returncode == 2 and "--overwrite" in again.stderr and "Traceback" not in again.stderr


def user_error(capsys, *args):
    """Runs ``main(args)`` in-process; asserts exit 2 with one stderr line and returns it."""
    code = cli.main([str(a) for a in args])
    captured = capsys.readouterr()
    assert code == 2, captured
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vlac train-corrector: error: "), captured.err
    return lines[0]


def test_cli_user_errors_are_one_line_and_exit_2(tmp_path, capsys):
    out = tmp_path / "out"
    assert "no such file" in user_error(capsys, "train-corrector", "--transitions", tmp_path / "none.npz", "--out", out)
    np.savez(tmp_path / "shape.npz", latents=np.zeros((10, L, D), np.float32), actions=np.zeros((9, A), np.float32),
             episode_index=np.zeros(10, np.int64))
    assert "frame counts differ" in user_error(capsys, "train-corrector", "--transitions", tmp_path / "shape.npz", "--out", out)
    np.savez(tmp_path / "keys.npz", latents=np.zeros((10, L, D), np.float32))
    assert "missing array(s) actions, episode_index" in user_error(capsys, "train-corrector", "--transitions",
                                                                   tmp_path / "keys.npz", "--out", out)
    write_npz(tmp_path / "one.npz", dynamics_episodes(1, 10))
    assert "too few episodes" in user_error(capsys, "train-corrector", "--transitions", tmp_path / "one.npz", "--out", out,
                                            "--k", 1)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    assert "junk.npz is text starting 'not a zip', not an .npz archive" in user_error(capsys, "train-corrector", "--transitions", tmp_path / "junk.npz", "--out", out)
    assert "exactly one input" in user_error(capsys, "train-corrector", "--out", out)
    assert "needs --latents-module" in user_error(capsys, "train-corrector", "--dataset", tmp_path, "--out", out)
    assert "not a LeRobot dataset" in user_error(capsys, "train-corrector", "--dataset", tmp_path, "--latents-module",
                                                 "os:getcwd", "--out", out)
    assert "cannot import" in user_error(capsys, "train-corrector", "--dataset", tmp_path, "--latents-module",
                                         "no_such_module_xyz:f", "--out", out)
    assert "--out DIR is required" in user_error(capsys, "train-corrector", "--transitions", tmp_path / "one.npz")
    assert not out.exists()
    # argparse's own usage errors are exit 2 as well; --help is 0 and documents every option
    assert cli.main(["train-corrector", "--k", "0"]) == 2
    assert cli.main(["train-corrector", "--help"]) == 0
    text = capsys.readouterr().out
    for option in ["--transitions", "--dataset", "--latents-module", "--extract-only", "--k", "--widths", "--action-embed-dim",
                   "--epochs", "--batch-size", "--lr", "--weight-decay", "--beta", "--patience", "--val-fraction", "--seed",
                   "--out", "--no-progress", "episode_index"]:
        assert option in text, option


def test_the_registry_takes_more_subcommands(capsys):
    calls = []
    cmd = cli.Command("echo-test", "test command", lambda p: p.add_argument("--x", type=int), lambda a: calls.append(a.x) or 0)
    cli.register(cmd)
    try:
        assert cli.main(["echo-test", "--x", "3"]) == 0 and calls == [3]
        with pytest.raises(ValueError, match="twice"):
            cli.register(cmd)
    finally:
        del cli.COMMANDS["echo-test"]
    assert cli.main([]) == 2


# ---------------------------------------------------------------------------------------------
# Episodes from datasets


def frame_latents(frame):
    """A deterministic (2, 3) latent from a frame: the state, and the image's channel means."""
    return np.stack([frame["observation.state"].numpy(), frame["observation.image"].mean(dim=(1, 2)).numpy()])


def test_extract_episodes_orders_frames_and_checks_them():
    frames = [{"episode_index": e, "frame_index": f, "action": np.array([e, f], np.float32), "x": float(10 * e + f)}
              for e, f in [(0, 1), (0, 0), (3, 0), (0, 2), (3, 1)]]
    eps = extract_episodes(frames, lambda fr: np.full((1, 2), fr["x"]), progress=False)
    assert [e.index for e in eps] == [0, 3]
    np.testing.assert_array_equal(eps[0].latents[:, 0, 0], [0, 1, 2])
    np.testing.assert_array_equal(eps[1].actions, [[3, 0], [3, 1]])
    assert [e.index for e in extract_episodes(frames, lambda fr: np.zeros((1, 2)), episodes=[3], progress=False)] == [3]
    with pytest.raises(DataError, match="not consecutive"):
        extract_episodes(frames[1:], lambda fr: np.zeros((1, 2)), progress=False)
    with pytest.raises(DataError, match=r"expected shape \(L, D\)"):
        extract_episodes(frames, lambda fr: np.zeros(2), progress=False)
    with pytest.raises(DataError, match="not in the dataset"):
        extract_episodes(frames, lambda fr: np.zeros((1, 2)), episodes=[5], progress=False)
    with pytest.raises(DataError, match="no 'act'"):
        extract_episodes(frames, lambda fr: np.zeros((1, 2)), action_key="act", progress=False)


def test_extract_episodes_from_a_local_lerobot_dataset(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset")
    features = {
        "observation.state": {"dtype": "float32", "shape": (3,), "names": None},
        "observation.image": {"dtype": "image", "shape": (4, 4, 3), "names": ["height", "width", "channels"]},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    root = tmp_path / "ds"
    ds = lerobot_dataset.LeRobotDataset.create(repo_id="local/test", root=root, fps=10, features=features, use_videos=False)
    lengths = [6, 4, 5]
    for e, T in enumerate(lengths):
        for t in range(T):
            ds.add_frame({
                "observation.state": np.array([e, t, e * t], np.float32),
                "observation.image": np.full((4, 4, 3), [10 * t, 20 * e, 50], np.uint8),
                "action": np.array([e + 0.5, -t], np.float32),
                "task": "test",
            })
        ds.save_episode()
    ds.finalize()

    dataset = lerobot_dataset.LeRobotDataset("local/test", root=root)
    episodes = extract_episodes(dataset, frame_latents, progress=False)
    assert [e.index for e in episodes] == [0, 1, 2] and [len(e) for e in episodes] == lengths
    for e, ep in enumerate(episodes):
        T = lengths[e]
        want_state = np.array([[e, t, e * t] for t in range(T)], np.float32)
        want_image = np.array([[10 * t, 20 * e, 50] for t in range(T)], np.float32) / 255
        np.testing.assert_allclose(ep.latents[:, 0], want_state)
        np.testing.assert_allclose(ep.latents[:, 1], want_image, atol=1e-6)
        np.testing.assert_array_equal(ep.actions, [[e + 0.5, -t] for t in range(T)])
        assert ep.latents.dtype == np.float32 and ep.actions.dtype == np.float32
    tr = Transitions.from_episodes(episodes, 2)
    assert len(tr) == sum(T - 2 for T in lengths)

    subset = extract_episodes(dataset, frame_latents, episodes=[2, 0], progress=False, action_fn=lambda fr: fr["action"] * 2)
    assert [e.index for e in subset] == [0, 2]
    np.testing.assert_array_equal(subset[1].actions, 2 * episodes[2].actions)

    # the CLI's dataset path: a latents function from a file, --extract-only writes the npz format
    module = tmp_path / "latents_mod.py"
    module.write_text(
        "import numpy as np\n"
        "def latents(frame):\n"
        "    return np.stack([frame['observation.state'].numpy(), frame['observation.image'].mean(dim=(1, 2)).numpy()])\n"
    )
    npz = tmp_path / "extracted.npz"
    code = cli.main(["train-corrector", "--dataset", str(root), "--latents-module", f"{module}:latents",
                     "--episodes", "0-1", "--extract-only", str(npz), "--no-progress"])
    assert code == 0, capsys.readouterr().err
    assert "extracted 2 episodes, 10 frames" in capsys.readouterr().out
    latents, actions, episode_index = load_episodes_npz(npz)
    np.testing.assert_array_equal(latents, np.concatenate([episodes[0].latents, episodes[1].latents]))
    np.testing.assert_array_equal(actions, np.concatenate([episodes[0].actions, episodes[1].actions]))
    np.testing.assert_array_equal(episode_index, [0] * 6 + [1] * 4)
