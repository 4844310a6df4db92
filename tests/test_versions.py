"""The simulators are the tested set: pinned in pyproject.toml, named by the guard, recorded by runs."""

import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from diffcodesign import versions

ROOT = Path(__file__).resolve().parents[1]


def test_the_installed_simulators_are_the_tested_set():
    drift = versions.simulator_drift()
    assert not drift, versions.drift_message(drift)  # one readable failure, not an error inside MuJoCo-Warp
    versions.check_simulators()


def test_pyproject_pins_exactly_the_tested_simulators():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = dict(re.fullmatch(r"([A-Za-z0-9_.-]+)==([^,;\s]+)", d).groups() for d in deps if "==" in d)
    assert {n: pins.get(n) for n in versions.TESTED_SIMULATORS} == versions.TESTED_SIMULATORS


def test_the_constraints_file_agrees_with_the_pins():
    lines = [line.split("#")[0].strip() for line in (ROOT / "constraints.txt").read_text().splitlines()]
    pins = dict(line.split("==") for line in lines if line)
    for name, version in versions.TESTED_SIMULATORS.items():
        assert pins.get(name) == version, name


def test_the_guard_names_the_installed_and_the_tested_versions(monkeypatch):
    have = {**versions.TESTED_SIMULATORS, "mujoco-warp": "4.1.0", "mujoco-core": None}
    monkeypatch.setattr(versions, "installed_versions", lambda *a: have)
    with pytest.raises(versions.UntestedSimulators) as error:
        versions.check_simulators()
    text = str(error.value)
    assert "mujoco-warp 4.1.0" in text and "mujoco-core not installed" in text
    assert f"mujoco-warp=={versions.TESTED_SIMULATORS['mujoco-warp']}" in text and "\n" not in text


def test_an_untested_set_still_imports_with_a_warning(tmp_path):
    # a fake distribution shadowing mujoco-warp's metadata with another version
    dist = tmp_path / "mujoco_warp-0.0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mujoco-warp\nVersion: 0.0.1\n")
    code = "import warnings; warnings.simplefilter('always'); import diffcodesign; print('imported')"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={"PYTHONPATH": f"{tmp_path}:{ROOT}", "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "imported"
    assert "untested simulator versions: mujoco-warp 0.0.1" in done.stderr


def test_validate_prints_and_records_the_versions(tmp_path, capsys):
    from experiments.cli import main

    out = tmp_path / "validate.json"
    assert main(["validate", "--morphologies", "1", "--dt", "0.01", "--integrator", "euler", "--duration", "0.2",
                 "--skip-mujoco-warp", "--no-contacts", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    record = json.loads(out.read_text())
    for name, version in versions.TESTED_SIMULATORS.items():
        assert record["environment"]["versions"][name] == version
        assert f"{name} {version}" in printed
    assert record["rows"] and all(row["ok"] for row in record["rows"])
