"""Contacts on every path: RK4 as MuJoCo's mj_RungeKutta (contacts at every stage), the taped
gradient path, recorded rollouts and the torch bridge, each against a reference."""

import dataclasses

import numpy as np
import pytest
import torch

import diffcodesign as dcd
from diffcodesign import validation
from diffcodesign.contact import ContactModel
from diffcodesign.mujoco_runs import mujoco_rollout
from diffcodesign.torch import rollout, simulate

from test_contact_gradients import _contact_rich


@pytest.mark.parametrize("name", ["posts", "e"])
def test_rk4_in_contact_reproduces_mujoco_c(name):
    # dt 0.002: at 0.01 s explicit RK4 diverges on light, strongly damped links in both simulators
    scene = validation.CLUTTER if name == "posts" else dcd.layout(name)
    morphs = validation.random_morphologies(8, 34)
    q0 = validation.free_start_poses(scene, morphs, np.random.default_rng(1034))
    tau = validation.contact_torques(morphs, 1000, 0.002, 2034, "steps")
    ref = mujoco_rollout(morphs, tau, q0=q0, dt=0.002, integrator="rk4", scene=scene, contact_model=ContactModel())
    assert (ref["contacts"] > 0).sum(1).min() > 0 if name == "posts" else (ref["contacts"] > 0).sum() > 500
    f64 = dcd.simulate(morphs, tau, q0=q0, dt=0.002, integrator="rk4", scene=scene, contact="mujoco",
                       precision="float64")
    assert np.abs(f64.ee - ref["ee"]).max() < 1e-9  # 1.7e-11 is seen
    f32 = dcd.simulate(morphs, tau, q0=q0, dt=0.002, integrator="rk4", scene=scene, contact="mujoco")
    assert np.abs(f32.ee - ref["ee"]).max() < validation.CONTACT_EE_TOLERANCE  # 2e-5 is seen


@pytest.mark.parametrize("integrator, dt", [("euler", 0.01), ("rk4", 0.005)])
def test_the_taped_path_gives_the_fused_gradient_in_contact(integrator, dt):
    batch, X = _contact_rich("e")
    fused = dcd.ProblemBatch(batch.scene, batch.targets, "codesign", integrator=integrator, dt=dt)
    taped = dcd.ProblemBatch(batch.scene, batch.targets, "codesign", integrator=integrator, dt=dt,
                             gradient_path="taped")
    assert fused.contact == "mujoco" and np.mean(fused.metrics(X)["contact_steps"]) > 0.3 * fused.horizon_steps
    loss_f, grad_f = fused.value_and_grad(X)
    loss_t, grad_t = taped.value_and_grad(X)
    # bit-identical on the CPU; CUDA compiles the two paths' products into different FMAs
    np.testing.assert_allclose(loss_t, loss_f, rtol=0 if fused.rollout.device.is_cpu else 1e-5)
    # the same derivative, one written as one sweep, one from Warp's adjoints: 8e-7 is seen on the
    # CPU; on CUDA (an H200) 4e-5 (Euler) and 9e-5 (RK4), the states differing in float32 rounding
    tolerance = 5e-6 if fused.rollout.device.is_cpu else 2e-4
    assert np.abs(grad_t - grad_f).max() <= tolerance * np.abs(grad_f).max()


def test_rk4_gradients_in_contact_match_the_mujoco_reference_at_2s():
    batch, X = _contact_rich("e")
    rk4 = dcd.ProblemBatch(batch.scene, batch.targets, "codesign", integrator="rk4", dt=0.005)
    report = dcd.gradcheck(rk4, X, horizons=(2.0,), directions=3, tolerance=1e-3)
    for cls, entry in report["classes"].items():
        assert entry["median_relative_error"][0] < 1e-4, cls  # ~3e-5 is seen
        assert entry["fraction_within"][0] >= 0.9, cls


def test_torch_simulate_in_contact_matches_central_differences():
    scene = validation.CLUTTER
    morphs = validation.random_morphologies(4, 34)
    q0 = validation.free_start_poses(scene, morphs, np.random.default_rng(1034))
    tau = validation.contact_torques(morphs, 200, 0.01, 2034, "steps")
    inputs = {"link_lengths": torch.tensor([m.link_lengths for m in morphs], dtype=torch.float64),
              "torques": torch.tensor(tau), "q0": torch.tensor(q0)}

    def final_ee(**kw):
        traj = simulate(**kw, scene=scene, contact="mujoco")
        return traj.ee[:, -1].sum(), traj

    leaves = {k: v.clone().requires_grad_(True) for k, v in inputs.items()}
    out, traj = final_ee(**leaves)
    baseline = [dataclasses.replace(dcd.Morphology(), link_lengths=m.link_lengths) for m in morphs]  # what simulate runs
    contacts = dcd.simulate(baseline, tau, q0=q0, scene=scene, contact="mujoco").contacts
    assert (contacts > 0).sum(1).min() > 10  # every rollout is in contact for part of its 2 s
    out.backward()
    rng = np.random.default_rng(0)
    for name, leaf in leaves.items():
        for _ in range(2):
            d = torch.tensor(rng.normal(size=leaf.shape))
            plus = dict(inputs, **{name: inputs[name] + 1e-6 * d})
            minus = dict(inputs, **{name: inputs[name] - 1e-6 * d})
            central = (float(final_ee(**plus)[0]) - float(final_ee(**minus)[0])) / 2e-6
            assert float((leaf.grad * d).sum()) == pytest.approx(central, rel=2e-4), name  # ~1e-5 is seen


def test_torch_rollout_in_contact_gives_the_objective_gradient():
    obj = dcd.Objective(dcd.layout("e"), target=(0.1, 0.1), condition="codesign")
    X = np.stack([obj.x0(s) for s in range(3)])
    X[:, obj.n_morph:] *= 3
    assert obj.metrics(X)["contact_steps"].sum() > 50
    x = torch.tensor(X, requires_grad=True)
    tr = rollout(x, obj)
    task = ((tr.ee[..., 1:, :] - tr.targets[..., None, :]) ** 2).sum(-1).mean(-1)
    loss = (task + obj.lambda_coll * tr.dt * tr.penalty.sum(-1)).mean(-1)
    np.testing.assert_allclose(loss.detach().numpy(), obj.evaluate(X), rtol=1e-5)
    loss.sum().backward()
    _, grad = obj.value_and_grad(X)
    assert np.abs(x.grad.numpy() - grad).max() <= 1e-5 * np.abs(grad).max()
