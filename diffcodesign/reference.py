"""The float64 reference rollout: the documented closed-loop model in NumPy, batched over designs.

It runs no kernel: under contact="mujoco" the step is MuJoCo C's (the same contact model);
otherwise the mass model comes from its host twins (``body_inertial_host``,
``mass_matrix_host``), friction from ``coulomb_friction_numpy``, the feature scales and the
MLP layout from ``policy.py``; the joint-space solve, both integrators, the kinematics and the
sampled collision penalty are written here from docs/simulator.md and docs/objective.md. Being
float64 throughout, its central differences are exact to ~1e-8 with a step of 1e-6, which is
what gradient checks need (float32 central differences of the kernels are not).
"""

from __future__ import annotations

import numpy as np

from .kernels.dynamics import INTEGRATOR_RK4, body_inertial_host, coulomb_friction_numpy, mass_matrix_host
from .kernels.geometry import PENALTY_SAMPLES
from .morphology import arm_points
from .policy import LENGTH_SCALE, POSITION_SCALE, VELOCITY_SCALE
from .scene import Box, Circle


def _acceleration(morph, l1, l2, q, qd, force, h):
    """(M + h D) a = force + b - D qd for rows (B, 2)."""
    m1, r1, i1 = body_inertial_host(l1, morph.linear_density, morph.elbow_mass)
    m2, r2, i2 = body_inertial_host(l2, morph.linear_density, morph.tip_mass)
    m11, m12, m22 = mass_matrix_host(l1, m1, r1, i1, m2, r2, i2, np.cos(q[:, 1]))
    hc = m2 * l1 * r2 * np.sin(q[:, 1])
    d1, d2 = morph.damping
    rhs1 = force[:, 0] + hc * (2 * qd[:, 0] * qd[:, 1] + qd[:, 1] ** 2) - d1 * qd[:, 0]
    rhs2 = force[:, 1] - hc * qd[:, 0] ** 2 - d2 * qd[:, 1]
    a11, a22 = m11 + h * d1, m22 + h * d2
    det = a11 * a22 - m12 ** 2
    return np.stack([(a22 * rhs1 - m12 * rhs2) / det, (a11 * rhs2 - m12 * rhs1) / det], -1)


def _sdf(scene, p):
    """Signed distances of points (..., 2) to each obstacle, (..., nobs), with the kernels' smoothing terms."""
    out = []
    for ob in scene.obstacles:
        d = p - np.asarray(ob.center)
        if isinstance(ob, Circle):
            out.append(np.sqrt((d ** 2).sum(-1) + 1e-12) - ob.radius)
        elif isinstance(ob, Box):
            c, s = np.cos(ob.angle), np.sin(ob.angle)
            lx = np.abs(c * d[..., 0] + s * d[..., 1]) - ob.half_extents[0]
            ly = np.abs(-s * d[..., 0] + c * d[..., 1]) - ob.half_extents[1]
            outside = np.sqrt(np.maximum(lx, 0) ** 2 + np.maximum(ly, 0) ** 2 + 1e-12) - 1e-6
            out.append(outside + np.minimum(np.maximum(lx, ly), 0))
    return np.stack(out, -1)


def _hinge(v, s):
    return np.where(v >= s, v - s / 2, np.where(v > 0, v ** 2 / (2 * s), 0.0))


def _mlp(spec, weights, x, limits):
    """Rows of flat weights (B, P) in the PolicySpec layout, inputs x (B, n_in) -> torques (B, 2)."""
    i = 0
    for fan_out, fan_in in spec.layer_shapes():
        w = weights[:, i:i + fan_out * fan_in].reshape(-1, fan_out, fan_in)
        i += fan_out * fan_in
        x = np.tanh(np.einsum("boi,bi->bo", w, x) + weights[:, i:i + fan_out])
        i += fan_out
    return np.asarray(limits) * x


def _mujoco_steps(batch, l1, l2, dt):
    """The step with contacts (contact="mujoco"): MuJoCo C itself, float64, on the MJCF of each
    world's morphology with the batch's contact model (tests/test_contact.py holds the Warp
    kernels' float64 step to it at ~1e-13 m). Returns step(q, qd, tau, friction) -> (q, qd)."""
    import mujoco

    from .mjcf import to_mjcf

    integrator = "rk4" if batch.rollout.config.integrator == INTEGRATOR_RK4 else "euler"
    models = [mujoco.MjModel.from_xml_string(to_mjcf(batch.morphology.from_vector(np.array([a, b]))
                                                     if batch.n_morph else batch.morphology,
                                                     batch.scene, dt=dt, contact_model=batch.contact_model,
                                                     integrator=integrator))
              for a, b in zip(l1, l2)]
    datas = [mujoco.MjData(model) for model in models]

    def step(q, qd, tau, friction):
        q_new, qd_new = np.empty_like(q), np.empty_like(qd)
        for w, (model, data) in enumerate(zip(models, datas)):
            data.qpos[:], data.qvel[:], data.ctrl[:], data.qfrc_applied[:] = q[w], qd[w], tau[w], friction[w]
            mujoco.mj_step(model, data)
            q_new[w], qd_new[w] = data.qpos, data.qvel
        return q_new, qd_new
    return step


