"""Objective, scenes, policy counts, penalty shape, bad input, NaN handling, batching."""

import math

import numpy as np
import pytest

import diffcodesign as dcd
from diffcodesign.engine import capsule_distances
from diffcodesign.kernels import taped_steps


def test_parameter_counts_and_fairness_protocols():
    report = dcd.fairness_report()
    assert report["control"] == 1378 == dcd.PolicySpec.for_condition("control").n_params
    assert report["codesign_equal_width"] == 1442
    assert report["equal_params_width"] == 31
    assert report["codesign_equal_params"] == 1366 <= report["control"]
    eq = dcd.PolicySpec.for_condition("codesign", "equal-params")
    assert eq.hidden == (31, 31) and eq.n_params == 1366
    for hidden in [(8, 8), (16, 16), (64, 64)]:
        r = dcd.fairness_report(hidden)
        assert r["codesign_equal_params"] <= r["control"]
        w = r["equal_params_width"]
        assert dcd.parameter_count(9, (w + 1, w + 1)) > r["control"]  # largest such width


def test_objective_dimensions_and_bounds():
    co = dcd.Objective(dcd.layout("a"), target=(0.1, 0.1), condition="codesign")
    ctrl = dcd.Objective(dcd.layout("a"), target=(0.1, 0.1), condition="control")
    assert co.dim == 2 + 1442 and ctrl.dim == 1378
    np.testing.assert_allclose(co.lower[:2], [0.05, 0.05])
    np.testing.assert_allclose(co.upper[:2], [0.30, 0.30])
    assert np.all(np.isinf(co.lower[2:])) and np.all(np.isinf(ctrl.upper))
    x = co.x0(0)
    np.testing.assert_allclose(x[:2], dcd.Morphology().link_lengths)
    np.testing.assert_allclose(co.project(np.r_[[0.5, 0.0], x[2:]])[:2], [0.30, 0.05])
    assert not np.allclose(co.x0(0), co.x0(1))


def test_layouts_are_distinct_and_initial_pose_is_free():
    m = dcd.Morphology()
    for name in dcd.LAYOUT_NAMES:
        scene = dcd.layout(name)
        assert scene.obstacles and scene.description
        d = capsule_distances(scene.obstacle_array(), m.to_row()[None], np.array([dcd.DEFAULT_Q0]))
        assert d.min() > 0.01, name
    with pytest.raises(ValueError, match="layout='f'"):
        dcd.layout("f")


def test_target_grid_excludes_inflated_obstacles_and_stays_in_workspace():
    m = dcd.Morphology()
    for name in dcd.LAYOUT_NAMES:
        scene = dcd.layout(name)
        grid = dcd.target_grid(scene, m, spacing=0.05, margin=0.02)
        assert len(grid) > 40
        r = np.linalg.norm(grid, axis=1)
        assert r.max() <= m.reach and r.min() >= m.inner_radius
        assert scene.signed_distance(grid).min() >= 0.02 + m.link_radius
        # spacing is respected
        assert np.allclose(np.round(grid / 0.05), grid / 0.05)
    open_grid = dcd.target_grid(dcd.Scene(), m, spacing=0.05)
    assert len(open_grid) > len(dcd.target_grid(dcd.layout("e"), m, spacing=0.05))
    assert any(np.allclose(p, (0.0, 0.25)) for p in open_grid)


def _penalty(scene, morph_row, q):
    import warp as wp

    coll = wp.zeros(len(q))
    wp.launch(taped_steps.collision_cost, dim=(len(q), len(scene.obstacles)),
              inputs=[0, 1.0, 0.005, 0.005, wp.array(np.repeat(morph_row[None], len(q), 0)),
                      wp.array(scene.obstacle_array()), wp.array(q[None].astype(np.float32), dtype=wp.vec2)],
              outputs=[coll])
    return coll.numpy()


def test_penalty_is_zero_far_and_grows_smoothly_into_obstacles():
    scene = dcd.Scene((dcd.Circle((0.2, 0.0), 0.03),))
    row = dcd.Morphology().to_row()
    # straight arm rotating towards the post: first far away, then into it
    angles = np.linspace(1.2, 0.0, 1201)
    q = np.stack([angles, np.zeros_like(angles)], -1)
    pen = _penalty(scene, row, q)
    dist = capsule_distances(scene.obstacle_array(), np.repeat(row[None], len(q), 0), q).min(axis=(1, 2))
    assert np.all(pen[dist > 0.005 + 1e-6] == 0.0)
    assert pen[-1] > 0
    inside = dist < 0.005
    assert np.all(np.diff(pen[inside]) >= -1e-9)  # grows monotonically as the arm moves in
    steps = np.abs(np.diff(pen))
    assert steps.max() < 0.01 * pen.max()  # no jumps: 1 mrad of rotation changes it by < 1 %


