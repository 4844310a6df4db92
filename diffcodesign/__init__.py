"""diffcodesign: differentiable morphology-control co-design of a planar RR arm in Warp."""

import warnings as _warnings

import warp as _wp

# before any kernel module initialises Warp: its start banner and module-load lines are INFO
# messages on stdout, which is for results; warnings still show
_wp.config.log_level = _wp.LOG_WARNING

from .versions import drift_message as _drift_message, simulator_drift as _simulator_drift  # noqa: E402

_drift = _simulator_drift()
if _drift:  # the library still imports; tests and `codesign validate` name the drift
    _warnings.warn(_drift_message(_drift), stacklevel=2)

from .mjcf import to_mjcf
from .mujoco_runs import mjwarp_rollout, mujoco_rollout
from .morphology import DEFAULT_Q0, Morphology
from .objective import CONDITIONS, Objective, ProblemBatch
from .policy import PolicySpec, equal_params_width, fairness_report, parameter_count
from .rollout import Trajectory, simulate
from .gradcheck import gradcheck
from .scene import LAYOUT_NAMES, Box, Circle, Scene, layout, layout_names, read_targets, register_layout, target_grid

__version__ = "0.1.0"
