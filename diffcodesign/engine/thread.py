"""The engine with one thread per world: ``fused_rollout`` forward and ``fused_gradient``
(kernels/fused.py), the worlds split over CPU threads on the CPU. Its gradient does about four
forward passes of work and keeps 16 B per world-step."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernels import fused
from ..kernels.mlp import MAX_DEFERRED_STEPS
from ..policy import NUM_FEATURES
from .buffers import policy_scratch, struct_arrays, total_bytes
from .config import EngineOptions
from .context import LaunchContext
from .cpu_threads import run_sliced
from .records import EngineStats, RolloutResult, WorldBatch

# The fused gradient's memory per world-step, the parameter-gradient buffer apart: what the taped
# path needs (q, qd and the torque with their adjoints). Groups of reverse steps fill what the
# checkpoint states leave of it.
GRADIENT_BYTES_PER_WORLD_STEP = 48


class ThreadEngine:
    def __init__(self, context: LaunchContext, stats: EngineStats, options: EngineOptions):
        self.context, self.stats, self.options = context, stats, options
        self.deferred_steps = MAX_DEFERRED_STEPS

    @property
    def deferred_steps(self) -> int:
        """Reverse steps of the fused gradient whose parameter gradients are added at once (the
        same bits for any value, kernels/mlp.py): the gradient row is read and written once a
        group. An integer in [1, MAX_DEFERRED_STEPS]."""
        return self._deferred_steps

    @deferred_steps.setter
    def deferred_steps(self, k) -> None:
        if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or not 1 <= k <= MAX_DEFERRED_STEPS:
            raise ValueError(f"deferred_steps is {k!r}; expected an integer in [1, {MAX_DEFERRED_STEPS}]")
        self._deferred_steps = int(k)

    def evaluate(self, worlds: WorldBatch, record: bool = False, metrics: bool = True) -> RolloutResult:
        """metrics=False runs fused_rollout_loss, compiled without the distance metrics (task and
        C_coll are the same bits)."""
        ctx, n = self.context, worlds.n_world
        launch = ctx.forward_launch(worlds, record, metrics)
        scratch = policy_scratch(n, ctx.config.policy, ctx.device, adjoints=False)
        kernel = fused.fused_rollout if metrics else fused.fused_rollout_loss

        def run(lo, hi):
            wp.launch(kernel, dim=hi - lo, inputs=[lo, *launch.inputs, scratch], outputs=[launch.out],
                      device=ctx.device)

        run_sliced(run, n, ctx.threads(n, 16))
        self.stats.evaluate_bytes = launch.bytes + total_bytes(struct_arrays(scratch))
        return ctx.rollout_result(launch.out, record, metrics)

    def value_and_grad(self, worlds: WorldBatch, grad_out=None, grad_column: int = 0) -> RolloutResult:
        ctx, n = self.context, worlds.n_world
        launch = ctx.gradient_launch(worlds, ctx.segment(self.options.checkpoint_every))
        deferred = self._steps_per_group(launch.state_bytes // n)
        scratch = policy_scratch(n, ctx.config.policy, ctx.device, adjoints=True, deferred=deferred)
        scratch_bytes = total_bytes(struct_arrays(scratch))

        def run(lo, hi):
            wp.launch(fused.fused_gradient, dim=hi - lo, inputs=[lo, *launch.inputs, scratch, launch.states],
                      outputs=[launch.out], device=ctx.device)

        self.stats.gradient_threads = run_sliced(run, n, ctx.threads(n, 16))
        self.stats.gradient_bytes = launch.bytes + scratch_bytes
        # the scratch rows beyond one a world grow with the group, as the states with the segment
        self.stats.gradient_per_step_bytes = launch.state_bytes + scratch_bytes * (deferred - 1) // deferred
        out = launch.out
        return ctx.gradient_result(worlds, out.task.numpy(), out.coll.numpy(), [out.packed_world], out.morph.numpy(),
                                   grad_out, grad_column)

    def _steps_per_group(self, state_bytes_per_world: int) -> int:
        """Steps a group: deferred_steps, fewer where their scratch rows and the checkpoint states
        would exceed GRADIENT_BYTES_PER_WORLD_STEP (one row at least)."""
        h1, h2 = self.context.config.policy.hidden
        row_bytes = 4 * (NUM_FEATURES + 2 * h1 + 2 * h2 + 2)  # features, activations, adjoints
        horizon = self.context.config.horizon
        fit = (GRADIENT_BYTES_PER_WORLD_STEP * horizon - state_bytes_per_world) // row_bytes
        return int(max(1, min(self.deferred_steps, fit, horizon)))
