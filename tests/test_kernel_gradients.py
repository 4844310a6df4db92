"""Per-kernel gradients: Warp autodiff (and the hand-written MLP adjoint) against central differences."""

import numpy as np
import pytest
import warp as wp

import diffcodesign as dcd
from diffcodesign.engine.buffers import kernel_worlds, policy_scratch
from diffcodesign.kernels import batch_ops, dynamics, mlp, taped_steps
from diffcodesign.kernels.contact import CONTACT_PARAMETERS
from diffcodesign.kernels.launch_structs import PolicyAdjoint
from diffcodesign.rows import COL_L1, COL_L2, OBSTACLE_WIDTH
from diffcodesign.policy import PolicySpec, policy_features
from gradcheck import relative_error

N = 3
# the free step's (unused) obstacle and contact-parameter arguments
FREE = (wp.zeros((0, OBSTACLE_WIDTH), dtype=float), wp.zeros(CONTACT_PARAMETERS, dtype=float))


def _morph_rows(seed):
    rng = np.random.default_rng(seed)
    rows = np.stack([dcd.Morphology(link_lengths=tuple(rng.uniform(0.08, 0.25, 2)),
                                    damping=tuple(rng.uniform(0.005, 0.05, 2))).to_row() for _ in range(N)])
    return rows.astype(np.float64)


def check_kernel(launch, inputs, outputs, check, eps=1e-3, rtol=2e-2, atol=2e-4, seed=0):
    """Compare d(sum_o w_o . out_o)/d input (tape adjoint) with central differences.

    launch(arrays) launches the kernel(s) on wp arrays keyed like inputs/outputs;
    outputs maps name -> (shape, dtype, row slice that is a true output);
    check maps input name -> index expression of the entries to check.
    """
    rng = np.random.default_rng(seed)
    weights = {k: rng.standard_normal(shape) for k, (shape, _, _) in outputs.items()}

    def make(requires_grad, values):
        arrays = {}
        for k, v in values.items():
            dtype = wp.vec2 if (v.ndim >= 1 and v.shape[-1] == 2 and k in ("q", "qd", "tau", "target")) else float
            arrays[k] = wp.array(np.asarray(v, np.float32), dtype=dtype, requires_grad=requires_grad)
        for k, (shape, dtype, _) in outputs.items():
            if k not in arrays:
                arrays[k] = wp.zeros(shape[:-1] if dtype is wp.vec2 else shape, dtype=dtype, requires_grad=requires_grad)
        return arrays

    def objective(values):
        arrays = make(False, values)
        launch(arrays)
        return sum((weights[k][sl] * arrays[k].numpy().reshape(shape)[sl]).sum()
                   for k, (shape, _, sl) in outputs.items())

    arrays = make(True, inputs)
    tape = wp.Tape()
    with tape:
        launch(arrays)
    seeds = {}
    for k, (shape, dtype, sl) in outputs.items():
        w = np.zeros(shape)
        w[sl] = weights[k][sl]
        seeds[arrays[k]] = wp.array(w.astype(np.float32), dtype=dtype)
    tape.backward(grads=seeds)
    for name, index in check.items():
        analytic = arrays[name].grad.numpy().reshape(inputs[name].shape)[index]
        numeric = np.zeros_like(analytic)
        base = inputs[name]
        sub = np.zeros(base.shape, bool)
        sub[index] = True
        for pos_i, pos in enumerate(np.argwhere(sub)):
            plus, minus = {k: v.copy() for k, v in inputs.items()}, {k: v.copy() for k, v in inputs.items()}
            h = eps * max(1.0, abs(base[tuple(pos)]))
            plus[name][tuple(pos)] += h
            minus[name][tuple(pos)] -= h
            numeric.reshape(-1)[pos_i] = (objective(plus) - objective(minus)) / (2 * h)
        assert np.all(np.isfinite(analytic)), name
        ok = np.abs(analytic - numeric) <= atol + rtol * np.abs(numeric)
        assert ok.all(), (name, analytic, numeric)


