"""codesign study: the per-target table of reproduce runs and the judged tables built from it."""

import gzip
import json

import numpy as np
import pytest

from diffcodesign.settings import SimConfig
from experiments.cli import main
from experiments.reproduce import ReproduceArgs, run_reproduce
from experiments.study import COLUMNS, StudyArgs, export, load, markdown, run_study, tables

TINY = dict(layouts="a", spacing=0.15, generations=2, popsize=4, starts=2, sim=SimConfig(horizon=0.2), case_layout="")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    for solver in ("ga", "adam"):
        for seed in (0, 1):
            run_reproduce(ReproduceArgs(solver=solver, seed=seed, out=str(root / f"{solver}__equal-width__{seed}"),
                                        **TINY), log=lambda *_: None, make_report=False)
    return root


def test_the_table_holds_every_target_of_every_unit_and_is_byte_stable(runs, tmp_path):
    data = tmp_path / "study.csv.gz"
    n = export(runs, data)
    cols = load(data)
    targets = len(np.unique(np.stack([cols["target_x"], cols["target_y"]], 1), axis=0))
    assert n == len(cols["solver"]) == 2 * 2 * 2 * targets  # solvers x seeds x conditions x targets
    assert set(cols["solver"]) == {"ga", "adam"} and set(cols["seed"]) == {0, 1}
    assert np.all(np.isfinite(cols["mujoco_final_error"])) and np.all(cols["gradient_cost"][cols["solver"] == "adam"] == 4)
    first = data.read_bytes()
    export(runs, data)
    assert data.read_bytes() == first
    with gzip.open(data, "rt") as f:
        assert f.readline().strip().split(",") == list(COLUMNS)
    provenance = json.loads(data.with_suffix("").with_suffix(".json").read_text())
    assert len(provenance["runs"]) == 4 and all(r["environment"]["device_name"] for r in provenance["runs"])


def test_the_tables_judge_by_mujoco_and_correct_for_multiplicity(runs, tmp_path):
    data = tmp_path / "study.csv.gz"
    export(runs, data)
    record = tables(load(data))
    assert record["judge"] == "mujoco"
    assert len(record["cells"]) == 2 * 2 and len(record["codesign_delta"]) == 2
    assert len(record["gradient_versus_evolutionary"]) == 2  # adam against ga, both conditions
    for c in record["codesign_delta"] + record["gradient_versus_evolutionary"]:
        assert c["p"] <= c["p_holm"] <= 1 and c["ci95"][0] <= c["mean"] <= c["ci95"][1]
    cell = record["cells"][0]
    cols = load(data)
    keep = (cols["solver"] == cell["solver"]) & (cols["condition"] == cell["condition"])
    assert cell["mujoco_final_error"]["mean"] == pytest.approx(cols["mujoco_final_error"][keep].mean())


def test_the_command_writes_the_tables_and_refuses_a_missing_table(runs, tmp_path, capsys):
    data, out = tmp_path / "d.csv.gz", tmp_path / "out"
    assert main(["study", "--runs", str(runs), "--data", str(data), "--out", str(out)]) == 0
    assert "judged in MuJoCo" in (out / "study.md").read_text()
    assert main(["study", "--data", str(tmp_path / "none.csv.gz"), "--out", str(tmp_path / "o2")]) == 2
    assert "does not exist" in capsys.readouterr().err
    run_study(StudyArgs(data=str(data), out=str(tmp_path / "again")))
    assert (tmp_path / "again" / "study.md").read_text() == (out / "study.md").read_text()


def test_several_gradient_costs_give_a_break_even_table_and_leave_the_main_tables(runs, tmp_path):
    cheap = tmp_path / "cheap"
    for seed in (0, 1):
        run_reproduce(ReproduceArgs(solver="adam", seed=seed, gradient_cost=2.0, out=str(cheap / f"adam2__{seed}"),
                                    **TINY), log=lambda *_: None, make_report=False)
    one, both = tmp_path / "one.csv.gz", tmp_path / "both.csv.gz"
    export(runs, one)
    export([runs, cheap], both)
    single, several = tables(load(one)), tables(load(both), gradient_cost=4.0)
    assert "break_even" not in single and several["cells"] == single["cells"]
    rows = several["break_even"]
    assert len(rows) == 2 and all(r["costs"] == [2.0, 4.0] for r in rows)
    for r in rows:
        assert r["ci95"][0] <= r["break_even"] <= r["ci95"][1] or r["break_even"] in (0.0, np.inf)
    with pytest.raises(ValueError, match="gradient_cost=3"):
        tables(load(both), gradient_cost=3.0)


