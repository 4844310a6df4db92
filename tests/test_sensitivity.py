"""codesign sensitivity: finished units replayed again in MuJoCo, from their start pose and from it
moved by epsilon; a run's arguments rebuilt from its recorded configuration."""

import gzip
import json

import numpy as np
import pytest

from diffcodesign.morphology import DEFAULT_Q0
from diffcodesign.settings import LossConfig, SimConfig
from experiments.arguments import flat_fields
from experiments.cli import main
from experiments.reproduce import ReproduceArgs, _config_record, args_of_config, replay_job_of_unit, run_reproduce
from experiments.sensitivity import COLUMNS, SensitivityArgs, read_table, replayed_final_errors, summary, unit_replays

TINY = dict(spacing=0.15, generations=2, popsize=4, starts=2, case_layout="")
SCENE = {"obstacles": [{"type": "circle", "center": [0.12, 0.08], "radius": 0.03}]}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Three runs: GA with contacts on layout b, Adam without contacts, and the GA on a scene file."""
    root = tmp_path_factory.mktemp("runs")
    scene = root / "one_circle.json"
    scene.write_text(json.dumps(SCENE))
    for name, extra in (("ga__equal-width__0", dict(solver="ga", layouts=("b",), sim=SimConfig(horizon=0.3))),
                        ("adam__equal-width__1", dict(solver="adam", seed=1, layouts=("b",),
                                                      sim=SimConfig(horizon=0.3, contact="none"))),
                        ("ga__equal-width__2", dict(solver="ga", seed=2, scene=str(scene), sim=SimConfig(horizon=0.3)))):
        run_reproduce(ReproduceArgs(out=str(root / "runs" / name), **TINY, **extra), log=lambda *_: None,
                      make_report=False)
    return root / "runs"


@pytest.mark.parametrize("changes", [
    {}, dict(sim=SimConfig(contact="none")), dict(loss=LossConfig(terminal_weight=1.0), protocol="equal-params"),
    dict(ablations=("trust-region", "reg-length"), solver="cmaes", solver_settings={"popsize": 12}),
    dict(layouts=("a", "e"), quick=True, seed=7, gradient_cost=8.0, sim=SimConfig(horizon=0.5, dt=0.005)),
])
def test_a_recorded_configuration_gives_back_the_arguments_of_its_run(changes):
    args = ReproduceArgs(**changes)
    back = args_of_config(json.loads(json.dumps(_config_record(args))))
    expected, got = flat_fields(args), flat_fields(back)
    for key in ("out", "progress", "tuned"):  # not part of a run's identity
        expected.pop(key), got.pop(key)
    assert got == expected


def test_every_unit_replays_to_its_recorded_numbers_and_epsilon_moves_them(runs):
    units = sorted(runs.glob("*/units/*.npz"))
    assert len(units) == 3 * 2  # runs x conditions
    q0 = np.asarray(DEFAULT_Q0, float)
    for path in units:
        config = json.loads((path.parent.parent / "config.json").read_text())["config"]
        finals = replayed_final_errors(replay_job_of_unit(config, path), [q0, q0 + 0.05])
        with np.load(path) as z:
            np.testing.assert_array_equal(finals[0], z["mujoco_final_error"])  # the same replay, the same bits
        assert np.all(finals[1] != finals[0])  # 0.05 rad is a different start
        rounded = unit_replays(config, path, 1e-6)[3]  # weights and state in float32: a rounding away
        assert not np.array_equal(rounded, finals[0]) and np.allclose(rounded, finals[0], rtol=0, atol=1e-5)


def test_the_command_writes_one_row_a_target_and_counts_gaps_and_moves(runs, tmp_path, capsys):
    data, out = tmp_path / "sensitivity.csv.gz", tmp_path / "out"
    assert main(["sensitivity", "--runs", str(runs), "--data", str(data), "--out", str(out), "--epsilon", "1e-4",
                 "--workers", "2"]) == 0
    cols = read_table(data)
    targets = sum(len(np.load(p)["targets"]) for p in runs.glob("*/units/*.npz"))
    assert len(cols["solver"]) == targets and set(cols["epsilon"]) == {1e-4}
    np.testing.assert_array_equal(cols["replayed_final_error"], cols["mujoco_final_error"])
    control = cols["condition"] == "control"  # the default 0.15 and 0.12 m: inside their bounds
    assert not cols["at_length_bound"][control].any() and set(cols["at_length_bound"]) <= {0.0, 1.0}
    provenance = json.loads(data.with_suffix("").with_suffix(".json").read_text())
    assert len(provenance["runs"]) == 3 and provenance["environment"]["device_name"]
    record = json.loads((out / "sensitivity.json").read_text())
    assert record["epsilon"] == 1e-4 and record["summary"][-1]["targets"] == targets
    assert record["summary"][-1]["largest_replay_difference"] == 0.0
    printed = capsys.readouterr().out
    assert f"{targets} per-target rows" in printed and f"wrote {out}/sensitivity.md" in printed
    assert "| all | all | " in (out / "sensitivity.md").read_text()
    first = data.read_bytes()
    main(["sensitivity", "--runs", str(runs), "--data", str(data), "--out", str(out), "--epsilon", "1e-4"])
    assert data.read_bytes() == first  # one worker or two, the same bytes


def _table(rows):
    return {name: np.array([r[i] for r in rows], dtype=float if i >= 5 else object) for i, name in enumerate(COLUMNS)}


def test_the_summary_counts_gaps_and_what_moves_them_per_solver_and_condition():
    #      solver  protocol  seed layout condition x y cost eps  warp  mujoco replayed plus minus float32 l1 l2 bound
    rows = [["ga", "equal-width", 0, "a", "codesign", 0.1, 0.0, 1, 1e-6, 0.010, 0.012, 0.012, 0.015, 0.012, 0.012,
             0.05, 0.1, 1],
            ["ga", "equal-width", 0, "a", "codesign", 0.2, 0.0, 1, 1e-6, 0.010, 0.012, 0.012, 0.012, 0.012, 0.0145,
             0.1, 0.1, 0],
            ["ga", "equal-width", 0, "a", "codesign", 0.3, 0.0, 1, 1e-6, 0.010, 0.0125, 0.0125, 0.0125, 0.0125, 0.012,
             0.1, 0.3, 1],
            ["ga", "equal-width", 0, "a", "codesign", 0.0, 0.2, 1, 1e-6, 0.010, 0.010, 0.010, 0.010, 0.008, 0.010,
             0.05, 0.05, 1],
            ["adam", "equal-width", 0, "a", "control", 0.0, 0.2, 4, 1e-6, 0.010, 0.010, 0.010, 0.010, 0.010, 0.010,
             0.15, 0.12, 0]]
    by = {(e["solver"], e["condition"]): e for e in summary(_table(rows), threshold=1e-3)}
    assert set(by) == {("ga", "codesign"), ("adam", "control"), ("all", "all")}
    ga = by["ga", "codesign"]
    assert (ga["targets"], ga["gap_over"], ga["moved_by_epsilon"], ga["moved_by_float32"], ga["gap_and_moved"]) == \
        (4, 3, 2, 1, 2)
    assert ga["at_length_bound"] == 3 and ga["gap_at_length_bound"] == 2  # of the three gaps, the first and third
    assert ga["largest_gap"] == pytest.approx(0.0025) and ga["largest_unmoved_gap"] == pytest.approx(0.0025)
    assert ga["largest_move"] == pytest.approx(0.003)
    assert by["adam", "control"]["gap_over"] == by["adam", "control"]["moved_by_epsilon"] == 0
    assert by["adam", "control"]["largest_unmoved_gap"] == 0.0 and by["all", "all"]["targets"] == 5


@pytest.mark.parametrize("field, value, message", [
    ("epsilon", 0.0, r"epsilon=0.0 must be in \(0, 0.1\] rad"), ("epsilon", float("nan"), "epsilon=nan"),
    ("epsilon", 0.5, "epsilon=0.5"), ("threshold", -1e-3, "threshold=-0.001 must be a finite distance > 0"),
    ("threshold", float("inf"), "threshold=inf"), ("workers", 0, "workers=0 must be >= 1"),
])
def test_bad_values_are_refused_by_name(field, value, message):
    with pytest.raises(ValueError, match=message):
        SensitivityArgs(**{field: value}).checked()


def test_the_cli_refuses_a_missing_table_and_a_table_of_two_perturbations(tmp_path, capsys):
    missing = tmp_path / "missing.csv.gz"
    assert main(["sensitivity", "--data", str(missing), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "does not exist" in err and len(err.splitlines()) == 1 and not (tmp_path / "out").exists()
    mixed = tmp_path / "mixed.csv.gz"
    body = ["ga,equal-width,0,a,control,0.1,0,1,%s,0.01,0.01,0.01,0.01,0.01,0.01,0.15,0.12,0" % eps
            for eps in ("1e-06", "1e-05")]
    mixed.write_bytes(gzip.compress(("\n".join([",".join(COLUMNS), *body]) + "\n").encode()))
    assert main(["sensitivity", "--data", str(mixed), "--out", str(tmp_path / "out")]) == 2
    assert "mixes the perturbations" in capsys.readouterr().err
    assert main(["sensitivity", "--data", str(mixed), "--epsilon", "-1"]) == 2
    assert "epsilon=-1.0" in capsys.readouterr().err