@pytest.mark.parametrize("integrator", [dynamics.INTEGRATOR_EULER, dynamics.INTEGRATOR_RK4])
def test_step_kernel_gradients(integrator):
    rng = np.random.default_rng(1)
    q = np.zeros((2, N, 2)); q[0] = rng.uniform(-2, 2, (N, 2))
    qd = np.zeros((2, N, 2)); qd[0] = rng.uniform(-3, 3, (N, 2))
    tau = rng.uniform(-0.05, 0.05, (1, N, 2))
    inputs = {"morph": _morph_rows(2), "tau": tau, "q": q, "qd": qd}

    def launch(a):
        wp.launch(taped_steps.step, dim=N, inputs=[0, a["morph"], a["tau"], 0.01, integrator, 0, *FREE],
                  outputs=[a["q"], a["qd"]])

    last = (slice(1, 2),)
    outputs = {"q": ((2, N, 2), wp.vec2, last), "qd": ((2, N, 2), wp.vec2, last)}
    check_kernel(launch, inputs, outputs, check={"q": (slice(0, 1),), "qd": (slice(0, 1),), "tau": (slice(None),),
                                                  "morph": (slice(None), slice(0, 10))})


def test_task_cost_kernel_gradients():
    rng = np.random.default_rng(5)
    inputs = {"morph": _morph_rows(6), "target": rng.uniform(-0.2, 0.2, (N, 2)), "q": rng.uniform(-2, 2, (1, N, 2))}

    def launch(a):
        wp.launch(taped_steps.task_cost, dim=N, inputs=[0, 0.5, a["morph"], a["target"], a["q"]], outputs=[a["task"]])

    check_kernel(launch, inputs, {"task": ((N,), float, (slice(None),))},
                 check={"q": (slice(None),), "morph": (slice(None), slice(0, 2))})


def test_collision_cost_kernel_gradients_in_contact():
    scene = dcd.Scene((dcd.Circle((0.12, 0.05), 0.03), dcd.Box((0.02, 0.15), (0.04, 0.02), 0.3)))
    obstacles = wp.array(scene.obstacle_array(), dtype=float)
    morph = np.stack([dcd.Morphology(link_lengths=(0.15, 0.12)).to_row()] * N).astype(np.float64)
    q = np.array([[[0.35, 0.4], [0.2, 1.0], [1.3, 0.2]]])  # link 1 in the circle (twice), link 2 in the box
    inputs = {"morph": morph, "q": q}

    def launch(a):
        wp.launch(taped_steps.collision_cost, dim=(N, 2), inputs=[0, 1.0, 0.005, 0.005, a["morph"], obstacles, a["q"]],
                  outputs=[a["coll"]])

    arrays = {"morph": wp.array(morph.astype(np.float32)), "q": wp.array(q.astype(np.float32), dtype=wp.vec2),
              "coll": wp.zeros(N)}
    launch(arrays)
    assert np.all(arrays["coll"].numpy() > 0)  # every pose is in contact
    check_kernel(launch, inputs, {"coll": ((N,), float, (slice(None),))},
                 check={"q": (slice(None),), "morph": (slice(None), slice(0, 3))}, eps=2e-4, rtol=3e-2, atol=1e-5)


def _numpy_mlp(spec, params, feat, tau_limits):
    i = 0
    x = feat[: spec.n_inputs]
    for k, (fan_out, fan_in) in enumerate(spec.layer_shapes()):
        w = params[i:i + fan_out * fan_in].reshape(fan_out, fan_in)
        i += fan_out * fan_in
        b = params[i:i + fan_out]
        i += fan_out
        x = np.tanh(w @ x + b)
    return np.asarray(tau_limits) * x


def _numpy_policy(spec, params, q, qd, target, lengths, tau_limits):
    """float64 reference: features (NumPy mirror, forward kinematics included) then the MLP."""
    l1, l2 = lengths
    ee = np.array([l1 * np.cos(q[0]) + l2 * np.cos(q[0] + q[1]), l1 * np.sin(q[0]) + l2 * np.sin(q[0] + q[1])])
    return _numpy_mlp(spec, params, policy_features(q, qd, ee, target, lengths), tau_limits)


