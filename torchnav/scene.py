"""Scenes as triangle meshes: builders, the paper's fixed scenes, and file loading.

A :class:`Scene` holds the triangles the renderer casts rays against (walls and floor, in
world coordinates ``(x, y, z)``, cm, ``+y`` up) and the wall segments in the floor plane
that collisions and ground-truth distances use. The fixed scenes are ``docs/model.md`` §2's
readings: ``fig3`` and ``simple`` are a 60 x 30 cm box, ``complex`` a 90 x 60 cm box with
ten internal walls.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from layers.checks import InputError
from torchnav.io import load_toml_table

__all__ = [
    "DEFAULT_SLICE_HEIGHT", "DEFAULT_WALL_HEIGHT", "FIG3_MOTION", "FIG3_POSE", "FLOOR_TILT_DEG",
    "SCENES", "Scene", "SceneError", "SceneWarning", "box_walls", "floor_quad", "get_scene",
    "has_floor", "load_obj_scene", "load_scene", "load_toml_scene", "parse_obj", "scene_from_walls",
    "slice_walls", "wall_quad"
]  # fmt: skip

#: The Fig. 3 pose ``(x, z, heading_deg)`` in scene ``fig3`` (``docs/model.md`` §2).
FIG3_POSE: tuple[float, float, float] = (10.0, 5.0, 30.0)
#: The Fig. 3 motion ``(v cm/frame, omega deg/frame)``.
FIG3_MOTION: tuple[float, float] = (0.0, 30.0)

#: Default wall height in cm; the box has no ceiling.
DEFAULT_WALL_HEIGHT = 100.0
#: Height (cm) at which an OBJ mesh is sliced into wall segments: the camera height.
DEFAULT_SLICE_HEIGHT = 10.0


class SceneError(InputError):
    """A scene, scene file or scene name is invalid (an :class:`~layers.checks.InputError`,
    hence a :class:`ValueError`)."""


class SceneWarning(UserWarning):
    """A scene loads, but a sensor cannot work in it as it should (e.g. no floor)."""


@dataclass(frozen=True)
class Scene:
    """A static environment.

    Attributes:
        triangles: ``(T, 3, 3)`` float64 vertices in world ``(x, y, z)`` cm.
        walls: ``(W, 4)`` float64 wall segments ``(x1, z1, x2, z2)`` in the floor plane, used
            for collisions and ground-truth ranges.
        spawn: ``(xmin, zmin, xmax, zmax)`` box inside which random start poses are drawn.
        name: A label for logs and plots.
        textures: The surfaces' textures that differ from the defaults, material ->
            :class:`torchnav.textures.Texture` (``walls``, ``floor``, ``wallN``); only the
            image sensors (:mod:`torchnav.images`) use them.
    """

    triangles: Tensor
    walls: Tensor
    spawn: tuple[float, float, float, float]
    name: str = "scene"
    textures: dict[str, Any] = field(default_factory=dict, compare=False)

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

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """Floor-plane bounding box ``(xmin, zmin, xmax, zmax)`` of the walls (cm).

        Falls back to the triangles' ``x``/``z`` extent for a scene without wall segments.

        Example:
            >>> get_scene("fig3").bounds
            (-30.0, -15.0, 30.0, 15.0)
        """
        if self.walls.shape[0] > 0:
            xs = torch.cat([self.walls[:, 0], self.walls[:, 2]])
            zs = torch.cat([self.walls[:, 1], self.walls[:, 3]])
        else:
            xs = self.triangles[:, :, 0].reshape(-1)
            zs = self.triangles[:, :, 2].reshape(-1)
        return (float(xs.min()), float(zs.min()), float(xs.max()), float(zs.max()))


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
    if not (
        isinstance(wall_height, int | float)
        and not isinstance(wall_height, bool)
        and math.isfinite(wall_height)
        and wall_height > 0
    ):
        raise SceneError(f"wall_height: expected a finite positive number, got {wall_height!r}")
    xs = torch.cat([w[:, 0], w[:, 2]])
    zs = torch.cat([w[:, 1], w[:, 3]])
    bounds = (float(xs.min()), float(zs.min()), float(xs.max()), float(zs.max()))
    if bounds[0] == bounds[2] or bounds[1] == bounds[3]:
        raise SceneError("walls: expected walls spanning an area, got collinear axis walls")
    tris = [wall_quad(x1, z1, x2, z2, float(wall_height)) for x1, z1, x2, z2 in w.tolist()]
    tris.append(floor_quad(*bounds))
    spawn_t = tuple(float(s) for s in (spawn if spawn is not None else bounds))
    if len(spawn_t) != 4:
        raise SceneError(f"spawn: expected 4 numbers [xmin, zmin, xmax, zmax], got {spawn_t}")
    sx0, sz0, sx1, sz1 = spawn_t
    if sx1 <= bounds[0] or sx0 >= bounds[2] or sz1 <= bounds[1] or sz0 >= bounds[3]:
        # No start pose could ever be drawn there; fail now, not after 1e5 samples.
        raise SceneError(
            f"spawn: the box {list(spawn_t)} lies outside the walls' bounding box "
            f"{list(bounds)}; expected it to overlap the room"
        )
    return Scene(torch.cat(tris), w, (spawn_t[0], spawn_t[1], spawn_t[2], spawn_t[3]), name)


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


#: The scene files shipped with the package (``torchnav/scenes/NAME.toml``): each is a
#: scene by its name, as the fixed scenes are.
SHIPPED_SCENES = Path(__file__).parent / "scenes"

#: Registry of the scenes by name: the fixed scenes (``fig3``, ``simple``, ``complex``) and
#: the shipped scene files (``gallery``, ``l_room``).
SCENES: dict[str, Callable[[], Scene]] = {
    "fig3": lambda: _simple("fig3"),
    "simple": _simple,
    "complex": _complex,
    **{p.stem: (lambda p=p: load_toml_scene(p)) for p in sorted(SHIPPED_SCENES.glob("*.toml"))},
}


def get_scene(name: str) -> Scene:
    """A scene by name (:data:`SCENES`: ``fig3``, ``simple``, ``complex``, ``gallery``,
    ``l_room``).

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


