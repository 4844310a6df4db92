"""codesign tune: equal tuning with Optuna on targets the study never evaluates; the tuned-settings
file that reproduce and sweep read."""

import json

import numpy as np
import pytest

import diffcodesign as dcd
from diffcodesign.settings import SimConfig
from experiments.cli import main
from experiments.reproduce import ReproduceArgs, _config_record, solver_options
from experiments.sweep import SweepArgs, plan
from experiments.tune import TuneArgs, run_tune, search_space, tuning_targets
from experiments.tuned_settings import load_tuned, read_tuned, tuned_files

TINY = dict(layouts=("a",), targets_per_layout=1, generations=2, popsize=8, sim=SimConfig(horizon=0.2))


def _trials(path):
    """What decides a file: every trial's options and scores (not its wall-clock seconds)."""
    record = json.loads(path.read_text())
    return record["options"], [(t["options"], t["score"], t["per_problem"]) for t in record["trials"]]


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    out = tmp_path_factory.mktemp("tuned")
    run_tune(TuneArgs(solvers=("ga", "adam"), trials=3, out=str(out), **TINY), log=lambda *_: None)
    return out


@pytest.mark.parametrize("layout", "abcde")
def test_tuning_targets_are_feasible_seeded_and_off_both_evaluation_grids(layout):
    scene = dcd.layout(layout)
    targets = tuning_targets(layout, 8, seed=0)
    assert targets.shape == (8, 2) and np.array_equal(targets, tuning_targets(layout, 8, seed=0))
    assert not np.array_equal(targets, tuning_targets(layout, 8, seed=1))
    assert np.all(scene.signed_distance(targets) >= 0.02 + dcd.Morphology().link_radius)
    for spacing in (0.10, 0.05):
        grid = dcd.target_grid(scene, spacing=spacing)
        assert np.linalg.norm(targets[:, None] - grid[None], axis=-1).min() > 0.03


def test_every_solver_gets_the_same_trials_and_trial_zero_is_its_defaults(tuned):
    for solver, population in (("ga", 8), ("adam", 2)):
        record = read_tuned(tuned / f"{solver}.json")
        assert record["complete"] and len(record["trials"]) == 3 and record["tuning"]["trials"] == 3
        assert record["trials"][0]["options"] == record["default_options"]
        assert record["default_options"][next(iter(search_space(solver, population)))] == population
        best = min(record["trials"], key=lambda t: t["score"])
        assert record["options"] == best["options"] and record["score"] == best["score"] <= record["default_score"]
        assert record["tuning"]["budget_rollouts_per_target"] == 2 * 8 and record["tuning"]["library"].startswith("optuna")
        assert len({json.dumps(t["options"], sort_keys=True) for t in record["trials"]}) == 3


def test_an_interrupted_tuning_resumes_to_the_file_an_uninterrupted_one_writes(tuned, tmp_path):
    def interrupt_at_the_second_trial(line):
        if "trial 2/" in line:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_tune(TuneArgs(solvers=("adam",), trials=3, out=str(tmp_path), **TINY), log=interrupt_at_the_second_trial)
    with pytest.raises(ValueError, match="2 of 3 trials"):
        load_tuned(tmp_path / "adam.json", "adam")
    run_tune(TuneArgs(solvers=("adam",), trials=3, out=str(tmp_path), **TINY), log=lambda *_: None)
    assert _trials(tmp_path / "adam.json") == _trials(tuned / "adam.json")
    with pytest.raises(ValueError, match="another tuning"):
        run_tune(TuneArgs(solvers=("adam",), trials=3, out=str(tmp_path), **{**TINY, "targets_per_layout": 2}))


def test_reproduce_runs_the_tuned_options_and_records_them(tuned):
    args = ReproduceArgs(solver="adam", tuned=str(tuned / "adam.json"), quick=True, out="unused").resolved()
    options = load_tuned(tuned / "adam.json", "adam")
    assert solver_options(args, "control") == options
    assert _config_record(args)["solver_settings"] == options and "tuned" not in _config_record(args)
    plain = ReproduceArgs(solver="adam", quick=True, out="unused").resolved()
    assert "solver_settings" not in _config_record(plain) and solver_options(plain, "control") == {"starts": 4}


def test_a_file_for_another_solver_or_not_a_tuned_file_is_refused(tuned, tmp_path, capsys):
    with pytest.raises(ValueError, match="for solver 'ga', not 'adam'"):
        ReproduceArgs(solver="adam", tuned=str(tuned / "ga.json"), out="unused").resolved()
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ValueError, match="not a tuned-settings file"):
        load_tuned(bad, "ga")
    broken = json.loads((tuned / "ga.json").read_text())
    broken["options"]["mutation_rat"] = 0.1
    bad.write_text(json.dumps(broken))
    with pytest.raises(ValueError, match="did you mean 'mutation_rate'"):
        load_tuned(bad, "ga")
    assert main(["reproduce", "--solver", "adam", "--tuned", str(tuned / "ga.json"), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not 'adam'" in err and not (tmp_path / "r").exists()
    assert main(["tune", "--solvers", "ga,nope", "--out", str(tmp_path / "t")]) == 2
    assert "nope" in capsys.readouterr().err and not (tmp_path / "t").exists()
    assert main(["tune", "--trials", "0", "--out", str(tmp_path / "t")]) == 2
    assert "trials=0" in capsys.readouterr().err


def test_a_sweep_takes_one_tuned_file_for_each_solver(tuned, tmp_path):
    ga, adam = str(tuned / "ga.json"), str(tuned / "adam.json")
    assert tuned_files([ga, adam], ("ga", "adam")) == {"ga": ga, "adam": adam}
    with pytest.raises(ValueError, match="no tuned settings for \\['adam'\\]"):
        tuned_files([ga], ("ga", "adam"))
    with pytest.raises(ValueError, match="not among"):
        tuned_files([ga, adam], ("adam",))
    with pytest.raises(ValueError, match="two tuned-settings files"):
        tuned_files([ga, ga, adam], ("ga", "adam"))
    units = plan(SweepArgs(seeds="0", solvers=("ga", "adam"), layouts=("a",), quick=True, tuned=(ga, adam),
                           out=str(tmp_path / "sweep")))
    by_solver = {u.run.solver: u.run.solver_settings for u in units}
    assert by_solver == {"ga": load_tuned(ga, "ga"), "adam": load_tuned(adam, "adam")}
