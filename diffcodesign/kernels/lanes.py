"""The fused forward rollout with several lanes per world (``forward_kernel="lanes"``, opt-in).

``fused_rollout`` (launchable.py) runs one world per thread: its MLP re-reads ~1.4 k weights
from memory at every step, and on an H100 it needs 255 registers a thread (12.5 % occupancy).
Here ``LANES`` threads share one world. Lane j owns hidden unit j of both layers and keeps
its weights in registers for the whole rollout: a row of W1, a row of W2 and its column of
W3. The activations pass between lanes through two rows of shared memory. The arm's dynamics
are the same instructions on every lane. The costs are spread over the lanes and reduced
through a third shared row: the penalty's (link, obstacle, sample) terms and the distance
metric's (link, obstacle) pairs. Lane 0 writes the results. A block holds
``worlds_per_block`` worlds, and each world uses its own slice of the shared rows.

Summation order: every unit sums bias first and then its inputs in order, as ``mlp_forward``
does. The torque sums the products W3[:, i] h2[i] in order, each product rounded before it
is added, where ``mlp_forward`` may fuse them into FMAs. The penalty sums its terms per lane,
then over the lanes. The minimum distance and the contact count are exact: the same distances,
and the cutoff skips only those that cannot matter. Losses therefore agree with
``fused_rollout`` to float32 rounding. On CUDA the closed loop amplifies that over 200 steps.
tests/test_lanes.py checks this on Warp's CPU device and tests/test_gpu.py on CUDA.

Measured on an H100, the first version, which repeated the costs on every lane, was slower
than ``fused_rollout``: 3.6e7 against 4.9e7 world-steps/s at 5184 distinct designs, and
4.1e7 against 1.9e8 at 2^18. The costs are the larger part of a step, so every lane repeated
most of the work. Spreading the costs over the lanes came after that lease and is untimed.
docs/performance.md has the numbers.

Warp runs the lanes of a CPU block as cooperative fibers only while
``wp.config.enable_cpu_blocks`` is set. Without it a CPU block has a single lane and the
rollout would be wrong, so ``launch_lanes_rollout`` sets it for the launch.
"""

from __future__ import annotations

import contextlib
import functools
import threading

import warp as wp

from ..policy import NUM_FEATURES, PACKED_WIDTH
from ..rows import COL_RADIUS, COL_TAU1, COL_TAU2
from .dynamics import elbow, end_effector, end_effector_from, integrate
from .geometry import PENALTY_SAMPLES, distance_if_below, penalty_term
from .launchable import Policy, RolloutOutputs, RolloutParams, Worlds, store_rollout_outputs
from .mlp import FeatureVector, activation, feature_vector

LANES = 32  # threads per world, one per hidden unit: policies whose hidden widths are at most this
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


