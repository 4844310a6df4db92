"""A closed-loop rollout held on a tape with its trajectories (TapedEngine.record)."""

from __future__ import annotations

import numpy as np
import warp as wp

from .buffers import sum_per_design, worlds_of_designs
from .records import WorldBatch


class RecordedRollout:
    """Trajectories as time-major device arrays: q, qd, ee, elbow (T+1, n) vec2, tau (T, n) vec2,
    penalty (T+1, n) (the penalty integrand of each pose; 0 at t = 0). ``backward(seeds)``
    back-propagates any adjoints of them; ``design_gradients()`` sums the adjoints per design.
    ``record_closed_loop`` (diffcodesign.differentiable) adds ``design_gradient()`` in the
    problem's design space."""

    def __init__(self, workspace, worlds: WorldBatch):
        self.workspace, self.worlds = workspace, worlds
        self.tape = wp.Tape()
        self.q, self.qd, self.tau = workspace.q, workspace.qd, workspace.tau
        self.to_design = None  # set by record_closed_loop: (grad_weights, grad_morph) -> d loss / d X

    def arrays(self) -> dict:
        return {"q": self.q, "qd": self.qd, "tau": self.tau, "ee": self.ee, "elbow": self.elbow,
                "penalty": self.penalty}

    def backward(self, seeds: dict) -> None:
        """seeds: name -> numpy adjoint of that trajectory (time-major, as arrays())."""
        self.tape.zero()
        self.workspace.grad_params.zero_()
        arrays = self.arrays()
        for name, seed in seeds.items():
            arrays[name].grad.assign(np.ascontiguousarray(seed, np.float32))
        self.tape.backward()

    def design_gradients(self) -> tuple[np.ndarray, np.ndarray]:
        """After a backward: the adjoints summed per design, (n_design, n_params) policy gradients
        (flat layout) and (n_design, MORPH_WIDTH) morphology-row gradients."""
        ws, n_design = self.workspace, self.worlds.n_design
        of_design, offsets = worlds_of_designs(self.worlds.design_of_world, n_design)
        return (ws.context.policy_gradients([ws.grad_params], of_design, offsets, n_design),
                sum_per_design(ws.morph.grad.numpy(), of_design, offsets, n_design))

    def design_gradient(self) -> np.ndarray:
        """After a backward (``backward(seeds)``, or ``tape.backward`` of a loss of your own):
        d loss / d X in the design space of the problem it was recorded for, X's shape."""
        if self.to_design is None:
            raise ValueError("design_gradient needs a rollout recorded by record_closed_loop(problem, X)")
        return self.to_design(*self.design_gradients())
