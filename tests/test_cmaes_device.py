"""The batched separable CMA-ES on a Warp device (solvers/cmaes_device.py) is the NumPy engine:
fed the same normal draws and losses, its state agrees with SeparableCMA's to 1e-12 after every
generation (run here on Warp's CPU device); and a device CMAES run repeats exactly."""

import numpy as np
import pytest
import warp as wp

import solvers
from solvers.separable_cma import SeparableCMA
from solvers.cmaes_device import DeviceSeparableCMA
from solvers.problems import Sphere


def _elli(X):
    return np.sum(10.0 ** (3 * np.arange(X.shape[-1]) / (X.shape[-1] - 1)) * (X - 0.1) ** 2, axis=-1)


@pytest.mark.parametrize("N, popsize, trust_region", [(40, 16, None), (300, 32, 0.02)])
def test_device_engine_follows_the_numpy_engine_on_the_same_draws(N, popsize, trust_region):
    P, generations, sigma0 = 3, 40, 0.5
    rng = np.random.default_rng(2)
    x0 = rng.normal(size=(P, N))
    x0[:, :2] = 0.15
    scale = rng.uniform(0.5, 2.0, N)
    lower, upper = np.full(N, -np.inf), np.full(N, np.inf)
    lower[:2], upper[:2] = 0.05, 0.3  # bounded coordinates: clipped (and held to the trust region)
    bounded = np.isfinite(lower) & np.isfinite(upper)
    host = SeparableCMA(x0.copy(), sigma0, scale, popsize)
    device = DeviceSeparableCMA(SeparableCMA(x0.copy(), sigma0, scale, popsize), lower, upper, bounded,
                                trust_region, popsize, "cpu")
    for _ in range(generations):
        z = rng.standard_normal((P, popsize, N))
        X = host.sample(z)  # CMAES.ask's repair: trust region about the mean, then the box
        if trust_region is not None:
            X = np.where(bounded, np.clip(X, host.mean[:, None] - trust_region, host.mean[:, None] + trust_region), X)
        X = np.clip(X, lower, upper)
        Y = device.sample(wp.array(z, dtype=wp.float64, device="cpu"))
        np.testing.assert_allclose(Y.numpy(), X, rtol=1e-12, atol=1e-14)
        f = _elli(X) * np.arange(1, P + 1)[:, None]
        f[0, 3] = np.inf  # ranks last in both
        host.update(X, f)
        device.update(Y, f)
        np.testing.assert_allclose(device.mean.numpy(), host.mean, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(device.sigma.numpy(), host.sigma, rtol=1e-12)
        np.testing.assert_allclose(device.scaling.numpy(), host.scaling, rtol=1e-12)
        np.testing.assert_allclose(device.pc.numpy(), host.pc, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(device.ps.numpy(), host.ps, rtol=1e-10, atol=1e-13)
    assert np.all(host.sigma < sigma0)  # it adapted: the comparison covers the step-size update


def test_device_cmaes_repeats_exactly_and_minimises():
    sphere = Sphere(dim=120)
    results = []
    for seed in (0, 0, 1):
        opt = solvers.CMAES(120, sphere.lower, sphere.upper, seed=seed, n_problems=2, x0=np.full((2, 120), 2.0),
                            scale=sphere.scale, popsize=16, device="cpu")
        assert isinstance(opt.ask(), wp.array)
        for _ in range(60):
            X = opt.ask()
            opt.advance(X, sphere.evaluate(X.numpy()))
        results.append(opt.result())
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][1], results[1][1])
    assert not np.array_equal(results[0][1], results[2][1])
    start = sphere.evaluate(np.full(120, 2.0))
    assert np.all(results[0][1] < 0.5 * start)


def test_auto_keeps_the_engine_on_the_host_for_a_cpu_objective():
    sphere = Sphere(dim=120)
    assert solvers.CMAES.from_objective(sphere, popsize=8)._device is None
    assert solvers.CMAES(120, sphere.lower, sphere.upper, implementation="pycma", device="cpu")._device is None
