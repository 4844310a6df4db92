"""Long end-to-end runs (pass --runslow): the README's main job and the full validation table."""

import json

import numpy as np
import pytest

from experiments.cli import main


@pytest.mark.slow
def test_readme_main_job_reproduce_quick(tmp_path):
    assert main(["reproduce", "--quick", "--out", str(tmp_path / "quick")]) == 0
    rows = json.loads((tmp_path / "quick" / "summary.json").read_text())["rows"]
    assert [r["layout"] for r in rows] == list("abcde")
    assert all(np.isfinite(r["delta_final_mean"]) for r in rows)


@pytest.mark.slow
def test_validate_command_passes_every_case():
    assert main(["validate", "--morphologies", "8"]) == 0
