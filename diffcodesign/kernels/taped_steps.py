"""The per-step kernels of the rollouts on Warp's tape: the open-loop step (free or with MuJoCo's
contacts), the kinematics, the policy's forward and hand-written backward, and the task and
collision costs. One thread is one world (``world = wp.tid()``); arguments inputs first, then
outputs; trajectories time-major, ``q: (T+1, nworld) vec2``.

Differentiated by Warp: ``step``, ``forward_kinematics``, ``task_cost``, ``collision_cost`` (no
loop carries a variable except over ``wp.static`` ranges; the contact acceleration brings its
own adjoint, contact_taped.py). The policy's adjoint is ``policy_backward`` (by hand, see
mlp.py), recorded on the tape with ``Tape.record_func`` by the taped gradient path.
"""

from __future__ import annotations

from typing import Any

import warp as wp

from ..rows import COL_L1, COL_L2, COL_RADIUS, COL_TAU1, COL_TAU2
from .contact_taped import taped_integrate_with_contacts
from .dynamics import elbow, end_effector, integrate
from .geometry import arm_penalty
from .launch_structs import PolicyAdjoint, Worlds
from .mlp import Policy, PolicyScratch, features_adjoint, mlp_backward, mlp_forward, store_features


@wp.kernel
def step(
    t: int, morph_in: wp.array2d(dtype=Any), tau_in: wp.array2d(dtype=Any), dt: Any, integrator: int,  # inputs
    contact: int, obstacles_in: wp.array2d(dtype=Any), contact_params_in: wp.array(dtype=Any),
    q_io: wp.array2d(dtype=Any), qd_io: wp.array2d(dtype=Any),  # outputs
):
    """q_io[t+1], qd_io[t+1] from q_io[t], qd_io[t] and torque tau_in[t]; with MuJoCo's contacts
    against obstacles_in when contact != 0. Shapes (T+1, nworld); float32 (vec2) or float64
    (vec2d) throughout."""
    world = wp.tid()
    q = q_io[t, world]
    qd = qd_io[t, world]
    tau = tau_in[t, world]
    s = wp.vector(dt, dt, dt, dt)
    if contact != 0:
        s = taped_integrate_with_contacts(morph_in, world, q, qd, tau, dt, integrator, obstacles_in, contact_params_in)
    else:
        s = integrate(morph_in, world, q, qd, tau, dt, integrator)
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
                       "obstacles_in": wp.array2d(dtype=_scalar), "contact_params_in": wp.array(dtype=_scalar),
                       "q_io": wp.array2d(dtype=_vec), "qd_io": wp.array2d(dtype=_vec)})
    wp.overload(forward_kinematics, {"morph_in": wp.array2d(dtype=_scalar), "q_in": wp.array2d(dtype=_vec),
                                     "elbow_out": wp.array2d(dtype=_vec), "ee_out": wp.array2d(dtype=_vec)})


@wp.kernel(enable_backward=False)
def policy_forward(
    t: int,
    policy: Policy, worlds: Worlds, q_in: wp.array2d(dtype=wp.vec2), qd_in: wp.array2d(dtype=wp.vec2),  # inputs
    scratch: PolicyScratch,  # scratch (features and activations, overwritten)
    tau_out: wp.array2d(dtype=wp.vec2),  # output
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
    policy: Policy, worlds: Worlds, q_in: wp.array2d(dtype=wp.vec2), qd_in: wp.array2d(dtype=wp.vec2),  # inputs
    adj_tau_in: wp.array2d(dtype=wp.vec2),
    scratch: PolicyScratch,  # scratch
    adjoint: PolicyAdjoint,  # outputs (accumulated)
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
    t: int, inv_horizon: float, morph_in: wp.array2d(dtype=float), target_in: wp.array(dtype=wp.vec2),  # inputs
    q_in: wp.array2d(dtype=wp.vec2),
    task_out: wp.array(dtype=float),  # outputs
):
    """task_out[world] += ||p_t - x*||^2 / T for the pose q_in[t]."""
    world = wp.tid()
    e = end_effector(morph_in, world, q_in[t, world]) - target_in[world]
    wp.atomic_add(task_out, world, wp.dot(e, e) * inv_horizon)


@wp.kernel
def collision_cost(
    t: int, weight: float, margin: float, smooth: float, morph_in: wp.array2d(dtype=float),  # inputs
    obstacles_in: wp.array2d(dtype=float), q_in: wp.array2d(dtype=wp.vec2),
    coll_out: wp.array(dtype=float),  # outputs
):
    """coll_out[world] += weight * penalty of both links against obstacle k at pose q_in[t]."""
    world, k = wp.tid()
    q = q_in[t, world]
    pen = arm_penalty(obstacles_in, k, elbow(morph_in, world, q), end_effector(morph_in, world, q),
                      morph_in[world, COL_RADIUS], margin, smooth)
    wp.atomic_add(coll_out, world, weight * pen)
