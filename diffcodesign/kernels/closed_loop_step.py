"""The closed-loop step every fused path shares (the thread kernels of fused.py and the lanes
kernels of lanes.py), its adjoint, and the pieces of the checkpointed reverse sweep both
gradients run: what a world reads once, the running costs and their adjoint, the segment states.
"""

from __future__ import annotations

import warp as wp

from ..rows import COL_RADIUS, COL_TAU1, COL_TAU2
from .adjoints import arm_penalty_adjoint, integrate_adjoint, kinematics_adjoint
from .contact import integrate_with_contacts
from .contact_adjoint import contact_step_adjoint
from .dynamics import elbow, end_effector, end_effector_from, integrate
from .geometry import arm_penalty, distance_if_below
from .launch_structs import LossSeeds, RolloutParams, SegmentStates, Worlds
from .mlp import Policy, PolicyScratch, mlp_forward, store_features


@wp.struct
class WorldConstants:
    """What a kernel reads once per world."""

    design: int  # the design row that drives the world
    target: wp.vec2  # m
    radius: float  # m, the links' capsule radius
    tau1: float  # N m, torque limits
    tau2: float


@wp.func
def world_constants(worlds: Worlds, world: int):
    morph = worlds.morph
    c = WorldConstants()
    c.design = worlds.design_of_world[world]
    c.target = worlds.target[world]
    c.radius = morph[world, COL_RADIUS]
    c.tau1 = morph[world, COL_TAU1]
    c.tau2 = morph[world, COL_TAU2]
    return c


@wp.func
def policy_torque(policy: Policy, design: int, worlds: Worlds, world: int, q: wp.vec2, qd: wp.vec2, ee: wp.vec2,
                  scratch: PolicyScratch, row: int):
    """The torque at (q, qd) (ee = FK of q); leaves the features and activations in scratch row `row`."""
    morph = worlds.morph
    store_features(morph, world, q, qd, ee, worlds.target[world], scratch.feat, row)
    return mlp_forward(policy, design, scratch.feat, row, scratch.h1, scratch.h2, row, morph[world, COL_TAU1],
                       morph[world, COL_TAU2])


@wp.func
def advance(params: RolloutParams, morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, tau: wp.vec2,
            obstacles: wp.array2d(dtype=float)):
    """The next state (q, qd) packed as vec4 under torque tau: the one closed-loop step of every
    path, with MuJoCo's contacts when params.contact."""
    s = wp.vec4(0.0, 0.0, 0.0, 0.0)
    if params.contact != 0:
        s, _count = integrate_with_contacts(morph, world, q, qd, tau, params.dt, params.integrator, obstacles,
                                            params.contact_params)
    else:
        s = integrate(morph, world, q, qd, tau, params.dt, params.integrator)
    return s


@wp.func
def advance_adjoint(params: RolloutParams, morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2,
                    tau: wp.vec2, obstacles: wp.array2d(dtype=float), adj_q_new: wp.vec2, adj_qd_new: wp.vec2):
    """Adjoint of advance from the adjoints of the new (q, qd): (adj q, adj qd, adj tau, adj design
    columns vec4(l1, l2, d1, d2)); with contacts, the contact step's (exact for a step without any)."""
    adj_q = wp.vec2(0.0, 0.0)
    adj_qd = wp.vec2(0.0, 0.0)
    adj_tau = wp.vec2(0.0, 0.0)
    adj_m = wp.vec4(0.0, 0.0, 0.0, 0.0)
    if params.contact != 0:
        adj_q, adj_qd, adj_tau, adj_m = contact_step_adjoint(morph, world, q, qd, tau, params.dt, params.integrator,
                                                             obstacles, params.contact_params, adj_q_new, adj_qd_new)
    else:
        adj_q, adj_qd, adj_tau, adj_m = integrate_adjoint(morph, world, q, qd, tau, params.dt, params.integrator,
                                                          adj_q_new, adj_qd_new)
    return adj_q, adj_qd, adj_tau, adj_m


@wp.func
def closed_loop_step(params: RolloutParams, policy: Policy, design: int, worlds: Worlds, world: int, q: wp.vec2,
                     qd: wp.vec2, ee: wp.vec2, scratch: PolicyScratch, row: int, obstacles: wp.array2d(dtype=float)):
    """The torque at (q, qd) (ee = FK of q) and the next state packed as vec4 (q, qd); leaves the
    features and activations in scratch row `row`."""
    tau = policy_torque(policy, design, worlds, world, q, qd, ee, scratch, row)
    return tau, advance(params, worlds.morph, world, q, qd, tau, obstacles)



@wp.func
def step_distances(morph: wp.array2d(dtype=float), world: int, r: float, obstacles: wp.array2d(dtype=float),
                   q: wp.vec2, ee: wp.vec2, min_dist: float, contacts: int):
    """At pose q (end effector ee): the smallest capsule-obstacle distance so far and the count of
    steps in contact (< 0). Distances that can lower neither the minimum nor be a contact are skipped."""
    e_pos = elbow(morph, world, q)
    step_min = float(1.0e9)
    for k in range(obstacles.shape[0]):
        cutoff = wp.max(wp.min(min_dist, step_min), 0.0)
        step_min = wp.min(step_min, distance_if_below(obstacles, k, wp.vec2(0.0, 0.0), e_pos, r, cutoff))
        cutoff = wp.max(wp.min(min_dist, step_min), 0.0)
        step_min = wp.min(step_min, distance_if_below(obstacles, k, e_pos, ee, r, cutoff))
    steps_in_contact = contacts
    if step_min < 0.0:
        steps_in_contact += 1
    return wp.min(min_dist, step_min), steps_in_contact



