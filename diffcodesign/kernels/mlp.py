"""The policy: its features and the packed MLP, forward and its hand-written adjoint.

Warp differentiates loops that carry a variable wrongly unless it unrolls them (docs/architecture.md), so
the MLP's adjoint is written by hand: ``mlp_backward`` recomputes nothing the forward stored
and back-propagates through the layers; ``features_adjoint`` continues through the features'
forward kinematics into q, qd and the link lengths. Weights are read in the packed layout of
``PolicySpec.packed_offsets`` (``PACKED_WIDTH`` output units per block), which reaches the
kernels as a ``PolicyLayout`` struct: the offsets are computed once, on the host.

The loops over a layer's inputs are native snippets (``_accumulate``, ``_accumulate_layer``,
``_transposed_sums``) that step their addresses. Warp's indexing wraps negative indices and
multiplies by the strides at every access, and on the CPU that index arithmetic cost more than
the products. The snippets apply the same ``wp::mul`` and ``wp::add`` to the same elements in
the same order, so the results keep their bits (tests/test_mlp_stepped.py runs them against the
indexed loops). They add into the world's own gradient row with plain reads and writes: Warp
turns ``+=`` on an array element into an atomic add, one per float on CUDA.

The adjoint comes in two parts: ``mlp_adjoints`` (the layers' adjoints, left in a scratch row)
and ``accumulate_parameter_gradients`` (their outer products added into the gradient row).
The fused gradient runs the second once for a group of up to ``MAX_DEFERRED_STEPS`` reverse
steps, each step in its own scratch row. The 5.5 kB row is then read and written once a group,
not once a step, and every element still gets its additions in the order of the sweep.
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
    """Rows of features, activations and adjoints recomputed at every step. Row `world` serves
    the forward paths; the fused gradient also holds the rows of its last few reverse steps,
    whose parameter gradients it adds at once (accumulate_parameter_gradients)."""

    feat: wp.array2d(dtype=float)  # (rows, NUM_FEATURES)
    h1: wp.array2d(dtype=float)  # (rows, h1) activations
    h2: wp.array2d(dtype=float)  # (rows, h2)
    adj_h1: wp.array2d(dtype=float)  # (rows, h1) adjoints (gradient path only)
    adj_h2: wp.array2d(dtype=float)  # (rows, h2)
    adj_z: wp.array2d(dtype=float)  # (rows, 2) adjoint of the output layer's pre-activation
    deferred: int  # the fused gradient's steps a group (its rows: world + k row_step, k < deferred)
    row_step: int  # rows between a world's rows (the number of worlds)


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


Accumulators = wp.types.matrix(shape=(4, PACKED_WIDTH), dtype=float)  # four blocks of output units


def _floats_io(vec: str, read: str, write: str, width: int) -> str:
    """C++ for a vector type `vec` of `width` floats and its `read`(address) and `write`(address,
    value): on CUDA in 128-bit loads and stores (the address is a multiple of 16 B), on the CPU as
    one copy."""
    return """
