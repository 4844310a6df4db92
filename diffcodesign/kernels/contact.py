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
                    OBSTACLE_CIRCLE, OBSTACLE_HALF_HEIGHT)
from .adjoints import applied_force_adjoint, integrate_adjoint
from .dynamics import INTEGRATOR_EULER, applied_force, body_inertial, mass_matrix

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


# ---- capsule : box (MuJoCo's mjc_CapsuleBox, in the arm's plane) ------------------------------
# A link lies in the plane z = 0 through the box's centre and the box turns about z only, so of
# MuJoCo's general routine only the in-plane features can be nearest: the four side faces and the
# four vertical edges (their midpoints, at z = 0). The box's half height along z still enters
# where MuJoCo compares it (the deepest face of a centre inside the box). The routine finds the
# point of the segment nearest the box, a second point towards the segment's other end where the
# segment runs along a face, and collides a sphere of the link's radius at each with the box.
MINVAL = 1.0e-15  # MuJoCo's mjMINVAL


@wp.func
def sphere_box(center: Any, radius: Any, a: Any, b: Any, h: Any, margin: Any):
    """A sphere (centre in the box frame, z = 0) against the box [-a, a] x [-b, b] x [-h, h]:
    (found, distance, normal from the box towards the sphere, contact point), in the box frame.
    A z-facing normal (a centre deepest below the top face) comes back as (0, 0): it has no
    component in the plane."""
    zero = type(a)(0.0)
    clamped = wp.vector(wp.clamp(center[0], -a, a), wp.clamp(center[1], -b, b))
    to_box = clamped - center
    dist = wp.length(to_box)
    found = dist - radius <= margin
    normal = wp.vector(zero, zero)
    point = center
    if dist <= type(a)(MINVAL):  # the centre inside: out through the nearest face
        closest = type(a)(2.0) * (a + b + h)
        face = int(0)
        for f in range(6):
            half = a
            coordinate = center[0]
            if f >= 2:
                half = b
                coordinate = center[1]
            if f >= 4:
                half = h
                coordinate = zero
            side = -half
            if f % 2 == 1:
                side = half
            gap = wp.abs(side - coordinate)
            if closest > gap:
                closest = gap
                face = f
        sign = type(a)(1.0)
        if face % 2 == 1:
            sign = type(a)(-1.0)
        nearest = wp.vector(zero, zero)  # MuJoCo's normal from the sphere to the box
        if face < 2:
            nearest = wp.vector(sign, zero)
        elif face < 4:
            nearest = wp.vector(zero, sign)
        point = center + (radius - closest) / type(a)(2.0) * nearest
        normal = -nearest
        dist = -closest
    else:
        direction = to_box / dist
        point = type(a)(0.5) * (clamped + center + radius * direction)
        normal = -direction
    return found, dist - radius, normal, point


@wp.func
def segment_box_depth(p: Any, u: Any, half_length: Any, a: Any, b: Any, h: Any):
    """How deep the segment p + t u, |t| <= half_length, lies inside the box (not positive when
    it does not cross it), and the direction out: MuJoCo's segmentBoxDepth restricted to the
    plane (its three z-facing candidates all measure h)."""
    zero = type(a)(0.0)
    one = type(a)(1.0)
    depth = a + half_length * wp.abs(u[0]) - wp.abs(p[0])
    out = wp.vector(wp.where(p[0] < zero, -one, one), zero)
    d = b + half_length * wp.abs(u[1]) - wp.abs(p[1])
    if d < depth:
        depth = d
        out = wp.vector(zero, wp.where(p[1] < zero, -one, one))
    if h < depth:
        depth = h
        out = wp.vector(zero, zero)
    c = wp.vector(-u[1], u[0])
    cp = wp.dot(c, p)
    d = a * wp.abs(c[0]) + b * wp.abs(c[1]) - wp.abs(cp)
    if d < depth:
        depth = d
        out = wp.where(cp < zero, -c, c)
    return depth, out


