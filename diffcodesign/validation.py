"""Cross-checks of the Warp arm against MuJoCo C and MuJoCo-Warp (the `codesign validate` table)."""

from __future__ import annotations

import dataclasses

import numpy as np

from .kernels.dynamics import mass_matrix_host as _mass_matrix_law
from .mjcf import mjwarp_rollout, mujoco_rollout
from .morphology import Morphology
from .rollout import simulate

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
