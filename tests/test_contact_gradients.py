"""Gradients through contact: the fused gradient path with contact="mujoco" against float64 central
differences of the same closed loop stepped by MuJoCo C, at the full 2 s horizon, on rollouts
that spend most of their steps in contact."""

import numpy as np
import pytest

import diffcodesign as dcd


def _contact_rich(name, n=6, seed=1):
    scene = dcd.layout(name)
    targets = dcd.target_grid(scene, spacing=0.1)[:n]
    rng = np.random.default_rng(seed)
    x = np.array([dcd.Objective(scene, target=tuple(t), condition="codesign").x0(i) for i, t in enumerate(targets)])
    x = x + rng.normal(0, 0.5, x.shape) * (np.arange(x.shape[1]) >= 2)
    return dcd.ProblemBatch(scene, targets, "codesign", contact="mujoco"), x[:, None]


@pytest.mark.parametrize("name", ["b", "e"])
def test_contact_gradients_match_float64_central_differences_at_2s(name):
    batch, X = _contact_rich(name)
    metrics = batch.metrics(X)
    assert np.mean(metrics["contact_steps"]) > 80  # of 200 steps
    report = dcd.gradcheck(batch, X, horizons=(2.0,), directions=4, tolerance=1e-2)
    for cls, entry in report["classes"].items():
        # median ~1e-5 is seen; a direction whose difference step crosses a contact's onset or
        # release differs more (a few percent of them)
        assert entry["median_relative_error"][0] < 2e-4, cls
        assert entry["fraction_within"][0] >= 0.9, cls


def test_the_loss_in_contact_is_the_mujoco_reference_loss():
    from diffcodesign.reference import reference_loss

    batch, X = _contact_rich("e")
    free = dcd.ProblemBatch(batch.scene, batch.targets, "codesign")
    np.testing.assert_allclose(batch.evaluate(X), reference_loss(batch, X), rtol=1e-5)
    assert np.abs(free.evaluate(X) - batch.evaluate(X)).max() > 1e-2  # the contacts change the loss


def test_gradients_stay_finite_through_onsets_and_releases():
    batch, X = _contact_rich("c", n=8, seed=3)
    for scale in (0.5, 1.0, 2.0):
        Xs = X.copy()
        Xs[..., 2:] *= scale
        loss, grad = batch.value_and_grad(Xs)
        assert np.all(np.isfinite(loss)) and np.all(np.isfinite(grad))
    Xs = X.copy()
    Xs[0, 0, 5] = np.nan  # the NaN policy: that row is +inf with a zero gradient, the others untouched
    loss, grad = batch.value_and_grad(Xs)
    assert loss[0, 0] == np.inf and not grad[0, 0].any() and np.all(np.isfinite(loss[1:]))


def test_lanes_and_thread_gradients_agree_in_contact():
    batch, X = _contact_rich("e")
    lanes = dcd.ProblemBatch(batch.scene, batch.targets, "codesign", contact="mujoco", gradient_kernel="lanes")
    _, g_thread = batch.value_and_grad(X)
    _, g_lanes = lanes.value_and_grad(X)
    np.testing.assert_allclose(g_lanes, g_thread, rtol=1e-3, atol=1e-6 * np.abs(g_thread).max())
