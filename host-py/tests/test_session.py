"""``Corrector.session``: the guided call's updates against the torch reference's golden files, in place
on numpy arrays and CPU tensors; flat latents; ``.pt`` checkpoints; the GIL released during corrector
calls. Tolerances as ``core/tests/corrector_golden.rs``."""

import threading
import time

import numpy as np
import pytest

import vla_corrector as vc
from _golden import GOLDEN, corrector_index, read_safetensors, rel_err

INDEX = corrector_index()
TOL_FORWARD, TOL_GRAD, TOL_LOSS = INDEX["tol_forward"], INDEX["tol_grad"], 1e-5


def load(case):
    return vc.Corrector.load(GOLDEN / "corrector" / case), read_safetensors(GOLDEN / "corrector" / case / "io.safetensors")


@pytest.mark.parametrize("case", INDEX["cases"])
def test_session_updates_match_the_reference(case):
    corrector, io = load(case)
    s = corrector.session(io["z"], io["target"])
    assert s.tokens == io["z"].shape[0]
    tau, eta = float(io["tau"][0]), float(io["eta"][0])
    v = io["v"].copy()
    loss = s.guide_velocity(v, io["x_tau"], tau, eta)
    assert abs(loss - float(io["loss_hat"][0])) < TOL_LOSS
    assert rel_err(v, io["v_guided"]) < TOL_GRAD
    a_dim = corrector.action_dim
    np.testing.assert_array_equal(v.ravel()[a_dim:], io["v"].ravel()[a_dim:])  # only row 0, :A moves
    x0 = io["x0"].copy()
    loss = s.guide_x0(x0, eta)
    assert abs(loss - float(io["x0_loss"][0])) < TOL_LOSS
    assert rel_err(x0, io["x0_guided"]) < TOL_GRAD
    # predict / loss_and_grad through the session equal the stateless calls.
    np.testing.assert_array_equal(s.predict(io["a"]), corrector.forward(io["z"], io["a"]))
    loss_s, grad_s = s.loss_and_grad(io["a"])
    loss_c, grad_c = corrector.loss_and_grad(io["z"], io["a"], io["target"])
    assert loss_s == loss_c
    np.testing.assert_array_equal(grad_s, grad_c)


def test_session_updates_torch_tensors_in_place():
    torch = pytest.importorskip("torch")
    corrector, io = load("a7")
    s = corrector.session(torch.from_numpy(io["z"]), torch.from_numpy(io["target"]))
    v = torch.from_numpy(io["v"].copy())
    s.guide_velocity(v, torch.from_numpy(io["x_tau"]), float(io["tau"][0]), float(io["eta"][0]))
    assert rel_err(v.numpy(), io["v_guided"]) < TOL_GRAD
    # A row of a batched tensor is a view: the update lands in the batch.
    batch = torch.from_numpy(np.stack([io["x0"], io["x0"]]))
    s.guide_x0(batch[1], float(io["eta"][0]))
    assert rel_err(batch[1].numpy(), io["x0_guided"]) < TOL_GRAD
    np.testing.assert_array_equal(batch[0].numpy(), io["x0"])


def test_session_bad_inputs_leave_the_chunk_unchanged():
    corrector, io = load("w_change")
    s = corrector.session(io["z"], io["target"])
    v = io["v"].copy()
    with pytest.raises(ValueError, match=r"x_tau: expected shape \(C, Ad\) = \(\d+, \d+\), got shape"):
        s.guide_velocity(v, np.ascontiguousarray(io["x_tau"][:-1]), 0.5)
    with pytest.raises(ValueError, match=r"chunk: expected shape \(C, Ad\) with Ad >= A = 4, got \(3, 2\)"):
        s.guide_x0(np.zeros((3, 2), np.float32))
    bad = v.copy()
    bad[0, 1] = np.nan
    with pytest.raises(ValueError, match=r"v\[0, 1\] is not finite"):
        s.guide_velocity(bad, io["x_tau"], 0.5)
    with pytest.raises(ValueError, match="tau and eta must be finite"):
        s.guide_velocity(v, io["x_tau"], float("nan"))
    frozen = v.copy()
    frozen.setflags(write=False)
    with pytest.raises(ValueError, match="v: expected a writable array"):
        s.guide_velocity(frozen, io["x_tau"], 0.5)
    with pytest.raises(TypeError, match="x0: expected a numpy float32 array"):
        s.guide_x0(v.astype(np.float64))
    np.testing.assert_array_equal(v, io["v"])
    with pytest.raises(ValueError, match=r"target: expected shape \(L, D\) = \(5, 12\), got shape \(4, 12\)"):
        corrector.session(io["z"], np.ascontiguousarray(io["target"][:4]))
    bad_t = io["target"].copy()
    bad_t[1, 2] = np.inf
    with pytest.raises(ValueError, match=r"target\[1, 2\] = inf is not finite|target\[1, 2\] is not finite"):
        corrector.session(io["z"], bad_t)


def test_flat_latents_are_the_same_numbers():
    corrector, io = load("w_change")
    z, a, target = io["z"], io["a"], io["target"]
    flat = corrector.forward(z.ravel(), a)
    assert flat.shape == (z.size,)
    np.testing.assert_array_equal(flat, corrector.forward(z, a).ravel())
    assert corrector.loss_and_grad(z.ravel(), a, target.ravel())[0] == corrector.loss_and_grad(z, a, target)[0]
    with pytest.raises(ValueError, match=r"z: expected shape \(L\*D,\) = \(72,\), got shape \(70,\)"):
        corrector.forward(np.zeros(70, np.float32), a)
    with pytest.raises(ValueError, match=r"target: expected shape \(L\*D,\) = \(60,\)"):
        corrector.loss_and_grad(z.ravel(), a, target)
    L, D = z.shape
    m2 = vc.Monitor(2, L, D, corrector.action_dim, vc.DetectorConfig.paper(), corrector)
    m1 = vc.Monitor(2, L, D, corrector.action_dim, vc.DetectorConfig.paper(), corrector)
    for t in range(6):
        zt = np.ascontiguousarray(z * (1 + 0.1 * t))
        assert repr(m2.step(zt, a)) == repr(m1.step(zt.ravel(), a))
    with pytest.raises(ValueError, match=r"z: expected shape \(L\*D,\) = \(60,\), got shape \(59,\)"):
        m1.step(np.zeros(59, np.float32), a)