@wp.func
def task_and_penalty(params: RolloutParams, morph: wp.array2d(dtype=float), world: int, target: wp.vec2, r: float,
                     obstacles: wp.array2d(dtype=float), q: wp.vec2, inv_h: float, task_in: float, coll_in: float):
    """After a step to q: the end effector and the running task and C_coll sums (the forward adds
    step_distances for the metrics)."""
    e_pos = elbow(morph, world, q)
    ee = end_effector_from(morph, world, q, e_pos)
    e = ee - target
    task = task_in + wp.dot(e, e) * inv_h
    coll = coll_in
    for k in range(obstacles.shape[0]):
        coll += params.penalty_dt * arm_penalty(obstacles, k, e_pos, ee, r, params.margin, params.smooth)
    return ee, task, coll


@wp.func
def costs_adjoint(params: RolloutParams, morph: wp.array2d(dtype=float), world: int, target: wp.vec2, r: float,
                  obstacles: wp.array2d(dtype=float), q: wp.vec2, task_seed: float, coll_seed: float):
    """Adjoint of one step's task and penalty terms at pose q: (adj q, adj l1, adj l2)."""
    e_pos = elbow(morph, world, q)
    ee = end_effector_from(morph, world, q, e_pos)
    adj_ee = task_seed * (ee - target)
    adj_elbow = wp.vec2(0.0, 0.0)
    for k in range(obstacles.shape[0]):
        g_elbow, g_ee = arm_penalty_adjoint(obstacles, k, e_pos, ee, r, params.margin, params.smooth, coll_seed)
        adj_elbow += g_elbow
        adj_ee += g_ee
    return kinematics_adjoint(morph, world, q, adj_elbow, adj_ee)



@wp.func
def with_terminal(params: RolloutParams, task: float, ee: wp.vec2, target: wp.vec2):
    """The task term with the terminal error's weight: task + terminal_weight |p_T - x*|^2."""
    out = task
    if params.terminal_weight != 0.0:
        e = ee - target
        out = task + params.terminal_weight * wp.dot(e, e)
    return out


@wp.func
def cost_seeds(params: RolloutParams, seeds: LossSeeds, world: int, inv_h: float):
    """The reverse sweep's seeds: d loss / d |e_t|^2-term of every step, d loss / d penalty_t, and
    what the terminal error's weight adds to the last step's."""
    task_seed = seeds.task[world]
    return 2.0 * inv_h * task_seed, params.penalty_dt * seeds.coll[world], 2.0 * params.terminal_weight * task_seed


@wp.func
def reverse_step_start(params: RolloutParams, morph: wp.array2d(dtype=float), world: int, c: WorldConstants,
                       obstacles: wp.array2d(dtype=float), states: SegmentStates, i: int, task_seed: float,
                       coll_seed: float, adj_q: wp.vec2, adj_m: wp.vec4):
    """The reverse sweep's step i begins: the adjoint of the costs at the pose after step i joins
    adj q and adj (l1, l2, d1, d2). Returns the state before step i and those adjoints."""
    g_q, g_l1, g_l2 = costs_adjoint(params, morph, world, c.target, c.radius, obstacles, states.q[world, i + 1],
                                    task_seed, coll_seed)
    q, qd = held_state(states, world, i)
    return q, qd, adj_q + g_q, adj_m + wp.vec4(g_l1, g_l2, 0.0, 0.0)


@wp.func
def start_state(params: RolloutParams, morph: wp.array2d(dtype=float), world: int):
    """(q, qd, end effector) at the start of a rollout."""
    return params.q0, params.qd0, end_effector(morph, world, params.q0)


@wp.func
def no_costs_yet():
    """The running sums before the first step: task, C_coll, the smallest distance, the steps in contact."""
    return float(0.0), float(0.0), float(1.0e9), int(0)


@wp.func
def state_of(s: wp.vec4):
    """(q, qd) of a state packed as vec4, as advance returns it."""
    return wp.vec2(s[0], s[1]), wp.vec2(s[2], s[3])


@wp.func
def checkpoint_state(states: SegmentStates, world: int, seg: int):
    """(q, qd) at the start of segment seg."""
    return states.checkpoint_q[world, seg], states.checkpoint_qd[world, seg]


@wp.func
def held_state(states: SegmentStates, world: int, i: int):
    """(q, qd) before step i of the segment being swept."""
    return states.q[world, i], states.qd[world, i]


@wp.func
def hold_state(states: SegmentStates, world: int, i: int, q: wp.vec2, qd: wp.vec2):
    """The state before step i of the segment being swept."""
    states.q[world, i] = q
    states.qd[world, i] = qd


@wp.func
def keep_state(states: SegmentStates, world: int, t: int, segment: int, q: wp.vec2, qd: wp.vec2):
    """The forward pass's state before step t: held in the segment buffer, and kept as the
    checkpoint of its segment at the segment's start."""
    i = t % segment
    if i == 0:
        states.checkpoint_q[world, t / segment] = q
        states.checkpoint_qd[world, t / segment] = qd
    hold_state(states, world, i, q, qd)


@wp.func
def keep_end_state(states: SegmentStates, world: int, horizon: int, segment: int, q: wp.vec2, qd: wp.vec2):
    """The state after the last step, at the end of the last segment."""
    n_segments = (horizon + segment - 1) / segment
    hold_state(states, world, horizon - (n_segments - 1) * segment, q, qd)
