"""The corrector's forward pass and OGG loss gradient against the torch reference's golden files
(tolerances of ``core/tests/corrector_golden.rs``), and its input errors."""

import numpy as np
import pytest

import vla_corrector as vc
from _golden import GOLDEN, corrector_index, read_safetensors, rel_err

INDEX = corrector_index()
CASES = INDEX["cases"] + [INDEX["ckpt"]]
TOL_FORWARD, TOL_GRAD, TOL_LOSS = INDEX["tol_forward"], INDEX["tol_grad"], 1e-5


def load(case):
    return vc.Corrector.load(GOLDEN / "corrector" / case), read_safetensors(GOLDEN / "corrector" / case / "io.safetensors")


@pytest.mark.parametrize("case", CASES)
def test_forward_and_loss_and_grad_match_the_reference(case):
    corrector, io = load(case)
    z, a, target = io["z"], io["a"], io["target"]
    assert (corrector.token_dim, corrector.action_dim) == (z.shape[1], a.shape[0])
    out = corrector.forward(z, a)
    assert out.dtype == np.float32 and out.shape == z.shape
    assert rel_err(out, io["forward_out"]) < TOL_FORWARD
    loss, grad = corrector.loss_and_grad(z, a, target)
    assert abs(loss - float(io["loss"][0])) < TOL_LOSS
    assert grad.dtype == np.float32 and grad.shape == a.shape
    assert rel_err(grad, io["grad_a"]) < TOL_GRAD


def _cpu_flags() -> set[str]:
    try:
        text = open("/proc/cpuinfo").read()
    except OSError:
        return set()
    return next((set(line.split(":", 1)[1].split()) for line in text.splitlines() if line.startswith("flags")), set())


@pytest.mark.parametrize("kernel", ["portable", "avx2", "avx512"])
@pytest.mark.parametrize("case", INDEX["cases"])
def test_every_forced_kernel_matches_the_reference(case, kernel):
    flags = _cpu_flags()
    has = {"portable": True, "avx2": {"avx2", "fma"} <= flags, "avx512": {"avx512f", "fma"} <= flags}[kernel]
    folder = GOLDEN / "corrector" / case
    if not has:
        with pytest.raises(ValueError, match="not available on this CPU"):
            vc.Corrector.load(folder, kernel=kernel)
        return
    corrector = vc.Corrector.load(folder, kernel=kernel)
    assert corrector.kernel == kernel
    io = read_safetensors(folder / "io.safetensors")
    assert rel_err(corrector.forward(io["z"], io["a"]), io["forward_out"]) < TOL_FORWARD
    _, grad = corrector.loss_and_grad(io["z"], io["a"], io["target"])
    assert rel_err(grad, io["grad_a"]) < TOL_GRAD


def test_kernel_names_are_checked():
    folder = GOLDEN / "corrector" / INDEX["cases"][0]
    assert vc.Corrector.load(folder).kernel in ("portable", "avx2", "avx512", "neon")
    with pytest.raises(ValueError, match="expected one of auto, avx512, avx2, neon, portable"):
        vc.Corrector.load(folder, kernel="amx")


@pytest.mark.parametrize("case", INDEX["cases"])
def test_loss_and_grad_at_the_guided_actions(case):
    corrector, io = load(case)
    a_dim = corrector.action_dim
    tau = float(io["tau"][0])
    a_hat = np.ascontiguousarray((io["x_tau"] - tau * io["v"])[0, :a_dim])
    assert rel_err(a_hat, io["a_hat"]) < TOL_FORWARD
    loss, grad = corrector.loss_and_grad(io["z"], io["a_hat"], io["target"])
    assert abs(loss - float(io["loss_hat"][0])) < TOL_LOSS
    assert rel_err(grad, io["grad_a_hat"]) < TOL_GRAD
    x0_a = np.ascontiguousarray(io["x0"][0, :a_dim])
    loss, grad = corrector.loss_and_grad(io["z"], x0_a, io["target"])
    assert abs(loss - float(io["x0_loss"][0])) < TOL_LOSS
    assert rel_err(grad, io["x0_grad_a"]) < TOL_GRAD


def test_properties_and_repr():
    corrector, _ = load("w_change")
    assert corrector.widths == [16, 16, 24, 8]
    assert (corrector.token_dim, corrector.action_dim, corrector.action_embed_dim, corrector.k_step) == (12, 4, 8, 10)
    assert repr(corrector).startswith("Corrector(token_dim=12")


def test_bad_inputs_raise_naming_the_argument():
    corrector, io = load("w_change")
    z, a, target = io["z"], io["a"], io["target"]
    want = corrector.forward(z, a)
    with pytest.raises(TypeError, match=r"z: expected a numpy float32 array of shape \(L, D\) = \(L, 12\), got dtype float64"):
        corrector.forward(z.astype(np.float64), a)
    with pytest.raises(TypeError, match="a: .*got list"):
        corrector.forward(z, list(a))
    with pytest.raises(ValueError, match=r"z: expected shape \(L, D\) = \(L, 12\), got shape \(5, 11\)"):
        corrector.forward(np.ascontiguousarray(z[:, :11]), a)
    with pytest.raises(ValueError, match=r"a: expected shape \(A,\) = \(4,\), got shape \(5,\)"):
        corrector.forward(z, np.zeros(5, np.float32))
    with pytest.raises(ValueError, match="z: expected a C-contiguous"):
        corrector.forward(np.asfortranarray(z), a)
    bad = z.copy()
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match=r"z\[2, 3\] is not finite"):
        corrector.forward(bad, a)
    bad_a = a.copy()
    bad_a[1] = np.inf
    with pytest.raises(ValueError, match=r"a\[1\] is not finite"):
        corrector.loss_and_grad(z, bad_a, target)
    bad_t = target.copy()
    bad_t[0, 0] = np.nan
    with pytest.raises(ValueError, match=r"target\[0, 0\] is not finite"):
        corrector.loss_and_grad(z, a, bad_t)
    with pytest.raises(ValueError, match=r"target: expected shape \(L, D\) = \(5, 12\), got shape \(4, 12\)"):
        corrector.loss_and_grad(z, a, np.ascontiguousarray(target[:4]))
    # Nothing is stateful, and nothing was changed: the same answer as before.
    np.testing.assert_array_equal(corrector.forward(z, a), want)


def test_load_errors(tmp_path):
    with pytest.raises(OSError, match="config.json"):
        vc.Corrector.load(GOLDEN / "corrector" / "no-such-case")
    source = GOLDEN / "corrector" / "tiny"
    (tmp_path / "config.json").write_bytes((source / "config.json").read_bytes())
    (tmp_path / "model.safetensors").write_bytes((source / "model.safetensors").read_bytes()[:-8])
    with pytest.raises(ValueError, match="safetensors"):
        vc.Corrector.load(tmp_path)
