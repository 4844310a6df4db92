"""The engine with LANES threads per world (kernels/lanes.py): the weights, and in the gradient
their gradients, in registers. Bit-identical to the thread engine on the CPU; on a GPU it fills
the device where the thread kernels' worlds cannot (layout.py)."""

from __future__ import annotations

from ..kernels import lanes
from .config import EngineOptions
from .context import LaunchContext
from .records import EngineStats, RolloutResult, WorldBatch


class LanesEngine:
    def __init__(self, context: LaunchContext, stats: EngineStats, options: EngineOptions):
        self.context, self.stats, self.options = context, stats, options

    def evaluate(self, worlds: WorldBatch, record: bool = False, metrics: bool = True) -> RolloutResult:
        ctx = self.context
        launch = ctx.forward_launch(worlds, record, metrics)
        lanes.launch_lanes_rollout(worlds.n_world, launch.inputs, launch.out, ctx.device)
        self.stats.evaluate_bytes = launch.bytes
        return ctx.rollout_result(launch.out, record, metrics)

    def value_and_grad(self, worlds: WorldBatch, grad_out=None, grad_column: int = 0) -> RolloutResult:
        ctx = self.context
        launch = ctx.gradient_launch(worlds, ctx.segment(self.options.checkpoint_every))
        lanes.launch_lanes_gradient(worlds.n_world, [*launch.inputs, launch.states], launch.out, ctx.device)
        self.stats.gradient_threads = 1
        self.stats.gradient_bytes = launch.bytes
        self.stats.gradient_per_step_bytes = launch.state_bytes
        out = launch.out
        return ctx.gradient_result(worlds, out.task.numpy(), out.coll.numpy(), [out.packed_world], out.morph.numpy(),
                                   grad_out, grad_column)
