"""Cross-checks of the Warp arm against MuJoCo C and MuJoCo-Warp (the `codesign validate` table)."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np

from .kernels.dynamics import mass_matrix_host as _mass_matrix_law
from .mujoco_runs import mjwarp_rollout, mujoco_rollout
from .morphology import Morphology, arm_points
from .rollout import simulate
from .scene import Circle, Scene

EE_TOLERANCE = 1e-5  # m, float32 rounding over a 2 s horizon
Q_TOLERANCE = 1e-4  # rad


def random_morphologies(n: int, seed: int, friction: bool = True) -> list[Morphology]:
    """n morphologies with link lengths and damping drawn uniformly inside the default bounds."""
    rng = np.random.default_rng(seed)
    base = Morphology()
    out = []
    for _ in range(n):
        lengths = tuple(rng.uniform(lo, hi) for lo, hi in base.length_bounds)
        damping = tuple(rng.uniform(lo, hi) for lo, hi in base.damping_bounds)
        out.append(dataclasses.replace(base, link_lengths=lengths, damping=damping,
                                       friction=base.friction if friction else (0.0, 0.0)))
    return out


def smooth_torques(morphs, horizon: int, dt: float, seed: int) -> np.ndarray:
    """(N, T, 2) sums of random sinusoids, each joint kept inside 90% of its torque limit."""
    rng = np.random.default_rng(seed)
    t = np.arange(horizon) * dt
    out = np.zeros((len(morphs), horizon, 2))
    for i, m in enumerate(morphs):
        for j in range(2):
            freqs = rng.uniform(0.2, 3.0, 3)
            phases = rng.uniform(0, 2 * np.pi, 3)
            amps = rng.dirichlet(np.ones(3))
            wave = (amps[:, None] * np.sin(2 * np.pi * freqs[:, None] * t + phases[:, None])).sum(0)
            out[i, :, j] = 0.9 * m.torque_limits[j] * wave
    return out


RK4_REAL_AXIS_LIMIT = 2.785  # |dt * lambda| beyond which classical RK4 diverges on a real decay


def mass_matrix(m: Morphology, q2: float) -> np.ndarray:
    """The 2x2 joint-space inertia at elbow angle q2 (float64, the kernels' mass law)."""
    (m1, r1, i1), (m2, r2, i2) = m.link_inertials()
    m11, m12, m22 = _mass_matrix_law(m.link_lengths[0], m1, r1, i1, m2, r2, i2, np.cos(q2))
    return np.array([[m11, m12], [m12, m22]])


def damping_stiffness(m: Morphology, dt: float) -> float:
    """max over q2 of dt * (largest eigenvalue of M^-1 D): explicit integrators need it small."""
    d = np.diag(m.damping)
    return max(float(dt * np.max(np.linalg.eigvals(np.linalg.solve(mass_matrix(m, q2), d)).real))
               for q2 in np.linspace(0, np.pi, 7))


@dataclasses.dataclass
class ValidationRow:
    reference: str
    morphology: int
    link_lengths: tuple[float, float]
    dt: float
    integrator: str
    friction: bool
    max_ee_error: float
    max_q_error: float
    unstable: bool = False  # explicit RK4 beyond its stability limit, and both simulators diverged

    @property
    def ok(self) -> bool:
        return self.unstable or (self.max_ee_error <= EE_TOLERANCE and self.max_q_error <= Q_TOLERANCE)


def validate(n_morphologies: int = 5, dts=(0.01, 0.002), integrators=("euler", "rk4"), duration: float = 2.0,
             seed: int = 0, references=("mujoco", "mujoco_warp"), friction_modes=(True, False)) -> list[ValidationRow]:
    """Run the Warp arm and the references on the same morphologies and torques; one row per case."""
    rows = []
    for friction in friction_modes:
        morphs = random_morphologies(n_morphologies, seed, friction=friction)
        for dt in dts:
            horizon = int(round(duration / dt))
            torques = smooth_torques(morphs, horizon, dt, seed + 1)
            for integrator in integrators:
                ours = simulate(morphs, torques, dt=dt, integrator=integrator)
                refs = {}
                if "mujoco" in references:
                    refs["mujoco"] = mujoco_rollout(morphs, torques, dt=dt, integrator=integrator)
                if "mujoco_warp" in references:
                    refs["mujoco_warp"] = mjwarp_rollout(morphs, torques, dt=dt, integrator=integrator)
                for name, ref in refs.items():
                    for i, m in enumerate(morphs):
                        # divergence is accepted only where explicit RK4 is predicted unstable, and
                        # (for MuJoCo C, which reports it) only when the reference diverged too
                        unstable = (integrator == "rk4" and damping_stiffness(m, dt) > RK4_REAL_AXIS_LIMIT
                                    and not np.all(np.isfinite(ours.q[i]))
                                    and bool(ref.get("diverged", np.ones(len(morphs), bool))[i]))
                        rows.append(ValidationRow(
                            reference=name, morphology=i, link_lengths=m.link_lengths, dt=dt, integrator=integrator,
                            friction=friction,
                            max_ee_error=float(np.abs(ours.ee[i] - ref["ee"][i]).max()),
                            max_q_error=float(np.abs(ours.q[i] - ref["q"][i]).max()),
                            unstable=unstable,
                        ))
    return rows


def format_table(rows: list[ValidationRow]) -> str:
    head = f"{'reference':<12}{'morph':>6}{'l1':>7}{'l2':>7}{'dt':>7}{'integ':>7}{'fric':>6}{'max|dee| m':>13}{'max|dq| rad':>13}  ok"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r.reference:<12}{r.morphology:>6}{r.link_lengths[0]:>7.3f}{r.link_lengths[1]:>7.3f}{r.dt:>7.3f}"
                     f"{r.integrator:>7}{'on' if r.friction else 'off':>6}{r.max_ee_error:>13.2e}{r.max_q_error:>13.2e}  "
                     f"{'yes' if r.ok else 'NO'}{'  (explicit RK4 unstable here: both diverge)' if r.unstable else ''}")
    lines.append(f"tolerances: end effector {EE_TOLERANCE:g} m, joint angles {Q_TOLERANCE:g} rad. A row marked unstable: "
                 f"explicit RK4 beyond its stability limit (dt * max eig(M^-1 D) > {RK4_REAL_AXIS_LIMIT}, light links with "
                 "strong damping) where both simulators diverged; the default Euler integrator treats damping implicitly")
    return "\n".join(lines)


