"""Static obstacles (circles and rotatable boxes), the five named layouts a-e, and target grids.

Scenes and target sets also come from files (``Scene.from_json``, ``read_targets``):

    {"obstacles": [{"type": "circle", "center": [x, y], "radius": r},
                   {"type": "box", "center": [x, y], "half_size": [a, b], "angle": rad}]}

metres and radians; targets as a CSV with x,y columns or a JSON list of [x, y] pairs.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from .checks import finite_pair as _finite_pair
from .checks import plain
from .morphology import Morphology
from .rows import OBSTACLE_BOX, OBSTACLE_CIRCLE, OBSTACLE_WIDTH


@dataclasses.dataclass(frozen=True)
class Circle:
    center: tuple[float, float]
    radius: float

    def __post_init__(self):
        object.__setattr__(self, "center", _finite_pair("center", self.center))
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"radius={plain(self.radius)!r} must be > 0 m")

    def row(self):
        return (float(OBSTACLE_CIRCLE), *self.center, float(self.radius), 0.0, 0.0, 1.0, 0.0)


@dataclasses.dataclass(frozen=True)
class Box:
    center: tuple[float, float]
    half_extents: tuple[float, float]
    angle: float = 0.0  # rad, rotation about z

    def __post_init__(self):
        object.__setattr__(self, "center", _finite_pair("center", self.center))
        half = _finite_pair("half_extents", self.half_extents)
        if min(half) <= 0:
            raise ValueError(f"half_extents={half} must both be > 0 m")
        object.__setattr__(self, "half_extents", half)
        if not math.isfinite(self.angle):
            raise ValueError(f"angle={plain(self.angle)!r} must be finite")

    def row(self):
        return (float(OBSTACLE_BOX), *self.center, *self.half_extents, float(self.angle), math.cos(self.angle),
                math.sin(self.angle))


@dataclasses.dataclass(frozen=True)
class Scene:
    """A set of static obstacles in the arm's plane (the base is at the origin)."""

    obstacles: tuple = ()
    name: str = "custom"
    description: str = ""

    def __post_init__(self):
        obstacles = tuple(self.obstacles)
        for ob in obstacles:
            if not isinstance(ob, (Circle, Box)):
                raise ValueError(f"obstacle {ob!r} must be a Circle or a Box")
        object.__setattr__(self, "obstacles", obstacles)

    # ---- files -------------------------------------------------------------------------------
    @classmethod
    def from_json(cls, path) -> "Scene":
        """A scene from a JSON file in the format of the module docstring; ValueError naming the
        obstacle (its index) and the field for anything malformed."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f"scene file {path}: not JSON ({error})") from None
        return cls.from_dict(data, name=path.stem, source=str(path))

    @classmethod
    def from_dict(cls, data, name: str = "custom", source: str = "scene") -> "Scene":
        if not isinstance(data, dict) or not isinstance(data.get("obstacles"), list):
            raise ValueError(f"{source}: expected an object with a list 'obstacles'")
        obstacles = []
        for k, item in enumerate(data["obstacles"]):
            obstacles.append(_obstacle_from_dict(item, f"{source}: obstacle {k}"))
        scene = cls(tuple(obstacles), name=str(data.get("name", name)), description=str(data.get("description", "")))
        base = Morphology().link_radius
        for k, ob in enumerate(scene.obstacles):
            if Scene((ob,)).signed_distance(np.zeros(2)) < base:
                raise ValueError(f"{source}: obstacle {k} ({ob}) covers the arm's base at the origin "
                                 f"(it must stay {base:g} m, the link radius, clear of it)")
        return scene

    def to_dict(self) -> dict:
        items = []
        for ob in self.obstacles:
            if isinstance(ob, Circle):
                items.append({"type": "circle", "center": list(ob.center), "radius": ob.radius})
            else:
                items.append({"type": "box", "center": list(ob.center), "half_size": list(ob.half_extents),
                              "angle": ob.angle})
        return {"name": self.name, "description": self.description, "obstacles": items}

    def to_json(self, path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    def obstacle_array(self) -> np.ndarray:
        """(nobs, OBSTACLE_WIDTH) float32 rows in the layout of rows.py."""
        if not self.obstacles:
            return np.zeros((0, OBSTACLE_WIDTH), dtype=np.float32)
        return np.array([ob.row() for ob in self.obstacles], dtype=np.float32)

    def signed_distance(self, points) -> np.ndarray:
        """Signed distance (m) from points (..., 2) to the nearest obstacle; +inf with no obstacles."""
        p = np.asarray(points, dtype=float)
        best = np.full(p.shape[:-1], np.inf)
        for ob in self.obstacles:
            d = p - np.asarray(ob.center)
            if isinstance(ob, Circle):
                sd = np.linalg.norm(d, axis=-1) - ob.radius
            else:
                c, s = math.cos(ob.angle), math.sin(ob.angle)
                local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)
                q = np.abs(local) - np.asarray(ob.half_extents)
                sd = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)
            best = np.minimum(best, sd)
        return best


_FIELDS = {"circle": {"type", "center", "radius"}, "box": {"type", "center", "half_size", "angle"}}


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{where} must be finite, got {value!r}")
    return float(value)


def _pair(value, where: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError(f"{where} must be a pair [x, y], got {value!r}")
    return _number(value[0], f"{where}[0]"), _number(value[1], f"{where}[1]")


def _obstacle_from_dict(item, where: str):
    if not isinstance(item, dict):
        raise ValueError(f"{where} must be an object, got {item!r}")
    kind = item.get("type")
    if kind not in _FIELDS:
        raise ValueError(f"{where}: type={kind!r} is unknown; allowed: {sorted(_FIELDS)}")
    unknown = set(item) - _FIELDS[kind]
    if unknown:
        raise ValueError(f"{where} ({kind}): unknown fields {sorted(unknown)}; allowed: {sorted(_FIELDS[kind])}")
    center = _pair(item.get("center"), f"{where} ({kind}): center")
    if kind == "circle":
        radius = _number(item.get("radius"), f"{where} (circle): radius")
        if radius <= 0:
            raise ValueError(f"{where} (circle): radius={radius} must be > 0 m")
        return Circle(center, radius)
    half = _pair(item.get("half_size"), f"{where} (box): half_size")
    if min(half) <= 0:
        raise ValueError(f"{where} (box): half_size={list(half)} must both be > 0 m")
    return Box(center, half, _number(item.get("angle", 0.0), f"{where} (box): angle"))


def read_targets(path) -> np.ndarray:
    """(n, 2) targets in metres from a CSV file with x,y columns (a header row naming them, or
    none) or a JSON list of [x, y] pairs; ValueError naming the row for anything malformed."""
    path = Path(path)
    text = path.read_text()
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise ValueError(f"targets file {path}: not JSON ({error})") from None
        if not isinstance(data, list) or not data:
            raise ValueError(f"targets file {path}: expected a non-empty list of [x, y] pairs")
        points = [_pair(p, f"targets file {path}: target {i}") for i, p in enumerate(data)]
    else:
        rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
        if rows and [c.strip().lower() for c in rows[0][:2]] == ["x", "y"]:
            rows = rows[1:]
        points = []
        for i, r in enumerate(rows):
            try:
                points.append(_pair([float(c) for c in r[:2]] if len(r) >= 2 else r, f"targets file {path}: row {i + 1}"))
            except ValueError as error:
                raise ValueError(f"targets file {path}: row {i + 1} {r!r} must be two numbers x,y ({error})") from None
        if not points:
            raise ValueError(f"targets file {path}: no targets (expected x,y rows)")
    return np.array(points, dtype=np.float64)


# Geometry of the five layouts, chosen so that the baseline arm's initial pose is collision-free
# and each layout stresses one regime the paper names. Units: metres, radians.
_LAYOUTS = {
    "a": ("open workspace, weak constraints: one small post near the workspace rim",
          (Circle((-0.20, 0.17), 0.02),)),
    "b": ("obstacles close to the base: they block sweeps of the first link",
          (Circle((-0.07, 0.07), 0.03), Box((0.03, 0.10), (0.025, 0.015), 0.3))),
    "c": ("a narrow passage: two posts 5 cm apart guard the upper workspace",
          (Circle((-0.06, 0.17), 0.035), Circle((0.06, 0.17), 0.035))),
    "d": ("obstacles near the workspace boundary",
          (Circle((0.0, -0.23), 0.03), Circle((-0.22, 0.06), 0.03), Box((0.16, 0.16), (0.03, 0.02), math.pi / 4))),
    "e": ("clutter on several sides of the base",
          (Circle((-0.12, 0.08), 0.025), Circle((0.08, 0.14), 0.025), Circle((-0.10, -0.12), 0.025),
           Box((0.0, -0.17), (0.03, 0.015)), Box((-0.20, -0.02), (0.015, 0.03)))),
}
LAYOUT_NAMES = tuple(_LAYOUTS)  # the paper's five


def layout_names() -> tuple[str, ...]:
    """Every named layout: the paper's five and any added with register_layout."""
    return tuple(_LAYOUTS)


