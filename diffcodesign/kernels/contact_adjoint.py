"""The adjoint of the contact step (contact.py), for the fused gradient's reverse sweep."""

from __future__ import annotations

from typing import Any

import warp as wp

from ..rows import COL_DAMP1, COL_DAMP2, COL_L1, COL_L2, COL_M_ELBOW, COL_M_TIP, COL_RADIUS, COL_RHO
from .adjoints import applied_force_adjoint, integrate_adjoint
from .contact import CP_DMAX, CP_TIMECONST, contact_acceleration_of
from .dynamics import INTEGRATOR_EULER, applied_force, body_inertial, mass_matrix

# The contact acceleration is differentiated in two parts. For a fixed set of contacts and
# active constraints it is acc = E^-1 M H^-1 (u + rhs) (contact.py's names: E = M + dt D, H = M +
# sum J'J/R over the active contacts, u = sum J' aref / R, rhs the smooth force), so its
# derivatives in the velocity, the applied force and the joint damping, which leave the contact
# geometry alone, are written out below. The geometry's inputs (q and the link lengths move the
# contacts, their normals, the impedance and M) are differenced: float64 forward differences at
# the float32 state with a relative step of 1e-7 are within ~1e-5 relative of the derivative (the
# impedance, the stiffest part, varies over its 1 mm width; rounding adds ~1e-10), far below the
# float32 arithmetic of the rest of the sweep. Where the step changes the active set (a contact
# starts or ends within it), the difference is taken on the other side, or dropped when both
# sides change it.
FD_STEP = 1.0e-7
vec10d = wp.types.vector(length=10, dtype=wp.float64)  # the inputs: q, qd, force, l1, l2, d1, d2
GEOMETRY_INPUTS = wp.constant(wp.vec4i(0, 1, 6, 7))  # the differenced ones: q, l1, l2
# the scale of each differenced input below which the step is not shrunk: q (rad), link lengths (m)
FD_SCALES = wp.constant(wp.vec4d(1.0, 1.0, 0.01, 0.01))


@wp.func
def _projected_acceleration(x: Any, fixed: Any, dt: Any, obstacles: wp.array2d(dtype=Any),
                            params: wp.array(dtype=Any), cot: Any, pairs: int):
    """cot . acceleration at x = (q, qd, force, l1, l2, d1, d2) (float64), fixed = (radius,
    rho, elbow mass, tip mass), colliding the given pairs; the contacts and active set as one
    number, the pairs in contact, the acceleration and H (contact_acceleration_of)."""
    acc, count, active, touching, h = contact_acceleration_of(x[6], x[7], fixed[0], fixed[1], fixed[2], fixed[3],
                                                              x[8], x[9], wp.vector(x[0], x[1]),
                                                              wp.vector(x[2], x[3]), wp.vector(x[4], x[5]), dt,
                                                              obstacles, params, pairs)
    return wp.dot(cot, acc), count * 64 + active, touching, acc, h


@wp.func
def contact_acceleration_vjp(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, force: wp.vec2,
                             dt: float, obstacles: wp.array2d(dtype=float), params: wp.array(dtype=float),
                             cot: wp.vec2):
    """(d/dq, d/dqd, d/dforce, d/d(l1, l2, d1, d2)) of cot . contact acceleration (see the note
    above), and the number of contacts at the state (0: all zero). The differences collide only
    the pairs in contact at the state: a pair that is not cannot start touching within the step
    unless it is within ~1e-7 of contact."""
    x = vec10d(
        wp.float64(q[0]), wp.float64(q[1]), wp.float64(qd[0]), wp.float64(qd[1]), wp.float64(force[0]),
        wp.float64(force[1]), wp.float64(morph[world, COL_L1]), wp.float64(morph[world, COL_L2]),
        wp.float64(morph[world, COL_DAMP1]), wp.float64(morph[world, COL_DAMP2]))
    fixed = wp.vec4d(wp.float64(morph[world, COL_RADIUS]), wp.float64(morph[world, COL_RHO]),
                     wp.float64(morph[world, COL_M_ELBOW]), wp.float64(morph[world, COL_M_TIP]))
    h64 = wp.float64(dt)
    c64 = wp.vec2d(wp.float64(cot[0]), wp.float64(cot[1]))
    phi0, set0, touching, acc, hmat = _projected_acceleration(x, fixed, h64, obstacles, params, c64, -1)
    grad = vec10d()
    if set0 >= 64:
        scales = FD_SCALES
        inputs = GEOMETRY_INPUTS
        for j in range(4):
            i = inputs[j]
            h = wp.float64(FD_STEP) * wp.max(wp.abs(x[i]), scales[j])
            xp = x
            xp[i] = x[i] + h
            phip, setp, _tp, _ap, _hp = _projected_acceleration(xp, fixed, h64, obstacles, params, c64, touching)
            g = wp.float64(0.0)
            if setp == set0:
                g = (phip - phi0) / (xp[i] - x[i])
            else:  # a contact starts or ends on this side: the other side, if it keeps the set
                xm = x
                xm[i] = x[i] - h
                phim, setm, _tm, _am, _hm = _projected_acceleration(xm, fixed, h64, obstacles, params, c64, touching)
                if setm == set0:
                    g = (phi0 - phim) / (x[i] - xm[i])
            grad[i] = g
        # cot . acc = mu . (u + rhs) with lam = E^-1 cot and mu = H^-1 M lam
        m1, r1, i1 = body_inertial(x[6], fixed[1], fixed[2])
        m2, r2, i2 = body_inertial(x[7], fixed[1], fixed[3])
        m11, m12, m22 = mass_matrix(x[6], m1, r1, i1, m2, r2, i2, wp.cos(x[1]))
        e11 = m11 + h64 * x[8]
        e22 = m22 + h64 * x[9]
        edet = e11 * e22 - m12 * m12
        lam = wp.vec2d((e22 * c64[0] - m12 * c64[1]) / edet, (e11 * c64[1] - m12 * c64[0]) / edet)
        ml = wp.vec2d(m11 * lam[0] + m12 * lam[1], m12 * lam[0] + m22 * lam[1])
        hdet = hmat[0] * hmat[2] - hmat[1] * hmat[1]
        mu = wp.vec2d((hmat[2] * ml[0] - hmat[1] * ml[1]) / hdet, (hmat[0] * ml[1] - hmat[1] * ml[0]) / hdet)
        # the force enters rhs alone
        grad[4] = mu[0]
        grad[5] = mu[1]
        # the velocity: Coriolis in rhs, -D qd in rhs, and -b (H - M) qd in u (aref's damping)
        hc = m2 * x[6] * r2 * wp.sin(x[1])
        two = wp.float64(2.0)
        tc = wp.max(wp.float64(params[CP_TIMECONST]), two * h64)
        b = two / (wp.float64(params[CP_DMAX]) * tc)
        extra = wp.vec2d((hmat[0] - m11) * mu[0] + (hmat[1] - m12) * mu[1],
                         (hmat[1] - m12) * mu[0] + (hmat[2] - m22) * mu[1])
        grad[2] = mu[0] * two * hc * x[3] - mu[1] * two * hc * x[2] - x[8] * mu[0] - b * extra[0]
        grad[3] = mu[0] * two * hc * (x[2] + x[3]) - x[9] * mu[1] - b * extra[1]
        # the damping: in E, and as -d qd in rhs
        grad[8] = -h64 * lam[0] * acc[0] - mu[0] * x[2]
        grad[9] = -h64 * lam[1] * acc[1] - mu[1] * x[3]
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