#: Scene files already warned about for having no floor: ``(resolved path, slice height)``.
_WARNED_NO_FLOOR: set[tuple[str, float]] = set()

#: A triangle counts as floor when its normal is within this many degrees of vertical.
FLOOR_TILT_DEG = 30.0


def has_floor(triangles: Tensor, walls: Tensor, height: float) -> bool:
    """Whether some floor lies under the walls, for the flow sensor's ground plane.

    Floor is a triangle facing up (triangles are two-sided, so: a normal within
    :data:`FLOOR_TILT_DEG` of vertical) lying wholly below ``y = height`` whose floor-plane
    bounding box overlaps that of ``walls``.

    Shape:
        - triangles: ``(T, 3, 3)``; walls: ``(W, 4)``

    Example:
        >>> tri = torch.cat([wall_quad(0, 0, 10, 0, 50), floor_quad(0, -5, 10, 5)])
        >>> walls = slice_walls(tri, 10.0)
        >>> has_floor(tri, walls, 10.0), has_floor(tri[:2], walls, 10.0)
        (True, False)
    """
    tri = torch.as_tensor(triangles, dtype=torch.float64)
    if tri.shape[0] == 0 or walls.shape[0] == 0:
        return False
    n = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = torch.linalg.vector_norm(n, dim=1)
    flat = (n[:, 1].abs() >= math.cos(math.radians(FLOOR_TILT_DEG)) * norm) & (norm > 0)
    low = tri[:, :, 1].amax(dim=1) < height
    xs = torch.cat([walls[:, 0], walls[:, 2]])
    zs = torch.cat([walls[:, 1], walls[:, 3]])
    tx, tz = tri[:, :, 0], tri[:, :, 2]
    under = (
        (tx.amax(dim=1) > xs.min())
        & (tx.amin(dim=1) < xs.max())
        & (tz.amax(dim=1) > zs.min())
        & (tz.amin(dim=1) < zs.max())
    )
    return bool((flat & low & under).any())


