"""Writing results safely: atomic files, JSON conversion, and the environment a run used."""

from __future__ import annotations

import datetime
import os
import platform
import tempfile
from importlib import metadata
from pathlib import Path

import numpy as np


def _atomic(path, write, suffix: str) -> None:
    """write(tmp_path) into a temporary file beside `path`, then rename it over `path`: an
    interrupted run never leaves a half file (temporaries start with '.', readers skip them)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path, text: str) -> None:
    def write(tmp):
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())

    _atomic(path, write, ".tmp")


def atomic_save_npz(path, **arrays) -> None:
    _atomic(path, lambda tmp: np.savez(tmp, **arrays), ".tmp.npz")


def to_jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else str(v)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if hasattr(obj, "__dataclass_fields__"):
        import dataclasses

        return to_jsonable(dataclasses.asdict(obj))
    return obj


# module -> the distribution that installs it, for the versions every result records
RECORDED_DISTRIBUTIONS = {"warp": "warp-lang", "mujoco": "mujoco", "mujoco_warp": "mujoco-warp", "numpy": "numpy",
                          "cma": "cma", "torch": "torch"}


def environment() -> dict:
    import warp as wp

    versions = {}
    for mod, dist in RECORDED_DISTRIBUTIONS.items():
        try:  # from the installed metadata: importing torch to read its version costs seconds
            versions[mod] = metadata.version(dist)
        except metadata.PackageNotFoundError:  # a missing optional package is reported, not fatal
            versions[mod] = None
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": platform.platform(), "python": platform.python_version(), "processor": platform.processor(),
        "cpu_count": os.cpu_count(), "device": str(wp.get_device()), "versions": versions,
    }
