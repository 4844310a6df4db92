"""ClosedLoopRollout: a problem's engine, choosing per launch among the thread, lanes and taped
engines by its EngineOptions (a rule of the options, the device and the world count, never of a
timing)."""

from __future__ import annotations

import dataclasses

from .config import EngineOptions, RolloutConfig
from .context import LaunchContext, capsule_distances
from .cpu_threads import cpu_thread_count
from .lanes import LanesEngine
from .layout import kernel_layout
from .recorded import RecordedRollout
from .records import EngineStats, RolloutResult, WorldBatch
from .taped import TapedEngine
from .thread import ThreadEngine


class ClosedLoopRollout:
    """The RolloutEngine of one problem on one device.

    ``evaluate`` runs the thread or lanes engine as ``options.forward_kernel`` says ("auto": the
    lanes on a GPU the thread kernels cannot fill). ``value_and_grad`` runs the fused gradient in
    the layout ``options.gradient_kernel`` says, or the taped reference when
    ``options.gradient_path`` is "taped". ``stats`` describes the last launches.
    """

    def __init__(self, config: RolloutConfig, device=None, options: EngineOptions = EngineOptions()):
        options.check_policy(config.policy)
        self.context = LaunchContext(config, device, options.cpu_threads)
        self.stats = EngineStats()
        self.thread = ThreadEngine(self.context, self.stats, options)
        self.lanes = LanesEngine(self.context, self.stats, options)
        self.taped = TapedEngine(self.context, self.stats, options, forward=self.thread)
        self.options = options

    def configure(self, **changes) -> None:
        """Replace engine options (EngineOptions' names), checked as at construction."""
        options = dataclasses.replace(self.options, **changes)
        options.check_policy(self.config.policy)
        self.options = options
        for engine in (self.thread, self.lanes, self.taped):
            engine.options = options
        self.context.cpu_threads = cpu_thread_count(options.cpu_threads)

    @property
    def config(self) -> RolloutConfig:
        return self.context.config

    @property
    def device(self):
        return self.context.device

    @property
    def deferred_steps(self) -> int:
        """The thread gradient's reverse steps a group (ThreadEngine.deferred_steps)."""
        return self.thread.deferred_steps

    @deferred_steps.setter
    def deferred_steps(self, k) -> None:
        self.thread.deferred_steps = k

    def kernel_layout(self, choice: str, n_world: int) -> str:
        """The layout ("thread" or "lanes") a launch over n_world worlds runs for `choice` (layout.py)."""
        return kernel_layout(self.device, choice, n_world, self.context.lanes_fit)

    def _layout_engine(self, choice: str, n_world: int):
        return self.lanes if self.kernel_layout(choice, n_world) == "lanes" else self.thread

    def evaluate(self, worlds: WorldBatch, record: bool = False, metrics: bool = True) -> RolloutResult:
        """Per-world task, C_coll, final error, minimum distance and contact steps (and the
        trajectories ee, q when record), from one fused launch. metrics=False skips the
        capsule-obstacle distances (min_distance and contact_steps are then None) and runs a
        kernel compiled without them; task and C_coll are the same bits."""
        return self._layout_engine(self.options.forward_kernel, worlds.n_world).evaluate(worlds, record, metrics)

    def value_and_grad(self, worlds: WorldBatch, grad_out=None, grad_column: int = 0) -> RolloutResult:
        """See RolloutEngine. The fused layouts fill the morphology columns that can be design
        coordinates (link lengths and damping) and leave the others 0."""
        if self.options.gradient_path == "taped":
            engine = self.taped
        else:
            engine = self._layout_engine(self.options.gradient_kernel, worlds.n_world)
        return engine.value_and_grad(worlds, grad_out, grad_column)

    def record(self, worlds: WorldBatch) -> RecordedRollout:
        return self.taped.record(worlds)

    def pose_distance(self, morph_rows, q):
        return capsule_distances(self.context.obstacles, morph_rows, q, self.device)
