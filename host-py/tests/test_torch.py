"""torch CPU tensors are accepted wherever a float32 array is, sharing their memory; other devices and
dtypes are refused by name."""

import numpy as np
import pytest

import vla_corrector as vc
from _golden import GOLDEN, read_safetensors

torch = pytest.importorskip("torch")


def test_tensors_give_the_same_results_as_arrays():
    corrector = vc.Corrector.load(GOLDEN / "corrector" / "w_change")
    io = read_safetensors(GOLDEN / "corrector" / "w_change" / "io.safetensors")
    z, a, target = io["z"], io["a"], io["target"]
    as_tensor = {"z": torch.from_numpy(z), "a": torch.from_numpy(a).requires_grad_(), "target": torch.from_numpy(target)}
    np.testing.assert_array_equal(corrector.forward(as_tensor["z"], as_tensor["a"]), corrector.forward(z, a))
    loss_t, grad_t = corrector.loss_and_grad(as_tensor["z"], as_tensor["a"], as_tensor["target"])
    loss, grad = corrector.loss_and_grad(z, a, target)
    assert loss_t == loss
    np.testing.assert_array_equal(grad_t, grad)


def test_a_monitor_takes_tensors():
    monitor = vc.Monitor(1, 2, 3, 1, vc.DetectorConfig.paper(), lambda z, a: np.ones_like(z))
    for t in range(5):
        report = monitor.step(torch.full((2, 3), float(t)), torch.zeros(1))
        assert (report.score is None) == (t < 1)
    assert monitor.steps == 5


def test_wrong_dtype_and_non_contiguous_tensors_are_refused_by_name():
    corrector = vc.Corrector.load(GOLDEN / "corrector" / "w_change")
    z = torch.zeros((2, corrector.token_dim), dtype=torch.float64)
    a = torch.zeros(corrector.action_dim)
    with pytest.raises(TypeError, match=r"^z: .*float64"):
        corrector.forward(z, a)
    strided = torch.zeros((corrector.token_dim, 2)).T
    with pytest.raises(ValueError, match=r"^z: expected a C-contiguous array"):
        corrector.forward(strided, a)
