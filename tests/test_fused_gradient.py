"""The fused gradient path (hand-written adjoints, one launch) gives the taped reference path's
gradients: per piece (the step, the penalty) against Warp's own adjoints on random states, and
end to end over whole 2 s rollouts (Euler and RK4, circles and boxes, shared and distinct designs,
checkpoint segments that do not divide the horizon, damping as a design coordinate).

Tolerances: both paths run in float32 and sum in different orders (the tape's atomics against
one thread's sweep); over 200 steps they agree to ~2e-6 of the largest gradient entry, so 2e-5
leaves room for another compiler's rounding without hiding an error (a wrong term moves
entries by far more; a missing penalty term fails at 1e-2).
"""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import warp as wp

import diffcodesign as dcd
from diffcodesign.engine import WorldBatch
from diffcodesign.engine.thread import GRADIENT_BYTES_PER_WORLD_STEP
from diffcodesign.kernels import adjoints
from diffcodesign.kernels import taped_steps
from diffcodesign.kernels.contact import CONTACT_PARAMETERS
from diffcodesign.kernels.dynamics import elbow, end_effector
from diffcodesign.kernels.dynamics import INTEGRATOR_EULER, INTEGRATOR_RK4
from diffcodesign.kernels.mlp import MAX_DEFERRED_STEPS
from diffcodesign.rows import COL_DAMP1, COL_DAMP2, COL_L1, COL_L2, OBSTACLE_WIDTH

RTOL_OF_MAX = 2e-5
# the forward inside the gradient kernel against the forward kernel on CUDA: over 200 steps the
# losses were at most 5 float32 ulps apart (3.4e-7 relative) on an H100
CUDA_FORWARD_RTOL = 2e-6
MARGIN, SMOOTH = 0.005, 0.005


def _close(ours, ref, rtol=RTOL_OF_MAX):
    np.testing.assert_allclose(ours, ref, rtol=0, atol=rtol * np.abs(ref).max())


# ---- pieces -----------------------------------------------------------------------------------
@wp.kernel
def _step_adjoint(morph: wp.array2d(dtype=float), q: wp.array(dtype=wp.vec2), qd: wp.array(dtype=wp.vec2),
                  tau: wp.array(dtype=wp.vec2), adj_q_new: wp.array(dtype=wp.vec2),
                  adj_qd_new: wp.array(dtype=wp.vec2), dt: float, integrator: int,
                  adj_q: wp.array(dtype=wp.vec2), adj_qd: wp.array(dtype=wp.vec2), adj_tau: wp.array(dtype=wp.vec2),
                  adj_m: wp.array(dtype=wp.vec4)):
    w = wp.tid()
    a, b, c, m = adjoints.integrate_adjoint(morph, w, q[w], qd[w], tau[w], dt, integrator, adj_q_new[w], adj_qd_new[w])
    adj_q[w] = a
    adj_qd[w] = b
    adj_tau[w] = c
    adj_m[w] = m


@pytest.mark.parametrize("integrator", [INTEGRATOR_EULER, INTEGRATOR_RK4])
def test_step_adjoint_matches_warps_adjoint_of_the_step(integrator):
    rng = np.random.default_rng(integrator)
    n = 512
    rows = np.repeat(dcd.Morphology().to_row()[None], n, 0)
    rows[:, COL_L1] = rng.uniform(0.1, 0.25, n)
    rows[:, COL_L2] = rng.uniform(0.08, 0.2, n)
    rows[:, [COL_DAMP1, COL_DAMP2]] = rng.uniform(0.01, 0.2, (n, 2))
    limits = rows[:, [11, 12]]
    q = rng.uniform(-np.pi, np.pi, (n, 2))
    qd = rng.uniform(-6, 6, (n, 2))
    tau = rng.uniform(-1.5, 1.5, (n, 2)) * limits  # a third of them saturated: the clamp's kink
    g_q, g_qd = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    dt = 0.01
    f32 = lambda a, dt_=wp.vec2: wp.array(a.astype(np.float32), dtype=dt_, requires_grad=True)  # noqa: E731
    morph = wp.array(rows.astype(np.float32), dtype=float, requires_grad=True)
    qs, qds = wp.zeros((2, n), dtype=wp.vec2, requires_grad=True), wp.zeros((2, n), dtype=wp.vec2, requires_grad=True)
    qs.assign(np.stack([q, q]).astype(np.float32))
    qds.assign(np.stack([qd, qd]).astype(np.float32))
    taus = wp.array(tau[None].astype(np.float32), dtype=wp.vec2, requires_grad=True)
    tape = wp.Tape()
    with tape:
        wp.launch(taped_steps.step, dim=n, inputs=[0, morph, taus, dt, integrator, 0, wp.zeros((0, OBSTACLE_WIDTH), dtype=float),
                                                 wp.zeros(CONTACT_PARAMETERS, dtype=float)], outputs=[qs, qds])
    qs.grad.assign(np.stack([np.zeros_like(g_q), g_q]).astype(np.float32))
    qds.grad.assign(np.stack([np.zeros_like(g_qd), g_qd]).astype(np.float32))
    tape.backward()
    outs = [wp.zeros(n, dtype=wp.vec2) for _ in range(3)] + [wp.zeros(n, dtype=wp.vec4)]
    wp.launch(_step_adjoint, dim=n, inputs=[morph, f32(q), f32(qd), f32(tau), f32(g_q), f32(g_qd), dt, integrator],
              outputs=outs)
    adj_q, adj_qd, adj_tau, adj_m = (o.numpy() for o in outs)
    _close(adj_q, qs.grad.numpy()[0], 1e-5)
    _close(adj_qd, qds.grad.numpy()[0], 1e-5)
    _close(adj_tau, taus.grad.numpy()[0], 1e-5)
    assert (adj_tau == 0).any() and (adj_tau != 0).any()
    _close(adj_m, morph.grad.numpy()[:, [COL_L1, COL_L2, COL_DAMP1, COL_DAMP2]], 1e-5)