def test_hard_distance_agrees_in_sign_with_mujoco():
    import mujoco

    scene = dcd.layout("e")
    m = dcd.Morphology()
    model = mujoco.MjModel.from_xml_string(dcd.to_mjcf(m, scene))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    qs = rng.uniform(-math.pi, math.pi, (60, 2))
    ours = capsule_distances(scene.obstacle_array(), np.repeat(m.to_row()[None], len(qs), 0), qs)
    links = [model.geom(f"link{i + 1}").id for i in range(2)]
    obstacles = [model.geom(f"obstacle{k}").id for k in range(len(scene.obstacles))]
    compared, contacts_seen = 0, 0
    for i, q in enumerate(qs):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        contacts_seen += data.ncon
        for k, g in enumerate(obstacles):
            for j, link in enumerate(links):
                ref = mujoco.mj_geomDistance(model, data, link, g, 1.0, None)
                if abs(ref) > 2e-3:  # sign is meaningful away from touching
                    assert np.sign(ours[i, k, j]) == np.sign(ref), (q, k, j, ours[i, k, j], ref)
                    if ref > 0:  # separation distances agree; penetration depths are measured differently
                        assert abs(ours[i, k, j] - ref) < 1e-3, (q, k, j, ours[i, k, j], ref)
                    compared += 1
    assert compared > 500 and contacts_seen > 0


def test_bad_inputs_raise_value_errors():
    scene = dcd.layout("c")
    with pytest.raises(ValueError, match="inside an obstacle"):
        dcd.Objective(scene, target=(0.06, 0.17))
    with pytest.raises(ValueError, match="out of reach"):
        dcd.Objective(scene, target=(0.7, 0.0))
    with pytest.raises(ValueError, match="out of reach"):
        dcd.Objective(scene, target=(0.29, 0.0), condition="control")
    dcd.Objective(scene, target=(0.29, 0.0), condition="codesign")  # longer links can reach it
    with pytest.raises(ValueError, match="condition='both'"):
        dcd.Objective(scene, target=(0.1, 0.1), condition="both")
    obj = dcd.Objective(scene, target=(0.1, 0.1), condition="control", horizon=0.1)
    with pytest.raises(ValueError, match=r"expected \(n, 1378\)"):
        obj.evaluate(np.zeros((2, 10)))
    with pytest.raises(ValueError, match="lambda_coll"):
        dcd.Objective(scene, target=(0.1, 0.1), lambda_coll=-1.0)
    with pytest.raises(ValueError, match="exactly one"):
        dcd.Objective(scene)


@pytest.mark.parametrize("condition", ["codesign", "control"])
def test_nan_row_gives_inf_for_that_row_only(condition):
    obj = dcd.Objective(dcd.layout("b"), target=(-0.15, 0.10), condition=condition, horizon=0.2)
    X = np.stack([obj.x0(s) for s in range(3)])
    clean = obj.evaluate(X)
    X[1, 5] = np.nan
    loss = obj.evaluate(X)
    assert np.isinf(loss[1]) and np.allclose(loss[[0, 2]], clean[[0, 2]])
    vloss, grad = obj.value_and_grad(X)
    assert np.isinf(vloss[1]) and np.all(grad[1] == 0) and np.all(np.isfinite(grad))
    np.testing.assert_allclose(vloss[[0, 2]], clean[[0, 2]], rtol=1e-5)
    m = obj.metrics(X)
    assert np.isinf(m["loss"][1]) and np.isfinite(m["loss"][0])