def slice_walls(triangles: Tensor, height: float, merge: bool = True) -> Tensor:
    """Wall segments where the non-horizontal triangles cross the plane ``y = height``.

    Each such triangle with vertices on both sides of the plane (or on it) gives the segment
    where it meets the plane, ``(x1, z1, x2, z2)``; one touching it only at a vertex gives
    nothing. With ``merge``, collinear segments that overlap or touch are joined (a wall
    quad gives one wall), ordered along a canonical direction (angle in ``[0, pi)``).

    Args:
        triangles: World vertices ``(x, y, z)``, ``+y`` up.
        height: The slicing height ``y`` in cm (an OBJ scene uses the camera height, 10).
        merge: Join collinear overlapping or touching segments.

    Returns:
        float64 wall segments; ``W`` may be 0 when nothing crosses the plane.

    Shape:
        - triangles: ``(T, 3, 3)``
        - output: ``(W, 4)``

    Raises:
        SceneError: if ``triangles`` is not ``(T, 3, 3)`` or ``height`` is not finite.

    Example:
        >>> slice_walls(wall_quad(0.0, 0.0, 10.0, 0.0, 100.0), 10.0)
        tensor([[ 0.,  0., 10.,  0.]], dtype=torch.float64)
    """
    tri = torch.as_tensor(triangles, dtype=torch.float64)
    if tri.dim() != 3 or tri.shape[1:] != (3, 3):
        raise SceneError(f"triangles: expected shape (T, 3, 3), got {tuple(tri.shape)}")
    if isinstance(height, bool) or not isinstance(height, int | float) or not math.isfinite(height):
        raise SceneError(f"height: expected a finite number of cm, got {height!r}")
    if tri.shape[0] == 0:
        return torch.zeros(0, 4, dtype=torch.float64)
    scale = max(1.0, float(tri.abs().max()))
    eps = 1e-9 * scale
    s = tri[:, :, 1] - height
    s = torch.where(s.abs() <= eps, torch.zeros_like(s), s)
    crosses = (s.amin(dim=1) <= 0) & (s.amax(dim=1) >= 0) & (s != 0).any(dim=1)
    segments: list[tuple[float, float, float, float]] = []
    for verts, dist in zip(tri[crosses].tolist(), s[crosses].tolist(), strict=True):
        points: list[tuple[float, float]] = []
        for k in range(3):
            a, b = verts[k], verts[(k + 1) % 3]
            sa, sb = dist[k], dist[(k + 1) % 3]
            if sa == 0:
                points.append((a[0], a[2]))
            elif sa * sb < 0:
                w = sa / (sa - sb)
                points.append((a[0] + w * (b[0] - a[0]), a[2] + w * (b[2] - a[2])))
        unique: list[tuple[float, float]] = []
        for p in points:
            if all(math.hypot(p[0] - q[0], p[1] - q[1]) > eps for q in unique):
                unique.append(p)
        if len(unique) == 2:
            (x1, z1), (x2, z2) = unique
            segments.append((x1, z1, x2, z2))
    if merge:
        segments = _merge_collinear(segments, eps)
    if not segments:
        return torch.zeros(0, 4, dtype=torch.float64)
    return torch.tensor(segments, dtype=torch.float64)


def _merge_collinear(
    segments: list[tuple[float, float, float, float]], eps: float
) -> list[tuple[float, float, float, float]]:
    """Join collinear segments whose intervals overlap or touch (within ``eps`` cm)."""
    angle_tol = 1e-7
    keyed = []
    for seg in segments:
        x1, z1, x2, z2 = seg
        theta = math.atan2(z2 - z1, x2 - x1) % math.pi
        if theta > math.pi - angle_tol:
            theta -= math.pi
        keyed.append((theta, seg))
    keyed.sort(key=lambda item: item[0])
    out: list[tuple[float, float, float, float]] = []
    i = 0
    while i < len(keyed):
        j = i + 1
        while j < len(keyed) and keyed[j][0] - keyed[j - 1][0] <= angle_tol:
            j += 1
        theta0 = keyed[i][0]
        ux, uz = math.cos(theta0), math.sin(theta0)
        lines = []  # (offset, start, end, start point, end point)
        for _, (x1, z1, x2, z2) in keyed[i:j]:
            c = -uz * x1 + ux * z1
            a, b = ux * x1 + uz * z1, ux * x2 + uz * z2
            pa, pb = (x1, z1), (x2, z2)
            if a > b:
                a, b, pa, pb = b, a, pb, pa
            lines.append((c, a, b, pa, pb))
        lines.sort(key=lambda item: item[0])
        k = 0
        while k < len(lines):
            m = k + 1
            while m < len(lines) and lines[m][0] - lines[m - 1][0] <= eps:
                m += 1
            group = sorted(lines[k:m], key=lambda item: item[1])
            _, _, end, p_start, p_end = group[0]
            for _, a, b, pa, pb in group[1:]:
                if a <= end + eps:
                    if b > end:
                        end, p_end = b, pb
                else:
                    out.append((p_start[0], p_start[1], p_end[0], p_end[1]))
                    end, p_start, p_end = b, pa, pb
            out.append((p_start[0], p_start[1], p_end[0], p_end[1]))
            k = m
        i = j
    return out


