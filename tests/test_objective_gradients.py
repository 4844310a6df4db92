"""End-to-end gradients of Objective.value_and_grad against central differences of evaluate, in
the penalty-only arm (contact="none"): float32 differences with steps of 1e-3 would cross the
active-set changes of real contacts, whose gradients tests/test_contact_gradients.py checks
against the float64 MuJoCo reference."""

import numpy as np
import pytest

import diffcodesign as dcd
from gradcheck import relative_error, richardson_directional

# posts in the arm's way (circles: a smooth signed distance) and a bar (a box: its distance has
# kinks on the box's diagonals and corners, so central differences across them are less exact)
CONTACT_SCENE = dcd.Scene((dcd.Circle((0.16, 0.06), 0.03), dcd.Circle((0.05, 0.16), 0.035)))
BOX_SCENE = dcd.Scene((dcd.Circle((0.16, 0.06), 0.03), dcd.Box((0.05, 0.16), (0.03, 0.02), 0.4)))


def _population(obj, n=6, gain=3.0):
    X = np.stack([obj.x0(s) for s in range(n)])
    X[:, obj.n_morph:] *= gain
    if obj.n_morph:
        X[:, :2] += np.linspace(-0.02, 0.02, n)[:, None]
    return X


@pytest.mark.parametrize("condition", ["codesign", "control"])
@pytest.mark.parametrize("in_the_way", [True, False])
def test_directional_derivatives_match_finite_differences(condition, in_the_way):
    scene = CONTACT_SCENE if in_the_way else dcd.layout("a")
    target = (0.0, 0.22) if in_the_way else (0.15, 0.12)
    obj = dcd.Objective(scene, target=target, condition=condition, horizon=0.5, contact="none")
    X = _population(obj)
    m = obj.metrics(X)
    if in_the_way:
        assert (m["contact_steps"] > 0).sum() >= 1 and m["collision"].max() > 0
    else:
        assert np.all(m["collision"] == 0)
    loss, grad = obj.value_and_grad(X)
    np.testing.assert_allclose(loss, obj.evaluate(X), rtol=1e-5)
    rng = np.random.default_rng(7)
    for _ in range(3):
        D = rng.standard_normal(X.shape) * obj.scale
        numeric = richardson_directional(obj.evaluate, X, D, h=3e-3 if in_the_way else 1e-2)
        analytic = (grad * D).sum(1)
        err = relative_error(analytic, numeric, floor=1e-4)
        assert err.max() <= 1e-2, (err, analytic, numeric)


def test_box_contact_gradients_within_kink_tolerance():
    obj = dcd.Objective(BOX_SCENE, target=(0.0, 0.22), condition="codesign", horizon=0.5, contact="none")
    X = _population(obj)
    assert obj.metrics(X)["contact_steps"].max() > 0
    loss, grad = obj.value_and_grad(X)
    D = np.random.default_rng(11).standard_normal(X.shape) * obj.scale
    err = relative_error((grad * D).sum(1), richardson_directional(obj.evaluate, X, D, h=1e-2), floor=1e-4)
    assert err.max() <= 3e-2, err


def test_gradient_wrt_link_lengths_alone():
    obj = dcd.Objective(CONTACT_SCENE, target=(0.0, 0.22), condition="codesign", horizon=0.5, contact="none")
    X = _population(obj, n=4)
    _, grad = obj.value_and_grad(X)
    for j in range(obj.n_morph):
        D = np.zeros_like(X)
        D[:, j] = 1.0
        numeric = richardson_directional(obj.evaluate, X, D, h=4e-4)
        err = relative_error(grad[:, j], numeric, floor=1e-2)  # |dL/dl| ~ 0.1-1; float32 noise ~1e-5
        assert err.max() <= 1e-2, (j, grad[:, j], numeric)


def test_multi_target_and_regularisers_gradients():
    obj = dcd.Objective(dcd.layout("a"), targets=[(0.15, 0.12), (-0.1, 0.2)], condition="codesign", horizon=0.4,
                        reg_length=0.1, reg_inertia=0.05)
    X = _population(obj, n=3)
    X[:, :2] = [[0.2, 0.15], [0.18, 0.2], [0.14, 0.1]]
    loss, grad = obj.value_and_grad(X)
    np.testing.assert_allclose(loss, obj.evaluate(X), rtol=1e-5)
    rng = np.random.default_rng(3)
    D = rng.standard_normal(X.shape) * obj.scale
    err = relative_error((grad * D).sum(1), richardson_directional(obj.evaluate, X, D, h=1e-2), floor=1e-4)
    assert err.max() <= 1e-2


def test_rk4_path_gradients():
    obj = dcd.Objective(dcd.layout("a"), target=(0.15, 0.12), condition="codesign", horizon=0.3, integrator="rk4")
    X = _population(obj, n=3)
    loss, grad = obj.value_and_grad(X)
    np.testing.assert_allclose(loss, obj.evaluate(X), rtol=1e-5)
    D = np.random.default_rng(5).standard_normal(X.shape) * obj.scale
    err = relative_error((grad * D).sum(1), richardson_directional(obj.evaluate, X, D, h=1e-2), floor=1e-4)
    assert err.max() <= 1e-2


@pytest.mark.parametrize("segment", [7, 64])
def test_checkpointed_gradients_equal_full_tape(segment):
    full = dcd.Objective(BOX_SCENE, target=(0.0, 0.22), condition="codesign", horizon=1.0)
    ckpt = dcd.Objective(BOX_SCENE, target=(0.0, 0.22), condition="codesign", horizon=1.0, checkpoint_every=segment)
    X = _population(full, n=4)
    loss_full, grad_full = full.value_and_grad(X)
    loss_ckpt, grad_ckpt = ckpt.value_and_grad(X)
    np.testing.assert_allclose(loss_ckpt, loss_full, rtol=1e-6)
    np.testing.assert_allclose(grad_ckpt, grad_full, rtol=1e-5, atol=1e-7 * np.abs(grad_full).max())
    assert ckpt.batch.rollout.stats.gradient_bytes < full.batch.rollout.stats.gradient_bytes
