"""The fused rollouts with one thread per world: the whole forward rollout per thread with no tape
(``fused_rollout``, the evolutionary path; ``fused_rollout_loss`` without the distance metrics),
and ``fused_gradient``, the default gradient path: the rollout and its checkpointed reverse
sweep in one launch, every adjoint by hand (adjoints.py, mlp.py)."""

from __future__ import annotations

import warp as wp

from ..rows import COL_DAMP1, COL_DAMP2, COL_L1, COL_L2, COL_RADIUS
from .closed_loop_step import (add_costs_adjoint, advance_adjoint, closed_loop_step, cost_seeds, hold_state,
                               keep_end_state, keep_state, policy_torque, step_distances, task_and_penalty,
                               world_constants)
from .dynamics import end_effector
from .launch_structs import GradientOutputs, LossSeeds, RolloutOutputs, RolloutParams, SegmentStates, Worlds
from .mlp import Policy, PolicyScratch, accumulate_parameter_gradients, features_adjoint, mlp_adjoints


@wp.func
def store_rollout_outputs(out: RolloutOutputs, world: int, metrics: int, task: float, coll: float,
                          final_error: float, min_dist: float, contacts: int):
    out.task[world] = task
    out.coll[world] = coll
    out.final_error[world] = final_error
    if metrics != 0:
        out.min_distance[world] = min_dist
        out.contact_steps[world] = contacts


@wp.func
def rollout_world(world: int, params: RolloutParams, policy: Policy, worlds: Worlds, obstacles: wp.array2d(dtype=float),
                  scratch: PolicyScratch, out: RolloutOutputs, metrics: int):
    """Whole closed-loop rollout of one world; the same math as the per-step kernels. metrics: 0
    for a loss alone (the solvers' evaluations), which needs no distances."""
    morph = worlds.morph
    d = worlds.design_of_world[world]
    target = worlds.target[world]
    r = morph[world, COL_RADIUS]
    q = params.q0
    qd = params.qd0
    task = float(0.0)
    coll = float(0.0)
    min_dist = float(1.0e9)
    contacts = int(0)
    inv_h = 1.0 / float(params.horizon)
    ee = end_effector(morph, world, q)
    if params.record != 0:
        out.q[0, world] = q
        out.ee[0, world] = ee
    for t in range(params.horizon):
        tau, s = closed_loop_step(params, policy, d, worlds, world, q, qd, ee, scratch, world, obstacles)
        q = wp.vec2(s[0], s[1])
        qd = wp.vec2(s[2], s[3])
        ee, task, coll = task_and_penalty(params, morph, world, target, r, obstacles, q, inv_h, task, coll)
        if metrics != 0:
            min_dist, contacts = step_distances(morph, world, r, obstacles, q, ee, min_dist, contacts)
        if params.record != 0:
            out.q[t + 1, world] = q
            out.ee[t + 1, world] = ee
    store_rollout_outputs(out, world, metrics, task, coll, wp.length(ee - target), min_dist, contacts)


@wp.kernel(enable_backward=False)
def fused_rollout(
    world_offset: int,
    # inputs
    params: RolloutParams,
    policy: Policy,
    worlds: Worlds,
    obstacles: wp.array2d(dtype=float),
    # scratch
    scratch: PolicyScratch,
    # outputs
    out: RolloutOutputs,
):
    """Whole closed-loop rollout of one world, with the distance metrics when params.metrics.

    world_offset lets several CPU threads each launch a slice of the worlds.
    """
    rollout_world(wp.tid() + world_offset, params, policy, worlds, obstacles, scratch, out, params.metrics)


@wp.kernel(enable_backward=False)
def fused_rollout_loss(
    world_offset: int,
    # inputs
    params: RolloutParams,
    policy: Policy,
    worlds: Worlds,
    obstacles: wp.array2d(dtype=float),
    # scratch
    scratch: PolicyScratch,
    # outputs
    out: RolloutOutputs,
):
    """fused_rollout for a loss alone (metrics=False): metrics is a constant here, so the compiler
    drops the distance search and the local memory it needs (sm_90: 32 B of stack against
    fused_rollout's 352 B, both 255 registers). The same bits otherwise (tests/test_lanes.py)."""
    rollout_world(wp.tid() + world_offset, params, policy, worlds, obstacles, scratch, out, 0)



@wp.func
def store_design_gradient(out: GradientOutputs, world: int, task: float, coll: float, adj_m: wp.vec4):
    """The world's task, C_coll and d loss / d (l1, l2, d1, d2)."""
    out.task[world] = task
    out.coll[world] = coll
    out.morph[world, COL_L1] = adj_m[0]
    out.morph[world, COL_L2] = adj_m[1]
    out.morph[world, COL_DAMP1] = adj_m[2]
    out.morph[world, COL_DAMP2] = adj_m[3]

