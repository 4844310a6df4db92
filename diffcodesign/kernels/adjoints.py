"""Hand-written adjoints of the dynamics, the kinematics and the collision penalty.

The fused gradient kernel (``fused.fused_gradient``) runs a whole rollout and its reverse
sweep in one thread per world, where Warp's automatic adjoints cannot follow (a loop carrying
the state is differentiated wrongly, docs/architecture.md). Each function here is the reverse-mode
derivative of the forward function named in its docstring, written from that function's
formula; where Warp's own adjoint makes a choice at a kink (``clamp``, ``max``, ``min``,
``abs``, ``length`` at 0) the same choice is made, so the fused path gives the taped path's
gradients to float32 rounding (tested in tests/test_fused_gradient.py).

Only the morphology columns that are design coordinates (link lengths and joint damping) get
adjoints; they travel as ``wp.vec4(l1, l2, d1, d2)``.
"""

from __future__ import annotations

import warp as wp

from ..rows import (COL_DAMP1, COL_DAMP2, COL_FRIC1, COL_FRIC2, COL_L1, COL_L2, COL_M_ELBOW, COL_M_TIP, COL_RHO,
                    COL_TAU1, COL_TAU2, COL_VSCALE, OBSTACLE_CIRCLE)
from .dynamics import INTEGRATOR_RK4, acceleration, applied_force, body_inertial, mass_matrix
from .geometry import PENALTY_SAMPLES, distance_lower_bound, smooth_hinge


# ---- the mass model ---------------------------------------------------------------------------
@wp.func
def body_inertial_adjoint(length: float, rho: float, point_mass: float, adj_mass: float, adj_com: float,
                          adj_inertia: float):
    """d/d length of body_inertial, contracted with the adjoints of (mass, com, inertia)."""
    rod = rho * length
    mass = rod + point_mass
    com = (rod * 0.5 * length + point_mass * length) / mass
    dr = 0.5 * length - com
    dp = length - com
    adj_rod = adj_inertia * (length * length / 12.0 + dr * dr)
    adj_len = adj_inertia * rod * length / 6.0
    adj_dr = adj_inertia * 2.0 * rod * dr
    adj_dp = adj_inertia * 2.0 * point_mass * dp
    adj_len += 0.5 * adj_dr + adj_dp
    adj_c = adj_com - adj_dr - adj_dp
    adj_num = adj_c / mass
    adj_m = adj_mass - adj_c * com / mass
    adj_rod += adj_num * 0.5 * length + adj_m
    adj_len += adj_num * (0.5 * rod + point_mass) + adj_rod * rho
    return adj_len


