"""Writing results safely: atomic files, JSON conversion, and the environment a run used."""

from __future__ import annotations

import csv
import datetime
import gzip
import io
import json
import os
import platform
import tempfile
from pathlib import Path

import numpy as np

from diffcodesign.versions import TESTED_SIMULATORS, installed_versions

from .arguments import flat_fields


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give; mkstemp's own is 0o600


def _atomic(path, write, suffix: str) -> None:
    """write(tmp_path) into a temporary file beside `path`, then rename it over `path`: an
    interrupted run never leaves a half file (temporaries start with '.', readers skip them)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    os.chmod(tmp, _FILE_MODE)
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


def write_csv_gz(path, columns, rows) -> None:
    """A per-target table: gzip CSV, floats to 9 significant digits, written atomically; mtime 0, so
    that the same rows give the same bytes."""
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows([[f"{v:.9g}" if isinstance(v, (float, np.floating)) else v for v in row] for row in rows])
    data = gzip.compress(text.getvalue().encode(), mtime=0)
    _atomic(path, lambda tmp: Path(tmp).write_bytes(data), ".tmp.gz")


def read_csv_gz(paths, columns) -> dict[str, np.ndarray]:
    """The tables write_csv_gz wrote, read as one: a string column per name (each file must have `columns`)."""
    body = []
    for path in paths:
        with gzip.open(path, "rt") as f:
            rows = list(csv.reader(f))
        if tuple(rows[0]) != tuple(columns):
            raise ValueError(f"{path} has columns {rows[0]}; expected {list(columns)}")
        body += rows[1:]
    return {name: np.array([r[i] for r in body]) for i, name in enumerate(columns)}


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


# the distributions whose versions every result records: the simulators and what can change numbers
RECORDED_DISTRIBUTIONS = (*TESTED_SIMULATORS, "numpy", "cma", "torch", "ray", "optuna")


def environment() -> dict:
    import warp as wp

    versions = installed_versions(RECORDED_DISTRIBUTIONS)  # metadata: importing torch would cost seconds
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": platform.platform(), "python": platform.python_version(), "processor": platform.processor(),
        "cpu_count": os.cpu_count(), "device": str(wp.get_device()), "device_name": wp.get_device().name,
        "versions": versions,
    }


def claim_run_folder(out, config: dict, overwrite: bool = False, results=("*",)) -> None:
    """Make `out` the folder of the run `config` describes, recording it in out/config.json.

    A folder that holds another configuration's run (or results without a configuration) is
    refused with a ValueError naming the first differing setting, unless `overwrite`: a rerun
    never silently replaces earlier results. The same configuration reruns in place (the same
    seed and budget give the same results). `results`: the globs that count as results.
    """
    out = Path(out)
    cfg_path = out / "config.json"
    config = to_jsonable(config)
    if not overwrite:
        if cfg_path.exists():
            saved = json.loads(cfg_path.read_text()).get("config", {})
            if saved != config:
                key = next((k for k in sorted(set(saved) | set(config)) if saved.get(k) != config.get(k)), "?")
                raise ValueError(f"{out} holds a run with another configuration ({key}: {saved.get(key)!r} there, "
                                 f"{config.get(key)!r} now); choose another --out, or --overwrite to replace it")
        elif out.is_dir() and any(f.is_file() for g in results for f in out.glob(g)):
            raise ValueError(f"{out} holds results of an unrecorded configuration; choose another --out, or "
                             "--overwrite to replace them")
    atomic_write_text(cfg_path, json.dumps(to_jsonable({"config": config, "environment": environment()}), indent=1))


DISPLAY_ONLY = ("out", "progress", "overwrite", "json")  # arguments that change no result


def run_configuration(args) -> dict:
    """What identifies a run: its arguments less the display-only ones, with a scene or targets
    file recorded by its content, not its path."""
    import diffcodesign as dcd

    cfg = {k: v for k, v in flat_fields(args).items() if k not in DISPLAY_ONLY}
    if cfg.get("terminal_weight") == 0.0:  # recorded only when set, so that runs made before the option resume
        cfg.pop("terminal_weight")
    if cfg.get("scene"):
        cfg["scene"] = dcd.Scene.from_json(cfg["scene"]).to_dict()
    if cfg.get("targets"):
        cfg["targets"] = dcd.read_targets(cfg["targets"]).tolist()
    return cfg
