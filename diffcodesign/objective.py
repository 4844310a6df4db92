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

import numpy as np
import warp as wp

from .checks import check_seed, integrator_id
from .contact import check_contact_scene
from .engine import ClosedLoopRollout, EngineOptions, RolloutConfig, RolloutResult, WorldBatch
from .engine.buffers import write_columns
from .gradient_costs import check_gradient_cost, declared_gradient_cost
from .kernels import batch_ops
from .kernels.dynamics import body_inertial_host, mass_matrix_host
from .morphology import Morphology
from .policy import PROTOCOLS, PolicySpec
from .scene import Scene
from .settings import LossConfig, SimConfig, split_settings

CONDITIONS = ("codesign", "control")
INERTIA_FD_STEP = 1e-6  # m: central differences of the (cubic) mass law are exact to ~1e-10 relative


def shoulder_inertia(lengths: np.ndarray, morph: Morphology) -> tuple[np.ndarray, np.ndarray]:
    """Inertia about the shoulder with the arm straight (M11 at q2 = 0, from the kernels' mass law),
    and its gradient w.r.t. (l1, l2) by central differences of the same law."""
    def inertia(l1, l2):
        m1, r1, i1 = body_inertial_host(l1, morph.linear_density, morph.elbow_mass)
        m2, r2, i2 = body_inertial_host(l2, morph.linear_density, morph.tip_mass)
        return mass_matrix_host(l1, m1, r1, i1, m2, r2, i2, 1.0)[0]

    l1, l2 = lengths[..., 0], lengths[..., 1]
    h = INERTIA_FD_STEP
    grad = np.stack([(inertia(l1 + h, l2) - inertia(l1 - h, l2)) / (2 * h),
                     (inertia(l1, l2 + h) - inertia(l1, l2 - h)) / (2 * h)], -1)
    return inertia(l1, l2), grad