def reference_loss(batch, X: np.ndarray, horizon_steps: int | None = None) -> np.ndarray:
    """The loss of design rows X (P, n, dim) of a ProblemBatch, in float64: (P, n).

    horizon_steps: simulate this many steps instead of the problem's (the loss is normalised by
    it), for checks as a function of horizon. Regularisers are not included.
    """
    X = np.asarray(X, np.float64)
    P, n, _ = X.shape
    k = batch.targets_per_problem
    rows = np.repeat(X.reshape(P * n, -1), k, axis=0)  # (B, dim), B = P n k worlds
    targets = np.repeat(batch.targets, n, axis=0).reshape(-1, 2)
    m, spec, scene = batch.morphology, batch.policy, batch.scene
    config = batch.rollout.config
    B, T, dt = len(rows), horizon_steps or batch.horizon_steps, batch.dt
    if batch.n_morph:
        (a0, a1), (b0, b1) = m.length_bounds
        l1, l2 = np.clip(rows[:, 0], a0, a1), np.clip(rows[:, 1], b0, b1)
    else:
        l1, l2 = np.full(B, m.link_lengths[0]), np.full(B, m.link_lengths[1])
    weights = rows[:, batch.n_morph:]
    q = np.tile(np.asarray(config.q0, np.float64), (B, 1))
    qd = np.tile(np.asarray(config.qd0, np.float64), (B, 1))
    limits = np.asarray(m.torque_limits)

    def kinematics(q):
        return arm_points(l1, l2, q)

    task, coll = np.zeros(B), np.zeros(B)
    s = np.linspace(0, 1, PENALTY_SAMPLES)[None, :, None]
    contact_step = _mujoco_steps(batch, l1, l2, dt) if batch.contact == "mujoco" else None
    for _ in range(T):
        _, ee = kinematics(q)
        e = POSITION_SCALE * (targets - ee)
        feats = np.stack([q[:, 0], q[:, 1], VELOCITY_SCALE * qd[:, 0], VELOCITY_SCALE * qd[:, 1], e[:, 0], e[:, 1],
                          np.sqrt((e ** 2).sum(-1) + 1e-8), LENGTH_SCALE * l1, LENGTH_SCALE * l2], -1)[:, :spec.n_inputs]
        tau = np.clip(_mlp(spec, weights, feats, limits), -limits, limits)
        force = tau + coulomb_friction_numpy(np.asarray(m.friction), qd, m.friction_velocity)
        if contact_step is not None:
            q, qd = contact_step(q, qd, tau, force - tau)
        elif config.integrator == 0:  # dynamics.INTEGRATOR_EULER: implicit damping
            qd = qd + dt * _acceleration(m, l1, l2, q, qd, force, dt)
            q = q + dt * qd
        else:
            a1 = _acceleration(m, l1, l2, q, qd, force, 0.0)
            v2 = qd + dt / 2 * a1
            a2 = _acceleration(m, l1, l2, q + dt / 2 * qd, v2, force, 0.0)
            v3 = qd + dt / 2 * a2
            a3 = _acceleration(m, l1, l2, q + dt / 2 * v2, v3, force, 0.0)
            v4 = qd + dt * a3
            a4 = _acceleration(m, l1, l2, q + dt * v3, v4, force, 0.0)
            q, qd = q + dt / 6 * (qd + 2 * v2 + 2 * v3 + v4), qd + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        elbow, ee = kinematics(q)
        task += ((ee - targets) ** 2).sum(-1) / T
        if scene.obstacles:
            for a, b in ((np.zeros_like(elbow), elbow), (elbow, ee)):
                pts = a[:, None] + s * (b - a)[:, None]  # (B, samples, 2)
                pen = _hinge(config.margin - (_sdf(scene, pts) - m.link_radius), config.smooth)
                coll += dt * pen.sum((1, 2)) * np.linalg.norm(b - a, axis=-1) / PENALTY_SAMPLES
    per_world = task + batch.lambda_coll * coll
    return per_world.reshape(P, n, k).mean(-1)
