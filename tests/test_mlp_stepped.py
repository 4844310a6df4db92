"""The MLP's stepped loops (kernels/mlp.py: native snippets that step their addresses and add
without atomics) give the bits of the indexed Warp loops they replaced, forward and backward.

The reference below is that indexed code as it stood: every unit summed bias first, then its
inputs in order; every weight gradient one add per element; every transposed product summed
block by block. One kernel runs either on the same inputs, so any difference is the new code's.
The weights are read in both layouts the toolkit uses (design-major on the CPU, block-major on
CUDA), for both input widths and for hidden widths that leave partial blocks (nb not a multiple
of 4), and the gradient buffer starts non-zero, so the accumulation (+=) is checked too. On CUDA
the weight gradients are the exception: there the compiler contracts the accumulation's multiply
and add into one instruction, so they are compared within a float32 tolerance.
"""

import numpy as np
import pytest
import warp as wp

import diffcodesign as dcd
from diffcodesign.kernels.mlp import (MAX_DEFERRED_STEPS, FeatureVector, PackedBlock, Policy, PolicyScratch,
                                      _accumulate_layer, _store_block, activation, mlp_backward, mlp_forward,
                                      policy_layout, steps_snippet)
from diffcodesign.policy import NUM_FEATURES, PACKED_WIDTH

N_WORLD = 48
CUDA_FUSED_ADD_RTOL = 1e-6  # of the largest gradient entry; float32's epsilon is 1.2e-7


# ---- the reference: the indexed loops as they were ------------------------------------------------
@wp.func
def _load_block(x: wp.array2d(dtype=float), row: int, first: int, n: int):
    """x[row, first:first + PACKED_WIDTH] as a block, zero beyond column n."""
    v = PackedBlock()
    for j in range(wp.static(PACKED_WIDTH)):
        if first + j < n:
            v[j] = x[row, first + j]
    return v


@wp.func
def _reference_dense_tanh(packed: wp.array2d(dtype=PackedBlock), design: int, w_block: int, b_block: int,
                          n_in: int, n_out: int, nb: int, x: wp.array2d(dtype=float), x_row: int,
                          y: wp.array2d(dtype=float), y_row: int):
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
def _reference_forward(policy: Policy, design: int, feat: wp.array2d(dtype=float), row: int,
                       h1: wp.array2d(dtype=float), h2: wp.array2d(dtype=float), tau1: float, tau2: float):
    lay = policy.layout
    _reference_dense_tanh(policy.packed, design, 0, lay.o_b1, lay.n_in, lay.h1, lay.nb1, feat, row, h1, row)
    _reference_dense_tanh(policy.packed, design, lay.o_w2, lay.o_b2, lay.h1, lay.h2, lay.nb2, h1, row, h2, row)
    z = policy.packed[design, lay.o_b3]
    for i in range(lay.h2):
        z += policy.packed[design, lay.o_w3 + i] * h2[row, i]
    return wp.vec2(tau1 * activation(z[0]), tau2 * activation(z[1]))


@wp.func
def _reference_backward(policy: Policy, design: int, world: int, scratch: PolicyScratch, tau: wp.vec2,
                        adj_tau: wp.vec2, tau1: float, tau2: float, adj_packed_world: wp.array2d(dtype=PackedBlock)):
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
    for ob in range(lay.nb2):
        ga = _load_block(scratch.adj_h2, world, width * ob, h2n)
        adj_packed_world[world, lay.o_b2 + ob] += ga
        for i in range(h1n):
            adj_packed_world[world, lay.o_w2 + i * lay.nb2 + ob] += ga * scratch.h1[world, i]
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
    for ob in range(lay.nb1):
        ga = _load_block(scratch.adj_h1, world, width * ob, h1n)
        adj_packed_world[world, lay.o_b1 + ob] += ga
        for k in range(lay.n_in):
            adj_packed_world[world, k * lay.nb1 + ob] += ga * scratch.feat[world, k]
    g = FeatureVector()
    for k in range(lay.n_in):
        s = float(0.0)
        for ob in range(lay.nb1):
            ga = _load_block(scratch.adj_h1, world, width * ob, h1n)
            blk = packed[design, k * lay.nb1 + ob]
            for j in range(wp.static(PACKED_WIDTH)):
                s += blk[j] * ga[j]
        g[k] = s
    return g


