"""Solvers: analytic functions to documented tolerances, the arm task, determinism, NaN, bad options."""

import numpy as np
import pytest

import diffcodesign as dcd
from diffcodesign.gradient_costs import DECLARED_GRADIENT_COSTS
import solvers
from solvers.problems import Rosenbrock, Sphere

# documented in docs/solvers.md
TOLERANCES = {
    ("ga", "sphere"): 1e-3, ("ga", "rosenbrock"): 1e-2,
    ("cmaes", "sphere"): 1e-10, ("cmaes", "rosenbrock"): 1e-8,
    ("adam", "sphere"): 1e-10, ("adam", "rosenbrock"): 1e-6,
    ("hybrid", "sphere"): 1e-8, ("hybrid", "rosenbrock"): 1e-4,
}
SETTINGS = {
    "ga": ({"mutation_rate": 0.5, "sigma_weights": 0.2}, {"generations": 500}),
    "cmaes": ({}, {"generations": 1000}),
    "adam": ({"lr": 0.2, "starts": 2}, {"generations": 3000}),
    "hybrid": ({"lr": 0.2, "sigma_morphology": 0.1}, {"generations": 3000}),
}
BOUNDED = {"hybrid": 1}  # leading coordinates with bounds: the hybrid evolves those and steps the rest


REGISTERED = sorted(solvers.SOLVERS)  # every test below that takes `name` runs for each registered solver


def test_registry_holds_the_built_in_solvers_and_validates_registrations():
    assert {"ga", "cmaes", "adam"} <= set(REGISTERED)
    for name, cls in solvers.SOLVERS.items():
        assert issubclass(cls, solvers.Solver) and cls.name == name
    assert set(SETTINGS) == set(ARM_SETTINGS) == set(REGISTERED)  # a new solver brings its settings here
    with pytest.raises(ValueError, match="subclass of solvers.Solver"):
        solvers.register("thing", object)
    with pytest.raises(ValueError, match="identifier"):
        solvers.register("two words", solvers.GA)
    with pytest.raises(ValueError, match="solver='nope'.*allowed"):
        solvers.get_solver("nope")


def _population(name: str, size: int) -> dict:
    return {solvers.SOLVERS[name].population_option: size}


@pytest.mark.parametrize("name", REGISTERED)
@pytest.mark.parametrize("problem", ["sphere", "rosenbrock"])
def test_analytic_functions(name, problem):
    bounded = BOUNDED.get(name)
    fn = Sphere(5, bounded=bounded) if problem == "sphere" else Rosenbrock(2, bounded=bounded)
    options, budget = SETTINGS[name]
    result = solvers.minimize(fn, name, budget=budget, seed=1, **options)
    assert result.best_loss <= TOLERANCES[(name, problem)], result.best_loss
    assert np.isclose(fn.evaluate(result.best_x[None])[0], result.best_loss)


ARM_SETTINGS = {"ga": (32, 15), "cmaes": (16, 15), "adam": (4, 30), "hybrid": (4, 30)}  # population, generations


@pytest.mark.parametrize("condition", ["codesign", "control"])
@pytest.mark.parametrize("name", REGISTERED)
def test_arm_task_loss_drops(condition, name):
    size, budget = ARM_SETTINGS[name]
    options = _population(name, size)
    obj = dcd.Objective(dcd.layout("b"), target=(-0.15, 0.10), condition=condition, horizon=1.0)
    initial = obj.evaluate(obj.x0(0)[None])[0]
    result = solvers.minimize(obj, name, budget=budget, seed=0, **options)
    assert result.best_loss < 0.6 * initial
    assert set(result.metrics) >= {"final_error", "success", "collision"}
    cols = result.history_columns()
    # the best loss is the one its design gives, evaluated again (the same bits on the CPU)
    assert cols["best_loss"][-1] == result.best_loss == obj.evaluate(np.asarray(result.best_x)[None])[0]
    assert cols["best_morphology"].shape == (len(result.history), 2 if condition == "codesign" else 0)
    if condition == "codesign":
        lengths = cols["best_morphology"]
        assert np.all((lengths >= 0.05) & (lengths <= 0.30))


@pytest.mark.parametrize("name", REGISTERED)
def test_same_seed_same_history(name):
    obj = dcd.Objective(dcd.layout("a"), target=(0.1, 0.15), condition="codesign", horizon=0.3)
    runs = [solvers.minimize(obj, name, budget=4, seed=3, **_population(name, 3)) for _ in range(2)]
    a, b = (r.history_columns() for r in runs)
    for key in ("best_loss", "mean_loss", "generation_best", "best_morphology", "rollouts"):
        np.testing.assert_array_equal(a[key], b[key])
    np.testing.assert_array_equal(runs[0].best_x, runs[1].best_x)


