"""The rollout engine, apart from the problem: the worlds of a launch in (WorldBatch), their
results out (RolloutResult), under one protocol (RolloutEngine).

- ``records``: WorldBatch, RolloutResult, EngineStats;  ``protocol``: RolloutEngine;
- ``config``: RolloutConfig (the rollout in kernel units), EngineOptions (how it runs);
- ``thread``, ``lanes``, ``taped``: the engines, one thread a world, 32 threads a world, and the
  taped reference; ``recorded``: a rollout held on a tape with its trajectories;
- ``rollout``: ClosedLoopRollout, the problem's engine, choosing among them per launch;
- ``context``: what the engines of a problem share on its device; ``buffers``: device buffers and
  per-design sums; ``layout``: the "auto" layout rule; ``cpu_threads``: worlds over CPU threads.
"""

from .config import GRADIENT_PATHS, EngineOptions, RolloutConfig
from .context import capsule_distances
from .layout import KERNEL_LAYOUTS
from .protocol import RolloutEngine
from .recorded import RecordedRollout
from .records import EngineStats, RolloutResult, WorldBatch
from .rollout import ClosedLoopRollout

__all__ = ["ClosedLoopRollout", "EngineOptions", "EngineStats", "GRADIENT_PATHS", "KERNEL_LAYOUTS", "RecordedRollout",
           "RolloutConfig", "RolloutEngine", "RolloutResult", "WorldBatch", "capsule_distances"]
