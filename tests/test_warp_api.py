"""The Warp side of the differentiable rollouts: the kernels on the caller's own tape, with a
loss kernel of the caller's, checked by float64 central differences (open loop) and against the
objective's gradient (closed loop)."""

import numpy as np
import pytest
import warp as wp

import diffcodesign as dcd
from diffcodesign.differentiable import launch_open_loop, morphology_rows_array, record_closed_loop


@wp.kernel
def _final_distance64(ee: wp.array2d(dtype=wp.vec2d), target: wp.vec2d, last: int, loss: wp.array(dtype=wp.float64)):
    w = wp.tid()
    e = ee[last, w] - target
    wp.atomic_add(loss, 0, wp.dot(e, e))


@wp.kernel
def _task32(ee: wp.array2d(dtype=wp.vec2), target: wp.vec2, inv_t: float, loss: wp.array(dtype=float)):
    t, w = wp.tid()
    if t > 0:
        e = ee[t, w] - target
        wp.atomic_add(loss, 0, wp.dot(e, e) * inv_t)


def _open_loop_loss(rows_np, tau_np, integrator, grads=False):
    n, horizon = tau_np.shape[1], tau_np.shape[0]
    rows = wp.array(rows_np, dtype=wp.float64, requires_grad=grads)
    tau = wp.array(tau_np, dtype=wp.vec2d, requires_grad=grads)
    q, qd, elbow, ee = (wp.zeros((horizon + 1, n), dtype=wp.vec2d, requires_grad=grads) for _ in range(4))
    q.assign(np.tile(np.array(dcd.DEFAULT_Q0), (horizon + 1, n, 1)))
    loss = wp.zeros(1, dtype=wp.float64, requires_grad=grads)
    tape = wp.Tape()
    with tape:
        launch_open_loop(rows, tau, q, qd, elbow, ee, dt=0.01, integrator=integrator)
        wp.launch(_final_distance64, dim=n, inputs=[ee, wp.vec2d(0.1, 0.15), horizon], outputs=[loss])
    if grads:
        tape.backward(loss)
        return loss.numpy()[0], rows.grad.numpy(), tau.grad.numpy()
    return loss.numpy()[0]


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_open_loop_on_the_callers_tape_matches_float64_central_differences(integrator):
    rng = np.random.default_rng(0)
    morphs = [dcd.Morphology(link_lengths=(0.15, 0.12)), dcd.Morphology(link_lengths=(0.2, 0.1))]
    rows = morphology_rows_array(morphs, dtype=wp.float64).numpy()
    tau = 0.05 * rng.normal(size=(200, 2, 2))
    _, g_rows, g_tau = _open_loop_loss(rows, tau, integrator, grads=True)
    h = 1e-6
    for (arr, grad) in ((rows, g_rows), (tau, g_tau)):
        d = np.zeros_like(arr)
        if arr is rows:
            d[:, :2] = rng.normal(size=(2, 2))  # the link lengths
        else:
            d = rng.normal(size=arr.shape)
        plus = _open_loop_loss(rows + h * d if arr is rows else rows, tau + h * d if arr is tau else tau, integrator)
        minus = _open_loop_loss(rows - h * d if arr is rows else rows, tau - h * d if arr is tau else tau, integrator)
        assert (grad * d).sum() == pytest.approx((plus - minus) / (2 * h), rel=1e-6)


def test_closed_loop_recorded_with_a_users_loss_kernel_gives_the_objectives_gradient():
    obj = dcd.Objective(dcd.Scene(()), target=(0.1, 0.1), condition="codesign", horizon=0.5)
    X = np.stack([obj.x0(s) for s in range(3)])
    X[:, 2:] *= 3
    rec = record_closed_loop(obj, X)
    ee = rec.arrays()["ee"]
    loss = wp.zeros(1, dtype=float, requires_grad=True)
    with rec.tape:
        wp.launch(_task32, dim=ee.shape, inputs=[ee, wp.vec2(0.1, 0.1), 1.0 / (ee.shape[0] - 1)], outputs=[loss])
    rec.tape.backward(loss)
    grad = rec.design_gradient()
    assert grad.shape == (3, obj.dim)
    np.testing.assert_allclose(loss.numpy()[0], obj.evaluate(X).sum(), rtol=1e-5)  # no obstacles: the task term
    _, ref = obj.value_and_grad(X)
    assert np.abs(grad - ref).max() <= 1e-5 * np.abs(ref).max()
