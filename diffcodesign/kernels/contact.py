"""MuJoCo's soft contacts for the arm: detection, the constraint solve, the step with them.

The law is MuJoCo's (docs/simulator.md, "Contacts"), for frictionless contacts (condim 1) between
the two link capsules and the obstacles, found by MuJoCo's collision functions (collision.py;
the step's adjoint is in contact_adjoint.py). For each contact
(signed distance r, normal n from the obstacle to the link, point p midway between the surfaces):

    J      = n . dp/dq at p                    (one row; 2 joints)
    imp    = solimp's sigmoid in |r|           (dmin, dmax, width, midpoint, power)
    k, b   = 1 / (dmax^2 tc^2 zeta^2), 2 / (dmax tc)   with tc = max(solref's tc, 2 dt)
    aref   = -b J qd - k imp r
    R      = (1 - imp) / imp * invweight0(link) (MuJoCo's diagonal approximation of J M^-1 J^T:
             the link body's translational inverse weight at q = 0)

and the constrained acceleration minimises MuJoCo's primal problem
``1/2 (a - a0)' M (a - a0) + sum_active 1/(2R) (J a - aref)^2`` (active: J a < aref), solved
exactly here by trying every active set of the (at most MAX_CONTACTS) contacts: the problem is
strictly convex, so exactly one active set is consistent. The Euler step then integrates the
constraint force with implicit damping, as ``mj_Euler`` does:
``(M + dt D) acc = force + bias - D qd + J' f``; RK4 (``mj_RungeKutta``) detects and solves
the contacts again at each of its four stages, with damping explicit.

Every function is generic over the float type, like dynamics.py: the open-loop rollout compiles
them in float32 and float64.
"""

from __future__ import annotations

from typing import Any

import warp as wp

from ..rows import (COL_DAMP1, COL_DAMP2, COL_L1, COL_L2, COL_M_ELBOW, COL_M_TIP, COL_RADIUS, COL_RHO,
                    OBSTACLE_CIRCLE, OBSTACLE_HALF_HEIGHT)
from .collision import capsule_box, circle_contact, no_contact
from .dynamics import INTEGRATOR_RK4, applied_force, body_inertial, mass_matrix

MAX_CONTACTS = 6  # contacts held per step (a link on a box can make 2)
PAIR_BITS = 30  # (obstacle, link) pairs tracked as bits of an int: obstacles 0-14
# the contact-parameter row (ContactModel.row): solref then solimp
CP_TIMECONST, CP_DAMPRATIO, CP_DMIN, CP_DMAX, CP_WIDTH, CP_MIDPOINT, CP_POWER = 0, 1, 2, 3, 4, 5, 6
CONTACT_PARAMETERS = 7


@wp.func
def impedance(r: Any, params: wp.array(dtype=Any)):
    """MuJoCo's impedance d(r) in (0, 1): dmin at r = 0 rising to dmax at |r| >= width, through a
    power sigmoid with its inflection at the midpoint."""
    one = type(r)(1.0)
    dmin = type(r)(params[CP_DMIN])
    dmax = type(r)(params[CP_DMAX])
    x = wp.abs(r) / type(r)(params[CP_WIDTH])
    mid = type(r)(params[CP_MIDPOINT])
    power = type(r)(params[CP_POWER])
    y = one
    if x < one:
        if x <= mid:
            y = wp.pow(x, power) / wp.pow(mid, power - one)
        else:
            y = one - wp.pow(one - x, power) / wp.pow(one - mid, power - one)
    return dmin + y * (dmax - dmin)


@wp.func
def inverse_weights(l1: Any, l2: Any, rho: Any, m_elbow: Any, m_tip: Any):
    """(link 1, link 2) translational inverse weights at q = 0: trace(Jc M^-1 Jc')/3 with Jc the
    Jacobian of the body's centre of mass (MuJoCo's body_invweight0 for this arm)."""
    m1, r1, i1 = body_inertial(l1, rho, m_elbow)
    m2, r2, i2 = body_inertial(l2, rho, m_tip)
    m11, m12, m22 = mass_matrix(l1, m1, r1, i1, m2, r2, i2, type(l1)(1.0))
    det = m11 * m22 - m12 * m12
    three = type(l1)(3.0)
    w1 = r1 * r1 * m22 / det / three
    j1 = l1 + r2
    w2 = (j1 * j1 * m22 - type(l1)(2.0) * j1 * r2 * m12 + r2 * r2 * m11) / det / three
    return w1, w2