# ---- one forward and backward pass per world, through either implementation -----------------------
@wp.kernel(enable_backward=False)
def _policy_pass(reference: int, policy: Policy, feat_in: wp.array2d(dtype=float), adj_tau: wp.array(dtype=wp.vec2),
                 scratch: PolicyScratch, tau_out: wp.array(dtype=wp.vec2), g_out: wp.array(dtype=FeatureVector),
                 grad: wp.array2d(dtype=PackedBlock)):
    world = wp.tid()
    for k in range(wp.static(NUM_FEATURES)):
        scratch.feat[world, k] = feat_in[world, k]
    tau1 = 1.5
    tau2 = 0.75
    tau = wp.vec2()
    g = FeatureVector()
    if reference != 0:
        tau = _reference_forward(policy, world, scratch.feat, world, scratch.h1, scratch.h2, tau1, tau2)
        g = _reference_backward(policy, world, world, scratch, tau, adj_tau[world], tau1, tau2, grad)
    else:
        tau = mlp_forward(policy, world, scratch.feat, world, scratch.h1, scratch.h2, world, tau1, tau2)
        g = mlp_backward(policy, world, world, scratch, tau, adj_tau[world], tau1, tau2, grad)
    tau_out[world] = tau
    g_out[world] = g


def _packed(values: np.ndarray, block_major: bool, device) -> wp.array:
    """(n_design, n_blocks) PackedBlock array, design-major or a transposed view of a block-major buffer."""
    if block_major:
        return wp.array(np.ascontiguousarray(values.transpose(1, 0, 2)), dtype=PackedBlock, device=device).transpose()
    return wp.array(values, dtype=PackedBlock, device=device)


def _rows(values: np.ndarray, device) -> wp.array:
    return wp.array(values.astype(np.float32), dtype=float, device=device)


def _pass(spec, weights, feats, adj_tau, grad0, block_major, reference, device):
    policy = Policy()
    policy.packed = _packed(weights, block_major, device)
    policy.layout = policy_layout(spec)
    scratch = PolicyScratch()
    scratch.feat = _rows(np.zeros((N_WORLD, NUM_FEATURES)), device)
    h1, h2 = spec.hidden
    scratch.h1, scratch.adj_h1 = _rows(np.zeros((N_WORLD, h1)), device), _rows(np.zeros((N_WORLD, h1)), device)
    scratch.h2, scratch.adj_h2 = _rows(np.zeros((N_WORLD, h2)), device), _rows(np.zeros((N_WORLD, h2)), device)
    scratch.adj_z = _rows(np.zeros((N_WORLD, 2)), device)
    tau = wp.zeros(N_WORLD, dtype=wp.vec2, device=device)
    g = wp.zeros(N_WORLD, dtype=FeatureVector, device=device)
    grad = _packed(grad0, block_major, device)
    for _ in range(2):  # twice: the second pass adds onto the first's gradients
        wp.launch(_policy_pass, dim=N_WORLD, device=device,
                  inputs=[int(reference), policy, _rows(feats, device), wp.array(adj_tau, dtype=wp.vec2, device=device),
                          scratch, tau, g, grad])
    return {"tau": tau.numpy(), "g": g.numpy(), "grad": grad.numpy(), "h1": scratch.h1.numpy(),
            "h2": scratch.h2.numpy(), "adj_h1": scratch.adj_h1.numpy(), "adj_h2": scratch.adj_h2.numpy()}


def _inputs(spec, seed, with_nan):
    rng = np.random.default_rng(seed)
    n_blocks = spec.packed_offsets()["o_b3"] + 1
    index = spec.packed_index()
    flat = rng.standard_normal((N_WORLD, spec.n_params)).astype(np.float32) * 0.6
    if with_nan:
        flat[3, 5] = np.nan
        flat[7, -1] = np.inf
    weights = np.where(index[None] >= 0, flat[:, np.maximum(index, 0)], 0.0).astype(np.float32)
    assert weights.shape == (N_WORLD, n_blocks, PACKED_WIDTH)
    feats = rng.standard_normal((N_WORLD, NUM_FEATURES)).astype(np.float32)
    adj_tau = rng.standard_normal((N_WORLD, 2)).astype(np.float32)
    grad0 = rng.standard_normal(weights.shape).astype(np.float32)
    return weights, feats, adj_tau, grad0


DEVICES = ["cpu", pytest.param("cuda:0", marks=pytest.mark.gpu)]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("n_inputs,hidden", [(7, (32, 32)), (9, (32, 32)), (9, (20, 13)), (7, (40, 72))])
@pytest.mark.parametrize("block_major", [False, True])
def test_stepped_mlp_gives_the_indexed_loops_bits(device, n_inputs, hidden, block_major):
    spec = dcd.PolicySpec(n_inputs=n_inputs, hidden=hidden)
    inputs = _inputs(spec, seed=n_inputs + sum(hidden), with_nan=False)
    ours = _pass(spec, *inputs, block_major, reference=False, device=device)
    ref = _pass(spec, *inputs, block_major, reference=True, device=device)
    for key in ref:
        assert np.all(np.isfinite(ref[key])), key
        if key == "grad" and device.startswith("cuda"):
            # CUDA's compiler fuses the new accumulation's multiply and add (one rounding instead
            # of the reference's two): elements differ by about an ulp of the products they add
            scale = np.abs(ref[key]).max()
            np.testing.assert_allclose(ours[key], ref[key], rtol=0, atol=CUDA_FUSED_ADD_RTOL * scale, err_msg=key)
        else:
            np.testing.assert_array_equal(ours[key].view(np.uint32), ref[key].view(np.uint32), err_msg=key)