def register_layout(name: str, scene: "Scene") -> None:
    """Make `scene` available as layout(name) (and as a --layout choice of the CLI)."""
    if not isinstance(name, str) or not name or not name.isidentifier():
        raise ValueError(f"layout name {name!r} must be a non-empty identifier")
    if not isinstance(scene, Scene):
        raise ValueError(f"layout {name!r}: {type(scene).__name__} must be a Scene")
    _LAYOUTS[name] = (scene.description, scene.obstacles)


def layout(name: str) -> Scene:
    """A named obstacle layout: the paper's "a".."e" or a registered one."""
    if name not in _LAYOUTS:
        raise ValueError(f"layout={name!r} is unknown; allowed: {list(layout_names())}")
    description, obstacles = _LAYOUTS[name]
    return Scene(obstacles=obstacles, name=name, description=description)


def target_grid(scene: Scene, morph: Morphology | None = None, spacing: float = 0.05, margin: float = 0.02,
                offset: float = 0.0) -> np.ndarray:
    """Targets (n, 2) on a rectangular grid inside the baseline workspace, at offset + k * spacing
    on both axes (an offset of half the spacing gives a grid interleaved with the unshifted one).

    Kept: inner_radius + margin <= |x| <= reach - margin/2 (the rim is kept close so the
    paper's boundary targets such as (0, 0.25) stay in), and signed distance to every obstacle
    >= margin + link radius (obstacles inflated by the safety margin).
    """
    morph = morph or Morphology()
    if not (math.isfinite(spacing) and 0.005 <= spacing <= 0.5):
        raise ValueError(f"spacing={plain(spacing)!r} must be in [0.005, 0.5] m")
    if not (math.isfinite(margin) and 0.0 <= margin <= 0.1):
        raise ValueError(f"margin={plain(margin)!r} must be in [0, 0.1] m")
    if not (math.isfinite(offset) and 0.0 <= offset < spacing):
        raise ValueError(f"offset={plain(offset)!r} must be in [0, spacing={plain(spacing)}) m")
    n = int(math.floor(morph.reach / spacing + 1e-9)) + 1
    axis = offset + spacing * np.arange(-n, n + 1)
    xx, yy = np.meshgrid(axis, axis, indexing="xy")
    pts = np.stack([xx.ravel(), yy.ravel()], -1)
    r = np.linalg.norm(pts, axis=-1)
    keep = (r >= morph.inner_radius + margin) & (r <= morph.reach - 0.5 * margin)
    keep &= scene.signed_distance(pts) >= margin + morph.link_radius
    return np.round(pts[keep], 10)
