"""The closed loop with contacts: the objective's fused kernels (thread and lanes) step MuJoCo's
contacts, so a design judged in MuJoCo C with the same contact model ends where Warp says."""

import numpy as np
import pytest

import diffcodesign as dcd
from diffcodesign.mujoco_replay import replay_policies
from experiments.cli import main


def _random_controllers(scene, targets, seed=0):
    """Designs whose strong random controllers throw the arm into the obstacles."""
    rng = np.random.default_rng(seed)
    x = np.array([dcd.Objective(scene, target=tuple(t), condition="codesign").x0(i) for i, t in enumerate(targets)])
    return x + rng.normal(0, 0.5, x.shape) * (np.arange(x.shape[1]) >= 2)


@pytest.mark.parametrize("name", ["b", "e"])
def test_the_objective_in_contact_ends_where_mujoco_c_does(name):
    scene = dcd.layout(name)
    targets = dcd.target_grid(scene, spacing=0.1)
    batch = dcd.ProblemBatch(scene, targets, "codesign", contact="mujoco")
    X = _random_controllers(scene, targets)
    traj = batch.trajectories(X[:, None])
    morphs = [batch.morphology.from_vector(x[:2]) for x in X]
    rep = replay_policies(morphs, scene, batch.policy, X[:, 2:], targets, batch.dt, batch.horizon_steps,
                          contact_model=batch.contact_model)
    assert rep["contact_steps"].sum() > 500  # contact-rich
    err = np.abs(traj["ee"][:, 0, 0] - rep["ee"]).max(axis=(1, 2))
    assert err.max() < 1e-3 and np.median(err) < 1e-5  # float32 against float64, ~2 s of contact
    np.testing.assert_allclose(traj["final_error"][:, 0], rep["final_error"], atol=1e-3)
    free = dcd.ProblemBatch(scene, targets, "codesign", contact="none").trajectories(X[:, None])
    assert np.abs(free["ee"][:, 0, 0] - rep["ee"]).max() > 0.1  # without contacts the arm goes elsewhere


def test_lanes_and_thread_kernels_agree_in_contact():
    scene = dcd.layout("e")
    targets = dcd.target_grid(scene, spacing=0.1)
    X = _random_controllers(scene, targets)[:, None]
    thread = dcd.ProblemBatch(scene, targets, "codesign", contact="mujoco", forward_kernel="thread").evaluate(X)
    lanes = dcd.ProblemBatch(scene, targets, "codesign", contact="mujoco", forward_kernel="lanes").evaluate(X)
    np.testing.assert_allclose(lanes, thread, rtol=1e-5)


def test_bad_contact_input_to_the_objective_is_refused():
    with pytest.raises(ValueError, match="unknown; allowed"):
        dcd.Objective(dcd.layout("c"), target=(0.0, 0.2), contact="hard")
    with pytest.raises(ValueError, match="contact_model must be a ContactModel or None, got tuple"):
        dcd.Objective(dcd.layout("c"), target=(0.0, 0.2), contact_model=(0.02, 1.0))


@pytest.mark.parametrize("solver", ["ga", "adam"])
def test_reproduce_in_contact_is_judged_in_the_same_physics(tmp_path, solver):
    out = tmp_path / "rep"
    assert main(["reproduce", "--quick", "--solver", solver, "--contact", "mujoco", "--layouts", "e",
                 "--case-layout", "", "--generations", "2", "--no-progress", "--out", str(out)]) == 0
    for unit in ("e__control", "e__codesign"):
        with np.load(out / "units" / f"{unit}.npz") as z:
            np.testing.assert_allclose(z["warp_final_error"], z["mujoco_final_error"], atol=1e-4)
            assert z["mujoco_contact_steps"].sum() > 0