def test_a_cost_run_over_fewer_seeds_sets_the_break_even_seeds_and_files_read_as_one(runs, tmp_path):
    cheap = tmp_path / "cheap"
    run_reproduce(ReproduceArgs(solver="adam", seed=1, gradient_cost=2.0, out=str(cheap / "adam2__1"), **TINY),
                  log=lambda *_: None, make_report=False)
    main_runs, cost_runs, both = tmp_path / "main.csv.gz", tmp_path / "cost.csv.gz", tmp_path / "both.csv.gz"
    export(runs, main_runs)
    export(cheap, cost_runs)
    export([runs, cheap], both)
    as_one = load(f"{main_runs},{cost_runs}")
    assert all(np.array_equal(as_one[k], load(both)[k], equal_nan=as_one[k].dtype.kind == "f") for k in COLUMNS)
    record = tables(as_one, gradient_cost=4.0)
    assert record["cells"] == tables(load(main_runs))["cells"]  # the main tables: cost 4 alone, both seeds
    for row in record["break_even"]:
        assert row["seeds"] == 1 and row["gradient_solvers"] == ["adam"]
        cols = load(both)
        at = lambda solver, cost=None: cols["mujoco_final_error"][  # noqa: E731
            (cols["solver"] == solver) & (cols["seed"] == 1) & (cols["condition"] == row["condition"])
            & ((cols["gradient_cost"] == cost) if cost else True)]
        assert row["best_evolutionary"] == pytest.approx(at("ga").mean())  # seed 1 alone, as the cost-2 run
        assert row["best_gradient"] == pytest.approx([at("adam", 2.0).mean(), at("adam", 4.0).mean()])
    # against a baseline of more seeds: each cell over the seeds both ran (seed 1)
    against = tables(load(cost_runs), gradient_cost=2.0, baseline=load(main_runs))["against_baseline"]
    assert [(a["solver"], a["condition"]) for a in against] == [("adam", "codesign"), ("adam", "control")]
    cols = load(both)
    for a in against:
        pick = lambda cost: cols["mujoco_final_error"][(cols["solver"] == "adam") & (cols["seed"] == 1)  # noqa: E731
                                                       & (cols["condition"] == a["condition"])
                                                       & (cols["gradient_cost"] == cost)]
        assert a["mean"] == pytest.approx((pick(2.0) - pick(4.0)).mean())
    out = tmp_path / "out"
    run_study(StudyArgs(data=f"{main_runs},{cost_runs}", out=str(out)))
    assert "| 1 | adam |" in (out / "study.md").read_text()
    assert main(["study", "--data", f"{main_runs},{tmp_path / 'none.csv.gz'}", "--out", str(out)]) == 2
    assert main(["study", "--data", str(main_runs), "--baseline", str(tmp_path / "none.csv.gz"),
                 "--out", str(out)]) == 2


def test_ablations_are_compared_with_plain_codesign_and_a_baseline_cell_by_cell(runs, tmp_path):
    ablated = tmp_path / "ablated"
    for seed in (0, 1):
        run_reproduce(ReproduceArgs(solver="ga", seed=seed, ablations=("reg-length",), out=str(ablated / f"ga__{seed}"),
                                    **TINY), log=lambda *_: None, make_report=False)
    data, base = tmp_path / "ablated.csv.gz", tmp_path / "base.csv.gz"
    export(ablated, data)
    export(runs, base)
    record = tables(load(data), baseline=load(base))
    assert [(a["solver"], a["variant"]) for a in record["ablations"]] == [("ga", "codesign+reg-length")]
    assert {v["condition"] for v in tables(load(base))["gradient_versus_evolutionary"]} == {"control", "codesign"}
    # the plain conditions of the ablated runs are the runs of the baseline, bit for bit: no difference
    assert [(b["solver"], b["condition"]) for b in record["against_baseline"]] == [("ga", "codesign"), ("ga", "control")]
    assert all(b["mean"] == 0 and b["ci95"] == [0.0, 0.0] for b in record["against_baseline"])
    each = record["against_baseline_targets"]
    assert each["identical"] == each["targets"] > 0 and each["median"] == each["largest"] == 0 and each["over_1mm"] == 0
    text = markdown(record, "ablated.csv.gz", "base.csv.gz")
    assert "Co-design variants against plain co-design" in text and "The baseline: `base.csv.gz`" in text


