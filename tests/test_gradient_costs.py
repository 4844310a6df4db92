"""gradient_cost="auto" reads the declared table of its device; bad costs and unknown devices are refused."""

import json
import math
import types
from pathlib import Path

import pytest

import diffcodesign as dcd
from diffcodesign.gradient_costs import (DECLARED_GRADIENT_COSTS, check_gradient_cost, declared_gradient_cost,
                                         device_class)


def _gpu(name):
    return types.SimpleNamespace(is_cuda=True, name=name)


def test_auto_is_the_declared_cost_of_the_device_and_contact_mode():
    for contact in ("none", "mujoco"):
        scene = dcd.layout("b")
        obj = dcd.Objective(scene, target=(0.1, 0.15), contact=contact, horizon=0.1)
        assert obj.gradient_cost == DECLARED_GRADIENT_COSTS["cpu"][contact]
    assert dcd.Objective(dcd.layout("b"), target=(0.1, 0.15), horizon=0.1, gradient_cost=7.5).gradient_cost == 7.5


def test_every_entry_is_a_positive_cost_with_its_source():
    for key, entry in DECLARED_GRADIENT_COSTS.items():
        assert entry["source"].startswith("docs/data/"), key
        for contact in ("none", "mujoco"):
            assert math.isfinite(entry[contact]) and entry[contact] > 0, (key, contact)


def test_every_declared_cost_is_its_measurement_rounded():
    root = Path(__file__).resolve().parents[1]
    for key, entry in DECLARED_GRADIENT_COSTS.items():
        measured = {r["contact"]: r["gradient_cost"]
                    for r in json.loads((root / entry["source"]).read_text())["study_gradient_cost"]}
        for contact in ("none", "mujoco"):  # a whole number of forward rows, as the study reads it
            assert abs(entry[contact] - measured[contact]) <= 0.5, (key, contact, measured[contact])


def test_device_classes_come_from_the_gpu_name():
    assert device_class(types.SimpleNamespace(is_cuda=False, name="cpu")) == "cpu"
    assert device_class(_gpu("NVIDIA H100 80GB HBM3")) == "h100"
    assert device_class(_gpu("NVIDIA H200")) == "h200"


def test_a_device_without_a_declared_cost_is_named_when_a_gradient_solver_asks(monkeypatch):
    with pytest.raises(ValueError, match=r"no declared gradient cost for the device 'NVIDIA GeForce RTX 9999'"):
        declared_gradient_cost(_gpu("NVIDIA GeForce RTX 9999"), "none")
    import solvers

    monkeypatch.delitem(DECLARED_GRADIENT_COSTS, "cpu")  # this CPU as a device the table does not know
    obj = dcd.Objective(dcd.layout("b"), target=(0.1, 0.15), horizon=0.1)
    assert solvers.minimize(obj, "ga", budget="generations=1", popsize=4).history  # no gradient: no cost needed
    with pytest.raises(ValueError, match="no declared gradient cost for the device 'CPU'"):
        solvers.minimize(obj, "adam", budget="generations=1")
    assert solvers.minimize(obj, "adam", budget="generations=1", gradient_cost=3.0).gradient_cost == 3.0


@pytest.mark.parametrize("bad", [0, -1.0, math.inf, math.nan, "fast", None])
def test_a_cost_that_is_not_positive_and_finite_is_refused(bad):
    with pytest.raises(ValueError, match="gradient_cost="):
        check_gradient_cost(bad)
    with pytest.raises(ValueError, match="gradient_cost="):
        dcd.Objective(dcd.layout("b"), target=(0.1, 0.15), horizon=0.1, gradient_cost=bad)
