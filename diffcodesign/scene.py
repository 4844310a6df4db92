"""Static obstacles (circles and rotatable boxes), the five named layouts a-e, and target grids."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .checks import finite_pair as _finite_pair
from .morphology import Morphology
from .rows import OBSTACLE_BOX, OBSTACLE_CIRCLE, OBSTACLE_WIDTH


@dataclasses.dataclass(frozen=True)
class Circle:
    center: tuple[float, float]
    radius: float

    def __post_init__(self):
        object.__setattr__(self, "center", _finite_pair("center", self.center))
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"radius={self.radius!r} must be > 0 m")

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
            raise ValueError(f"angle={self.angle!r} must be finite")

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


def target_grid(scene: Scene, morph: Morphology | None = None, spacing: float = 0.05, margin: float = 0.02) -> np.ndarray:
    """Targets (n, 2) on a rectangular grid inside the baseline workspace.

    Kept: inner_radius + margin <= |x| <= reach - margin/2 (the rim is kept close so the
    paper's boundary targets such as (0, 0.25) stay in), and signed distance to every obstacle
    >= margin + link radius (obstacles inflated by the safety margin).
    """
    morph = morph or Morphology()
    if not (math.isfinite(spacing) and 0.005 <= spacing <= 0.5):
        raise ValueError(f"spacing={spacing!r} must be in [0.005, 0.5] m")
    if not (math.isfinite(margin) and 0.0 <= margin <= 0.1):
        raise ValueError(f"margin={margin!r} must be in [0, 0.1] m")
    n = int(math.floor(morph.reach / spacing + 1e-9))
    axis = spacing * np.arange(-n, n + 1)
    xx, yy = np.meshgrid(axis, axis, indexing="xy")
    pts = np.stack([xx.ravel(), yy.ravel()], -1)
    r = np.linalg.norm(pts, axis=-1)
    keep = (r >= morph.inner_radius + margin) & (r <= morph.reach - 0.5 * margin)
    keep &= scene.signed_distance(pts) >= margin + morph.link_radius
    return np.round(pts[keep], 10)
