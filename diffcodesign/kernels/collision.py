"""MuJoCo's contacts of a link capsule with an obstacle, in the arm's plane: the collision
functions the contact model (contact.py) detects with, in MuJoCo's own steps.

A circle obstacle is a vertical capsule in the MJCF export, which MuJoCo collides with a link
analytically (capsule-capsule: the closest points of the two segments); in the arm's plane that
is the segment-circle distance. A box goes through MuJoCo's capsule-box routine. Every function
returns, per contact, the distance (negative: penetration), the normal from the obstacle towards
the link, and the contact point midway between the surfaces; generic over the float type.
"""

from __future__ import annotations

from typing import Any

import warp as wp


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
def no_contact(zero: Any):
    """Up to two contacts of a link, none found: (count, distances, normals, points)."""
    v = wp.vector(zero, zero)
    return int(0), zero, zero, v, v, v, v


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
    count, d0, d1, n0, n1, x0, x1 = no_contact(zero)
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
