"""MuJoCo's soft contacts for the arm: detection, the constraint solve, the Euler step with them.

The law is MuJoCo's (docs/simulator.md, "Contacts"), for frictionless contacts (condim 1) between
the two link capsules and the obstacles. A circle obstacle is a vertical capsule in the MJCF
export, so MuJoCo collides it with a link analytically (capsule-capsule: the closest points of
the two segments); in the arm's plane that is the segment-circle distance. For each contact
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
``(M + dt D) acc = force + bias - D qd + J' f``.

Every function is generic over the float type, like dynamics.py: the open-loop rollout compiles
them in float32 and float64.
"""

from __future__ import annotations

from typing import Any

import warp as wp

from ..rows import (COL_DAMP1, COL_DAMP2, COL_L1, COL_L2, COL_M_ELBOW, COL_M_TIP, COL_RADIUS, COL_RHO,
                    OBSTACLE_CIRCLE)
from .dynamics import applied_force, body_inertial, mass_matrix

MAX_CONTACTS = 4  # contacts held per step (links x obstacles in contact at once; 4 is a vec4)
# the contact-parameter row (ContactModel.row): solref then solimp
CP_TIMECONST, CP_DAMPRATIO, CP_DMIN, CP_DMAX, CP_WIDTH, CP_MIDPOINT, CP_POWER = 0, 1, 2, 3, 4, 5, 6
CONTACT_PARAMETERS = 7


@wp.func
def impedance(r: Any, params: wp.array(dtype=Any)):
    """MuJoCo's impedance d(r) in (0, 1): dmin at r = 0 rising to dmax at |r| >= width, through a
    power sigmoid with its inflection at the midpoint."""
    one = type(r)(1.0)
    dmin = params[CP_DMIN]
    dmax = params[CP_DMAX]
    x = wp.abs(r) / params[CP_WIDTH]
    mid = params[CP_MIDPOINT]
    power = params[CP_POWER]
    y = one
    if x < one:
        if x <= mid:
            y = wp.pow(x, power) / wp.pow(mid, power - one)
        else:
            y = one - wp.pow(one - x, power) / wp.pow(one - mid, power - one)
    return dmin + y * (dmax - dmin)


@wp.func
def inverse_weights(morph: wp.array2d(dtype=Any), world: int):
    """(link 1, link 2) translational inverse weights at q = 0: trace(Jc M^-1 Jc')/3 with Jc the
    Jacobian of the body's centre of mass (MuJoCo's body_invweight0 for this arm)."""
    l1 = morph[world, COL_L1]
    rho = morph[world, COL_RHO]
    m1, r1, i1 = body_inertial(l1, rho, morph[world, COL_M_ELBOW])
    m2, r2, i2 = body_inertial(morph[world, COL_L2], rho, morph[world, COL_M_TIP])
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
def circle_contact(a: Any, b: Any, center: Any, radius: Any, link_radius: Any):
    """(distance, normal from the circle to the link, contact point) of capsule a-b against a circle."""
    ab = b - a
    zero = type(radius)(0.0)
    t = wp.clamp(wp.dot(center - a, ab) / wp.dot(ab, ab), zero, type(radius)(1.0))
    gap = a + t * ab - center
    length = wp.length(gap)
    normal = gap / length
    dist = length - radius - link_radius
    return dist, normal, center + (radius + type(radius)(0.5) * dist) * normal


