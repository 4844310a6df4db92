"""Designs replayed in closed loop in MuJoCo C with contacts: the judge of every result."""

from __future__ import annotations

import numpy as np

from .checks import finite_pair as check_pose
from .contact import ContactModel
from .kernels.dynamics import coulomb_friction_numpy
from .mjcf import to_mjcf
from .morphology import DEFAULT_Q0, Morphology


def replay_policy(morph: Morphology, scene, policy, params, target, dt: float, horizon_steps: int,
                  q0=DEFAULT_Q0, qd0=(0.0, 0.0), integrator: str = "euler", contacts: bool = True,
                  success_threshold: float = 0.02) -> dict:
    """Closed-loop replay of one design in MuJoCo C (replay_policies for one world): final_error,
    trajectory_error, success, contact_steps, max_penetration (m) and ee (T+1, 2)."""
    out = replay_policies([morph], scene, policy, np.asarray(params, float)[None], np.asarray(target, float)[None],
                          dt, horizon_steps, q0=q0, qd0=qd0, integrator=integrator, contacts=contacts,
                          success_threshold=success_threshold)
    one = {key: value[0].item() if value.ndim == 1 else value[0] for key, value in out.items()}
    one["success"] = bool(one["success"])
    one["contact_steps"] = int(one["contact_steps"])
    return one


def replay_policies(morphs, scene, policy, params, targets, dt: float, horizon_steps: int, q0=DEFAULT_Q0,
                    qd0=(0.0, 0.0), integrator: str = "euler", contacts: bool = True,
                    success_threshold: float = 0.02, contact_model: ContactModel | None = None,
                    state_dtype=None) -> dict:
    """Closed-loop replays of N designs in MuJoCo C (real contacts when `contacts`: the
    contact_model's, the Warp arm's contact="mujoco", or MuJoCo's defaults without one), in lockstep:
    morphs (N Morphology), params (N, n_params) policy weights, targets (N, 2). The MLP runs for
    all worlds at once in NumPy at every step; mj_step has no batch, so the worlds step one after
    another. Returns (N,) arrays final_error, trajectory_error, success, contact_steps (steps
    with an arm-obstacle contact), max_penetration (m) and ee (N, T+1, 2); each world's numbers
    are those of replaying it alone (the batched products give the same bits). state_dtype (e.g.
    np.float32, the Warp arm's) rounds the state to it after every step and evaluates the
    controller in it: how far the Warp arm's precision alone moves a result."""
    import mujoco

    from .policy import mlp_forward_batch, policy_features_batch

    params = np.asarray(params, float)
    targets = np.asarray(targets, float)
    dtype = np.float64 if state_dtype is None else state_dtype
    n = len(morphs)
    if params.shape[0] != n or targets.shape != (n, 2):
        raise ValueError(f"params {params.shape} and targets {targets.shape} must have one row per morphology ({n})")
    models = [mujoco.MjModel.from_xml_string(to_mjcf(m, scene, dt=dt, integrator=integrator, contacts=contacts,
                                                     contact_model=contact_model)) for m in morphs]
    datas = [mujoco.MjData(model) for model in models]
    site = models[0].site("ee").id
    q0, qd0 = check_pose("q0", q0), check_pose("qd0", qd0)
    lengths = np.array([m.link_lengths for m in morphs], float)
    limits = np.array([m.torque_limits for m in morphs], float)
    friction = np.array([m.friction for m in morphs], float)
    friction_velocity = np.array([[m.friction_velocity] for m in morphs], float)
    ee = np.zeros((n, horizon_steps + 1, 2))
    qpos, qvel = np.zeros((n, 2)), np.zeros((n, 2))
    for w, (model, data) in enumerate(zip(models, datas)):
        data.qpos[:], data.qvel[:] = q0, qd0
        mujoco.mj_forward(model, data)
        ee[w, 0] = data.site_xpos[site, :2]
        qpos[w], qvel[w] = data.qpos, data.qvel
    contact_steps = np.zeros(n, np.int64)
    penetration = np.zeros(n)
    task = np.zeros(n)
    for t in range(horizon_steps):
        ctrl = mlp_forward_batch(policy, params, policy_features_batch(qpos, qvel, ee[:, t], targets, lengths, dtype),
                                 limits, dtype).astype(np.float64)
        applied = coulomb_friction_numpy(friction, qvel, friction_velocity)
        for w, (model, data) in enumerate(zip(models, datas)):
            data.ctrl[:] = ctrl[w]
            data.qfrc_applied[:] = applied[w]
            mujoco.mj_step(model, data)
            if state_dtype is not None:
                data.qpos[:], data.qvel[:] = data.qpos.astype(state_dtype), data.qvel.astype(state_dtype)
            mujoco.mj_forward(model, data)  # positions and contacts of the new state
            ee[w, t + 1] = data.site_xpos[site, :2]
            qpos[w], qvel[w] = data.qpos, data.qvel
            if data.ncon:
                contact_steps[w] += 1
                penetration[w] = max(penetration[w], float(-min(c.dist for c in data.contact[: data.ncon])))
        task += np.sum((ee[:, t + 1] - targets) ** 2, axis=1) / horizon_steps
    gap = ee[:, -1] - targets
    final = np.sqrt(np.matmul(gap[:, None, :], gap[:, :, None])[:, 0, 0])  # the bits of np.linalg.norm of one
    return {"final_error": final, "trajectory_error": task, "success": final < success_threshold,
            "contact_steps": contact_steps, "max_penetration": np.maximum(0.0, penetration), "ee": ee}
