"""`codesign reproduce` on tiny configurations: every output exists and is sound; kill-and-resume."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from experiments.reproduce import ReproduceArgs, finished_unit_files, load_units, plan_units, run_reproduce

TINY = dict(layouts="ab", spacing=0.15, generations=3, popsize=6, horizon=0.3)


def test_tiny_reproduce_writes_every_figure_and_table(tmp_path):
    args = ReproduceArgs(**TINY, ablations=("trust-region", "multi-target", "reg-length", "reg-inertia"),
                         out=str(tmp_path / "run"))
    out = run_reproduce(args, log=lambda *_: None)
    figs = ["fig_layouts", "fig2_single_target", "fig3_delta_maps", "fig4_histograms", "fig5_sectors", "fig5b_rings", "fig_ecdf",
            "fig_win_rates", "fig_convergence", "fig_case_studies", "fig_mujoco_verification", "fig_ablations"]
    for name in figs:
        for ext in ("png", "pdf"):
            assert (out / "figures" / f"{name}.{ext}").stat().st_size > 5_000, name
    report = (out / "report.md").read_text()
    assert all(f"figures/{name}.png" in report for name in figs)
    rows = json.loads((out / "summary.json").read_text())["rows"]
    assert [r["layout"] for r in rows] == ["a", "b"]
    assert (out / "summary.csv").read_text().count("\n") == 3
    assert "| a |" in (out / "summary.md").read_text()
    units = load_units(out)
    assert len(units) == len(plan_units(args.resolved())) == 2 * 6 + 2
    for key, u in units.items():
        P = len(u["targets"])
        assert u["best_x"].shape[0] == P and u["history_best"].shape == (3, P)
        assert u["ee"].shape == (P, 31, 2) and u["mujoco_ee"].shape == (P, 31, 2)
        for k in ("warp_final_error", "warp_success", "mujoco_final_error", "mujoco_contact_steps"):
            assert u[k].shape == (P,) and np.all(np.isfinite(u[k])), (key, k)
        assert np.all(np.diff(u["history_best"], axis=0) <= 0)
    # without contacts in play the MuJoCo replay reproduces the Warp rollout
    for key, u in units.items():
        free = u["mujoco_contact_steps"] == 0
        np.testing.assert_allclose(u["mujoco_final_error"][free], u["warp_final_error"][free], atol=1e-4)


def test_rerun_skips_done_units_and_refuses_other_config(tmp_path):
    args = ReproduceArgs(**TINY, verify_mujoco=False, case_layout="", out=str(tmp_path / "run"))
    run_reproduce(args, log=lambda *_: None, make_report=False)
    lines = []
    run_reproduce(args, log=lines.append, make_report=False)
    assert len(lines) == 4 and all("skipped" in line for line in lines)
    with pytest.raises(ValueError, match="another configuration"):
        run_reproduce(ReproduceArgs(**{**TINY, "generations": 4}, verify_mujoco=False, case_layout="",
                                    out=str(tmp_path / "run")), make_report=False)


def test_kill_and_resume_equals_uninterrupted(tmp_path):
    cfg = dict(layouts="ab", spacing=0.15, generations=40, popsize=16, horizon=0.5)
    killed = tmp_path / "killed"
    cmd = [sys.executable, "-m", "experiments.cli", "reproduce", "--layouts", "ab", "--spacing", "0.15",
           "--generations", "40", "--popsize", "16", "--horizon", "0.5", "--no-mujoco", "--case-layout", "",
           "--out", str(killed)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            cwd=Path(__file__).resolve().parents[1])
    deadline = time.time() + 240
    while time.time() < deadline and not finished_unit_files(killed):
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = [p.name for p in finished_unit_files(killed)]
    assert 1 <= len(done_before) < 4, done_before
    mtimes = {n: os.path.getmtime(killed / "units" / n) for n in done_before}
    args = dict(**cfg, verify_mujoco=False, case_layout="")
    run_reproduce(ReproduceArgs(**args, out=str(killed)), log=lambda *_: None, make_report=False)
    assert all(os.path.getmtime(killed / "units" / n) == t for n, t in mtimes.items())  # not recomputed
    clean = run_reproduce(ReproduceArgs(**args, out=str(tmp_path / "clean")), log=lambda *_: None, make_report=False)
    resumed, uninterrupted = load_units(killed), load_units(clean)
    assert resumed.keys() == uninterrupted.keys() and len(resumed) == 4
    for key in resumed:
        for name, value in uninterrupted[key].items():
            if not name.endswith("seconds"):  # wall-clock timings
                np.testing.assert_array_equal(resumed[key][name], value, err_msg=f"{key}/{name}")


def test_replays_beside_the_next_units_give_the_inline_numbers(tmp_path, monkeypatch):
    # what a GPU run does: each unit's MuJoCo replay in a worker interpreter while the next optimises
    from experiments import reproduce

    tiny = dict(TINY, layouts="a", case_layout="")
    inline = load_units(run_reproduce(ReproduceArgs(**tiny, out=str(tmp_path / "inline")), log=lambda *_: None,
                                      make_report=False))
    monkeypatch.setattr(reproduce, "_replays_in_background", lambda args: True)
    beside = load_units(run_reproduce(ReproduceArgs(**tiny, out=str(tmp_path / "beside")), log=lambda *_: None,
                                      make_report=False))
    assert sorted(beside) == sorted(inline) == ["a__codesign", "a__control"]
    for key, unit in inline.items():
        assert sorted(beside[key]) == sorted(unit)
        assert "mujoco_final_error" in unit
        for name, value in unit.items():
            if "seconds" not in name:
                np.testing.assert_array_equal(beside[key][name], value, err_msg=f"{key}: {name}")
