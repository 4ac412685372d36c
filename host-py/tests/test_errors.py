"""Every bad input names itself and changes nothing (issue 23, section 3)."""

from __future__ import annotations

import subprocess
import sys
import zipfile

import numpy as np
import pytest

import vla_corrector as vc
from vla_corrector.policy import CallablePolicy

CAM = "observation.images.cam"


def _monitor() -> vc.Monitor:
    """The issue's monitor: k = 1, L = 2, D = 3, A = 1, over a constant predictor."""
    return vc.Monitor(1, 2, 3, 1, vc.DetectorConfig.paper(), lambda z, a: np.ones((2, 3), np.float32))


# --------------------------------------------------------------------------- the executor


def test_a_failed_first_latent_fixes_no_shape():
    ex = vc.AdaptiveHorizonExecutor(lambda obs: np.zeros((4, 1), np.float32), latents=lambda obs: obs, horizon=2,
                                    monitor=_monitor(), ogg=None)
    with pytest.raises(ValueError, match=r"^z: expected shape"):
        ex.select_action(np.zeros((2, 4), np.float32))
    # The right latent now works (it used to be "returned shape (2, 3), but shape (2, 4) before").
    ex.select_action(np.zeros((2, 3), np.float32))
    assert ex.steps == 1
    # A shape that succeeded is the rule from then on, until reset() forgets it.
    with pytest.raises(ValueError, match=r"latents_fn\(obs\): returned shape \(4, 3\), but shape \(2, 3\) before"):
        ex.select_action(np.zeros((4, 3), np.float32))
    ex.reset()
    ex.select_action(np.zeros((2, 3), np.float32))


def test_a_too_short_first_chunk_fixes_no_shape():
    chunks = iter([np.zeros((1, 1), np.float32), np.zeros((4, 1), np.float32)])
    ex = vc.AdaptiveHorizonExecutor(lambda obs: next(chunks), latents=lambda obs: obs, horizon=2,
                                    monitor=_monitor(), ogg=None)
    with pytest.raises(ValueError, match="fewer than the horizon H = 2"):
        ex.select_action(np.zeros((2, 3), np.float32))
    ex.select_action(np.zeros((2, 3), np.float32))
    assert ex.calls == 1 and ex.steps == 1


def test_reset_forgets_the_shapes_of_a_callable_policy():
    policy = CallablePolicy(lambda obs: np.zeros((obs, 2)))
    policy.predict_chunk(4, None)
    policy.accept_shapes()
    with pytest.raises(ValueError, match=r"but shape \(4, 2\) before"):
        policy.predict_chunk(5, None)
    policy.reset()
    assert policy.predict_chunk(5, None).shape == (5, 2)


class _Chunked:
    """A ChunkPolicy that says its chunk size, as the LeRobot adapters do."""

    supports_guidance = False
    chunk_size = 50

    def predict_chunk(self, obs, guide):
        return np.zeros((50, 2), np.float32)

    def latents(self, obs):
        return np.zeros((2, 3), np.float32)

    def to_env(self, action):
        return action

    def reset(self):
        pass


def test_a_horizon_longer_than_the_chunk_fails_at_construction():
    with pytest.raises(ValueError, match=r"^horizon: H = 60 is more than the 50 actions per call .* 1\.\.50"):
        vc.AdaptiveHorizonExecutor(_Chunked(), horizon=60)
    assert vc.AdaptiveHorizonExecutor(_Chunked(), horizon=50).horizon == 50


# --------------------------------------------------------------------------- the native classes


@pytest.mark.parametrize(("make", "kind", "start"), [
    (lambda: vc.Monitor(-1, 2, 3, 1, vc.DetectorConfig.paper(), lambda z, a: z), ValueError, "k must not be negative (got -1)"),
    (lambda: vc.Monitor(1, 2.5, 3, 1, vc.DetectorConfig.paper(), lambda z, a: z), TypeError, "tokens: expected an integer"),
    (lambda: vc.Monitor(1, 2, 3, True, vc.DetectorConfig.paper(), lambda z, a: z), TypeError, "action: expected an integer"),
    (lambda: vc.Detector(vc.DetectorConfig.paper()).step("x"), TypeError, "score: expected a number or None, got str 'x'"),
    (lambda: vc.DetectorConfig(window=1.5), TypeError, "window: expected an integer, got float 1.5"),
    (lambda: vc.DetectorConfig(lambda_on="3"), TypeError, "lambda_on: expected a number, got str '3'"),
    (lambda: vc.DetectorConfig(window_includes_current=1), TypeError, "window_includes_current: expected True or False"),
    (lambda: vc.DetectorConfig(jump_trigger="off"), TypeError, "jump_trigger: expected a number or None"),
    (lambda: vc.DetectorConfig(patience=-2), ValueError, "patience must not be negative (got -2)"),
])
def test_scalar_arguments_are_named_in_the_message(make, kind, start):
    with pytest.raises(kind) as info:
        make()
    assert str(info.value).startswith(start), str(info.value)


