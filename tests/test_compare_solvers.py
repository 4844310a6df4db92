"""`codesign compare-solvers` at a tiny budget: equal budgets, the JSON rows, paired statistics."""

import json

import numpy as np
import pytest

from experiments.compare_solvers import CompareArgs, run_compare
from experiments.paired_statistics import mean_and_ci, wilcoxon_signed_rank
from diffcodesign.settings import SimConfig


def test_compare_solvers_over_layouts_and_conditions(tmp_path):
    path = tmp_path / "rows.json"
    args = CompareArgs(layouts=("a", "b"), conditions=("codesign", "control"), rollouts=40, popsize=4, starts=2,
                       sim=SimConfig(horizon=0.2), out=str(tmp_path / "out"), json=str(path))
    out = run_compare(args, log=lambda *_: None)
    record = json.loads(path.read_text())
    assert record["solvers"] == ["ga", "cmaes", "adam", "hybrid"]
    assert record["budget"]["rollouts"] == 40 and record["budget"]["world_steps"] == 40 * 20
    rows = record["rows"]
    n_targets = {lay: sum(1 for r in rows if r["layout"] == lay and r["solver"] == "ga" and r["condition"] == "control")
                 for lay in "ab"}
    assert len(rows) == 4 * 2 * sum(n_targets.values())  # solver x condition x target, both layouts
    for r in rows:
        assert set(r) >= {"solver", "layout", "condition", "target", "best_loss", "final_error", "world_steps",
                          "seconds"}
        assert len(r["target"]) == 2 and np.isfinite(r["best_loss"]) and r["seconds"] > 0
        # each solver stops once its charged budget is spent, and not a generation later
        assert 40 * 20 <= r["world_steps"] < 2 * 40 * 20, r
    assert len(record["paired"]) == 2 * 2 * 6  # layouts x conditions x pairs of 4 solvers
    assert {d["solver"] for d in record["codesign_delta"]} == {"ga", "cmaes", "adam", "hybrid"}
    for name in ("loss_vs_world_steps.png", "loss_vs_wall_clock.png"):
        assert (out / name).stat().st_size > 10_000
    assert "Co-design Delta" in (out / "compare.md").read_text()


def test_compare_solvers_refuses_bad_names_before_writing(tmp_path):
    for bad in ({"layouts": ("z",)}, {"conditions": ("both",)}, {"solvers": ("sgd",)}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            run_compare(CompareArgs(out=str(tmp_path / "x"), **bad), log=lambda *_: None)
    assert not (tmp_path / "x").exists()


def test_signed_rank_exact_and_normal():
    assert wilcoxon_signed_rank([1, 2, 3, 4, 5])["p"] == pytest.approx(2 / 32)  # all 5 positive: 2 x 2^-5
    assert wilcoxon_signed_rank([-1, 2, -3, 4])["p"] == pytest.approx(14 / 16)  # W+ = 6: P(W+ >= 6) = 7/16, twice
    r = wilcoxon_signed_rank(np.r_[np.arange(1, 31), -0.5])  # 31 values: the normal approximation
    assert r["method"] == "normal" and r["p"] < 1e-5
    assert np.isnan(wilcoxon_signed_rank([0, 0])["p"])  # no non-zero difference: no test
    tied = wilcoxon_signed_rank([1, 1, 1, -1, 2, 2])
    assert tied["method"] == "normal" and 0 < tied["p"] < 1


def test_bootstrap_ci_brackets_the_mean_and_is_seeded():
    d = np.random.default_rng(0).normal(0.3, 1.0, 200)
    mean, low, high = mean_and_ci(d, seed=1)
    assert low < mean < high and high - low == pytest.approx(2 * 1.96 / np.sqrt(200), rel=0.2)
    assert mean_and_ci(d, seed=1) == (mean, low, high)
