"""Batched ray casting: Möller–Trumbore ray–triangle tests, depth images, ground-truth ranges.

Depth images (``docs/model.md`` §2) cast one ray per pixel against the scene's triangles;
ground-truth distances (§1) are ranges in the floor plane to the wall segments the collision
check uses. Everything is vectorized over rays x triangles and chunked over rays (bounded
memory whatever the batch), on the device and in the floating dtype of the inputs
(``float64`` by default, ``float32`` allowed). ``method="mesh"`` casts every ray against
every triangle (the reference); ``method="walls"`` is exact for vertical walls of one height
on a flat floor (:func:`scene_from_walls`, TOML scenes, the fixed scenes) seen from no higher
than the walls: a pixel column's nearest wall is one 2-D cast, a pixel's depth that wall's or
the floor's ``f hcam / y``. ``method="auto"`` (the default) takes the walls path where it is
exact (:func:`wall_geometry`); the tests show both equal to ``1e-9``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor

from layers.checks import InputError
from torchnav.camera import Camera
from torchnav.rig import DIRECTIONS_DEG
from torchnav.scene import Scene, SceneError, scene_from_walls

__all__ = [
    "DEFAULT_PAIRS_PER_CHUNK", "EDGE_TOL", "METHODS", "PARALLEL_TOL", "ColumnGrid",
    "RenderError", "WallGeometry", "check_pitch", "check_poses", "default_chunk_size",
    "ground_truth_distances", "gt_mesh", "gt_walls", "prepare_mesh", "ray_triangle_intersect",
    "render_depth", "render_mesh", "render_walls", "segment_hits", "wall_geometry"
]  # fmt: skip

#: Rendering paths accepted by :func:`render_depth` and :func:`ground_truth_distances`.
METHODS: tuple[str, ...] = ("auto", "mesh", "walls")

#: Ray–triangle pairs evaluated at once by default (``chunk_size = this // T`` rays).
#: At about 80 bytes per pair in float64 that is a 20 MiB working set, small enough to
#: stay in the allocator's cache (larger chunks measured slower on CPU).
DEFAULT_PAIRS_PER_CHUNK = 2**18

#: Barycentric slack by dtype: edges count as inside up to this fraction of the triangle.
EDGE_TOL = {torch.float64: 1e-9, torch.float32: 1e-5}
#: A ray whose direction makes ``|cos(angle to the normal)| <= this`` is parallel: no hit.
PARALLEL_TOL = {torch.float64: 1e-12, torch.float32: 1e-6}


class RenderError(InputError):
    """An argument of a rendering function has the wrong type, shape or value (also a
    :class:`ValueError`)."""


def default_chunk_size(num_triangles: int) -> int:
    """Rays per chunk used when ``chunk_size`` is ``None``: ``DEFAULT_PAIRS_PER_CHUNK // T``."""
    return max(1, DEFAULT_PAIRS_PER_CHUNK // max(1, num_triangles))


def ray_triangle_intersect(
    origins: Tensor,
    directions: Tensor,
    triangles: Tensor,
    t_max: float = math.inf,
    chunk_size: int | None = None,
) -> Tensor:
    """Nearest ray–triangle hit parameter by the Möller–Trumbore barycentric test.

    For the ray ``o + t d`` and the triangle ``(v0, v1, v2)`` with edges ``e1 = v1 - v0``,
    ``e2 = v2 - v0`` and ``s = o - v0``, Möller–Trumbore computes ``p = d x e2``,
    ``q = s x e1``, ``det = e1 . p``, ``u = s . p / det``, ``v = d . q / det`` and
    ``t = e2 . q / det``, and reports a hit where ``u >= 0``, ``v >= 0``, ``u + v <= 1`` and
    ``t > 0``; here each of the four is bilinear in a per-ray feature ``(d, o x d, o, 1)``
    and a per-triangle column (:func:`_triangle_table`), so a chunk of pairs is one matrix
    product, in coordinates centred on the triangles' bounding box. Edges and vertices are
    inside with a slack of :data:`EDGE_TOL` (no ray slips through a shared edge); a ray
    within :data:`PARALLEL_TOL` of a triangle's plane, a zero-area triangle, and hits at
    ``t <= 0`` or ``t > t_max`` are no hit. ``t`` is in units of ``|d|``. Extra memory: about
    80 bytes per ray–triangle pair of a chunk (float64).

    Args:
        origins: Ray origins.
        directions: Ray directions (need not be unit length; non-zero).
        triangles: Triangle vertices ``(v0, v1, v2)``.
        t_max: Hits farther than this ray parameter are ignored (``inf``: none ignored).
        chunk_size: Rays per chunk; ``None`` picks ``default_chunk_size(T)``.

    Returns:
        The smallest hit parameter ``t`` per ray, ``+inf`` where no triangle is hit in
        ``(0, t_max]``. In the dtype and on the device of ``origins`` (float64 if it is
        not floating); ``directions`` and ``triangles`` are converted to it.

    Shape:
        - origins: ``(R, 3)``
        - directions: ``(R, 3)``
        - triangles: ``(T, 3, 3)``
        - output: ``(R,)``

    Raises:
        RenderError: on wrong shapes, non-finite values, zero directions, a non-positive
            ``t_max`` or a bad ``chunk_size``.

    Example:
        >>> tri = torch.tensor([[[0.0, 0.0, 5.0], [1.0, 0.0, 5.0], [0.0, 1.0, 5.0]]])
        >>> o = torch.zeros(2, 3, dtype=torch.float64)
        >>> d = torch.tensor([[0.1, 0.1, 1.0], [-0.1, 0.0, 1.0]], dtype=torch.float64)
        >>> ray_triangle_intersect(o, d, tri)
        tensor([5., inf], dtype=torch.float64)
    """
    o = _as_float_tensor("origins", origins, None, None)
    d = _as_float_tensor("directions", directions, o.dtype, o.device)
    tri = _as_float_tensor("triangles", triangles, o.dtype, o.device)
    if o.dim() != 2 or o.shape[1] != 3:
        raise RenderError(f"origins: expected shape (R, 3), got {tuple(o.shape)}")
    if d.shape != o.shape:
        raise RenderError(
            f"directions: expected shape {tuple(o.shape)} like origins, got {tuple(d.shape)}"
        )
    if tri.dim() != 3 or tri.shape[1:] != (3, 3):
        raise RenderError(f"triangles: expected shape (T, 3, 3), got {tuple(tri.shape)}")
    for name, value in (("origins", o), ("directions", d), ("triangles", tri)):
        if not bool(torch.isfinite(value).all()):
            raise RenderError(f"{name}: expected finite values, got NaN or inf")
    if isinstance(t_max, bool) or not isinstance(t_max, int | float) or not t_max > 0:
        raise RenderError(f"t_max: expected a positive number or inf, got {t_max!r}")
    chunk = _check_chunk_size(chunk_size, tri.shape[0])
    dnorm = torch.linalg.vector_norm(d, dim=1)
    if bool((dnorm == 0).any()):
        bad = int(torch.nonzero(dnorm == 0)[0, 0])
        raise RenderError(f"directions[{bad}]: expected a non-zero vector, got (0, 0, 0)")
    # Cast unit rays (so the parallel test is an angle), then rescale t to units of |d|.
    t = _intersect(o, d / dnorm[:, None], tri, math.inf, chunk) / dnorm
    return t.masked_fill_(t > t_max, math.inf)


def _triangle_table(tri: Tensor, edge_tol: float) -> Tensor:
    """The ``(10, 5 T)`` matrix mapping ray features ``(d, m, o, 1)`` to ``det, U, V, W, Tn``.

    ``U = s . p`` and ``V = d . q`` are Möller–Trumbore's barycentric numerators of ``v1``
    and ``v2``, ``W = det - U - V`` that of ``v0``, ``Tn = e2 . q``; the edge slack is
    folded in (``U + edge_tol * det`` etc., i.e. ``u + edge_tol``). Columns are scaled by
    ``1 / |n|``, which leaves ``u, v, t`` unchanged and makes ``det`` minus the cosine of
    the angle between a unit ray and the normal. Zero-area triangles are dropped.
    """
    v0, v1, v2 = tri.unbind(1)
    e1 = v1 - v0
    e2 = v2 - v0
    n = torch.linalg.cross(e1, e2)
    nn = torch.linalg.vector_norm(n, dim=1)
    scale_ref = torch.linalg.vector_norm(e1, dim=1) * torch.linalg.vector_norm(e2, dim=1)
    keep = nn > 64 * torch.finfo(tri.dtype).eps * scale_ref
    v0, e1, e2, n, nn = v0[keep], e1[keep], e2[keep], n[keep], nn[keep]
    c1 = torch.linalg.cross(e1, v0)
    c2 = torch.linalg.cross(e2, v0)
    table = tri.new_zeros(10, 5, v0.shape[0])
    table[0:3, 0] = -n.T  # det = e1 . (d x e2) = -d . n
    table[0:3, 1] = -c2.T  # U = s . p = m . e2 - d . (e2 x v0)
    table[3:6, 1] = e2.T
    table[0:3, 2] = c1.T  # V = d . q = -m . e1 + d . (e1 x v0)
    table[3:6, 2] = -e1.T
    table[:, 3] = table[:, 0] - table[:, 1] - table[:, 2]  # W = det - U - V
    table[:, 1:4] += edge_tol * table[:, 0:1]
    table[6:9, 4] = n.T  # Tn = e2 . q = o . n - v0 . n
    table[9, 4] = -(v0 * n).sum(1)
    table /= nn
    return table.reshape(10, -1)


def prepare_mesh(tri: Tensor) -> tuple[Tensor, Tensor]:
    """``(centre, table)`` of :func:`_intersect` for ``tri``: build once, cast many times."""
    centre = 0.5 * (tri.amax(dim=(0, 1)) + tri.amin(dim=(0, 1)))
    return centre, _triangle_table(tri - centre, EDGE_TOL[tri.dtype])


def _intersect(
    o: Tensor,
    d: Tensor,
    tri: Tensor,
    t_max: float,
    chunk: int,
    mesh: tuple[Tensor, Tensor] | None = None,
) -> Tensor:
    """Core of :func:`ray_triangle_intersect` on validated inputs with unit ``d``.

    ``mesh`` is :func:`prepare_mesh` of ``tri`` (built here when ``None``).
    """
    r = o.shape[0]
    out = o.new_full((r,), math.inf)
    if r == 0 or tri.shape[0] == 0:
        return out
    centre, table = prepare_mesh(tri) if mesh is None else mesh
    t = table.shape[1] // 5
    if t == 0:
        return out
    par_tol = PARALLEL_TOL[o.dtype]
    for start in range(0, r, chunk):
        stop = min(start + chunk, r)
        oc = o[start:stop] - centre
        dc = d[start:stop]
        feats = torch.cat([dc, torch.linalg.cross(oc, dc), oc, oc.new_ones(stop - start, 1)], dim=1)
        res = (feats @ table).view(stop - start, 5, t)
        det = res[:, 0]
        q = res[:, 1:5].mul_(det.reciprocal()[:, None])  # u + tol, v + tol, w + tol, t
        lowest = torch.minimum(torch.minimum(q[:, 0], q[:, 1]), torch.minimum(q[:, 2], q[:, 3]))
        hit = lowest > 0
        hit &= det.abs_() > par_tol
        out[start:stop] = torch.where(hit, q[:, 3], math.inf).amin(dim=1)
    if math.isfinite(t_max):
        out.masked_fill_(out > t_max, math.inf)
    return out


@dataclass(frozen=True)
class WallGeometry:
    """A scene of vertical walls of one height on a flat floor, as 2-D data.

    Attributes:
        walls: ``(W, 4)`` wall segments ``(x1, z1, x2, z2)`` in cm.
        height: The walls' height in cm (they stand on the floor ``y = 0``).
        floor: ``(xmin, zmin, xmax, zmax)``, the floor rectangle (the walls' bounding box).
    """

    walls: Tensor
    height: float
    floor: tuple[float, float, float, float]
    #: ``(ax, az, ex, ez, |e|)`` per wall: start point, edge vector and length (derived).
    parts: tuple[Tensor, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        ax, az = self.walls[:, 0], self.walls[:, 1]
        ex, ez = self.walls[:, 2] - ax, self.walls[:, 3] - az
        object.__setattr__(self, "parts", (ax, az, ex, ez, torch.hypot(ex, ez)))

    def to(self, dtype: torch.dtype, device: torch.device | str | None = None) -> WallGeometry:
        """The same geometry with ``walls`` in ``dtype`` on ``device``."""
        return WallGeometry(self.walls.to(dtype=dtype, device=device), self.height, self.floor)


#: ``wall_geometry`` results by the identity of a scene's tensors (kept alive here, so an id
#: is never reused while cached).
_GEOMETRY_CACHE: dict[tuple[int, int], tuple[Tensor, Tensor, WallGeometry | None]] = {}


def wall_geometry(scene: Scene) -> WallGeometry | None:
    """The scene as walls on a floor, or ``None`` where the walls path would not be exact.

    A scene qualifies when its triangles are exactly those :func:`scene_from_walls` builds
    from its wall segments (vertical quads of one height, in order, then the floor covering
    their bounding box) — the fixed scenes and TOML scene files. OBJ meshes never qualify
    unless they are that very mesh. The result is cached per scene (float64, on the CPU).

    Example:
        >>> from torchnav.scene import get_scene
        >>> g = wall_geometry(get_scene("simple"))
        >>> g.height, g.floor, tuple(g.walls.shape)
        (100.0, (-30.0, -15.0, 30.0, 15.0), (4, 4))
    """
    if not isinstance(scene, Scene):
        raise RenderError(f"scene: expected a torchnav Scene, got {type(scene).__name__}")
    key = (id(scene.triangles), id(scene.walls))
    hit = _GEOMETRY_CACHE.get(key)
    if hit is not None and hit[0] is scene.triangles and hit[1] is scene.walls:
        return hit[2]
    geom = _detect_walls(scene)
    if len(_GEOMETRY_CACHE) >= 64:
        _GEOMETRY_CACHE.clear()
    _GEOMETRY_CACHE[key] = (scene.triangles, scene.walls, geom)
    return geom


def _detect_walls(scene: Scene) -> WallGeometry | None:
    tri = scene.triangles.detach().to(device="cpu", dtype=torch.float64)
    walls = scene.walls.detach().to(device="cpu", dtype=torch.float64)
    n = walls.shape[0]
    if n == 0 or tri.shape[0] != 2 * n + 2:
        return None
    height = float(tri[0, 2, 1])
    if not (math.isfinite(height) and height > 0):
        return None
    try:
        rebuilt = scene_from_walls(walls.tolist(), height)
    except SceneError:
        return None
    if not torch.equal(rebuilt.triangles, tri):
        return None
    xs = torch.cat([walls[:, 0], walls[:, 2]])
    zs = torch.cat([walls[:, 1], walls[:, 3]])
    floor = (float(xs.min()), float(zs.min()), float(xs.max()), float(zs.max()))
    return WallGeometry(walls, height, floor)


def _cast_segments(ox: Tensor, oz: Tensor, dx: Tensor, dz: Tensor, geom: WallGeometry) -> Tensor:
    """Nearest ``s > 0`` where the rays ``(ox, oz) + s (dx, dz)`` meet a wall segment.

    ``s`` is in units of ``|(dx, dz)|``; ``+inf`` where no segment is met. A ray parallel to
    a segment (``|sin|`` of the angle at most the mesh path's parallel tolerance) does not
    meet it; a segment's end points are inside with the mesh path's edge slack.

    Shape:
        - ox, oz: ``(B, 1)``; dx, dz: ``(B, K)``; ``geom.walls``: ``(W, 4)``
        - output: ``(B, K)``
    """
    if geom.walls.shape[0] == 0:
        return torch.full_like(dx, math.inf)
    return segment_hits(ox, oz, dx, dz, geom).amin(dim=-1)


def segment_hits(ox: Tensor, oz: Tensor, dx: Tensor, dz: Tensor, geom: WallGeometry) -> Tensor:
    """:func:`_cast_segments`'s ``s`` for every wall, ``+inf`` where a wall is not met.

    Shape:
        - ox, oz: ``(B, 1)``; dx, dz: ``(B, K)``; ``geom.walls``: ``(W, 4)``, ``W >= 1``
        - output: ``(B, K, W)``
    """
    ax, az, ex, ez, elen = geom.parts
    aox = (ax - ox).unsqueeze(1)  # [B,1,W]
    aoz = (az - oz).unsqueeze(1)
    dxe, dze = dx.unsqueeze(-1), dz.unsqueeze(-1)  # [B,K,1]
    denom = dxe * ez - dze * ex  # d x e
    s = (aox * ez - aoz * ex) / denom  # (a - o) x e / (d x e)
    u = (aox * dze - aoz * dxe) / denom  # (a - o) x d / (d x e)
    tol = EDGE_TOL[dx.dtype]
    par = (PARALLEL_TOL[dx.dtype] * torch.hypot(dx, dz)).unsqueeze(-1) * elen
    hit = (denom.abs() > par) & (s > 0) & (u >= -tol) & (u <= 1 + tol)
    return torch.where(hit, s, math.inf)


def _floor_interval(
    ox: Tensor, oz: Tensor, dx: Tensor, dz: Tensor, rect: tuple[float, float, float, float]
) -> tuple[Tensor, Tensor]:
    """``[s_in, s_out]``: where the rays ``o + s d`` run over the floor rectangle (slabs)."""
    lo = torch.full_like(dx, -math.inf)
    hi = torch.full_like(dx, math.inf)
    for o, d, a, b in ((ox, dx, rect[0], rect[2]), (oz, dz, rect[1], rect[3])):
        flat = d == 0
        inside = (o >= a) & (o <= b)
        safe = torch.where(flat, 1.0, d)
        t1 = (a - o) / safe
        t2 = (b - o) / safe
        t_lo = torch.where(flat, torch.where(inside, -math.inf, math.inf), torch.minimum(t1, t2))
        t_hi = torch.where(flat, torch.where(inside, math.inf, -math.inf), torch.maximum(t1, t2))
        lo = torch.maximum(lo, t_lo)
        hi = torch.minimum(hi, t_hi)
    return lo, hi


class ColumnGrid:
    """Per-camera constants of the walls renderer for a set of pixel columns.

    With a pitch ``p`` (rad, down positive) the ray through ``(x, y, f)`` runs horizontally
    along ``x right + (f cos p - y sin p) forward`` (:attr:`fwd`, per row) and falls by
    ``y cos p + f sin p`` (:attr:`drop`) per unit of the ray parameter ``s`` (depth
    ``Z = s f``); level (``p = 0``): ``f`` and ``y``.
    """

    def __init__(
        self, camera: Camera, dtype: torch.dtype, device: torch.device, columns: Tensor | None,
        pitch: float = 0.0,
    ) -> None:  # fmt: skip
        x, y = camera.grid(dtype, device)
        xs = x[0] if columns is None else x[0, columns]
        ys = y[:, 0]
        f = camera.focal_length
        self.xs = xs  # [C]
        self.ys = ys[:, None]  # [H,1]
        self.norm = torch.sqrt(xs * xs + self.ys * self.ys + f * f)  # [H,C] |(x, y, f)|
        self.pitch = float(pitch)
        if self.pitch == 0:
            self.fwd = None
            self.drop = self.ys
        else:
            cp, sp = math.cos(self.pitch), math.sin(self.pitch)
            self.fwd = f * cp - self.ys * sp  # [H,1]
            self.drop = self.ys * cp + f * sp  # [H,1]
        self.s_floor = torch.where(
            self.drop > 0,
            camera.mount_height / torch.where(self.drop > 0, self.drop, 1.0),
            math.inf,
        )  # [H,1]
        self.f = f
        self.hcam = camera.mount_height
        self.max_range = camera.max_range


def render_walls(
    geom: WallGeometry, p: Tensor, grid: ColumnGrid, frames: int | None = None
) -> tuple[Tensor, Tensor]:
    """Depth and validity of the walls path on trusted inputs (``geom`` in ``p``'s dtype).

    Shape:
        - p: ``(B, 3)``; output: ``(B, H, C)`` for the ``C`` columns of ``grid``
    """
    b = p.shape[0]
    h, c = grid.norm.shape
    step = frames if frames is not None else max(1, (1 << 18) // max(1, h * c))
    if b > step:
        parts = [render_walls(geom, p[i : i + step], grid, step) for i in range(0, b, step)]
        return torch.cat([q[0] for q in parts]), torch.cat([q[1] for q in parts])
    if grid.fwd is not None:
        return _render_walls_pitched(geom, p, grid)
    sin_h = torch.sin(p[:, 2:3])
    cos_h = torch.cos(p[:, 2:3])
    # Horizontal direction of a column's rays: x * right + f * forward, right = (cos, -sin).
    dx = grid.xs * cos_h + grid.f * sin_h  # [B,C]
    dz = grid.f * cos_h - grid.xs * sin_h
    ox, oz = p[:, 0:1], p[:, 1:2]
    s_wall = _cast_segments(ox, oz, dx, dz, geom).unsqueeze(1)  # [B,1,C]
    # Height of the ray where it meets the nearest wall: the camera's minus y per unit s.
    at_wall = grid.hcam - grid.ys * s_wall  # [B,H,C]
    wall_ok = (at_wall >= 0) & (at_wall <= geom.height)
    sf = grid.s_floor  # [H,1]
    xmin, zmin, xmax, zmax = geom.floor
    if bool(((ox > xmin) & (ox < xmax) & (oz > zmin) & (oz < zmax)).all()):
        # Every camera strictly above the floor rectangle: a ray runs over it from s < 0
        # until it leaves it, min over the axes of (far side - o) / |d| (inf for d = 0).
        tx = torch.where(dx >= 0, xmax - ox, ox - xmin) / dx.abs()
        tz = torch.where(dz >= 0, zmax - oz, oz - zmin) / dz.abs()
        floor_ok = sf <= torch.minimum(tx, tz).unsqueeze(1)
    else:
        s_in, s_out = _floor_interval(ox, oz, dx, dz, geom.floor)
        floor_ok = (sf >= s_in.unsqueeze(1)) & (sf <= s_out.unsqueeze(1))
    s = torch.where(wall_ok, s_wall, torch.where(floor_ok, sf, math.inf))
    valid = s * grid.norm <= grid.max_range  # Euclidean range along the ray
    depth = torch.where(valid, s * grid.f, 0.0)  # Z = s f
    return depth, valid


def _render_walls_pitched(geom: WallGeometry, p: Tensor, grid: ColumnGrid) -> tuple[Tensor, Tensor]:
    """:func:`render_walls` for a pitched camera: every pixel's ray has its own horizontal
    direction, so each is its own 2-D cast (``docs/model.md`` §2.2 holds per ray: a rising
    ray that clears the nearest wall clears every farther one, a falling ray meets it below
    the camera)."""
    b = p.shape[0]
    h, c = grid.norm.shape
    assert grid.fwd is not None
    sin_h = torch.sin(p[:, 2]).view(b, 1, 1)
    cos_h = torch.cos(p[:, 2]).view(b, 1, 1)
    dx = (grid.xs * cos_h + grid.fwd * sin_h).reshape(b, h * c)  # [B,H*C]
    dz = (grid.fwd * cos_h - grid.xs * sin_h).reshape(b, h * c)
    ox, oz = p[:, 0:1], p[:, 1:2]
    s_wall = _cast_segments(ox, oz, dx, dz, geom).view(b, h, c)
    at_wall = grid.hcam - grid.drop * s_wall
    wall_ok = (at_wall >= 0) & (at_wall <= geom.height)
    s_in, s_out = _floor_interval(ox, oz, dx, dz, geom.floor)
    sf = grid.s_floor  # [H,1]
    floor_ok = (sf >= s_in.view(b, h, c)) & (sf <= s_out.view(b, h, c))
    s = torch.where(wall_ok, s_wall, torch.where(floor_ok, sf, math.inf))
    valid = s * grid.norm <= grid.max_range
    depth = torch.where(valid, s * grid.f, 0.0)
    return depth, valid


def gt_walls(geom: WallGeometry, p: Tensor, camera: Camera, beta: Tensor) -> Tensor:
    """Ground-truth ranges of the walls path on trusted inputs (``beta`` in radians).

    The range to the nearest wall segment, whatever the walls' height relative to the
    camera: the robot collides with a wall lower than its camera all the same.
    """
    angle = p[:, 2:3] + beta  # (B, K) world heading of each ray
    t = _cast_segments(p[:, 0:1], p[:, 1:2], torch.sin(angle), torch.cos(angle), geom)
    return torch.where(t <= camera.max_range, t, camera.max_range)


def _choose_method(
    method: object, scene: Scene, camera: Camera, *, images: bool = True
) -> WallGeometry | None:
    """The wall geometry to cast with, or ``None`` for the mesh path.

    Images need the camera no higher than the walls; horizontal ground-truth rays do not.
    """
    if isinstance(method, str) and method == "mesh":
        return None
    if not (isinstance(method, str) and method in METHODS):
        raise RenderError(f"method: expected one of {list(METHODS)}, got {method!r}")
    geom = wall_geometry(scene)
    usable = geom is not None and (not images or camera.mount_height <= geom.height)
    if method == "walls" and not usable:
        raise RenderError(
            "method: 'walls' needs a scene of vertical walls of one height on a flat floor "
            "(a wall list or TOML scene) and a camera no higher than the walls; use 'mesh'"
        )
    return geom if usable else None


def render_depth(
    scene: Scene,
    poses: Tensor,
    camera: Camera | None = None,
    chunk_size: int | None = None,
    *,
    method: str = "auto",
    pitch_deg: float = 0.0,
) -> tuple[Tensor, Tensor]:
    """Depth images for a batch of poses by casting one ray per pixel (``docs/model.md`` §2).

    Rays leave the nodal point ``(x, camera.mount_height, z)`` (floor ``y = 0``) through the
    pixel centres of :meth:`Camera.ray_directions` (camera ``X`` right, ``Y`` down, ``Z``
    along the heading). The depth is the camera-frame ``Z`` of the first hit; a hit farther
    than ``camera.max_range`` along the ray, or none ("sky"), gives 0 and ``valid = False``.

    Args:
        scene: The scene whose triangles are cast against.
        poses: Rows ``(x, z, heading)``, cm and radians, heading from ``+z`` toward ``+x``.
        camera: The pinhole camera (default: Table 1's :class:`Camera`).
        chunk_size: Rays cast at once (see :func:`ray_triangle_intersect`); ``None`` picks
            ``default_chunk_size(T)``. The results do not depend on it.
        method: ``"mesh"`` casts every ray against every triangle (the reference);
            ``"walls"`` uses the exact walls-on-a-floor path (module docstring; raises for a
            scene it does not fit); ``"auto"`` takes ``"walls"`` where it fits.
        pitch_deg: Tilt of the optical axis below the horizon in degrees (``X`` stays
            horizontal; :class:`torchnav.perturb.PerturbConfig`); 0: level (default).

    Returns:
        ``(depth, valid)``: depth in cm, in the dtype and on the device of ``poses`` (float64
        if ``poses`` is not a floating tensor), 0 where invalid; ``valid`` is ``bool``. Never
        NaN.

    Shape:
        - poses: ``(B, 3)``
        - depth, valid: ``(B, H, W)`` with ``(H, W) = camera.shape``

    Raises:
        RenderError: a bad scene, camera, poses (``(B, 3)``, finite), ``chunk_size`` or
            ``method`` (``"walls"`` for a scene it does not fit).

    Example:
        >>> from torchnav.scene import get_scene
        >>> depth, valid = render_depth(
        ...     get_scene("fig3"), torch.tensor([[0.0, 0.0, 0.0]]), Camera(width=5, height=5)
        ... )
        >>> tuple(depth.shape), float(depth[0, 2, 2]), bool(valid.all())
        ((1, 5, 5), 15.0, True)
    """
    scene, camera = _check_scene_camera(scene, camera)
    p = check_poses(poses)
    pitch = check_pitch(pitch_deg)
    tri = scene.triangles.to(dtype=p.dtype, device=p.device)
    chunk = _check_chunk_size(chunk_size, tri.shape[0])
    geom = _choose_method(method, scene, camera)
    if geom is not None:
        grid = ColumnGrid(camera, p.dtype, p.device, None, pitch)
        return render_walls(geom.to(p.dtype, p.device), p, grid)
    return render_mesh(tri, p, camera, chunk, pitch=pitch)


def check_pitch(pitch_deg: object) -> float:
    """``pitch_deg`` in radians (finite, ``|pitch| < 90`` deg)."""
    if isinstance(pitch_deg, bool) or not isinstance(pitch_deg, int | float):
        raise RenderError(f"pitch_deg: expected a number of degrees, got {pitch_deg!r}")
    if not (math.isfinite(pitch_deg) and abs(pitch_deg) < 90):
        raise RenderError(f"pitch_deg: expected degrees in (-90, 90), got {pitch_deg!r}")
    return math.radians(pitch_deg) if pitch_deg != 0 else 0.0


def render_mesh(
    tri: Tensor,
    p: Tensor,
    camera: Camera,
    chunk: int,
    mesh: tuple[Tensor, Tensor] | None = None,
    columns: Tensor | None = None,
    pitch: float = 0.0,
) -> tuple[Tensor, Tensor]:
    """The mesh path of :func:`render_depth` on trusted inputs (``columns``: only those;
    ``pitch`` in radians, down positive)."""
    if mesh is None:
        mesh = prepare_mesh(tri)
    b = p.shape[0]
    cam_dirs = camera.ray_directions(p.dtype, p.device)
    if columns is not None:
        cam_dirs = cam_dirs[:, columns]
    h, w = cam_dirs.shape[:2]
    cam_dirs = cam_dirs.reshape(h * w, 3)
    cam_dirs = cam_dirs / torch.linalg.vector_norm(cam_dirs, dim=1, keepdim=True)
    big_x, big_y, big_z = cam_dirs.unbind(1)
    # Along forward and up: (Z, -Y) level; pitched, Z = cos p forward - sin p up and
    # Y = -cos p up - sin p forward.
    along, rise = big_z, -big_y
    if pitch != 0:
        cp, sp = math.cos(pitch), math.sin(pitch)
        along, rise = big_z * cp - big_y * sp, -(big_y * cp + big_z * sp)
    depth = p.new_zeros(b, h * w)
    valid = torch.zeros(b, h * w, dtype=torch.bool, device=p.device)
    # A block of whole frames per call keeps the ray tensors themselves bounded too.
    frames = max(1, chunk // (h * w))
    for start in range(0, b, frames):
        blk = p[start : start + frames]
        sin_h = torch.sin(blk[:, 2:3])
        cos_h = torch.cos(blk[:, 2:3])
        # World direction = X * right + Y * (0, -1, 0) + Z * forward, right = (cos, 0, -sin).
        dirs = torch.stack(
            [
                big_x * cos_h + along * sin_h,
                rise.expand(blk.shape[0], -1),
                along * cos_h - big_x * sin_h,
            ],
            dim=-1,
        ).reshape(-1, 3)
        eye = torch.stack(
            [blk[:, 0], torch.full_like(blk[:, 0], camera.mount_height), blk[:, 1]], dim=-1
        )
        origins = eye[:, None, :].expand(-1, h * w, -1).reshape(-1, 3)
        t = _intersect(origins, dirs, tri, camera.max_range, chunk, mesh).view(-1, h * w)
        hit = torch.isfinite(t)
        valid[start : start + frames] = hit
        depth[start : start + frames] = torch.where(hit, t * big_z, 0.0)
    return depth.view(b, h, w), valid.view(b, h, w)


def ground_truth_distances(
    scene: Scene,
    poses: Tensor,
    camera: Camera | None = None,
    directions_deg: Sequence[float] = DIRECTIONS_DEG,
    *,
    method: str = "auto",
) -> Tensor:
    """Ranges to the first wall along the visual directions (``docs/model.md`` §1–2).

    The range in the floor plane from ``(x, z)`` to the first wall along the heading
    ``heading + beta`` (``beta`` positive to the right; a range, not the depth ``Z``);
    ``camera.max_range`` ("far") where none is that near. Ground truth is what the robot
    can hit: ``scene.walls`` whatever their height (for an OBJ mesh, horizontal rays at the
    camera height against its triangles; for walls lower than the camera the mesh path casts
    at half their height).

    Args:
        scene: The scene.
        poses: Rows ``(x, z, heading)``, cm and radians.
        camera: Supplies ``mount_height`` and ``max_range`` (default: Table 1's).
        directions_deg: Visual directions ``beta`` in degrees, in output order (default the
            paper's ``(+60, 0, -60)``, i.e. ``d1, d2, d3``).
        method: ``"mesh"`` casts horizontal rays against the triangles (the reference);
            ``"walls"`` casts 2-D rays against the wall segments (a wall list or TOML
            scene; raises otherwise); ``"auto"`` takes ``"walls"`` where it fits.

    Returns:
        Ranges in cm, in the dtype and on the device of ``poses`` (float64 if it is not a
        floating tensor), finite, in ``(0, max_range]``.

    Shape:
        - poses: ``(B, 3)``
        - output: ``(B, K)``, ``K = len(directions_deg)`` (3 by default)

    Raises:
        RenderError: on a bad scene, camera, poses or directions.

    Example:
        >>> import math
        >>> from torchnav.scene import get_scene
        >>> pose = torch.tensor([[10.0, 5.0, math.radians(30.0)]], dtype=torch.float64)
        >>> ground_truth_distances(get_scene("fig3"), pose)
        tensor([[20.0000, 11.5470, 11.5470]], dtype=torch.float64)
    """
    scene, camera = _check_scene_camera(scene, camera)
    p = check_poses(poses)
    betas = _check_directions(directions_deg)
    beta = torch.tensor([math.radians(x) for x in betas], dtype=p.dtype, device=p.device)
    geom = _choose_method(method, scene, camera, images=False)
    if geom is not None:
        return gt_walls(geom.to(p.dtype, p.device), p, camera, beta)
    tri = scene.triangles.to(dtype=p.dtype, device=p.device)
    walls = wall_geometry(scene)
    ray_height = None  # the camera's, unless it looks over the walls
    if walls is not None and camera.mount_height > walls.height:
        ray_height = walls.height / 2
    return gt_mesh(tri, p, camera, beta, height=ray_height)


def gt_mesh(
    tri: Tensor,
    p: Tensor,
    camera: Camera,
    beta: Tensor,
    mesh: tuple[Tensor, Tensor] | None = None,
    height: float | None = None,
) -> Tensor:
    """The mesh path of :func:`ground_truth_distances` on trusted inputs: horizontal rays
    at ``height`` (default the camera's) against the triangles."""
    b, k = p.shape[0], beta.shape[0]
    angle = p[:, 2:3] + beta  # (B, K) world heading of each ray
    dirs = torch.stack(
        [torch.sin(angle), torch.zeros_like(angle), torch.cos(angle)], dim=-1
    ).reshape(-1, 3)
    y = camera.mount_height if height is None else height
    eye = torch.stack([p[:, 0], torch.full_like(p[:, 0], y), p[:, 1]], dim=-1)
    origins = eye[:, None, :].expand(-1, k, -1).reshape(-1, 3)
    chunk = default_chunk_size(tri.shape[0])
    t = _intersect(origins, dirs, tri, camera.max_range, chunk, mesh).view(b, k)
    return torch.where(torch.isfinite(t), t, camera.max_range)


def _as_float_tensor(
    name: str, value: object, dtype: torch.dtype | None, device: torch.device | None
) -> Tensor:
    """``value`` as a float32/float64 tensor (float64 unless it already is float32/64)."""
    try:
        if isinstance(value, Tensor):
            t = value
        else:
            t = torch.as_tensor(value, dtype=dtype or torch.float64)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise RenderError(
            f"{name}: expected a tensor of numbers, got {type(value).__name__}"
        ) from exc
    if t.dtype == torch.bool or t.is_complex():
        raise RenderError(f"{name}: expected real numbers, got dtype {t.dtype}")
    if dtype is None:
        dtype = t.dtype if t.dtype in (torch.float32, torch.float64) else torch.float64
    return t.to(dtype=dtype, device=device if device is not None else t.device)


def check_poses(poses: object) -> Tensor:
    """``poses`` as a float ``(B, 3)`` tensor of finite rows ``(x, z, heading)``.

    Raises:
        RenderError: another shape, or a row that is not finite (naming its index).
    """
    p = _as_float_tensor("poses", poses, None, None)
    if p.dim() != 2 or p.shape[1] != 3:
        raise RenderError(
            f"poses: expected shape (B, 3) rows (x, z, heading), got {tuple(p.shape)}"
        )
    if not bool(torch.isfinite(p).all()):
        bad = int(torch.nonzero(~torch.isfinite(p).all(dim=1))[0, 0])
        raise RenderError(f"poses[{bad}]: expected finite (x, z, heading), got {p[bad].tolist()}")
    return p


def _check_scene_camera(scene: object, camera: object) -> tuple[Scene, Camera]:
    if not isinstance(scene, Scene):
        raise RenderError(f"scene: expected a torchnav Scene, got {type(scene).__name__}")
    if camera is None:
        camera = Camera()
    if not isinstance(camera, Camera):
        raise RenderError(f"camera: expected a torchnav Camera, got {type(camera).__name__}")
    return scene, camera


def _check_chunk_size(chunk_size: object, num_triangles: int) -> int:
    if chunk_size is None:
        return default_chunk_size(num_triangles)
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise RenderError(f"chunk_size: expected a positive integer or None, got {chunk_size!r}")
    return chunk_size


def _check_directions(directions_deg: object) -> list[float]:
    if isinstance(directions_deg, str | bytes):
        raise RenderError(f"directions_deg: expected angles in degrees, got {directions_deg!r}")
    try:
        values = [float(v) for v in directions_deg]  # type: ignore[attr-defined]
    except (TypeError, ValueError) as exc:
        raise RenderError(
            f"directions_deg: expected a sequence of angles in degrees, got {directions_deg!r}"
        ) from exc
    if not all(math.isfinite(v) for v in values):
        raise RenderError(f"directions_deg: expected finite angles in degrees, got {values}")
    out = values
    if not out:
        raise RenderError("directions_deg: expected at least one direction, got none")
    return out