# ---- in contact ------------------------------------------------------------------------------
CONTACT_EE_TOLERANCE = 1e-4  # m: the Warp arm (float32) against MuJoCo C in contact, per trajectory
CONTACT_EE_LIMIT = 1e-3  # m: no contact-rich trajectory may deviate more
CONTACT_SHARE = 0.95  # of the contact-rich trajectories within CONTACT_EE_TOLERANCE


@dataclasses.dataclass
class ContactRow:
    reference: str
    scene: str
    trajectory: int
    link_lengths: tuple[float, float]
    torques: str  # "steps" (random levels held 0.2 s) or "controller" (a random linear-tanh controller of time)
    # the simulator compared with the reference: the Warp arm in "float32" (the optimisation's
    # kernels) or "float64", or "mujoco_warp" itself against MuJoCo C (a baseline for float32)
    precision: str
    contact_steps: int  # steps of the reference with a contact
    our_contact_steps: int
    max_ee_error: float
    integrator: str = "euler"
    dt: float = 0.01
    # explicit RK4 beyond its stability limit (damping_stiffness) where the reference diverged:
    # not a contact case, left out of the summary
    unstable: bool = False

    @property
    def contact_rich(self) -> bool:
        return self.contact_steps > 0 and not self.unstable


def free_start_poses(scene, morphs, rng, clearance: float = 0.005) -> np.ndarray:
    """(N, 2) start poses drawn uniformly, each with both links `clearance` clear of every obstacle."""
    poses = []
    s = np.linspace(0.0, 1.0, 21)[:, None]
    for m in morphs:
        while True:
            q = rng.uniform(-np.pi, np.pi, 2)
            elbow, tip = arm_points(*m.link_lengths, q)
            points = np.concatenate([s * elbow, elbow + s * (tip - elbow)])
            if np.min(scene.signed_distance(points)) > m.link_radius + clearance:
                poses.append(q)
                break
    return np.array(poses)


