"""The ask/tell protocol every solver implements, over a flat design vector, for P problems in lockstep.

A solver never sees the simulator: only ``dim``, ``lower``, ``upper`` (and optionally an
initial point ``x0`` and per-coordinate ``scale``). It minimises.

A subclass implements two methods:
- ``ask(self) -> X`` of shape (P, n, dim), the candidates to evaluate next;
- ``tell(self, X, losses, grads=None)``: X as asked, losses (P, n) with every NaN/inf already
  turned into +inf (worst), grads (P, n, dim) with non-finite entries zeroed (gradient solvers).
The driver calls ``advance(X, losses, grads)``, which checks the shapes, records the best
design, calls ``tell`` and advances ``generation``: a subclass does none of these itself.
"""

from __future__ import annotations

import difflib
import inspect
import math

import numpy as np

from .protocol import optional


def plain(value) -> str:
    """A value as a message shows it: NumPy scalars as plain numbers (1.0, not np.float64(1.0))."""
    if isinstance(value, np.generic):
        value = value.item()
    return repr(value)


def check_int(name: str, value, low: int, high: int | None = None) -> int:
    rng = f">= {low}" if high is None else f"in [{low}, {high}]"
    try:
        integral = not isinstance(value, bool) and float(value).is_integer()
    except (TypeError, ValueError, OverflowError):
        integral = False
    if not integral:
        raise ValueError(f"{name}={plain(value)} must be an integer {rng}")
    v = int(value)
    if v < low or (high is not None and v > high):
        raise ValueError(f"{name}={plain(value)} must be {rng}")
    return v


def check_float(name: str, value, low: float = 0.0, high: float = math.inf, inclusive_low: bool = False) -> float:
    interval = f"{'[' if inclusive_low else '('}{low}, {high}]"
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={plain(value)} must be a number in {interval}") from None
    ok = math.isfinite(v) and (v >= low if inclusive_low else v > low) and v <= high
    if not ok:
        raise ValueError(f"{name}={plain(value)} must be in {interval}")
    return v


def auto_device(objective, options: dict) -> dict:
    """options with device="auto" (the default) resolved: the objective's device where it is a GPU
    and the objective accepts device arrays (``accepts_device_arrays``), else None (the host)."""
    options = dict(options)
    if options.get("device", "auto") == "auto":
        device = optional(objective, "device")
        options["device"] = device if optional(objective, "accepts_device_arrays") and \
            getattr(device, "is_cuda", False) else None
    return options


def on_device(solver: "Solver", device, learned: np.ndarray):
    """The device copy of a gradient solver's population (solver.X) for `device`, or None for the
    host ("auto" without an objective, None). Warp is imported only here."""
    if device is None or device == "auto":
        return None
    from .device_updates import DevicePopulation

    return DevicePopulation(solver.X, solver.scale, solver.lower, solver.upper, solver.bounded, learned,
                            solver.trust_region, device)


def _is_device_array(a) -> bool:
    return hasattr(a, "device") and hasattr(a, "numpy") and not isinstance(a, np.ndarray)


def sanitize(losses) -> np.ndarray:
    """NaN/inf/-inf losses become +inf: they rank as worst and never crash a solver."""
    losses = np.asarray(losses, dtype=np.float64)
    return np.where(np.isfinite(losses), losses, np.inf)