typedef wp::vec_t<%(width)d, float> %(vec)s;
auto %(read)s = [](const char* p) {
    %(vec)s b;
#if defined(__CUDA_ARCH__)
    const float4* v = reinterpret_cast<const float4*>(p);
    for (int q = 0; q < %(width)d / 4; ++q) {
        const float4 f = v[q];
        b.c[4 * q] = f.x; b.c[4 * q + 1] = f.y; b.c[4 * q + 2] = f.z; b.c[4 * q + 3] = f.w;
    }
#else
    b = *reinterpret_cast<const %(vec)s*>(p);
#endif
    return b;
};
auto %(write)s = [](char* p, const %(vec)s& b) {
#if defined(__CUDA_ARCH__)
    float4* v = reinterpret_cast<float4*>(p);
    for (int q = 0; q < %(width)d / 4; ++q)
        v[q] = make_float4(b.c[4 * q], b.c[4 * q + 1], b.c[4 * q + 2], b.c[4 * q + 3]);
#else
    *reinterpret_cast<%(vec)s*>(p) = b;
#endif
};
""" % {"vec": vec, "read": read, "write": write, "width": width}


# A packed block (32 B; every block of Warp's allocations starts at a multiple of 32 B)
_BLOCK_CODE = _floats_io("block_t", "read_block", "write_block", PACKED_WIDTH) + """
// The address of block (row, col) of a packed (rows, blocks) array, in bytes, for any strides.
auto block_address = [](const wp::array_t<block_t>& a, int row, int col) {
    return (char*)a.data + (long long)row * a.strides[0] + (long long)col * a.strides[1];
};
"""
assert PACKED_WIDTH % 4 == 0  # the CUDA loads above move four floats at a time


_ACCUMULATE_SNIPPET = _BLOCK_CODE + """
// acc[k] += W[input i, block first + k] * x[i], i = 0 .. n_in - 1 in order: the same wp::mul and
// wp::add per element as the indexed Warp loop, with the addresses stepped instead of recomputed
// (Warp's indexing wraps negative indices and multiplies by the strides at every access).
const char* w = block_address(packed, design, first);
const long long block_stride = packed.strides[1];
const long long input_stride = nb * block_stride;
const char* xp = (const char*)x.data + (long long)x_row * x.strides[0];
const long long x_stride = x.strides[1];
block_t a0, a1, a2, a3;
for (int j = 0; j < %d; ++j) {
    a0.c[j] = acc.data[0][j]; a1.c[j] = acc.data[1][j]; a2.c[j] = acc.data[2][j]; a3.c[j] = acc.data[3][j];
}
if (count == 4) {
    for (int i = 0; i < n_in; ++i) {
        const float xi = *(const float*)(xp + i * x_stride);
        const char* wi = w + i * input_stride;
        a0 = wp::add(a0, wp::mul(read_block(wi), xi));
        a1 = wp::add(a1, wp::mul(read_block(wi + block_stride), xi));
        a2 = wp::add(a2, wp::mul(read_block(wi + 2 * block_stride), xi));
        a3 = wp::add(a3, wp::mul(read_block(wi + 3 * block_stride), xi));
    }
} else {
    for (int i = 0; i < n_in; ++i) {
        const float xi = *(const float*)(xp + i * x_stride);
        const char* wi = w + i * input_stride;
        a0 = wp::add(a0, wp::mul(read_block(wi), xi));
        if (count > 1) a1 = wp::add(a1, wp::mul(read_block(wi + block_stride), xi));
        if (count > 2) a2 = wp::add(a2, wp::mul(read_block(wi + 2 * block_stride), xi));
    }
}
auto result = acc;
for (int j = 0; j < %d; ++j) {
    result.data[0][j] = a0.c[j]; result.data[1][j] = a1.c[j]; result.data[2][j] = a2.c[j]; result.data[3][j] = a3.c[j];
}
return result;
""" % (PACKED_WIDTH, PACKED_WIDTH)


@wp.func_native(_ACCUMULATE_SNIPPET)
def _accumulate(packed: wp.array2d(dtype=PackedBlock), design: int, first: int, count: int, nb: int, n_in: int,
                x: wp.array2d(dtype=float), x_row: int, acc: Accumulators) -> Accumulators:
    """acc[k] (k < count <= 4) plus the inputs' products with the weight blocks first + k of every input."""
    ...


@wp.func
def _dense_tanh(packed: wp.array2d(dtype=PackedBlock), design: int, w_block: int, b_block: int, n_in: int,
                n_out: int, nb: int, x: wp.array2d(dtype=float), x_row: int, y: wp.array2d(dtype=float), y_row: int):
    """y = tanh(W x + b) from the packed layout: each block holds PACKED_WIDTH output units of one
    input (nb blocks per input), and four block accumulators run as independent chains (32 units
    per pass over the inputs). Every unit is summed bias first, then inputs in order, as the flat
    formula reads."""
    w = wp.static(PACKED_WIDTH)
    ob = int(0)
    while ob < nb:
        count = wp.min(4, nb - ob)
        acc = Accumulators()
        for k in range(4):
            if k < count:
                acc[k] = packed[design, b_block + ob + k]
        acc = _accumulate(packed, design, w_block + ob, count, nb, n_in, x, x_row, acc)
        for k in range(4):
            if k < count:
                _store_block(y, y_row, w * (ob + k), n_out, acc[k])
        ob += 4


