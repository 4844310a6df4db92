"""The fused forward rollout and the fused gradient with several lanes per world
(``forward_kernel="lanes"``, ``gradient_kernel="lanes"``; what ``"auto"`` runs on a GPU that
the one-thread-per-world kernels cannot fill, engine/layout.py).

``fused_rollout`` (fused.py) runs one world per thread: its MLP re-reads ~1.4 k weights
from memory at every step, and on an H100 it needs 255 registers a thread (12.5 % occupancy).
Here ``LANES`` threads share one world. Lane j owns hidden unit j of both layers and keeps
its weights in registers for the whole rollout: a row of W1, a row of W2 and its column of
W3. The activations pass between lanes through two rows of shared memory. The arm's dynamics
are the same instructions on every lane. The costs are spread over the lanes: the penalty's
(link, obstacle, sample) terms and the distance metric's (link, obstacle) pairs. Each lane's
share of a pose's costs rides in the first layer's row of the next step, (h1, penalty,
distance), and is reduced after that row's barrier, so a step has two barriers, not three.
The costs are the same and are summed in the same order, so the results are the same bits
(Warp's CPU device), and the distance cutoff still uses the minimum through the step before.
Lane 0 writes the results. A block holds ``worlds_per_block`` worlds, and each world uses its
own slice of the shared rows.

Summation order: every unit sums bias first and then its inputs in order, as ``mlp_forward``
does. The torque sums the products W3[:, i] h2[i] in order, each product rounded before it
is added, where ``mlp_forward`` may fuse them into FMAs. The penalty sums its terms per lane,
then over the lanes. The minimum distance and the contact count are exact: the same distances,
and the cutoff skips only those that cannot matter. Losses therefore agree with
``fused_rollout`` to float32 rounding. On CUDA the closed loop amplifies that over 200 steps.
tests/test_lanes.py checks this on Warp's CPU device and tests/test_gpu.py on CUDA.

The penalty's and the metric's terms are spread over the lanes, so that a lane does not repeat
them all. On an H100 the forward is 1.9x ``fused_rollout`` at 5184 distinct designs (1.25e8
against 6.64e7 world-steps/s) and 0.64x at 2^18 (1.50e8 against 2.34e8): with few worlds the
thread kernel leaves most SMs idle (255 registers: one 256-thread block an SM, 21 blocks at
5184), with many every lane repeats the arm's dynamics (docs/performance.md).

The gradient (``gradient_kernel``) is ``fused_gradient`` on the same lanes. It has the same
checkpoints, dynamics and costs, repeated on every lane, and the MLP's adjoint is spread over
the lanes. Each lane also holds the W2 and W1 columns that the transposed products need, and
its unit's gradient, which is written to the per-world buffer once at the end. Every sum runs
in ``fused_gradient``'s order: bit-identical on Warp's CPU device. On an H100 it is 9.2x
``fused_gradient`` at a gradient solver's 648 distinct designs (1.27e7 against 1.39e6
world-steps/s: one world's latency sets the time there) and 0.62x at 2^16-2^18 worlds.

Warp runs the lanes of a CPU block as cooperative fibers only while
``wp.config.enable_cpu_blocks`` is set. Without it a CPU block has a single lane and the
results would be wrong, so the launch functions set it for their launch.
"""

from __future__ import annotations

import contextlib
import functools
import threading
from typing import Any

import warp as wp

from ..policy import NUM_FEATURES, PACKED_WIDTH
from .closed_loop_step import (advance, advance_adjoint, checkpoint_state, cost_seeds, hold_state, keep_end_state,
                               keep_state, no_costs_yet, reverse_step_start, start_state, state_of, task_and_penalty,
                               with_terminal, world_constants)
from .dynamics import elbow, end_effector, end_effector_from
from .geometry import PENALTY_SAMPLES, distance_if_below, penalty_term
from .fused import store_design_gradient, store_rollout_outputs
from .launch_structs import GradientOutputs, LossSeeds, RolloutOutputs, RolloutParams, SegmentStates, Worlds
from .mlp import FeatureVector, PackedBlock, Policy, PolicyLayout, activation, feature_vector, features_adjoint_at

