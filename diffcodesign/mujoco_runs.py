"""Open-loop reference runs of the arm in MuJoCo C and MuJoCo-Warp (forward references:
MuJoCo-Warp is not differentiable), from the MJCF export (mjcf.py)."""

from __future__ import annotations

import numpy as np

from .checks import world_pairs
from .contact import ContactModel
from .kernels.dynamics import coulomb_friction_numpy
from .mjcf import friction_torque, to_mjcf
from .morphology import DEFAULT_Q0, Morphology


def mujoco_rollout(morphs, torques, q0=DEFAULT_Q0, qd0=(0.0, 0.0), dt: float = 0.01, integrator: str = "euler",
                   scene=None, contact_model: ContactModel | None = None):
    """MuJoCo C open-loop reference, the convention of simulate: one Morphology (shared) or a list
    of N, torques (N, T, 2) N m, q0 and qd0 one pair or (N, 2). Returns q, qd, ee (N, T+1, 2) float64, contacts
    (N, T) (MuJoCo's ncon after each step: the step's start for Euler, RK4's last stage), and diverged (N,) bool (MuJoCo resets a diverging
    state, with a warning, instead of returning NaN). Without a contact_model the arm moves free
    (contacts disabled); with one it collides with the scene's obstacles under those parameters.
    The reference steps one world after another (mj_step has no batch)."""
    import mujoco

    tau = np.asarray(torques, dtype=np.float64)
    if tau.ndim != 3 or tau.shape[2] != 2 or tau.shape[1] < 1:
        raise ValueError(f"torques has shape {tau.shape}; expected (N, T, 2) with T >= 1 "
                         "(one sequence: torques[None])")
    n, horizon = tau.shape[:2]
    morphs = [morphs] * n if isinstance(morphs, Morphology) else list(morphs)
    if len(morphs) != n:
        raise ValueError(f"{len(morphs)} morphologies for {n} torque sequences; give 1 or {n}")
    out = {k: np.full((n, horizon + 1, 2), np.inf) for k in ("q", "qd", "ee")}
    out["diverged"] = np.zeros(n, bool)
    out["contacts"] = np.zeros((n, horizon), np.int64)
    starts, start_velocities = world_pairs("q0", q0, n), world_pairs("qd0", qd0, n)
    for i, morph in enumerate(morphs):
        model = mujoco.MjModel.from_xml_string(to_mjcf(morph, scene if contact_model else None, dt=dt,
                                                       integrator=integrator, contacts=contact_model is not None,
                                                       contact_model=contact_model))
        data = mujoco.MjData(model)
        data.qpos[:], data.qvel[:] = starts[i], start_velocities[i]
        site = model.site("ee").id
        mujoco.mj_kinematics(model, data)
        out["q"][i, 0], out["qd"][i, 0], out["ee"][i, 0] = data.qpos, data.qvel, data.site_xpos[site, :2]
        for t in range(horizon):
            data.ctrl[:] = tau[i, t]
            data.qfrc_applied[:] = friction_torque(morph, data.qvel)
            mujoco.mj_step(model, data)
            out["contacts"][i, t] = data.ncon
            mujoco.mj_kinematics(model, data)  # site_xpos after mj_step is the pre-step pose
            out["q"][i, t + 1], out["qd"][i, t + 1], out["ee"][i, t + 1] = data.qpos, data.qvel, data.site_xpos[site, :2]
        out["diverged"][i] = any(data.warning[w].number > 0 for w in (mujoco.mjtWarning.mjWARN_BADQACC,
                                                                      mujoco.mjtWarning.mjWARN_BADQVEL,
                                                                      mujoco.mjtWarning.mjWARN_BADQPOS))
    return out


# per-world fields: the bodies and sites for the dynamics, the geoms (and their bounds, which
# the broadphase reads) for the contacts
_BATCHED_FIELDS = ("body_pos", "body_ipos", "body_mass", "body_inertia", "site_pos", "dof_damping", "geom_size",
                   "geom_pos", "geom_rbound", "geom_aabb")


def mjwarp_rollout(morphs, torques, q0=DEFAULT_Q0, qd0=(0.0, 0.0), dt: float = 0.01, integrator: str = "euler", device="cpu",
                   scene=None, contact_model: ContactModel | None = None):
    """MuJoCo-Warp open-loop reference over N morphologies in ONE batched model.

    Per-world link lengths, inertials and damping go in through ``put_model(batch_sizes=...)``.
    Returns dict of q, qd, ee, each (N, T+1, 2) float64, and contacts (N, T) (at each step's
    start). contact_model and scene: as mujoco_rollout.
    """
    import mujoco
    import mujoco_warp as mjw
    import warp as wp

    morphs = list(morphs)
    tau = np.asarray(torques, dtype=np.float64)
    n, horizon = tau.shape[0], tau.shape[1]
    if len(morphs) != n:
        raise ValueError(f"{len(morphs)} morphologies for {n} torque sequences")
    models = [mujoco.MjModel.from_xml_string(to_mjcf(m, scene if contact_model else None, dt=dt, integrator=integrator,
                                                     contacts=contact_model is not None, contact_model=contact_model))
              for m in morphs]
    base = models[0]
    with wp.ScopedDevice(device):
        model = mjw.put_model(base, batch_sizes={f: n for f in _BATCHED_FIELDS})
        for f in _BATCHED_FIELDS:
            getattr(model, f).assign(np.stack([getattr(mm, f) for mm in models]).astype(np.float32))
        # room for every link-obstacle pair of every world (frictionless contacts: one row each)
        pairs = 2 * max(1, base.ngeom - 2)
        data = mjw.make_data(base, nworld=n, nconmax=pairs, njmax=pairs)
        data.qpos.assign(world_pairs("q0", q0, n).astype(np.float32))
        data.qvel.assign(world_pairs("qd0", qd0, n).astype(np.float32))
        friction = np.array([m.friction for m in morphs])
        vscale = np.array([[m.friction_velocity] for m in morphs])
        site = base.site("ee").id
        out = {k: np.full((n, horizon + 1, 2), np.inf) for k in ("q", "qd", "ee")}
        out["contacts"] = np.zeros((n, horizon), np.int64)

        def record(t):
            mjw.kinematics(model, data)
            out["q"][:, t], out["qd"][:, t] = data.qpos.numpy(), data.qvel.numpy()
            out["ee"][:, t] = data.site_xpos.numpy()[:, site, :2]

        record(0)
        for t in range(horizon):
            data.ctrl.assign(tau[:, t].astype(np.float32))
            data.qfrc_applied.assign(coulomb_friction_numpy(friction, data.qvel.numpy(), vscale).astype(np.float32))
            mjw.step(model, data)
            worlds = data.contact.worldid.numpy()[: int(data.nacon.numpy()[0])]
            out["contacts"][:, t] = np.bincount(worlds, minlength=n)[:n]
            record(t + 1)
    return out