@wp.func
def perpendicular(v: Any):
    """z x v in the plane: the velocity of a point v rotating about the origin at unit rate."""
    return wp.vector(-v[1], v[0])


@wp.func
def may_touch(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, obstacles: wp.array2d(dtype=float),
              margin: float):
    """Whether a link at q comes within margin of any obstacle (a box by its bounding circle): where
    it does not, contact_acceleration_of finds no contact."""
    radius = morph[world, COL_RADIUS]
    elbow = wp.vec2(morph[world, COL_L1] * wp.cos(q[0]), morph[world, COL_L1] * wp.sin(q[0]))
    a2 = q[0] + q[1]
    tip = elbow + morph[world, COL_L2] * wp.vec2(wp.cos(a2), wp.sin(a2))
    near = int(0)
    for k in range(obstacles.shape[0]):
        center = wp.vec2(obstacles[k, 1], obstacles[k, 2])
        reach = obstacles[k, 3]
        if int(obstacles[k, 0]) != OBSTACLE_CIRCLE:
            reach = wp.sqrt(obstacles[k, 3] * obstacles[k, 3] + obstacles[k, 4] * obstacles[k, 4])
        d1, _n1, _p1 = circle_contact(wp.vec2(0.0, 0.0), elbow, center, reach, radius)
        d2, _n2, _p2 = circle_contact(elbow, tip, center, reach, radius)
        if wp.min(d1, d2) <= margin:
            near = 1
    return near == 1


@wp.func
def contact_acceleration(morph: wp.array2d(dtype=Any), world: int, q: Any, qd: Any, force: Any, dt: Any, h: Any,
                         obstacles: wp.array2d(dtype=Any), params: wp.array(dtype=Any)):
    """contact_acceleration_of world's morphology row, in the precision of dt."""
    return contact_acceleration_of(type(dt)(morph[world, COL_L1]), type(dt)(morph[world, COL_L2]), type(dt)(morph[world, COL_RADIUS]),
                                   type(dt)(morph[world, COL_RHO]), type(dt)(morph[world, COL_M_ELBOW]), type(dt)(morph[world, COL_M_TIP]),
                                   type(dt)(morph[world, COL_DAMP1]), type(dt)(morph[world, COL_DAMP2]), q, qd, force, dt,
                                   h, obstacles, params, -1)


