"""codesign paper-points: error bands, sectors and the paper's stop-when-reached rule, on tables
whose answers are known."""

import numpy as np
import pytest

from diffcodesign.morphology import Morphology, arm_points
from diffcodesign.settings import SimConfig
from experiments import paired_statistics as st
from experiments.cli import main
from experiments.paper_points import markdown, paper_points
from experiments.study import COLUMNS, _reach

# one target in each of the eight sectors, 0.2 m from the base
ANGLES = np.deg2rad(22.5 + 45 * np.arange(8))
TARGETS = 0.2 * np.stack([np.cos(ANGLES), np.sin(ANGLES)], 1)


def _table(seeds=3):
    """ga over `seeds` seeds in layout a: control errors 5 cm everywhere; co-design 1 cm better in
    sector 7 only; control reaches every target at 0.5 s (1 cm away then), co-design none."""
    rows = []
    for seed in range(seeds):
        for condition in ("control", "codesign"):
            for k, (x, y) in enumerate(TARGETS):
                error = 0.05 - (0.01 if condition == "codesign" and k == 7 else 0.0)
                reached = condition == "control"
                rows.append({"solver": "ga", "protocol": "equal-width", "seed": seed, "layout": "a",
                             "condition": condition, "target_x": x, "target_y": y, "gradient_cost": 1.0,
                             "mujoco_final_error": error, "mujoco_success": 0.0, "l1": 0.15, "l2": 0.12,
                             "mujoco_reach_time": 0.5 if reached else np.nan,
                             "mujoco_reach_error": 0.01 if reached else np.nan})
    cols = {name: np.array([r.get(name, 0.0) for r in rows]) for name in COLUMNS}
    cols["seed"] = cols["seed"].astype(int)
    return cols


def test_the_reach_columns_follow_the_paths():
    targets = np.zeros((2, 2))
    distance = np.array([[0.5, 0.3, 0.015, 0.1, 0.012], [0.5, 0.4, 0.3, 0.2, 0.1]])
    ee = np.stack([distance, np.zeros_like(distance)], -1)
    least, first, at_first = _reach(ee, targets, threshold=0.02, dt=0.01)
    assert np.allclose(least, [0.012, 0.1]) and first[0] == pytest.approx(0.02) and at_first[0] == pytest.approx(0.015)
    assert np.isnan(first[1]) and np.isnan(at_first[1])


def test_bands_sectors_and_the_paper_rule_have_the_known_answers():
    record = paper_points(_table())
    scale = {r["condition"]: r for r in record["error_scale"]}
    assert scale["control"]["lt_10cm"] == 1.0 and scale["control"]["10_20cm"] == 0.0
    assert scale["codesign"]["max"] == pytest.approx(0.05) and scale["codesign"]["mean"] == pytest.approx(0.05 - 0.01 / 8)
    sectors = {c["sector"]: c for c in record["sectors"]}
    assert sorted(sectors) == list(range(st.N_SECTORS)) and st.sector_index(TARGETS).tolist() == list(range(8))
    assert sectors[7]["mean"] == pytest.approx(-0.01) and sectors[7]["ci95"] == pytest.approx([-0.01, -0.01])
    assert all(sectors[k]["mean"] == 0 for k in range(7))
    (ring,) = record["rings"]  # every target 0.2 m from the base: one ring, the sector-7 gain spread over 8
    assert ring["mean"] == pytest.approx(-0.01 / 8) and ring["targets"] == 8
    start = arm_points(*Morphology().link_lengths, SimConfig().q0)[1]
    assert sectors[7]["start_distance_control"] == pytest.approx(np.linalg.norm(start - TARGETS[7]))
    horizon = {r["condition"]: r for r in record["horizon"]}
    assert horizon["control"]["reached"] == 1.0 and horizon["control"]["paper_rule_error"] == pytest.approx(0.01)
    assert horizon["codesign"]["reached"] == 0.0 and horizon["codesign"]["median_reach_time"] != horizon["codesign"]["median_reach_time"]
    (delta,) = record["paper_rule_delta"]  # control 1 cm, co-design ~4.9 cm under the paper's rule
    assert delta["mean"] == pytest.approx(0.01 - (0.05 - 0.01 / 8))
    text = markdown(record, "t.csv.gz")
    assert "| ga | a | " + "0.00 | " * 7 + "-1.00* |" in text  # '*': Holm p < 0.05
    assert "| ga | a | 1 | -1.00 [-1.00, -1.00] |" in text


def test_the_command_needs_a_table_with_the_mujoco_replay(tmp_path, capsys):
    assert main(["paper-points", "--data", str(tmp_path / "none.csv.gz"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
    cols = _table()
    cols["mujoco_final_error"][0] = np.nan
    with pytest.raises(ValueError, match="MuJoCo replay"):
        paper_points(cols)
