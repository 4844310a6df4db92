"""Every Warp kernel and function of the simulator. No orchestration lives here.

Conventions (after mujoco_warp): one thread is one world (``world = wp.tid()``); kernel
arguments are inputs first, then outputs; trajectories are stored time-major,
``q: (T+1, nworld) vec2``. Per-world morphology rows follow ``morphology.COL_*``.

Differentiable kernels (``step``, ``task_cost``, ``collision_cost``) use Warp's autodiff and
contain no loop that carries a variable except loops over ``wp.static`` ranges (unrolled).
The policy kernels (features + MLP) have dynamic loops and therefore a hand-written adjoint
(``policy_backward``) that the rollout records on the tape. The MLP reads its weights in the
packed layout of ``PolicySpec.packed_index`` (``PACKED_WIDTH`` units per block; ``pack_policy``
builds it on the device).
"""

from __future__ import annotations

from typing import Any

import warp as wp

from .policy import PACKED_WIDTH
from .morphology import (
    COL_DAMP1,
    COL_DAMP2,
    COL_FRIC1,
    COL_FRIC2,
    COL_L1,
    COL_L2,
    COL_M_ELBOW,
    COL_M_TIP,
    COL_RADIUS,
    COL_RHO,
    COL_TAU1,
    COL_TAU2,
    COL_VSCALE,
)

INTEGRATOR_EULER = 0
INTEGRATOR_RK4 = 1

NUM_FEATURES = 9  # 7 state features + 2 morphology features (read only by co-design policies)
POSITION_SCALE = 4.0  # 1/m: target-relative features divided by 0.25 m
VELOCITY_SCALE = 0.1  # s/rad
LENGTH_SCALE = 4.0  # 1/m

OBSTACLE_CIRCLE = 0
OBSTACLE_BOX = 1
PENALTY_SAMPLES = 9  # points per link at which the smooth penalty is sampled
METRIC_ITERATIONS = 16  # golden-section steps of the hard (box) distance metric
GOLDEN = 0.6180339887498949
BOUND_SLACK = 1.0e-4  # m; covers the SDF's 1e-6 smoothing terms and float32 rounding

# ----------------------------------------------------------------------------------------
# Dynamics
# ----------------------------------------------------------------------------------------


@wp.func
def _body_inertial(length: float, rho: float, point_mass: float):
    """Mass, COM distance from the joint and COM inertia of a rod with a point mass at its end."""
    rod = rho * length
    mass = rod + point_mass
    com = (rod * 0.5 * length + point_mass * length) / mass
    dr = 0.5 * length - com
    dp = length - com
    inertia = rod * length * length / 12.0 + rod * dr * dr + point_mass * dp * dp
    return wp.vec3(mass, com, inertia)


@wp.func
def _acceleration(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, force: wp.vec2, h: float):
    """Solve (M(q) + h D) a = force + b(q, qd) - D qd for the joint accelerations.

    h = 0 gives the explicit dynamics (RK4); h = dt gives MuJoCo's implicit-damping Euler.
    force holds motor torque plus friction.
    """
    l1 = morph[world, COL_L1]
    l2 = morph[world, COL_L2]
    rho = morph[world, COL_RHO]
    d1 = morph[world, COL_DAMP1]
    d2 = morph[world, COL_DAMP2]
    b1 = _body_inertial(l1, rho, morph[world, COL_M_ELBOW])
    b2 = _body_inertial(l2, rho, morph[world, COL_M_TIP])
    m2 = b2[0]
    r2 = b2[1]
    c2 = wp.cos(q[1])
    s2 = wp.sin(q[1])
    m22 = b2[2] + m2 * r2 * r2
    m12 = m22 + m2 * l1 * r2 * c2
    m11 = b1[2] + b1[0] * b1[1] * b1[1] + m22 + m2 * (l1 * l1 + 2.0 * l1 * r2 * c2)
    hc = m2 * l1 * r2 * s2
    rhs1 = force[0] + hc * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]) - d1 * qd[0]
    rhs2 = force[1] - hc * qd[0] * qd[0] - d2 * qd[1]
    a11 = m11 + h * d1
    a22 = m22 + h * d2
    det = a11 * a22 - m12 * m12
    return wp.vec2((a22 * rhs1 - m12 * rhs2) / det, (a11 * rhs2 - m12 * rhs1) / det)


@wp.func
def _friction(morph: wp.array2d(dtype=float), world: int, qd: wp.vec2):
    """Smooth Coulomb friction, tau_f = -F tanh(qd / v_s), held over the step like the torque."""
    vs = morph[world, COL_VSCALE]
    return wp.vec2(
        -morph[world, COL_FRIC1] * wp.tanh(qd[0] / vs),
        -morph[world, COL_FRIC2] * wp.tanh(qd[1] / vs),
    )


