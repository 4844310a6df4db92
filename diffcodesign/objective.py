"""The one objective all solvers use: L = (1/T) sum_t ||p_t - x*||^2 + lambda_coll C_coll (+ regularisers).

Design vector (flat, one row per candidate): ``[theta_m, theta_c]`` for co-design (theta_m =
link lengths, plus damping if the morphology designs it), ``[theta_c]`` for control-only
(morphology fixed at the baseline). theta_c is the MLP's flat parameter vector
(``PolicySpec`` layout).

``ProblemBatch`` holds P independent problems (targets), each with its own population, and
evaluates all of them in one launch; ``Objective`` is the single-problem form (P = 1). A
problem may hold several targets for one shared design (loss averaged): multi-target training.
"""

from __future__ import annotations

import math
import time

import numpy as np
import warp as wp

from . import kernels
from .closed_loop import ClosedLoopRollout, RolloutConfig
from .morphology import DEFAULT_Q0, Morphology
from .policy import PROTOCOLS, PolicySpec
from .rollout import check_dt, check_pose, integrator_id
from .scene import Scene

CONDITIONS = ("codesign", "control")


def _positive(name, value, low=0.0, high=math.inf, inclusive_low=False):
    v = float(value)
    ok = math.isfinite(v) and (v >= low if inclusive_low else v > low) and v <= high
    if not ok:
        lo = "[" if inclusive_low else "("
        raise ValueError(f"{name}={value!r} must be in {lo}{low}, {high}]")
    return v


def shoulder_inertia(lengths: np.ndarray, morph: Morphology) -> tuple[np.ndarray, np.ndarray]:
    """Inertia about the shoulder with the arm straight, and its gradient w.r.t. (l1, l2).

    J = rho l1^3/3 + m_e l1^2 + rho((l1+l2)^3 - l1^3)/3 + m_t (l1+l2)^2.
    """
    l1, l2 = lengths[..., 0], lengths[..., 1]
    rho, me, mt = morph.linear_density, morph.elbow_mass, morph.tip_mass
    s = l1 + l2
    j = rho * s**3 / 3.0 + me * l1**2 + mt * s**2
    dj1 = rho * s**2 + 2.0 * me * l1 + 2.0 * mt * s
    dj2 = rho * s**2 + 2.0 * mt * s
    return j, np.stack([dj1, dj2], -1)


