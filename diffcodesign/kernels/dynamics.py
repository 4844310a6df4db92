"""Dynamics of the RR arm: the mass model, friction, torque limits, the two integrators, kinematics.

Every function is generic over the float type (constants are written ``type(x)(c)``): the
closed-loop kernels call them in float32, the open-loop ``step`` and ``forward_kinematics`` are
compiled in float32 and float64 (``diffcodesign.torch.simulate`` with float64 tensors), and the
host runs the mass model's Python bodies on NumPy float64 (``body_inertial_host``,
``mass_matrix_host``: ``Morphology.link_inertials``, the MJCF export, the validation's mass
matrix). Laws that need a transcendental function keep a NumPy twin right beside the Warp
function (``coulomb_friction_numpy``), held equal by a test.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import warp as wp

from ..rows import (COL_DAMP1, COL_DAMP2, COL_FRIC1, COL_FRIC2, COL_L1, COL_L2, COL_M_ELBOW, COL_M_TIP, COL_RHO,
                    COL_TAU1, COL_TAU2, COL_VSCALE)

INTEGRATOR_EULER = 0
INTEGRATOR_RK4 = 1


# ---- the mass model (Warp and NumPy) ------------------------------------------------------
@wp.func
def body_inertial(length: Any, rho: Any, point_mass: Any):
    """(mass, COM distance from the joint, COM inertia) of a uniform rod of linear density rho
    with a point mass at its far end."""
    half = type(length)(0.5)
    rod = rho * length
    mass = rod + point_mass
    com = (rod * half * length + point_mass * length) / mass
    dr = half * length - com
    dp = length - com
    inertia = rod * length * length / type(length)(12.0) + rod * dr * dr + point_mass * dp * dp
    return mass, com, inertia


@wp.func
def mass_matrix(l1: Any, m1: Any, r1: Any, i1: Any, m2: Any, r2: Any, i2: Any, cos_q2: Any):
    """(M11, M12, M22) of the joint-space inertia from the two bodies' inertials."""
    m22 = i2 + m2 * r2 * r2
    m12 = m22 + m2 * l1 * r2 * cos_q2
    m11 = i1 + m1 * r1 * r1 + m22 + m2 * (l1 * l1 + type(l1)(2.0) * l1 * r2 * cos_q2)
    return m11, m12, m22


# The host calls the undecorated Python bodies, element by element (type(x)(c) needs scalars):
# once a kernel that uses a generic wp.func has been compiled in the process, calling the wp.func
# from Python dispatches to its typed overloads and rejects NumPy scalars.
def _elementwise(fn):
    vectorised = np.vectorize(fn, otypes=None)

    def host(*args):
        out = vectorised(*(np.asarray(a, np.float64) for a in args))
        return tuple(o[()] if o.ndim == 0 else o for o in out)
    host.__doc__ = fn.__doc__
    return host


body_inertial_host = _elementwise(body_inertial.func)
mass_matrix_host = _elementwise(mass_matrix.func)


# ---- friction (Warp, with its NumPy twin) ---------------------------------------------------
@wp.func
def coulomb_friction(level: Any, qd: Any, velocity_scale: Any):
    """Smooth Coulomb friction tau_f = -F tanh(qd / v_s), held over the step like the torque."""
    return -level * wp.tanh(qd / velocity_scale)


def coulomb_friction_numpy(level, qd, velocity_scale):
    """coulomb_friction on NumPy arrays (the MuJoCo references apply it through qfrc_applied)."""
    return -np.asarray(level) * np.tanh(np.asarray(qd) / velocity_scale)