@wp.kernel(enable_backward=False)
def fused_gradient(
    world_offset: int,
    segment: int,
    # inputs
    params: RolloutParams,
    policy: Policy,
    worlds: Worlds,
    obstacles: wp.array2d(dtype=float),
    seeds: LossSeeds,
    # scratch
    scratch: PolicyScratch,
    states: SegmentStates,
    # outputs
    out: GradientOutputs,
):
    """Task, C_coll and their seeded gradient for one world: the forward rollout keeps the state
    at the start of every segment of `segment` steps; then each segment, last first, is
    recomputed from its checkpoint (the last one is still held) and swept in reverse. Per step
    of the sweep the policy is recomputed, so nothing of the MLP is stored per step: the memory
    per world is 16 B x (segment + 1 + number of segments). The same forward math as
    fused_rollout (closed_loop_step), so task and C_coll are bit-identical to it.

    The sweep leaves each step's activations and adjoints in its own scratch row (row
    world + k n_world for the k-th step of a group of up to scratch.deferred) and adds the
    group's parameter gradients at once: each element of the world's gradient row is read and
    written once a group instead of once a step, with the same additions in the same order. The
    forward passes use the group's first row, so a group ends before a segment is recomputed."""
    world = wp.tid() + world_offset
    morph = worlds.morph
    wc = world_constants(worlds, world)
    d = wc.design
    horizon = params.horizon
    n_segments = (horizon + segment - 1) / segment
    inv_h = 1.0 / float(horizon)
    deferred = scratch.deferred
    row_step = scratch.row_step
    work_row = world  # the forward passes' row: the first of a group's
    # forward
    q = params.q0
    qd = params.qd0
    ee = end_effector(morph, world, q)
    task = float(0.0)
    coll = float(0.0)
    for t in range(horizon):
        keep_state(states, world, t, segment, q, qd)
        tau, s = closed_loop_step(params, policy, d, worlds, world, q, qd, ee, scratch, work_row, obstacles)
        q = wp.vec2(s[0], s[1])
        qd = wp.vec2(s[2], s[3])
        ee, task, coll = task_and_penalty(params, morph, world, wc.target, wc.radius, obstacles, q, inv_h, task, coll)
    keep_end_state(states, world, horizon, segment, q, qd)
    # reverse
    task_seed, coll_seed = cost_seeds(params, seeds, world, inv_h)
    adj_q = wp.vec2(0.0, 0.0)
    adj_qd = wp.vec2(0.0, 0.0)
    adj_m = wp.vec4(0.0, 0.0, 0.0, 0.0)  # (l1, l2, d1, d2)
    pending = int(0)  # steps of the group whose parameter gradients are not yet added
    for sr in range(n_segments):
        seg = n_segments - 1 - sr
        count = wp.min(segment, horizon - seg * segment)
        if sr > 0:  # recompute this segment's states from its checkpoint
            if pending > 0:  # the recomputation overwrites the group's first row
                accumulate_parameter_gradients(policy.layout, scratch, world, row_step, pending, world,
                                               out.packed_world)
                pending = 0
            q = states.checkpoint_q[world, seg]
            qd = states.checkpoint_qd[world, seg]
            for i in range(count):
                hold_state(states, world, i, q, qd)
                tau, s = closed_loop_step(params, policy, d, worlds, world, q, qd, end_effector(morph, world, q),
                                          scratch, work_row, obstacles)
                q = wp.vec2(s[0], s[1])
                qd = wp.vec2(s[2], s[3])
            hold_state(states, world, count, q, qd)
        for ir in range(count):
            i = count - 1 - ir
            # the costs at the pose after step i
            adj_q, adj_m = add_costs_adjoint(params, morph, world, wc, obstacles, states.q[world, i + 1], task_seed,
                                             coll_seed, adj_q, adj_m)
            # step i: the policy recomputed at (q, qd), the dynamics' adjoint, then the policy's
            q = states.q[world, i]
            qd = states.qd[world, i]
            row = world + pending * row_step
            tau = policy_torque(policy, d, worlds, world, q, qd, end_effector(morph, world, q), scratch, row)
            adj_q, adj_qd, adj_tau, g_m = advance_adjoint(params, morph, world, q, qd, tau, obstacles, adj_q, adj_qd)
            adj_m += g_m
            g = mlp_adjoints(policy, d, scratch, row, tau, adj_tau, wc.tau1, wc.tau2)
            f_q, f_qd, f_l1, f_l2 = features_adjoint(morph, world, q, scratch.feat, row, g)
            adj_q += f_q
            adj_qd += f_qd
            adj_m += wp.vec4(f_l1, f_l2, 0.0, 0.0)
            pending += 1
            if pending == deferred:
                accumulate_parameter_gradients(policy.layout, scratch, world, row_step, pending, world,
                                               out.packed_world)
                pending = 0
    if pending > 0:
        accumulate_parameter_gradients(policy.layout, scratch, world, row_step, pending, world, out.packed_world)
    store_design_gradient(out, world, task, coll, adj_m)