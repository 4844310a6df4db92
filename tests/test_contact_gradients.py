"""Gradients through contact: the fused gradient path with contact="mujoco" against float64 central
differences of the same closed loop stepped by MuJoCo C, at the full 2 s horizon, on rollouts
that spend most of their steps in contact."""

import numpy as np
import pytest
import warp as wp

import diffcodesign as dcd
from diffcodesign import validation
from diffcodesign.contact import ContactModel
from diffcodesign.kernels.contact import contact_acceleration_of
from diffcodesign.kernels.contact_adjoint import ALL_DIFFERENCED, acceleration_inputs, acceleration_vjp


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
    free = dcd.ProblemBatch(batch.scene, batch.targets, "codesign", contact="none")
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


@pytest.mark.parametrize("integrator, dt", [("euler", 0.01), ("rk4", 0.005)])
def test_lanes_and_thread_gradients_agree_in_contact(integrator, dt):
    batch, X = _contact_rich("e")
    thread, lanes = (dcd.ProblemBatch(batch.scene, batch.targets, "codesign", integrator=integrator, dt=dt,
                                      gradient_kernel=kernel) for kernel in ("thread", "lanes"))
    _, g_thread = thread.value_and_grad(X)
    _, g_lanes = lanes.value_and_grad(X)
    np.testing.assert_allclose(g_lanes, g_thread, rtol=1e-3, atol=1e-6 * np.abs(g_thread).max())


@wp.kernel(enable_backward=False)
def _acceleration_derivatives(morph: wp.array2d(dtype=float), states: wp.array2d(dtype=float), dt: wp.float64,
                              h: wp.float64, obstacles: wp.array2d(dtype=float), params: wp.array(dtype=float),
                              step: wp.float64, ours: wp.array2d(dtype=wp.float64),
                              central: wp.array2d(dtype=wp.float64)):
    """Row i: the 14 derivatives of cot . acceleration at state i (q, qd, force, cot) that the
    adjoint gives, and float64 central differences of the same in every input."""
    i = wp.tid()
    q = wp.vec2(states[i, 0], states[i, 1])
    qd = wp.vec2(states[i, 2], states[i, 3])
    force = wp.vec2(states[i, 4], states[i, 5])
    cot = wp.vec2d(wp.float64(states[i, 6]), wp.float64(states[i, 7]))
    x = acceleration_inputs(morph, i, q, qd, force)
    grad, _count = acceleration_vjp(x, dt, h, obstacles, params, cot, ALL_DIFFERENCED, 0)
    for j in range(14):
        ours[i, j] = grad[j]
        side = wp.vec2d()
        for s in range(2):
            xs = x
            xs[j] = x[j] + wp.float64(2 * s - 1) * step
            acc, _c, _a, _t, _h = contact_acceleration_of(
                xs[6], xs[7], xs[10], xs[11], xs[12], xs[13], xs[8], xs[9], wp.vec2d(xs[0], xs[1]),
                wp.vec2d(xs[2], xs[3]), wp.vec2d(xs[4], xs[5]), dt, h, obstacles, params, -1)
            side[s] = wp.dot(cot, acc)
        central[i, j] = (side[1] - side[0]) / (wp.float64(2.0) * step)


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_the_contact_step_derivative_matches_central_differences_in_every_input(integrator):
    # states of contact-rich open-loop rollouts among the six posts, with random applied forces
    # and cotangents; velocity, force and damping derivatives are written out, the geometry and
    # mass inputs differenced (contact_adjoint.py); damping implicit (Euler) or explicit (RK4)
    scene = validation.CLUTTER
    morphs = validation.random_morphologies(8, 34)
    q0 = validation.free_start_poses(scene, morphs, np.random.default_rng(1034))
    tau = validation.contact_torques(morphs, 200, 0.01, 2034, "steps")
    traj = dcd.simulate(morphs, tau, q0=q0, scene=scene, contact="mujoco")
    world, step = np.nonzero(traj.contacts > 0)
    pick = np.random.default_rng(0).choice(len(world), 64, replace=False)
    world, step = world[pick], step[pick]
    rng = np.random.default_rng(1)
    states = np.concatenate([traj.q[world, step], traj.qd[world, step], rng.normal(0, 2, (64, 2)),
                             rng.normal(0, 1, (64, 2))], axis=1).astype(np.float32)
    rows = np.stack([m.to_row() for m in morphs])[world].astype(np.float32)
    ours = wp.zeros((64, 14), dtype=wp.float64, device="cpu")
    central = wp.zeros((64, 14), dtype=wp.float64, device="cpu")
    h = 0.01 if integrator == "euler" else 0.0
    wp.launch(_acceleration_derivatives, dim=64,
              inputs=[wp.array(rows, dtype=float, device="cpu"), wp.array(states, dtype=float, device="cpu"),
                      wp.float64(0.01), wp.float64(h),
                      wp.array(scene.obstacle_array().astype(np.float32), dtype=float, device="cpu"),
                      wp.array(ContactModel().row(np.float32), dtype=float, device="cpu"), wp.float64(1e-8)],
              outputs=[ours, central], device="cpu")
    ours, central = ours.numpy(), central.numpy()
    err = np.abs(ours - central) / (np.abs(central).max(axis=0) + 1e-12)  # per input, relative to its largest
    # a central step that changes the active set spoils the difference, not the adjoint: allow 2 of 64
    within = np.mean(err < 1e-4, axis=0)
    assert np.all(within >= 62 / 64), within
    assert err[:, [2, 3, 4, 5, 8, 9]].max() < 1e-6  # written out: median ~1e-8, largest 6e-7 (the difference's own)
    assert np.median(err[:, [0, 1, 6, 7, 10, 11, 12, 13]]) < 1e-7  # differenced: median ~1e-8, largest 7e-5
