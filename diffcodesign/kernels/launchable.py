"""The kernels the orchestration launches (``rollout.py``, ``closed_loop.py``, ``objective.py``).

Conventions (after mujoco_warp): one thread is one world (``world = wp.tid()``); arguments are
inputs first, then outputs, in groups: a struct per group where the kernel is not
differentiated by Warp (a differentiated kernel keeps plain array arguments, whose adjoints the
tape owns). Trajectories are time-major, ``q: (T+1, nworld) vec2``.

Differentiated by Warp: ``step``, ``task_cost``, ``collision_cost`` (no loop carries a variable
except over ``wp.static`` ranges). The policy's adjoint is ``policy_backward`` (by hand, see
mlp.py), recorded on the tape by the taped gradient path (the reference). ``fused_gradient`` is
the default gradient path: the rollout and its reverse sweep in one launch, every adjoint by
hand (adjoints.py, mlp.py).
"""

from __future__ import annotations

from typing import Any

import warp as wp

from ..rows import COL_DAMP1, COL_DAMP2, COL_L1, COL_L2, COL_RADIUS, COL_TAU1, COL_TAU2
from .adjoints import arm_penalty_adjoint, integrate_adjoint, kinematics_adjoint
from .contact import integrate_with_contacts
from .contact_adjoint import contact_step_adjoint
from .dynamics import elbow, end_effector, end_effector_from, integrate
from .geometry import arm_penalty, distance_if_below, segment_distance
from .mlp import (PACKED_WIDTH, PackedBlock, Policy, PolicyScratch, accumulate_parameter_gradients,
                  features_adjoint, mlp_adjoints, mlp_backward)
from .mlp import mlp_forward, store_features


@wp.struct
class Worlds:
    """What makes each world of a launch its own (nworld rows)."""

    design_of_world: wp.array(dtype=int)  # (nworld,) row of the packed weights that drives the world
    morph: wp.array2d(dtype=float)  # (nworld, MORPH_WIDTH) morphology rows, SI units (rows.COL_*)
    target: wp.array(dtype=wp.vec2)  # (nworld,) m


@wp.struct
class RolloutParams:
    """What every world of a launch shares."""

    horizon: int  # steps T
    dt: float  # s
    integrator: int  # dynamics.INTEGRATOR_*
    q0: wp.vec2  # rad, start pose
    qd0: wp.vec2  # rad/s
    penalty_dt: float  # s, the time step of the collision integral C_coll = dt sum_t penalty_t
    margin: float  # m, the penalty starts this far outside an obstacle
    smooth: float  # m, width of the hinge's quadratic part
    record: int  # != 0: write the trajectories q, ee
    metrics: int  # != 0: the distance metrics min_distance, contact_steps; 0 (a loss alone) leaves them unwritten
    contact: int  # != 0: MuJoCo's soft contacts between links and obstacles (kernels/contact.py)
    contact_params: wp.array(dtype=float)  # (CONTACT_PARAMETERS,) ContactModel.row(): solref, solimp


@wp.struct
class RolloutOutputs:
    """Per-world results of the fused rollout, (nworld,) unless said."""

    task: wp.array(dtype=float)  # (1/T) sum_t |p_t - x*|^2, m^2
    coll: wp.array(dtype=float)  # C_coll, m^2 s
    final_error: wp.array(dtype=float)  # |p_T - x*|, m
    min_distance: wp.array(dtype=float)  # smallest capsule-obstacle distance over the rollout, m
    contact_steps: wp.array(dtype=int)  # steps with a distance < 0
    ee: wp.array2d(dtype=wp.vec2)  # (T+1, nworld) when RolloutParams.record, else (1, 1)
    q: wp.array2d(dtype=wp.vec2)  # (T+1, nworld) likewise


@wp.struct
class LossSeeds:
    """d loss / d task and d loss / d C_coll per world, (nworld,)."""

    task: wp.array(dtype=float)
    coll: wp.array(dtype=float)


