"""Every command accepts every registered solver: a study sizes one it does not know through its
population keyword (or not at all), checks its options before any work, and a Ray worker's error
comes back as the worker's own line."""

import json

import numpy as np
import pytest

import solvers
from experiments.cli import main


class SelfSized(solvers.Solver):
    """A plug-in with neither popsize nor starts: it asks for 3 rows a problem, always."""

    name = "selfsized"

    def __init__(self, dim, lower, upper, *, step: float = 0.05, **kw):
        super().__init__(dim, lower, upper, **kw)
        self.step = step

    def ask(self):
        noise = self.rng.standard_normal((self.n_problems, 3, self.dim)) * self.scale * self.step
        return self.project(self.best_x[:, None] + noise)

    def tell(self, X, losses, grads=None):
        pass


class SignSGD(solvers.Solver):
    """A gradient plug-in sized by `starts`, with no population_option of its own."""

    name = "signsgd"
    uses_gradients = True

    def __init__(self, dim, lower, upper, *, starts: int = 2, lr: float = 1e-3, **kw):
        super().__init__(dim, lower, upper, **kw)
        self.starts, self.lr = starts, lr
        self.X = np.repeat(self.best_x[:, None], starts, axis=1)

    def ask(self):
        return self.X

    def tell(self, X, losses, grads=None):
        self.X = self.project(self.X - self.lr * self.scale * np.sign(grads))


@pytest.fixture
def plugins():
    solvers.register("selfsized", SelfSized)
    solvers.register("signsgd", SignSGD)
    yield
    solvers.SOLVERS.pop("selfsized")
    solvers.SOLVERS.pop("signsgd")


def test_a_study_sizes_a_solver_by_what_it_accepts(plugins):
    assert SelfSized.population_keyword() is None and SelfSized.study_options(32, 4) == {}
    assert SignSGD.population_keyword() == "starts" and SignSGD.study_options(32, 4) == {"starts": 4}
    assert solvers.GA.study_options(32, 4) == {"popsize": 32}
    assert solvers.Adam.study_options(32, 4) == {"starts": 4}
    assert solvers.SOLVERS["hybrid"].study_options(32, 4) == {"popsize": 4}


def test_compare_solvers_runs_plugins_beside_the_builtin_ones(plugins, tmp_path):
    targets = tmp_path / "t.csv"
    targets.write_text("0.15,0.12\n-0.10,0.18\n")
    out = tmp_path / "cmp"
    assert main(["compare-solvers", "--solvers", "ga,selfsized,signsgd", "--conditions", "control", "--layouts", "b",
                 "--targets", str(targets), "--rollouts", "12", "--popsize", "4", "--starts", "2", "--horizon", "0.2",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "compare.json").read_text())["summary"]
    assert sorted(s["solver"] for s in summary) == ["ga", "selfsized", "signsgd"]
    assert all(np.isfinite(s["final_error"]) for s in summary)


def test_reproduce_runs_a_plugin_that_sizes_itself(plugins, tmp_path):
    targets = tmp_path / "t.csv"
    targets.write_text("0.15,0.12\n")
    out = tmp_path / "rep"
    assert main(["reproduce", "--solver", "selfsized", "--layouts", "b", "--targets", str(targets), "--generations", "2",
                 "--popsize", "3", "--horizon", "0.2", "--case-layout", "", "--no-mujoco", "--no-progress",
                 "--out", str(out)]) == 0
    assert (out / "units" / "b__control.npz").exists() and (out / "report.md").exists()


class NoTrustRegion(solvers.Solver):
    """A plug-in whose constructor takes no trust_region (and no **kwargs)."""

    name = "notrust"

    def __init__(self, dim, lower, upper, *, seed=0, n_problems=1, x0=None, scale=None):
        super().__init__(dim, lower, upper, seed=seed, n_problems=n_problems, x0=x0, scale=scale)

    def ask(self):
        return self.best_x[:, None]

    def tell(self, X, losses, grads=None):
        pass


def test_an_option_a_plugin_lacks_fails_before_anything_is_written(tmp_path, capsys):
    solvers.register("notrust", NoTrustRegion)
    try:
        out = tmp_path / "rep"
        rc = main(["reproduce", "--solver", "notrust", "--layouts", "b", "--ablations", "trust-region",
                   "--generations", "1", "--no-mujoco", "--out", str(out)])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and not out.exists()
        assert len(err) == 1 and "notrust has no option 'trust_region'" in err[0]
    finally:
        solvers.SOLVERS.pop("notrust")


def test_sweep_plans_plugins_and_reports_a_workers_error_as_its_own_line(plugins):
    import ray

    from experiments.sweep import SweepArgs, _result_of, plan

    units = plan(SweepArgs(seeds="0", solvers=("selfsized", "signsgd"), layouts=("b",), quick=True,
                           out="/nonexistent/sweep"))
    assert {u.run.solver for u in units} == {"selfsized", "signsgd"}

    class FakeRay:
        exceptions = ray.exceptions

        @staticmethod
        def get(ref):
            raise ray.exceptions.RayTaskError("_unit_task", "Traceback ...\nValueError: bad", ValueError("lr=-1 must be > 0"))

    with pytest.raises(ValueError, match=r"^unit selfsized__equal-width__0/b__control: lr=-1 must be > 0$"):
        _result_of(FakeRay, None, units[0])
