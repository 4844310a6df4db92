"""`--scene FILE` and `--targets FILE`: scenes and target sets from files for every command.

A scene file is registered as a layout under its file's stem (letters, digits and _), so the
rest of a command treats it as any named layout; the scene and the targets are recorded in the
run's configuration so that a run can be told apart and repeated.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

import diffcodesign as dcd


def load_scene(path: str) -> str:
    """Register the scene in `path` as a layout; returns its name."""
    scene = dcd.Scene.from_json(path)
    name = re.sub(r"\W", "_", Path(path).stem) or "scene"
    if not name[0].isalpha():
        name = f"scene_{name}"
    if name in dcd.LAYOUT_NAMES:
        name = f"{name}_file"  # never shadow the paper's layouts
    dcd.register_layout(name, dcd.Scene(scene.obstacles, name=name, description=scene.description or f"from {path}"))
    return name


def load_targets(path: str | None) -> np.ndarray | None:
    return None if path is None else dcd.read_targets(path)