def load_scene(
    spec: str | os.PathLike[str], *, slice_height: float = DEFAULT_SLICE_HEIGHT
) -> Scene:
    """A scene from a fixed name or from a ``.toml`` or ``.obj`` file.

    Args:
        spec: A name of :data:`SCENES` (``simple``, ``l_room``, ...), or a path to a TOML wall
            list (:func:`load_toml_scene`) or a Wavefront OBJ mesh (:func:`load_obj_scene`).
            The extension decides the format (case-insensitive).
        slice_height: For OBJ meshes, the height at which the mesh is sliced into wall
            segments (default the camera height, 10 cm).

    Raises:
        SceneError: for an unknown name (listing the valid ones), a missing file, an
            unknown extension, or any problem with the file's contents (one sentence naming
            the file and the problem).

    Example:
        >>> load_scene("complex").walls.shape
        torch.Size([14, 4])
    """
    if isinstance(spec, str) and spec in SCENES:
        return SCENES[spec]()
    if not isinstance(spec, str | os.PathLike):
        raise SceneError(
            f"scene: expected a scene name or a path, got {type(spec).__name__} {spec!r}"
        )
    path = Path(spec)
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".obj"):
        if suffix or path.is_file():
            raise SceneError(
                f"{path}: unknown scene file extension {suffix or '(none)'!r}; "
                "expected .toml or .obj"
            )
        get_scene(str(spec))  # raises the unknown-name error listing the valid names
    if not path.exists():
        raise SceneError(f"{path}: no such scene file")
    if not path.is_file():
        raise SceneError(f"{path}: not a regular file")
    if suffix == ".toml":
        return load_toml_scene(path)
    return load_obj_scene(path, slice_height=slice_height)


_TOML_KEYS = ("walls", "wall_height", "spawn", "name", "textures")


def load_toml_scene(path: str | os.PathLike[str]) -> Scene:
    """A scene from a TOML wall list (``docs/model.md`` §2, "Scene files").

    The file holds ``walls = [[x1, z1, x2, z2], ...]`` (cm, required), and optionally
    ``wall_height`` (cm, default 100), ``spawn = [xmin, zmin, xmax, zmax]`` (default: the
    walls' bounding box), ``name`` (default: the file's stem) and a ``[textures]`` table
    for the image sensors (:func:`torchnav.textures.parse_textures`). Each wall becomes a
    vertical quad of ``wall_height``; a floor covers the walls' bounding box
    (:func:`scene_from_walls`). Other keys are rejected.

    Example:
        ``walls = [[-30, -15, 30, -15], [30, -15, 30, 15], [30, 15, -30, 15],
        [-30, 15, -30, -15]]`` is the ``simple`` box.

    Raises:
        SceneError: for an unreadable file, invalid or truncated TOML, a missing ``walls``
            key, an unknown key, wrong types, a wall without exactly four numbers, NaN or
            infinite values, a non-positive wall height or a bad spawn box.
    """
    path = Path(path)
    text = _read_text(path)
    data = load_toml_table(text, path, _TOML_KEYS, SceneError)
    if "walls" not in data:
        raise SceneError(
            f"{path}: missing the required key 'walls' (a list of [x1, z1, x2, z2] in cm)"
        )
    walls_raw = data["walls"]
    if not isinstance(walls_raw, list) or not walls_raw:
        raise SceneError(
            f"{path}: 'walls' must be a non-empty list of [x1, z1, x2, z2], "
            f"got {_describe(walls_raw)}"
        )
    walls = [
        _numbers(path, f"walls[{i}]", w, 4, "[x1, z1, x2, z2]") for i, w in enumerate(walls_raw)
    ]
    wall_height = data.get("wall_height", DEFAULT_WALL_HEIGHT)
    if not _is_number(wall_height) or not math.isfinite(wall_height) or wall_height <= 0:
        raise SceneError(
            f"{path}: 'wall_height' must be a positive number of cm, got {_describe(wall_height)}"
        )
    spawn = None
    if "spawn" in data:
        spawn = _numbers(path, "spawn", data["spawn"], 4, "[xmin, zmin, xmax, zmax]")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise SceneError(f"{path}: 'name' must be a non-empty string, got {_describe(name)}")
    try:
        scene = scene_from_walls(walls, float(wall_height), spawn, name)
    except SceneError as exc:
        raise SceneError(f"{path}: {exc}") from None
    if "textures" in data:
        from torchnav.textures import TextureError, parse_textures

        try:
            scene = replace(scene, textures=parse_textures(data["textures"], len(walls)))
        except TextureError as exc:
            raise SceneError(f"{path}: {exc}") from None
    return scene


