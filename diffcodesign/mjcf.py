"""MJCF export with the same dynamics as the Warp arm, and reference runs in MuJoCo C and
MuJoCo-Warp (forward references: MuJoCo-Warp is not differentiable).

The smooth friction law is applied through ``qfrc_applied`` (computed from the step-start
velocity), so both simulators use one law; MuJoCo's own ``frictionloss`` is not used.
"""

from __future__ import annotations

import numpy as np

from .checks import check_dt, integrator_id
from .checks import finite_pair as check_pose
from .checks import world_pairs
from .contact import ContactModel, checked_contact_model
from .kernels.dynamics import coulomb_friction_numpy
from .morphology import DEFAULT_Q0, Morphology
from .rows import OBSTACLE_CIRCLE, OBSTACLE_HALF_HEIGHT

_MJ_INTEGRATOR = {"euler": "Euler", "rk4": "RK4"}


def _f(x: float) -> str:
    return repr(float(x))


def _obstacle_geoms(scene, contact_model: ContactModel | None) -> list[str]:
    """The obstacles as geoms. Under a contact model a circle is a vertical capsule (the same
    section in the arm's plane), which MuJoCo collides with a link capsule analytically; a
    cylinder would go through its general convex collider."""
    geoms = []
    if scene is None:
        return geoms
    contact = "" if contact_model is None else " " + contact_model.mjcf_attributes()
    circle = "cylinder" if contact_model is None else "capsule"
    for k, (kind, cx, cy, a, b, angle) in enumerate(np.asarray(scene.obstacle_array(), dtype=float)[:, :6]):
        common = (f'name="obstacle{k}" pos="{_f(cx)} {_f(cy)} 0" contype="2" conaffinity="1"{contact} '
                  'rgba="0.5 0.5 0.5 1"')
        if int(kind) == OBSTACLE_CIRCLE:
            geoms.append(f'    <geom type="{circle}" size="{_f(a)} {OBSTACLE_HALF_HEIGHT}" {common}/>')
        else:
            geoms.append(
                f'    <geom type="box" size="{_f(a)} {_f(b)} {OBSTACLE_HALF_HEIGHT}" euler="0 0 {_f(angle)}" {common}/>'
            )
    return geoms


def to_mjcf(morph: Morphology, scene=None, dt: float = 0.01, integrator: str = "euler", contacts: bool = True,
            contact_model: ContactModel | None = None) -> str:
    """An MJCF string of the arm (and the scene's obstacles) with the Warp arm's dynamics.

    Hinges about z, explicit ``<inertial>`` per link from the mass model (mass-less geoms),
    joint damping, motors with ctrlrange = torque limits, capsule geoms, site ``ee``.
    contact_model: the contact parameters of the Warp arm's contact="mujoco" (condim 1, solref,
    solimp, zero margin and gap, circles as vertical capsules), written on every geom; None keeps
    MuJoCo's own defaults. contacts=False disables contacts altogether.
    """
    if contact_model is not None:
        checked_contact_model(contact_model)
    if not isinstance(morph, Morphology):
        raise ValueError(f"morph must be a Morphology, got {type(morph).__name__}")
    dt = check_dt(dt)
    integrator_id(integrator)
    (m1, c1, i1), (m2, c2, i2) = morph.link_inertials()
    l1, l2 = morph.link_lengths
    r = morph.link_radius
    t1, t2 = morph.torque_limits
    d1, d2 = morph.damping
    flag = "" if contacts else '\n    <flag contact="disable"/>'
    obstacles = "\n".join(_obstacle_geoms(scene, contact_model))
    link_contact = "" if contact_model is None else " " + contact_model.mjcf_attributes()
    return f"""<mujoco model="diffcodesign_rr_arm">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{_f(dt)}" integrator="{_MJ_INTEGRATOR[integrator]}" gravity="0 0 0">{flag}
  </option>
  <worldbody>
    <body name="link1" pos="0 0 0">
      <joint name="shoulder" type="hinge" axis="0 0 1" damping="{_f(d1)}"/>
      <inertial pos="{_f(c1)} 0 0" mass="{_f(m1)}" diaginertia="{_f(i1)} {_f(i1)} {_f(i1)}"/>
      <geom name="link1" type="capsule" fromto="0 0 0 {_f(l1)} 0 0" size="{_f(r)}" mass="0" contype="1" conaffinity="2"{link_contact}/>
      <body name="link2" pos="{_f(l1)} 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1" damping="{_f(d2)}"/>
        <inertial pos="{_f(c2)} 0 0" mass="{_f(m2)}" diaginertia="{_f(i2)} {_f(i2)} {_f(i2)}"/>
        <geom name="link2" type="capsule" fromto="0 0 0 {_f(l2)} 0 0" size="{_f(r)}" mass="0" contype="1" conaffinity="2"{link_contact}/>
        <site name="ee" pos="{_f(l2)} 0 0" size="0.005"/>
      </body>
    </body>
{obstacles}
  </worldbody>
  <actuator>
    <motor name="shoulder_motor" joint="shoulder" gear="1" ctrlrange="{_f(-t1)} {_f(t1)}"/>
    <motor name="elbow_motor" joint="elbow" gear="1" ctrlrange="{_f(-t2)} {_f(t2)}"/>
  </actuator>
</mujoco>
"""


def friction_torque(morph: Morphology, qd: np.ndarray) -> np.ndarray:
    """The kernels' friction law for qfrc_applied (qd (2,) or (N, 2) for one morphology)."""
    return coulomb_friction_numpy(morph.friction, qd, morph.friction_velocity)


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
                    success_threshold: float = 0.02, contact_model: ContactModel | None = None) -> dict:
    """Closed-loop replays of N designs in MuJoCo C (real contacts when `contacts`: the
    contact_model's, the Warp arm's contact="mujoco", or MuJoCo's defaults without one), in lockstep:
    morphs (N Morphology), params (N, n_params) policy weights, targets (N, 2). The MLP runs for
    all worlds at once in NumPy at every step; mj_step has no batch, so the worlds step one after
    another. Returns (N,) arrays final_error, trajectory_error, success, contact_steps (steps
    with an arm-obstacle contact), max_penetration (m) and ee (N, T+1, 2); each world's numbers
    are those of replaying it alone (the batched products give the same bits)."""
    import mujoco

    from .policy import mlp_forward_batch, policy_features_batch

    params = np.asarray(params, float)
    targets = np.asarray(targets, float)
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
        ctrl = mlp_forward_batch(policy, params, policy_features_batch(qpos, qvel, ee[:, t], targets, lengths), limits)
        applied = coulomb_friction_numpy(friction, qvel, friction_velocity)
        for w, (model, data) in enumerate(zip(models, datas)):
            data.ctrl[:] = ctrl[w]
            data.qfrc_applied[:] = applied[w]
            mujoco.mj_step(model, data)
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
