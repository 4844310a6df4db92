"""The MuJoCo replay of many designs in lockstep (mujoco_replay.replay_policies) gives, bit for bit, what
replaying each design alone gives, and what the per-world loop with scalar NumPy products
(the replay before it was batched, written out below) gives."""

import math

import mujoco
import numpy as np
import pytest

import diffcodesign as dcd
from diffcodesign.mjcf import friction_torque, to_mjcf
from diffcodesign.mujoco_replay import replay_policies, replay_policy
from diffcodesign.policy import LENGTH_SCALE, POSITION_SCALE, VELOCITY_SCALE

HORIZON = 120


def _scalar_replay(morph, scene, spec, params, target, dt, steps):
    """One world, every product a scalar `@` (gemv / dot), as the replay was written before."""
    model = mujoco.MjModel.from_xml_string(to_mjcf(morph, scene, dt=dt))
    data = mujoco.MjData(model)
    data.qpos[:] = dcd.DEFAULT_Q0
    site = model.site("ee").id
    mujoco.mj_forward(model, data)
    ee = [data.site_xpos[site, :2].copy()]
    task, contacts = 0.0, 0
    for _ in range(steps):
        e = (np.asarray(target) - ee[-1]) * POSITION_SCALE
        x = np.array([data.qpos[0], data.qpos[1], VELOCITY_SCALE * data.qvel[0], VELOCITY_SCALE * data.qvel[1],
                      e[0], e[1], math.sqrt(e @ e + 1e-8), LENGTH_SCALE * morph.link_lengths[0],
                      LENGTH_SCALE * morph.link_lengths[1]])[: spec.n_inputs]
        i = 0
        for fan_out, fan_in in spec.layer_shapes():
            w = params[i:i + fan_out * fan_in].reshape(fan_out, fan_in)
            i += fan_out * fan_in
            x = np.tanh(w @ x + params[i:i + fan_out])
            i += fan_out
        data.ctrl[:] = np.asarray(morph.torque_limits) * x
        data.qfrc_applied[:] = friction_torque(morph, data.qvel)
        mujoco.mj_step(model, data)
        mujoco.mj_forward(model, data)
        ee.append(data.site_xpos[site, :2].copy())
        task += float(np.sum((ee[-1] - target) ** 2)) / steps
        contacts += int(data.ncon > 0)
    return np.array(ee), task, float(np.linalg.norm(ee[-1] - target)), contacts


@pytest.mark.parametrize("condition", ["codesign", "control"])
def test_lockstep_replay_is_each_world_replayed_alone(condition):
    scene = dcd.layout("e")
    targets = dcd.target_grid(scene, spacing=0.1)[:6]
    batch = dcd.ProblemBatch(scene, targets, condition, horizon=HORIZON * 0.01)
    rng = np.random.default_rng(5)
    X = rng.normal(0.0, 0.7, (len(targets), batch.dim))
    if batch.n_morph:
        X[:, :2] = rng.uniform(0.1, 0.25, (len(targets), 2))
    morphs = [batch.morphology.from_vector(x[:batch.n_morph]) if batch.n_morph else batch.morphology for x in X]
    params = X[:, batch.n_morph:]
    out = replay_policies(morphs, scene, batch.policy, params, targets, 0.01, HORIZON)
    assert out["contact_steps"].sum() > 0  # layout e: the contact branch is exercised
    for w in range(len(targets)):
        alone = replay_policy(morphs[w], scene, batch.policy, params[w], targets[w], 0.01, HORIZON)
        for key in ("final_error", "trajectory_error", "success", "contact_steps", "max_penetration"):
            assert out[key][w] == alone[key], key
        np.testing.assert_array_equal(out["ee"][w], alone["ee"])
        ee, task, final, contacts = _scalar_replay(morphs[w], scene, batch.policy, params[w], targets[w], 0.01,
                                                   HORIZON)
        np.testing.assert_array_equal(out["ee"][w], ee)
        assert (out["trajectory_error"][w], out["final_error"][w], out["contact_steps"][w]) == (task, final, contacts)


def test_replay_policies_checks_its_rows():
    scene = dcd.layout("a")
    spec = dcd.PolicySpec.for_condition("control")
    with pytest.raises(ValueError, match=r"one row per morphology \(2\)"):
        replay_policies([dcd.Morphology()] * 2, scene, spec, np.zeros((3, spec.n_params)), np.zeros((2, 2)), 0.01, 5)


def test_the_policy_mirror_gives_a_batch_the_bits_of_its_rows():
    """policy_features_batch / mlp_forward_batch against one policy_features / mlp_forward call
    per row (what the MuJoCo C baseline makes): the batched products must not change a bit."""
    from diffcodesign.policy import mlp_forward, mlp_forward_batch, policy_features, policy_features_batch

    rng = np.random.default_rng(11)
    n = 200
    q, qd, ee, target = (rng.normal(size=(n, 2)) for _ in range(4))
    lengths = rng.uniform(0.05, 0.3, (n, 2))
    batch = policy_features_batch(q, qd, ee, target, lengths)
    rows = np.stack([policy_features(q[w], qd[w], ee[w], target[w], tuple(lengths[w])) for w in range(n)])
    np.testing.assert_array_equal(batch, rows)
    spec = dcd.PolicySpec.for_condition("codesign")
    params = rng.normal(0.0, 0.5, (n, spec.n_params))
    limits = rng.uniform(0.5, 2.0, (n, 2))
    np.testing.assert_array_equal(mlp_forward_batch(spec, params, batch, limits),
                                  np.stack([mlp_forward(spec, params[w], rows[w], limits[w]) for w in range(n)]))
