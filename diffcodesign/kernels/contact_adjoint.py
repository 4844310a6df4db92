"""The derivative of the contact step (contact.py): for the fused gradient's reverse sweep
(contact_step_adjoint) and for the taped paths (contact_taped.py).

The contact acceleration is differentiated in two parts. For a fixed set of contacts and active
constraints it is acc = E^-1 M H^-1 (u + rhs) (contact.py's names: E = M + h D, H = M + sum
J'J/R over the active contacts, u = sum J' aref / R, rhs the smooth force), so its derivatives in
the velocity, the applied force and the joint damping, which leave the contact geometry alone,
are written out below. The geometry's inputs (q, the link lengths and, for the taped paths, the
radius and the mass model, which move the contacts, their normals, the impedance and M) are
differenced: float64 forward differences at a relative step of 1e-7 are within ~1e-5 relative
of the derivative (the impedance, the stiffest part, varies over its 1 mm width; rounding adds
~1e-10), far below the float32 arithmetic of the rest of the sweep. Where the step changes the
active set (a contact starts or ends within it), the difference is taken on the other side, or
dropped when both sides change it. The differences collide only the pairs in contact at the
state: a pair that is not cannot start touching within the step unless it is within ~1e-7 of
contact.
"""

from __future__ import annotations

from typing import Any

import warp as wp

from ..rows import (COL_DAMP1, COL_DAMP2, COL_L1, COL_L2, COL_M_ELBOW, COL_M_TIP, COL_RADIUS, COL_RHO)
from .adjoints import applied_force_adjoint, integrate_adjoint
from .contact import CP_DMAX, CP_TIMECONST, contact_acceleration_of, may_touch
from .dynamics import INTEGRATOR_RK4, applied_force, body_inertial, mass_matrix

FD_STEP = 1.0e-7
# an Euler step whose links are this far (m) from every obstacle in float32 has no contact in
# float64 either (float32 puts a distance ~1e-8 m off): its float64 evaluation is skipped
BROADPHASE_MARGIN = 1.0e-5
# the inputs of the acceleration: q, qd, force, (l1, l2, d1, d2) the design, (radius, rho,
# elbow mass, tip mass) the rest of the morphology
vec14d = wp.types.vector(length=14, dtype=wp.float64)
vec8d = wp.types.vector(length=8, dtype=wp.float64)
vec8i = wp.types.vector(length=8, dtype=int)
DIFFERENCED = wp.constant(vec8i(0, 1, 6, 7, 10, 11, 12, 13))  # the fused path differences the first 4
DESIGN_DIFFERENCED, ALL_DIFFERENCED = 4, 8
# the scale of each differenced input below which the step is not shrunk: q (rad), link lengths
# (m), radius (m), rho (kg/m), point masses (kg)
FD_SCALES = wp.constant(vec8d(1.0, 1.0, 0.01, 0.01, 0.001, 0.1, 0.001, 0.001))


@wp.func
def acceleration_inputs(morph: wp.array2d(dtype=Any), world: int, q: Any, qd: Any, force: Any):
    """The 14 inputs of the contact acceleration of world's row at (q, qd, force), in float64."""
    return vec14d(
        wp.float64(q[0]), wp.float64(q[1]), wp.float64(qd[0]), wp.float64(qd[1]), wp.float64(force[0]),
        wp.float64(force[1]), wp.float64(morph[world, COL_L1]), wp.float64(morph[world, COL_L2]),
        wp.float64(morph[world, COL_DAMP1]), wp.float64(morph[world, COL_DAMP2]), wp.float64(morph[world, COL_RADIUS]),
        wp.float64(morph[world, COL_RHO]), wp.float64(morph[world, COL_M_ELBOW]), wp.float64(morph[world, COL_M_TIP]))


@wp.func
def _evaluate(x: vec14d, dt: wp.float64, h: wp.float64, obstacles: wp.array2d(dtype=Any),
              params: wp.array(dtype=Any), cot: wp.vec2d, pairs: int):
    """cot . acceleration at x, colliding the given pairs; the contacts and active set as one
    number, the pairs in contact, the acceleration and H (contact_acceleration_of)."""
    acc, count, active, touching, hmat = contact_acceleration_of(
        x[6], x[7], x[10], x[11], x[12], x[13], x[8], x[9], wp.vec2d(x[0], x[1]), wp.vec2d(x[2], x[3]),
        wp.vec2d(x[4], x[5]), dt, h, obstacles, params, pairs)
    return wp.dot(cot, acc), count * 64 + active, touching, acc, hmat


