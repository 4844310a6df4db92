"""What an engine is built from: the rollout's physics and costs in kernel units (RolloutConfig,
derived from the problem), and the engine's own options (EngineOptions), which change how a
result is computed, never the result."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..checks import in_range
from ..contact import ContactModel
from ..kernels.lanes import LANES, supports
from ..policy import PolicySpec
from .layout import KERNEL_LAYOUTS

GRADIENT_PATHS = ("fused", "taped")


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    policy: PolicySpec
    horizon: int  # steps T
    dt: float
    integrator: int
    q0: tuple[float, float]
    qd0: tuple[float, float]
    obstacles: np.ndarray  # (nobs, OBSTACLE_WIDTH), Scene.obstacle_array()
    margin: float  # m, penalty starts this far outside the obstacle
    smooth: float  # m, width of the quadratic part of the hinge
    terminal_weight: float = 0.0  # weight of |p_T - x*|^2 in the task term
    contact: str = "none"  # contact.CONTACT_MODES: "mujoco" steps MuJoCo's soft contacts
    contact_model: ContactModel = ContactModel()


@dataclasses.dataclass(frozen=True)
class EngineOptions:
    """How the rollouts run.

    gradient_path: "fused" (the default: one launch, every adjoint by hand) or "taped" (the
    reference: Warp's tape, one launch per kernel per step). forward_kernel, gradient_kernel:
    "thread" (one thread a world), "lanes" (32 threads a world) or "auto" (lanes on a GPU the
    thread kernels cannot fill; layout.py). checkpoint_every: steps per checkpoint segment of the
    gradient (None: the whole horizon). cpu_threads: threads the worlds are split over on the CPU
    (None: one per core). use_graph: capture the taped path as a CUDA graph.
    """

    gradient_path: str = "fused"
    forward_kernel: str = "auto"
    gradient_kernel: str = "auto"
    checkpoint_every: int | None = None
    cpu_threads: int | None = None
    use_graph: bool = True

    def __post_init__(self):
        if self.gradient_path not in GRADIENT_PATHS:
            raise ValueError(f"gradient_path is {self.gradient_path!r}; expected one of {', '.join(GRADIENT_PATHS)}")
        for name in ("forward_kernel", "gradient_kernel"):
            value = getattr(self, name)
            if value not in KERNEL_LAYOUTS:
                raise ValueError(f"{name} is {value!r}; expected one of {', '.join(KERNEL_LAYOUTS)}")
        if self.gradient_kernel == "lanes" and self.gradient_path != "fused":
            raise ValueError(f"gradient_kernel 'lanes' is a layout of the fused gradient; gradient_path is "
                             f"{self.gradient_path!r}")
        if self.checkpoint_every is not None:
            object.__setattr__(self, "checkpoint_every", int(in_range("checkpoint_every", self.checkpoint_every)))

    def check_policy(self, policy: PolicySpec) -> None:
        """A lanes layout needs hidden widths of at most LANES."""
        for name in ("forward_kernel", "gradient_kernel"):
            if getattr(self, name) == "lanes" and not supports(policy.hidden):
                raise ValueError(f"{name} 'lanes' needs hidden widths of at most {LANES}; the policy's are "
                                 f"{policy.hidden}")