@wp.func
def capsule_box(p: Any, u: Any, half_length: Any, radius: Any, a: Any, b: Any, h: Any):
    """MuJoCo's capsule-box contacts of a link (centre p, unit axis u, in the box frame) with the
    box: (count 0-2, then distance, normal from the box towards the link and point of each), in
    the box frame. Margin 0."""
    zero = type(a)(0.0)
    one = type(a)(1.0)
    two = type(a)(2.0)
    margin = zero
    # a centreline inside the box: shift it out until the capsule just touches, collide, and
    # shift the contacts back (MuJoCo recurses once with the margin raised by the shift)
    depth, out = segment_box_depth(p, u, half_length, a, b, h)
    shift = zero
    if depth > zero:
        shift = depth + radius
        p = p + shift * out
        margin = shift
    halfaxis = half_length * u
    axisdir = int(0)
    if halfaxis[0] > zero:
        axisdir += 1
    if halfaxis[1] > zero:
        axisdir += 2
    best = margin + two * (radius + half_length + a + b + h)
    bestdist = best * best
    bestsegmentpos = zero
    cltype = int(-4)
    clface = int(-1)
    clcorner = int(0)
    # an end of the segment nearest a face (or inside the box)
    for e in range(2):
        i = type(a)(2 * e - 1)
        end = p + i * halfaxis
        clamped = wp.vector(wp.clamp(end[0], -a, a), wp.clamp(end[1], -b, b))
        n_clamped = int(0)
        face = int(-1)
        if clamped[0] != end[0]:
            n_clamped += 1
            face = 0
        if clamped[1] != end[1]:
            n_clamped += 1
            face = 1
        if n_clamped <= 1:
            gap = clamped - end
            dist = wp.dot(gap, gap)
            if dist < bestdist:
                bestdist = dist
                bestsegmentpos = i
                cltype = 2 * e - 3
                clface = face
    # a vertical edge of the box (its point at z = 0) nearest the segment
    ma = h * h
    mc = half_length * half_length
    idet = one / (ma * mc)
    for corner in range(4):
        sx = -a
        if corner % 2 == 1:
            sx = a
        sy = -b
        if corner >= 2:
            sy = b
        dif = wp.vector(sx, sy) - p
        x2 = (ma * wp.dot(halfaxis, dif)) * idet
        s2 = int(1)
        if x2 > one:
            x2 = one
            s2 = 2
        elif x2 < -one:
            x2 = -one
            s2 = 0
        gap = dif - x2 * halfaxis
        dist = wp.dot(gap, gap)
        if dist < bestdist - type(a)(MINVAL):
            bestdist = dist
            bestsegmentpos = x2
            clcorner = corner
            cltype = 3 + s2
    count = int(0)
    d0 = zero
    d1 = zero
    n0 = wp.vector(zero, zero)
    n1 = wp.vector(zero, zero)
    x0 = wp.vector(zero, zero)
    x1 = wp.vector(zero, zero)
    if cltype != -4:
        secondpos = type(a)(-4.0)
        if cltype >= 0:  # along the box's edge: a second point where the link crosses over a face
            c = (axisdir ^ clcorner) & 3
            if c == 1 or c == 2:
                ax2 = int(1)
                if wp.abs(u[0]) > wp.abs(u[1]):
                    ax2 = 0
                size = b
                component = halfaxis[1]
                if ax2 == 0:
                    size = a
                    component = halfaxis[0]
                mul = -one
                secondpos = one + bestsegmentpos
                if ((c >> ax2) & 1) == 1:
                    mul = one
                    secondpos = one - bestsegmentpos
                reach = two * size / wp.abs(component)
                if reach < secondpos:
                    secondpos = reach
                secondpos = secondpos * mul
        elif clface != -1:  # an end over a face: a second point as far along as still over the box
            mul = -one
            if cltype == -3:
                mul = one
            secondpos = two
            end = p - mul * halfaxis
            for axis in range(2):
                if axis != clface:
                    size = a
                    if axis == 1:
                        size = b
                    e1 = (size - end[axis]) / halfaxis[axis] * mul
                    if e1 > zero and e1 < secondpos:
                        secondpos = e1
                    e1 = (-size - end[axis]) / halfaxis[axis] * mul
                    if e1 > zero and e1 < secondpos:
                        secondpos = e1
            secondpos = secondpos * mul
        found, dist, normal, point = sphere_box(p + bestsegmentpos * halfaxis, radius, a, b, h, margin)
        if found:
            count = 1
            d0 = dist - shift
            n0 = normal
            x0 = point - type(a)(0.5) * shift * out
        if secondpos > type(a)(-3.0):
            found, dist, normal, point = sphere_box(p + (secondpos + bestsegmentpos) * halfaxis, radius, a, b, h,
                                                    margin)
            if found:
                if count == 0:
                    d0 = dist - shift
                    n0 = normal
                    x0 = point - type(a)(0.5) * shift * out
                else:
                    d1 = dist - shift
                    n1 = normal
                    x1 = point - type(a)(0.5) * shift * out
                count += 1
    return count, d0, n0, x0, d1, n1, x1


