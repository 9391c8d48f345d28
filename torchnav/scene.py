"""Scenes as triangle meshes: builders, the paper's fixed scenes, and file loading.

A :class:`Scene` holds the triangles the renderer casts rays against (walls and floor, in
world coordinates ``(x, y, z)``, cm, ``+y`` up) and the wall segments in the floor plane
that collisions and ground-truth distances use. The fixed scenes are ``PAPER.md`` §2's
readings: ``fig3`` and ``simple`` are a 60 x 30 cm box, ``complex`` a 90 x 60 cm box with
ten internal walls.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = [
    "FIG3_MOTION",
    "FIG3_POSE",
    "SCENES",
    "Scene",
    "SceneError",
    "box_walls",
    "floor_quad",
    "get_scene",
    "scene_from_walls",
    "wall_quad",
]

#: The Fig. 3 pose ``(x, z, heading_deg)`` in scene ``fig3`` (``PAPER.md`` §2).
FIG3_POSE: tuple[float, float, float] = (10.0, 5.0, 30.0)
#: The Fig. 3 motion ``(v cm/frame, omega deg/frame)``.
FIG3_MOTION: tuple[float, float] = (0.0, 30.0)

#: Default wall height in cm; the box has no ceiling.
DEFAULT_WALL_HEIGHT = 100.0


class SceneError(ValueError):
    """A scene, scene file or scene name is invalid."""


@dataclass(frozen=True)
class Scene:
    """A static environment.

    Attributes:
        triangles: ``(T, 3, 3)`` float64 vertices in world ``(x, y, z)`` cm.
        walls: ``(W, 4)`` float64 wall segments ``(x1, z1, x2, z2)`` in the floor plane, used
            for collisions and ground-truth ranges.
        spawn: ``(xmin, zmin, xmax, zmax)`` box inside which random start poses are drawn.
        name: A label for logs and plots.
    """

    triangles: Tensor
    walls: Tensor
    spawn: tuple[float, float, float, float]
    name: str = "scene"

    def __post_init__(self) -> None:
        if self.triangles.dim() != 3 or self.triangles.shape[1:] != (3, 3):
            raise SceneError(
                f"triangles: expected shape (T, 3, 3), got {tuple(self.triangles.shape)}"
            )
        if self.walls.dim() != 2 or self.walls.shape[1] != 4:
            raise SceneError(f"walls: expected shape (W, 4), got {tuple(self.walls.shape)}")
        if self.triangles.shape[0] == 0:
            raise SceneError("triangles: expected at least one triangle, got none")
        if not torch.isfinite(self.triangles).all() or not torch.isfinite(self.walls).all():
            raise SceneError("triangles/walls: expected finite coordinates, got NaN or inf")
        xmin, zmin, xmax, zmax = self.spawn
        if not (xmin < xmax and zmin < zmax):
            raise SceneError(
                f"spawn: expected [xmin, zmin, xmax, zmax] with xmin < xmax and zmin < zmax, "
                f"got {list(self.spawn)}"
            )


def wall_quad(x1: float, z1: float, x2: float, z2: float, height: float) -> Tensor:
    """Two triangles of a vertical wall from ``(x1, z1)`` to ``(x2, z2)``, ``0 <= y <= height``.

    Returns:
        ``(2, 3, 3)`` float64 triangles.
    """
    a = (x1, 0.0, z1)
    b = (x2, 0.0, z2)
    c = (x2, height, z2)
    d = (x1, height, z1)
    return torch.tensor([[a, b, c], [a, c, d]], dtype=torch.float64)


def floor_quad(xmin: float, zmin: float, xmax: float, zmax: float) -> Tensor:
    """Two triangles covering the floor rectangle at ``y = 0``. Returns ``(2, 3, 3)``."""
    a = (xmin, 0.0, zmin)
    b = (xmax, 0.0, zmin)
    c = (xmax, 0.0, zmax)
    d = (xmin, 0.0, zmax)
    return torch.tensor([[a, b, c], [a, c, d]], dtype=torch.float64)


def box_walls(size_x: float, size_z: float, center: tuple[float, float] = (0.0, 0.0)) -> list:
    """The four wall segments ``[x1, z1, x2, z2]`` of an axis-aligned box."""
    cx, cz = center
    x0, x1 = cx - size_x / 2, cx + size_x / 2
    z0, z1 = cz - size_z / 2, cz + size_z / 2
    return [[x0, z0, x1, z0], [x1, z0, x1, z1], [x1, z1, x0, z1], [x0, z1, x0, z0]]


def scene_from_walls(
    walls: Sequence[Sequence[float]],
    wall_height: float = DEFAULT_WALL_HEIGHT,
    spawn: Sequence[float] | None = None,
    name: str = "scene",
) -> Scene:
    """Build a scene of vertical wall quads and a floor covering the walls' bounding box.

    Args:
        walls: Wall segments ``[x1, z1, x2, z2]`` (cm).
        wall_height: Height of every wall (cm), positive.
        spawn: ``[xmin, zmin, xmax, zmax]`` for random start poses; defaults to the walls'
            bounding box.
        name: Label of the scene.
    """
    w = torch.as_tensor(walls, dtype=torch.float64)
    if w.dim() != 2 or w.shape[1] != 4 or w.shape[0] == 0:
        raise SceneError(
            f"walls: expected a non-empty list of [x1, z1, x2, z2], got shape {tuple(w.shape)}"
        )
    if not torch.isfinite(w).all():
        raise SceneError("walls: expected finite numbers, got NaN or inf")
    lengths = torch.hypot(w[:, 2] - w[:, 0], w[:, 3] - w[:, 1])
    if (lengths <= 0).any():
        bad = int(torch.nonzero(lengths <= 0)[0, 0])
        raise SceneError(f"walls[{bad}]: expected two distinct end points, got {w[bad].tolist()}")
    if not (isinstance(wall_height, int | float) and wall_height > 0):
        raise SceneError(f"wall_height: expected a positive number, got {wall_height!r}")
    xs = torch.cat([w[:, 0], w[:, 2]])
    zs = torch.cat([w[:, 1], w[:, 3]])
    bounds = (float(xs.min()), float(zs.min()), float(xs.max()), float(zs.max()))
    if bounds[0] == bounds[2] or bounds[1] == bounds[3]:
        raise SceneError("walls: expected walls spanning an area, got collinear axis walls")
    tris = [wall_quad(*row, height=float(wall_height)) for row in w.tolist()]
    tris.append(floor_quad(*bounds))
    spawn_t = tuple(float(s) for s in (spawn if spawn is not None else bounds))
    if len(spawn_t) != 4:
        raise SceneError(f"spawn: expected 4 numbers [xmin, zmin, xmax, zmax], got {spawn_t}")
    return Scene(torch.cat(tris), w, spawn_t, name)  # type: ignore[arg-type]


COMPLEX_INNER_WALLS: list[list[float]] = [
    [-25, -30, -25, -5],
    [-40, -15, -32, -22],
    [10, 20, 18, 28],
    [35, 12, 35, 0],
    [-12, -8, -20, 2],
    [25, 30, 25, 5],
    [-45, 15, -30, 15],
    [45, -15, 30, -15],
    [-6, 12, 6, 2],
    [2, -22, 12, -12],
]


def _simple(name: str = "simple") -> Scene:
    return scene_from_walls(box_walls(60.0, 30.0), name=name)


def _complex() -> Scene:
    return scene_from_walls(box_walls(90.0, 60.0) + COMPLEX_INNER_WALLS, name="complex")


#: Registry of the fixed scenes by name.
SCENES: dict[str, Callable[[], Scene]] = {
    "fig3": lambda: _simple("fig3"),
    "simple": _simple,
    "complex": _complex,
}


def get_scene(name: str) -> Scene:
    """A fixed scene by name (``fig3``, ``simple``, ``complex``).

    Raises:
        SceneError: for an unknown name, listing the valid ones.
    """
    try:
        return SCENES[name]()
    except KeyError:
        raise SceneError(
            f"scene: unknown name {name!r}; expected one of {sorted(SCENES)} "
            "or a path to a .toml or .obj file"
        ) from None
