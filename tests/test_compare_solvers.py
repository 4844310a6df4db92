"""`codesign compare-solvers` at a tiny budget: equal budgets, tables, figure."""

import json

from experiments.compare_solvers import CompareArgs, run_compare


def test_compare_solvers_tiny(tmp_path):
    out = run_compare(CompareArgs(layout="a", rollouts=60, popsize=6, starts=2, horizon=0.2, out=str(tmp_path)),
                      log=lambda *_: None)
    record = json.loads((out / "compare.json").read_text())
    runs = record["runs"]
    assert set(runs) == {"ga", "cmaes", "adam"}
    for name, run in runs.items():
        assert run["rollouts"][-1] >= 60 and run["rollouts"][-2] < 60, name  # each stops once the budget is spent
    assert runs["adam"]["gradient_cost"] >= 1.0
    n_targets = len(record["targets"])
    assert sum(record["wins"]["equal_rollouts"].values()) == n_targets == len(record["table"])
    assert (out / "loss_vs_budget.png").stat().st_size > 10_000
    assert "Wins at equal rollouts" in (out / "compare.md").read_text()