# ---- one step ---------------------------------------------------------------------------------
@wp.func
def acceleration_adjoint(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, force: wp.vec2,
                         h: float, g: wp.vec2):
    """Adjoint of dynamics.acceleration for the adjoint g of the accelerations: returns
    (adj q, adj qd, adj force, adj design columns vec4(l1, l2, d1, d2))."""
    l1 = morph[world, COL_L1]
    l2 = morph[world, COL_L2]
    rho = morph[world, COL_RHO]
    me = morph[world, COL_M_ELBOW]
    mt = morph[world, COL_M_TIP]
    d1 = morph[world, COL_DAMP1]
    d2 = morph[world, COL_DAMP2]
    m1, r1, i1 = body_inertial(l1, rho, me)
    m2, r2, i2 = body_inertial(l2, rho, mt)
    c = wp.cos(q[1])
    s = wp.sin(q[1])
    m11, m12, m22 = mass_matrix(l1, m1, r1, i1, m2, r2, i2, c)
    hc = m2 * l1 * r2 * s
    rhs1 = force[0] + hc * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]) - d1 * qd[0]
    rhs2 = force[1] - hc * qd[0] * qd[0] - d2 * qd[1]
    a11 = m11 + h * d1
    a22 = m22 + h * d2
    det = a11 * a22 - m12 * m12
    x0 = (a22 * rhs1 - m12 * rhs2) / det
    x1 = (a11 * rhs2 - m12 * rhs1) / det
    # A x = rhs with A symmetric: adj rhs = u = A^-1 g, adj A_ij = -u_i x_j
    u0 = (a22 * g[0] - m12 * g[1]) / det
    u1 = (a11 * g[1] - m12 * g[0]) / det
    adj_a11 = -u0 * x0
    adj_a22 = -u1 * x1
    adj_m12 = -(u0 * x1 + u1 * x0)
    adj_d1 = h * adj_a11 - u0 * qd[0]
    adj_d2 = h * adj_a22 - u1 * qd[1]
    adj_hc = u0 * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]) - u1 * qd[0] * qd[0]
    adj_qd = wp.vec2(u0 * (2.0 * hc * qd[1] - d1) - u1 * 2.0 * hc * qd[0],
                     u0 * hc * (2.0 * qd[0] + 2.0 * qd[1]) - u1 * d2)
    # mass_matrix: m22 feeds m12 and m11
    adj_m11 = adj_a11
    adj_m22 = adj_a22 + adj_m12 + adj_m11
    adj_i1 = adj_m11
    adj_m1 = adj_m11 * r1 * r1
    adj_r1 = adj_m11 * 2.0 * m1 * r1
    adj_i2 = adj_m22
    adj_m2 = adj_m12 * l1 * r2 * c + adj_m11 * (l1 * l1 + 2.0 * l1 * r2 * c) + adj_m22 * r2 * r2 + adj_hc * l1 * r2 * s
    adj_l1 = adj_m12 * m2 * r2 * c + adj_m11 * m2 * (2.0 * l1 + 2.0 * r2 * c) + adj_hc * m2 * r2 * s
    adj_r2 = adj_m12 * m2 * l1 * c + adj_m11 * m2 * 2.0 * l1 * c + adj_m22 * 2.0 * m2 * r2 + adj_hc * m2 * l1 * s
    adj_c = adj_m12 * m2 * l1 * r2 + adj_m11 * m2 * 2.0 * l1 * r2
    adj_s = adj_hc * m2 * l1 * r2
    adj_q = wp.vec2(0.0, -s * adj_c + c * adj_s)
    adj_l1 += body_inertial_adjoint(l1, rho, me, adj_m1, adj_r1, adj_i1)
    adj_l2 = body_inertial_adjoint(l2, rho, mt, adj_m2, adj_r2, adj_i2)
    return adj_q, adj_qd, wp.vec2(u0, u1), wp.vec4(adj_l1, adj_l2, adj_d1, adj_d2)


@wp.func
def _clamp_adjoint(x: float, limit: float, adj: float):
    """Warp's clamp(x, -limit, limit) = min(max(-limit, x), limit) passes the adjoint to x for
    -limit <= x < limit (at x == limit it goes to the bound)."""
    out = adj
    if x < -limit or x >= limit:
        out = 0.0
    return out


@wp.func
def _friction_adjoint(level: float, qd: float, velocity_scale: float, adj: float):
    """Adjoint in qd of dynamics.coulomb_friction."""
    y = wp.tanh(qd / velocity_scale)
    return -level * (1.0 - y * y) * adj / velocity_scale


@wp.func
def applied_force_adjoint(morph: wp.array2d(dtype=float), world: int, qd: wp.vec2, tau: wp.vec2, adj_force: wp.vec2):
    """Adjoint of dynamics.applied_force: returns (adj qd, adj tau)."""
    vs = morph[world, COL_VSCALE]
    adj_tau = wp.vec2(_clamp_adjoint(tau[0], morph[world, COL_TAU1], adj_force[0]),
                      _clamp_adjoint(tau[1], morph[world, COL_TAU2], adj_force[1]))
    adj_qd = wp.vec2(_friction_adjoint(morph[world, COL_FRIC1], qd[0], vs, adj_force[0]),
                     _friction_adjoint(morph[world, COL_FRIC2], qd[1], vs, adj_force[1]))
    return adj_qd, adj_tau


@wp.func
def _stage_adjoint(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, force: wp.vec2,
                   adj_a: wp.vec2, adj_v: wp.vec2, adj_force: wp.vec2, adj_m: wp.vec4, adj_q: wp.vec2):
    """An RK4 stage's a = A(q, v) reversed from adj a: (its adj q, and adj v, adj force, adj design
    columns and the running adj q with its share added)."""
    gq, gv, gf, gm = acceleration_adjoint(morph, world, q, qd, force, 0.0, adj_a)
    return gq, adj_v + gv, adj_force + gf, adj_m + gm, adj_q + gq