# ---- one step -------------------------------------------------------------------------------
@wp.func
def acceleration(morph: wp.array2d(dtype=Any), world: int, q: Any, qd: Any, force: Any, h: Any):
    """Solve (M(q) + h D) a = force + b(q, qd) - D qd for the joint accelerations.

    h = 0 gives the explicit dynamics (RK4); h = dt gives MuJoCo's implicit-damping Euler.
    force holds motor torque plus friction.
    """
    l1 = morph[world, COL_L1]
    rho = morph[world, COL_RHO]
    d1 = morph[world, COL_DAMP1]
    d2 = morph[world, COL_DAMP2]
    m1, r1, i1 = body_inertial(l1, rho, morph[world, COL_M_ELBOW])
    m2, r2, i2 = body_inertial(morph[world, COL_L2], rho, morph[world, COL_M_TIP])
    m11, m12, m22 = mass_matrix(l1, m1, r1, i1, m2, r2, i2, wp.cos(q[1]))
    hc = m2 * l1 * r2 * wp.sin(q[1])
    rhs1 = force[0] + hc * (type(h)(2.0) * qd[0] * qd[1] + qd[1] * qd[1]) - d1 * qd[0]
    rhs2 = force[1] - hc * qd[0] * qd[0] - d2 * qd[1]
    a11 = m11 + h * d1
    a22 = m22 + h * d2
    det = a11 * a22 - m12 * m12
    return wp.vector((a22 * rhs1 - m12 * rhs2) / det, (a11 * rhs2 - m12 * rhs1) / det)


@wp.func
def applied_force(morph: wp.array2d(dtype=Any), world: int, qd: Any, tau: Any):
    """Motor torque clamped to the limits (as MuJoCo clamps ctrl) plus friction."""
    t1 = morph[world, COL_TAU1]
    t2 = morph[world, COL_TAU2]
    vs = morph[world, COL_VSCALE]
    return wp.vector(wp.clamp(tau[0], -t1, t1) + coulomb_friction(morph[world, COL_FRIC1], qd[0], vs),
                     wp.clamp(tau[1], -t2, t2) + coulomb_friction(morph[world, COL_FRIC2], qd[1], vs))


@wp.func
def integrate(morph: wp.array2d(dtype=Any), world: int, q: Any, qd: Any, tau: Any, dt: Any, integrator: int):
    """One step from (q, qd) under torque tau; returns the new (q, qd) packed as vec4."""
    force = applied_force(morph, world, qd, tau)
    half = type(dt)(0.5)
    zero = type(dt)(0.0)
    q_new = q
    qd_new = qd
    if integrator == INTEGRATOR_RK4:
        a1 = acceleration(morph, world, q, qd, force, zero)
        q2 = q + half * dt * qd
        v2 = qd + half * dt * a1
        a2 = acceleration(morph, world, q2, v2, force, zero)
        q3 = q + half * dt * v2
        v3 = qd + half * dt * a2
        a3 = acceleration(morph, world, q3, v3, force, zero)
        q4 = q + dt * v3
        v4 = qd + dt * a3
        a4 = acceleration(morph, world, q4, v4, force, zero)
        two = type(dt)(2.0)
        sixth = dt / type(dt)(6.0)
        qd_new = qd + sixth * (a1 + two * a2 + two * a3 + a4)
        q_new = q + sixth * (qd + two * v2 + two * v3 + v4)
    else:
        acc = acceleration(morph, world, q, qd, force, dt)
        qd_new = qd + dt * acc
        q_new = q + dt * qd_new
    return wp.vector(q_new[0], q_new[1], qd_new[0], qd_new[1])


# ---- kinematics -----------------------------------------------------------------------------
@wp.func
def elbow(morph: wp.array2d(dtype=Any), world: int, q: Any):
    l1 = morph[world, COL_L1]
    return wp.vector(l1 * wp.cos(q[0]), l1 * wp.sin(q[0]))


@wp.func
def end_effector_from(morph: wp.array2d(dtype=Any), world: int, q: Any, elbow_pos: Any):
    """The end effector given the elbow already computed for q (saves two trig calls)."""
    l2 = morph[world, COL_L2]
    a = q[0] + q[1]
    return elbow_pos + wp.vector(l2 * wp.cos(a), l2 * wp.sin(a))


@wp.func
def end_effector(morph: wp.array2d(dtype=Any), world: int, q: Any):
    return end_effector_from(morph, world, q, elbow(morph, world, q))
