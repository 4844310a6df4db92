"""Scenes and targets from files; the CLI answers bad input with one line and exit status 2 and
writes nothing; boundary checks name the value (seeds, start poses, plain numbers)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import diffcodesign as dcd
from experiments.cli import main

SCENE = {"obstacles": [{"type": "circle", "center": [-0.07, 0.07], "radius": 0.03},
                       {"type": "box", "center": [0.03, 0.10], "half_size": [0.025, 0.015], "angle": 0.3}]}


def test_scene_round_trips_through_json_and_equals_the_layout(tmp_path):
    path = tmp_path / "twin.json"
    path.write_text(json.dumps(SCENE))
    scene = dcd.Scene.from_json(path)
    np.testing.assert_allclose(scene.obstacle_array(), dcd.layout("b").obstacle_array())
    scene.to_json(tmp_path / "again.json")
    assert dcd.Scene.from_json(tmp_path / "again.json").obstacles == scene.obstacles


@pytest.mark.parametrize("obstacle, fragment", [
    ({"type": "circle", "center": [0.1, 0.1], "radius": -0.02}, r"obstacle 0 \(circle\): radius=-0.02 must be > 0"),
    ({"type": "circle", "center": [0.1, math.nan], "radius": 0.02}, r"obstacle 0 \(circle\): center\[1\] must be finite"),
    ({"type": "box", "center": [0.1, 0.1], "half_size": [0.02, 0.0]}, r"obstacle 0 \(box\): half_size=\[0.02, 0.0\]"),
    ({"type": "triangle", "center": [0.1, 0.1]}, "obstacle 0: type='triangle' is unknown"),
    ({"type": "circle", "center": [0.1, 0.1], "radius": 0.02, "colour": "red"}, "unknown fields \\['colour'\\]"),
    ({"type": "circle", "center": [0.0, 0.01], "radius": 0.02}, "obstacle 0 .* covers the arm's base"),
    ({"type": "box", "center": [0.1], "half_size": [0.02, 0.02]}, r"center must be a pair"),
])
def test_bad_scenes_name_the_obstacle_and_the_field(tmp_path, obstacle, fragment):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"obstacles": [obstacle]}))
    with pytest.raises(ValueError, match=fragment):
        dcd.Scene.from_json(path)


def test_a_start_pose_in_collision_is_refused():
    scene = dcd.Scene((dcd.Circle((0.1, 0.0), 0.03),))
    with pytest.raises(ValueError, match=r"q0=\(0.0, 0.0\): link 1 .* inside obstacle 0"):
        dcd.Objective(scene, target=(0.1, 0.15), q0=(0.0, 0.0))


def test_targets_from_csv_and_json(tmp_path):
    (tmp_path / "t.csv").write_text("x,y\n0.10,0.05\n-0.15,0.10\n")
    (tmp_path / "t.json").write_text("[[0.10, 0.05], [-0.15, 0.10]]")
    (tmp_path / "bare.csv").write_text("0.10,0.05\n")
    for name in ("t.csv", "t.json"):
        np.testing.assert_allclose(dcd.read_targets(tmp_path / name), [[0.10, 0.05], [-0.15, 0.10]])
    assert dcd.read_targets(tmp_path / "bare.csv").shape == (1, 2)
    (tmp_path / "bad.csv").write_text("x,y\n0.1,abc\n")
    with pytest.raises(ValueError, match="row 1"):
        dcd.read_targets(tmp_path / "bad.csv")
    (tmp_path / "bad.json").write_text("[[0.1, 0.2, 0.3]]")
    with pytest.raises(ValueError, match="target 0 must be a pair"):
        dcd.read_targets(tmp_path / "bad.json")


@pytest.mark.parametrize("seed", [None, -1, 1.5, "x"])
def test_seeds_are_validated_by_name(seed):
    obj = dcd.Objective(dcd.layout("a"), target=(0.1, 0.12), horizon=0.1)
    with pytest.raises(ValueError, match="seed="):
        obj.x0(seed)
    import solvers
    with pytest.raises(ValueError, match="seed="):
        solvers.minimize(obj, "ga", budget=1, seed=seed, popsize=4)


def test_messages_show_plain_numbers():
    with pytest.raises(ValueError) as info:
        dcd.Objective(dcd.layout("a"), target=(np.float64(1.0), np.float64(1.0)))
    assert "np.float64" not in str(info.value) and "(1.0, 1.0)" in str(info.value)


BAD_COMMANDS = [
    ["optimize", "--target=1,1"], ["optimize", "--budget", "rolouts=100"], ["optimize", "--seed", "-1"],
    ["optimize", "--popsize", "0"], ["optimize", "--solver", "ga", "--lr", "0.1"], ["optimize", "--scene", "missing.json"],
    ["optimize", "--horizon", "-2"], ["reproduce", "--layouts", "xyz"], ["reproduce", "--ablations", "magic"],
    ["compare-solvers", "--conditions", "both"], ["compare-solvers", "--solvers", "ga,sgd"],
    ["compare-solvers", "--rollouts", "-5"], ["reproduce", "--targets", "missing.csv"],
]


@pytest.mark.parametrize("argv", BAD_COMMANDS)
def test_cli_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, argv):
    out = tmp_path / "run"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"codesign {argv[0]}: error: "), err
    assert not out.exists()


def test_cli_argparse_errors_exit_2_without_traceback(tmp_path):
    done = subprocess.run([sys.executable, "-m", "experiments.cli", "optimize", "--target", "1;1"],
                          capture_output=True, text=True, timeout=120)
    lines = [line for line in done.stderr.splitlines() if "warning" not in line.lower() and line.strip()
             and not line.startswith(" ") and not line.startswith("Warp")]
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert lines == [lines[-1]] and lines[-1].startswith("codesign optimize: error: argument --target"), lines


def test_cli_runs_on_a_scene_file_and_prints_the_summary(tmp_path, capsys):
    path = tmp_path / "my-scene.json"
    path.write_text(json.dumps(SCENE))
    targets = tmp_path / "targets.csv"
    targets.write_text("x,y\n-0.15,0.10\n-0.12,0.12\n")
    out = tmp_path / "run"
    assert main(["optimize", "--scene", str(path), "--targets", str(targets), "--budget", "generations=2",
                 "--popsize", "4", "--horizon", "0.2", "--no-progress", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "best loss" in printed and "final error" in printed and "link lengths" in printed and str(out) in printed
    record = json.loads((out / "result.json").read_text())
    assert record["scene"]["name"] == "my_scene" and len(record["targets"]) == 2
