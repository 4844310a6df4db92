"""The simulator releases this version of the toolkit is tested with, and the guard that names a drift.

Warp, MuJoCo and MuJoCo-Warp change results and interfaces between releases (MuJoCo-Warp of one
release may not read the MjModel of another), so they are pinned exactly in pyproject.toml, and
these are the same versions (a test holds the two equal). docs/upgrading.md says how to move to
new releases.
"""

from __future__ import annotations

from importlib import metadata

# distribution -> the exact version `codesign validate` and the test suite passed with
TESTED_SIMULATORS = {"warp-lang": "1.20.1", "mujoco": "4.2.0", "mujoco-core": "4.2.0", "mujoco-warp": "4.2.0"}


class UntestedSimulators(RuntimeError):
    """The installed simulators are not the tested set."""


def installed_versions(distributions=tuple(TESTED_SIMULATORS)) -> dict[str, str | None]:
    """distribution -> its installed version (None where it is not installed); read from the
    installed metadata, so nothing is imported."""
    out = {}
    for name in distributions:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def simulator_drift() -> dict[str, tuple[str | None, str]]:
    """distribution -> (installed, tested) for every simulator that is not at its tested version."""
    return {name: (have, TESTED_SIMULATORS[name]) for name, have in installed_versions().items()
            if have != TESTED_SIMULATORS[name]}


def drift_message(drift: dict[str, tuple[str | None, str]]) -> str:
    installed = ", ".join(f"{n} {have or 'not installed'}" for n, (have, _) in drift.items())
    tested = ", ".join(f"{n}=={v}" for n, v in TESTED_SIMULATORS.items())
    return (f"untested simulator versions: {installed}; diffcodesign is tested with {tested} "
            "(pip install -e . installs them; docs/upgrading.md says how to move to other releases)")


def check_simulators() -> None:
    """UntestedSimulators naming the installed and the tested versions, unless they are equal."""
    drift = simulator_drift()
    if drift:
        raise UntestedSimulators(drift_message(drift))