class ProblemBatch:
    """P problems x n candidates per problem, evaluated in one batched launch.

    targets: (P, 2) one target per problem, or (P, k, 2) k targets sharing each design.
    X may also be a float64 ``wp.array`` on the objective's ``device`` (a GA population that
    lives there): its weights are then read in place, with no copy through the host.
    """

    accepts_device_arrays = True

    def __init__(self, scene: Scene | None, targets, condition: str = "codesign", *, policy: PolicySpec | None = None,
                 protocol: str = "equal-width", morphology: Morphology | None = None, dt: float = 0.01,
                 horizon: float = 2.0, integrator: str = "euler", lambda_coll: float = 100.0,
                 penalty_margin: float = 0.005, penalty_smoothness: float = 0.005, success_threshold: float = 0.02,
                 reg_length: float = 0.0, reg_inertia: float = 0.0, reg_damping: float = 0.0,
                 q0=DEFAULT_Q0, qd0=(0.0, 0.0), checkpoint_every: int | None = None, device=None):
        if condition not in CONDITIONS:
            raise ValueError(f"condition={condition!r} is unknown; allowed: {list(CONDITIONS)}")
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol={protocol!r} is unknown; allowed: {list(PROTOCOLS)}")
        self.scene = scene if scene is not None else Scene()
        if not isinstance(self.scene, Scene):
            raise ValueError(f"scene must be a Scene or None, got {type(scene).__name__}")
        self.condition = condition
        self.morphology = morphology or Morphology()
        self.policy = policy or PolicySpec.for_condition(condition, protocol)
        expected_inputs = PolicySpec.for_condition(condition).n_inputs
        if self.policy.n_inputs != expected_inputs:
            raise ValueError(f"policy.n_inputs={self.policy.n_inputs} but condition={condition!r} needs {expected_inputs}")
        self.dt = check_dt(dt)
        horizon = _positive("horizon", horizon, high=60.0)
        self.horizon_steps = max(1, int(round(horizon / self.dt)))
        self.lambda_coll = _positive("lambda_coll", lambda_coll, inclusive_low=True)
        self.success_threshold = _positive("success_threshold", success_threshold, high=1.0)
        self.reg = {name: _positive(name, v, inclusive_low=True)
                    for name, v in (("reg_length", reg_length), ("reg_inertia", reg_inertia), ("reg_damping", reg_damping))}
        self.targets = self._check_targets(targets)
        self.n_problems, self.targets_per_problem = self.targets.shape[:2]
        self.rollout = ClosedLoopRollout(RolloutConfig(
            policy=self.policy, horizon=self.horizon_steps, dt=self.dt, integrator=integrator_id(integrator),
            q0=check_pose("q0", q0), qd0=check_pose("qd0", qd0), obstacles=self.scene.obstacle_array(),
            lambda_coll=self.lambda_coll, margin=_positive("penalty_margin", penalty_margin, high=0.1, inclusive_low=True),
            smooth=_positive("penalty_smoothness", penalty_smoothness, high=0.1)), device=device,
            checkpoint_every=None if checkpoint_every is None else int(_positive("checkpoint_every", checkpoint_every)))
        self.n_morph = len(self.morphology.design_names) if condition == "codesign" else 0
        self.dim = self.n_morph + self.policy.n_params
        self.lower = np.concatenate([self.morphology.lower if self.n_morph else [], np.full(self.policy.n_params, -np.inf)])
        self.upper = np.concatenate([self.morphology.upper if self.n_morph else [], np.full(self.policy.n_params, np.inf)])
        # typical coordinate scale: 10% of the morphology range, the init std for weights (biases 0.1)
        policy_std = self.policy.init_std()
        self.scale = np.concatenate([0.1 * (self.upper[:self.n_morph] - self.lower[:self.n_morph]),
                                     np.where(policy_std > 0, policy_std, 0.1)])
        self._baseline_inertia = shoulder_inertia(np.array(self.morphology.link_lengths), self.morphology)[0]
        self.counters = {"rollouts": 0, "steps": 0, "gradient_evaluations": 0}
        self._gradient_cost = None

    # ---- validation -------------------------------------------------------------------------
    def _check_targets(self, targets) -> np.ndarray:
        t = np.asarray(targets, dtype=np.float64)
        if t.ndim == 1:
            t = t[None, None]
        elif t.ndim == 2:
            t = t[:, None]
        if t.ndim != 3 or t.shape[-1] != 2 or t.shape[0] < 1 or t.shape[1] < 1:
            raise ValueError(f"targets has shape {np.shape(targets)}; expected (2,), (P, 2) or (P, k, 2)")
        if not np.all(np.isfinite(t)):
            raise ValueError("targets contain NaN or inf")
        r = np.linalg.norm(t, axis=-1)
        m = self.morphology
        if self.condition == "control":
            lo, hi = m.inner_radius, m.reach
        else:
            (a0, a1), (b0, b1) = m.length_bounds
            lo, hi = max(0.0, a0 - b1, b0 - a1), a1 + b1
        bad = (r < lo) | (r > hi)
        if bad.any():
            x = t[np.unravel_index(np.argmax(bad), bad.shape)]
            raise ValueError(f"target {tuple(x)} at distance {np.linalg.norm(x):.3f} m is out of reach of every allowed "
                             f"morphology (condition {self.condition!r}: reachable distances [{lo:.3f}, {hi:.3f}] m)")
        inside = self.scene.signed_distance(t) < 0.0
        if inside.any():
            x = t[np.unravel_index(np.argmax(inside), inside.shape)]
            raise ValueError(f"target {tuple(x)} lies inside an obstacle of layout {self.scene.name!r}")
        return t

    @property
    def device(self):
        """The Warp device the rollouts run on."""
        return self.rollout.device

    def _check_X(self, X):
        """X as a float64 numpy array, or a float64 wp.array on this objective's device."""
        if isinstance(X, wp.array):
            if X.dtype != wp.float64 or X.device != self.device:
                raise ValueError(f"X is a wp.array of {X.dtype.__name__} on {X.device}; expected float64 on {self.device}")
        else:
            X = np.asarray(X, dtype=np.float64)
        if X.ndim != 3 or X.shape[0] != self.n_problems or X.shape[2] != self.dim or X.shape[1] < 1:
            raise ValueError(f"X has shape {tuple(X.shape)}; expected ({self.n_problems}, n, {self.dim})")
        return X

    # ---- design vector -> device inputs ------------------------------------------------------
    def x0(self, seed: int = 0) -> np.ndarray:
        """Documented initialisation: baseline morphology, Glorot-normal weights (output layer x0.1), zero biases."""
        rng = np.random.default_rng(seed)
        morph = self.morphology.to_vector() if self.n_morph else np.zeros(0)
        return np.concatenate([morph, self.policy.init(rng, 1)[0]])

    def project(self, X) -> np.ndarray:
        """Clip the morphology part of X (..., dim) onto its bounds; weights are unbounded."""
        X = np.array(X, dtype=np.float64, copy=True)
        if self.n_morph:
            X[..., :self.n_morph] = self.morphology.project(X[..., :self.n_morph])
        return X

    def _worlds(self, X):
        """Flatten (P, n, dim) into the launch's per-world arrays; NaN rows are neutralised.

        Returns (theta_m (rows, n_morph) projected, theta_c (rows, P_policy), bad rows, morphology
        rows per world, design_of_world, targets per world). theta_c is a view of X unless a row
        had to be neutralised: no copy of the ~1400-wide weights on the hot path.
        """
        P, n, _ = X.shape
        k = self.targets_per_problem
        if isinstance(X, wp.array):  # on the device: only the morphology columns and a flag per row come back
            flat = X.reshape((P * n, self.dim))
            bad_wp = wp.zeros(P * n, dtype=wp.int32, device=X.device)
            wp.launch(kernels.flag_nonfinite_rows, dim=(P * n, self.dim), inputs=[flat], outputs=[bad_wp],
                      device=X.device)
            bad = bad_wp.numpy() != 0
            if bad.any():  # rare: neutralise on the host
                return self._worlds(X.numpy())
            morph = self.morphology.project(flat[:, :self.n_morph].numpy()) if self.n_morph else np.zeros((P * n, 0))
            weights = flat[:, self.n_morph:]
        else:
            flat = X.reshape(P * n, self.dim)
            bad = ~np.all(np.isfinite(flat), axis=1)
            morph = self.morphology.project(flat[:, :self.n_morph]) if self.n_morph else np.zeros((P * n, 0))
            weights = flat[:, self.n_morph:]
        if bad.any():
            weights = weights.copy()
            weights[bad] = 0.0
            if self.n_morph:
                morph[bad] = self.morphology.to_vector()
        rows = np.repeat(self.morphology.to_row()[None], P * n, axis=0)
        if self.n_morph:
            rows[:, list(self.morphology.design_columns)] = morph
        design_of_world = np.repeat(np.arange(P * n), k)
        targets = np.repeat(self.targets, n, axis=0).reshape(P * n * k, 2)
        return morph, weights, bad, np.repeat(rows, k, axis=0), design_of_world, targets

    def _regularisers(self, morph) -> tuple[np.ndarray, np.ndarray]:
        """Morphology-only regularisers of theta_m rows (rows, n_morph) and their gradient."""
        value = np.zeros(len(morph))
        grad = np.zeros((len(morph), self.n_morph))
        if not self.n_morph:
            return value, grad
        lengths = morph[:, :2]
        if self.reg["reg_length"]:
            value += self.reg["reg_length"] * lengths.sum(1)
            grad[:, :2] += self.reg["reg_length"]
        if self.reg["reg_inertia"]:
            j, dj = shoulder_inertia(lengths, self.morphology)
            growth = j / self._baseline_inertia - 1.0
            active = growth > 0
            value += self.reg["reg_inertia"] * np.where(active, growth, 0.0)
            grad[:, :2] += self.reg["reg_inertia"] * np.where(active[:, None], dj / self._baseline_inertia, 0.0)
        if self.reg["reg_damping"] and self.morphology.design_damping:
            value += self.reg["reg_damping"] * morph[:, 2:4].sum(1)
            grad[:, 2:4] += self.reg["reg_damping"]
        return value, grad

    def _per_design(self, per_world: np.ndarray) -> np.ndarray:
        return per_world.reshape(-1, self.targets_per_problem, *per_world.shape[1:]).mean(1)

    def _count(self, worlds: int, gradient: bool):
        self.counters["rollouts"] += worlds
        self.counters["steps"] += worlds * self.horizon_steps
        if gradient:
            self.counters["gradient_evaluations"] += worlds

    # ---- the protocol -------------------------------------------------------------------------
    def evaluate(self, X) -> np.ndarray:
        """Loss (P, n), forward only, one fused launch. Non-finite rows or results give +inf."""
        return self._run(X)["loss"]

    def _run(self, X, record=False) -> dict:
        X = self._check_X(X)
        P, n, _ = X.shape
        morph, weights, bad, rows, dow, targets = self._worlds(X)
        if bad.any():
            res = self.rollout.evaluate(weights, rows, dow, targets, record=record)
        else:  # the contiguous design matrix: the weights start after the morphology genes
            res = self.rollout.evaluate(X.reshape((P * n, self.dim)), rows, dow, targets, record=record,
                                        param_offset=self.n_morph)
        self._count(len(dow), gradient=False)
        reg, _ = self._regularisers(morph)
        out = {key: self._per_design(res[key].astype(np.float64)) for key in
               ("task", "coll", "final_error", "min_distance", "contact_steps")}
        out["success"] = self._per_design((res["final_error"] < self.success_threshold).astype(np.float64))
        loss = out["task"] + self.lambda_coll * out["coll"] + reg
        loss[bad | ~np.isfinite(loss)] = np.inf
        out["loss"] = loss
        out["regulariser"] = reg
        out = {key: v.reshape(P, n) for key, v in out.items()}
        if record:
            k = self.targets_per_problem
            out["ee"] = res["ee"].reshape(P, n, k, *res["ee"].shape[1:])
            out["q"] = res["q"].reshape(P, n, k, *res["q"].shape[1:])
        return out

    def value_and_grad(self, X) -> tuple[np.ndarray, np.ndarray]:
        """Loss (P, n) and its gradient (P, n, dim) through the whole rollout (wp.Tape).

        The gradient is the loss's gradient at the projected design. Non-finite rows: loss +inf, gradient 0.
        """
        X = self._check_X(X)
        if isinstance(X, wp.array):  # the gradient path loads its weights from the host
            X = X.numpy()
        P, n, _ = X.shape
        k = self.targets_per_problem
        morph, weights, bad, rows, dow, targets = self._worlds(X)
        loss_w, gp_d, gm_w = self.rollout.value_and_grad(weights, rows, dow, targets,
                                                          np.full(len(dow), 1.0 / k))
        self._count(len(dow), gradient=True)
        reg, reg_grad = self._regularisers(morph)
        loss = self._per_design(loss_w) + reg
        grad = np.zeros((len(bad), self.dim))
        grad[:, self.n_morph:] = gp_d  # already summed over each design's k worlds
        if self.n_morph:
            gm = gm_w.reshape(-1, k, gm_w.shape[1]).sum(1)
            grad[:, :self.n_morph] = gm[:, list(self.morphology.design_columns)] + reg_grad
        invalid = bad | ~np.isfinite(loss) | ~np.all(np.isfinite(grad), axis=1)
        loss[invalid] = np.inf
        grad[invalid] = 0.0
        return loss.reshape(P, n), grad.reshape(P, n, self.dim)

    def metrics(self, X) -> dict:
        """Per row (P, n): trajectory_error, final_error, success, collision (smooth C_coll),
        weighted_collision (lambda C), penetration (m, hard), min_distance, contact_steps, loss."""
        r = self._run(X)
        return {
            "trajectory_error": r["task"], "final_error": r["final_error"], "success": r["success"],
            "collision": r["coll"], "weighted_collision": self.lambda_coll * r["coll"],
            "penetration": np.maximum(0.0, -r["min_distance"]), "min_distance": r["min_distance"],
            "contact_steps": r["contact_steps"], "loss": r["loss"],
        }

    def trajectories(self, X) -> dict:
        """End-effector paths ee and joint paths q, (P, n, k, T+1, 2), plus the metrics."""
        return self._run(X, record=True)

    @property
    def gradient_cost(self) -> float:
        """Measured wall-clock cost of one value_and_grad row in rollout-equivalents (forward rows)."""
        if self._gradient_cost is None:
            X = np.repeat(np.stack([self.x0(s) for s in range(4)])[None], self.n_problems, axis=0)
            saved = dict(self.counters)
            self.evaluate(X), self.value_and_grad(X)  # warm-up (compile)
            t0 = time.perf_counter()
            self.evaluate(X)
            t1 = time.perf_counter()
            self.value_and_grad(X)
            t2 = time.perf_counter()
            self.counters = saved
            self._gradient_cost = max(1.0, (t2 - t1) / max(t1 - t0, 1e-9))
        return self._gradient_cost