@wp.func
def integrate_adjoint(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, qd: wp.vec2, tau: wp.vec2, dt: float,
                      integrator: int, adj_q_new: wp.vec2, adj_qd_new: wp.vec2):
    """Adjoint of dynamics.integrate from the adjoints of the new (q, qd): returns
    (adj q, adj qd, adj tau, adj design columns vec4(l1, l2, d1, d2)). The stages are recomputed."""
    force = applied_force(morph, world, qd, tau)
    adj_q = adj_q_new
    adj_qd = wp.vec2(0.0, 0.0)
    adj_force = wp.vec2(0.0, 0.0)
    adj_m = wp.vec4(0.0, 0.0, 0.0, 0.0)
    if integrator == INTEGRATOR_RK4:
        a1 = acceleration(morph, world, q, qd, force, 0.0)
        q2 = q + 0.5 * dt * qd
        v2 = qd + 0.5 * dt * a1
        a2 = acceleration(morph, world, q2, v2, force, 0.0)
        q3 = q + 0.5 * dt * v2
        v3 = qd + 0.5 * dt * a2
        a3 = acceleration(morph, world, q3, v3, force, 0.0)
        q4 = q + dt * v3
        v4 = qd + dt * a3
        sixth = dt / 6.0
        adj_qd = adj_qd_new + sixth * adj_q_new
        adj_a1 = sixth * adj_qd_new
        adj_a2 = 2.0 * sixth * adj_qd_new
        adj_a3 = 2.0 * sixth * adj_qd_new
        adj_v2 = 2.0 * sixth * adj_q_new
        adj_v3 = 2.0 * sixth * adj_q_new
        adj_v4 = sixth * adj_q_new
        # stage 4: a4 = A(q4, v4), q4 = q + dt v3, v4 = qd + dt a3
        gq, adj_v4, adj_force, adj_m, adj_q = _stage_adjoint(morph, world, q4, v4, force, sixth * adj_qd_new, adj_v4,
                                                             adj_force, adj_m, adj_q)
        adj_v3 += dt * gq
        adj_qd += adj_v4
        adj_a3 += dt * adj_v4
        # stage 3: a3 = A(q3, v3), q3 = q + dt/2 v2, v3 = qd + dt/2 a2
        gq, adj_v3, adj_force, adj_m, adj_q = _stage_adjoint(morph, world, q3, v3, force, adj_a3, adj_v3, adj_force,
                                                             adj_m, adj_q)
        adj_v2 += 0.5 * dt * gq
        adj_qd += adj_v3
        adj_a2 += 0.5 * dt * adj_v3
        # stage 2: a2 = A(q2, v2), q2 = q + dt/2 qd, v2 = qd + dt/2 a1
        gq, adj_v2, adj_force, adj_m, adj_q = _stage_adjoint(morph, world, q2, v2, force, adj_a2, adj_v2, adj_force,
                                                             adj_m, adj_q)
        adj_qd += 0.5 * dt * gq + adj_v2
        adj_a1 += 0.5 * dt * adj_v2
        # stage 1: a1 = A(q, qd)
        _gq, adj_qd, adj_force, adj_m, adj_q = _stage_adjoint(morph, world, q, qd, force, adj_a1, adj_qd, adj_force,
                                                              adj_m, adj_q)
    else:
        # qd' = qd + dt a(q, qd, force; h = dt), q' = q + dt qd'
        adj_v = adj_qd_new + dt * adj_q_new
        gq, gv, gf, gm = acceleration_adjoint(morph, world, q, qd, force, dt, dt * adj_v)
        adj_q += gq
        adj_qd = adj_v + gv
        adj_force = gf
        adj_m = gm
    f_qd, adj_tau = applied_force_adjoint(morph, world, qd, tau, adj_force)
    return adj_q, adj_qd + f_qd, adj_tau, adj_m


# ---- kinematics ---------------------------------------------------------------------------------
@wp.func
def kinematics_adjoint(morph: wp.array2d(dtype=float), world: int, q: wp.vec2, adj_elbow: wp.vec2, adj_ee: wp.vec2):
    """Adjoint of (elbow(q), end_effector(q)): returns (adj q, adj l1, adj l2)."""
    l1 = morph[world, COL_L1]
    l2 = morph[world, COL_L2]
    c0 = wp.cos(q[0])
    s0 = wp.sin(q[0])
    c01 = wp.cos(q[0] + q[1])
    s01 = wp.sin(q[0] + q[1])
    e = adj_elbow + adj_ee  # the end effector moves with the elbow
    distal = adj_ee[0] * (-l2 * s01) + adj_ee[1] * (l2 * c01)
    adj_q = wp.vec2(e[0] * (-l1 * s0) + e[1] * (l1 * c0) + distal, distal)
    return adj_q, e[0] * c0 + e[1] * s0, adj_ee[0] * c01 + adj_ee[1] * s01