@wp.func
def mlp_forward(policy: Policy, design: int, feat: wp.array2d(dtype=float), feat_row: int,
                h1: wp.array2d(dtype=float), h2: wp.array2d(dtype=float), h_row: int, tau1: float, tau2: float):
    """Two tanh hidden layers, tanh-squashed torque outputs scaled to the limits (tau1, tau2)."""
    lay = policy.layout
    _dense_tanh(policy.packed, design, 0, lay.o_b1, lay.n_in, lay.h1, lay.nb1, feat, feat_row, h1, h_row)
    _dense_tanh(policy.packed, design, lay.o_w2, lay.o_b2, lay.h1, lay.h2, lay.nb2, h1, h_row, h2, h_row)
    acc = Accumulators()
    acc[0] = policy.packed[design, lay.o_b3]
    acc = _accumulate(policy.packed, design, lay.o_w3, 1, 1, lay.h2, h2, h_row, acc)  # one block per h2 unit
    z = acc[0]
    return wp.vec2(tau1 * activation(z[0]), tau2 * activation(z[1]))


_TRANSPOSED_SNIPPET = _BLOCK_CODE + """
// s_k = sum over blocks ob < nb, then units j, of W[first + k nb + ob][j] * g[x_row, ob * width + j]
// (zero beyond column n_g) for rows k < 4 (zero rows from `rows` on): four independent chains,
// each summed in that order with wp::mul and wp::add, as the indexed Warp loop does.
const int width = %d;
const char* w = block_address(packed, design, first);
const long long block_stride = packed.strides[1];
const long long row_stride = nb * block_stride;
const char* gp = (const char*)g.data + (long long)g_row * g.strides[0];
const long long g_stride = g.strides[1];
float s0 = 0.0f, s1 = 0.0f, s2 = 0.0f, s3 = 0.0f;
const block_t zero = block_t();
for (int ob = 0; ob < nb; ++ob) {
    block_t ga;
    for (int j = 0; j < width; ++j)
        ga.c[j] = ob * width + j < n_g ? *(const float*)(gp + (ob * width + j) * g_stride) : 0.0f;
    const block_t b0 = read_block(w + ob * block_stride);
    const block_t b1 = rows > 1 ? read_block(w + row_stride + ob * block_stride) : zero;
    const block_t b2 = rows > 2 ? read_block(w + 2 * row_stride + ob * block_stride) : zero;
    const block_t b3 = rows > 3 ? read_block(w + 3 * row_stride + ob * block_stride) : zero;
    for (int j = 0; j < width; ++j) {
        s0 = wp::add(s0, wp::mul(b0.c[j], ga.c[j]));
        s1 = wp::add(s1, wp::mul(b1.c[j], ga.c[j]));
        s2 = wp::add(s2, wp::mul(b2.c[j], ga.c[j]));
        s3 = wp::add(s3, wp::mul(b3.c[j], ga.c[j]));
    }
}
return wp::vec4(s0, s1, s2, s3);
""" % PACKED_WIDTH


@wp.func_native(_TRANSPOSED_SNIPPET)
def _transposed_sums(packed: wp.array2d(dtype=PackedBlock), design: int, first: int, nb: int, rows: int,
                     g: wp.array2d(dtype=float), g_row: int, n_g: int) -> wp.vec4:
    """(W^T g) for the up to four input rows first, first + nb, ... of the packed layout (rows of
    them; the others read as zero): each unit's product summed block by block, in order."""
    ...


MAX_DEFERRED_STEPS = 8  # reverse steps whose parameter gradients are added in one pass