LANES = 32  # threads per world, one per hidden unit: policies whose hidden widths are at most this
# Worlds a block: on an H100, 1, 2 and 4 timed within the spread of repeated runs for both
# kernels; the results are the same bits whatever the count (tests/test_lanes.py).
ROLLOUT_WORLDS_PER_BLOCK = 2
GRADIENT_WORLDS_PER_BLOCK = 2
HiddenRow = wp.types.vector(length=LANES, dtype=float)
_cpu_blocks_lock = threading.Lock()


def supports(hidden: tuple[int, ...]) -> bool:
    """Whether a policy with these hidden widths fits the lanes kernel (one lane per unit)."""
    return len(hidden) == 2 and max(hidden) <= LANES


@wp.func
def _link(index: int, elbow_pos: wp.vec2, ee: wp.vec2):
    """The ends of link index (0: base-elbow, 1: elbow-tip)."""
    a = wp.vec2(0.0, 0.0)
    b = elbow_pos
    if index == 1:
        a = elbow_pos
        b = ee
    return a, b


@wp.func
def _lane_world(tid: int, n_world: int, worlds_per_block: int):
    """(lane, wslot, world, real) of thread tid: its lane, its world's slot in the block (the
    first index of the shared rows), its world, and whether that world exists. The padding lanes of the last block
    repeat the last world (every lane must reach the barriers) and must write nothing."""
    slot = tid / LANES
    return tid % LANES, slot % worlds_per_block, wp.min(slot, n_world - 1), slot < n_world


@wp.struct
class LaneWeights:
    """One lane's share of a design's policy (or of its gradient): unit `lane` of both layers."""

    w1: FeatureVector  # W1[lane, :] (its inputs)
    b1: float
    w2: HiddenRow  # W2[lane, :]
    b2: float
    w3: wp.vec2  # W3[:, lane]
    b3: wp.vec2  # b3 (the same on every lane)


@wp.func
def _element(packed: wp.array2d(dtype=PackedBlock), d: int, block: int, unit: int):
    """Unit `unit`'s entry of the packed block row `block` (PACKED_WIDTH units a block)."""
    return packed[d, block + unit / wp.static(PACKED_WIDTH)][unit % wp.static(PACKED_WIDTH)]


@wp.func
def _lane_weights(policy: Policy, d: int, lane: int):
    """The lane's weights for the whole rollout (zero for a unit beyond its layer's width)."""
    lay = policy.layout
    packed = policy.packed
    w = LaneWeights()
    if lane < lay.h1:
        w.b1 = _element(packed, d, lay.o_b1, lane)
        for k in range(wp.static(NUM_FEATURES)):
            if k < lay.n_in:
                w.w1[k] = _element(packed, d, k * lay.nb1, lane)
    if lane < lay.h2:
        w.b2 = _element(packed, d, lay.o_b2, lane)
        for i in range(wp.static(LANES)):
            if i < lay.h1:
                w.w2[i] = _element(packed, d, lay.o_w2 + i * lay.nb2, lane)
        c3 = packed[d, lay.o_w3 + lane]
        w.w3 = wp.vec2(c3[0], c3[1])
    bias3 = packed[d, lay.o_b3]
    w.b3 = wp.vec2(bias3[0], bias3[1])
    return w


@wp.func
def _lane_layer1(w: LaneWeights, layout: PolicyLayout, f: FeatureVector):
    """This lane's first-layer activation h1."""
    a1 = w.b1
    for k in range(wp.static(NUM_FEATURES)):
        if k < layout.n_in:
            a1 += w.w1[k] * f[k]
    return activation(a1)


@wp.func
def _lane_output(w: LaneWeights, layout: PolicyLayout, row: Any, outputs: Any, wslot: int, lane: int, tau1: float,
                 tau2: float):
    """The torque (the same on every lane) and this lane's h2, from the world's complete first
    layer in row[wslot, i][0]. The second layer passes through the world's slice of outputs; an
    element assignment to a shared tile ends with a barrier, so that row is complete after it."""
    a2 = w.b2
    for i in range(wp.static(LANES)):
        if i < layout.h1:
            a2 += w.w2[i] * row[wslot, i][0]
    h2 = activation(a2)
    outputs[wslot, lane] = w.w3 * h2
    z = w.b3
    for i in range(wp.static(LANES)):
        if i < layout.h2:
            z += outputs[wslot, i]
    return wp.vec2(tau1 * activation(z[0]), tau2 * activation(z[1])), h2