class Objective:
    """Single-problem objective: rows X (n, dim) -> loss (n,). See ProblemBatch for the options.

    ``target`` is one (x, y); ``targets`` a (k, 2) set shared by one design (multi-target training).
    """

    def __init__(self, scene: Scene | None = None, target=None, condition: str = "codesign", *, targets=None, **options):
        if (target is None) == (targets is None):
            raise ValueError("give exactly one of target=(x, y) or targets=[(x, y), ...]")
        t = np.asarray(target if target is not None else targets, dtype=np.float64)
        if target is not None and t.shape != (2,):
            raise ValueError(f"target={target!r} must be one (x, y) pair")
        if targets is not None and (t.ndim != 2 or t.shape[1] != 2):
            raise ValueError(f"targets has shape {t.shape}; expected (k, 2)")
        self.batch = ProblemBatch(scene, t.reshape(1, -1, 2), condition, **options)
        for name in ("dim", "lower", "upper", "scale", "condition", "policy", "morphology", "scene", "n_morph",
                     "horizon_steps", "dt", "lambda_coll", "success_threshold"):
            setattr(self, name, getattr(self.batch, name))
        self.targets = self.batch.targets[0]

    @property
    def counters(self):
        return self.batch.counters

    @property
    def gradient_cost(self):
        return self.batch.gradient_cost

    def _rows(self, X):
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise ValueError(f"X has shape {X.shape}; expected (n, {self.dim})")
        return X[None]

    def x0(self, seed: int = 0):
        return self.batch.x0(seed)

    def project(self, X):
        return self.batch.project(X)

    def evaluate(self, X):
        return self.batch.evaluate(self._rows(X))[0]

    def value_and_grad(self, X):
        loss, grad = self.batch.value_and_grad(self._rows(X))
        return loss[0], grad[0]

    def metrics(self, X):
        return {k: v[0] for k, v in self.batch.metrics(self._rows(X)).items()}

    def trajectories(self, X):
        return {k: v[0] for k, v in self.batch.trajectories(self._rows(X)).items()}

    def morphology_of(self, x) -> Morphology:
        """The Morphology a design row encodes (the baseline for control-only)."""
        if not self.n_morph:
            return self.morphology
        return self.morphology.from_vector(self.morphology.project(np.asarray(x)[:self.n_morph]))

