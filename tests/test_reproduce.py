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
from diffcodesign.settings import SimConfig

TINY = dict(layouts="ab", spacing=0.15, generations=3, popsize=6, sim=SimConfig(horizon=0.3))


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
        if "multi-target" not in key:  # (that ablation trains on a target's neighbours too)
            # the best loss reported is the loss of the design evaluated and replayed, bit for bit
            np.testing.assert_array_equal(u["history_best"][-1], u["warp_loss"], err_msg=key)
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
    cfg = dict(layouts="ab", spacing=0.15, generations=40, popsize=16, sim=SimConfig(horizon=0.5))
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


def test_a_warm_pool_draws_the_report_of_one_interpreter_a_figure(tmp_path):
    # a GPU run's report: its slow figures split into a PNG job and a PDF job, the slow ones first
    import shutil

    from experiments.report import build_report
    from experiments.workers import WorkerPool

    args = ReproduceArgs(**dict(TINY, layouts="a", case_layout=""), out=str(tmp_path / "fresh")).resolved()
    fresh = run_reproduce(args, log=lambda *_: None, make_report=False)
    pooled = tmp_path / "pooled"
    shutil.copytree(fresh, pooled)
    build_report(fresh, args, load_units(fresh))
    with WorkerPool(4, preload=("experiments.figures",)) as pool:  # 4: an interpreter a part of the 2 slow ones
        build_report(pooled, args, load_units(pooled), pool=pool)
    assert (pooled / "report.md").read_text() == (fresh / "report.md").read_text()
    names = sorted(p.name for p in (fresh / "figures").iterdir())
    assert names == sorted(p.name for p in (pooled / "figures").iterdir()) and "fig3_delta_maps.pdf" in names
    for name in names:
        if name.endswith(".png"):
            assert (pooled / "figures" / name).read_bytes() == (fresh / "figures" / name).read_bytes(), name


@pytest.mark.parametrize("size, split", [(8, True), (7, False)])
def test_a_pool_starts_the_slow_figures_first_and_splits_them_where_it_has_room(size, split):
    from experiments import report
    from experiments.drawing import only_formats

    class RecordingPool:
        def __init__(self, size):
            self.size, self.tasks = size, []

        def run_jobs(self, tasks):
            self.tasks = tasks
            return [f"result {i}" for i in range(len(tasks))]

    jobs = [("layouts and target grids", print, (1,)), ("Delta maps (Fig. 3)", print, (2,)), ("ECDFs", print, (3,)),
            ("case studies", print, (4,)), ("convergence per generation", print, (5,)),
            ("single target (Fig. 2)", print, (6,))]
    pool = RecordingPool(size)
    paths = report._pooled_figures(pool, jobs)
    slow_args = [(2,), (4,), (5,), (6,)]
    if split:
        assert pool.tasks[:8] == [(only_formats, (fmt, print, *a)) for a in slow_args for fmt in (("png",), ("pdf",))]
        assert pool.tasks[8:] == [(print, (1,)), (print, (3,))]
        assert paths == ["result 8", "result 0", "result 9", "result 2", "result 4", "result 6"]
    else:
        assert pool.tasks == [(print, a) for a in slow_args + [(1,), (3,)]]
        assert paths == ["result 4", "result 0", "result 5", "result 1", "result 2", "result 3"]
