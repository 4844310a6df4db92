"""Geometry: signed distances to the obstacles, the smooth collision penalty, the hard distance metric.

Obstacles are rows of ``rows.OBSTACLE_WIDTH`` (``Scene.obstacle_array``); a link is a capsule of
radius r around the segment a-b.
"""

from __future__ import annotations

import warp as wp

from ..rows import OBSTACLE_CIRCLE

PENALTY_SAMPLES = 9  # points per link at which the smooth penalty is sampled
METRIC_ITERATIONS = 16  # golden-section steps of the hard (box) distance metric
GOLDEN = 0.6180339887498949
BOUND_SLACK = 1.0e-4  # m; covers the SDF's 1e-6 smoothing terms and float32 rounding


@wp.func
def obstacle_sdf(obstacles: wp.array2d(dtype=float), k: int, p: wp.vec2):
    """Signed distance from point p to obstacle k (circle or rotated box), metres."""
    c = wp.vec2(obstacles[k, 1], obstacles[k, 2])
    d = p - c
    dist = float(0.0)
    if obstacles[k, 0] == float(OBSTACLE_CIRCLE):
        dist = wp.sqrt(wp.dot(d, d) + 1.0e-12) - obstacles[k, 3]
    else:
        ca = obstacles[k, 6]
        sa = obstacles[k, 7]
        lx = wp.abs(ca * d[0] + sa * d[1]) - obstacles[k, 3]
        ly = wp.abs(-sa * d[0] + ca * d[1]) - obstacles[k, 4]
        ox = wp.max(lx, 0.0)
        oy = wp.max(ly, 0.0)
        dist = wp.sqrt(ox * ox + oy * oy + 1.0e-12) - 1.0e-6 + wp.min(wp.max(lx, ly), 0.0)
    return dist


@wp.func
def smooth_hinge(v: float, smooth: float):
    """0 for v <= 0, v^2/(2s) on (0, s), v - s/2 beyond: C1, zero far from obstacles."""
    out = float(0.0)
    if v >= smooth:
        out = v - 0.5 * smooth
    elif v > 0.0:
        out = v * v / (2.0 * smooth)
    return out


@wp.func
def distance_lower_bound(obstacles: wp.array2d(dtype=float), k: int, a: wp.vec2, b: wp.vec2, radius: float):
    """A lower bound of the capsule-obstacle distance (metres) from the obstacle's bounding circle
    (a box lies inside its circumcircle, so sdf(p) >= |p - c| - R), minus BOUND_SLACK so that it
    also bounds the float32 SDF and distance functions below. Cheap: one point-segment distance."""
    c = wp.vec2(obstacles[k, 1], obstacles[k, 2])
    bound = obstacles[k, 3]
    if obstacles[k, 0] != float(OBSTACLE_CIRCLE):
        bound = wp.sqrt(obstacles[k, 3] * obstacles[k, 3] + obstacles[k, 4] * obstacles[k, 4])
    ab = b - a
    s = wp.clamp(wp.dot(c - a, ab) / wp.max(wp.dot(ab, ab), 1.0e-12), 0.0, 1.0)
    d = c - (a + s * ab)
    return wp.sqrt(wp.dot(d, d) + 1.0e-12) - bound - radius - BOUND_SLACK


@wp.func
def segment_penalty(obstacles: wp.array2d(dtype=float), k: int, a: wp.vec2, b: wp.vec2, radius: float,
                     margin: float, smooth: float):
    """Line integral along a capsule's axis of smooth_hinge(margin - (sdf - radius)), metres^2.

    Every sample's hinge is exactly 0 when the capsule is farther than margin from the
    obstacle's bounding circle; the samples are then skipped (same result, value and gradient)."""
    acc = float(0.0)
    if distance_lower_bound(obstacles, k, a, b, radius) < margin:
        for j in range(wp.static(PENALTY_SAMPLES)):
            acc += sample_hinge(obstacles, k, a, b, radius, margin, smooth, j)
    return acc * wp.length(b - a) / float(PENALTY_SAMPLES)


