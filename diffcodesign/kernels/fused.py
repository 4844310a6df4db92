"""The fused rollouts with one thread per world: the whole forward rollout per thread with no tape
(``fused_rollout``, the evolutionary path; ``fused_rollout_loss`` without the distance metrics),
and ``fused_gradient``, the default gradient path: the rollout and its checkpointed reverse
sweep in one launch, every adjoint by hand (adjoints.py, mlp.py)."""

from __future__ import annotations

import warp as wp

from ..rows import COL_DAMP1, COL_DAMP2, COL_L1, COL_L2, COL_RADIUS
from .closed_loop_step import (advance_adjoint, checkpoint_state, closed_loop_step, cost_seeds, hold_state,
                               keep_end_state, keep_state, no_costs_yet, policy_torque, reverse_step_start, start_state,
                               state_of, step_distances, task_and_penalty, with_terminal, world_constants)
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
    q, qd, ee = start_state(params, morph, world)
    task, coll, min_dist, contacts = no_costs_yet()
    inv_h = 1.0 / float(params.horizon)
    if params.record != 0:
        out.q[0, world] = q
        out.ee[0, world] = ee
    for t in range(params.horizon):
        tau, s = closed_loop_step(params, policy, d, worlds, world, q, qd, ee, scratch, world, obstacles)
        q, qd = state_of(s)
        ee, task, coll = task_and_penalty(params, morph, world, target, r, obstacles, q, inv_h, task, coll)
        if metrics != 0:
            min_dist, contacts = step_distances(morph, world, r, obstacles, q, ee, min_dist, contacts)
        if params.record != 0:
            out.q[t + 1, world] = q
            out.ee[t + 1, world] = ee
    store_rollout_outputs(out, world, metrics, with_terminal(params, task, ee, target), coll,
                          wp.length(ee - target), min_dist, contacts)


def _rollout_kernel(loss_only: bool):
    """The whole closed-loop rollout of one world a thread. world_offset lets several CPU threads
    each launch a slice of the worlds. loss_only: for a loss alone (metrics=False), metrics is a
    constant 0, so the compiler drops the distance search and the local memory it needs (sm_90:
    32 B of stack against 352 B, both 255 registers); the same bits otherwise (tests/test_lanes.py)."""

    def rollout(
        world_offset: int,
        params: RolloutParams, policy: Policy, worlds: Worlds, obstacles: wp.array2d(dtype=float),  # inputs
        scratch: PolicyScratch,  # scratch
        out: RolloutOutputs,  # outputs
    ):
        metrics = int(0)
        if wp.static(not loss_only):
            metrics = params.metrics
        rollout_world(wp.tid() + world_offset, params, policy, worlds, obstacles, scratch, out, metrics)

    rollout.__name__ = "fused_rollout_loss" if loss_only else "fused_rollout"
    return wp.kernel(rollout, enable_backward=False, module="unique")


fused_rollout = _rollout_kernel(loss_only=False)  # with the distance metrics when params.metrics
fused_rollout_loss = _rollout_kernel(loss_only=True)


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
    world_offset: int, segment: int,
    params: RolloutParams, policy: Policy, worlds: Worlds, obstacles: wp.array2d(dtype=float),  # inputs
    seeds: LossSeeds,
    scratch: PolicyScratch, states: SegmentStates,  # scratch
    out: GradientOutputs,  # outputs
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
    q, qd, ee = start_state(params, morph, world)
    task, coll, _min_dist, _contacts = no_costs_yet()
    for t in range(horizon):
        keep_state(states, world, t, segment, q, qd)
        tau, s = closed_loop_step(params, policy, d, worlds, world, q, qd, ee, scratch, work_row, obstacles)
        q, qd = state_of(s)
        ee, task, coll = task_and_penalty(params, morph, world, wc.target, wc.radius, obstacles, q, inv_h, task, coll)
    keep_end_state(states, world, horizon, segment, q, qd)
    task = with_terminal(params, task, ee, wc.target)
    # reverse
    task_seed, coll_seed, terminal_seed = cost_seeds(params, seeds, world, inv_h)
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
            q, qd = checkpoint_state(states, world, seg)
            for i in range(count):
                hold_state(states, world, i, q, qd)
                tau, s = closed_loop_step(params, policy, d, worlds, world, q, qd, end_effector(morph, world, q),
                                          scratch, work_row, obstacles)
                q, qd = state_of(s)
            hold_state(states, world, count, q, qd)
        for ir in range(count):
            i = count - 1 - ir
            # the costs after step i; then step i: the policy recomputed, the dynamics' adjoint, the policy's
            q, qd, adj_q, adj_m = reverse_step_start(params, morph, world, wc, obstacles, states, i,
                                                     task_seed + terminal_seed, coll_seed, adj_q, adj_m)
            terminal_seed = 0.0  # the terminal error is the last pose's alone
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