"""End-to-end gradients at the default 2 s horizon against an independent float64 re-implementation.

The reference below is written from the documented model (README "The model in a few lines",
docs/simulator.md, docs/objective.md), in NumPy float64, sharing no code with the kernels: its
gradients are central differences (h = 1e-6, float64), so they are exact to ~1e-8. The
toolkit's float32 tape gradients are compared per coordinate for the link lengths and along
random directions for the weights.
"""

import numpy as np
import pytest

import diffcodesign as dcd

HORIZON = 2.0  # s, the default
CIRCLES = dcd.Scene((dcd.Circle((0.16, 0.06), 0.03), dcd.Circle((0.05, 0.16), 0.035)))
BOX = dcd.Scene((dcd.Circle((0.16, 0.06), 0.03), dcd.Box((0.05, 0.16), (0.03, 0.02), 0.4)))
TARGET = (0.0, 0.22)
FD_STEP = 1e-6


def _inertial(length, rho, point):
    rod = rho * length
    mass = rod + point
    com = (rod * length / 2 + point * length) / mass
    inertia = rod * length**2 / 12 + rod * (length / 2 - com) ** 2 + point * (length - com) ** 2
    return mass, com, inertia


def _accel(m: dcd.Morphology, l1, l2, q, qd, force, h):
    """(M + h D) a = force + b - D qd, batched over rows; (B, 2) arrays."""
    m1, r1, i1 = _inertial(l1, m.linear_density, m.elbow_mass)
    m2, r2, i2 = _inertial(l2, m.linear_density, m.tip_mass)
    c2, s2 = np.cos(q[:, 1]), np.sin(q[:, 1])
    M22 = i2 + m2 * r2**2
    M12 = i2 + m2 * (r2**2 + l1 * r2 * c2)
    M11 = i1 + m1 * r1**2 + i2 + m2 * (l1**2 + r2**2 + 2 * l1 * r2 * c2)
    hc = m2 * l1 * r2 * s2
    d1, d2 = m.damping
    rhs = np.stack([force[:, 0] + hc * (2 * qd[:, 0] * qd[:, 1] + qd[:, 1] ** 2) - d1 * qd[:, 0],
                    force[:, 1] - hc * qd[:, 0] ** 2 - d2 * qd[:, 1]], -1)
    A11, A22 = M11 + h * d1, M22 + h * d2
    det = A11 * A22 - M12**2
    return np.stack([(A22 * rhs[:, 0] - M12 * rhs[:, 1]) / det, (A11 * rhs[:, 1] - M12 * rhs[:, 0]) / det], -1)


def _sdf(scene, p):
    """Signed distance of points (..., 2) to each obstacle: (..., nobs)."""
    out = []
    for ob in scene.obstacles:
        d = p - np.asarray(ob.center)
        if isinstance(ob, dcd.Circle):
            out.append(np.sqrt((d**2).sum(-1) + 1e-12) - ob.radius)
        else:
            c, s = np.cos(ob.angle), np.sin(ob.angle)
            lx = np.abs(c * d[..., 0] + s * d[..., 1]) - ob.half_extents[0]
            ly = np.abs(-s * d[..., 0] + c * d[..., 1]) - ob.half_extents[1]
            outside = np.sqrt(np.maximum(lx, 0) ** 2 + np.maximum(ly, 0) ** 2 + 1e-12) - 1e-6
            out.append(outside + np.minimum(np.maximum(lx, ly), 0))
    return np.stack(out, -1)


def _hinge(v, s):
    return np.where(v >= s, v - s / 2, np.where(v > 0, v**2 / (2 * s), 0.0))


def _mlp(spec, W, x, limits):
    """Rows W (B, P) in the flat PolicySpec layout, inputs x (B, n_in)."""
    i = 0
    for fan_out, fan_in in spec.layer_shapes():
        w = W[:, i:i + fan_out * fan_in].reshape(-1, fan_out, fan_in)
        i += fan_out * fan_in
        x = np.tanh(np.einsum("boi,bi->bo", w, x) + W[:, i:i + fan_out])
        i += fan_out
    return np.asarray(limits) * x


