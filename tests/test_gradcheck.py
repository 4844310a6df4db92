"""Gradient health tools: dcd.gradcheck and `codesign gradcheck` against the float64 reference."""

import json

import numpy as np
import pytest

import diffcodesign as dcd
from diffcodesign.reference import reference_loss
from experiments.cli import main


@pytest.mark.parametrize("condition, integrator", [("codesign", "euler"), ("control", "rk4")])
def test_reference_rollout_is_the_kernels_loss_in_float64(condition, integrator):
    batch = dcd.ProblemBatch(dcd.layout("e"), [[0.1, 0.1], [-0.05, 0.2]], condition, integrator=integrator)
    X = np.stack([np.stack([batch.x0(s) for s in range(3)]) for _ in range(2)])
    X[..., batch.n_morph:] *= 3
    ref = reference_loss(batch, X)
    assert np.abs(ref - batch.evaluate(X)).max() <= 2e-5 * np.abs(ref).max()


@pytest.mark.parametrize("condition", ["codesign", "control"])
def test_gradcheck_reports_every_class_at_every_horizon(condition):
    obj = dcd.Objective(dcd.layout("e"), target=(0.1, 0.1), condition=condition)
    report = dcd.gradcheck(obj, horizons=(0.5, 2.0), directions=2)
    names = list(report["classes"])
    assert names[:1] == (["link_lengths"] if condition == "codesign" else ["W1"]) and names[-1] == "b3"
    for entry in report["classes"].values():
        assert len(entry["max_relative_error"]) == 2 and max(entry["max_relative_error"]) < 1e-3
        assert entry["verdict"] == "bounded" and all(g > 0 for g in entry["gradient_norm"])


def test_gradcheck_catches_a_wrong_gradient(monkeypatch):
    obj = dcd.Objective(dcd.layout("e"), target=(0.1, 0.1), condition="codesign")
    honest = dcd.ProblemBatch.value_and_grad

    def broken(self, X):
        loss, grad = honest(self, X)
        grad[..., 0] *= 1.5  # a 50 % error in the first link length's derivative
        return loss, grad

    monkeypatch.setattr(dcd.ProblemBatch, "value_and_grad", broken)
    report = dcd.gradcheck(obj, horizons=(1.0,), directions=2)
    assert report["classes"]["link_lengths"]["max_relative_error"][0] > 0.05
    assert report["classes"]["W2"]["max_relative_error"][0] < 1e-3


def test_codesign_gradcheck_writes_json_and_figure(tmp_path, capsys):
    out = tmp_path / "gc"
    assert main(["gradcheck", "--horizons", "0.25,1", "--directions", "1", "--out", str(out)]) == 0
    record = json.loads((out / "gradcheck.json").read_text())
    assert record["report"]["horizons"] == [0.25, 1.0]
    assert (out / "gradcheck.png").stat().st_size > 10_000
    assert "link_lengths" in capsys.readouterr().out
    with pytest.raises(SystemExit) as stop:  # argparse's own error: one usage line, status 2
        main(["gradcheck", "--horizons", "0.5,abc", "--out", str(tmp_path / "bad")])
    assert stop.value.code == 2 and not (tmp_path / "bad").exists()
    assert main(["gradcheck", "--horizons", "-1", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()