@wp.struct
class SegmentStates:
    """Per-world states of the fused gradient's reverse sweep, world-major on the CPU (per_world_array)."""

    q: wp.array2d(dtype=wp.vec2)  # (nworld, K+1) the states of the segment being reversed
    qd: wp.array2d(dtype=wp.vec2)  # (nworld, K+1)
    checkpoint_q: wp.array2d(dtype=wp.vec2)  # (nworld, n_segments) the state at each segment start
    checkpoint_qd: wp.array2d(dtype=wp.vec2)  # (nworld, n_segments)


@wp.struct
class GradientOutputs:
    """What fused_gradient writes, (nworld,) unless said."""

    task: wp.array(dtype=float)  # (1/T) sum_t |p_t - x*|^2, m^2
    coll: wp.array(dtype=float)  # C_coll, m^2 s
    morph: wp.array2d(dtype=float)  # (nworld, MORPH_WIDTH) d loss / d row: link-length and damping columns
    packed_world: wp.array2d(dtype=PackedBlock)  # (nworld, n_blocks) d loss / d weights, accumulated (+=)


@wp.struct
class PolicyAdjoint:
    """Where policy_backward accumulates (+=) its adjoints."""

    q: wp.array2d(dtype=wp.vec2)  # (T+1, nworld), the tape's q.grad
    qd: wp.array2d(dtype=wp.vec2)  # (T+1, nworld), qd.grad
    morph: wp.array2d(dtype=float)  # (nworld, MORPH_WIDTH), morph.grad
    packed_world: wp.array2d(dtype=PackedBlock)  # (nworld, n_blocks) per-world parameter gradients


# ---- dynamics ---------------------------------------------------------------------------------
@wp.kernel
def step(
    t: int,
    morph_in: wp.array2d(dtype=Any),
    tau_in: wp.array2d(dtype=Any),
    dt: Any,
    integrator: int,
    q_io: wp.array2d(dtype=Any),
    qd_io: wp.array2d(dtype=Any),
):
    """q_io[t+1], qd_io[t+1] from q_io[t], qd_io[t] and torque tau_in[t]. Shapes (T+1, nworld);
    float32 (vec2) or float64 (vec2d) throughout."""
    world = wp.tid()
    s = integrate(morph_in, world, q_io[t, world], qd_io[t, world], tau_in[t, world], dt, integrator)
    q_io[t + 1, world] = wp.vector(s[0], s[1])
    qd_io[t + 1, world] = wp.vector(s[2], s[3])


@wp.kernel
def forward_kinematics(
    morph_in: wp.array2d(dtype=Any),
    q_in: wp.array2d(dtype=Any),
    elbow_out: wp.array2d(dtype=Any),
    ee_out: wp.array2d(dtype=Any),
):
    """Elbow and end-effector positions for every (t, world); arrays (T+1, nworld)."""
    t, world = wp.tid()
    q = q_in[t, world]
    elbow_out[t, world] = elbow(morph_in, world, q)
    ee_out[t, world] = end_effector(morph_in, world, q)


# the two precisions the open-loop rollout is compiled in (float64: diffcodesign.torch.simulate)
for _scalar, _vec in ((wp.float32, wp.vec2), (wp.float64, wp.vec2d)):
    wp.overload(step, {"morph_in": wp.array2d(dtype=_scalar), "tau_in": wp.array2d(dtype=_vec), "dt": _scalar,
                       "q_io": wp.array2d(dtype=_vec), "qd_io": wp.array2d(dtype=_vec)})
    wp.overload(forward_kinematics, {"morph_in": wp.array2d(dtype=_scalar), "q_in": wp.array2d(dtype=_vec),
                                     "elbow_out": wp.array2d(dtype=_vec), "ee_out": wp.array2d(dtype=_vec)})


