"""A rerun with other settings never silently replaces an earlier run: it is refused (one line,
exit status 2, nothing changed) unless --overwrite; the same settings rerun in place."""

import json

from experiments.cli import main

OPTIMIZE = ["optimize", "--solver", "ga", "--condition", "control", "--layout", "b", "--target=0.15,0.12",
            "--budget", "generations=2", "--popsize", "4", "--horizon", "0.2", "--no-progress"]


def test_optimize_refuses_another_configuration_in_the_same_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(OPTIMIZE + ["--out", str(out)]) == 0
    best_x = json.loads((out / "result.json").read_text())["best_x"]
    assert main(OPTIMIZE + ["--out", str(out)]) == 0  # the same settings: the same result, in place
    first = (out / "result.json").read_text()
    assert json.loads(first)["best_x"] == best_x
    capsys.readouterr()
    assert main(OPTIMIZE + ["--seed", "3", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds a run with another configuration (seed: 0 there, 3 now)" in err[0]
    assert (out / "result.json").read_text() == first
    assert main(OPTIMIZE + ["--seed", "3", "--out", str(out), "--overwrite"]) == 0
    assert json.loads((out / "config.json").read_text())["config"]["seed"] == 3


def test_results_without_a_recorded_configuration_are_not_replaced(tmp_path, capsys):
    out = tmp_path / "old"
    out.mkdir()
    (out / "result.json").write_text("{}")
    assert main(OPTIMIZE + ["--out", str(out)]) == 2
    assert "unrecorded configuration" in capsys.readouterr().err
    assert (out / "result.json").read_text() == "{}"


def test_compare_solvers_refuses_another_configuration(tmp_path, capsys):
    targets = tmp_path / "t.csv"
    targets.write_text("0.15,0.12\n")
    base = ["compare-solvers", "--solvers", "ga", "--conditions", "control", "--layouts", "b", "--targets",
            str(targets), "--popsize", "4", "--horizon", "0.2", "--out", str(tmp_path / "cmp")]
    assert main(base + ["--rollouts", "8"]) == 0
    before = (tmp_path / "cmp" / "compare.json").read_text()
    capsys.readouterr()
    assert main(base + ["--rollouts", "12"]) == 2
    assert "rollouts: 8.0 there, 12.0 now" in capsys.readouterr().err
    assert (tmp_path / "cmp" / "compare.json").read_text() == before


def test_atomic_writes_leave_no_temporary_and_the_mode_open_would_give(tmp_path):
    import os

    import numpy as np

    from experiments.records import atomic_save_npz, atomic_write_text, read_csv_gz, write_csv_gz

    umask = os.umask(0)
    os.umask(umask)
    atomic_write_text(tmp_path / "a.txt", "text")
    atomic_save_npz(tmp_path / "b.npz", x=np.arange(3))
    write_csv_gz(tmp_path / "c.csv.gz", ("name", "value"), [["x", 0.1], ["y", 2]])
    with open(tmp_path / "plain.txt", "w") as f:
        f.write("text")
    modes = {p.name: p.stat().st_mode & 0o777 for p in tmp_path.iterdir()}
    assert sorted(modes) == ["a.txt", "b.npz", "c.csv.gz", "plain.txt"]  # no '.'-temporaries left
    assert set(modes.values()) == {0o666 & ~umask}
    assert read_csv_gz([tmp_path / "c.csv.gz"], ("name", "value"))["value"].tolist() == ["0.1", "2"]