@wp.func
def _clamp_torque(morph: wp.array2d(dtype=float), world: int, tau: wp.vec2):
    t1 = morph[world, COL_TAU1]
    t2 = morph[world, COL_TAU2]
    return wp.vec2(wp.clamp(tau[0], -t1, t1), wp.clamp(tau[1], -t2, t2))


@wp.func
def _integrate_q(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, tau: wp.vec2, dt: float, integrator: int):
    """One step; returns the new (q, qd) packed as vec4."""
    force = _clamp_torque(morph, world, tau) + _friction(morph, world, qd)
    q_new = q
    qd_new = qd
    if integrator == INTEGRATOR_RK4:
        a1 = _acceleration(morph, world, q, qd, force, 0.0)
        q2 = q + 0.5 * dt * qd
        v2 = qd + 0.5 * dt * a1
        a2 = _acceleration(morph, world, q2, v2, force, 0.0)
        q3 = q + 0.5 * dt * v2
        v3 = qd + 0.5 * dt * a2
        a3 = _acceleration(morph, world, q3, v3, force, 0.0)
        q4 = q + dt * v3
        v4 = qd + dt * a3
        a4 = _acceleration(morph, world, q4, v4, force, 0.0)
        qd_new = qd + (dt / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        q_new = q + (dt / 6.0) * (qd + 2.0 * v2 + 2.0 * v3 + v4)
    else:
        acc = _acceleration(morph, world, q, qd, force, dt)
        qd_new = qd + dt * acc
        q_new = q + dt * qd_new
    return wp.vec4(q_new[0], q_new[1], qd_new[0], qd_new[1])


@wp.func
def _elbow(morph: wp.array2d(dtype=float), world: int, q: wp.vec2):
    l1 = morph[world, COL_L1]
    return wp.vec2(l1 * wp.cos(q[0]), l1 * wp.sin(q[0]))


@wp.func
def _end_effector_from(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, elbow: wp.vec2):
    """The end effector given the elbow already computed for q (saves two trig calls)."""
    l2 = morph[world, COL_L2]
    a = q[0] + q[1]
    return elbow + wp.vec2(l2 * wp.cos(a), l2 * wp.sin(a))


@wp.func
def _end_effector(morph: wp.array2d(dtype=float), world: int, q: wp.vec2):
    return _end_effector_from(morph, world, q, _elbow(morph, world, q))


@wp.kernel
def step(
    t: int,
    morph_in: wp.array2d(dtype=float),
    tau_in: wp.array2d(dtype=wp.vec2),
    dt: float,
    integrator: int,
    q_io: wp.array2d(dtype=wp.vec2),
    qd_io: wp.array2d(dtype=wp.vec2),
):
    """q_io[t+1], qd_io[t+1] from q_io[t], qd_io[t] and torque tau_in[t]. Shapes (T+1, nworld)."""
    world = wp.tid()
    s = _integrate_q(morph_in, world, q_io[t, world], qd_io[t, world], tau_in[t, world], dt, integrator)
    q_io[t + 1, world] = wp.vec2(s[0], s[1])
    qd_io[t + 1, world] = wp.vec2(s[2], s[3])


@wp.kernel
def forward_kinematics(
    morph_in: wp.array2d(dtype=float),
    q_in: wp.array2d(dtype=wp.vec2),
    elbow_out: wp.array2d(dtype=wp.vec2),
    ee_out: wp.array2d(dtype=wp.vec2),
):
    """Elbow and end-effector positions for every (t, world); arrays (T+1, nworld)."""
    t, world = wp.tid()
    q = q_in[t, world]
    elbow_out[t, world] = _elbow(morph_in, world, q)
    ee_out[t, world] = _end_effector(morph_in, world, q)


# ----------------------------------------------------------------------------------------
# Policy: features and the MLP (hand-written adjoint)
# ----------------------------------------------------------------------------------------


@wp.func
def _store_features(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, ee: wp.vec2,
                    target: wp.vec2, feat: wp.array2d(dtype=float), row: int):
    """The NUM_FEATURES policy inputs of one world (see docs/objective.md); ee = FK of q."""
    e = (target - ee) * POSITION_SCALE
    feat[row, 0] = q[0]
    feat[row, 1] = q[1]
    feat[row, 2] = qd[0] * VELOCITY_SCALE
    feat[row, 3] = qd[1] * VELOCITY_SCALE
    feat[row, 4] = e[0]
    feat[row, 5] = e[1]
    feat[row, 6] = wp.sqrt(e[0] * e[0] + e[1] * e[1] + 1.0e-8)
    feat[row, 7] = morph[world, COL_L1] * LENGTH_SCALE
    feat[row, 8] = morph[world, COL_L2] * LENGTH_SCALE


@wp.func
def activation(z: float):
    """tanh(z) as 1 - 2 / (exp(2z) + 1): within 2e-7 of tanh everywhere (float32), 2.5x cheaper
    than tanhf on the CPU. Used for every unit of the MLP, forward and (through 1 - y^2) backward."""
    return 1.0 - 2.0 / (wp.exp(2.0 * z) + 1.0)


PackedBlock = wp.types.vector(length=PACKED_WIDTH, dtype=float)  # one load: PACKED_WIDTH output units


@wp.func
def _store_block(y: wp.array2d(dtype=float), row: int, first: int, n_out: int, a: PackedBlock):
    for j in range(wp.static(PACKED_WIDTH)):
        if first + j < n_out:
            y[row, first + j] = activation(a[j])


@wp.func
def _load_block(x: wp.array2d(dtype=float), row: int, first: int, n: int):
    """x[row, first:first + PACKED_WIDTH] as a block, zero beyond column n."""
    v = PackedBlock()
    for j in range(wp.static(PACKED_WIDTH)):
        if first + j < n:
            v[j] = x[row, first + j]
    return v


@wp.func
def _dense_tanh(
    packed: wp.array2d(dtype=PackedBlock),
    design: int,
    w_block: int,
    b_block: int,
    n_in: int,
    n_out: int,
    x: wp.array2d(dtype=float),
    x_row: int,
    y: wp.array2d(dtype=float),
    y_row: int,
):
    """y = tanh(W x + b) from the packed layout (PolicySpec.packed_index): each block holds
    PACKED_WIDTH output units of one input, and four block accumulators run as independent
    chains (32 units per pass over the inputs). Every unit is summed bias first, then inputs in
    order, as the flat formula reads."""
    w = wp.static(PACKED_WIDTH)
    nb = (n_out + w - 1) // w
    ob = int(0)
    while ob + 4 <= nb:
        a0 = packed[design, b_block + ob]
        a1 = packed[design, b_block + ob + 1]
        a2 = packed[design, b_block + ob + 2]
        a3 = packed[design, b_block + ob + 3]
        for i in range(n_in):
            xi = x[x_row, i]
            r = w_block + i * nb + ob
            a0 += packed[design, r] * xi
            a1 += packed[design, r + 1] * xi
            a2 += packed[design, r + 2] * xi
            a3 += packed[design, r + 3] * xi
        _store_block(y, y_row, w * ob, n_out, a0)
        _store_block(y, y_row, w * (ob + 1), n_out, a1)
        _store_block(y, y_row, w * (ob + 2), n_out, a2)
        _store_block(y, y_row, w * (ob + 3), n_out, a3)
        ob += 4
    while ob < nb:
        a = packed[design, b_block + ob]
        for i in range(n_in):
            a += packed[design, w_block + i * nb + ob] * x[x_row, i]
        _store_block(y, y_row, w * ob, n_out, a)
        ob += 1


@wp.func
def _mlp(
    packed: wp.array2d(dtype=PackedBlock),
    design: int,
    n_in: int,
    h1n: int,
    h2n: int,
    feat: wp.array2d(dtype=float),
    feat_row: int,
    h1: wp.array2d(dtype=float),
    h2: wp.array2d(dtype=float),
    h_row: int,
    tau1: float,
    tau2: float,
):
    """Two tanh hidden layers, tanh-squashed torque outputs scaled to the limits."""
    nb1 = (h1n + wp.static(PACKED_WIDTH) - 1) // wp.static(PACKED_WIDTH)
    nb2 = (h2n + wp.static(PACKED_WIDTH) - 1) // wp.static(PACKED_WIDTH)
    o_b1 = n_in * nb1
    o_w2 = o_b1 + nb1
    o_b2 = o_w2 + h1n * nb2
    o_w3 = o_b2 + nb2
    _dense_tanh(packed, design, 0, o_b1, n_in, h1n, feat, feat_row, h1, h_row)
    _dense_tanh(packed, design, o_w2, o_b2, h1n, h2n, h1, h_row, h2, h_row)
    z = packed[design, o_w3 + h2n]
    for i in range(h2n):
        z += packed[design, o_w3 + i] * h2[h_row, i]
    return wp.vec2(tau1 * activation(z[0]), tau2 * activation(z[1]))


@wp.kernel(enable_backward=False)
def pack_policy(
    design_offset: int,
    column_offset: int,
    params_in: wp.array2d(dtype=Any),
    index_in: wp.array2d(dtype=int),
    packed_out: wp.array2d(dtype=PackedBlock),
):
    """packed_out[design, block][j] = params_in[design, column_offset + index_in[block, j]] (0 where
    the index is -1).

    params_in is float32 or float64: the solvers' genomes, read without a host-side conversion
    (column_offset skips the morphology genes of a design vector)."""
    i, block = wp.tid()
    design = i + design_offset
    v = PackedBlock()
    for j in range(wp.static(PACKED_WIDTH)):
        k = index_in[block, j]
        if k >= 0:
            v[j] = float(params_in[design, column_offset + k])
    packed_out[design, block] = v


# explicit overloads: resolved at import, not raced by the first launches from several CPU threads
for _dtype in (wp.float32, wp.float64):
    wp.overload(pack_policy, {"params_in": wp.array2d(dtype=_dtype)})


@wp.kernel(enable_backward=False)
def policy_forward(
    t: int,
    n_in: int,
    h1n: int,
    h2n: int,
    packed_in: wp.array2d(dtype=PackedBlock),
    design_of_world_in: wp.array(dtype=int),
    morph_in: wp.array2d(dtype=float),
    target_in: wp.array(dtype=wp.vec2),
    q_in: wp.array2d(dtype=wp.vec2),
    qd_in: wp.array2d(dtype=wp.vec2),
    feat_scratch: wp.array2d(dtype=float),
    h1_scratch: wp.array2d(dtype=float),
    h2_scratch: wp.array2d(dtype=float),
    tau_out: wp.array2d(dtype=wp.vec2),
):
    """tau_out[t, world] = policy(features(q_in[t], qd_in[t])); features and activations are scratch."""
    world = wp.tid()
    q = q_in[t, world]
    _store_features(morph_in, world, q, qd_in[t, world], _end_effector(morph_in, world, q), target_in[world],
                    feat_scratch, world)
    tau_out[t, world] = _mlp(
        packed_in, design_of_world_in[world], n_in, h1n, h2n, feat_scratch, world,
        h1_scratch, h2_scratch, world, morph_in[world, COL_TAU1], morph_in[world, COL_TAU2],
    )


FeatureVector = wp.types.vector(length=NUM_FEATURES, dtype=float)


@wp.kernel(enable_backward=False)
def policy_backward(
    t: int,
    n_in: int,
    h1n: int,
    h2n: int,
    packed_in: wp.array2d(dtype=PackedBlock),
    design_of_world_in: wp.array(dtype=int),
    morph_in: wp.array2d(dtype=float),
    target_in: wp.array(dtype=wp.vec2),
    q_in: wp.array2d(dtype=wp.vec2),
    qd_in: wp.array2d(dtype=wp.vec2),
    adj_tau_in: wp.array2d(dtype=wp.vec2),
    feat_scratch: wp.array2d(dtype=float),
    h1_scratch: wp.array2d(dtype=float),
    h2_scratch: wp.array2d(dtype=float),
    adj_h1_scratch: wp.array2d(dtype=float),
    adj_h2_scratch: wp.array2d(dtype=float),
    adj_q_out: wp.array2d(dtype=wp.vec2),
    adj_qd_out: wp.array2d(dtype=wp.vec2),
    adj_morph_out: wp.array2d(dtype=float),
    adj_packed_world_out: wp.array2d(dtype=PackedBlock),
):
    """Adjoint of policy_forward at step t: recompute the features and activations, back-propagate
    through the MLP and then through the features into q[t], qd[t] and the link lengths.

    Nothing per step is stored for the policy. Parameter gradients accumulate into a per-world
    buffer in the packed layout (vector adds, no atomics; summed per design and unpacked by
    sum_world_gradients). Every element gets the same additions in the same order as a flat
    scalar version, and every transposed product sums its units in order.
    """
    world = wp.tid()
    d = design_of_world_in[world]
    q = q_in[t, world]
    ee = _end_effector(morph_in, world, q)
    _store_features(morph_in, world, q, qd_in[t, world], ee, target_in[world], feat_scratch, world)
    row = world
    tau = _mlp(packed_in, d, n_in, h1n, h2n, feat_scratch, row, h1_scratch, h2_scratch, world,
               morph_in[world, COL_TAU1], morph_in[world, COL_TAU2])
    # block offsets of the packed layout (PolicySpec.packed_index); the gradient buffer uses it too
    width = wp.static(PACKED_WIDTH)
    nb1 = (h1n + width - 1) // width
    nb2 = (h2n + width - 1) // width
    o_b1 = n_in * nb1
    o_w2 = o_b1 + nb1
    o_b2 = o_w2 + h1n * nb2
    o_w3 = o_b2 + nb2
    o_b3 = o_w3 + h2n
    t1 = morph_in[world, COL_TAU1]
    t2 = morph_in[world, COL_TAU2]
    gt = adj_tau_in[t, world]
    y0 = tau[0] / t1
    y1 = tau[1] / t2
    gz0 = gt[0] * t1 * (1.0 - y0 * y0)
    gz1 = gt[1] * t2 * (1.0 - y1 * y1)
    gz = PackedBlock()
    gz[0] = gz0
    gz[1] = gz1
    adj_packed_world_out[world, o_b3] += gz
    for i in range(h2n):
        h = h2_scratch[world, i]
        adj_packed_world_out[world, o_w3 + i] += gz * h
        w3 = packed_in[d, o_w3 + i]
        adj_h2_scratch[world, i] = (w3[0] * gz0 + w3[1] * gz1) * (1.0 - h * h)
    # layer 2: weight gradients one block (PACKED_WIDTH units) at a time, one add per element
    for ob in range(nb2):
        ga = _load_block(adj_h2_scratch, world, width * ob, h2n)
        adj_packed_world_out[world, o_b2 + ob] += ga
        for i in range(h1n):
            adj_packed_world_out[world, o_w2 + i * nb2 + ob] += ga * h1_scratch[world, i]
    # W2^T adj: four inputs at a time (independent chains), each summed over the units in order
    i = int(0)
    while i < h1n:
        s0 = float(0.0)
        s1 = float(0.0)
        s2 = float(0.0)
        s3 = float(0.0)
        for ob in range(nb2):
            ga = _load_block(adj_h2_scratch, world, width * ob, h2n)
            r = o_w2 + i * nb2 + ob
            b0 = packed_in[d, r]
            b1 = PackedBlock()
            b2 = PackedBlock()
            b3 = PackedBlock()
            if i + 1 < h1n:
                b1 = packed_in[d, r + nb2]
            if i + 2 < h1n:
                b2 = packed_in[d, r + 2 * nb2]
            if i + 3 < h1n:
                b3 = packed_in[d, r + 3 * nb2]
            for j in range(wp.static(PACKED_WIDTH)):
                s0 += b0[j] * ga[j]
                s1 += b1[j] * ga[j]
                s2 += b2[j] * ga[j]
                s3 += b3[j] * ga[j]
        for j in range(4):
            if i + j < h1n:
                h = h1_scratch[world, i + j]
                sj = s0
                if j == 1:
                    sj = s1
                elif j == 2:
                    sj = s2
                elif j == 3:
                    sj = s3
                adj_h1_scratch[world, i + j] = sj * (1.0 - h * h)
        i += 4
    # layer 1
    for ob in range(nb1):
        ga = _load_block(adj_h1_scratch, world, width * ob, h1n)
        adj_packed_world_out[world, o_b1 + ob] += ga
        for i in range(n_in):
            adj_packed_world_out[world, i * nb1 + ob] += ga * feat_scratch[row, i]
    g = FeatureVector()  # adjoint of the features (zero for the inputs a control-only policy ignores)
    for i in range(n_in):
        s = float(0.0)
        for ob in range(nb1):
            ga = _load_block(adj_h1_scratch, world, width * ob, h1n)
            blk = packed_in[d, i * nb1 + ob]
            for j in range(wp.static(PACKED_WIDTH)):
                s += blk[j] * ga[j]
        g[i] = s
    # features -> state: f = (q0, q1, 0.1 qd, 4 (x* - ee), 4 |x* - ee|, 4 l1, 4 l2)
    e = wp.vec2(feat_scratch[row, 4], feat_scratch[row, 5])
    dist = feat_scratch[row, 6]
    adj_e = wp.vec2(g[4] + g[6] * e[0] / dist, g[5] + g[6] * e[1] / dist)
    adj_ee = -POSITION_SCALE * adj_e
    l1 = morph_in[world, COL_L1]
    l2 = morph_in[world, COL_L2]
    c0 = wp.cos(q[0])
    s0 = wp.sin(q[0])
    c01 = wp.cos(q[0] + q[1])
    s01 = wp.sin(q[0] + q[1])
    adj_distal = adj_ee[0] * (-l2 * s01) + adj_ee[1] * (l2 * c01)  # d ee / d q1 (also part of d q0)
    adj_q0 = g[0] + adj_ee[0] * (-l1 * s0) + adj_ee[1] * (l1 * c0) + adj_distal
    adj_q_out[t, world] += wp.vec2(adj_q0, g[1] + adj_distal)
    adj_qd_out[t, world] += VELOCITY_SCALE * wp.vec2(g[2], g[3])
    adj_morph_out[world, COL_L1] += LENGTH_SCALE * g[7] + adj_ee[0] * c0 + adj_ee[1] * s0
    adj_morph_out[world, COL_L2] += LENGTH_SCALE * g[8] + adj_ee[0] * c01 + adj_ee[1] * s01


# ----------------------------------------------------------------------------------------
# Costs: task error and smooth signed-distance collision penalty
# ----------------------------------------------------------------------------------------


@wp.kernel
def task_cost(
    t: int,
    inv_horizon: float,
    morph_in: wp.array2d(dtype=float),
    target_in: wp.array(dtype=wp.vec2),
    q_in: wp.array2d(dtype=wp.vec2),
    task_out: wp.array(dtype=float),
):
    """task_out[world] += ||p_t - x*||^2 / T for the pose q_in[t]."""
    world = wp.tid()
    e = _end_effector(morph_in, world, q_in[t, world]) - target_in[world]
    wp.atomic_add(task_out, world, wp.dot(e, e) * inv_horizon)


@wp.func
def obstacle_sdf(obstacles: wp.array2d(dtype=float), k: int, p: wp.vec2):
    """Signed distance from point p to obstacle k (circle or rotated box), metres."""
    c = wp.vec2(obstacles[k, 1], obstacles[k, 2])
    d = p - c
    dist = float(0.0)
    if obstacles[k, 0] == float(OBSTACLE_CIRCLE):
        dist = wp.sqrt(wp.dot(d, d) + 1.0e-12) - obstacles[k, 3]
    else:
        ca = obstacles[k, 6]  # cos and sin of the box angle, precomputed by Scene.obstacle_array
        sa = obstacles[k, 7]
        lx = wp.abs(ca * d[0] + sa * d[1]) - obstacles[k, 3]
        ly = wp.abs(-sa * d[0] + ca * d[1]) - obstacles[k, 4]
        ox = wp.max(lx, 0.0)
        oy = wp.max(ly, 0.0)
        dist = wp.sqrt(ox * ox + oy * oy + 1.0e-12) - 1.0e-6 + wp.min(wp.max(lx, ly), 0.0)
    return dist


@wp.func
def smooth_hinge(v: float, smooth: float):
    """0 for v <= 0, v^2/(2s) on (0, s), v - s/2 beyond: C1, zero far from obstacles."""
    out = float(0.0)
    if v >= smooth:
        out = v - 0.5 * smooth
    elif v > 0.0:
        out = v * v / (2.0 * smooth)
    return out


@wp.func
def _distance_lower_bound(obstacles: wp.array2d(dtype=float), k: int, a: wp.vec2, b: wp.vec2, radius: float):
    """A lower bound of the capsule-obstacle distance (metres) from the obstacle's bounding circle
    (a box lies inside its circumcircle, so sdf(p) >= |p - c| - R), minus BOUND_SLACK so that it
    also bounds the float32 SDF and distance functions below. Cheap: one point-segment distance."""
    c = wp.vec2(obstacles[k, 1], obstacles[k, 2])
    bound = obstacles[k, 3]
    if obstacles[k, 0] != float(OBSTACLE_CIRCLE):
        bound = wp.sqrt(obstacles[k, 3] * obstacles[k, 3] + obstacles[k, 4] * obstacles[k, 4])
    ab = b - a
    s = wp.clamp(wp.dot(c - a, ab) / wp.max(wp.dot(ab, ab), 1.0e-12), 0.0, 1.0)
    d = c - (a + s * ab)
    return wp.sqrt(wp.dot(d, d) + 1.0e-12) - bound - radius - BOUND_SLACK


@wp.func
def _segment_penalty(obstacles: wp.array2d(dtype=float), k: int, a: wp.vec2, b: wp.vec2, radius: float, margin: float, smooth: float):
    """Line integral along a capsule's axis of smooth_hinge(margin - (sdf - radius)), metres^2.

    Every sample's hinge is exactly 0 when the capsule is farther than margin from the
    obstacle's bounding circle; the samples are then skipped (same result, value and gradient)."""
    acc = float(0.0)
    if _distance_lower_bound(obstacles, k, a, b, radius) < margin:
        for j in range(wp.static(PENALTY_SAMPLES)):
            s = float(j) / float(PENALTY_SAMPLES - 1)
            p = a + s * (b - a)
            acc += smooth_hinge(margin - (obstacle_sdf(obstacles, k, p) - radius), smooth)
    return acc * wp.length(b - a) / float(PENALTY_SAMPLES)


@wp.kernel
def collision_cost(
    t: int,
    weight: float,
    margin: float,
    smooth: float,
    morph_in: wp.array2d(dtype=float),
    obstacles_in: wp.array2d(dtype=float),
    q_in: wp.array2d(dtype=wp.vec2),
    coll_out: wp.array(dtype=float),
):
    """coll_out[world] += weight * penalty of both links against obstacle k at pose q_in[t]."""
    world, k = wp.tid()
    q = q_in[t, world]
    elbow = _elbow(morph_in, world, q)
    ee = _end_effector(morph_in, world, q)
    r = morph_in[world, COL_RADIUS]
    pen = _segment_penalty(obstacles_in, k, wp.vec2(0.0, 0.0), elbow, r, margin, smooth)
    pen += _segment_penalty(obstacles_in, k, elbow, ee, r, margin, smooth)
    wp.atomic_add(coll_out, world, weight * pen)


@wp.func
def segment_distance(obstacles: wp.array2d(dtype=float), k: int, a: wp.vec2, b: wp.vec2, radius: float):
    """Signed distance between a capsule (axis a-b) and obstacle k: exact for circles; for boxes
    a golden-section search of the convex function s -> sdf(a + s (b - a)) (~0.05 mm on a link)."""
    best = float(1.0e9)
    if obstacles[k, 0] == float(OBSTACLE_CIRCLE):
        c = wp.vec2(obstacles[k, 1], obstacles[k, 2])
        ab = b - a
        s = wp.clamp(wp.dot(c - a, ab) / wp.max(wp.dot(ab, ab), 1.0e-12), 0.0, 1.0)
        best = wp.length(c - (a + s * ab)) - obstacles[k, 3]
    else:
        lo = float(0.0)
        hi = float(1.0)
        x1 = hi - GOLDEN * (hi - lo)
        x2 = lo + GOLDEN * (hi - lo)
        f1 = obstacle_sdf(obstacles, k, a + x1 * (b - a))
        f2 = obstacle_sdf(obstacles, k, a + x2 * (b - a))
        for _ in range(METRIC_ITERATIONS):
            if f1 < f2:
                hi = x2
                x2 = x1
                f2 = f1
                x1 = hi - GOLDEN * (hi - lo)
                f1 = obstacle_sdf(obstacles, k, a + x1 * (b - a))
            else:
                lo = x1
                x1 = x2
                f1 = f2
                x2 = lo + GOLDEN * (hi - lo)
                f2 = obstacle_sdf(obstacles, k, a + x2 * (b - a))
        ends = wp.min(obstacle_sdf(obstacles, k, a), obstacle_sdf(obstacles, k, b))
        best = wp.min(wp.min(f1, f2), ends)
    return best - radius


@wp.func
def _distance_if_below(obstacles: wp.array2d(dtype=float), k: int, a: wp.vec2, b: wp.vec2, radius: float,
                       cutoff: float):
    """segment_distance, or 1e9 when the bounding-circle bound shows it is >= cutoff (skips the
    box's golden-section search where it cannot change a running minimum clipped at cutoff)."""
    out = float(1.0e9)
    if _distance_lower_bound(obstacles, k, a, b, radius) < cutoff:
        out = segment_distance(obstacles, k, a, b, radius)
    return out


@wp.kernel(enable_backward=False)
def pose_distance(
    morph_in: wp.array2d(dtype=float),
    obstacles_in: wp.array2d(dtype=float),
    q_in: wp.array(dtype=wp.vec2),
    dist_out: wp.array3d(dtype=float),
):
    """dist_out[world, k, link]: signed capsule-obstacle distance for one pose per world."""
    world, k = wp.tid()
    q = q_in[world]
    elbow = _elbow(morph_in, world, q)
    ee = _end_effector(morph_in, world, q)
    r = morph_in[world, COL_RADIUS]
    dist_out[world, k, 0] = segment_distance(obstacles_in, k, wp.vec2(0.0, 0.0), elbow, r)
    dist_out[world, k, 1] = segment_distance(obstacles_in, k, elbow, ee, r)


@wp.kernel(enable_backward=False)
def sum_world_gradients(
    offsets_in: wp.array(dtype=int),
    worlds_in: wp.array(dtype=int),
    block_of_in: wp.array(dtype=int),
    lane_of_in: wp.array(dtype=int),
    grad_world_in: wp.array2d(dtype=PackedBlock),
    grad_design_out: wp.array2d(dtype=wp.float64),
):
    """grad_design_out[d, p] (flat layout) = sum of the packed per-world gradient of flat
    parameter p (block block_of_in[p], lane lane_of_in[p]) over the worlds of design d
    (worlds_in[offsets_in[d]:offsets_in[d + 1]], ascending), in float64."""
    p, design = wp.tid()
    b = block_of_in[p]
    lane = lane_of_in[p]
    acc = wp.float64(0.0)
    for j in range(offsets_in[design], offsets_in[design + 1]):
        acc += wp.float64(grad_world_in[worlds_in[j], b][lane])
    grad_design_out[design, p] = acc


@wp.kernel(enable_backward=False)
def flag_nonfinite_rows(x_in: wp.array2d(dtype=wp.float64), bad_out: wp.array(dtype=wp.int32)):
    """bad_out[row] = 1 where any entry of the row is NaN or inf (bad_out zeroed before)."""
    row, col = wp.tid()
    if not wp.isfinite(x_in[row, col]):
        bad_out[row] = 1


@wp.kernel
def combine_loss(
    task_in: wp.array(dtype=float),
    coll_in: wp.array(dtype=float),
    lambda_coll: float,
    loss_out: wp.array(dtype=float),
):
    world = wp.tid()
    loss_out[world] = task_in[world] + lambda_coll * coll_in[world]


# ----------------------------------------------------------------------------------------
# Fused forward rollout: the evolutionary path (no tape, one launch per rollout)
# ----------------------------------------------------------------------------------------


@wp.kernel(enable_backward=False)
def fused_rollout(
    world_offset: int,
    horizon: int,
    dt: float,
    integrator: int,
    n_in: int,
    h1n: int,
    h2n: int,
    q0: wp.vec2,
    qd0: wp.vec2,
    coll_weight: float,
    margin: float,
    smooth: float,
    record: int,
    packed_in: wp.array2d(dtype=PackedBlock),
    design_of_world_in: wp.array(dtype=int),
    morph_in: wp.array2d(dtype=float),
    target_in: wp.array(dtype=wp.vec2),
    obstacles_in: wp.array2d(dtype=float),
    feat_scratch: wp.array2d(dtype=float),
    h1_scratch: wp.array2d(dtype=float),
    h2_scratch: wp.array2d(dtype=float),
    task_out: wp.array(dtype=float),
    coll_out: wp.array(dtype=float),
    final_error_out: wp.array(dtype=float),
    min_distance_out: wp.array(dtype=float),
    contact_steps_out: wp.array(dtype=int),
    ee_out: wp.array2d(dtype=wp.vec2),
    q_out: wp.array2d(dtype=wp.vec2),
):
    """Whole closed-loop rollout of one world; same math as the per-step kernels.

    ee_out / q_out (T+1, nworld) are written only when record != 0. world_offset lets several
    CPU threads each launch a slice of the worlds.
    """
    world = wp.tid() + world_offset
    d = design_of_world_in[world]
    target = target_in[world]
    r = morph_in[world, COL_RADIUS]
    nobs = obstacles_in.shape[0]
    q = q0
    qd = qd0
    task = float(0.0)
    coll = float(0.0)
    min_dist = float(1.0e9)
    contacts = int(0)
    inv_h = 1.0 / float(horizon)
    ee = _end_effector(morph_in, world, q)
    if record != 0:
        q_out[0, world] = q
        ee_out[0, world] = ee
    for t in range(horizon):
        _store_features(morph_in, world, q, qd, ee, target, feat_scratch, world)
        tau = _mlp(packed_in, d, n_in, h1n, h2n, feat_scratch, world, h1_scratch, h2_scratch, world,
                   morph_in[world, COL_TAU1], morph_in[world, COL_TAU2])
        s = _integrate_q(morph_in, world, q, qd, tau, dt, integrator)
        q = wp.vec2(s[0], s[1])
        qd = wp.vec2(s[2], s[3])
        elbow = _elbow(morph_in, world, q)
        ee = _end_effector_from(morph_in, world, q, elbow)
        e = ee - target
        task += wp.dot(e, e) * inv_h
        step_min = float(1.0e9)
        for k in range(nobs):
            pen = _segment_penalty(obstacles_in, k, wp.vec2(0.0, 0.0), elbow, r, margin, smooth)
            pen += _segment_penalty(obstacles_in, k, elbow, ee, r, margin, smooth)
            coll += coll_weight * pen
            # distances that cannot lower the running minimum nor be a contact (< 0) are skipped
            cutoff = wp.max(wp.min(min_dist, step_min), 0.0)
            step_min = wp.min(step_min, _distance_if_below(obstacles_in, k, wp.vec2(0.0, 0.0), elbow, r, cutoff))
            cutoff = wp.max(wp.min(min_dist, step_min), 0.0)
            step_min = wp.min(step_min, _distance_if_below(obstacles_in, k, elbow, ee, r, cutoff))
        min_dist = wp.min(min_dist, step_min)
        if step_min < 0.0:
            contacts += 1
        if record != 0:
            q_out[t + 1, world] = q
            ee_out[t + 1, world] = ee
    e_final = ee - target
    task_out[world] = task
    coll_out[world] = coll
    final_error_out[world] = wp.length(e_final)
    min_distance_out[world] = min_dist
    contact_steps_out[world] = contacts