@wp.func
def contact_acceleration_of(l1: Any, l2: Any, radius: Any, rho: Any, m_elbow: Any, m_tip: Any, d1: Any, d2: Any,
                            q: Any, qd: Any, force: Any, dt: Any, h: Any, obstacles: wp.array2d(dtype=Any),
                            params: wp.array(dtype=Any), pairs: int):
    """The acceleration with MuJoCo's contact forces (module docstring) at timestep dt, damping
    taken implicitly over h (dt: mj_Euler's; 0: the explicit acceleration of RK4's stages),
    computed in the precision of dt whatever the arrays' (the gradient evaluates it in float64
    from float32 rows); returns (acceleration, contacts found, the active set as a bit mask, the
    (obstacle, link) pairs in contact as bits 2 obstacle + link). pairs: the pairs to collide, as
    such bits (-1: all; obstacles from PAIR_BITS / 2 on are always collided); and H = M + sum of
    the active contacts' J'J/R as (h11, h12, h22), which the adjoint needs."""
    zero = type(dt)(0.0)
    one = type(dt)(1.0)
    m1, r1, i1 = body_inertial(l1, rho, m_elbow)
    m2, r2, i2 = body_inertial(l2, rho, m_tip)
    m11, m12, m22 = mass_matrix(l1, m1, r1, i1, m2, r2, i2, wp.cos(q[1]))
    hc = m2 * l1 * r2 * wp.sin(q[1])
    rhs1 = force[0] + hc * (type(dt)(2.0) * qd[0] * qd[1] + qd[1] * qd[1]) - d1 * qd[0]
    rhs2 = force[1] - hc * qd[0] * qd[0] - d2 * qd[1]

    elbow = wp.vector(l1 * wp.cos(q[0]), l1 * wp.sin(q[0]))
    a2 = q[0] + q[1]
    # solref with MuJoCo's safety clamp (time constant at least 2 dt)
    tc = wp.max(type(dt)(params[CP_TIMECONST]), type(dt)(2.0) * dt)
    dmax = type(dt)(params[CP_DMAX])
    zeta = type(dt)(params[CP_DAMPRATIO])
    stiffness = one / (dmax * dmax * tc * tc * zeta * zeta)
    damping = type(dt)(2.0) / (dmax * tc)

    # up to MAX_CONTACTS rows: J's entries for the two joints, aref, the impedance and then 1/R
    imps = wp.vector(zero, zero, zero, zero, zero, zero)
    on_second = wp.vector(zero, zero, zero, zero, zero, zero)  # 1: the row is link 2's
    jb = wp.vector(zero, zero, zero, zero, zero, zero)
    jc = wp.vector(zero, zero, zero, zero, zero, zero)
    aref = wp.vector(zero, zero, zero, zero, zero, zero)
    inv_r = wp.vector(zero, zero, zero, zero, zero, zero)
    count = int(0)
    lengths = wp.vector(l1, l2)
    touching = int(0)
    for k in range(obstacles.shape[0]):
        center = wp.vector(type(dt)(obstacles[k, 1]), type(dt)(obstacles[k, 2]))
        ca = wp.cos(type(dt)(obstacles[k, 5]))  # from the angle, as MuJoCo builds the box's frame
        sa = wp.sin(type(dt)(obstacles[k, 5]))
        for link in range(2):
            bit = 2 * k + link
            collide = pairs == -1 or bit >= PAIR_BITS or ((pairs >> bit) & 1) == 1
            start = wp.vector(zero, zero)
            angle = q[0]
            if link == 1:
                start = elbow
                angle = a2
            half = type(dt)(0.5) * lengths[link]
            axis = wp.vector(wp.cos(angle), wp.sin(angle))
            found, dist0, dist1, normal0, normal1, point0, point1 = no_contact(zero)
            is_circle = int(obstacles[k, 0]) == OBSTACLE_CIRCLE
            segment_end = start + lengths[link] * axis
            if collide and not is_circle:  # a box whose bounding circle is out of reach cannot touch
                a_half = type(dt)(obstacles[k, 3])
                b_half = type(dt)(obstacles[k, 4])
                reach, _n, _p = circle_contact(start, segment_end, center, wp.sqrt(a_half * a_half + b_half * b_half),
                                               radius)
                if reach > zero:
                    collide = False
            if collide and is_circle:
                dist0, normal0, point0 = circle_contact(start, segment_end, center, type(dt)(obstacles[k, 3]), radius)
                if dist0 <= zero:
                    found = 1
            elif collide:  # in the box's frame and back
                rel = start + half * axis - center
                p = wp.vector(ca * rel[0] + sa * rel[1], -sa * rel[0] + ca * rel[1])
                u = wp.vector(ca * axis[0] + sa * axis[1], -sa * axis[0] + ca * axis[1])
                found, dist0, local_n0, local_x0, dist1, local_n1, local_x1 = capsule_box(
                    p, u, half, radius, type(dt)(obstacles[k, 3]), type(dt)(obstacles[k, 4]), type(dt)(OBSTACLE_HALF_HEIGHT))
                normal0 = wp.vector(ca * local_n0[0] - sa * local_n0[1], sa * local_n0[0] + ca * local_n0[1])
                normal1 = wp.vector(ca * local_n1[0] - sa * local_n1[1], sa * local_n1[0] + ca * local_n1[1])
                point0 = center + wp.vector(ca * local_x0[0] - sa * local_x0[1], sa * local_x0[0] + ca * local_x0[1])
                point1 = center + wp.vector(ca * local_x1[0] - sa * local_x1[1], sa * local_x1[0] + ca * local_x1[1])
            if found > 0 and bit < PAIR_BITS:
                touching = touching | (1 << bit)
            for c in range(2):
                if c < found and count < MAX_CONTACTS:
                    dist = dist0
                    normal = normal0
                    point = point0
                    if c == 1:
                        dist = dist1
                        normal = normal1
                        point = point1
                    j_first = wp.dot(normal, perpendicular(point))
                    j_second = zero
                    if link == 1:
                        j_second = wp.dot(normal, perpendicular(point - elbow))
                    imp = impedance(dist, params)
                    jb[count] = j_first
                    jc[count] = j_second
                    aref[count] = -damping * (j_first * qd[0] + j_second * qd[1]) - stiffness * imp * dist
                    imps[count] = imp
                    on_second[count] = type(dt)(link)
                    count += 1
    if count > 0:  # the links' inverse weights, once a step is in contact
        w1, w2 = inverse_weights(l1, l2, rho, m_elbow, m_tip)
        for i in range(MAX_CONTACTS):
            if i < count:
                weight = w1
                if on_second[i] > zero:
                    weight = w2
                inv_r[i] = imps[i] / ((one - imps[i]) * weight)

    # Every active set S: (M + sum_S J'J/R) a = M a0 + sum_S J' aref/R, solved for the change
    # d = a - a0 by Cramer's rule with the determinant and adjugate of H = M + sum_S J'J/R
    # expanded over the contacts (Cauchy-Binet). Each term is then a sum of positive or
    # cross terms in which a contact's own rank-one part cancels exactly: entry by entry, H is
    # dominated by stiff contacts and its determinant would cancel catastrophically in float32.
    # The constraint force is J'f = M d (the optimality condition), without the cancellation of
    # f = (aref - J a)/R either.
    det_m = m11 * m22 - m12 * m12
    a01 = (m22 * rhs1 - m12 * rhs2) / det_m
    a02 = (m11 * rhs2 - m12 * rhs1) / det_m
    f1 = zero  # the constraint force J' f in joint space
    f2 = zero
    active_set = int(0)
    if count > 0:
        gap = wp.vector(zero, zero, zero, zero, zero, zero)  # aref - J a0: each contact's unmet acceleration
        for i in range(MAX_CONTACTS):
            if i < count:
                gap[i] = aref[i] - (jb[i] * a01 + jc[i] * a02)
        found = int(0)
        for mask in range(1 << MAX_CONTACTS):
            if found == 0 and mask < (1 << count):
                det_h = det_m
                n1 = zero
                n2 = zero
                for i in range(MAX_CONTACTS):
                    if ((mask >> i) & 1) == 1:
                        # J_i' adj(M) J_i, and adj(M) J_i gap_i / R_i
                        det_h += inv_r[i] * (m22 * jb[i] * jb[i] - type(dt)(2.0) * m12 * jb[i] * jc[i]
                                             + m11 * jc[i] * jc[i])
                        n1 += inv_r[i] * gap[i] * (m22 * jb[i] - m12 * jc[i])
                        n2 += inv_r[i] * gap[i] * (m11 * jc[i] - m12 * jb[i])
                        for k in range(MAX_CONTACTS):
                            if k != i and ((mask >> k) & 1) == 1:
                                cross = jb[i] * jc[k] - jc[i] * jb[k]
                                if k > i:
                                    det_h += inv_r[i] * inv_r[k] * cross * cross
                                # adj(J_k'J_k / R_k) J_i gap_i / R_i, with adj(j j') = (j2, -j1)(j2, -j1)'
                                w = inv_r[k] * inv_r[i] * gap[i] * cross
                                n1 += w * jc[k]
                                n2 -= w * jb[k]
                delta1 = n1 / det_h
                delta2 = n2 / det_h
                consistent = int(1)
                for i in range(MAX_CONTACTS):
                    if i < count:
                        residual = jb[i] * delta1 + jc[i] * delta2 - gap[i]  # J_i a - aref_i
                        active = ((mask >> i) & 1) == 1
                        if active and residual > zero:
                            consistent = 0
                        if (not active) and residual < zero:
                            consistent = 0
                if consistent == 1:
                    found = 1
                    active_set = mask
                    f1 = m11 * delta1 + m12 * delta2
                    f2 = m12 * delta1 + m22 * delta2
    h11 = m11
    h12 = m12
    h22 = m22
    for i in range(MAX_CONTACTS):
        if ((active_set >> i) & 1) == 1:
            h11 += inv_r[i] * jb[i] * jb[i]
            h12 += inv_r[i] * jb[i] * jc[i]
            h22 += inv_r[i] * jc[i] * jc[i]
    # the constraint force joins the smooth force; mj_Euler takes damping implicitly
    e11 = m11 + h * d1
    e22 = m22 + h * d2
    edet = e11 * e22 - m12 * m12
    s1 = rhs1 + f1
    s2 = rhs2 + f2
    return (wp.vector((e22 * s1 - m12 * s2) / edet, (e11 * s2 - m12 * s1) / edet), count, active_set, touching,
            wp.vector(h11, h12, h22))