@wp.kernel
def _penalty_adjoint(morph: wp.array2d(dtype=float), obstacles: wp.array2d(dtype=float), q: wp.array(dtype=wp.vec2),
                     adj_q: wp.array(dtype=wp.vec2), adj_l: wp.array(dtype=wp.vec2)):
    w = wp.tid()
    e = elbow(morph, w, q[w])
    ee = end_effector(morph, w, q[w])
    g_elbow = wp.vec2(0.0, 0.0)
    g_ee = wp.vec2(0.0, 0.0)
    for k in range(obstacles.shape[0]):
        a, b = adjoints.arm_penalty_adjoint(obstacles, k, e, ee, morph[w, 2], 0.005, 0.005, 1.0)
        g_elbow += a
        g_ee += b
    gq, g1, g2 = adjoints.kinematics_adjoint(morph, w, q[w], g_elbow, g_ee)
    adj_q[w] = gq
    adj_l[w] = wp.vec2(g1, g2)


@pytest.mark.parametrize("layout", ["d", "e"])  # circles and rotated boxes
def test_penalty_adjoint_matches_warps_adjoint_of_the_penalty(layout):
    scene = dcd.layout(layout)
    rng = np.random.default_rng(3)
    n = 4000
    q = rng.uniform(-np.pi, np.pi, (n, 2))
    rows = np.repeat(dcd.Morphology().to_row()[None], n, 0)
    rows[:, :2] = rng.uniform(0.1, 0.25, (n, 2))
    morph = wp.array(rows.astype(np.float32), dtype=float, requires_grad=True)
    obstacles = wp.array(scene.obstacle_array(), dtype=float)
    qs = wp.array(q[None].astype(np.float32), dtype=wp.vec2, requires_grad=True)
    coll = wp.zeros(n, requires_grad=True)
    tape = wp.Tape()
    with tape:
        wp.launch(taped_steps.collision_cost, dim=(n, len(scene.obstacles)),
                  inputs=[0, 1.0, MARGIN, SMOOTH, morph, obstacles, qs], outputs=[coll])
    coll.grad.fill_(1.0)
    tape.backward()
    assert (coll.numpy() > 0).sum() > 300  # many poses in or near an obstacle
    adj_q, adj_l = wp.zeros(n, dtype=wp.vec2), wp.zeros(n, dtype=wp.vec2)
    wp.launch(_penalty_adjoint, dim=n, inputs=[morph, obstacles, wp.array(q.astype(np.float32), dtype=wp.vec2)],
              outputs=[adj_q, adj_l])
    _close(adj_q.numpy(), qs.grad.numpy()[0], 1e-5)
    _close(adj_l.numpy(), morph.grad.numpy()[:, :2], 1e-5)


# ---- end to end -------------------------------------------------------------------------------
def _batch(layout, integrator, condition, checkpoint_every=None, n_design=6, per=3, seed=2, **options):
    scene = dcd.layout(layout)
    grid = dcd.target_grid(scene, spacing=0.05)
    batch = dcd.ProblemBatch(scene, grid[:per][None], condition, integrator=integrator,
                             checkpoint_every=checkpoint_every, **options)
    rng = np.random.default_rng(seed)
    rows = np.repeat(dcd.Morphology().to_row()[None], n_design * per, 0)
    rows[:, :2] = np.repeat(rng.uniform(0.1, 0.2, (n_design, 2)), per, 0)
    rows[:, [COL_DAMP1, COL_DAMP2]] = np.repeat(rng.uniform(0.005, 0.05, (n_design, 2)), per, 0)
    n = n_design * per
    worlds = WorldBatch(weights=batch.policy.init(rng, n_design) * 3, weight_offset=0,
                        design_of_world=np.repeat(np.arange(n_design, dtype=np.int32), per), morph_rows=rows,
                        targets=np.tile(grid[:per], (n_design, 1)).astype(np.float32),
                        task_weight=rng.uniform(0.5, 1.5, n).astype(np.float32),
                        collision_weight=np.full(n, 3 * batch.lambda_coll, np.float32), bad=np.zeros(n_design, bool))
    return batch, worlds


CASES = [("b", "euler", "codesign", None), ("e", "rk4", "codesign", None), ("e", "euler", "control", 7),
         ("d", "rk4", "codesign", 64)]