@wp.func
def _lane_policy(w: LaneWeights, layout: PolicyLayout, f: FeatureVector, row: Any, outputs: Any, wslot: int,
                 lane: int, tau1: float, tau2: float):
    """The torque (the same on every lane) and this lane's activations (h1, h2); the first layer
    passes through row (its element's first component) and a barrier."""
    h1 = _lane_layer1(w, layout, f)
    row[wslot, lane] = wp.vec3(h1, 0.0, 0.0)
    tau, h2 = _lane_output(w, layout, row, outputs, wslot, lane, tau1, tau2)
    return tau, h1, h2


@functools.cache
def rollout_kernel(worlds_per_block: int, loss_only: bool = False):
    """The lanes rollout for blocks of worlds_per_block worlds (LANES * worlds_per_block threads);
    loss_only: compiled without the distance metrics, as fused_rollout_loss (sm_90: 241 registers and
    32 B of stack against 255 and 168 B)."""
    block = LANES * worlds_per_block

    def fused_rollout_lanes(
        n_world: int,
        params: RolloutParams, policy: Policy, worlds: Worlds, obstacles: wp.array2d(dtype=float),  # inputs
        out: RolloutOutputs,  # outputs
    ):
        lane, wslot, world, real = _lane_world(wp.tid(), n_world, wp.static(worlds_per_block))
        writer = lane == 0 and real
        morph = worlds.morph
        wc = world_constants(worlds, world)
        target = wc.target
        r = wc.radius
        weights = _lane_weights(policy, wc.design, lane)

        # (h1, penalty, distance) per lane: the first layer shares its row, and so its barrier, with
        # the lane's share of the costs of the pose the step starts from (the step before's)
        # indexed (world slot, lane): with a flat index a negative index's wrap-around is tested for
        # every element, and nvcc then keeps each element's address in a register of its own
        row = wp.tile_zeros(shape=(worlds_per_block, LANES), dtype=wp.vec3, storage="shared")
        outputs = wp.tile_zeros(shape=(worlds_per_block, LANES), dtype=wp.vec2, storage="shared")
        nobs = obstacles.shape[0]

        q, qd, ee = start_state(params, morph, world)
        task, coll, min_dist, contacts = no_costs_yet()
        inv_h = 1.0 / float(params.horizon)
        if writer and params.record != 0:
            out.q[0, world] = q
            out.ee[0, world] = ee
        pen = float(0.0)  # the start pose has no costs: these neutral shares add nothing
        near = float(1.0e9)
        for t in range(params.horizon + 1):
            h1 = float(0.0)
            if t < params.horizon:
                h1 = _lane_layer1(weights, policy.layout, feature_vector(morph, world, q, qd, ee, target))
            row[wslot, lane] = wp.vec3(h1, pen, near)
            # the costs of the pose reached by step t - 1, summed over the lanes
            pen = float(0.0)
            step_min = float(1.0e9)
            for i in range(wp.static(LANES)):
                c = row[wslot, i]
                pen += c[1]
                step_min = wp.min(step_min, c[2])
            coll += params.penalty_dt * pen
            min_dist = wp.min(min_dist, step_min)
            if step_min < 0.0:
                contacts += 1
            if t == params.horizon:
                break
            tau, _h2 = _lane_output(weights, policy.layout, row, outputs, wslot, lane, wc.tau1, wc.tau2)
            s = advance(params, morph, world, q, qd, tau, obstacles)
            q, qd = state_of(s)
            # the costs of the new pose, their (link, obstacle[, sample]) items spread over the lanes
            e_pos = elbow(morph, world, q)
            ee = end_effector_from(morph, world, q, e_pos)
            e = ee - target
            task += wp.dot(e, e) * inv_h
            pen = float(0.0)
            near = float(1.0e9)
            cutoff = wp.max(min_dist, 0.0)  # no distance at or above it can lower the minimum or be a contact
            item = lane
            while item < 2 * nobs * wp.static(PENALTY_SAMPLES):
                pair = item / wp.static(PENALTY_SAMPLES)
                a, b = _link(pair / nobs, e_pos, ee)
                pen += penalty_term(obstacles, pair % nobs, a, b, r, params.margin, params.smooth,
                                    item % wp.static(PENALTY_SAMPLES))
                item += LANES
            if params.metrics != 0 and wp.static(not loss_only):  # a loss alone needs no distances
                item = lane
                while item < 2 * nobs:
                    a, b = _link(item / nobs, e_pos, ee)
                    near = wp.min(near, distance_if_below(obstacles, item % nobs, a, b, r, cutoff))
                    item += LANES
            if writer and params.record != 0:
                out.q[t + 1, world] = q
                out.ee[t + 1, world] = ee
        if writer:
            store_rollout_outputs(out, world, params.metrics, with_terminal(params, task, ee, target), coll,
                                  wp.length(ee - target), min_dist, contacts)

    fused_rollout_lanes.__name__ = f"fused_rollout_lanes_{worlds_per_block}{'_loss' if loss_only else ''}"
    # max_unroll: the LANES-long loops must unroll for w2 to stay in registers
    return wp.kernel(fused_rollout_lanes, enable_backward=False, module="unique",
                     module_options={"max_unroll": LANES}, launch_bounds=block)


