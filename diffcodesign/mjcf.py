"""MJCF export with the same dynamics as the Warp arm (the reference runs are in
mujoco_runs.py, the closed-loop replay in mujoco_replay.py).

The smooth friction law is applied through ``qfrc_applied`` (computed from the step-start
velocity, friction_torque), so both simulators use one law; MuJoCo's own ``frictionloss`` is
not used.
"""

from __future__ import annotations

import numpy as np

from .checks import check_dt, integrator_id
from .contact import ContactModel, checked_contact_model
from .kernels.dynamics import coulomb_friction_numpy
from .morphology import Morphology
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