class Solver:
    """Base class: bounds, seeding, best-so-far tracking and the morphology trust region.

    trust_region: largest change per generation/step of the bounded coordinates (those with
    finite bounds: the morphology), in their own units; None disables it.
    """

    name = "base"
    uses_gradients = False
    # the option that sets how many rows ask() returns per problem; None: the solver sizes itself
    population_option: str | None = "popsize"

    def __init__(self, dim: int, lower, upper, *, seed: int = 0, n_problems: int = 1, x0=None, scale=None,
                 trust_region: float | None = None):
        self.dim = check_int("dim", dim, 1)
        self.n_problems = check_int("n_problems", n_problems, 1)
        self.seed = check_int("seed", seed, 0)
        self.lower = np.broadcast_to(np.asarray(lower, np.float64), (self.dim,)).copy()
        self.upper = np.broadcast_to(np.asarray(upper, np.float64), (self.dim,)).copy()
        if np.any(np.isnan(self.lower)) or np.any(np.isnan(self.upper)) or np.any(self.lower > self.upper):
            raise ValueError("lower/upper must be non-NaN with lower <= upper")
        self.bounded = np.isfinite(self.lower) & np.isfinite(self.upper)
        if scale is None:
            scale = np.where(self.bounded, 0.1 * (self.upper - self.lower), 1.0)
        self.scale = np.broadcast_to(np.asarray(scale, np.float64), (self.dim,)).copy()
        if np.any(~np.isfinite(self.scale)) or np.any(self.scale <= 0):
            raise ValueError("scale must be finite and > 0 for every coordinate")
        if x0 is None:
            x0 = np.zeros(self.dim)
            x0[self.bounded] = 0.5 * (self.lower[self.bounded] + self.upper[self.bounded])
        x0 = np.asarray(x0, np.float64)
        self.x0 = np.broadcast_to(x0, (self.n_problems, self.dim)).copy()
        if not np.all(np.isfinite(self.x0)):
            raise ValueError("x0 must be finite")
        self.trust_region = None if trust_region is None else check_float("trust_region", trust_region)
        self.rng = np.random.default_rng(self.seed)
        self.best_x = self.project(self.x0.copy())
        self.best_loss = np.full(self.n_problems, np.inf)
        self.generation = 0

    @classmethod
    def option_names(cls) -> list[str]:
        """The keyword options the solver's constructors (its own and its bases') accept."""
        names = []
        for klass in cls.__mro__:
            init = klass.__dict__.get("__init__")
            if init is None:
                continue
            params = inspect.signature(init).parameters.values()
            names += [p.name for p in params if p.kind == p.KEYWORD_ONLY and p.name not in names]
            if not any(p.kind == p.VAR_KEYWORD for p in params):
                break
        return names

    @classmethod
    def population_keyword(cls) -> str | None:
        """The option a study sizes this solver with: ``population_option`` where the constructor
        accepts it, else the first of ``starts`` and ``popsize`` it accepts, else None (the study
        passes no size and the solver keeps its own)."""
        accepted = cls.option_names()
        return next((name for name in (cls.population_option, "starts", "popsize") if name in accepted), None)

    @classmethod
    def study_options(cls, popsize: int, starts: int) -> dict:
        """The size a study gives the solver: `starts` rows a problem for a gradient solver,
        `popsize` for another, under its population keyword; {} when it has none."""
        keyword = cls.population_keyword()
        return {} if keyword is None else {keyword: starts if cls.uses_gradients else popsize}

    @classmethod
    def check_options(cls, options: dict) -> None:
        """ValueError naming an unknown option and the closest valid one."""
        valid = [n for n in cls.option_names() if n not in ("seed", "n_problems", "x0", "scale")]
        for name in options:
            if name not in valid:
                close = difflib.get_close_matches(name, valid, n=1)
                hint = f"did you mean {close[0]!r}? " if close else ""
                raise ValueError(f"{cls.name} has no option {name!r}; {hint}options: {sorted(valid)}")

    @classmethod
    def from_objective(cls, objective, *, seed: int = 0, **options) -> "Solver":
        """Build from anything with dim/lower/upper (and the optional x0(seed), scale, n_problems of
        protocol.py)."""
        cls.check_options(options)
        if "device" in cls.option_names():  # device="auto": where the objective runs, if a GPU
            options = auto_device(objective, options)
        x0 = optional(objective, "x0")
        return cls(objective.dim, objective.lower, objective.upper, seed=seed,
                   n_problems=optional(objective, "n_problems") or 1, x0=None if x0 is None else x0(seed),
                   scale=optional(objective, "scale"), **options)

    # ---- helpers shared by the solvers --------------------------------------------------
    def project(self, X: np.ndarray, inplace: bool = False) -> np.ndarray:
        """Clip onto the box; only the bounded coordinates are touched (fast for ~1400-dim designs)."""
        X = X if inplace else np.array(X, dtype=np.float64, copy=True)
        cols = np.flatnonzero(np.isfinite(self.lower) | np.isfinite(self.upper))
        if cols.size:
            X[..., cols] = np.clip(X[..., cols], self.lower[cols], self.upper[cols])
        return X

    def limit_morphology_step(self, X: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Clip the bounded coordinates of X to reference +- trust_region (broadcast over rows)."""
        if self.trust_region is None:
            return X
        lo = np.where(self.bounded, reference - self.trust_region, -np.inf)
        hi = np.where(self.bounded, reference + self.trust_region, np.inf)
        return np.clip(X, lo, hi)

    def rows(self, X, idx: np.ndarray) -> np.ndarray:
        """X[p, idx[p]] for every problem p, as a (P, dim) numpy array (gathered on the device
        for a solver whose population lives there, ``self._device``)."""
        device = getattr(self, "_device", None)
        if device is not None:
            return device.rows(idx)
        return np.asarray(X)[np.arange(self.n_problems), idx]

    def _record_best(self, X, losses: np.ndarray) -> None:
        idx = np.argmin(losses, axis=1)
        gen_best = losses[np.arange(self.n_problems), idx]
        better = gen_best < self.best_loss
        if better.any():
            self.best_x[better] = self.rows(X, idx)[better]
        self.best_loss = np.where(better, gen_best, self.best_loss)

    def _check_tell(self, X, losses, grads=None):
        losses = sanitize(losses)
        shape = tuple(X.shape)
        if losses.shape != shape[:2]:
            raise ValueError(f"losses has shape {losses.shape}; expected {shape[:2]}")
        if grads is not None:
            if _is_device_array(grads):  # stays on its device; the device update zeroes non-finite entries
                if tuple(grads.shape) != shape:
                    raise ValueError(f"grads has shape {tuple(grads.shape)}; expected {shape}")
                return losses, grads
            grads = np.asarray(grads, np.float64)
            if grads.shape != shape:
                raise ValueError(f"grads has shape {grads.shape}; expected {shape}")
            grads = np.where(np.isfinite(grads), grads, 0.0)
        return losses, grads

    # ---- the protocol -------------------------------------------------------------------
    def advance(self, X, losses, grads=None) -> None:
        """One generation's bookkeeping around ``tell``: X as asked, losses (P, n) (+ grads)."""
        shape = tuple(X.shape)
        if len(shape) != 3 or shape[0] != self.n_problems or shape[2] != self.dim or shape[1] < 1:
            raise ValueError(f"{type(self).__name__}.ask() returned shape {shape}; expected "
                             f"(n_problems={self.n_problems}, n >= 1, dim={self.dim})")
        if self.uses_gradients and grads is None:
            raise ValueError(f"{self.name} needs gradients: pass grads from objective.value_and_grad")
        losses, grads = self._check_tell(X, losses, grads)
        self._record_best(X, losses)
        self.tell(X, losses, grads)
        self.generation += 1

    def ask(self) -> np.ndarray:
        raise NotImplementedError

    def tell(self, X, losses: np.ndarray, grads: np.ndarray | None = None) -> None:
        raise NotImplementedError

    def stop(self) -> bool:
        """True when the solver's own convergence criterion is met (budgets are the driver's job)."""
        return False

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """Best design (P, dim) and its loss (P,) seen so far."""
        return self.best_x.copy(), self.best_loss.copy()