def _synthetic(rows):
    """Study columns from (solver, layout, cost, seed, errors) rows, errors one a target."""
    out = {name: [] for name in COLUMNS}
    for solver, layout, cost, seed, errors in rows:
        for k, e in enumerate(errors):
            values = dict(solver=solver, protocol="equal-width", seed=seed, layout=layout, condition="control",
                          target_x=0.1 * k, target_y=0.0, gradient_cost=cost, l1=0.15, l2=0.12)
            for name in COLUMNS:
                out[name].append(values.get(name, e if name.endswith("final_error") else 0.0))
    cols = {k: np.array(v) for k, v in out.items()}
    for name in COLUMNS[5:]:
        cols[name] = cols[name].astype(np.float64)
    return cols


def test_a_cost_run_over_fewer_layouts_enters_the_break_even_of_its_layouts_only():
    rng = np.random.default_rng(0)
    rows = []
    for seed in (0, 1):
        for layout in ("a", "b"):
            rows.append(("ga", layout, 1.0, seed, 0.02 + 0.002 * rng.random(3)))
            for cost in (4.0, 8.0):
                rows.append(("adam", layout, cost, seed, 0.01 * cost / 4 + 0.002 * rng.random(3)))
        rows.append(("adam", "a", 2.0, seed, 0.005 + 0.002 * rng.random(3)))  # cost 2 in layout a alone
    record = tables(_synthetic(rows), gradient_cost=4.0)
    by_layout = {b["layout"]: b for b in record["break_even"]}
    assert by_layout["a"]["costs"] == [2.0, 4.0, 8.0] and by_layout["b"]["costs"] == [4.0, 8.0]
    assert len(by_layout["a"]["best_gradient"]) == 3 and by_layout["b"]["seeds"] == 2
    text = markdown(record, "synthetic.csv.gz")
    assert "at the gradient costs each row names" in text
    assert "| a | control | " in text and "2: " in text.split("| a | control |")[-1].split("\n")[0]
    shared = tables(_synthetic([r for r in rows if r[2] != 2.0]), gradient_cost=4.0)  # one set of costs: as before
    assert "at gradient costs 4, 8 forward" in markdown(shared, "synthetic.csv.gz")


def test_a_gradient_solver_over_fewer_seeds_is_compared_over_the_seeds_both_ran():
    """The evolutionary solvers over three seeds, Adam at this cost over two: each comparison pairs
    seeds 1 and 2 alone, and the table says so."""
    rng = np.random.default_rng(1)
    ga = {seed: 0.02 + 0.002 * rng.random(4) for seed in (0, 1, 2)}
    adam = {seed: 0.01 + 0.002 * rng.random(4) for seed in (1, 2)}
    rows = [("ga", "a", 1.0, s, e) for s, e in ga.items()] + [("adam", "a", 4.0, s, e) for s, e in adam.items()]
    record = tables(_synthetic(rows), gradient_cost=4.0)
    (versus,) = record["gradient_versus_evolutionary"]
    assert versus["seeds"] == 2
    assert versus["mean"] == pytest.approx(np.mean([adam[s] - ga[s] for s in (1, 2)]))
    assert "Each pairs the seeds both solvers ran: 2 seeds where one of them ran fewer than 3." in markdown(
        record, "synthetic.csv.gz")
    same = tables(_synthetic([r for r in rows if r[3] != 0]), gradient_cost=4.0)  # the same seeds: no sentence
    assert "Each pairs the seeds" not in markdown(same, "synthetic.csv.gz")