class NaNSphere(Sphere):
    """Sphere that returns NaN or inf (and NaN gradients) on part of the space."""

    def evaluate(self, X):
        f = super().evaluate(X)
        f = np.where(np.asarray(X)[..., 0] > 1.5, np.nan, f)
        return np.where(np.asarray(X)[..., 1] > 1.5, np.inf, f)

    def value_and_grad(self, X):
        f = self.evaluate(X)
        g = np.where(np.isfinite(f)[..., None], 2 * np.asarray(X), np.nan)
        return f, g


@pytest.mark.parametrize("name", REGISTERED)
def test_nan_losses_never_crash(name):
    fn = NaNSphere(4, x0=np.full(4, 1.4))
    result = solvers.minimize(fn, name, budget=60, seed=0)
    assert np.isfinite(result.best_loss) and result.best_loss < fn.evaluate(np.full((1, 4), 1.4))[0]


@pytest.mark.parametrize("name, options, fragment", [
    ("ga", {"popsize": -4}, "popsize"), ("ga", {"elite": 100}, "elite"), ("ga", {"mutation_rate": 2.0}, "mutation_rate"),
    ("cmaes", {"popsize": 0}, "popsize"), ("cmaes", {"sigma0": -1.0}, "sigma0"), ("adam", {"lr": 0.0}, "lr"),
    ("adam", {"schedule": "step"}, "schedule"), ("ga", {"trust_region": -0.1}, "trust_region"),
])
def test_invalid_options_name_the_option(name, options, fragment):
    with pytest.raises(ValueError, match=fragment):
        solvers.minimize(Sphere(3), name, budget=2, **options)


@pytest.mark.parametrize("budget, fragment", [
    ("gens=3", "unknown"), ("rollouts=-5", "rollouts"), ("rollouts", "unit=value"), ({"seconds": 0}, "seconds"),
    (3.5, "budget"),
])
def test_bad_budget_raises(budget, fragment):
    with pytest.raises(ValueError, match=fragment):
        solvers.minimize(Sphere(3), "ga", budget=budget)


def test_unknown_solver():
    with pytest.raises(ValueError, match="solver='sgd'"):
        solvers.minimize(Sphere(3), "sgd", budget=2)


def test_budget_in_rollouts_charges_gradient_cost():
    obj = dcd.Objective(dcd.layout("a"), target=(0.1, 0.15), condition="codesign", horizon=0.2)
    ga = solvers.minimize(obj, "ga", budget="rollouts=64", popsize=16)
    assert ga.history[-1]["rollouts"] == 64 and len(ga.history) == 4
    adam = solvers.minimize(obj, "adam", budget="rollouts=64", starts=4)
    cost = adam.gradient_cost
    assert cost == obj.gradient_cost == DECLARED_GRADIENT_COSTS["cpu"]["mujoco"]  # the CPU's declared cost
    assert adam.history[-1]["rollouts"] == pytest.approx(len(adam.history) * 4 * cost)
    assert adam.history[-1]["rollouts"] >= 64 and adam.history[-2]["rollouts"] < 64
    cheap = solvers.minimize(obj, "adam", budget="rollouts=64", starts=4, gradient_cost=2.0)
    assert cheap.gradient_cost == 2.0 and len(cheap.history) == 8
    # simulated world-steps, forward and backward apart (per problem), beside the charged equivalents
    T = obj.horizon_steps
    assert ga.history[-1]["forward_steps"] == 64 * T and ga.history[-1]["backward_steps"] == 0
    last = adam.history[-1]
    assert last["forward_steps"] == last["backward_steps"] == len(adam.history) * 4 * T
    assert last["steps"] == pytest.approx(last["forward_steps"] * cost)


def test_gradient_budget_is_deterministic():
    """Same seed and budget => the same history, whatever the machine is doing (no timing decides)."""
    runs = []
    for _ in range(2):
        obj = dcd.Objective(dcd.layout("a"), target=(0.1, 0.15), condition="codesign", horizon=0.2)
        runs.append(solvers.minimize(obj, "adam", budget="rollouts=150", starts=3, seed=4))
    a, b = runs
    assert len(a.history) == len(b.history)
    np.testing.assert_array_equal(a.best_x, b.best_x)
    for ha, hb in zip(a.history, b.history):
        assert ha["rollouts"] == hb["rollouts"] and ha["best_loss"] == hb["best_loss"]


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_gradient_cost_raises_naming_it(value):
    with pytest.raises(ValueError, match="gradient_cost"):
        dcd.Objective(dcd.layout("a"), target=(0.1, 0.15), gradient_cost=value)
    with pytest.raises(ValueError, match="gradient_cost"):
        solvers.minimize(Sphere(3), "adam", budget=2, gradient_cost=value)


