"""The policy: its features and the packed MLP, forward and its hand-written adjoint.

Warp differentiates loops that carry a variable wrongly unless it unrolls them (DESIGN.md), so
the MLP's adjoint is written by hand: ``mlp_backward`` recomputes nothing the forward stored
and back-propagates through the layers; ``features_adjoint`` continues through the features'
forward kinematics into q, qd and the link lengths. Weights are read in the packed layout of
``PolicySpec.packed_offsets`` (``PACKED_WIDTH`` output units per block), which reaches the
kernels as a ``PolicyLayout`` struct: the offsets are computed once, on the host.
"""

from __future__ import annotations

import warp as wp

from ..policy import LENGTH_SCALE, NUM_FEATURES, PACKED_WIDTH, POSITION_SCALE, VELOCITY_SCALE, PolicySpec
from ..rows import COL_L1, COL_L2
from .adjoints import kinematics_adjoint

PackedBlock = wp.types.vector(length=PACKED_WIDTH, dtype=float)  # one load: PACKED_WIDTH output units
FeatureVector = wp.types.vector(length=NUM_FEATURES, dtype=float)


@wp.struct
class PolicyLayout:
    """Sizes and block offsets of the packed layout (see PolicySpec.packed_offsets)."""

    n_in: int  # policy inputs (7 control-only, 9 co-design)
    h1: int  # first hidden width
    h2: int  # second hidden width
    nb1: int  # blocks per input row of W1^T (ceil(h1 / PACKED_WIDTH))
    nb2: int  # blocks per input row of W2^T
    o_b1: int  # first block of b1
    o_w2: int  # first block of W2^T
    o_b2: int  # first block of b2
    o_w3: int  # first of the h2 blocks (W3[0, i], W3[1, i], 0, ...)
    o_b3: int  # the block (b3[0], b3[1], 0, ...)


@wp.struct
class Policy:
    """The weights of every design, packed: (n_design, n_blocks) blocks, and their layout."""

    packed: wp.array2d(dtype=PackedBlock)
    layout: PolicyLayout


@wp.struct
class PolicyScratch:
    """Per-world rows recomputed at every step (nothing of the policy is stored per step)."""

    feat: wp.array2d(dtype=float)  # (nworld, NUM_FEATURES)
    h1: wp.array2d(dtype=float)  # (nworld, h1) activations
    h2: wp.array2d(dtype=float)  # (nworld, h2)
    adj_h1: wp.array2d(dtype=float)  # (nworld, h1) adjoints (gradient path only)
    adj_h2: wp.array2d(dtype=float)  # (nworld, h2)


def policy_layout(spec: PolicySpec) -> PolicyLayout:
    """The kernels' struct of PolicySpec.packed_offsets()."""
    layout = PolicyLayout()
    for name, value in spec.packed_offsets().items():
        setattr(layout, name, value)
    return layout


# ---- features -------------------------------------------------------------------------------
@wp.func
def feature_vector(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, ee: wp.vec2,
                   target: wp.vec2):
    """The NUM_FEATURES policy inputs of one world (policy.policy_features is the NumPy twin); ee = FK of q."""
    e = (target - ee) * POSITION_SCALE
    return FeatureVector(q[0], q[1], qd[0] * VELOCITY_SCALE, qd[1] * VELOCITY_SCALE, e[0], e[1],
                         wp.sqrt(e[0] * e[0] + e[1] * e[1] + 1.0e-8), morph[world, COL_L1] * LENGTH_SCALE,
                         morph[world, COL_L2] * LENGTH_SCALE)


@wp.func
def store_features(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, ee: wp.vec2,
                   target: wp.vec2, feat: wp.array2d(dtype=float), row: int):
    """feature_vector written to feat[row] (the gradient path reads it back)."""
    f = feature_vector(morph, world, q, qd, ee, target)
    for k in range(wp.static(NUM_FEATURES)):
        feat[row, k] = f[k]


@wp.func
def features_adjoint(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, feat: wp.array2d(dtype=float), row: int,
                     g: FeatureVector):
    """Back-propagate the features' adjoint g into (adj q, adj qd, adj l1, adj l2).

    f = (q0, q1, VELOCITY_SCALE qd, POSITION_SCALE (x* - ee), POSITION_SCALE |x* - ee|, LENGTH_SCALE l1, LENGTH_SCALE l2).
    """
    return features_adjoint_at(morph, world, q, wp.vec2(feat[row, 4], feat[row, 5]), feat[row, 6], g)


@wp.func
def features_adjoint_at(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, e: wp.vec2, dist: float,
                        g: FeatureVector):
    """features_adjoint given the features' scaled error e (features 4, 5) and its norm (feature 6)."""
    adj_e = wp.vec2(g[4] + g[6] * e[0] / dist, g[5] + g[6] * e[1] / dist)
    kin_q, kin_l1, kin_l2 = kinematics_adjoint(morph, world, q, wp.vec2(0.0, 0.0), -POSITION_SCALE * adj_e)
    adj_q = wp.vec2(g[0], g[1]) + kin_q
    adj_qd = VELOCITY_SCALE * wp.vec2(g[2], g[3])
    return adj_q, adj_qd, LENGTH_SCALE * g[7] + kin_l1, LENGTH_SCALE * g[8] + kin_l2