# ---- policy -------------------------------------------------------------------------------------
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
    # inputs
    policy: Policy,
    worlds: Worlds,
    q_in: wp.array2d(dtype=wp.vec2),
    qd_in: wp.array2d(dtype=wp.vec2),
    # scratch (features and activations, overwritten)
    scratch: PolicyScratch,
    # output
    tau_out: wp.array2d(dtype=wp.vec2),
):
    """tau_out[t, world] = policy(features(q_in[t], qd_in[t]))."""
    world = wp.tid()
    q = q_in[t, world]
    morph = worlds.morph
    store_features(morph, world, q, qd_in[t, world], end_effector(morph, world, q), worlds.target[world],
                   scratch.feat, world)
    tau_out[t, world] = mlp_forward(policy, worlds.design_of_world[world], scratch.feat, world, scratch.h1,
                                    scratch.h2, world, morph[world, COL_TAU1], morph[world, COL_TAU2])


@wp.kernel(enable_backward=False)
def policy_backward(
    t: int,
    # inputs
    policy: Policy,
    worlds: Worlds,
    q_in: wp.array2d(dtype=wp.vec2),
    qd_in: wp.array2d(dtype=wp.vec2),
    adj_tau_in: wp.array2d(dtype=wp.vec2),
    # scratch
    scratch: PolicyScratch,
    # outputs (accumulated)
    adjoint: PolicyAdjoint,
):
    """Adjoint of policy_forward at step t: recompute the features and activations, then back-
    propagate through the MLP and the features into q[t], qd[t], the link lengths and the
    per-world parameter gradients (summed per design by sum_world_gradients)."""
    world = wp.tid()
    d = worlds.design_of_world[world]
    morph = worlds.morph
    q = q_in[t, world]
    store_features(morph, world, q, qd_in[t, world], end_effector(morph, world, q), worlds.target[world],
                   scratch.feat, world)
    t1 = morph[world, COL_TAU1]
    t2 = morph[world, COL_TAU2]
    tau = mlp_forward(policy, d, scratch.feat, world, scratch.h1, scratch.h2, world, t1, t2)
    g = mlp_backward(policy, d, world, scratch, tau, adj_tau_in[t, world], t1, t2, adjoint.packed_world)
    adj_q, adj_qd, adj_l1, adj_l2 = features_adjoint(morph, world, q, scratch.feat, world, g)
    adjoint.q[t, world] += adj_q
    adjoint.qd[t, world] += adj_qd
    adjoint.morph[world, COL_L1] += adj_l1
    adjoint.morph[world, COL_L2] += adj_l2


# ---- costs --------------------------------------------------------------------------------------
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
    e = end_effector(morph_in, world, q_in[t, world]) - target_in[world]
    wp.atomic_add(task_out, world, wp.dot(e, e) * inv_horizon)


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
    pen = arm_penalty(obstacles_in, k, elbow(morph_in, world, q), end_effector(morph_in, world, q),
                      morph_in[world, COL_RADIUS], margin, smooth)
    wp.atomic_add(coll_out, world, weight * pen)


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
    e = elbow(morph_in, world, q)
    ee = end_effector(morph_in, world, q)
    r = morph_in[world, COL_RADIUS]
    dist_out[world, k, 0] = segment_distance(obstacles_in, k, wp.vec2(0.0, 0.0), e, r)
    dist_out[world, k, 1] = segment_distance(obstacles_in, k, e, ee, r)


# ---- reductions and flags ------------------------------------------------------------------------
@wp.kernel(enable_backward=False)
def sum_world_gradients(
    column_offset: int,
    offsets_in: wp.array(dtype=int),
    worlds_in: wp.array(dtype=int),
    block_of_in: wp.array(dtype=int),
    lane_of_in: wp.array(dtype=int),
    grad_world_in: wp.array2d(dtype=PackedBlock),
    grad_design_out: wp.array2d(dtype=wp.float64),
):
    """grad_design_out[d, column_offset + p] (flat layout) = sum of the packed per-world gradient
    of flat parameter p (block block_of_in[p], lane lane_of_in[p]) over the worlds of design d
    (worlds_in[offsets_in[d]:offsets_in[d + 1]], ascending), in float64."""
    p, design = wp.tid()
    b = block_of_in[p]
    lane = lane_of_in[p]
    acc = wp.float64(0.0)
    for j in range(offsets_in[design], offsets_in[design + 1]):
        acc += wp.float64(grad_world_in[worlds_in[j], b][lane])
    grad_design_out[design, column_offset + p] = acc