def test_scalar_arguments_still_take_numpy_and_ints():
    assert vc.DetectorConfig(window=np.int64(7), lambda_on=3).window == 7
    assert vc.Detector(vc.DetectorConfig.paper()).step(np.float32(0.5)).score == 0.5
    assert vc.Monitor(np.int32(1), 2, 3, 1, vc.DetectorConfig.paper(), lambda z, a: z).k == 1


@pytest.mark.parametrize("name", ["current", "lagged", "predicted"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_deviation_score_names_a_non_finite_input(name, bad):
    arrays = {n: np.arange(6, dtype=np.float32).reshape(2, 3) * (i + 1) for i, n in enumerate(["current", "lagged", "predicted"])}
    arrays[name][1, 2] = bad
    with pytest.raises(ValueError, match=rf"^{name}\[1, 2\] = {'nan' if np.isnan(bad) else 'inf'} is not finite"):
        vc.deviation_score(**arrays)


def test_deviation_score_of_a_zero_norm_is_undefined():
    z = np.ones((2, 3), np.float32)
    assert vc.deviation_score(z, z, z) is None  # no motion
    assert vc.deviation_score(2 * z, z, np.zeros_like(z)) is None  # no prediction


def test_a_missing_can_device_is_a_readable_os_error():
    with pytest.raises(OSError) as info:
        vc.PiperLoop("socketcan", channel="vlac-nonexistent0")
    text = str(info.value)
    assert text.startswith("cannot open socketcan vlac-nonexistent0: "), text
    assert "(os error " in text and "Some(" not in text, text


# --------------------------------------------------------------------------- vlac convert


def _vlac(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "vla_corrector.cli", *args], capture_output=True, text=True,
                          timeout=300)


def test_convert_a_missing_file_says_it_is_missing(tmp_path):
    proc = _vlac("convert", str(tmp_path / "nope.pt"), str(tmp_path / "out"))
    assert proc.returncode == 2
    assert f"{tmp_path / 'nope.pt'}: no such file" in proc.stderr
    assert "--unsafe-full-load" not in proc.stderr


@pytest.mark.parametrize(("content", "kind"), [
    (b"hello garbage", "text starting 'hello garbage'"),
    (b"", "an empty file"),
    (bytes(range(1, 40)), "binary data starting 01 02 03 04 05 06 07 08"),
])
@pytest.mark.parametrize("suffix", [".pt", ".npz"])
def test_convert_a_garbage_file_says_what_it_is(tmp_path, content, kind, suffix):
    path = tmp_path / f"garbage{suffix}"
    path.write_bytes(content)
    proc = _vlac("convert", str(path), str(tmp_path / "out"))
    assert proc.returncode == 2
    assert f"{path} is {kind}, not a torch checkpoint: expected the file of torch.save" in proc.stderr, proc.stderr
    assert "Please file an issue" not in proc.stderr and "--unsafe-full-load" not in proc.stderr
    assert not (tmp_path / "out").exists()


def test_convert_an_npz_says_it_is_no_torch_zip(tmp_path):
    path = tmp_path / "episodes.npz"
    np.savez(path, latents=np.zeros((2, 1, 3), np.float32))
    proc = _vlac("convert", str(path), str(tmp_path / "out"))
    assert proc.returncode == 2
    assert f"{path} is a zip archive of latents.npy, not a torch checkpoint" in proc.stderr, proc.stderr


def test_train_corrector_on_a_garbage_npz_says_what_it_is(tmp_path):
    path = tmp_path / "episodes.npz"
    path.write_bytes(b"hello garbage")
    proc = _vlac("train-corrector", "--transitions", str(path), "--k", "2", "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    assert f"--transitions: {path} is text starting 'hello garbage', not an .npz archive" in proc.stderr, proc.stderr
    assert "pickle" not in proc.stderr


def test_describe_file_knows_the_formats(tmp_path):
    from vla_corrector.convert import describe_file

    zipped = tmp_path / "a.zip"
    with zipfile.ZipFile(zipped, "w") as z:
        z.writestr("x", "y")
    npy = tmp_path / "a.npy"
    np.save(npy, np.zeros(2))
    pickled = tmp_path / "a.pkl"
    pickled.write_bytes(b"\x80\x04K\x01.")
    assert [describe_file(p) for p in (zipped, npy, pickled)] == ["a zip archive", "a numpy .npy array", "a pickle"]
    with pytest.raises(OSError):
        describe_file(tmp_path / "missing")


# --------------------------------------------------------------------------- LeRobot


@pytest.fixture(scope="module")
def smolvla(tmp_path_factory):
    pytest.importorskip("torch", reason="the LeRobot adapters need torch")
    pytest.importorskip("lerobot", reason="the LeRobot adapters need lerobot 0.6.1 (requirements-lerobot.txt)")
    from vla_corrector.lerobot import adapt, tiny_smolvla

    tiny = tiny_smolvla(image_shape=(3, 32, 32), chunk_size=12, num_steps=2, workdir=tmp_path_factory.mktemp("p"))
    return adapt(tiny.policy, tiny.preprocessor, tiny.postprocessor)


def _obs():
    import torch

    return {CAM: torch.full((3, 32, 32), 0.5), "observation.state": torch.zeros(4), "task": "pick the cube"}


@pytest.mark.parametrize(("key", "index"), [(CAM, (1, 2, 3)), ("observation.state", (2,))])
def test_a_nan_observation_names_its_key_before_the_policy_runs(smolvla, key, index):
    obs = _obs()
    obs[key][index] = float("nan")
    ex = vc.AdaptiveHorizonExecutor(smolvla, horizon=4)
    with pytest.raises(ValueError, match=rf"^obs\['{key}'\]: nan at index \[{', '.join(map(str, index))}\]"):
        ex.select_action(obs)
    assert ex.calls == 0 and ex.steps == 0
    with pytest.raises(ValueError, match=rf"^obs\['{key}'\]: nan"):
        smolvla.latents(obs)


def test_a_wrong_size_state_names_the_key_and_the_expected_shape(smolvla):
    import torch

    obs = _obs()
    obs["observation.state"] = torch.zeros(7)
    with pytest.raises(ValueError, match=r"^obs\['observation.state'\]: expected shape \(4,\) .* got shape \(7,\)"):
        vc.AdaptiveHorizonExecutor(smolvla, horizon=4).select_action(obs)


def test_a_horizon_longer_than_an_adapters_chunk_fails_at_construction(smolvla):
    assert smolvla.chunk_size == 12
    with pytest.raises(ValueError, match="horizon: H = 13 is more than the 12 actions per call"):
        vc.AdaptiveHorizonExecutor(smolvla, horizon=13)


_QUIET_SCRIPT = """
import vla_corrector.lerobot
from vla_corrector.lerobot import tiny_smolvla
from vla_corrector.lerobot.train_policy import load_policy
from lerobot.utils.import_utils import get_safe_default_video_backend
print("backend", get_safe_default_video_backend())
tiny_smolvla(image_shape=(3, 32, 32), chunk_size=4, num_steps=1)
print("done")
"""


def test_lerobot_imports_and_policies_print_no_traceback_nor_layer_notice():
    pytest.importorskip("lerobot", reason="needs lerobot 0.6.1 (requirements-lerobot.txt)")
    proc = subprocess.run([sys.executable, "-c", _QUIET_SCRIPT], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "torchcodec" not in proc.stderr, proc.stderr
    assert "Reducing the number of VLM layers" not in proc.stdout, proc.stdout
    assert proc.stdout.splitlines()[-1] == "done"


def test_only_the_torchcodec_warning_is_dropped(caplog):
    import logging

    logger = logging.getLogger("lerobot.utils.import_utils")
    with caplog.at_level(logging.WARNING, logger="lerobot.utils.import_utils"):
        logger.warning("boom\n'torchcodec' is installed but cannot be loaded (see the error above).")
        logger.warning("something else")
    assert [r.getMessage() for r in caplog.records] == ["something else"]