# ---- the MLP ----------------------------------------------------------------------------------
@wp.func
def activation(z: float):
    """tanh(z) as 1 - 2 / (exp(2z) + 1): within 2e-7 of tanh everywhere (float32), 2.5x cheaper
    than tanhf on the CPU. Used for every unit of the MLP, forward and (through 1 - y^2) backward."""
    return 1.0 - 2.0 / (wp.exp(2.0 * z) + 1.0)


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
def _dense_tanh(packed: wp.array2d(dtype=PackedBlock), design: int, w_block: int, b_block: int, n_in: int,
                n_out: int, nb: int, x: wp.array2d(dtype=float), x_row: int, y: wp.array2d(dtype=float), y_row: int):
    """y = tanh(W x + b) from the packed layout: each block holds PACKED_WIDTH output units of one
    input (nb blocks per input), and four block accumulators run as independent chains (32 units
    per pass over the inputs). Every unit is summed bias first, then inputs in order, as the flat
    formula reads."""
    w = wp.static(PACKED_WIDTH)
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
def mlp_forward(policy: Policy, design: int, feat: wp.array2d(dtype=float), feat_row: int,
                h1: wp.array2d(dtype=float), h2: wp.array2d(dtype=float), h_row: int, tau1: float, tau2: float):
    """Two tanh hidden layers, tanh-squashed torque outputs scaled to the limits (tau1, tau2)."""
    lay = policy.layout
    _dense_tanh(policy.packed, design, 0, lay.o_b1, lay.n_in, lay.h1, lay.nb1, feat, feat_row, h1, h_row)
    _dense_tanh(policy.packed, design, lay.o_w2, lay.o_b2, lay.h1, lay.h2, lay.nb2, h1, h_row, h2, h_row)
    z = policy.packed[design, lay.o_b3]
    for i in range(lay.h2):
        z += policy.packed[design, lay.o_w3 + i] * h2[h_row, i]
    return wp.vec2(tau1 * activation(z[0]), tau2 * activation(z[1]))


@wp.func
def mlp_backward(policy: Policy, design: int, world: int, scratch: PolicyScratch, tau: wp.vec2, adj_tau: wp.vec2,
                 tau1: float, tau2: float, adj_packed_world: wp.array2d(dtype=PackedBlock)):
    """Adjoint of mlp_forward (whose activations are in scratch, row world): accumulates the
    parameter gradients into adj_packed_world[world] (packed layout, vector adds, no atomics)
    and returns the adjoint of the features. Every element gets the same additions in the same
    order as a flat scalar version, and every transposed product sums its units in order."""
    lay = policy.layout
    packed = policy.packed
    width = wp.static(PACKED_WIDTH)
    h1n = lay.h1
    h2n = lay.h2
    y0 = tau[0] / tau1
    y1 = tau[1] / tau2
    gz0 = adj_tau[0] * tau1 * (1.0 - y0 * y0)
    gz1 = adj_tau[1] * tau2 * (1.0 - y1 * y1)
    gz = PackedBlock()
    gz[0] = gz0
    gz[1] = gz1
    adj_packed_world[world, lay.o_b3] += gz
    for i in range(h2n):
        h = scratch.h2[world, i]
        adj_packed_world[world, lay.o_w3 + i] += gz * h
        w3 = packed[design, lay.o_w3 + i]
        scratch.adj_h2[world, i] = (w3[0] * gz0 + w3[1] * gz1) * (1.0 - h * h)
    # layer 2: weight gradients one block (PACKED_WIDTH units) at a time, one add per element
    for ob in range(lay.nb2):
        ga = _load_block(scratch.adj_h2, world, width * ob, h2n)
        adj_packed_world[world, lay.o_b2 + ob] += ga
        for i in range(h1n):
            adj_packed_world[world, lay.o_w2 + i * lay.nb2 + ob] += ga * scratch.h1[world, i]
    # W2^T adj: four inputs at a time (independent chains), each summed over the units in order
    i = int(0)
    while i < h1n:
        s0 = float(0.0)
        s1 = float(0.0)
        s2 = float(0.0)
        s3 = float(0.0)
        for ob in range(lay.nb2):
            ga = _load_block(scratch.adj_h2, world, width * ob, h2n)
            r = lay.o_w2 + i * lay.nb2 + ob
            b0 = packed[design, r]
            b1 = PackedBlock()
            b2 = PackedBlock()
            b3 = PackedBlock()
            if i + 1 < h1n:
                b1 = packed[design, r + lay.nb2]
            if i + 2 < h1n:
                b2 = packed[design, r + 2 * lay.nb2]
            if i + 3 < h1n:
                b3 = packed[design, r + 3 * lay.nb2]
            for j in range(wp.static(PACKED_WIDTH)):
                s0 += b0[j] * ga[j]
                s1 += b1[j] * ga[j]
                s2 += b2[j] * ga[j]
                s3 += b3[j] * ga[j]
        for j in range(4):
            if i + j < h1n:
                h = scratch.h1[world, i + j]
                sj = s0
                if j == 1:
                    sj = s1
                elif j == 2:
                    sj = s2
                elif j == 3:
                    sj = s3
                scratch.adj_h1[world, i + j] = sj * (1.0 - h * h)
        i += 4
    # layer 1
    for ob in range(lay.nb1):
        ga = _load_block(scratch.adj_h1, world, width * ob, h1n)
        adj_packed_world[world, lay.o_b1 + ob] += ga
        for k in range(lay.n_in):
            adj_packed_world[world, k * lay.nb1 + ob] += ga * scratch.feat[world, k]
    g = FeatureVector()  # adjoint of the features (zero for the inputs a control-only policy ignores)
    for k in range(lay.n_in):
        s = float(0.0)
        for ob in range(lay.nb1):
            ga = _load_block(scratch.adj_h1, world, width * ob, h1n)
            blk = packed[design, k * lay.nb1 + ob]
            for j in range(wp.static(PACKED_WIDTH)):
                s += blk[j] * ga[j]
        g[k] = s
    return g