@functools.cache
def gradient_kernel(worlds_per_block: int):
    """fused_gradient (fused.py) with LANES threads per world: the same forward, checkpoints
    and reverse sweep, with the MLP and its adjoint spread over the lanes. Each lane keeps its
    unit's weights, W2's and W1's columns for the transposed products, and its unit's
    gradient in registers for the whole rollout, so no per-world gradient buffer is touched
    before the end. Every sum runs in fused_gradient's order; on Warp's CPU device the two are
    bit-identical (tests/test_lanes.py)."""
    block = LANES * worlds_per_block

    def fused_gradient_lanes(
        n_world: int, segment: int,
        params: RolloutParams, policy: Policy, worlds: Worlds, obstacles: wp.array2d(dtype=float),  # inputs
        seeds: LossSeeds,
        states: SegmentStates,  # scratch (every lane writes the same values, and reads back what it wrote)
        out: GradientOutputs,  # outputs
    ):
        lane, wslot, world, real = _lane_world(wp.tid(), n_world, wp.static(worlds_per_block))
        morph = worlds.morph
        wc = world_constants(worlds, world)
        d = wc.design
        target = wc.target
        tau1 = wc.tau1
        tau2 = wc.tau2
        lay = policy.layout
        packed = policy.packed
        weights = _lane_weights(policy, d, lane)
        w2_column = HiddenRow()  # W2[:, lane]: this input's weight in every second-layer unit
        if lane < lay.h1:
            for j in range(wp.static(LANES)):
                if j < lay.h2:
                    w2_column[j] = _element(packed, d, lay.o_w2 + lane * lay.nb2, j)
        w1_column = HiddenRow()  # W1[:, lane] for the lanes that stand for a feature
        if lane < lay.n_in:
            for j in range(wp.static(LANES)):
                if j < lay.h1:
                    w1_column[j] = _element(packed, d, lane * lay.nb1, j)
        grad = LaneWeights()
        # h1 in the first component
        layer1 = wp.tile_zeros(shape=(worlds_per_block, LANES), dtype=wp.vec3, storage="shared")
        outputs = wp.tile_zeros(shape=(worlds_per_block, LANES), dtype=wp.vec2, storage="shared")
        adj_layer2 = wp.tile_zeros(shape=(worlds_per_block, LANES), dtype=float, storage="shared")
        adj_layer1 = wp.tile_zeros(shape=(worlds_per_block, LANES), dtype=float, storage="shared")
        adj_features = wp.tile_zeros(shape=(worlds_per_block, LANES), dtype=float, storage="shared")

        horizon = params.horizon
        n_segments = (horizon + segment - 1) / segment
        inv_h = 1.0 / float(horizon)
        # forward
        q, qd, ee = start_state(params, morph, world)
        task, coll, _min_dist, _contacts = no_costs_yet()
        for t in range(horizon):
            keep_state(states, world, t, segment, q, qd)
            tau, _h1, _h2 = _lane_policy(weights, lay, feature_vector(morph, world, q, qd, ee, target), layer1,
                                         outputs, wslot, lane, tau1, tau2)
            s = advance(params, morph, world, q, qd, tau, obstacles)
            q, qd = state_of(s)
            ee, task, coll = task_and_penalty(params, morph, world, target, wc.radius, obstacles, q, inv_h, task, coll)
        keep_end_state(states, world, horizon, segment, q, qd)
        task = with_terminal(params, task, ee, wc.target)
        # reverse
        task_seed, coll_seed, terminal_seed = cost_seeds(params, seeds, world, inv_h)
        adj_q = wp.vec2(0.0, 0.0)
        adj_qd = wp.vec2(0.0, 0.0)
        adj_m = wp.vec4(0.0, 0.0, 0.0, 0.0)  # (l1, l2, d1, d2)
        for sr in range(n_segments):
            seg = n_segments - 1 - sr
            count = wp.min(segment, horizon - seg * segment)
            if sr > 0:  # recompute this segment's states from its checkpoint
                q, qd = checkpoint_state(states, world, seg)
                for i in range(count):
                    hold_state(states, world, i, q, qd)
                    f = feature_vector(morph, world, q, qd, end_effector(morph, world, q), target)
                    tau, _h1, _h2 = _lane_policy(weights, lay, f, layer1, outputs, wslot, lane, tau1, tau2)
                    s = advance(params, morph, world, q, qd, tau, obstacles)
                    q, qd = state_of(s)
                hold_state(states, world, count, q, qd)
            for ir in range(count):
                i = count - 1 - ir
                # the costs after step i; then step i: the policy recomputed, the dynamics' adjoint, the policy's
                q, qd, adj_q, adj_m = reverse_step_start(params, morph, world, wc, obstacles, states, i,
                                                         task_seed + terminal_seed, coll_seed, adj_q, adj_m)
                terminal_seed = 0.0  # the terminal error is the last pose's alone
                f = feature_vector(morph, world, q, qd, end_effector(morph, world, q), target)
                tau, h1, h2 = _lane_policy(weights, lay, f, layer1, outputs, wslot, lane, tau1, tau2)
                adj_q, adj_qd, adj_tau, g_m = advance_adjoint(params, morph, world, q, qd, tau, obstacles, adj_q, adj_qd)
                adj_m += g_m
                y0 = tau[0] / tau1
                y1 = tau[1] / tau2
                gz = wp.vec2(adj_tau[0] * tau1 * (1.0 - y0 * y0), adj_tau[1] * tau2 * (1.0 - y1 * y1))
                grad.b3 += gz
                a2 = float(0.0)
                if lane < lay.h2:
                    grad.w3 += gz * h2
                    a2 = (weights.w3[0] * gz[0] + weights.w3[1] * gz[1]) * (1.0 - h2 * h2)
                adj_layer2[wslot, lane] = a2
                if lane < lay.h2:
                    grad.b2 += a2
                    for j in range(wp.static(LANES)):
                        if j < lay.h1:
                            grad.w2[j] += a2 * layer1[wslot, j][0]
                a1 = float(0.0)
                if lane < lay.h1:  # W2^T adj, summed over the units in order
                    acc = float(0.0)
                    for j in range(wp.static(LANES)):
                        if j < lay.h2:
                            acc += w2_column[j] * adj_layer2[wslot, j]
                    a1 = acc * (1.0 - h1 * h1)
                adj_layer1[wslot, lane] = a1
                if lane < lay.h1:
                    grad.b1 += a1
                    for k in range(wp.static(NUM_FEATURES)):
                        if k < lay.n_in:
                            grad.w1[k] += a1 * f[k]
                gk = float(0.0)
                if lane < lay.n_in:  # W1^T adj for feature `lane`
                    for j in range(wp.static(LANES)):
                        if j < lay.h1:
                            gk += w1_column[j] * adj_layer1[wslot, j]
                adj_features[wslot, lane] = gk
                g = FeatureVector()
                for k in range(wp.static(NUM_FEATURES)):
                    if k < lay.n_in:
                        g[k] = adj_features[wslot, k]
                f_q, f_qd, f_l1, f_l2 = features_adjoint_at(morph, world, q, wp.vec2(f[4], f[5]), f[6], g)
                adj_q += f_q
                adj_qd += f_qd
                adj_m += wp.vec4(f_l1, f_l2, 0.0, 0.0)
        if real:
            if lane == 0:
                store_design_gradient(out, world, task, coll, adj_m)
                out.packed_world[world, lay.o_b3][0] += grad.b3[0]
                out.packed_world[world, lay.o_b3][1] += grad.b3[1]
            _store_lane_gradient(out.packed_world, world, lay, lane, grad)

    fused_gradient_lanes.__name__ = f"fused_gradient_lanes_{worlds_per_block}"
    return wp.kernel(fused_gradient_lanes, enable_backward=False, module="unique",
                     module_options={"max_unroll": LANES}, launch_bounds=block)