def load_obj_scene(
    path: str | os.PathLike[str], *, slice_height: float = DEFAULT_SLICE_HEIGHT
) -> Scene:
    """A scene from a Wavefront OBJ mesh (``y`` up, cm), used as it is (``docs/model.md`` §2).

    The triangles are the mesh's faces (:func:`parse_obj`). The wall segments used for
    collisions come from slicing the non-horizontal triangles at ``y = slice_height``
    (:func:`slice_walls`); the spawn box is their bounding box; the name is the file's
    stem. A mesh without a floor (:func:`has_floor`) renders "sky" below the horizon, where
    the flow sensor finds no ground: it cannot measure its speed and reads the far range
    with confidence 0. Such a mesh loads with a :class:`SceneWarning` naming the file, the
    first time that file (at that slicing height) is loaded in the process.

    Raises:
        SceneError: for an unreadable file, any problem :func:`parse_obj` reports, or a
            mesh with no wall crossing ``y = slice_height``.
    """
    path = Path(path)
    if (
        isinstance(slice_height, bool)
        or not isinstance(slice_height, int | float)
        or not math.isfinite(slice_height)
    ):
        raise SceneError(f"slice_height: expected a finite number of cm, got {slice_height!r}")
    triangles = parse_obj(_read_text(path), source=str(path))
    walls = slice_walls(triangles, float(slice_height))
    if walls.shape[0] == 0:
        raise SceneError(
            f"{path}: no wall of the mesh crosses the slicing height y = {slice_height} cm"
        )
    ends = torch.cat([walls[:, 0:2], walls[:, 2:4]])
    xmin, zmin = (float(v) for v in ends.amin(dim=0))
    xmax, zmax = (float(v) for v in ends.amax(dim=0))
    if not (xmin < xmax and zmin < zmax):
        raise SceneError(
            f"{path}: the walls at y = {slice_height} cm span no area (they lie on one "
            "axis-parallel line), so there is no spawn box"
        )
    try:
        scene = Scene(triangles, walls, (xmin, zmin, xmax, zmax), path.stem)
    except SceneError as exc:
        raise SceneError(f"{path}: {exc}") from None
    key = (str(path.resolve()), float(slice_height))
    if key not in _WARNED_NO_FLOOR and not has_floor(triangles, walls, float(slice_height)):
        _WARNED_NO_FLOOR.add(key)
        warnings.warn(
            f"{path}: the mesh has no floor (no upward-facing triangle below y = "
            f"{slice_height:g} cm under the walls); the flow sensor sees no ground, so its "
            "distances come from its no-ground rule alone (FlowParams.no_ground: the floor's "
            "visibility bound, or the far range)",
            SceneWarning,
            stacklevel=2,
        )
    return scene