@pytest.mark.parametrize("layout,integrator,condition,checkpoint_every", CASES)
def test_fused_gradient_matches_the_taped_reference(layout, integrator, condition, checkpoint_every):
    batch, worlds = _batch(layout, integrator, condition, checkpoint_every)
    rollout = batch.rollout
    rollout.configure(gradient_path="taped")
    ref = rollout.value_and_grad(worlds)
    rollout.configure(gradient_path="fused")
    ours = rollout.value_and_grad(worlds)
    forward = rollout.evaluate(worlds)
    assert (ref.coll > 0).sum() >= 5  # the penalty's adjoint is exercised
    if rollout.device.is_cpu:  # the same forward math, bit for bit
        np.testing.assert_array_equal(ours.task, forward.task)
        np.testing.assert_array_equal(ours.coll, forward.coll)
    else:  # CUDA's compiler fuses multiply-adds kernel by kernel: a few ulps apart
        _close(ours.task, forward.task, CUDA_FORWARD_RTOL)
        _close(ours.coll, forward.coll, CUDA_FORWARD_RTOL)
    _close(ours.task, ref.task, 1e-6)
    _close(ours.grad_weights, ref.grad_weights)
    for col in (COL_L1, COL_L2, COL_DAMP1, COL_DAMP2):
        _close(ours.grad_morph[:, col], ref.grad_morph[:, col])


def test_fused_gradient_does_not_depend_on_the_thread_split():
    batch, worlds = _batch("e", "euler", "codesign", n_design=40, per=2, device="cpu")  # CPU threads
    rollout = batch.rollout
    rollout.configure(cpu_threads=1)
    one = rollout.value_and_grad(worlds)
    rollout.configure(cpu_threads=2)
    two = rollout.value_and_grad(worlds)
    assert rollout.stats.gradient_threads == 2
    np.testing.assert_array_equal(one.grad_weights, two.grad_weights)
    np.testing.assert_array_equal(one.grad_morph, two.grad_morph)


@pytest.mark.parametrize("checkpoint_every", [None, 7])
def test_parameter_gradients_added_by_groups_of_steps_keep_their_bits(checkpoint_every):
    """A group of reverse steps adds its parameter gradients at once; each element gets the same
    additions in the same order, so any group size gives the bits of one step at a time (groups
    of 3 straddle the checkpoint segments of 7 steps and do not divide the 200-step horizon)."""
    batch, worlds = _batch("e", "rk4", "codesign", checkpoint_every, n_design=4, per=2, gradient_kernel="thread")
    rollout = batch.rollout
    results = {}
    for k in (1, 3, MAX_DEFERRED_STEPS):  # the last leaves its bytes in stats.gradient_per_step_bytes
        rollout.deferred_steps = k
        results[k] = rollout.value_and_grad(worlds)
    assert np.abs(results[1].grad_weights).max() > 0
    per_world_step = rollout.stats.gradient_per_step_bytes / (worlds.n_world * batch.rollout.config.horizon)
    assert 16 < per_world_step <= GRADIENT_BYTES_PER_WORLD_STEP  # the states and the groups' rows
    for k, res in results.items():
        np.testing.assert_array_equal(res.grad_weights, results[1].grad_weights, err_msg=f"{k} steps a group")
        np.testing.assert_array_equal(res.grad_morph, results[1].grad_morph)
        np.testing.assert_array_equal(res.task, results[1].task)


@pytest.mark.parametrize("bad", [0, -1, 2.5, MAX_DEFERRED_STEPS + 1])
def test_a_group_size_out_of_range_is_refused(bad):
    batch, _ = _batch("b", "euler", "control", n_design=1, per=1)
    with pytest.raises(ValueError, match="deferred_steps"):
        batch.rollout.deferred_steps = bad
    assert batch.rollout.deferred_steps == MAX_DEFERRED_STEPS


def test_unknown_gradient_path_is_refused():
    with pytest.raises(ValueError, match="gradient_path"):
        dcd.ProblemBatch(dcd.layout("a"), [[0.2, 0.1]], gradient_path="tape")


def test_host_mass_law_works_after_kernels_compile_in_the_process(tmp_path):
    """Regression: once a kernel using the generic mass law is compiled in a process, calling the
    wp.func from Python rejects NumPy scalars; the host calls the plain Python bodies."""
    script = tmp_path / "compile_then_host.py"
    script.write_text(textwrap.dedent(f"""
        import warp as wp
        wp.config.kernel_cache_dir = {str(tmp_path / 'cache')!r}
        import numpy as np
        import diffcodesign as dcd
        from diffcodesign.kernels.dynamics import body_inertial

        @wp.kernel
        def uses_the_law(x: wp.array(dtype=float)):
            i = wp.tid()
            m, c, inertia = body_inertial(x[i], 1.0, 0.1)
            x[i] = m + c + inertia

        wp.launch(uses_the_law, dim=1, inputs=[wp.ones(1)])
        print(dcd.Morphology().link_inertials()[0][0])
    """))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [os.getcwd(), os.environ.get("PYTHONPATH")]))}
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
