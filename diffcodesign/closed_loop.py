"""The batched closed-loop rollout (arm + MLP controller + obstacle penalty) on a device.

Two paths over the same kernels' math:
- ``evaluate``: the fused kernel, one launch for the whole rollout of every world (no tape);
- ``value_and_grad``: one launch per kernel per step on a ``wp.Tape``, states stored per step
  ``(T+1, nworld)``; the MLP's adjoint is the hand-written ``policy_backward`` recorded with
  ``Tape.record_func``. Parameter gradients go to a per-world buffer reduced afterwards.

Worlds are indexed by ``design_of_world`` (which parameter row drives them) and carry their
own morphology row and target, so a population x a target grid is one launch.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import warp as wp

from . import kernels
from .policy import PolicySpec


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    policy: PolicySpec
    horizon: int  # steps T
    dt: float
    integrator: int
    q0: tuple[float, float]
    qd0: tuple[float, float]
    obstacles: np.ndarray  # (nobs, 6)
    lambda_coll: float
    margin: float  # m, penalty starts this far outside the obstacle
    smooth: float  # m, width of the quadratic part of the hinge


class ClosedLoopRollout:
    def __init__(self, config: RolloutConfig, device=None):
        self.config = config
        self.device = wp.get_device(device) if device is not None else wp.get_device()
        self.obstacles = wp.array(np.asarray(config.obstacles, np.float32).reshape(-1, 6), dtype=float, device=self.device)

    # ---- helpers ------------------------------------------------------------------------
    def _inputs(self, params, morph_rows, design_of_world, targets, requires_grad=False):
        dev = self.device
        return (
            wp.array(np.asarray(params, np.float32), dtype=float, device=dev),
            wp.array(np.asarray(morph_rows, np.float32), dtype=float, device=dev, requires_grad=requires_grad),
            wp.array(np.asarray(design_of_world, np.int32), dtype=int, device=dev),
            wp.array(np.asarray(targets, np.float32), dtype=wp.vec2, device=dev),
        )

    # ---- forward: fused -------------------------------------------------------------------
    def evaluate(self, params, morph_rows, design_of_world, targets, record: bool = False) -> dict:
        """Per-world numpy results: task, coll, loss, final_error, min_distance, contact_steps
        (and ee, q as (nworld, T+1, 2) when record)."""
        c, spec, dev = self.config, self.config.policy, self.device
        params_wp, morph, dow, tgt = self._inputs(params, morph_rows, design_of_world, targets)
        n = len(design_of_world)
        feat = wp.zeros((n, kernels.NUM_FEATURES), dtype=float, device=dev)
        h1 = wp.zeros((n, spec.hidden[0]), dtype=float, device=dev)
        h2 = wp.zeros((n, spec.hidden[1]), dtype=float, device=dev)
        out = {k: wp.full(n, np.inf, dtype=float, device=dev) for k in ("task", "coll", "final_error", "min_distance")}
        contacts = wp.full(n, -1, dtype=int, device=dev)
        rec_shape = (c.horizon + 1, n) if record else (1, 1)
        ee = wp.full(rec_shape, wp.vec2(np.inf, np.inf), dtype=wp.vec2, device=dev)
        q = wp.full(rec_shape, wp.vec2(np.inf, np.inf), dtype=wp.vec2, device=dev)
        wp.launch(
            kernels.fused_rollout, dim=n,
            inputs=[c.horizon, c.dt, c.integrator, spec.n_inputs, spec.hidden[0], spec.hidden[1],
                    wp.vec2(*c.q0), wp.vec2(*c.qd0), c.dt, c.margin, c.smooth, int(record),
                    params_wp, dow, morph, tgt, self.obstacles, feat, h1, h2],
            outputs=[out["task"], out["coll"], out["final_error"], out["min_distance"], contacts, ee, q],
            device=dev,
        )
        res = {k: v.numpy().astype(np.float64) for k, v in out.items()}
        res["contact_steps"] = contacts.numpy()
        res["loss"] = res["task"] + c.lambda_coll * res["coll"]
        if record:
            res["ee"] = ee.numpy().transpose(1, 0, 2).astype(np.float64)
            res["q"] = q.numpy().transpose(1, 0, 2).astype(np.float64)
        return res

    # ---- forward + backward: taped --------------------------------------------------------
    def value_and_grad(self, params, morph_rows, design_of_world, targets, world_weight):
        """Per-world loss (nworld,), d(sum_w weight_w loss_w)/d params per world (nworld, P)
        and per-world morphology-row gradients (nworld, MORPH_WIDTH)."""
        c, spec, dev = self.config, self.config.policy, self.device
        params_wp, morph, dow, tgt = self._inputs(params, morph_rows, design_of_world, targets, requires_grad=True)
        n, horizon = len(design_of_world), c.horizon
        h1n, h2n = spec.hidden
        q = wp.zeros((horizon + 1, n), dtype=wp.vec2, device=dev, requires_grad=True)
        qd = wp.zeros((horizon + 1, n), dtype=wp.vec2, device=dev, requires_grad=True)
        q0 = np.zeros((horizon + 1, n, 2), np.float32)
        q0[0] = c.q0
        qd0 = np.zeros((horizon + 1, n, 2), np.float32)
        qd0[0] = c.qd0
        q.assign(q0)
        qd.assign(qd0)
        tau = wp.zeros((horizon, n), dtype=wp.vec2, device=dev, requires_grad=True)
        feat = wp.zeros((horizon * n, kernels.NUM_FEATURES), dtype=float, device=dev, requires_grad=True)
        h1 = wp.zeros((n, h1n), dtype=float, device=dev)
        h2 = wp.zeros((n, h2n), dtype=float, device=dev)
        adj_h1 = wp.zeros((n, h1n), dtype=float, device=dev)
        adj_h2 = wp.zeros((n, h2n), dtype=float, device=dev)
        grad_params = wp.zeros((n, spec.n_params), dtype=float, device=dev)
        task = wp.zeros(n, dtype=float, device=dev, requires_grad=True)
        coll = wp.zeros(n, dtype=float, device=dev, requires_grad=True)
        loss = wp.zeros(n, dtype=float, device=dev, requires_grad=True)
        nobs = self.obstacles.shape[0]
        dims = [spec.n_inputs, h1n, h2n]

        def policy_adjoint(t):
            def backward():
                wp.launch(kernels.policy_backward, dim=n,
                          inputs=[t, n, *dims, params_wp, dow, morph, feat, tau, tau.grad, h1, h2, adj_h1, adj_h2],
                          outputs=[feat.grad, grad_params], device=dev)
            return backward

        tape = wp.Tape()
        with tape:
            for t in range(horizon):
                wp.launch(kernels.features, dim=(n, kernels.NUM_FEATURES), inputs=[t, n, morph, tgt, q, qd],
                          outputs=[feat], device=dev)
                wp.launch(kernels.policy_forward, dim=n, inputs=[t, n, *dims, params_wp, dow, morph, feat, h1, h2],
                          outputs=[tau], device=dev, record_tape=False)
                tape.record_func(policy_adjoint(t), arrays=[tau, feat])
                wp.launch(kernels.step, dim=n, inputs=[t, morph, tau, c.dt, c.integrator], outputs=[q, qd], device=dev)
                wp.launch(kernels.task_cost, dim=n, inputs=[t + 1, 1.0 / horizon, morph, tgt, q], outputs=[task], device=dev)
                if nobs:
                    wp.launch(kernels.collision_cost, dim=(n, nobs),
                              inputs=[t + 1, c.dt, c.margin, c.smooth, morph, self.obstacles, q],
                              outputs=[coll], device=dev)
            wp.launch(kernels.combine_loss, dim=n, inputs=[task, coll, c.lambda_coll], outputs=[loss], device=dev)
        tape.backward(grads={loss: wp.array(np.asarray(world_weight, np.float32), dtype=float, device=dev)})
        result = (loss.numpy().astype(np.float64), grad_params.numpy().astype(np.float64),
                  morph.grad.numpy().astype(np.float64))
        tape.zero()
        return result

    def pose_distance(self, morph_rows, q) -> np.ndarray:
        return capsule_distances(self.obstacles, morph_rows, q, self.device)


def capsule_distances(obstacles, morph_rows, q, device=None) -> np.ndarray:
    """Signed link-capsule/obstacle distances (nworld, nobs, 2) in metres for one pose per world.

    obstacles: (nobs, 6) rows (Scene.obstacle_array()) or a device array; negative = penetration.
    """
    device = wp.get_device(device) if device is not None else wp.get_device()
    if not isinstance(obstacles, wp.array):
        obstacles = wp.array(np.asarray(obstacles, np.float32).reshape(-1, 6), dtype=float, device=device)
    n, nobs = len(morph_rows), obstacles.shape[0]
    out = wp.full((n, nobs, 2), np.inf, dtype=float, device=device)
    if nobs:
        wp.launch(kernels.pose_distance, dim=(n, nobs),
                  inputs=[wp.array(np.asarray(morph_rows, np.float32), dtype=float, device=device), obstacles,
                          wp.array(np.asarray(q, np.float32), dtype=wp.vec2, device=device)],
                  outputs=[out], device=device)
    return out.numpy().astype(np.float64)