@wp.func
def contact_acceleration(morph: wp.array2d(dtype=Any), world: int, q: Any, qd: Any, force: Any, dt: Any,
                         obstacles: wp.array2d(dtype=Any), params: wp.array(dtype=Any)):
    """The implicit-damping Euler acceleration with MuJoCo's contact forces (module docstring);
    returns (acceleration, contacts found)."""
    zero = type(dt)(0.0)
    one = type(dt)(1.0)
    l1 = morph[world, COL_L1]
    rho = morph[world, COL_RHO]
    radius = morph[world, COL_RADIUS]
    d1 = morph[world, COL_DAMP1]
    d2 = morph[world, COL_DAMP2]
    m1, r1, i1 = body_inertial(l1, rho, morph[world, COL_M_ELBOW])
    m2, r2, i2 = body_inertial(morph[world, COL_L2], rho, morph[world, COL_M_TIP])
    m11, m12, m22 = mass_matrix(l1, m1, r1, i1, m2, r2, i2, wp.cos(q[1]))
    hc = m2 * l1 * r2 * wp.sin(q[1])
    rhs1 = force[0] + hc * (type(dt)(2.0) * qd[0] * qd[1] + qd[1] * qd[1]) - d1 * qd[0]
    rhs2 = force[1] - hc * qd[0] * qd[0] - d2 * qd[1]

    elbow = wp.vector(l1 * wp.cos(q[0]), l1 * wp.sin(q[0]))
    a2 = q[0] + q[1]
    tip = elbow + wp.vector(morph[world, COL_L2] * wp.cos(a2), morph[world, COL_L2] * wp.sin(a2))
    w1, w2 = inverse_weights(morph, world)
    # solref with MuJoCo's safety clamp (time constant at least 2 dt)
    tc = wp.max(params[CP_TIMECONST], type(dt)(2.0) * dt)
    dmax = params[CP_DMAX]
    zeta = params[CP_DAMPRATIO]
    stiffness = one / (dmax * dmax * tc * tc * zeta * zeta)
    damping = type(dt)(2.0) / (dmax * tc)

    # up to MAX_CONTACTS rows: J's entries for the two joints, aref and 1/R
    jb = wp.vector(zero, zero, zero, zero)
    jc = wp.vector(zero, zero, zero, zero)
    aref = wp.vector(zero, zero, zero, zero)
    inv_r = wp.vector(zero, zero, zero, zero)
    count = int(0)
    for k in range(obstacles.shape[0]):
        if obstacles[k, 0] == type(dt)(OBSTACLE_CIRCLE):
            center = wp.vector(obstacles[k, 1], obstacles[k, 2])
            for link in range(2):
                a = wp.vector(zero, zero)
                b = elbow
                weight = w1
                if link == 1:
                    a = elbow
                    b = tip
                    weight = w2
                dist, normal, point = circle_contact(a, b, center, obstacles[k, 3], radius)
                if dist < zero and count < MAX_CONTACTS:
                    j_first = wp.dot(normal, perpendicular(point))
                    j_second = zero
                    if link == 1:
                        j_second = wp.dot(normal, perpendicular(point - elbow))
                    imp = impedance(dist, params)
                    jb[count] = j_first
                    jc[count] = j_second
                    aref[count] = -damping * (j_first * qd[0] + j_second * qd[1]) - stiffness * imp * dist
                    inv_r[count] = imp / ((one - imp) * weight)
                    count += 1

    # every active set S: (M + sum_S J'J/R) a = rhs + sum_S J' aref/R (rhs = M a0)
    f1 = zero  # the constraint force J' f in joint space
    f2 = zero
    if count > 0:
        found = int(0)
        for mask in range(1 << MAX_CONTACTS):
            if found == 0 and mask < (1 << count):
                h11 = m11
                h12 = m12
                h22 = m22
                g1 = rhs1
                g2 = rhs2
                for i in range(MAX_CONTACTS):
                    if ((mask >> i) & 1) == 1:
                        h11 += inv_r[i] * jb[i] * jb[i]
                        h12 += inv_r[i] * jb[i] * jc[i]
                        h22 += inv_r[i] * jc[i] * jc[i]
                        g1 += inv_r[i] * aref[i] * jb[i]
                        g2 += inv_r[i] * aref[i] * jc[i]
                hdet = h11 * h22 - h12 * h12
                x1 = (h22 * g1 - h12 * g2) / hdet
                x2 = (h11 * g2 - h12 * g1) / hdet
                consistent = int(1)
                c1 = zero
                c2 = zero
                for i in range(MAX_CONTACTS):
                    if i < count:
                        residual = jb[i] * x1 + jc[i] * x2 - aref[i]
                        active = ((mask >> i) & 1) == 1
                        if active and residual > zero:
                            consistent = 0
                        if (not active) and residual < zero:
                            consistent = 0
                        if active:
                            force_i = -inv_r[i] * residual
                            c1 += force_i * jb[i]
                            c2 += force_i * jc[i]
                if consistent == 1:
                    found = 1
                    f1 = c1
                    f2 = c2
    # mj_Euler: the constraint force joins the smooth force, damping taken implicitly
    e11 = m11 + dt * d1
    e22 = m22 + dt * d2
    edet = e11 * e22 - m12 * m12
    s1 = rhs1 + f1
    s2 = rhs2 + f2
    return wp.vector((e22 * s1 - m12 * s2) / edet, (e11 * s2 - m12 * s1) / edet), count


@wp.func
def integrate_with_contacts(morph: wp.array2d(dtype=Any), world: int, q: Any, qd: Any, tau: Any, dt: Any,
                            obstacles: wp.array2d(dtype=Any), params: wp.array(dtype=Any)):
    """One semi-implicit Euler step with contacts; returns the new (q, qd) as vec4 and the number
    of contacts at the step's start."""
    force = applied_force(morph, world, qd, tau)
    acc, count = contact_acceleration(morph, world, q, qd, force, dt, obstacles, params)
    qd_new = qd + dt * acc
    q_new = q + dt * qd_new
    return wp.vector(q_new[0], q_new[1], qd_new[0], qd_new[1]), count


@wp.kernel(enable_backward=False)
def step_with_contacts(
    t: int,
    morph_in: wp.array2d(dtype=Any),
    tau_in: wp.array2d(dtype=Any),
    dt: Any,
    obstacles_in: wp.array2d(dtype=Any),
    contact_params_in: wp.array(dtype=Any),
    q_io: wp.array2d(dtype=Any),
    qd_io: wp.array2d(dtype=Any),
    contacts_out: wp.array2d(dtype=int),
):
    """The open-loop step (launchable.step) with contacts: q_io[t+1], qd_io[t+1] from row t, and
    the number of contacts at step t. Arrays (T+1, nworld) of vec2 or vec2d, contacts (T, nworld)."""
    world = wp.tid()
    s, count = integrate_with_contacts(morph_in, world, q_io[t, world], qd_io[t, world], tau_in[t, world], dt,
                                       obstacles_in, contact_params_in)
    q_io[t + 1, world] = wp.vector(s[0], s[1])
    qd_io[t + 1, world] = wp.vector(s[2], s[3])
    contacts_out[t, world] = count


# compiled in both precisions, as the open-loop step
for _scalar, _vec in ((wp.float32, wp.vec2), (wp.float64, wp.vec2d)):
    wp.overload(step_with_contacts, {"morph_in": wp.array2d(dtype=_scalar), "tau_in": wp.array2d(dtype=_vec),
                                     "dt": _scalar, "obstacles_in": wp.array2d(dtype=_scalar),
                                     "contact_params_in": wp.array(dtype=_scalar), "q_io": wp.array2d(dtype=_vec),
                                     "qd_io": wp.array2d(dtype=_vec)})