@wp.func
def acceleration_vjp(x: vec14d, dt: wp.float64, h: wp.float64, obstacles: wp.array2d(dtype=Any),
                     params: wp.array(dtype=Any), cot: wp.vec2d, differenced: int, always: int):
    """d/dx of cot . contact acceleration (damping implicit over h) at x, the first `differenced`
    of DIFFERENCED by differences and qd, force and damping written out (module docstring); and
    the contacts at x. Without contacts the result is zero unless `always`."""
    phi0, set0, touching, acc, hmat = _evaluate(x, dt, h, obstacles, params, cot, -1)
    grad = vec14d()
    if set0 >= 64 or always != 0:
        scales = FD_SCALES
        inputs = DIFFERENCED
        for j in range(differenced):
            i = inputs[j]
            step = wp.float64(FD_STEP) * wp.max(wp.abs(x[i]), scales[j])
            xp = x
            xp[i] = x[i] + step
            phip, setp, _tp, _ap, _hp = _evaluate(xp, dt, h, obstacles, params, cot, touching)
            g = wp.float64(0.0)
            if setp == set0:
                g = (phip - phi0) / (xp[i] - x[i])
            else:  # a contact starts or ends on this side: the other side, if it keeps the set
                xm = x
                xm[i] = x[i] - step
                phim, setm, _tm, _am, _hm = _evaluate(xm, dt, h, obstacles, params, cot, touching)
                if setm == set0:
                    g = (phi0 - phim) / (x[i] - xm[i])
            grad[i] = g
        # cot . acc = mu . (u + rhs) with lam = E^-1 cot and mu = H^-1 M lam
        m1, r1, i1 = body_inertial(x[6], x[11], x[12])
        m2, r2, i2 = body_inertial(x[7], x[11], x[13])
        m11, m12, m22 = mass_matrix(x[6], m1, r1, i1, m2, r2, i2, wp.cos(x[1]))
        e11 = m11 + h * x[8]
        e22 = m22 + h * x[9]
        edet = e11 * e22 - m12 * m12
        lam = wp.vec2d((e22 * cot[0] - m12 * cot[1]) / edet, (e11 * cot[1] - m12 * cot[0]) / edet)
        ml = wp.vec2d(m11 * lam[0] + m12 * lam[1], m12 * lam[0] + m22 * lam[1])
        hdet = hmat[0] * hmat[2] - hmat[1] * hmat[1]
        mu = wp.vec2d((hmat[2] * ml[0] - hmat[1] * ml[1]) / hdet, (hmat[0] * ml[1] - hmat[1] * ml[0]) / hdet)
        # the force enters rhs alone
        grad[4] = mu[0]
        grad[5] = mu[1]
        # the velocity: Coriolis in rhs, -D qd in rhs, and -b (H - M) qd in u (aref's damping)
        hc = m2 * x[6] * r2 * wp.sin(x[1])
        two = wp.float64(2.0)
        b = two / (wp.float64(params[CP_DMAX]) * wp.max(wp.float64(params[CP_TIMECONST]), two * dt))
        extra = wp.vec2d((hmat[0] - m11) * mu[0] + (hmat[1] - m12) * mu[1],
                         (hmat[1] - m12) * mu[0] + (hmat[2] - m22) * mu[1])
        grad[2] = mu[0] * two * hc * x[3] - mu[1] * two * hc * x[2] - x[8] * mu[0] - b * extra[0]
        grad[3] = mu[0] * two * hc * (x[2] + x[3]) - x[9] * mu[1] - b * extra[1]
        # the damping: in E, and as -d qd in rhs
        grad[8] = -h * lam[0] * acc[0] - mu[0] * x[2]
        grad[9] = -h * lam[1] * acc[1] - mu[1] * x[3]
    return grad, set0 / 64


@wp.func
def _with_state(x: vec14d, q: wp.vec2d, qd: wp.vec2d):
    y = x
    y[0] = q[0]
    y[1] = q[1]
    y[2] = qd[0]
    y[3] = qd[1]
    return y


@wp.func
def _part(g: vec14d, i: int):
    return wp.vec2d(g[i], g[i + 1])


