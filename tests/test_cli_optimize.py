"""`codesign optimize` writes result.json, history.csv and the Fig. 2 style figure, for every solver."""

import csv
import json
import shutil
import subprocess

import pytest

from experiments.cli import main


@pytest.mark.parametrize("solver", ["ga", "cmaes", "adam"])
def test_optimize_writes_three_outputs(tmp_path, solver):
    out = tmp_path / solver
    rc = main(["optimize", "--solver", solver, "--condition", "codesign", "--layout", "b", "--target=-0.15,0.10",
               "--budget", "generations=3", "--popsize", "6", "--horizon", "0.3", "--seed", "1", "--out", str(out),
               "--no-progress"])
    assert rc == 0
    result = json.loads((out / "result.json").read_text())
    assert result["arguments"]["solver"] == solver and len(result["best_x"]) == 1444
    assert 0 < result["metrics"]["final_error"] < 0.6 and len(result["link_lengths"]) == 2  # within the reach
    rows = list(csv.DictReader((out / "history.csv").open()))
    assert len(rows) == 3 and float(rows[-1]["best_loss"]) <= float(rows[0]["best_loss"])
    assert (out / "convergence.png").stat().st_size > 10_000


def test_optimize_control_condition_and_bad_target(tmp_path, capsys):
    assert main(["optimize", "--condition", "control", "--budget", "generations=2", "--popsize", "4",
                 "--horizon", "0.2", "--out", str(tmp_path / "c"), "--no-progress"]) == 0
    with pytest.raises(SystemExit):
        main(["optimize", "--target", "0.1", "--out", str(tmp_path / "bad")])
    assert "must be written X,Y" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("codesign") is None, reason="console script not installed")
def test_console_script_lists_commands():
    out = subprocess.run(["codesign", "--help"], capture_output=True, text=True, check=True).stdout
    for cmd in ("optimize", "reproduce", "validate"):
        assert cmd in out