def test_stepped_mlp_carries_nan_and_inf_as_the_indexed_loops_do():
    spec = dcd.PolicySpec(n_inputs=9, hidden=(32, 32))
    inputs = _inputs(spec, seed=1, with_nan=True)
    ours = _pass(spec, *inputs, False, reference=False, device="cpu")
    ref = _pass(spec, *inputs, False, reference=True, device="cpu")
    assert np.isnan(ref["grad"][3]).any() and np.isnan(ref["g"][3]).any()  # the NaN weight reaches world 3's adjoints
    for key in ref:
        np.testing.assert_array_equal(np.isnan(ours[key]), np.isnan(ref[key]), err_msg=key)
        finite = np.isfinite(ref[key])
        np.testing.assert_array_equal(ours[key][finite], ref[key][finite], err_msg=key)



# ---- the group's parameter gradients, added in parts of a block -----------------------------------
@wp.func_native(steps_snippet(4))
def _accumulate_4(adj: wp.array2d(dtype=PackedBlock), world: int, first: int, bias: int, nb: int, n_in: int,
                  x: wp.array2d(dtype=float), g: wp.array2d(dtype=float), n_g: int, first_row: int, row_step: int,
                  m: int):
    ...


@wp.func_native(steps_snippet(8))
def _accumulate_8(adj: wp.array2d(dtype=PackedBlock), world: int, first: int, bias: int, nb: int, n_in: int,
                  x: wp.array2d(dtype=float), g: wp.array2d(dtype=float), n_g: int, first_row: int, row_step: int,
                  m: int):
    ...


@wp.kernel
def _add_group(adj_default: wp.array2d(dtype=PackedBlock), adj_4: wp.array2d(dtype=PackedBlock),
               adj_8: wp.array2d(dtype=PackedBlock), x: wp.array2d(dtype=float), g: wp.array2d(dtype=float),
               nb: int, n_in: int, n_g: int, m: int):
    world = wp.tid()
    rows = adj_default.shape[0]
    _accumulate_layer(adj_default, world, 0, nb * n_in, nb, n_in, x, g, n_g, world, rows, m)
    _accumulate_4(adj_4, world, 0, nb * n_in, nb, n_in, x, g, n_g, world, rows, m)
    _accumulate_8(adj_8, world, 0, nb * n_in, nb, n_in, x, g, n_g, world, rows, m)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("nb,n_in,n_g,m", [(4, 9, 32, MAX_DEFERRED_STEPS), (1, 32, 2, 3), (5, 7, 33, 1), (3, 20, 20, 6)])
def test_a_group_added_in_parts_of_a_block_keeps_its_bits(device, nb, n_in, n_g, m):
    """steps_snippet(part): the W x + b gradients of a group of m steps, added in passes of part
    floats of each block, are the bits of whole blocks (the default, GRADIENT_PART, among them)."""
    rng = np.random.default_rng(nb * 100 + m)
    n = 24
    adj0 = rng.standard_normal((n, nb * n_in + nb, PACKED_WIDTH)).astype(np.float32)
    x = wp.array(rng.standard_normal((n * m, n_in)).astype(np.float32), device=device)
    g = wp.array(rng.standard_normal((n * m, n_g)).astype(np.float32), device=device)
    adjs = [wp.array(adj0, dtype=PackedBlock, device=device) for _ in range(3)]
    wp.launch(_add_group, dim=n, inputs=[*adjs, x, g, nb, n_in, n_g, m], device=device)
    default, by_4, by_8 = (a.numpy() for a in adjs)
    assert not np.array_equal(default, adj0)  # the group was added
    for name, ours in (("parts of 4", by_4), ("parts of 8", by_8)):
        np.testing.assert_array_equal(ours.view(np.uint32), default.view(np.uint32), err_msg=name)


@pytest.mark.parametrize("part", [0, 2, 6, 16])
def test_a_part_that_does_not_divide_a_block_is_refused(part):
    with pytest.raises(ValueError, match=f"part={part}"):
        steps_snippet(part)