class ProblemBatch:
    """P problems x n candidates per problem, evaluated in one batched launch.

    targets: (P, 2) one target per problem, or (P, k, 2) k targets sharing each design.
    X may also be a float64 ``wp.array`` on the objective's ``device`` (a GA population that
    lives there): its weights are then read in place, with no copy through the host.
    sim (SimConfig), loss (LossConfig), engine (EngineOptions): the simulation, the loss and how
    the rollouts run; any of their fields may also be given by name (``dt=0.005``,
    ``lambda_coll=10``, ``gradient_path="taped"``), replacing the config's.
    contact (SimConfig): "mujoco" (the default: the links collide with the obstacles through
    MuJoCo's soft contacts with ``contact_model``, default ContactModel(), as in the MuJoCo replay;
    docs/simulator.md) or "none" (the penalty-only arm: links pass through obstacles, charged by
    the loss's C_coll alone). The loss is written the same in both.
    """

    accepts_device_arrays = True

    def __init__(self, scene: Scene | None, targets, condition: str = "codesign", *, policy: PolicySpec | None = None,
                 protocol: str = "equal-width", morphology: Morphology | None = None, sim: SimConfig | None = None,
                 loss: LossConfig | None = None, engine: EngineOptions | None = None,
                 gradient_cost: float | str = "auto", device=None, **settings):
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
        self.sim, self.loss, engine = split_settings(type(self).__name__, settings, sim or SimConfig(),
                                                     loss or LossConfig(), engine or EngineOptions())
        self.dt, self.horizon_steps = self.sim.dt, self.sim.horizon_steps
        self.lambda_coll, self.success_threshold = self.loss.lambda_coll, self.loss.success_threshold
        self.reg = {name: getattr(self.loss, name) for name in ("reg_length", "reg_inertia", "reg_damping")}
        self.targets = self._check_targets(targets)
        self.n_problems, self.targets_per_problem = self.targets.shape[:2]
        self.contact, self.contact_model = self.sim.contact, self.sim.contact_model
        if self.contact == "mujoco":
            check_contact_scene(self.scene)
        self.rollout = ClosedLoopRollout(RolloutConfig(
            policy=self.policy, horizon=self.horizon_steps, dt=self.dt, integrator=integrator_id(self.sim.integrator),
            q0=self.sim.q0, qd0=self.sim.qd0, obstacles=self.scene.obstacle_array(), margin=self.loss.penalty_margin,
            smooth=self.loss.penalty_smoothness, contact=self.contact, contact_model=self.contact_model,
            terminal_weight=self.loss.terminal_weight),
            device=device, options=engine)
        self._check_start_pose()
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
        # declared, never timed: budgets must not depend on machine load (docs/solvers.md)
        self._gradient_cost = check_gradient_cost(gradient_cost)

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
            raise ValueError(f"target {tuple(x.tolist())} at distance {np.linalg.norm(x):.3f} m is out of reach of every allowed "
                             f"morphology (condition {self.condition!r}: reachable distances [{lo:.3f}, {hi:.3f}] m)")
        inside = self.scene.signed_distance(t) < 0.0
        if inside.any():
            x = t[np.unravel_index(np.argmax(inside), inside.shape)]
            raise ValueError(f"target {tuple(x.tolist())} lies inside an obstacle of layout {self.scene.name!r}")
        return t

    def _check_start_pose(self) -> None:
        """The baseline arm at the start pose must be clear of every obstacle."""
        if not self.scene.obstacles:
            return
        q0 = np.array([self.rollout.config.q0])
        distance = self.rollout.pose_distance(self.morphology.to_row()[None], q0)[0]  # (nobs, 2 links)
        if (distance < 0).any():
            k, link = np.unravel_index(np.argmin(distance), distance.shape)
            raise ValueError(f"q0={tuple(q0[0].tolist())}: link {link + 1} of the arm starts inside obstacle {k} "
                             f"({self.scene.obstacles[k]}) of layout {self.scene.name!r}, "
                             f"{-distance[k, link]:.4f} m deep; choose a start pose clear of the obstacles")

    @property
    def gradient_cost(self) -> float:
        """Forward rollouts charged per gradient row: as given, or for "auto" the declared cost of
        the device and contact mode (diffcodesign/gradient_costs.py; a ValueError names a device
        without one). Read by gradient solvers only, so an evolutionary run needs no entry."""
        if self._gradient_cost == "auto":
            return declared_gradient_cost(self.device, self.contact)
        return self._gradient_cost

    @property
    def device(self):
        """The Warp device the rollouts run on."""
        return self.rollout.device

    def check_designs(self, X):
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
        rng = np.random.default_rng(check_seed(seed))
        morph = self.morphology.to_vector() if self.n_morph else np.zeros(0)
        return np.concatenate([morph, self.policy.init(rng, 1)[0]])

    def project(self, X) -> np.ndarray:
        """Clip the morphology part of X (..., dim) onto its bounds; weights are unbounded."""
        X = np.array(X, dtype=np.float64, copy=True)
        if self.n_morph:
            X[..., :self.n_morph] = self.morphology.project(X[..., :self.n_morph])
        return X

    def world_batch(self, X) -> tuple[WorldBatch, np.ndarray]:
        """The launch's worlds for design rows X (P, n, dim), and the projected theta_m (P n, n_morph).

        Every design drives targets_per_problem worlds (consecutive). Non-finite rows are
        neutralised (baseline morphology, zero weights) and flagged in ``bad``; their results are
        then replaced by the NaN policy. The weights are X itself (a view, or the device array
        read in place) unless a row had to be neutralised.
        """
        P, n, _ = X.shape
        k = self.targets_per_problem
        flat = X.reshape((P * n, self.dim))
        if isinstance(X, wp.array):  # on the device: only the morphology columns and a flag per row come back
            bad_wp = wp.zeros(P * n, dtype=wp.int32, device=X.device)
            wp.launch(batch_ops.flag_nonfinite_rows, dim=(P * n, self.dim), inputs=[flat], outputs=[bad_wp],
                      device=X.device)
            if (bad_wp.numpy() != 0).any():  # rare: neutralise on the host
                return self.world_batch(X.numpy())
            bad = np.zeros(P * n, bool)
            theta_m = flat[:, :self.n_morph].numpy() if self.n_morph else np.zeros((P * n, 0))
        else:
            bad = ~np.all(np.isfinite(flat), axis=1)
            theta_m = flat[:, :self.n_morph]
            if bad.any():
                flat = flat.copy()
                flat[bad] = 0.0
                if self.n_morph:
                    flat[bad, :self.n_morph] = self.morphology.to_vector()
                theta_m = flat[:, :self.n_morph]
        theta_m = self.morphology.project(theta_m) if self.n_morph else theta_m
        rows = np.repeat(self.morphology.to_row()[None], P * n, axis=0)
        if self.n_morph:
            rows[:, list(self.morphology.design_columns)] = theta_m
        task_weight, collision_weight = self._loss_seeds(P * n * k)
        worlds = WorldBatch(
            weights=flat, weight_offset=self.n_morph, design_of_world=np.repeat(np.arange(P * n, dtype=np.int32), k),
            morph_rows=np.repeat(rows, k, axis=0), targets=np.repeat(self.targets, n, axis=0).reshape(-1, 2).astype(np.float32),
            task_weight=task_weight, collision_weight=collision_weight, bad=bad)
        return worlds, theta_m

    def design_gradient_of(self, grad_weights: np.ndarray, grad_morph: np.ndarray, bad: np.ndarray) -> np.ndarray:
        """(n_design, dim) d loss / d X from per-design gradients of the policy weights (flat
        layout) and of the morphology row; a neutralised (non-finite) row has none."""
        grad = np.zeros((len(grad_weights), self.dim))
        grad[:, self.n_morph:] = grad_weights
        if self.n_morph:
            grad[:, :self.n_morph] = grad_morph[:, list(self.morphology.design_columns)]
        grad[bad] = 0.0
        return grad

    # ---- the loss: assembled here and only here -------------------------------------------------
    def _loss(self, task: np.ndarray, coll: np.ndarray, reg: np.ndarray) -> np.ndarray:
        """L = mean over the design's targets of the task term (the time-averaged squared error, plus
        terminal_weight x the final squared error), + lambda_coll x mean C_coll, + regularisers."""
        return task + self.lambda_coll * coll + reg

    def _loss_seeds(self, n_world: int) -> tuple[np.ndarray, np.ndarray]:
        """d L / d task and d L / d C_coll of each world: the gradient path's seeds (float32)."""
        w = np.full(n_world, 1.0 / self.targets_per_problem, np.float32)
        return w, w * np.float32(self.lambda_coll)

    @staticmethod
    def _nan_policy(loss: np.ndarray, bad: np.ndarray, grad: np.ndarray | None = None) -> None:
        """In place: a non-finite design row, loss or gradient gives loss +inf and gradient 0."""
        invalid = bad | ~np.isfinite(loss)
        if grad is not None:
            invalid |= ~np.all(np.isfinite(grad), axis=1)
            grad[invalid] = 0.0
        loss[invalid] = np.inf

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
        return self._run(X, metrics=False)["loss"]

    def _run(self, X, record=False, metrics=True) -> dict:
        """The rollout's per-design results; metrics=False (a loss alone) skips the distance metrics."""
        X = self.check_designs(X)
        P, n, _ = X.shape
        worlds, theta_m = self.world_batch(X)
        res = self.rollout.evaluate(worlds, record=record, metrics=metrics)
        self._count(worlds.n_world, gradient=False)
        reg, _ = self._regularisers(theta_m)
        out = {key: self._per_design(getattr(res, key).astype(np.float64)) for key in
               ("task", "coll", "final_error") + (("min_distance", "contact_steps") if metrics else ())}
        out["success"] = self._per_design((res.final_error < self.success_threshold).astype(np.float64))
        out["loss"] = self._loss(out["task"], out["coll"], reg)
        self._nan_policy(out["loss"], worlds.bad)
        out["regulariser"] = reg
        out = {key: v.reshape(P, n) for key, v in out.items()}
        if record:
            k = self.targets_per_problem
            out["ee"] = res.ee.reshape(P, n, k, *res.ee.shape[1:])
            out["q"] = res.q.reshape(P, n, k, *res.q.shape[1:])
        return out

    def value_and_grad(self, X) -> tuple[np.ndarray, np.ndarray]:
        """Loss (P, n) and its gradient (P, n, dim) through the whole rollout.

        The gradient is the loss's gradient at the projected design. Non-finite rows: loss +inf, gradient 0.
        X may be a float64 wp.array on this objective's device: its weights are packed in place,
        and the gradient is then a float64 wp.array (P, n, dim) on the device too (the policy
        gradients never visit the host; the losses do).
        """
        X = self.check_designs(X)
        P, n, _ = X.shape
        on_device = isinstance(X, wp.array)
        worlds, theta_m = self.world_batch(X)
        grad_out = wp.zeros((worlds.n_design, self.dim), dtype=wp.float64, device=self.device) if on_device else None
        res: RolloutResult = self.rollout.value_and_grad(worlds, grad_out=grad_out, grad_column=self.n_morph)
        self._count(worlds.n_world, gradient=True)
        reg, reg_grad = self._regularisers(theta_m)
        loss = self._loss(self._per_design(res.task), self._per_design(res.coll), reg)
        morph_grad = (res.grad_morph[:, list(self.morphology.design_columns)] + reg_grad if self.n_morph
                      else np.zeros((worlds.n_design, 0)))
        if not on_device:
            grad = np.zeros((worlds.n_design, self.dim))
            grad[:, self.n_morph:] = res.grad_weights
            grad[:, :self.n_morph] = morph_grad
            self._nan_policy(loss, worlds.bad, grad)
            return loss.reshape(P, n), grad.reshape(P, n, self.dim)
        write_columns(morph_grad, grad_out, 0)
        flags = wp.zeros(worlds.n_design, dtype=wp.int32, device=self.device)
        wp.launch(batch_ops.flag_nonfinite_rows, dim=grad_out.shape, inputs=[grad_out], outputs=[flags], device=self.device)
        invalid = worlds.bad | (flags.numpy() != 0)
        self._nan_policy(loss, invalid)
        invalid |= ~np.isfinite(loss)
        if invalid.any():
            wp.launch(batch_ops.zero_flagged_rows, dim=grad_out.shape, device=self.device,
                      inputs=[wp.array(invalid.astype(np.int32), dtype=wp.int32, device=self.device)], outputs=[grad_out])
        return loss.reshape(P, n), grad_out.reshape((P, n, self.dim))

    def metrics(self, X) -> dict:
        """Per row (P, n): trajectory_error, final_error, success, collision (smooth C_coll),
        weighted_collision (lambda C), penetration (m, hard), min_distance, contact_steps, loss."""
        return self._metrics_of(self._run(X))

    def _trajectory_error(self, r: dict) -> np.ndarray:
        """The time-averaged tracking error: the task term less the terminal error's share (to
        float32 rounding where terminal_weight > 0)."""
        w = self.loss.terminal_weight
        return r["task"] - w * np.square(r["final_error"]) if w else r["task"]

    def _metrics_of(self, r: dict) -> dict:
        return {
            "trajectory_error": self._trajectory_error(r), "final_error": r["final_error"], "success": r["success"],
            "collision": r["coll"], "weighted_collision": self.lambda_coll * r["coll"],
            "penetration": np.maximum(0.0, -r["min_distance"]), "min_distance": r["min_distance"],
            "contact_steps": r["contact_steps"], "loss": r["loss"],
        }

    def trajectories(self, X) -> dict:
        """End-effector paths ee and joint paths q, (P, n, k, T+1, 2), plus every entry of
        ``metrics`` (the same values: recording changes no arithmetic) and the rollout's raw
        task, coll and regulariser."""
        r = self._run(X, record=True)
        return {**r, **self._metrics_of(r)}

class Objective:
    """Single-problem objective, a thin view of a ProblemBatch with P = 1: rows X (n, dim) -> loss (n,).
    See ProblemBatch for the options; X may be a float64 wp.array on ``device`` as there.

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
        self.targets = self.batch.targets[0]

    accepts_device_arrays = True
    # read through to the batch (the batch holds the one copy of each)
    _SHARED = ("dim", "lower", "upper", "scale", "condition", "policy", "morphology", "scene", "n_morph",
               "horizon_steps", "dt", "lambda_coll", "success_threshold", "counters", "gradient_cost", "device",
               "rollout", "contact", "contact_model", "sim", "loss")

    def __getattr__(self, name):
        if name in Objective._SHARED:
            return getattr(self.__dict__["batch"], name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _rows(self, X):
        """X (n, dim), numpy or a float64 wp.array on the device, as the batch's (1, n, dim)."""
        if isinstance(X, wp.array):
            if X.ndim != 2 or X.shape[1] != self.dim:
                raise ValueError(f"X has shape {tuple(X.shape)}; expected (n, {self.dim})")
            return X.reshape((1, *X.shape))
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

