"""diffcodesign: differentiable morphology-control co-design of a planar RR arm in Warp."""

from .mjcf import mjwarp_rollout, mujoco_rollout, to_mjcf
from .morphology import DEFAULT_Q0, Morphology
from .objective import CONDITIONS, Objective, ProblemBatch
from .policy import PolicySpec, equal_params_width, fairness_report, parameter_count
from .rollout import Trajectory, simulate
from .gradcheck import gradcheck
from .scene import LAYOUT_NAMES, Box, Circle, Scene, layout, layout_names, read_targets, register_layout, target_grid

__version__ = "0.1.0"
