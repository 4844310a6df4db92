"""The contact step on Warp's tape (taped_steps.step): for the taped gradient path, recorded
closed-loop rollouts (diffcodesign.torch.rollout) and the open-loop rollouts.

The contact acceleration is one Warp function whose adjoint is contact_adjoint.acceleration_vjp
(Warp cannot differentiate the active-set search itself); the rest of the step, the applied
force and both integrators, is Warp's automatic adjoint. Warp takes custom adjoints only for
functions of concrete types, hence one overload per precision.
"""

from __future__ import annotations

from typing import Any

import warp as wp

from ..rows import COL_DAMP1, COL_DAMP2, COL_L1, COL_L2, COL_M_ELBOW, COL_M_TIP, COL_RADIUS, COL_RHO
from .contact import contact_acceleration_of
from .contact_adjoint import ALL_DIFFERENCED, acceleration_vjp, vec14d
from .dynamics import INTEGRATOR_RK4, applied_force


@wp.func
def _inputs(q: Any, qd: Any, force: Any, design: Any, body: Any):
    """acceleration_vjp's 14 inputs; design = (l1, l2, d1, d2), body = (radius, rho, elbow mass, tip mass)."""
    return vec14d(wp.float64(q[0]), wp.float64(q[1]), wp.float64(qd[0]), wp.float64(qd[1]), wp.float64(force[0]),
                  wp.float64(force[1]), wp.float64(design[0]), wp.float64(design[1]), wp.float64(design[2]),
                  wp.float64(design[3]), wp.float64(body[0]), wp.float64(body[1]), wp.float64(body[2]),
                  wp.float64(body[3]))


@wp.func
def _acceleration(q: Any, qd: Any, force: Any, design: Any, body: Any, dt: Any, h: Any,
                  obstacles: wp.array2d(dtype=Any), params: wp.array(dtype=Any)):
    acc, _count, _active, _pairs, _h = contact_acceleration_of(design[0], design[1], body[0], body[1], body[2], body[3],
                                                               design[2], design[3], q, qd, force, dt, h, obstacles,
                                                               params, -1)
    return acc


@wp.func
def taped_contact_acceleration(q: wp.vec2, qd: wp.vec2, force: wp.vec2, design: wp.vec4, body: wp.vec4,
                               dt: wp.float32, h: wp.float32, obstacles: wp.array2d(dtype=wp.float32),
                               params: wp.array(dtype=wp.float32)):
    """contact.contact_acceleration_of with its inputs packed (see _inputs), differentiable on a tape."""
    return _acceleration(q, qd, force, design, body, dt, h, obstacles, params)


@wp.func
def taped_contact_acceleration(q: wp.vec2d, qd: wp.vec2d, force: wp.vec2d, design: wp.vec4d,  # noqa: F811
                               body: wp.vec4d, dt: wp.float64, h: wp.float64, obstacles: wp.array2d(dtype=wp.float64),
                               params: wp.array(dtype=wp.float64)):
    return _acceleration(q, qd, force, design, body, dt, h, obstacles, params)


@wp.func_grad(taped_contact_acceleration)
def _taped_contact_acceleration_adjoint(q: wp.vec2, qd: wp.vec2, force: wp.vec2, design: wp.vec4, body: wp.vec4,
                                        dt: wp.float32, h: wp.float32, obstacles: wp.array2d(dtype=wp.float32),
                                        params: wp.array(dtype=wp.float32), adj_ret: wp.vec2):
    g, _count = acceleration_vjp(_inputs(q, qd, force, design, body), wp.float64(dt), wp.float64(h), obstacles,
                                 params, wp.vec2d(wp.float64(adj_ret[0]), wp.float64(adj_ret[1])), ALL_DIFFERENCED, 1)
    wp.adjoint[q] += wp.vec2(float(g[0]), float(g[1]))
    wp.adjoint[qd] += wp.vec2(float(g[2]), float(g[3]))
    wp.adjoint[force] += wp.vec2(float(g[4]), float(g[5]))
    wp.adjoint[design] += wp.vec4(float(g[6]), float(g[7]), float(g[8]), float(g[9]))
    wp.adjoint[body] += wp.vec4(float(g[10]), float(g[11]), float(g[12]), float(g[13]))


@wp.func_grad(taped_contact_acceleration)
def _taped_contact_acceleration_adjoint(q: wp.vec2d, qd: wp.vec2d, force: wp.vec2d, design: wp.vec4d,  # noqa: F811
                                        body: wp.vec4d, dt: wp.float64, h: wp.float64,
                                        obstacles: wp.array2d(dtype=wp.float64), params: wp.array(dtype=wp.float64),
                                        adj_ret: wp.vec2d):
    g, _count = acceleration_vjp(_inputs(q, qd, force, design, body), dt, h, obstacles, params, adj_ret,
                                 ALL_DIFFERENCED, 1)
    wp.adjoint[q] += wp.vec2d(g[0], g[1])
    wp.adjoint[qd] += wp.vec2d(g[2], g[3])
    wp.adjoint[force] += wp.vec2d(g[4], g[5])
    wp.adjoint[design] += wp.vec4d(g[6], g[7], g[8], g[9])
    wp.adjoint[body] += wp.vec4d(g[10], g[11], g[12], g[13])


@wp.func
def taped_integrate_with_contacts(morph: wp.array2d(dtype=Any), world: int, q: Any, qd: Any, tau: Any, dt: Any,
                                  integrator: int, obstacles: wp.array2d(dtype=Any), params: wp.array(dtype=Any)):
    """contact.integrate_with_contacts for the tape (Euler or RK4, the same arithmetic): the new
    (q, qd) as vec4, differentiable through taped_contact_acceleration."""
    force = applied_force(morph, world, qd, tau)
    design = wp.vector(morph[world, COL_L1], morph[world, COL_L2], morph[world, COL_DAMP1], morph[world, COL_DAMP2])
    body = wp.vector(morph[world, COL_RADIUS], morph[world, COL_RHO], morph[world, COL_M_ELBOW],
                     morph[world, COL_M_TIP])
    q_new = q
    qd_new = qd
    if integrator == INTEGRATOR_RK4:
        zero = type(dt)(0.0)
        half = type(dt)(0.5)
        a1 = taped_contact_acceleration(q, qd, force, design, body, dt, zero, obstacles, params)
        q2 = q + half * dt * qd
        v2 = qd + half * dt * a1
        a2 = taped_contact_acceleration(q2, v2, force, design, body, dt, zero, obstacles, params)
        q3 = q + half * dt * v2
        v3 = qd + half * dt * a2
        a3 = taped_contact_acceleration(q3, v3, force, design, body, dt, zero, obstacles, params)
        q4 = q + dt * v3
        v4 = qd + dt * a3
        a4 = taped_contact_acceleration(q4, v4, force, design, body, dt, zero, obstacles, params)
        sixth = dt / type(dt)(6.0)
        two = type(dt)(2.0)
        qd_new = qd + sixth * (a1 + two * a2 + two * a3 + a4)
        q_new = q + sixth * (qd + two * v2 + two * v3 + v4)
    else:
        acc = taped_contact_acceleration(q, qd, force, design, body, dt, dt, obstacles, params)
        qd_new = qd + dt * acc
        q_new = q + dt * qd_new
    return wp.vector(q_new[0], q_new[1], qd_new[0], qd_new[1])
