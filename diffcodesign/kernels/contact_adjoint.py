"""The adjoint of the contact step (contact.py), for the fused gradient's reverse sweep."""

from __future__ import annotations

from typing import Any

import warp as wp

from ..rows import COL_DAMP1, COL_DAMP2, COL_L1, COL_L2, COL_M_ELBOW, COL_M_TIP, COL_RADIUS, COL_RHO
from .adjoints import applied_force_adjoint, integrate_adjoint
from .contact import contact_acceleration_of
from .dynamics import INTEGRATOR_EULER, applied_force

# The contact step is differentiated by forward differences of its float64 evaluation at the
# float32 state: for a fixed set of contacts and active constraints it is smooth, and with a
# relative step of 1e-7 a float64 forward difference is within ~1e-5 relative of the derivative
# (the impedance, the stiffest part, varies over its 1 mm width; rounding adds ~1e-10), far
# below the float32 arithmetic of the rest of the sweep. Where the step changes the active set
# (a contact starts or ends within it), the difference is taken on the other side, or dropped
# when both sides change it.
FD_STEP = 1.0e-7
# the scale of each input below which the step is not shrunk: q (rad), qd (rad/s), force (N m),
# link lengths (m), damping (N m s/rad)
vec10d = wp.types.vector(length=10, dtype=wp.float64)  # the differenced inputs: q, qd, force, l1, l2, d1, d2
FD_SCALES = wp.constant(vec10d(1.0, 1.0, 1.0, 1.0, 0.01, 0.01, 0.1, 0.1, 0.01, 0.01))


@wp.func
def _projected_acceleration(x: Any, fixed: Any, dt: Any, obstacles: wp.array2d(dtype=Any),
                            params: wp.array(dtype=Any), cot: Any, pairs: int):
    """cot . acceleration at x = (q, qd, force, l1, l2, d1, d2) (float64), fixed = (radius,
    rho, elbow mass, tip mass), colliding the given pairs; the contacts and active set as one
    number, and the pairs in contact."""
    acc, count, active, touching = contact_acceleration_of(x[6], x[7], fixed[0], fixed[1], fixed[2], fixed[3], x[8],
                                                           x[9], wp.vector(x[0], x[1]), wp.vector(x[2], x[3]),
                                                           wp.vector(x[4], x[5]), dt, obstacles, params, pairs)
    return wp.dot(cot, acc), count * 64 + active, touching


@wp.func
def contact_acceleration_vjp(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, force: wp.vec2,
                             dt: float, obstacles: wp.array2d(dtype=float), params: wp.array(dtype=float),
                             cot: wp.vec2):
    """(d/dq, d/dqd, d/dforce, d/d(l1, l2, d1, d2)) of cot . contact acceleration, by float64
    differences (see FD_STEP); and the number of contacts at the state (0: all zero). The
    differences collide only the pairs in contact at the state: a pair that is not cannot start
    touching within the step unless it is within ~1e-7 of contact."""
    x = vec10d(
        wp.float64(q[0]), wp.float64(q[1]), wp.float64(qd[0]), wp.float64(qd[1]), wp.float64(force[0]),
        wp.float64(force[1]), wp.float64(morph[world, COL_L1]), wp.float64(morph[world, COL_L2]),
        wp.float64(morph[world, COL_DAMP1]), wp.float64(morph[world, COL_DAMP2]))
    fixed = wp.vec4d(wp.float64(morph[world, COL_RADIUS]), wp.float64(morph[world, COL_RHO]),
                     wp.float64(morph[world, COL_M_ELBOW]), wp.float64(morph[world, COL_M_TIP]))
    h64 = wp.float64(dt)
    c64 = wp.vec2d(wp.float64(cot[0]), wp.float64(cot[1]))
    scales = FD_SCALES
    phi0, set0, touching = _projected_acceleration(x, fixed, h64, obstacles, params, c64, -1)
    grad = vec10d()
    for i in range(10 * wp.where(set0 >= 64, 1, 0)):
        h = wp.float64(FD_STEP) * wp.max(wp.abs(x[i]), scales[i])
        xp = x
        xp[i] = x[i] + h
        phip, setp, _tp = _projected_acceleration(xp, fixed, h64, obstacles, params, c64, touching)
        g = wp.float64(0.0)
        if setp == set0:
            g = (phip - phi0) / (xp[i] - x[i])
        else:  # a contact starts or ends on this side: the other side, if it keeps the set
            xm = x
            xm[i] = x[i] - h
            phim, setm, _tm = _projected_acceleration(xm, fixed, h64, obstacles, params, c64, touching)
            if setm == set0:
                g = (phi0 - phim) / (x[i] - xm[i])
        grad[i] = g
    return (wp.vec2(float(grad[0]), float(grad[1])), wp.vec2(float(grad[2]), float(grad[3])),
            wp.vec2(float(grad[4]), float(grad[5])),
            wp.vec4(float(grad[6]), float(grad[7]), float(grad[8]), float(grad[9])), set0 / 64)


@wp.func
def contact_step_adjoint(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, tau: wp.vec2, dt: float,
                         obstacles: wp.array2d(dtype=float), params: wp.array(dtype=float), adj_q_new: wp.vec2,
                         adj_qd_new: wp.vec2):
    """Adjoint of integrate_with_contacts (as adjoints.integrate_adjoint for the free step): returns
    (adj q, adj qd, adj tau, adj design columns vec4(l1, l2, d1, d2)). A step without contacts
    at its start is the free Euler step, whose hand-written adjoint is exact."""
    force = applied_force(morph, world, qd, tau)
    # qd' = qd + dt acc(q, qd, force), q' = q + dt qd'
    adj_v = adj_qd_new + dt * adj_q_new
    gq, gv, gf, gm, count = contact_acceleration_vjp(morph, world, q, qd, force, dt, obstacles, params, dt * adj_v)
    adj_q = adj_q_new + gq
    adj_qd = adj_v + gv
    adj_tau = wp.vec2(0.0, 0.0)
    if count > 0:
        f_qd, adj_tau = applied_force_adjoint(morph, world, qd, tau, gf)
        adj_qd += f_qd
    else:
        adj_q, adj_qd, adj_tau, gm = integrate_adjoint(morph, world, q, qd, tau, dt, INTEGRATOR_EULER, adj_q_new,
                                                       adj_qd_new)
    return adj_q, adj_qd, adj_tau, gm
