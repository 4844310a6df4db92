"""The Warp arm against MuJoCo C and MuJoCo-Warp (issue: foundation)."""

import numpy as np
import pytest

import diffcodesign as dcd
from diffcodesign.validation import EE_TOLERANCE, Q_TOLERANCE, random_morphologies, smooth_torques, validate


# MuJoCo-Warp steps slowly on the CPU (a launch per kernel per step): its 1000-step rows at
# dt 0.002 take a minute there, so they run with --runslow (and in `codesign validate`)
@pytest.mark.parametrize("reference, dts", [("mujoco", (0.01, 0.002)), ("mujoco_warp", (0.01,)),
                                            pytest.param("mujoco_warp", (0.002,), marks=pytest.mark.slow)])
def test_matches_references_within_tolerance(reference, dts):
    rows = validate(n_morphologies=5, dts=dts, integrators=("euler", "rk4"), duration=2.0,
                    references=(reference,), friction_modes=(True, False))
    assert len(rows) == 5 * len(dts) * 2 * 2
    assert len({r.link_lengths for r in rows}) == 5  # distinct morphologies, one batched model each run
    worst_ee = max(r.max_ee_error for r in rows)
    worst_q = max(r.max_q_error for r in rows)
    assert worst_ee <= EE_TOLERANCE, worst_ee
    assert worst_q <= Q_TOLERANCE, worst_q


def test_trajectory_record_shapes_and_fk():
    morphs = random_morphologies(3, seed=4)
    tau = smooth_torques(morphs, 50, 0.01, seed=5)
    tr = dcd.simulate(morphs, tau, dt=0.01)
    for a in (tr.q, tr.qd, tr.ee, tr.elbow):
        assert a.shape == (3, 51, 2) and np.all(np.isfinite(a))
    l1 = np.array([m.link_lengths[0] for m in morphs])[:, None]
    np.testing.assert_allclose(np.linalg.norm(tr.elbow, axis=-1), np.broadcast_to(l1, (3, 51)), rtol=1e-5)


def test_torques_are_clamped_to_limits():
    m = dcd.Morphology()
    big = np.full((1, 30, 2), 10.0)
    at_limit = np.broadcast_to(np.array(m.torque_limits), (1, 30, 2))
    np.testing.assert_allclose(dcd.simulate(m, big).q, dcd.simulate(m, at_limit).q, atol=1e-6)


def test_shared_morphology_broadcasts():
    tau = np.zeros((4, 10, 2))
    assert dcd.simulate(dcd.Morphology(), tau).q.shape == (4, 11, 2)


@pytest.mark.parametrize("torques, fragment", [
    (np.zeros((10, 2)), "shape"),
    (np.zeros((1, 10, 3)), "shape"),
    (np.full((1, 10, 2), np.nan), "NaN"),
])
def test_bad_torques_raise(torques, fragment):
    with pytest.raises(ValueError, match=fragment):
        dcd.simulate(dcd.Morphology(), torques)


def test_bad_integrator_and_dt_raise():
    tau = np.zeros((1, 5, 2))
    with pytest.raises(ValueError, match="integrator='midpoint'.*allowed"):
        dcd.simulate(dcd.Morphology(), tau, integrator="midpoint")
    with pytest.raises(ValueError, match=r"dt=.*\(0, 0.05\]"):
        dcd.simulate(dcd.Morphology(), tau, dt=-0.01)
    with pytest.raises(ValueError, match="morphologies for 1"):
        dcd.simulate([dcd.Morphology()] * 2, tau)


def test_mjcf_has_same_inertials():
    import mujoco

    m = dcd.Morphology(link_lengths=(0.2, 0.1))
    model = mujoco.MjModel.from_xml_string(dcd.to_mjcf(m, dt=0.005))
    (m1, c1, i1), (m2, c2, i2) = m.link_inertials()
    np.testing.assert_allclose(model.body_mass[1:], [m1, m2])
    np.testing.assert_allclose(model.body_ipos[1:, 0], [c1, c2])
    np.testing.assert_allclose(model.body_inertia[1:, 2], [i1, i2])
    np.testing.assert_allclose(model.actuator_ctrlrange, [[-0.15, 0.15], [-0.08, 0.08]])
    assert model.opt.timestep == 0.005


def test_explicit_rk4_divergence_is_reported_not_hidden():
    """Light links with strong damping: explicit RK4 diverges in both simulators, Euler does not."""
    import dataclasses

    from diffcodesign.validation import RK4_REAL_AXIS_LIMIT, damping_stiffness

    m = dataclasses.replace(dcd.Morphology(), link_lengths=(0.057, 0.081), damping=(0.067, 0.065))
    assert damping_stiffness(m, 0.01) > RK4_REAL_AXIS_LIMIT
    tau = smooth_torques([m], 200, 0.01, seed=1)
    rk4 = dcd.simulate(m, tau, dt=0.01, integrator="rk4")
    assert not np.all(np.isfinite(rk4.q))
    assert dcd.mujoco_rollout(m, tau, dt=0.01, integrator="rk4")["diverged"][0]
    euler = dcd.simulate(m, tau, dt=0.01, integrator="euler")
    ref = dcd.mujoco_rollout(m, tau, dt=0.01, integrator="euler")
    assert not ref["diverged"][0] and np.abs(euler.ee - ref["ee"]).max() <= EE_TOLERANCE
