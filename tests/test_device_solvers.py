"""Gradient solvers whose population lives on a device (Adam, hybrid) follow the NumPy path, and
the objective's device gradients equal its host gradients. Run on Warp's CPU device here (the
kernels are the CUDA ones); on a GPU `device="auto"` picks them."""

import numpy as np
import pytest
import warp as wp

import diffcodesign as dcd
import solvers


@pytest.fixture(scope="module")
def batch():
    return dcd.ProblemBatch(dcd.layout("b"), [[-0.15, 0.10], [0.12, 0.08]], "codesign", horizon=0.3)


def test_device_gradients_equal_the_host_gradients(batch):
    X = np.stack([np.stack([batch.x0(s) for s in range(3)]) for _ in range(2)])
    X[0, 1, 5] = np.nan  # the NaN policy holds on the device too
    host_loss, host_grad = batch.value_and_grad(X)
    dev_loss, dev_grad = batch.value_and_grad(wp.array(X, dtype=wp.float64, device=batch.device))
    assert isinstance(dev_grad, wp.array) and tuple(dev_grad.shape) == X.shape
    np.testing.assert_array_equal(dev_loss, host_loss)
    np.testing.assert_array_equal(dev_grad.numpy(), host_grad)
    assert host_loss[0, 1] == np.inf and not host_grad[0, 1].any()


@pytest.mark.parametrize("name, options", [("adam", {"starts": 3, "max_grad_norm": 0.05}),
                                           ("adam", {"starts": 3, "trust_region": 0.001}),
                                           ("hybrid", {"popsize": 4, "select_every": 2, "trust_region": 0.004,
                                                       "sigma_weights": 0.1})])
def test_device_population_follows_the_numpy_path(batch, name, options):
    host = solvers.SOLVERS[name].from_objective(batch, seed=2, device=None, **options)
    device = solvers.SOLVERS[name].from_objective(batch, seed=2, device="cpu", **options)
    for _ in range(5):
        X, Y = host.ask(), device.ask()
        assert isinstance(Y, wp.array)
        np.testing.assert_allclose(Y.numpy(), X, rtol=1e-12, atol=1e-14)
        host.advance(X, *batch.value_and_grad(X))
        device.advance(Y, *batch.value_and_grad(Y))
        np.testing.assert_allclose(device.result()[1], host.result()[1], rtol=1e-9)
        np.testing.assert_allclose(device.result()[0], host.result()[0], rtol=1e-9, atol=1e-12)


def test_minimize_runs_adam_on_a_device_population(batch):
    r = solvers.minimize(batch, "adam", budget=4, seed=0, starts=2, device="cpu")
    h = solvers.minimize(batch, "adam", budget=4, seed=0, starts=2)
    np.testing.assert_allclose(r.best_loss, h.best_loss, rtol=1e-9)