@wp.func
def _store_lane_gradient(packed_world: wp.array2d(dtype=PackedBlock), world: int, lay: PolicyLayout, lane: int,
                         grad: LaneWeights):
    """Add the lane's unit's gradient into the world's packed gradient row (b3: lane 0, apart)."""
    blk = lane / wp.static(PACKED_WIDTH)
    el = lane % wp.static(PACKED_WIDTH)
    if lane < lay.h1:
        packed_world[world, lay.o_b1 + blk][el] += grad.b1
        for k in range(wp.static(NUM_FEATURES)):
            if k < lay.n_in:
                packed_world[world, k * lay.nb1 + blk][el] += grad.w1[k]
    if lane < lay.h2:
        packed_world[world, lay.o_b2 + blk][el] += grad.b2
        for i in range(wp.static(LANES)):
            if i < lay.h1:
                packed_world[world, lay.o_w2 + i * lay.nb2 + blk][el] += grad.w2[i]
        packed_world[world, lay.o_w3 + lane][0] += grad.w3[0]
        packed_world[world, lay.o_w3 + lane][1] += grad.w3[1]


@contextlib.contextmanager
def _cpu_blocks(device):
    """Honour block_dim on a CPU launch (Warp's cooperative fibers) for its duration."""
    if device.is_cuda:
        yield
        return
    with _cpu_blocks_lock:
        before = wp.config.enable_cpu_blocks
        wp.config.enable_cpu_blocks = True
        try:
            yield
        finally:
            wp.config.enable_cpu_blocks = before