def test_device_array_designs_evaluate_like_host_arrays():
    """X as a float64 wp.array on the objective's device (a GA population living there) gives
    exactly the host array's results, NaN rows included; a wrong dtype or device is a ValueError."""
    import warp as wp

    scene = dcd.layout("b")
    batch = dcd.ProblemBatch(scene, np.array([[-0.15, 0.10], [0.1, 0.1]]), "codesign", horizon=0.2, device="cpu")
    X = np.stack([np.stack([batch.x0(3 * p + s) for s in range(3)]) for p in range(2)])
    X[..., batch.n_morph:] *= 2
    for bad_row in (False, True):
        if bad_row:
            X[1, 2, 7] = np.nan
        on_device = batch.metrics(wp.array(X, dtype=wp.float64, device="cpu"))
        for key, value in batch.metrics(X).items():
            np.testing.assert_array_equal(on_device[key], value)
    loss, grad = batch.value_and_grad(wp.array(X, dtype=wp.float64, device="cpu"))
    np.testing.assert_array_equal(loss, batch.value_and_grad(X)[0])
    with pytest.raises(ValueError, match="float64"):
        batch.evaluate(wp.array(X, dtype=wp.float32, device="cpu"))


def test_batched_problems_equal_single_problems():
    scene = dcd.layout("d")
    targets = np.array([[0.1, 0.1], [-0.1, 0.15], [0.05, -0.2]])
    batch = dcd.ProblemBatch(scene, targets, "codesign", horizon=0.3)
    X = np.stack([np.stack([batch.x0(10 * p + s) for s in range(4)]) for p in range(3)])
    together = batch.evaluate(X)
    assert together.shape == (3, 4)
    for p, t in enumerate(targets):
        alone = dcd.Objective(scene, target=t, condition="codesign", horizon=0.3).evaluate(X[p])
        np.testing.assert_allclose(together[p], alone, rtol=1e-6)
    assert batch.counters["rollouts"] == 12 and batch.counters["steps"] == 12 * 30


def test_multi_target_loss_is_the_mean():
    scene = dcd.layout("a")
    ts = [(0.15, 0.12), (-0.1, 0.2)]
    multi = dcd.Objective(scene, targets=ts, condition="codesign", horizon=0.3)
    X = np.stack([multi.x0(s) for s in range(3)])
    singles = [dcd.Objective(scene, target=t, condition="codesign", horizon=0.3).evaluate(X) for t in ts]
    np.testing.assert_allclose(multi.evaluate(X), np.mean(singles, axis=0), rtol=1e-6)


def test_metrics_fields_and_success_threshold():
    obj = dcd.Objective(dcd.layout("a"), target=(0.15, 0.12), condition="control", horizon=0.3, success_threshold=0.5)
    X = np.stack([obj.x0(s) for s in range(2)])
    m = obj.metrics(X)
    for key in ("trajectory_error", "final_error", "success", "collision", "weighted_collision", "penetration",
                "contact_steps", "loss"):
        assert m[key].shape == (2,) and np.all(np.isfinite(m[key]))
    assert np.all(m["success"] == (m["final_error"] < 0.5))
    np.testing.assert_allclose(m["loss"], m["trajectory_error"] + m["weighted_collision"], rtol=1e-6)
    traj = obj.trajectories(X)
    assert traj["ee"].shape == (2, 1, 31, 2)
    np.testing.assert_allclose(np.linalg.norm(traj["ee"][:, 0, -1] - (0.15, 0.12), axis=-1), m["final_error"], rtol=1e-5)
    for key, value in m.items():  # the recorded rollout's metrics are the plain rollout's, bit for bit
        np.testing.assert_array_equal(traj[key], value, err_msg=key)


@pytest.mark.parametrize("gradient_path", ["fused", "taped"])
def test_threaded_evaluation_and_workspace_reuse_are_exact(gradient_path):
    obj = dcd.Objective(dcd.layout("e"), target=(0.1, 0.1), condition="codesign", horizon=0.3)
    obj.batch.rollout.configure(gradient_path=gradient_path)
    X = np.stack([obj.x0(s) for s in range(80)])  # >= 2 x 32 worlds: the gradient path splits
    obj.batch.rollout.configure(cpu_threads=2)
    threaded = obj.evaluate(X)
    threaded_grad = obj.value_and_grad(X)  # two threads (taped: two workspaces, two tapes)
    assert obj.batch.rollout.stats.gradient_threads == 2
    if gradient_path == "taped":
        assert len(obj.batch.rollout.taped.workspaces) == 2
    obj.batch.rollout.configure(cpu_threads=1)
    np.testing.assert_array_equal(threaded, obj.evaluate(X))
    first = obj.value_and_grad(X)
    assert obj.batch.rollout.stats.gradient_threads == 1
    second = obj.value_and_grad(X)  # a cached workspace starts from zeroed accumulators
    for a, b, c in zip(first, second, threaded_grad):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
