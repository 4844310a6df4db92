"""`codesign sweep` on a real local Ray instance (2 CPU workers, tiny budgets): end to end, a
killed worker's unit retried, a rerun that skips finished units, units equal to the sequential
`reproduce` of the same units, and bad input refused before anything is written."""

import dataclasses
import json

import numpy as np
import pytest

from experiments.cli import main
from experiments.reproduce import ReproduceArgs, run_reproduce
from experiments.sweep import KILL_ONCE_ENV, SweepArgs, run_sweep, seed_list
from diffcodesign.settings import SimConfig

TINY = dict(layouts=("a",), quick=True, generations=2, popsize=4, spacing=0.15, sim=SimConfig(horizon=0.3), verify_mujoco=False,
            progress=False)
TIMING = ("seconds", "optimisation_seconds", "objective_seconds", "history_seconds")


def test_seed_lists():
    assert seed_list("0-4") == (0, 1, 2, 3, 4)
    assert seed_list("0,2,5") == (0, 2, 5) and seed_list("0-1,7") == (0, 1, 7)
    for bad in ("", "3-1", "x", "1-2-3", "-1"):
        with pytest.raises(ValueError, match="seeds"):
            seed_list(bad)


def test_sweep_end_to_end_with_a_killed_worker_a_rerun_and_the_sequential_equivalent(tmp_path, monkeypatch):
    out = tmp_path / "sweep"
    marker = tmp_path / "killed.txt"
    victim = "ga__equal-width__1/a__codesign"
    monkeypatch.setenv(KILL_ONCE_ENV, f"{marker}:{victim}")
    args = SweepArgs(seeds="0-1", solvers=("ga", "adam"), out=str(out), **TINY)
    lines = []
    run_sweep(args, log=lines.append)
    assert marker.exists()  # the worker running the victim died once, mid-unit ...
    run_record = json.loads((out / "sweep_run.json").read_text())
    assert run_record["units"] == run_record["ran"] == 2 * 2 * 2  # ... and Ray retried it: every unit is there
    report = json.loads((out / "study.json").read_text())
    assert report["judge"] == "warp"  # TINY skips the MuJoCo replay
    assert len(report["cells"]) == 2 * 2 and len(report["codesign_delta"]) == 2
    assert all(c["seeds"] == 2 for c in report["cells"])
    assert "Co-design Delta under each solver" in (out / "study.md").read_text()
    # a rerun skips every finished unit
    monkeypatch.delenv(KILL_ONCE_ENV)
    run_sweep(args, log=lines.append)
    assert json.loads((out / "sweep_run.json").read_text())["ran"] == 0
    # the retried unit equals the sequential reproduce of the same unit, bit for bit
    seq = run_reproduce(ReproduceArgs(solver="ga", seed=1, case_layout="", out=str(tmp_path / "seq"),
                                      **{k: v for k, v in TINY.items() if k != "progress"}), log=lambda *_: None,
                        make_report=False)
    with np.load(out / "runs" / "ga__equal-width__1" / "units" / "a__codesign.npz") as a, \
            np.load(seq / "units" / "a__codesign.npz") as b:
        for key in a.files:
            if key not in TIMING:
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    # another configuration in the same folder is refused
    with pytest.raises(ValueError, match="another configuration"):
        run_sweep(dataclasses.replace(args, generations=3))


@pytest.mark.parametrize("argv", [["--seeds", "3-1"], ["--solvers", "ga,sgd"], ["--protocols", "fair"],
                                  ["--layouts", "q"], ["--address", "127.0.0.1:1"]])
def test_bad_sweep_input_is_one_line_and_writes_nothing(tmp_path, capsys, argv):
    out = tmp_path / "sweep"
    assert main(["sweep", *argv, "--quick", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("codesign sweep: error: ")
    assert not out.exists()