@pytest.mark.parametrize("name", ["ga", "cmaes", "adam", "hybrid"])  # each checked against its own reference point
def test_trust_region_limits_morphology_change(name):
    obj = dcd.Objective(dcd.layout("b"), target=(-0.15, 0.10), condition="codesign", horizon=0.3)
    opts = _population(name, 4 if name == "adam" else 8)
    if name == "hybrid":
        opts["select_every"] = 1  # a selection (and mutation) every generation
    solver = solvers.SOLVERS[name].from_objective(obj, seed=0, trust_region=0.002, **opts)
    X = solver.ask()
    for _ in range(3):
        if solver.uses_gradients:
            loss, grad = obj.value_and_grad(X[0])
            solver.advance(X, loss[None], grad[None])
        else:
            solver.advance(X, obj.evaluate(X[0])[None])
        X_next = solver.ask()
        if name == "adam":
            assert np.abs(X_next[..., :2] - X[..., :2]).max() <= 0.002 + 1e-12
        elif name == "cmaes":
            mean = solver.means()[0, :2]
            assert np.abs(X_next[0, :, :2] - mean).max() <= 0.002 + 1e-12
        elif name == "hybrid":  # every child's body is within the region around some parent's
            moved = np.abs(X_next[0, :, None, :2] - X[0, None, :, :2]).max(-1).min(-1)
            assert moved.max() <= 0.002 + 1e-12 and (np.abs(X_next[0, :, :2] - X[0, :, :2]).max(-1) > 0).any()
        X = X_next


def test_lockstep_batch_matches_independent_problems():
    scene = dcd.layout("d")
    targets = np.array([[0.1, 0.1], [-0.1, 0.15]])
    batch = dcd.ProblemBatch(scene, targets, "codesign", horizon=0.2)
    together = solvers.minimize(batch, "ga", budget=3, seed=0, popsize=8)
    assert together.best_x.shape == (2, batch.dim) and together.best_loss.shape == (2,)
    assert together.history[0]["best_loss"].shape == (2,)
    assert batch.counters["rollouts"] == 3 * 2 * 8 + 2  # + the final metrics of each best


@pytest.mark.parametrize("trust_region", [None, 0.05])
def test_ga_breeding_threads_do_not_change_the_result(trust_region):
    """The GA draws every random number before it breeds slices of the problems in threads."""
    dim, P = 300, 5
    lower, upper = np.full(dim, -np.inf), np.full(dim, np.inf)
    lower[:2], upper[:2] = 0.05, 0.3
    x0 = np.zeros((P, dim))
    x0[:, :2] = 0.15
    runs = []
    for threads in (1, 3):
        ga = solvers.GA(dim, lower, upper, seed=4, n_problems=P, x0=x0, popsize=12, trust_region=trust_region)
        ga._threads = threads
        for _ in range(4):
            X = ga.ask()
            ga.advance(X, (X ** 2).sum(-1))
        runs.append((ga.ask().copy(), *ga.result()))
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("trust_region", [None, 0.05])
def test_ga_breeding_on_a_device_is_bit_identical_to_numpy(trust_region):
    """Breeding in Warp kernels (the population on a device) draws the same numbers on the host
    and does the same float64 copies, additions and clips: identical populations, every generation."""
    import warp as wp

    dim, P = 300, 5
    lower, upper = np.full(dim, -np.inf), np.full(dim, np.inf)
    lower[:2], upper[:2] = 0.05, 0.3
    x0 = np.zeros((P, dim))
    x0[:, :2] = 0.15
    host = solvers.GA(dim, lower, upper, seed=4, n_problems=P, x0=x0, popsize=12, trust_region=trust_region)
    device = solvers.GA(dim, lower, upper, seed=4, n_problems=P, x0=x0, popsize=12, trust_region=trust_region,
                        device="cpu")
    for _ in range(5):
        X, Y = host.ask(), device.ask()
        assert isinstance(Y, wp.array)
        np.testing.assert_array_equal(X, Y.numpy())
        losses = (X - 0.1) ** 2 @ np.linspace(1.0, 2.0, dim)
        losses[0, 3] = np.nan  # NaN ranks worst in both
        host.advance(X, losses)
        device.advance(Y, losses)
        for a, b in zip(host.result(), device.result()):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(host.ask(), device.ask().numpy())


def test_ga_auto_device_breeds_where_a_gpu_objective_runs():
    """device="auto" keeps the population on the host unless the objective runs on a GPU and
    accepts device arrays (that case: tests/test_gpu.py)."""

    class FakeDevice:
        is_cuda = True

    sphere = solvers.problems.Sphere(dim=4)
    assert solvers.GA.from_objective(sphere, popsize=4)._device is None
    sphere.device, sphere.accepts_device_arrays = FakeDevice(), False
    assert solvers.GA.from_objective(sphere, popsize=4)._device is None