@wp.func
def contact_acceleration(morph: wp.array2d(dtype=Any), world: int, q: Any, qd: Any, force: Any, dt: Any,
                         obstacles: wp.array2d(dtype=Any), params: wp.array(dtype=Any)):
    """contact_acceleration_of world's morphology row, in the precision of dt."""
    return contact_acceleration_of(type(dt)(morph[world, COL_L1]), type(dt)(morph[world, COL_L2]), type(dt)(morph[world, COL_RADIUS]),
                                   type(dt)(morph[world, COL_RHO]), type(dt)(morph[world, COL_M_ELBOW]), type(dt)(morph[world, COL_M_TIP]),
                                   type(dt)(morph[world, COL_DAMP1]), type(dt)(morph[world, COL_DAMP2]), q, qd, force, dt,
                                   obstacles, params, -1)


@wp.func
def contact_acceleration_of(l1: Any, l2: Any, radius: Any, rho: Any, m_elbow: Any, m_tip: Any, d1: Any, d2: Any,
                            q: Any, qd: Any, force: Any, dt: Any, obstacles: wp.array2d(dtype=Any),
                            params: wp.array(dtype=Any), pairs: int):
    """The implicit-damping Euler acceleration with MuJoCo's contact forces (module docstring),
    computed in the precision of dt whatever the arrays' (the gradient evaluates it in float64
    from float32 rows); returns (acceleration, contacts found, the active set as a bit mask, the
    (obstacle, link) pairs in contact as bits 2 obstacle + link). pairs: the pairs to collide, as
    such bits (-1: all; obstacles from PAIR_BITS / 2 on are always collided)."""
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
    w1, w2 = inverse_weights(l1, l2, rho, m_elbow, m_tip)
    # solref with MuJoCo's safety clamp (time constant at least 2 dt)
    tc = wp.max(type(dt)(params[CP_TIMECONST]), type(dt)(2.0) * dt)
    dmax = type(dt)(params[CP_DMAX])
    zeta = type(dt)(params[CP_DAMPRATIO])
    stiffness = one / (dmax * dmax * tc * tc * zeta * zeta)
    damping = type(dt)(2.0) / (dmax * tc)

    # up to MAX_CONTACTS rows: J's entries for the two joints, aref and 1/R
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
            weight = w1
            angle = q[0]
            if link == 1:
                start = elbow
                weight = w2
                angle = a2
            half = type(dt)(0.5) * lengths[link]
            axis = wp.vector(wp.cos(angle), wp.sin(angle))
            found = int(0)
            dist0 = zero
            dist1 = zero
            normal0 = wp.vector(zero, zero)
            normal1 = wp.vector(zero, zero)
            point0 = wp.vector(zero, zero)
            point1 = wp.vector(zero, zero)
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
                    inv_r[count] = imp / ((one - imp) * weight)
                    count += 1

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
    # mj_Euler: the constraint force joins the smooth force, damping taken implicitly
    e11 = m11 + dt * d1
    e22 = m22 + dt * d2
    edet = e11 * e22 - m12 * m12
    s1 = rhs1 + f1
    s2 = rhs2 + f2
    return wp.vector((e22 * s1 - m12 * s2) / edet, (e11 * s2 - m12 * s1) / edet), count, active_set, touching


@wp.func
def integrate_with_contacts(morph: wp.array2d(dtype=Any), world: int, q: Any, qd: Any, tau: Any, dt: Any,
                            obstacles: wp.array2d(dtype=Any), params: wp.array(dtype=Any)):
    """One semi-implicit Euler step with contacts; returns the new (q, qd) as vec4 and the number
    of contacts at the step's start."""
    force = applied_force(morph, world, qd, tau)
    acc, count, _active, _pairs = contact_acceleration(morph, world, q, qd, force, dt, obstacles, params)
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


# ---- the step's adjoint ------------------------------------------------------------------------
# The contact step is differentiated by central differences of its float64 evaluation at the
# float32 state: for a fixed set of contacts and active constraints it is smooth, and float64
# central differences with a relative step of 1e-6 are exact to ~1e-9 relative, far below the
# float32 arithmetic around them. A difference whose other side has another active set (a contact
# starts or ends within the step) is taken one-sided from the side that matches, or dropped.
FD_STEP = 1.0e-6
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
    central differences (see FD_STEP); and the number of contacts at the state (0: all zero).
    The differences collide only the pairs in contact at the state: a pair that is not cannot
    start touching within the step unless it is within ~1e-6 of contact, where the difference is
    one-sided anyway."""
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
        xm = x
        xm[i] = x[i] - h
        phip, setp, _tp = _projected_acceleration(xp, fixed, h64, obstacles, params, c64, touching)
        phim, setm, _tm = _projected_acceleration(xm, fixed, h64, obstacles, params, c64, touching)
        g = wp.float64(0.0)
        if setp == set0 and setm == set0:
            g = (phip - phim) / (xp[i] - xm[i])
        elif setp == set0:
            g = (phip - phi0) / (xp[i] - x[i])
        elif setm == set0:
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
