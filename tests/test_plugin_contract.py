"""The solver plug-in contract: the documented random-search solver runs as written; the base
class advances and records; bad options and stalled solvers fail clearly; entry points register."""

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import solvers
from solvers.problems import Sphere

DOCS = Path(__file__).resolve().parents[1] / "docs" / "solvers.md"


def _documented_solver_source() -> str:
    section = DOCS.read_text().split("## Adding a solver", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_documented_random_search_solver_runs_as_written():
    namespace = {}
    exec(compile(_documented_solver_source(), str(DOCS), "exec"), namespace)
    try:
        assert solvers.get_solver("random_search") is namespace["RandomSearch"]
        fn = Sphere(4)
        result = solvers.minimize(fn, "random_search", budget="rollouts=800", seed=0, popsize=16)
        assert len(result.history) == 50  # 800 rollouts / 16 per generation: the base advanced it
        assert [h["generation"] for h in result.history] == list(range(1, 51))
        assert result.best_loss < 0.05 * fn.evaluate(fn.x0()[None])[0]
        np.testing.assert_allclose(fn.evaluate(result.best_x[None])[0], result.best_loss)
        with pytest.raises(ValueError, match="'popsiz'.*did you mean 'popsize'"):
            solvers.minimize(fn, "random_search", budget=2, popsiz=8)
    finally:
        solvers.SOLVERS.pop("random_search", None)


def test_unknown_options_name_the_closest_valid_one():
    with pytest.raises(ValueError, match="'mutation_rat'.*did you mean 'mutation_rate'"):
        solvers.minimize(Sphere(3), "ga", budget=2, mutation_rat=0.2)
    with pytest.raises(ValueError, match="adam has no option 'lr_morph'"):
        solvers.minimize(Sphere(3), "adam", budget=2, lr_morph=0.2)


class _Empty(solvers.Solver):
    name = "empty"

    def ask(self):
        return np.zeros((self.n_problems, 0, self.dim))

    def tell(self, X, losses, grads=None):
        pass


def test_a_solver_that_asks_for_nothing_fails_instead_of_hanging():
    solvers.register("empty", _Empty)
    try:
        with pytest.raises(ValueError, match=r"ask\(\) returned shape \(1, 0, 3\)"):
            solvers.minimize(Sphere(3), "empty", budget="rollouts=10")
    finally:
        solvers.SOLVERS.pop("empty")


def test_a_gradient_solver_is_refused_without_gradients():
    s = solvers.Adam(3, -np.ones(3), np.ones(3))
    with pytest.raises(ValueError, match="needs gradients"):
        s.advance(s.ask(), np.zeros((1, 4)))


def test_an_installed_package_adds_a_solver_through_the_entry_point(tmp_path):
    (tmp_path / "thirdparty_search.py").write_text(textwrap.dedent("""
        import numpy as np
        from solvers import Solver

        class Walk(Solver):
            name = "walk"

            def ask(self):
                return self.project(self.best_x[:, None] + self.rng.standard_normal((self.n_problems, 4, self.dim)))

            def tell(self, X, losses, grads=None):
                pass
    """))
    dist = tmp_path / "thirdparty_search-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: thirdparty-search\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[diffcodesign.solvers]\nwalk = thirdparty_search:Walk\n")
    code = ("import solvers; from solvers.problems import Sphere; "
            "r = solvers.minimize(Sphere(2), 'walk', budget=3); print(len(r.history)); "
            "from experiments.cli import build_parser; build_parser().parse_args(['optimize', '--solver', 'walk'])")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.getcwd()])}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "3"