GRADIENT_PART = PACKED_WIDTH  # floats of a block a pass of _accumulate_layer adds (a divisor of the width)


def steps_snippet(part: int) -> str:
    """_accumulate_layer's code, adding each block in passes of `part` floats: the group holds
    MAX_DEFERRED_STEPS x part adjoints at a time, so a narrower part needs fewer registers and
    reads the inputs x once a pass. Every element gets the same additions in the same order
    whatever the part."""
    if part <= 0 or part % 4 or PACKED_WIDTH % part:
        raise ValueError(f"part={part}: expected a multiple of 4 dividing PACKED_WIDTH={PACKED_WIDTH}")
    # a part starts at a multiple of 16 B: a block's start plus a multiple of 4 floats
    return _BLOCK_CODE + _floats_io("part_t", "read_part", "write_part", part) + """
// For every block ob < nb of a layer: adj[world, bias + ob] += g_s, then for every input i < n_in
// adj[world, first + ob + i * nb] += g_s * x[row_s, i], for the steps s = 0 .. m - 1 in that order
// (row_s = first_row + s * row_step; g_s = g[row_s, ob * width ...], zero beyond column n_g).
// Each element gets the additions, wp::mul and wp::add, that m single steps would give it, in
// the same order; its row is read and written once. The row is the world's own: no atomics
// (Warp's += on an array element is an atomic add on CUDA).
const int width = %(width)d;
const long long g_row_stride = (long long)row_step * g.strides[0];
const long long x_row_stride = (long long)row_step * x.strides[0];
const char* g0 = (const char*)g.data + (long long)first_row * g.strides[0];
const char* x0 = (const char*)x.data + (long long)first_row * x.strides[0];
const long long input_stride = nb * adj.strides[1];
// The step loops run to the constant maximum (guarded by m), so that the compiler can keep the
// group's parts gs in registers instead of an indexed array in local memory on CUDA.
for (int ob = 0; ob < nb; ++ob) {
    for (int h = 0; h < width; h += %(part)d) {
        part_t gs[%(steps)d];
#pragma unroll
        for (int k = 0; k < %(steps)d; ++k) {
            if (k < m) {
                const char* gp = g0 + k * g_row_stride;
                for (int j = 0; j < %(part)d; ++j) {
                    const int col = ob * width + h + j;
                    gs[k].c[j] = col < n_g ? *(const float*)(gp + col * g.strides[1]) : 0.0f;
                }
            }
        }
        char* dst = block_address(adj, world, bias + ob) + h * sizeof(float);
        part_t acc = read_part(dst);
#pragma unroll
        for (int k = 0; k < %(steps)d; ++k)
            if (k < m) acc = wp::add(acc, gs[k]);
        write_part(dst, acc);
        char* a = block_address(adj, world, first + ob) + h * sizeof(float);
        for (int i = 0; i < n_in; ++i) {
            char* d = a + i * input_stride;
            acc = read_part(d);
            const char* xp = x0 + i * x.strides[1];
#pragma unroll
            for (int k = 0; k < %(steps)d; ++k)
                if (k < m) acc = wp::add(acc, wp::mul(gs[k], *(const float*)(xp + k * x_row_stride)));
            write_part(d, acc);
        }
    }
}
""" % {"width": PACKED_WIDTH, "steps": MAX_DEFERRED_STEPS, "part": part}


@wp.func_native(steps_snippet(GRADIENT_PART))
def _accumulate_layer(adj: wp.array2d(dtype=PackedBlock), world: int, first: int, bias: int, nb: int, n_in: int,
                      x: wp.array2d(dtype=float), g: wp.array2d(dtype=float), n_g: int, first_row: int,
                      row_step: int, m: int):
    """One layer's parameter gradients of m steps (m <= MAX_DEFERRED_STEPS) added into row world."""
    ...