def test_a_pt_checkpoint_loads_through_the_converter():
    pytest.importorskip("torch")
    ckpt = GOLDEN / "corrector" / "ckpt"
    from_pt = vc.Corrector.load(ckpt / "best_model.pt")
    from_dir = vc.Corrector.load(ckpt)
    assert repr(from_pt) == repr(from_dir)
    io = read_safetensors(ckpt / "io.safetensors")
    np.testing.assert_array_equal(from_pt.forward(io["z"], io["a"]), from_dir.forward(io["z"], io["a"]))
    assert vc.Corrector.load(ckpt / "best_model.pt", k_step=3).k_step == 3
    with pytest.raises(ValueError, match="apply to a .pt checkpoint only"):
        vc.Corrector.load(ckpt, k_step=3)


def test_a_broken_pt_is_a_clear_error(tmp_path):
    torch = pytest.importorskip("torch")
    p = tmp_path / "best_model.pt"
    torch.save({"state_dict": {"action_proj.weight": torch.zeros(2, 2)}, "model_cfg": {"token_dim": 3}}, p)
    with pytest.raises(ValueError, match="k_step"):
        vc.Corrector.load(p)


def _big_corrector(tmp_path):
    """A corrector slow enough (tens of ms a call) to see whether other threads run meanwhile."""
    d, a, ea, widths = 256, 4, 64, [512, 512, 512]
    rng = np.random.default_rng(0)
    from vla_corrector.convert import config_json_text, expected_shapes, safetensors_bytes

    torch = pytest.importorskip("torch")
    tensors = {k: torch.from_numpy((rng.standard_normal(s) * 0.05).astype(np.float32)) for k, s in expected_shapes(d, a, ea, widths).items()}
    (tmp_path / "model.safetensors").write_bytes(safetensors_bytes(tensors))
    cfg = {"token_dim": d, "action_dim": a, "action_embed_dim": ea, "widths": widths, "k_step": 1, "layer_norm_eps": 1e-5}
    (tmp_path / "config.json").write_text(config_json_text(cfg))
    return vc.Corrector.load(tmp_path), d, a


def test_the_gil_is_released_during_corrector_calls(tmp_path):
    corrector, d, a = _big_corrector(tmp_path)
    z = np.ones((768, d), np.float32)  # about 0.1 s a call in a release build, longer in a debug one
    act = np.zeros(a, np.float32)
    ticks = []
    stop = threading.Event()

    def ticker():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    thread = threading.Thread(target=ticker)
    thread.start()
    try:
        time.sleep(0.01)
        spans = []
        for call in (lambda: corrector.forward(z, act), lambda: corrector.loss_and_grad(z, act, z),
                     lambda: corrector.session(z, z).guide_x0(np.zeros((2, a), np.float32))):
            began = time.perf_counter()
            call()
            spans.append((began, time.perf_counter()))
    finally:
        stop.set()
        thread.join()
    for began, ended in spans:
        inside = sum(began < t < ended for t in ticks)
        # With the GIL held the ticker could not run at all inside the call.
        assert ended - began > 0.02, "the corrector call is too fast to tell"
        assert inside >= 3, f"{inside} ticks of another thread during a {1e3 * (ended - began):.0f} ms call"


def test_guide_applies_the_schedule_and_times_the_updates():
    corrector, io = load("a7")
    guidance = {"latent": io["z"], "target": io["target"]}
    guide = vc.Guide.start(corrector, guidance, vc.OggSchedule(eta=float(io["eta"][0]), apply_every=2))
    v = io["v"].copy()
    assert guide.velocity(v, io["x_tau"], float(io["tau"][0]), step=1) is None
    np.testing.assert_array_equal(v, io["v"])
    loss = guide.velocity(v, io["x_tau"], float(io["tau"][0]), step=2)
    assert loss is not None and abs(loss - float(io["loss_hat"][0])) < TOL_LOSS
    assert rel_err(v, io["v_guided"]) < TOL_GRAD
    assert guide.updates == 1 and guide.losses == [loss] and guide.seconds > 0
    for bad in ({"eta": float("nan")}, {"eta": float("inf")}, {"apply_every": 0}, {"apply_every": 1.5}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            vc.OggSchedule(**bad)


def test_vlac_convert_writes_the_folder_the_core_loads(tmp_path, capsys):
    pytest.importorskip("torch")
    from vla_corrector.cli import main

    ckpt = GOLDEN / "corrector" / "ckpt"
    assert main(["convert", str(ckpt / "best_model.pt"), str(tmp_path / "out")]) == 0
    # Byte for byte what the golden conversion holds.
    for name in ("model.safetensors", "config.json"):
        assert (tmp_path / "out" / name).read_bytes() == (ckpt / name).read_bytes(), name
    assert repr(vc.Corrector.load(tmp_path / "out")) == repr(vc.Corrector.load(ckpt))
    assert main(["convert", str(tmp_path / "missing.pt"), str(tmp_path / "o2")]) == 2
    assert "vlac convert: error:" in capsys.readouterr().err
