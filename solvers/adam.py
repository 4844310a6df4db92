"""Projected Adam: gradient steps through ``value_and_grad``, the bounded coordinates
(morphology) projected onto their bounds after every step. Several independent starts are
one batch (one launch per step); all P problems step in lockstep.

Step: g -> clip by global norm (in scaled units g * scale) -> Adam -> x -= lr * scale * update
-> trust region on the morphology -> projection onto the box. A start whose loss is
non-finite keeps its previous iterate (its update is skipped).
"""

from __future__ import annotations

import numpy as np

from .base import Solver, check_float, check_int, on_device
from .updates import adam_init, learning_rate, projected_adam_step

SCHEDULES = ("constant", "cosine")


class Adam(Solver):
    name = "adam"
    uses_gradients = True
    population_option = "starts"

    def __init__(self, dim, lower, upper, *, starts: int = 4, lr: float = 0.05, max_grad_norm: float | None = 100.0,
                 schedule: str = "constant", total_steps: int | None = None, warmup: int = 0, init_sigma: float = 1.0,
                 device=None, **kwargs):
        super().__init__(dim, lower, upper, **kwargs)
        self.starts = check_int("starts", starts, 1)
        self.lr = check_float("lr", lr)
        self.max_grad_norm = None if max_grad_norm is None else check_float("max_grad_norm", max_grad_norm)
        if schedule not in SCHEDULES:
            raise ValueError(f"schedule={schedule!r} is unknown; allowed: {list(SCHEDULES)}")
        self.schedule = schedule
        self.total_steps = None if total_steps is None else check_int("total_steps", total_steps, 1)
        self.warmup = check_int("warmup", warmup, 0)
        init = check_float("init_sigma", init_sigma, inclusive_low=True)
        noise = self.rng.standard_normal((self.n_problems, self.starts, self.dim)) * init * self.scale
        noise[:, 0] = 0.0  # start 0 is the given starting point
        self.X = self.project(self.x0[:, None] + noise)
        self.state = adam_init(self.X.shape)
        # Adam needs gradients: its population is its set of starts
        self.popsize = self.starts
        self._device = on_device(self, device, learned=np.ones(self.dim, bool))

    def ask(self):
        return self._device.x if self._device is not None else self.X.copy()

    def tell(self, X, losses, grads=None) -> None:
        lr = learning_rate(self.lr, self.generation, self.total_steps, self.schedule, self.warmup)
        if self._device is not None:
            self._device.adam_step(grads, np.isfinite(losses), lr, self.max_grad_norm, self.generation + 1)
            return
        self.X, self.state = projected_adam_step(self.X, grads, self.state, np.isfinite(losses)[..., None], lr,
                                                 self.scale, self.max_grad_norm, self.lower, self.upper,
                                                 self.limit_morphology_step)