def contact_torques(morphs, horizon: int, dt: float, seed: int, kind: str) -> np.ndarray:
    """(N, T, 2) torques that drive the arm into obstacles: random levels within the limits held
    for 0.2 s ("steps"), or the saturating output of a random linear-tanh controller of the time
    ("controller"), both strong enough to cross the workspace in a fraction of the horizon."""
    rng = np.random.default_rng(seed)
    limits = np.array([m.torque_limits for m in morphs])[:, None, :]
    hold = max(1, int(round(0.2 / dt)))
    if kind == "steps":  # strong levels, either sign
        levels = rng.choice([-1.0, 1.0], (len(morphs), -(-horizon // hold), 2)) * rng.uniform(
            0.5, 1.0, (len(morphs), -(-horizon // hold), 2))
        return limits * np.repeat(levels, hold, axis=1)[:, :horizon]
    t = np.arange(horizon) * dt
    gains = rng.normal(0, 3, (len(morphs), 2, 4))
    basis = np.stack([np.sin(2 * np.pi * f * t) for f in (0.3, 0.7, 1.1, 1.9)], -1)  # (T, 4)
    return limits * np.tanh(np.einsum("njk,tk->ntj", gains, basis))


# a scene of posts around the base at 0.09-0.16 m, where every link length meets some of them
CLUTTER = Scene(tuple(Circle((rad * np.cos(a), rad * np.sin(a)), size) for rad, a, size in
                      ((0.12, 0.3, 0.025), (0.16, 1.4, 0.03), (0.10, 2.4, 0.02), (0.14, 3.5, 0.03),
                       (0.11, 4.6, 0.025), (0.15, 5.5, 0.02))),
                name="posts", description="six posts around the base (contact validation)")


def validate_contacts(scenes=("a", "b", "c", "d", "e", CLUTTER), n_morphologies: int = 8, dt: float = 0.01, duration: float = 2.0,
                      seed: int = 0, references=("mujoco", "mujoco_warp"), contact_model=None,
                      integrator: str = "euler") -> list[ContactRow]:
    """Warp (float32, contact="mujoco") against MuJoCo C and MuJoCo-Warp on the same contact
    model: per scene (a layout's name or a Scene), random link lengths and collision-free start
    poses, two kinds of driving torques; one row per trajectory and reference."""
    from .contact import ContactModel, check_contact_scene
    from .scene import layout

    contact_model = contact_model or ContactModel()
    rows = []
    horizon = int(round(duration / dt))
    for si, scene in enumerate(scenes):
        scene = layout(scene) if isinstance(scene, str) else scene
        check_contact_scene(scene)
        for ki, kind in enumerate(("steps", "controller")):
            case = seed + 17 * si + ki
            morphs = random_morphologies(n_morphologies, case)
            q0 = free_start_poses(scene, morphs, np.random.default_rng(case + 1000))
            tau = contact_torques(morphs, horizon, dt, case + 2000, kind)
            ours = {p: simulate(morphs, tau, q0=q0, dt=dt, integrator=integrator, scene=scene, contact="mujoco",
                                contact_model=contact_model, precision=p) for p in ("float32", "float64")}
            refs = {name: (mujoco_rollout if name == "mujoco" else mjwarp_rollout)(
                morphs, tau, q0=q0, dt=dt, integrator=integrator, scene=scene, contact_model=contact_model)
                for name in references}
            if "mujoco_warp" in refs:
                ours["mujoco_warp"] = SimpleNamespace(ee=refs["mujoco_warp"]["ee"], contacts=refs["mujoco_warp"]["contacts"])
            for ref_name, ref in refs.items():
                # MuJoCo-Warp computes in float32: against it only the float32 arm is compared
                compared = ("float32", "float64", "mujoco_warp") if ref_name == "mujoco" else ("float32",)
                for precision in (p for p in compared if p in ours):
                    traj = ours[precision]
                    for i, m in enumerate(morphs):
                        unstable = (integrator == "rk4" and damping_stiffness(m, dt) > RK4_REAL_AXIS_LIMIT
                                    and not np.all(np.isfinite(ref["ee"][i])))
                        rows.append(ContactRow(
                            reference=ref_name, scene=scene.name, trajectory=i, link_lengths=m.link_lengths,
                            torques=kind, precision=precision, contact_steps=int((ref["contacts"][i] > 0).sum()),
                            our_contact_steps=int((traj.contacts[i] > 0).sum()),
                            max_ee_error=float(np.abs(traj.ee[i] - ref["ee"][i]).max()), integrator=integrator,
                            dt=dt, unstable=bool(unstable)))
    return rows


def contact_summary(rows: list[ContactRow], reference: str = "mujoco", precision: str = "float32",
                    integrator: str = "euler") -> dict:
    """The contact targets against one reference: share of contact-rich trajectories within
    CONTACT_EE_TOLERANCE, the worst, and whether both targets hold."""
    rich = [r for r in rows if r.reference == reference and r.precision == precision and r.integrator == integrator
            and r.contact_rich]
    within = sum(r.max_ee_error <= CONTACT_EE_TOLERANCE for r in rich)
    worst = max((r.max_ee_error for r in rich), default=0.0)
    share = within / len(rich) if rich else 1.0
    return {"reference": reference, "precision": precision, "integrator": integrator, "contact_rich": len(rich), "within_tolerance": within, "share": share,
            "worst": worst, "ok": bool(rich) and share >= CONTACT_SHARE and worst <= CONTACT_EE_LIMIT}


def format_contact_table(rows: list[ContactRow]) -> str:
    head = (f"{'reference':<12}{'compared':>12}{'integ':>6}{'dt':>6}{'scene':>7}{'traj':>5}{'l1':>7}{'l2':>7}"
            f"{'torques':>11}{'contact steps':>15}{'(ours)':>8}{'max|dee| m':>13}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r.reference:<12}{r.precision:>12}{r.integrator:>6}{r.dt:>6g}{r.scene:>7}{r.trajectory:>5}"
                     f"{r.link_lengths[0]:>7.3f}{r.link_lengths[1]:>7.3f}{r.torques:>11}{r.contact_steps:>15}"
                     f"{r.our_contact_steps:>8}{r.max_ee_error:>13.2e}"
                     f"{'  (explicit RK4 unstable here: the reference diverged)' if r.unstable else ''}")
    for reference, precision, integrator in dict.fromkeys((r.reference, r.precision, r.integrator) for r in rows):
        s = contact_summary(rows, reference, precision, integrator)
        target = (f" (targets: >= {100 * CONTACT_SHARE:.0f} % within, all within {CONTACT_EE_LIMIT:g} m: "
                  f"{'met' if s['ok'] else 'NOT met'})" if (reference, precision) == ("mujoco", "float32") else "")
        who = "MuJoCo-Warp" if precision == "mujoco_warp" else f"Warp {precision}"
        lines.append(f"{who} vs {reference}, {integrator}: {s['within_tolerance']}/{s['contact_rich']} contact-rich "
                     f"trajectories within {CONTACT_EE_TOLERANCE:g} m ({100 * s['share']:.0f} %), worst "
                     f"{s['worst']:.2e} m{target}")
    return "\n".join(lines)