# ---- the collision penalty ----------------------------------------------------------------------
@wp.func
def obstacle_sdf_gradient(obstacles: wp.array2d(dtype=float), k: int, p: wp.vec2):
    """(geometry.obstacle_sdf, its gradient in p), with Warp's choices at the kinks."""
    c = wp.vec2(obstacles[k, 1], obstacles[k, 2])
    d = p - c
    dist = float(0.0)
    grad = wp.vec2(0.0, 0.0)
    if obstacles[k, 0] == float(OBSTACLE_CIRCLE):
        n = wp.sqrt(wp.dot(d, d) + 1.0e-12)
        dist = n - obstacles[k, 3]
        grad = d / n
    else:
        ca = obstacles[k, 6]
        sa = obstacles[k, 7]
        u = ca * d[0] + sa * d[1]
        v = -sa * d[0] + ca * d[1]
        lx = wp.abs(u) - obstacles[k, 3]
        ly = wp.abs(v) - obstacles[k, 4]
        ox = wp.max(lx, 0.0)
        oy = wp.max(ly, 0.0)
        n = wp.sqrt(ox * ox + oy * oy + 1.0e-12)
        inner = wp.max(lx, ly)
        dist = n - 1.0e-6 + wp.min(inner, 0.0)
        adj_lx = float(0.0)
        adj_ly = float(0.0)
        if lx > 0.0:
            adj_lx = ox / n
        if ly > 0.0:
            adj_ly = oy / n
        if inner < 0.0:
            if lx > ly:
                adj_lx += 1.0
            else:
                adj_ly += 1.0
        if u < 0.0:
            adj_lx = -adj_lx
        if v < 0.0:
            adj_ly = -adj_ly
        grad = wp.vec2(adj_lx * ca - adj_ly * sa, adj_lx * sa + adj_ly * ca)
    return dist, grad


@wp.func
def _hinge_slope(v: float, smooth: float):
    """d smooth_hinge / d v."""
    out = float(0.0)
    if v >= smooth:
        out = 1.0
    elif v > 0.0:
        out = v / smooth
    return out


@wp.func
def _segment_penalty_adjoint(obstacles: wp.array2d(dtype=float), k: int, a: wp.vec2, b: wp.vec2, radius: float,
                             margin: float, smooth: float, adj: float):
    """Adjoint of geometry.segment_penalty (adjoint adj of its value): returns (adj a, adj b)."""
    adj_a = wp.vec2(0.0, 0.0)
    adj_b = wp.vec2(0.0, 0.0)
    if distance_lower_bound(obstacles, k, a, b, radius) < margin:
        ab = b - a
        length = wp.length(ab)
        acc = float(0.0)
        adj_acc = adj * length / float(PENALTY_SAMPLES)
        # a loop, not unrolled: unrolled, the samples of both links (a division slow path each)
        # left fused_gradient with 936 B of stack on sm_90; rolled, 352 B, with the same arithmetic
        j = int(0)
        while j < PENALTY_SAMPLES:
            s = float(j) / float(PENALTY_SAMPLES - 1)
            dist, grad = obstacle_sdf_gradient(obstacles, k, a + s * ab)
            v = margin - (dist - radius)
            acc += smooth_hinge(v, smooth)
            adj_p = -adj_acc * _hinge_slope(v, smooth) * grad
            adj_a += (1.0 - s) * adj_p
            adj_b += s * adj_p
            j += 1
        if length > 0.0:
            adj_len = adj * acc / float(PENALTY_SAMPLES)
            adj_b += adj_len * ab / length
            adj_a -= adj_len * ab / length
    return adj_a, adj_b


@wp.func
def arm_penalty_adjoint(obstacles: wp.array2d(dtype=float), k: int, elbow_pos: wp.vec2, ee: wp.vec2, radius: float,
                        margin: float, smooth: float, adj: float):
    """Adjoint of geometry.arm_penalty: returns (adj elbow, adj end effector)."""
    _, adj_elbow = _segment_penalty_adjoint(obstacles, k, wp.vec2(0.0, 0.0), elbow_pos, radius, margin, smooth, adj)
    adj_e2, adj_ee = _segment_penalty_adjoint(obstacles, k, elbow_pos, ee, radius, margin, smooth, adj)
    return adj_elbow + adj_e2, adj_ee