def reference_loss(obj: dcd.Objective, X: np.ndarray, integrator: str) -> np.ndarray:
    """L = (1/T) sum_t |p_t - x*|^2 + lambda dt sum_t sum_links,obstacles (|link|/9) sum_j hinge(margin - (sdf - r))."""
    m, spec, scene = obj.morphology, obj.policy, obj.scene
    B, T, dt = len(X), obj.horizon_steps, obj.dt
    if obj.n_morph:
        l1, l2 = np.clip(X[:, 0], 0.05, 0.30), np.clip(X[:, 1], 0.05, 0.30)
    else:
        l1, l2 = np.full(B, m.link_lengths[0]), np.full(B, m.link_lengths[1])
    W = X[:, obj.n_morph:]
    target = np.asarray(obj.targets[0])
    q = np.tile(np.asarray(dcd.morphology.DEFAULT_Q0), (B, 1))
    qd = np.zeros((B, 2))
    fk = lambda q: (np.stack([l1 * np.cos(q[:, 0]), l1 * np.sin(q[:, 0])], -1),  # noqa: E731
                    np.stack([l1 * np.cos(q[:, 0]) + l2 * np.cos(q[:, 0] + q[:, 1]),
                              l1 * np.sin(q[:, 0]) + l2 * np.sin(q[:, 0] + q[:, 1])], -1))
    task = np.zeros(B)
    coll = np.zeros(B)
    s = np.linspace(0, 1, 9)[None, :, None]
    for _ in range(T):
        _, ee = fk(q)
        e = 4.0 * (target - ee)
        feats = np.stack([q[:, 0], q[:, 1], 0.1 * qd[:, 0], 0.1 * qd[:, 1], e[:, 0], e[:, 1],
                          np.sqrt((e**2).sum(-1) + 1e-8), 4 * l1, 4 * l2], -1)[:, :spec.n_inputs]
        tau = np.clip(_mlp(spec, W, feats, m.torque_limits), -np.asarray(m.torque_limits), m.torque_limits)
        force = tau - np.asarray(m.friction) * np.tanh(qd / m.friction_velocity)
        if integrator == "euler":
            qd = qd + dt * _accel(m, l1, l2, q, qd, force, dt)
            q = q + dt * qd
        else:
            a1 = _accel(m, l1, l2, q, qd, force, 0.0)
            v2 = qd + dt / 2 * a1
            a2 = _accel(m, l1, l2, q + dt / 2 * qd, v2, force, 0.0)
            v3 = qd + dt / 2 * a2
            a3 = _accel(m, l1, l2, q + dt / 2 * v2, v3, force, 0.0)
            v4 = qd + dt * a3
            a4 = _accel(m, l1, l2, q + dt * v3, v4, force, 0.0)
            q, qd = q + dt / 6 * (qd + 2 * v2 + 2 * v3 + v4), qd + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        elbow, ee = fk(q)
        task += ((ee - target) ** 2).sum(-1) / T
        for a, b in ((np.zeros_like(elbow), elbow), (elbow, ee)):
            pts = a[:, None] + s * (b - a)[:, None]  # (B, 9, 2)
            pen = _hinge(obj.batch.rollout.config.margin - (_sdf(scene, pts) - m.link_radius),
                         obj.batch.rollout.config.smooth)
            coll += dt * pen.sum((1, 2)) * np.linalg.norm(b - a, axis=-1) / 9
    return task + obj.lambda_coll * coll


def _designs(obj, n=4):
    X = np.stack([obj.x0(s) for s in range(n)])
    X[:, obj.n_morph:] *= 3.0  # brisk motions: contacts within the 2 s
    if obj.n_morph:
        X[:, :2] += np.linspace(-0.02, 0.02, n)[:, None]
    return X


CASES = [("circles", "euler", "codesign"), ("circles", "euler", "control"), ("box", "euler", "codesign"),
         ("circles", "rk4", "codesign"), ("box", "rk4", "control")]
# measured over the cases (2-core CPU): loss <= 2.6e-7 relative; link lengths <= 1.0e-4 relative
# per coordinate; weight directions <= 6e-5 norm-wise over the designs, and <= 1e-3 per design
# where a design's derivative is small (float32 absolute noise ~3e-6 against derivatives ~0.05-0.3)
LOSS_TOLERANCE = 2e-6
LENGTH_TOLERANCE = 3e-4
DIRECTION_TOLERANCE = 2e-4
ROW_TOLERANCE = 3e-3


@pytest.mark.parametrize("scene_name, integrator, condition", CASES)
def test_gradients_at_the_default_horizon_match_a_float64_reference(scene_name, integrator, condition):
    scene = CIRCLES if scene_name == "circles" else BOX
    obj = dcd.Objective(scene, target=TARGET, condition=condition, horizon=HORIZON, integrator=integrator)
    X = _designs(obj)
    metrics = obj.metrics(X)
    assert metrics["collision"].max() > 0  # the penalty's gradient is part of what is checked
    loss, grad = obj.value_and_grad(X)
    ref = reference_loss(obj, X, integrator)
    np.testing.assert_allclose(loss, ref, rtol=LOSS_TOLERANCE)

    def fd(D):
        return (reference_loss(obj, X + FD_STEP * D, integrator) - reference_loss(obj, X - FD_STEP * D, integrator)) \
            / (2 * FD_STEP)

    for j in range(obj.n_morph):  # per coordinate: each link length
        D = np.zeros_like(X)
        D[:, j] = 1.0
        numeric = fd(D)
        err = np.abs(grad[:, j] - numeric) / np.maximum(np.abs(numeric), 1e-2)
        assert err.max() <= LENGTH_TOLERANCE, (j, grad[:, j], numeric, err)
    rng = np.random.default_rng(0)
    for _ in range(3):  # the weights along random directions (in the objective's coordinate scales)
        D = rng.standard_normal(X.shape) * obj.scale
        D[:, :obj.n_morph] = 0.0
        numeric = fd(D)
        analytic = (grad * D).sum(1)
        assert np.linalg.norm(analytic - numeric) <= DIRECTION_TOLERANCE * np.linalg.norm(numeric), (analytic, numeric)
        row = np.abs(analytic - numeric) / np.maximum(np.abs(numeric), 1e-2 * np.abs(numeric).max())
        assert row.max() <= ROW_TOLERANCE, (analytic, numeric, row)
