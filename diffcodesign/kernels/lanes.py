"""The fused forward rollout with several lanes per world (``forward_kernel="lanes"``, opt-in).

``fused_rollout`` (launchable.py) runs one world per thread: its MLP re-reads ~1.4 k weights
from memory at every step, and on an H100 it needs 255 registers a thread (12.5 % occupancy).
Here ``LANES`` threads share one world. Lane j owns hidden unit j of both layers and keeps
its weights in registers for the whole rollout: a row of W1, a row of W2 and its column of
W3. The activations pass between lanes through two rows of shared memory. The arm, the costs
and the metrics are the same instructions on every lane; lane 0 writes them. A block holds
``worlds_per_block`` worlds; each world uses its own slice of the shared rows.

Summation order: every unit sums bias first and then its inputs in order, as ``mlp_forward``
does. The torque sums the products W3[:, i] h2[i] in order, each product rounded before it
is added, where ``mlp_forward`` may fuse them into FMAs. Losses therefore agree with
``fused_rollout`` to float32 rounding, amplified on CUDA by the closed loop over 200 steps
(bit-identical on Warp's CPU device: tests/test_lanes.py; CUDA: tests/test_gpu.py).

Measured on an H100 it is slower than ``fused_rollout`` (3.6e7 against 4.9e7 world-steps/s at
5184 distinct designs, 4.1e7 against 1.9e8 at 2^18): every lane repeats the arm and the
costs, 32x the non-MLP instructions per world-step. docs/performance.md has the numbers and
the next attempt.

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
from .dynamics import end_effector, integrate
from .launchable import Policy, RolloutOutputs, RolloutParams, Worlds, step_costs, store_rollout_outputs
from .mlp import FeatureVector, activation, feature_vector

LANES = 32  # threads per world, one per hidden unit: policies whose hidden widths are at most this
HiddenRow = wp.types.vector(length=LANES, dtype=float)
_cpu_blocks_lock = threading.Lock()


def supports(hidden: tuple[int, ...]) -> bool:
    """Whether a policy with these hidden widths fits the lanes kernel (one lane per unit)."""
    return len(hidden) == 2 and max(hidden) <= LANES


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
            ee, task, coll, min_dist, contacts = step_costs(params, morph, world, target, r, obstacles, q, inv_h,
                                                            task, coll, min_dist, contacts)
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
