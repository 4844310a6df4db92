"""diffcodesign: differentiable morphology-control co-design of a planar RR arm in Warp."""

from .mjcf import mjwarp_rollout, mujoco_rollout, to_mjcf
from .morphology import DEFAULT_Q0, Morphology
from .rollout import Trajectory, simulate

__version__ = "0.1.0"