@wp.func
def _rk4_adjoint(x: vec14d, dt: wp.float64, obstacles: wp.array2d(dtype=float), params: wp.array(dtype=float),
                 adj_q_new: wp.vec2d, adj_qd_new: wp.vec2d):
    """Adjoint of contact.integrate_with_contacts' RK4 step at x (float64): d/dx of adj_q_new . q'
    + adj_qd_new . qd' with the q and qd parts the start state's; and the contacts over its four
    stages (0: all zero, the free step's adjoint applies)."""
    zero = wp.float64(0.0)
    half = wp.float64(0.5) * dt
    none = wp.vec2d(zero, zero)
    q = wp.vec2d(x[0], x[1])
    qd = wp.vec2d(x[2], x[3])
    _p1, s1, _t1, a1, _h1 = _evaluate(x, dt, zero, obstacles, params, none, -1)
    q2 = q + half * qd
    v2 = qd + half * a1
    x2 = _with_state(x, q2, v2)
    _p2, s2, _t2, a2, _h2 = _evaluate(x2, dt, zero, obstacles, params, none, -1)
    q3 = q + half * v2
    v3 = qd + half * a2
    x3 = _with_state(x, q3, v3)
    _p3, s3, _t3, a3, _h3 = _evaluate(x3, dt, zero, obstacles, params, none, -1)
    x4 = _with_state(x, q + dt * v3, qd + dt * a3)
    _p4, s4, _t4, _a4, _h4 = _evaluate(x4, dt, zero, obstacles, params, none, -1)
    count = (s1 + s2 + s3 + s4) / 64
    grad = vec14d()
    if count > 0:
        sixth = dt / wp.float64(6.0)
        two = wp.float64(2.0)
        g4, _c4 = acceleration_vjp(x4, dt, zero, obstacles, params, sixth * adj_qd_new, DESIGN_DIFFERENCED, 1)
        adj_v4 = sixth * adj_q_new + _part(g4, 2)
        adj_q4 = _part(g4, 0)
        g3, _c3 = acceleration_vjp(x3, dt, zero, obstacles, params, dt * adj_v4 + two * sixth * adj_qd_new,
                                   DESIGN_DIFFERENCED, 1)
        adj_v3 = dt * adj_q4 + two * sixth * adj_q_new + _part(g3, 2)
        adj_q3 = _part(g3, 0)
        g2, _c2 = acceleration_vjp(x2, dt, zero, obstacles, params, half * adj_v3 + two * sixth * adj_qd_new,
                                   DESIGN_DIFFERENCED, 1)
        adj_v2 = half * adj_q3 + two * sixth * adj_q_new + _part(g2, 2)
        adj_q2 = _part(g2, 0)
        g1, _c1 = acceleration_vjp(x, dt, zero, obstacles, params, half * adj_v2 + sixth * adj_qd_new,
                                   DESIGN_DIFFERENCED, 1)
        grad = g1 + g2 + g3 + g4
        adj_q = adj_q_new + adj_q4 + adj_q3 + adj_q2 + _part(g1, 0)
        adj_qd = adj_qd_new + adj_v4 + adj_v3 + half * adj_q2 + adj_v2 + sixth * adj_q_new + _part(g1, 2)
        grad = _with_state(grad, adj_q, adj_qd)
    return grad, count


@wp.func
def contact_step_adjoint(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, tau: wp.vec2, dt: float,
                         integrator: int, obstacles: wp.array2d(dtype=float), params: wp.array(dtype=float),
                         adj_q_new: wp.vec2, adj_qd_new: wp.vec2):
    """Adjoint of integrate_with_contacts (as adjoints.integrate_adjoint for the free step): returns
    (adj q, adj qd, adj tau, adj design columns vec4(l1, l2, d1, d2)). A step without contacts
    is the free step, whose hand-written adjoint is exact."""
    force = applied_force(morph, world, qd, tau)
    x = acceleration_inputs(morph, world, q, qd, force)
    h64 = wp.float64(dt)
    grad = vec14d()
    count = int(0)
    if integrator == INTEGRATOR_RK4:
        grad, count = _rk4_adjoint(x, h64, obstacles, params, wp.vec2d(adj_q_new), wp.vec2d(adj_qd_new))
    elif may_touch(morph, world, q, obstacles, BROADPHASE_MARGIN):  # qd' = qd + dt acc(q, qd, force), q' = q + dt qd'
        adj_v = wp.vec2d(adj_qd_new + dt * adj_q_new)
        grad, count = acceleration_vjp(x, h64, h64, obstacles, params, h64 * adj_v, DESIGN_DIFFERENCED, 0)
        grad = _with_state(grad, wp.vec2d(adj_q_new) + _part(grad, 0), adj_v + _part(grad, 2))
    adj_q = wp.vec2(float(grad[0]), float(grad[1]))
    adj_qd = wp.vec2(float(grad[2]), float(grad[3]))
    adj_tau = wp.vec2(0.0, 0.0)
    adj_m = wp.vec4(float(grad[6]), float(grad[7]), float(grad[8]), float(grad[9]))
    if count > 0:
        f_qd, adj_tau = applied_force_adjoint(morph, world, qd, tau, wp.vec2(float(grad[4]), float(grad[5])))
        adj_qd += f_qd
    else:
        adj_q, adj_qd, adj_tau, adj_m = integrate_adjoint(morph, world, q, qd, tau, dt, integrator, adj_q_new,
                                                          adj_qd_new)
    return adj_q, adj_qd, adj_tau, adj_m
