"""`codesign bench` runs end to end and writes the documented JSON (timings are not asserted)."""

import json

import pytest

from experiments.bench import BenchArgs, run_bench


def test_quick_bench_writes_every_path_and_ratio(tmp_path):
    out = tmp_path / "bench.json"
    result = run_bench(BenchArgs(quick=True, device="cpu", json=str(out), horizon_steps=10), log=lambda *_: None)
    data = json.loads(out.read_text())
    assert data["device"].startswith("cpu")
    assert {r["path"] for r in data["rows"]} == {"a", "b", "c", "d", "e"}
    assert all(r["steps_per_s"] > 0 and r["nworld"] >= 1 for r in data["rows"])
    assert set(data["ratios"]) == {"a/c", "a/d", "a/e", "b/a", "a_contact_cost", "b_contact_cost"}
    contact = {r["path"]: r for r in data["extra_rows"] if r["path"].endswith("_contact")}
    assert set(contact) == {"a_contact", "b_contact"}
    for row in contact.values():  # the same worlds with and without contacts (10 steps: none touch yet)
        assert 0 <= row["contact_share"] <= 1 and row["steps_per_s"] > 0 and row["free_steps_per_s"] > 0
        assert row["cost_ratio"] == pytest.approx(row["free_steps_per_s"] / row["steps_per_s"])
    assert data["ratios"]["a_contact_cost"] == contact["a_contact"]["cost_ratio"]
    assert data["memory_bytes"]["b@256_bytes_per_world_step"] > 0
    study = data["study_gradient_cost"]
    assert [(r["contact"], r["forward_worlds"], r["gradient_worlds"]) for r in study] == \
        [("none", 5184, 648), ("mujoco", 5184, 648)]
    for r in study:
        assert r["gradient_cost"] == pytest.approx((r["gradient_seconds"] / 648) / (r["forward_seconds"] / 5184))
    ck = data["checkpointing"]
    assert ck["memory_reduction"] > 1 and ck["horizon_steps"] == 1000
    assert result["ratios"] == data["ratios"]
    assert [r["solver"] for r in data["solvers"]] == ["ga", "cmaes", "adam", "hybrid"]
    for row in data["solvers"]:
        assert row["seconds_per_generation"] > 0 and 0 < row["objective_share"] <= 1
        assert row["overhead_seconds_per_generation"] == pytest.approx(
            row["seconds_per_generation"] * (1 - row["objective_share"]))
    distinct = [r for r in data["extra_rows"] if r["path"] == "a_distinct"]
    assert distinct and all(r["bytes_per_world"] > 0 for r in distinct)
    assert all(r["bytes_per_world"] > 0 for r in data["rows"] if r["path"] == "a")
    assert [r["nworld"] for r in data["extra_rows"] if r["path"] == "b_distinct"] == [648]
    ga_rows = [r for r in data["extra_rows"] if r["path"] == "a_ga"]
    assert [(r["nworld"], r["kernel"]) for r in ga_rows] == [(5184, "thread")] and ga_rows[0]["steps_per_s"] > 0


def test_gradient_cost_alone_writes_the_study_cost_rows(tmp_path):
    out = tmp_path / "cost.json"
    result = run_bench(BenchArgs(device="cpu", json=str(out), horizon_steps=10, only="gradient-cost"),
                       log=lambda *_: None)
    data = json.loads(out.read_text())
    assert data["device"].startswith("cpu") and data["command"] == "codesign bench --only gradient-cost"
    assert [(r["contact"], r["forward_worlds"], r["gradient_worlds"]) for r in data["study_gradient_cost"]] == \
        [("none", 5184, 648), ("mujoco", 5184, 648)]
    assert all(r["gradient_cost"] > 0 for r in data["study_gradient_cost"])
    assert result == data and "rows" not in data
