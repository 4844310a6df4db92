"""The shortcuts of the fast paths change nothing: the bounding-circle skips of the penalty and of
the hard-distance metrics give the values of the full computation."""

import numpy as np
import warp as wp

import diffcodesign as dcd
from diffcodesign.kernels import geometry
from diffcodesign.engine import WorldBatch, capsule_distances
from diffcodesign.kernels import taped_steps

MARGIN, SMOOTH = 0.005, 0.005


def _numpy_sdf(ob, p):
    d = p - np.asarray(ob.center)
    if isinstance(ob, dcd.Circle):
        return np.sqrt((d * d).sum(-1) + 1e-12) - ob.radius
    c, s = np.cos(ob.angle), np.sin(ob.angle)
    lx = np.abs(c * d[..., 0] + s * d[..., 1]) - ob.half_extents[0]
    ly = np.abs(-s * d[..., 0] + c * d[..., 1]) - ob.half_extents[1]
    ox, oy = np.maximum(lx, 0), np.maximum(ly, 0)
    return np.sqrt(ox * ox + oy * oy + 1e-12) - 1e-6 + np.minimum(np.maximum(lx, ly), 0)


def _numpy_penalty(scene, morph, q):
    """Every sample of the smooth penalty, no shortcut (float64)."""
    l1, l2 = morph.link_lengths
    elbow = np.stack([l1 * np.cos(q[:, 0]), l1 * np.sin(q[:, 0])], -1)
    ee = elbow + np.stack([l2 * np.cos(q[:, 0] + q[:, 1]), l2 * np.sin(q[:, 0] + q[:, 1])], -1)
    s = np.linspace(0, 1, geometry.PENALTY_SAMPLES)[None, :, None]
    total = np.zeros(len(q))
    for a, b in ((np.zeros_like(elbow), elbow), (elbow, ee)):
        pts = a[:, None] + s * (b - a)[:, None]
        length = np.linalg.norm(b - a, axis=-1)
        for ob in scene.obstacles:
            v = MARGIN - (_numpy_sdf(ob, pts) - morph.link_radius)
            hinge = np.where(v >= SMOOTH, v - 0.5 * SMOOTH, np.where(v > 0, v * v / (2 * SMOOTH), 0.0))
            total += hinge.sum(1) * length / geometry.PENALTY_SAMPLES
    return total


def test_penalty_skip_gives_the_full_sum():
    scene = dcd.layout("e")
    morph = dcd.Morphology()
    rng = np.random.default_rng(4)
    q = rng.uniform(-np.pi, np.pi, (4000, 2))
    n = len(q)
    coll = wp.zeros(n)
    wp.launch(taped_steps.collision_cost, dim=(n, len(scene.obstacles)),
              inputs=[0, 1.0, MARGIN, SMOOTH, wp.array(np.repeat(morph.to_row()[None], n, 0).astype(np.float32)),
                      wp.array(scene.obstacle_array(), dtype=float), wp.array(q[None].astype(np.float32), dtype=wp.vec2)],
              outputs=[coll])
    ours, ref = coll.numpy(), _numpy_penalty(scene, morph, q)
    assert (ref > 0).sum() > 200 and (ref == 0).sum() > 200  # both regimes are exercised
    np.testing.assert_array_equal(ours[ref == 0], 0.0)
    np.testing.assert_allclose(ours, ref, rtol=1e-4, atol=1e-9)


def test_fused_metrics_equal_distances_of_every_recorded_pose():
    scene = dcd.layout("e")
    batch = dcd.ProblemBatch(scene, dcd.target_grid(scene, spacing=0.1)[:6], "codesign", horizon=0.6)
    rng = np.random.default_rng(1)
    X = np.stack([np.stack([batch.x0(s) for s in range(8)])] * batch.n_problems)
    X[..., batch.n_morph:] *= rng.uniform(2, 6, X.shape[:2])[..., None]  # large weights: fast swings, contacts
    metrics = batch.metrics(X)
    traj = batch.trajectories(X)
    rows = batch.morphology.to_row()[None].repeat(X.shape[0] * X.shape[1], 0)
    rows[:, :2] = X[..., :2].reshape(-1, 2)
    q = traj["q"][:, :, 0, 1:].reshape(-1, batch.horizon_steps, 2)  # poses after every step
    dist = capsule_distances(scene.obstacle_array(), np.repeat(rows, batch.horizon_steps, 0),
                             q.reshape(-1, 2)).reshape(len(rows), batch.horizon_steps, -1).min(-1)
    np.testing.assert_allclose(metrics["min_distance"].ravel(), dist.min(1), atol=1e-6)
    np.testing.assert_array_equal(metrics["contact_steps"].ravel(), (dist < 0).sum(1))
    assert (metrics["contact_steps"] > 0).any() and (metrics["contact_steps"] == 0).any()


def test_gradients_summed_per_design_equal_per_world_gradients_summed():
    """value_and_grad reduces the per-world buffers per design (any world order, unused designs)."""
    scene = dcd.layout("b")
    batch = dcd.ProblemBatch(scene, [(0.1, 0.1)], "codesign", horizon=0.2)
    rollout = batch.rollout
    rng = np.random.default_rng(2)
    params = batch.policy.init(rng, 3) * 3  # design 2 drives no world
    dow = np.array([1, 0, 1, 1, 0])
    rows = np.repeat(dcd.Morphology().to_row()[None], len(dow), 0)
    targets = rng.uniform(-0.2, 0.2, (len(dow), 2))
    weight = rng.uniform(0.5, 1.5, len(dow)).astype(np.float32)

    def worlds(weights, design_of_world):
        return WorldBatch(weights=weights, weight_offset=0, design_of_world=design_of_world.astype(np.int32),
                          morph_rows=rows, targets=targets.astype(np.float32), task_weight=weight,
                          collision_weight=weight * np.float32(100.0), bad=np.zeros(len(weights), bool))

    per_design = rollout.value_and_grad(worlds(params, dow))
    per_world = rollout.value_and_grad(worlds(params[dow], np.arange(len(dow))))
    np.testing.assert_array_equal(per_design.task, per_world.task)
    for name in ("grad_weights", "grad_morph"):
        expected = np.stack([getattr(per_world, name)[dow == d].sum(0) for d in range(3)])
        np.testing.assert_allclose(getattr(per_design, name), expected, rtol=1e-6, atol=1e-9)
        assert np.all(getattr(per_design, name)[2] == 0) and np.abs(getattr(per_design, name)[:2]).max() > 0