@wp.func
def sample_hinge(obstacles: wp.array2d(dtype=float), k: int, a: wp.vec2, b: wp.vec2, radius: float,
                 margin: float, smooth: float, j: int):
    """The hinge at sample j of PENALTY_SAMPLES along a-b (segment_penalty sums them)."""
    s = float(j) / float(PENALTY_SAMPLES - 1)
    p = a + s * (b - a)
    return smooth_hinge(margin - (obstacle_sdf(obstacles, k, p) - radius), smooth)


@wp.func
def penalty_term(obstacles: wp.array2d(dtype=float), k: int, a: wp.vec2, b: wp.vec2, radius: float,
                 margin: float, smooth: float, j: int):
    """Sample j's share of segment_penalty: its hinge x |b - a| / PENALTY_SAMPLES (0 beyond the
    bounding-circle bound, as there). Summed over j it is segment_penalty up to rounding."""
    out = float(0.0)
    if distance_lower_bound(obstacles, k, a, b, radius) < margin:
        out = sample_hinge(obstacles, k, a, b, radius, margin, smooth, j) * wp.length(b - a) / float(PENALTY_SAMPLES)
    return out


@wp.func
def arm_penalty(obstacles: wp.array2d(dtype=float), k: int, elbow_pos: wp.vec2, ee: wp.vec2, radius: float,
                margin: float, smooth: float):
    """The smooth penalty of both links (base-elbow, elbow-tip) against obstacle k."""
    pen = segment_penalty(obstacles, k, wp.vec2(0.0, 0.0), elbow_pos, radius, margin, smooth)
    pen += segment_penalty(obstacles, k, elbow_pos, ee, radius, margin, smooth)
    return pen


@wp.func
def segment_distance(obstacles: wp.array2d(dtype=float), k: int, a: wp.vec2, b: wp.vec2, radius: float):
    """Signed distance between a capsule (axis a-b) and obstacle k: exact for circles; for boxes
    a golden-section search of the convex function s -> sdf(a + s (b - a)) (~0.05 mm on a link)."""
    best = float(1.0e9)
    if obstacles[k, 0] == float(OBSTACLE_CIRCLE):
        c = wp.vec2(obstacles[k, 1], obstacles[k, 2])
        ab = b - a
        s = wp.clamp(wp.dot(c - a, ab) / wp.max(wp.dot(ab, ab), 1.0e-12), 0.0, 1.0)
        best = wp.length(c - (a + s * ab)) - obstacles[k, 3]
    else:
        lo = float(0.0)
        hi = float(1.0)
        x1 = hi - GOLDEN * (hi - lo)
        x2 = lo + GOLDEN * (hi - lo)
        f1 = obstacle_sdf(obstacles, k, a + x1 * (b - a))
        f2 = obstacle_sdf(obstacles, k, a + x2 * (b - a))
        for _ in range(METRIC_ITERATIONS):
            if f1 < f2:
                hi = x2
                x2 = x1
                f2 = f1
                x1 = hi - GOLDEN * (hi - lo)
                f1 = obstacle_sdf(obstacles, k, a + x1 * (b - a))
            else:
                lo = x1
                x1 = x2
                f1 = f2
                x2 = lo + GOLDEN * (hi - lo)
                f2 = obstacle_sdf(obstacles, k, a + x2 * (b - a))
        ends = wp.min(obstacle_sdf(obstacles, k, a), obstacle_sdf(obstacles, k, b))
        best = wp.min(wp.min(f1, f2), ends)
    return best - radius


@wp.func
def distance_if_below(obstacles: wp.array2d(dtype=float), k: int, a: wp.vec2, b: wp.vec2, radius: float,
                      cutoff: float):
    """segment_distance, or 1e9 when the bounding-circle bound shows it is >= cutoff (skips the
    box's golden-section search where it cannot change a running minimum clipped at cutoff)."""
    out = float(1.0e9)
    if distance_lower_bound(obstacles, k, a, b, radius) < cutoff:
        out = segment_distance(obstacles, k, a, b, radius)
    return out