def parse_obj(text: str, source: str = "<obj>") -> Tensor:
    """Triangles of a Wavefront OBJ text: its ``v`` and ``f`` statements.

    ``v x y z [w]`` defines a vertex (extra numbers, e.g. colours, are ignored);
    ``f i j k ...`` a face, whose references may be ``i``, ``i/t``, ``i//n`` or ``i/t/n``
    (only the vertex index ``i`` is used), 1-based, negative indices counting back from the
    last vertex defined so far. Faces with more than three vertices are fan-triangulated
    ``(v0, vk, vk+1)``. Comments (``#``), line continuations (``\\``) and all other
    statements (``vt``, ``vn``, ``o``, ``g``, ``s``, ``usemtl``, ``l``, ...) are skipped.

    Args:
        text: The file's contents.
        source: Name used in error messages (the path).

    Returns:
        float64 triangles in file order.

    Shape:
        - output: ``(T, 3, 3)``

    Raises:
        SceneError: for a malformed ``v`` or ``f`` line, NaN or infinite coordinates, an
            index of 0 or out of range, a face with fewer than three vertices, a zero-area
            triangle, or no faces at all.

    Example:
        >>> parse_obj("v 0 0 0\\nv 1 0 0\\nv 1 1 0\\nv 0 1 0\\nf 1 2 3 4\\n").shape
        torch.Size([2, 3, 3])
    """
    vertices: list[tuple[float, float, float]] = []
    faces: list[tuple[int, int, int, int]] = []  # (line number, i, j, k), 0-based indices
    pending = ""
    first_line = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0]
        if not pending:
            first_line = lineno
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        line, pending = pending + line, ""
        tokens = line.split()
        if not tokens:
            continue
        where = f"{source}, line {first_line}"
        if tokens[0] == "v":
            try:
                xyz = tuple(float(t) for t in tokens[1:4])
            except ValueError:
                xyz = ()
            if len(xyz) != 3:
                raise SceneError(
                    f"{where}: expected 'v x y z' with three numbers, got {line.strip()!r}"
                )
            if not all(math.isfinite(c) for c in xyz):
                raise SceneError(
                    f"{where}: expected finite vertex coordinates, got {line.strip()!r}"
                )
            vertices.append((xyz[0], xyz[1], xyz[2]))
        elif tokens[0] == "f":
            refs = []
            for tok in tokens[1:]:
                try:
                    idx = int(tok.split("/", 1)[0])
                except ValueError:
                    raise SceneError(
                        f"{where}: expected integer vertex indices in 'f', got {tok!r}"
                    ) from None
                if idx == 0:
                    raise SceneError(f"{where}: vertex index 0 is invalid (indices start at 1)")
                if idx < 0:
                    if -idx > len(vertices):
                        raise SceneError(
                            f"{where}: vertex index {idx} out of range: only "
                            f"{len(vertices)} vertices defined before this face"
                        )
                    idx = len(vertices) + idx
                else:
                    idx -= 1
                refs.append(idx)
            if len(refs) < 3:
                raise SceneError(f"{where}: a face needs at least 3 vertices, got {len(refs)}")
            for k in range(1, len(refs) - 1):
                faces.append((first_line, refs[0], refs[k], refs[k + 1]))
    if pending.strip():
        raise SceneError(f"{source}, line {first_line}: file ends inside a continued line")
    if not faces:
        raise SceneError(f"{source}: no faces ('f' lines) found; expected a triangle mesh")
    n = len(vertices)
    for lineno, *face in faces:
        bad = [i + 1 for i in face if i >= n]
        if bad:
            raise SceneError(
                f"{source}, line {lineno}: vertex index {bad[0]} out of range "
                f"(the file defines {n} vertices)"
            )
    verts = torch.tensor(vertices, dtype=torch.float64)
    index = torch.tensor([f[1:] for f in faces], dtype=torch.long)
    tri = verts[index]
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    area2 = torch.linalg.vector_norm(torch.linalg.cross(e1, e2), dim=1)
    longest = torch.stack(
        [e1.norm(dim=1), e2.norm(dim=1), (tri[:, 2] - tri[:, 1]).norm(dim=1)], dim=1
    ).amax(dim=1)
    degenerate = area2 <= 1e-12 * longest.square()
    if bool(degenerate.any()):
        k = int(torch.nonzero(degenerate)[0, 0])
        raise SceneError(
            f"{source}, line {faces[k][0]}: face gives a zero-area triangle "
            f"{[[round(c, 6) for c in v] for v in tri[k].tolist()]}"
        )
    return tri


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError(f"{path}: no such scene file") from None
    except UnicodeDecodeError:
        raise SceneError(f"{path}: not a UTF-8 text file") from None
    except OSError as exc:
        raise SceneError(f"{path}: cannot read the file ({exc.strerror or exc})") from None


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _describe(value: object) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(value).__name__} {text}"


def _numbers(path: Path, what: str, value: object, count: int, form: str) -> list[float]:
    if not isinstance(value, list):
        raise SceneError(
            f"{path}: '{what}' must be a list of {count} numbers {form}, got {_describe(value)}"
        )
    if len(value) != count:
        raise SceneError(
            f"{path}: '{what}' must have exactly {count} numbers {form}, got {len(value)}"
        )
    if not all(_is_number(v) for v in value):
        raise SceneError(f"{path}: '{what}' must hold numbers only {form}, got {value!r}")
    if not all(math.isfinite(v) for v in value):
        raise SceneError(f"{path}: '{what}' must hold finite numbers, got {value!r}")
    return [float(v) for v in value]