@wp.func
def integrate_with_contacts(morph: wp.array2d(dtype=Any), world: int, q: Any, qd: Any, tau: Any, dt: Any,
                            integrator: int, obstacles: wp.array2d(dtype=Any), params: wp.array(dtype=Any)):
    """One step with contacts, as dynamics.integrate: mj_Euler (semi-implicit, damping implicit) or
    mj_RungeKutta (classical RK4, contacts detected and solved at every stage, the applied force
    held over the step); returns the new (q, qd) as vec4 and the contacts at the step's start."""
    force = applied_force(morph, world, qd, tau)
    zero = type(dt)(0.0)
    q_new = q
    qd_new = qd
    acc, count, _active, _pairs, _h = contact_acceleration(morph, world, q, qd, force, dt,
                                                           wp.where(integrator == INTEGRATOR_RK4, zero, dt),
                                                           obstacles, params)
    if integrator == INTEGRATOR_RK4:
        half = type(dt)(0.5)
        q2 = q + half * dt * qd
        v2 = qd + half * dt * acc
        a2, _c2, _s2, _p2, _h2 = contact_acceleration(morph, world, q2, v2, force, dt, zero, obstacles, params)
        q3 = q + half * dt * v2
        v3 = qd + half * dt * a2
        a3, _c3, _s3, _p3, _h3 = contact_acceleration(morph, world, q3, v3, force, dt, zero, obstacles, params)
        q4 = q + dt * v3
        v4 = qd + dt * a3
        a4, _c4, _s4, _p4, _h4 = contact_acceleration(morph, world, q4, v4, force, dt, zero, obstacles, params)
        two = type(dt)(2.0)
        sixth = dt / type(dt)(6.0)
        qd_new = qd + sixth * (acc + two * a2 + two * a3 + a4)
        q_new = q + sixth * (qd + two * v2 + two * v3 + v4)
    else:
        qd_new = qd + dt * acc
        q_new = q + dt * qd_new
    return wp.vector(q_new[0], q_new[1], qd_new[0], qd_new[1]), count