@functools.cache
def rollout_kernel(worlds_per_block: int):
    """The lanes rollout for blocks of worlds_per_block worlds (LANES * worlds_per_block threads)."""
    block = LANES * worlds_per_block

    def fused_rollout_lanes(
        n_world: int,
        # inputs
        params: RolloutParams,
        policy: Policy,
        worlds: Worlds,
        obstacles: wp.array2d(dtype=float),
        # outputs
        out: RolloutOutputs,
    ):
        tid = wp.tid()
        lane = tid % LANES
        base = ((tid // LANES) % wp.static(worlds_per_block)) * LANES  # the world's slice of the shared rows
        # padding lanes of the last block repeat the last world (every lane must reach the
        # barriers) and write nothing
        writer = lane == 0 and tid // LANES < n_world
        world = wp.min(tid // LANES, n_world - 1)
        morph = worlds.morph
        d = worlds.design_of_world[world]
        target = worlds.target[world]
        r = morph[world, COL_RADIUS]
        tau1 = morph[world, COL_TAU1]
        tau2 = morph[world, COL_TAU2]

        # this lane's weights, for the whole rollout (zero for a unit beyond the layer's width)
        lay = policy.layout
        packed = policy.packed
        blk = lane // wp.static(PACKED_WIDTH)
        el = lane % wp.static(PACKED_WIDTH)
        w1 = FeatureVector()
        b1 = float(0.0)
        if lane < lay.h1:
            b1 = packed[d, lay.o_b1 + blk][el]
            for k in range(wp.static(NUM_FEATURES)):
                if k < lay.n_in:
                    w1[k] = packed[d, k * lay.nb1 + blk][el]
        w2 = HiddenRow()
        b2 = float(0.0)
        w3 = wp.vec2(0.0, 0.0)
        if lane < lay.h2:
            b2 = packed[d, lay.o_b2 + blk][el]
            for i in range(wp.static(LANES)):
                if i < lay.h1:
                    w2[i] = packed[d, lay.o_w2 + i * lay.nb2 + blk][el]
            c3 = packed[d, lay.o_w3 + lane]
            w3 = wp.vec2(c3[0], c3[1])
        bias3 = packed[d, lay.o_b3]
        b3 = wp.vec2(bias3[0], bias3[1])

        layer1 = wp.tile_zeros(shape=block, dtype=float, storage="shared")
        outputs = wp.tile_zeros(shape=block, dtype=wp.vec2, storage="shared")
        costs = wp.tile_zeros(shape=block, dtype=wp.vec2, storage="shared")  # (penalty, distance) per lane
        nobs = obstacles.shape[0]

        q = params.q0
        qd = params.qd0
        task = float(0.0)
        coll = float(0.0)
        min_dist = float(1.0e9)
        contacts = int(0)
        inv_h = 1.0 / float(params.horizon)
        ee = end_effector(morph, world, q)
        if writer and params.record != 0:
            out.q[0, world] = q
            out.ee[0, world] = ee
        for t in range(params.horizon):
            f = feature_vector(morph, world, q, qd, ee, target)
            a1 = b1
            for k in range(wp.static(NUM_FEATURES)):
                if k < lay.n_in:
                    a1 += w1[k] * f[k]
            # an element assignment to a shared tile ends with a barrier: the row is complete
            # after it, and the other row's reads of the previous layer are finished
            layer1[base + lane] = activation(a1)
            a2 = b2
            for i in range(wp.static(LANES)):
                if i < lay.h1:
                    a2 += w2[i] * layer1[base + i]
            outputs[base + lane] = w3 * activation(a2)
            z = b3
            for i in range(wp.static(LANES)):
                if i < lay.h2:
                    z += outputs[base + i]
            tau = wp.vec2(tau1 * activation(z[0]), tau2 * activation(z[1]))
            s = integrate(morph, world, q, qd, tau, params.dt, params.integrator)
            q = wp.vec2(s[0], s[1])
            qd = wp.vec2(s[2], s[3])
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
            item = lane
            while item < 2 * nobs:
                a, b = _link(item / nobs, e_pos, ee)
                near = wp.min(near, distance_if_below(obstacles, item % nobs, a, b, r, cutoff))
                item += LANES
            costs[base + lane] = wp.vec2(pen, near)
            pen = float(0.0)
            step_min = float(1.0e9)
            for i in range(wp.static(LANES)):
                c = costs[base + i]
                pen += c[0]
                step_min = wp.min(step_min, c[1])
            coll += params.penalty_dt * pen
            min_dist = wp.min(min_dist, step_min)
            if step_min < 0.0:
                contacts += 1
            if writer and params.record != 0:
                out.q[t + 1, world] = q
                out.ee[t + 1, world] = ee
        if writer:
            store_rollout_outputs(out, world, task, coll, wp.length(ee - target), min_dist, contacts)

    fused_rollout_lanes.__name__ = f"fused_rollout_lanes_{worlds_per_block}"
    # max_unroll: the LANES-long loops must unroll for w2 to stay in registers
    return wp.kernel(fused_rollout_lanes, enable_backward=False, module="unique",
                     module_options={"max_unroll": LANES}, launch_bounds=block)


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


def launch_lanes_rollout(n_world: int, inputs: list, out: RolloutOutputs, device, worlds_per_block: int = 2) -> None:
    """Launch the lanes rollout over n_world worlds; inputs = [params, policy, worlds, obstacles]."""
    blocks = -(-n_world // worlds_per_block)
    with _cpu_blocks(device):
        wp.launch(rollout_kernel(worlds_per_block), dim=blocks * worlds_per_block * LANES,
                  inputs=[n_world, *inputs], outputs=[out], block_dim=LANES * worlds_per_block, device=device,
                  record_tape=False)