@wp.func
def accumulate_parameter_gradients(layout: PolicyLayout, scratch: PolicyScratch, first_row: int, row_step: int,
                                   m: int, world: int, adj_packed_world: wp.array2d(dtype=PackedBlock)):
    """Add the parameter gradients of m steps, whose activations and adjoints (mlp_adjoints) are in
    the scratch rows first_row + s row_step (s = 0 .. m - 1, in the order of the sweep), into
    adj_packed_world[world]: each element gets those steps' additions in that order."""
    lay = layout
    _accumulate_layer(adj_packed_world, world, lay.o_w3, lay.o_b3, 1, lay.h2, scratch.h2, scratch.adj_z, 2,
                      first_row, row_step, m)  # one block per h2 unit
    _accumulate_layer(adj_packed_world, world, lay.o_w2, lay.o_b2, lay.nb2, lay.h1, scratch.h1, scratch.adj_h2,
                      lay.h2, first_row, row_step, m)
    _accumulate_layer(adj_packed_world, world, 0, lay.o_b1, lay.nb1, lay.n_in, scratch.feat, scratch.adj_h1,
                      lay.h1, first_row, row_step, m)


@wp.func
def mlp_adjoints(policy: Policy, design: int, scratch: PolicyScratch, row: int, tau: wp.vec2, adj_tau: wp.vec2,
                 tau1: float, tau2: float):
    """Adjoint of mlp_forward, whose activations are in scratch row `row`: leaves the adjoints of
    the layers' pre-activations in that row (adj_z, adj_h2, adj_h1; the parameter gradients
    follow from them, accumulate_parameter_gradients) and returns the adjoint of the features.
    Every transposed product sums its units in order."""
    lay = policy.layout
    packed = policy.packed
    h1n = lay.h1
    h2n = lay.h2
    y0 = tau[0] / tau1
    y1 = tau[1] / tau2
    gz0 = adj_tau[0] * tau1 * (1.0 - y0 * y0)
    gz1 = adj_tau[1] * tau2 * (1.0 - y1 * y1)
    scratch.adj_z[row, 0] = gz0
    scratch.adj_z[row, 1] = gz1
    for i in range(h2n):
        h = scratch.h2[row, i]
        w3 = packed[design, lay.o_w3 + i]
        scratch.adj_h2[row, i] = (w3[0] * gz0 + w3[1] * gz1) * (1.0 - h * h)
    # W2^T adj: four inputs at a time (independent chains), each summed over the units in order
    i = int(0)
    while i < h1n:
        s = _transposed_sums(packed, design, lay.o_w2 + i * lay.nb2, lay.nb2, wp.min(4, h1n - i), scratch.adj_h2,
                             row, h2n)
        for j in range(4):
            if i + j < h1n:
                h = scratch.h1[row, i + j]
                scratch.adj_h1[row, i + j] = s[j] * (1.0 - h * h)
        i += 4
    g = FeatureVector()  # adjoint of the features (zero for the inputs a control-only policy ignores)
    k = int(0)
    while k < lay.n_in:
        s = _transposed_sums(packed, design, k * lay.nb1, lay.nb1, wp.min(4, lay.n_in - k), scratch.adj_h1, row,
                             h1n)
        for j in range(4):
            if k + j < lay.n_in:
                g[k + j] = s[j]
        k += 4
    return g


@wp.func
def mlp_backward(policy: Policy, design: int, world: int, scratch: PolicyScratch, tau: wp.vec2, adj_tau: wp.vec2,
                 tau1: float, tau2: float, adj_packed_world: wp.array2d(dtype=PackedBlock)):
    """Adjoint of mlp_forward (whose activations are in scratch, row world): adds the parameter
    gradients into adj_packed_world[world] (packed layout, no atomics) and returns the adjoint of
    the features. Every element gets the same additions in the same order as a flat scalar
    version, and every transposed product sums its units in order."""
    g = mlp_adjoints(policy, design, scratch, world, tau, adj_tau, tau1, tau2)
    accumulate_parameter_gradients(policy.layout, scratch, world, 0, 1, world, adj_packed_world)
    return g