@wp.kernel(enable_backward=False)
def count_contacts(
    morph_in: wp.array2d(dtype=Any), tau_in: wp.array2d(dtype=Any), dt: Any, integrator: int,  # inputs
    obstacles_in: wp.array2d(dtype=Any), contact_params_in: wp.array(dtype=Any), q_in: wp.array2d(dtype=Any),
    qd_in: wp.array2d(dtype=Any),
    contacts_out: wp.array2d(dtype=int),  # outputs
):
    """contacts_out[t, world]: the contacts at the start of step t of an open-loop trajectory
    (q_in, qd_in (T+1, nworld), torques tau_in (T, nworld)), as integrate_with_contacts counts them."""
    t, world = wp.tid()
    qd = qd_in[t, world]
    force = applied_force(morph_in, world, qd, tau_in[t, world])
    h = wp.where(integrator == INTEGRATOR_RK4, type(dt)(0.0), dt)
    _acc, count, _active, _pairs, _h = contact_acceleration(morph_in, world, q_in[t, world], qd, force, dt, h,
                                                            obstacles_in, contact_params_in)
    contacts_out[t, world] = count


# compiled in both precisions, as the open-loop step
for _scalar, _vec in ((wp.float32, wp.vec2), (wp.float64, wp.vec2d)):
    wp.overload(count_contacts, {"morph_in": wp.array2d(dtype=_scalar), "tau_in": wp.array2d(dtype=_vec),
                                 "dt": _scalar, "obstacles_in": wp.array2d(dtype=_scalar),
                                 "contact_params_in": wp.array(dtype=_scalar), "q_in": wp.array2d(dtype=_vec),
                                 "qd_in": wp.array2d(dtype=_vec)})