@pytest.mark.parametrize("spec", [PolicySpec(7, (32, 32)), PolicySpec(9, (31, 31)), PolicySpec(9, (5, 3))])
def test_policy_forward_and_handwritten_adjoint(spec):
    """policy_forward against float64 NumPy; policy_backward (MLP and features, by hand) against
    central differences in q, qd, the link lengths and the weights."""
    rng = np.random.default_rng(8)
    n = 2
    params = spec.init(rng, n) * 3 + 0.05 * rng.standard_normal((n, spec.n_params))
    morph = np.stack([dcd.Morphology(link_lengths=tuple(rng.uniform(0.1, 0.2, 2))).to_row() for _ in range(n)])
    q = rng.uniform(-2, 2, (n, 2))
    qd = rng.uniform(-3, 3, (n, 2))
    target = rng.uniform(-0.2, 0.2, (n, 2))
    adj_tau = rng.standard_normal((n, 2))
    p_wp, m_wp = wp.array(params.astype(np.float32)), wp.array(morph.astype(np.float32))
    dow = wp.array(np.arange(n, dtype=np.int32), dtype=int)
    q_wp = wp.array(q[None].astype(np.float32), dtype=wp.vec2)
    qd_wp = wp.array(qd[None].astype(np.float32), dtype=wp.vec2)
    t_wp = wp.array(target.astype(np.float32), dtype=wp.vec2)
    scratch = policy_scratch(n, spec, wp.get_device(), adjoints=True)
    tau = wp.zeros((1, n), dtype=wp.vec2)
    index = spec.packed_index()
    packed = wp.zeros((n, len(index)), dtype=mlp.PackedBlock)
    packed_policy = mlp.Policy()
    packed_policy.packed, packed_policy.layout = packed, mlp.policy_layout(spec)
    worlds = kernel_worlds(m_wp, dow, t_wp)
    wp.launch(batch_ops.pack_policy, dim=packed.shape, inputs=[0, 0, p_wp, wp.array(index, dtype=int)], outputs=[packed])
    np.testing.assert_array_equal(packed.numpy().reshape(n, -1),
                                  np.where(index.ravel() >= 0, params.astype(np.float32)[:, index.ravel()], 0.0))
    wp.launch(taped_steps.policy_forward, dim=n, inputs=[0, packed_policy, worlds, q_wp, qd_wp, scratch], outputs=[tau])
    lim = dcd.Morphology().torque_limits
    lengths = morph[:, [COL_L1, COL_L2]]

    def policy(w, p=None, q_=None, qd_=None, lengths_=None):
        return _numpy_policy(spec, params[w] if p is None else p, q[w] if q_ is None else q_,
                             qd[w] if qd_ is None else qd_, target[w], lengths[w] if lengths_ is None else lengths_, lim)

    expected = np.stack([policy(w) for w in range(n)])
    np.testing.assert_allclose(tau.numpy()[0], expected, rtol=1e-5, atol=2e-7)

    adj_q, adj_qd = wp.zeros((1, n), dtype=wp.vec2), wp.zeros((1, n), dtype=wp.vec2)
    adj_morph = wp.zeros(morph.shape)
    adj_packed = wp.zeros((n, len(index)), dtype=mlp.PackedBlock)
    adjoint = PolicyAdjoint()
    adjoint.q, adjoint.qd, adjoint.morph, adjoint.packed_world = adj_q, adj_qd, adj_morph, adj_packed
    wp.launch(taped_steps.policy_backward, dim=n,
              inputs=[0, packed_policy, worlds, q_wp, qd_wp, wp.array(adj_tau[None].astype(np.float32), dtype=wp.vec2),
                      scratch],
              outputs=[adjoint])
    blocks, lanes = np.nonzero(index >= 0)
    order = np.argsort(index[blocks, lanes])
    adj_params = adj_packed.numpy()[:, blocks[order], lanes[order]]  # back to the flat layout
    padding = np.ones(adj_packed.shape + (mlp.PACKED_WIDTH,), bool)
    padding[:, blocks, lanes] = False
    assert np.all(adj_packed.numpy()[padding] == 0)  # padded lanes never collect gradient

    eps = 1e-6

    def central(fn, x):
        return np.array([(fn(x + eps * e) - fn(x - eps * e)) / (2 * eps) for e in np.eye(len(x))])

    for w in range(n):
        j = lambda **kw: adj_tau[w] @ policy(w, **kw)  # noqa: E731
        np.testing.assert_allclose(adj_q.numpy()[0, w], central(lambda x: j(q_=x), q[w]), rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(adj_qd.numpy()[0, w], central(lambda x: j(qd_=x), qd[w]), rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(adj_morph.numpy()[w, [COL_L1, COL_L2]], central(lambda x: j(lengths_=x), lengths[w]),
                                   rtol=1e-4, atol=1e-5)
        idx = rng.choice(spec.n_params, size=min(200, spec.n_params), replace=False)
        num_p = np.array([(j(p=params[w] + eps * np.eye(1, spec.n_params, i)[0])
                           - j(p=params[w] - eps * np.eye(1, spec.n_params, i)[0])) / (2 * eps) for i in idx])
        err = relative_error(adj_params[w][idx], num_p, floor=1e-4)
        assert err.max() < 1e-3, err.max()