@wp.kernel(enable_backward=False)
def write_columns(column_offset: int, values_in: wp.array2d(dtype=wp.float64), out: wp.array2d(dtype=wp.float64)):
    """out[row, column_offset + c] = values_in[row, c]."""
    row, c = wp.tid()
    out[row, column_offset + c] = values_in[row, c]


@wp.kernel(enable_backward=False)
def zero_flagged_rows(flags_in: wp.array(dtype=wp.int32), out: wp.array2d(dtype=wp.float64)):
    """out[row, :] = 0 where flags_in[row] != 0."""
    row, c = wp.tid()
    if flags_in[row] != 0:
        out[row, c] = wp.float64(0.0)


@wp.kernel(enable_backward=False)
def flag_nonfinite_rows(x_in: wp.array2d(dtype=wp.float64), bad_out: wp.array(dtype=wp.int32)):
    """bad_out[row] = 1 where any entry of the row is NaN or inf (bad_out zeroed before)."""
    row, col = wp.tid()
    if not wp.isfinite(x_in[row, col]):
        bad_out[row] = 1


# ---- the fused forward rollout: the evolutionary path (no tape, one launch per rollout) -----------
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


# ---- the fused gradient: the default gradient path (one launch, every adjoint by hand) -------------
@wp.func
def world_constants(worlds: Worlds, world: int):
    """What a gradient kernel reads once per world: (design row, target, link radius, torque
    limits tau1, tau2)."""
    morph = worlds.morph
    return (worlds.design_of_world[world], worlds.target[world], morph[world, COL_RADIUS], morph[world, COL_TAU1],
            morph[world, COL_TAU2])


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
    d, target, r, tau1, tau2 = world_constants(worlds, world)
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
        i = t % segment
        if i == 0:
            states.checkpoint_q[world, t / segment] = q
            states.checkpoint_qd[world, t / segment] = qd
        states.q[world, i] = q
        states.qd[world, i] = qd
        tau, s = closed_loop_step(params, policy, d, worlds, world, q, qd, ee, scratch, work_row, obstacles)
        q = wp.vec2(s[0], s[1])
        qd = wp.vec2(s[2], s[3])
        ee, task, coll = task_and_penalty(params, morph, world, target, r, obstacles, q, inv_h, task, coll)
    last_count = horizon - (n_segments - 1) * segment
    states.q[world, last_count] = q
    states.qd[world, last_count] = qd
    # reverse
    task_seed = 2.0 * inv_h * seeds.task[world]
    coll_seed = params.penalty_dt * seeds.coll[world]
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
                states.q[world, i] = q
                states.qd[world, i] = qd
                tau, s = closed_loop_step(params, policy, d, worlds, world, q, qd, end_effector(morph, world, q),
                                          scratch, work_row, obstacles)
                q = wp.vec2(s[0], s[1])
                qd = wp.vec2(s[2], s[3])
            states.q[world, count] = q
            states.qd[world, count] = qd
        for ir in range(count):
            i = count - 1 - ir
            g_q, g_l1, g_l2 = costs_adjoint(params, morph, world, target, r, obstacles, states.q[world, i + 1],
                                            task_seed, coll_seed)  # the costs at the pose after step i
            adj_q += g_q
            adj_m += wp.vec4(g_l1, g_l2, 0.0, 0.0)
            # step i: the policy recomputed at (q, qd), the dynamics' adjoint, then the policy's
            q = states.q[world, i]
            qd = states.qd[world, i]
            row = world + pending * row_step
            tau = policy_torque(policy, d, worlds, world, q, qd, end_effector(morph, world, q), scratch, row)
            adj_q, adj_qd, adj_tau, g_m = advance_adjoint(params, morph, world, q, qd, tau, obstacles, adj_q, adj_qd)
            adj_m += g_m
            g = mlp_adjoints(policy, d, scratch, row, tau, adj_tau, tau1, tau2)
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