def launch_lanes_gradient(n_world: int, inputs: list, out: GradientOutputs, device) -> None:
    """Launch the lanes gradient over n_world worlds; inputs = fused_gradient's after world_offset
    minus the policy scratch: [segment, params, policy, worlds, obstacles, seeds, states]."""
    _launch_blocks(gradient_kernel, GRADIENT_WORLDS_PER_BLOCK, n_world, inputs, out, device)


def launch_lanes_rollout(n_world: int, inputs: list, out: RolloutOutputs, device) -> None:
    """Launch the lanes rollout over n_world worlds; inputs = [params, policy, worlds, obstacles]
    (without the metrics' code when params.metrics is 0)."""
    loss_only = inputs[0].metrics == 0
    _launch_blocks(lambda w: rollout_kernel(w, loss_only), ROLLOUT_WORLDS_PER_BLOCK, n_world, inputs, out, device)


def _launch_blocks(kernel_for, worlds_per_block: int, n_world: int, inputs: list, out, device) -> None:
    """kernel_for(worlds_per_block) over whole blocks of worlds_per_block worlds, LANES threads each."""
    blocks = -(-n_world // worlds_per_block)
    with _cpu_blocks(device):
        wp.launch(kernel_for(worlds_per_block), dim=blocks * worlds_per_block * LANES, inputs=[n_world, *inputs],
                  outputs=[out], block_dim=LANES * worlds_per_block, device=device, record_tape=False)
