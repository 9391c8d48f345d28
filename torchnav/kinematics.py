"""Kinematics, collisions and start poses (``docs/model.md`` §2 and §5).

The robot is the paper's rigid massless model without accelerations, one frame per step.
A pose is ``(x, z, heading)`` of the camera's nodal point (cm, cm, radians), heading measured
from ``+z`` toward ``+x`` (clockwise seen from above); forward is ``(sin h, cos h)``, the
camera's right ``(cos h, -sin h)``. :func:`step_poses` keeps headings wrapped to
``[0, 2 pi)``.

- A forward step moves the nodal point along the heading.
- A turn changes the heading, in place (``arm = 0``, the default) or swinging the nodal
  point about a vertical axis ``a`` cm to the camera's left (:func:`step_poses`).
- A step collides when the path of the nodal point touches or crosses a wall segment. The
  path is the straight forward segment followed, for the mounted camera, by the swing arc,
  which :func:`step_path` approximates by ``arc_segments`` chords (default 8: the chords lie
  at most ``a (1 - cos(theta / 16))`` = 5.4e-3 cm inside the arc for ``a = 10``, 30 deg).

Tensors are float64 by default (tensors keep their floating dtype); every function is
batched over ``B`` robots (a Python loop only in :func:`sample_free_poses` per generator).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from layers.checks import InputError, as_tensor, check_int, check_positive, check_shape
from torchnav.scene import Scene
from torchnav.signals import SignalError

__all__ = [
    "ACTIONS", "CCW", "CW", "FORWARD", "ActionSet", "KinematicsError", "SamplingError", "advance",
    "distance_to_walls", "inside_room", "make_actions", "point_segment_distance",
    "ray_segment_distance", "sample_free_poses", "sample_near_wall_poses", "segment_hits_walls",
    "step_collides", "step_path", "step_poses", "straight_collides", "wall_boxes", "wrap_heading"
]  # fmt: skip

TWO_PI = 2.0 * math.pi

#: Action indices of the default table.
FORWARD, CW, CCW = 0, 1, 2


class KinematicsError(SignalError):
    """An argument of a kinematics function is invalid (a :class:`ValueError`)."""


class SamplingError(KinematicsError):
    """No free pose was found within the allowed number of tries."""


@dataclass(frozen=True)
class ActionSet:
    """A small table of discrete actions.

    Attributes:
        names: Action names, in index order (``'forward', 'cw', 'ccw'``).
        table: ``(A, 2)`` float64 rows ``(step_cm, turn_rad)``; a step is also the action's
            velocity for the flow sensor (``vz`` cm/frame, ``omega`` rad/frame).

    Example:
        >>> ACTIONS.names, ACTIONS.index("cw")
        (('forward', 'cw', 'ccw'), 1)
        >>> step, turn = ACTIONS.lookup(torch.tensor([0, 1, 2]))
        >>> step.tolist(), [round(math.degrees(t)) for t in turn.tolist()]
        ([2.0, 0.0, 0.0], [0, 30, -30])
    """

    names: tuple[str, ...]
    table: Tensor

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of the action called ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KinematicsError(
                f"action: unknown name {name!r}; expected one of {list(self.names)}"
            ) from None

    def lookup(self, actions: Tensor | Sequence[int]) -> tuple[Tensor, Tensor]:
        """``(step_cm, turn_rad)`` of each action index.

        Shape:
            - actions: ``(B,)`` integer indices in ``[0, A)``
            - outputs: ``(B,)`` each, float64
        """
        idx = torch.as_tensor(actions)
        if idx.is_floating_point() or idx.dtype == torch.bool:
            raise KinematicsError(f"actions: expected integer indices, got dtype {idx.dtype}")
        check_shape("actions", idx, ("B",))
        if idx.numel() and (int(idx.min()) < 0 or int(idx.max()) >= len(self)):
            raise KinematicsError(
                f"actions: expected indices in [0, {len(self)}), got {idx.tolist()}"
            )
        rows = self.table.index_select(0, idx.to(device=self.table.device, dtype=torch.long))
        return rows[:, 0], rows[:, 1]


def make_actions(step_cm: float = 2.0, turn_deg: float = 30.0) -> ActionSet:
    """The §4 actions: forward ``(+step, 0)``, cw ``(0, +turn)``, ccw ``(0, -turn)``.

    Args:
        step_cm: Forward step in cm (2).
        turn_deg: Turn in degrees (30); positive ``cw`` turns right (heading increases).
    """
    check_positive("step_cm", step_cm)
    check_positive("turn_deg", turn_deg)
    turn = math.radians(turn_deg)
    table = torch.tensor([[step_cm, 0.0], [0.0, turn], [0.0, -turn]], dtype=torch.float64)
    return ActionSet(("forward", "cw", "ccw"), table)


#: The paper's actions: forward 2 cm, turns of 30 deg.
ACTIONS = make_actions()


def wrap_heading(heading: Tensor) -> Tensor:
    """Wrap headings (radians) to ``[0, 2 pi)``.

    Example:
        >>> h = torch.tensor([-0.5 * math.pi, 2 * math.pi, -1e-20], dtype=torch.float64)
        >>> wrap_heading(h).tolist()
        [4.71238898038469, 0.0, 0.0]
    """
    r = torch.remainder(heading, TWO_PI)
    # remainder of a tiny negative number rounds to exactly 2 pi
    return torch.where(r >= TWO_PI, torch.zeros_like(r), r)


def _motion_args(
    poses: object, forward: object, turn: object
) -> tuple[Tensor, Tensor, Tensor, dict[str, int]]:
    p = as_tensor("poses", poses)
    dims: dict[str, int] = {}
    check_shape("poses", p, ("B", 3), dims)
    fwd = as_tensor("forward", forward, dtype=p.dtype, device=p.device)
    check_shape("forward", fwd, ("B",), dims)
    trn = as_tensor("turn", turn, dtype=p.dtype, device=p.device)
    check_shape("turn", trn, ("B",), dims)
    for name, t in (("poses", p), ("forward", fwd), ("turn", trn)):
        if not torch.isfinite(t).all():
            raise KinematicsError(f"{name}: expected finite values, got NaN or inf")
    return p, fwd, trn, dims


def _right(h: Tensor) -> Tensor:
    return torch.stack([torch.cos(h), -torch.sin(h)], dim=-1)


def step_poses(poses: Tensor, forward: Tensor, turn: Tensor, arm: float = 0.0) -> Tensor:
    """Advance every robot by one step of the rigid massless model.

    The step first moves the nodal point ``forward`` cm along the current heading, then
    turns by ``turn`` radians (positive turns right, heading increases). With ``arm = 0``
    the turn leaves the nodal point in place; with ``arm = a > 0`` it swings the nodal point
    about the vertical axis at ``(-a, 0, 0)`` in camera coordinates (``a`` cm to the camera's
    left): ``p' = p + a (right(h + turn) - right(h))``. A right turn then moves it backward
    by the chord ``2 a sin(turn / 2)``.

    Args:
        poses: Rows ``(x cm, z cm, heading rad)``.
        forward: Forward step in cm.
        turn: Turn in radians.
        arm: Mounting arm ``a`` in cm (0: turn in place).

    Returns:
        New poses, headings wrapped to ``[0, 2 pi)``; dtype of ``poses``.

    Shape:
        - poses: ``(B, 3)``; forward, turn: ``(B,)``
        - output: ``(B, 3)``

    Example:
        >>> p = torch.tensor([[0.0, 0.0, math.pi / 2]], dtype=torch.float64)
        >>> step_poses(p, [2.0], [0.0]).tolist()
        [[2.0, 1.2246467991473532e-16, 1.5707963267948966]]
        >>> q = step_poses([[0.0, 0.0, 0.0]], [0.0], [math.pi / 6], arm=10.0)
        >>> round(float(q[0, :2].norm()), 3), bool(q[0, 1] < 0)
        (5.176, True)
    """
    p, fwd, trn, _ = _motion_args(poses, forward, turn)
    return advance(p, fwd, trn, check_positive("arm", arm, allow_zero=True))


def advance(p: Tensor, fwd: Tensor, trn: Tensor, a: float) -> Tensor:
    """:func:`step_poses` on inputs the caller has validated (no checks, no conversion).

    Args:
        p: Poses ``(B, 3)`` ``(x cm, z cm, heading rad)``, a floating tensor.
        fwd: Forward steps ``(B,)`` in cm, of ``p``'s dtype and device.
        trn: Turns ``(B,)`` in radians, likewise.
        a: Mounting arm in cm, ``>= 0``.

    Returns:
        The new poses ``(B, 3)``, equal to ``step_poses(p, fwd, trn, a)``.
    """
    h = p[:, 2]
    xz = p[:, :2] + fwd[:, None] * torch.stack([torch.sin(h), torch.cos(h)], dim=-1)
    h1 = h + trn
    if a > 0:
        xz = xz + a * (_right(h1) - _right(h))
    return torch.cat([xz, wrap_heading(h1)[:, None]], dim=-1)


def step_path(
    poses: Tensor, forward: Tensor, turn: Tensor, arm: float = 0.0, arc_segments: int = 8
) -> Tensor:
    """Polyline the nodal point follows during :func:`step_poses`.

    Point 0 is the start, point 1 the end of the forward segment, points ``1..S+1`` sample
    the swing arc at ``S = arc_segments`` equal turn fractions (all equal to point 1 when
    ``arm = 0``, i.e. zero-length sub-segments). The last point equals the new position.

    Shape:
        - poses: ``(B, 3)``; forward, turn: ``(B,)``
        - output: ``(B, S + 2, 2)`` world ``(x, z)`` in cm
    """
    p, fwd, trn, _ = _motion_args(poses, forward, turn)
    a = check_positive("arm", arm, allow_zero=True)
    check_int("arc_segments", arc_segments, minimum=1)
    h = p[:, 2]
    start = p[:, :2]
    mid = start + fwd[:, None] * torch.stack([torch.sin(h), torch.cos(h)], dim=-1)
    frac = torch.linspace(0.0, 1.0, arc_segments + 1, dtype=p.dtype, device=p.device)
    hs = h[:, None] + trn[:, None] * frac[None, :]  # [B,S+1]
    arc = mid[:, None, :] + a * (_right(hs) - _right(h)[:, None, :])
    return torch.cat([start[:, None, :], arc], dim=1)


def step_collides(
    poses: Tensor,
    forward: Tensor,
    turn: Tensor,
    walls: Tensor,
    arm: float = 0.0,
    arc_segments: int = 8,
    eps: float = 1e-9,
) -> Tensor:
    """Whether each robot's step (:func:`step_path`) touches or crosses any wall.

    The swing arc of the mounted camera is checked as ``arc_segments`` chords (see the module
    docstring for the error bound). Without an arm (``arm = 0``) the path is the straight
    forward segment alone (its arc sub-segments have zero length and end where it ends, so
    they cannot add a hit): only that segment is tested.

    Shape:
        - poses: ``(B, 3)``; forward, turn: ``(B,)``; walls: ``(W, 4)``
        - output: ``(B,)`` bool
    """
    if isinstance(arm, int | float) and not isinstance(arm, bool) and arm == 0:
        p, fwd, _, _ = _motion_args(poses, forward, turn)
        check_int("arc_segments", arc_segments, minimum=1)
        w = _walls(walls, p)
        return straight_collides(p, fwd, w, eps)
    path = step_path(poses, forward, turn, arm, arc_segments)
    b, n, _ = path.shape
    starts = path[:, :-1].reshape(-1, 2)
    ends = path[:, 1:].reshape(-1, 2)
    return segment_hits_walls(starts, ends, walls, eps).reshape(b, n - 1).any(dim=1)


def wall_boxes(walls: Tensor, margin: float = 1e-6) -> tuple[Tensor, Tensor]:
    """Bounding boxes ``(lo, hi)``, each ``(W, 2)``, of wall segments grown by ``margin`` cm.

    A move whose bounding box misses all of them touches no wall (for ``eps < margin``):
    :func:`straight_collides` then skips the exact test.
    """
    lo = torch.minimum(walls[:, 0:2], walls[:, 2:4]) - margin
    hi = torch.maximum(walls[:, 0:2], walls[:, 2:4]) + margin
    return lo, hi


def straight_collides(
    p: Tensor,
    fwd: Tensor,
    walls: Tensor,
    eps: float = 1e-9,
    boxes: tuple[Tensor, Tensor] | None = None,
) -> Tensor:
    """:func:`step_collides` for ``arm = 0`` on inputs the caller has validated: whether the
    forward segment alone touches or crosses a wall.

    ``p`` ``(B, 3)`` poses, ``fwd`` ``(B,)`` steps in cm and ``walls`` ``(W, 4)``, all of one
    floating dtype and device; returns ``(B,)`` bool. With ``boxes`` (:func:`wall_boxes`,
    margin above ``eps``) a batch whose moves are all far from every wall returns at once;
    otherwise the exact test runs on all of it.
    """
    h = p[:, 2]
    start = p[:, :2]
    end = start + fwd[:, None] * torch.stack([torch.sin(h), torch.cos(h)], dim=-1)
    if boxes is not None:
        lo = torch.minimum(start, end).unsqueeze(1)
        hi = torch.maximum(start, end).unsqueeze(1)
        if not bool(((lo <= boxes[1]) & (hi >= boxes[0])).all(dim=-1).any()):
            return torch.zeros(p.shape[0], dtype=torch.bool, device=p.device)
    return _hits(start, end, walls, eps)


def _cross(u: Tensor, v: Tensor) -> Tensor:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _walls(walls: object, like: Tensor) -> Tensor:
    w = as_tensor("walls", walls, dtype=like.dtype, device=like.device)
    check_shape("walls", w, ("W", 4))
    return w


def _points(name: str, points: object) -> tuple[Tensor, dict[str, int]]:
    p = as_tensor(name, points)
    dims: dict[str, int] = {}
    check_shape(name, p, ("B", 2), dims)
    return p, dims


def point_segment_distance(points: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Distance from points to segments ``a -> b`` (broadcasting; a zero-length segment is a point).

    Shape:
        - points, a, b: ``(..., 2)``, broadcastable
        - output: ``(...)``
    """
    e = b - a
    len2 = (e * e).sum(-1)
    safe = torch.where(len2 > 0, len2, torch.ones_like(len2))
    t = torch.where(len2 > 0, ((points - a) * e).sum(-1) / safe, torch.zeros_like(len2))
    t = t.clamp(0.0, 1.0)
    closest = a + t[..., None] * e
    return torch.linalg.vector_norm(points - closest, dim=-1)


def segment_hits_walls(start: Tensor, end: Tensor, walls: Tensor, eps: float = 1e-9) -> Tensor:
    """Whether the segment ``start -> end`` touches or crosses any wall segment.

    A hit is a proper crossing (strictly opposite orientations on both segments) or a
    segment-to-segment distance ``<= eps`` cm, which covers touching at an end point,
    touching a wall's end, collinear overlap and a zero-length move touching a wall.

    Args:
        start: Start points ``(x, z)`` in cm.
        end: End points in cm.
        walls: Wall segments ``(x1, z1, x2, z2)`` in cm.
        eps: Touching tolerance in cm.

    Shape:
        - start, end: ``(B, 2)``; walls: ``(W, 4)``
        - output: ``(B,)`` bool

    Example:
        >>> wall = torch.tensor([[0.0, -1.0, 0.0, 1.0]])
        >>> s = torch.tensor([[-1.0, 0.0], [-1.0, 0.0], [-1.0, 2.0]])
        >>> e = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 2.0]])
        >>> segment_hits_walls(s, e, wall).tolist()
        [True, True, False]
    """
    p, dims = _points("start", start)
    q = as_tensor("end", end, dtype=p.dtype, device=p.device)
    check_shape("end", q, ("B", 2), dims)
    return _hits(p, q, _walls(walls, p), eps)


def _hits(p: Tensor, q: Tensor, w: Tensor, eps: float) -> Tensor:
    """:func:`segment_hits_walls` on trusted inputs."""
    if w.shape[0] == 0:
        return torch.zeros(p.shape[0], dtype=torch.bool, device=p.device)
    p1, q1 = p[:, None, :], q[:, None, :]  # [B,1,2]
    a, b = w[None, :, 0:2], w[None, :, 2:4]  # [1,W,2]
    d = q1 - p1
    e = b - a
    shape = (4, p.shape[0], w.shape[0], 2)
    # The four orientations and the four point-segment distances, each as one stacked
    # evaluation of the same formula (elementwise, so equal to four separate ones):
    # o = sign(d x (a - p)), sign(d x (b - p)), sign(e x (p - a)), sign(e x (q - a)).
    o = torch.sign(
        _cross(
            torch.stack(torch.broadcast_tensors(d, d, e, e)),
            torch.stack(torch.broadcast_tensors(a - p1, b - p1, p1 - a, q1 - a)),
        )
    )
    proper = (o[0] * o[1] < 0) & (o[2] * o[3] < 0)
    # Distances of a and b to the move p -> q, and of p and q to the wall a -> b.
    pts = torch.stack(torch.broadcast_tensors(a, b, p1, q1)).expand(shape)
    seg_a = torch.stack(torch.broadcast_tensors(p1, p1, a, a)).expand(shape)
    seg_b = torch.stack(torch.broadcast_tensors(q1, q1, b, b)).expand(shape)
    dist = point_segment_distance(pts, seg_a, seg_b).amin(dim=0)
    return (proper | (dist <= eps)).any(dim=1)


def distance_to_walls(points: Tensor, walls: Tensor) -> Tensor:
    """Distance in cm from each point to the nearest wall segment (``inf`` with no walls).

    Shape:
        - points: ``(B, 2)``; walls: ``(W, 4)``
        - output: ``(B,)``

    Example:
        >>> distance_to_walls([[3.0, 4.0]], [[0.0, -5.0, 0.0, 0.0]])
        tensor([5.], dtype=torch.float64)
    """
    p, _ = _points("points", points)
    w = _walls(walls, p)
    if w.shape[0] == 0:
        return torch.full((p.shape[0],), math.inf, dtype=p.dtype, device=p.device)
    dist = point_segment_distance(p[:, None, :], w[None, :, 0:2], w[None, :, 2:4])
    return dist.min(dim=1).values


def ray_segment_distance(
    origins: Tensor, directions: Tensor, walls: Tensor, eps: float = 1e-9
) -> Tensor:
    """Distance along horizontal rays to the first wall segment, ``+inf`` where none is hit.

    A ray ``o + t d`` (``t >= 0``, ``d`` normalised here) hits a wall when it meets it within
    its end points (``eps`` cm tolerance); a ray lying along a wall's line hits it at its
    nearest point ahead (0 if the origin is on it).

    Args:
        origins: Ray origins ``(x, z)`` in cm.
        directions: Ray directions (any non-zero length), shared ``(K, 2)`` or per origin.
        walls: Wall segments ``(x1, z1, x2, z2)``.
        eps: Tolerance in cm.

    Returns:
        Euclidean distance in cm from each origin to the first hit along each direction.

    Shape:
        - origins: ``(B, 2)``; directions: ``(K, 2)`` or ``(B, K, 2)``; walls: ``(W, 4)``
        - output: ``(B, K)``

    Example:
        >>> box = torch.tensor([[-1.0, -1.0, 1.0, -1.0], [1.0, -1.0, 1.0, 1.0]])
        >>> dirs = torch.tensor([[1.0, 0.0], [0.0, -2.0], [-1.0, 0.0]])
        >>> ray_segment_distance(torch.zeros(1, 2), dirs, box).tolist()
        [[1.0, 1.0, inf]]
    """
    o, dims = _points("origins", origins)
    dirs = as_tensor("directions", directions, dtype=o.dtype, device=o.device)
    if dirs.dim() == 2:
        check_shape("directions", dirs, ("K", 2))
        dirs = dirs.expand(o.shape[0], -1, -1)
    else:
        check_shape("directions", dirs, ("B", "K", 2), dims)
    norm = torch.linalg.vector_norm(dirs, dim=-1, keepdim=True)
    if not (torch.isfinite(norm).all() and (norm > 0).all()):
        raise KinematicsError("directions: expected finite non-zero vectors, got a zero or NaN")
    d = (dirs / norm)[:, :, None, :]  # [B,K,1,2]
    w = _walls(walls, o)
    if w.shape[0] == 0:
        return torch.full(dirs.shape[:2], math.inf, dtype=o.dtype, device=o.device)
    a, b = w[None, None, :, 0:2], w[None, None, :, 2:4]  # [1,1,W,2]
    e = b - a
    ao = a - o[:, None, None, :]  # [B,1,W,2]
    denom = _cross(d, e)  # [B,K,W]
    elen = torch.linalg.vector_norm(e, dim=-1)
    parallel = denom.abs() <= 1e-12 * elen
    safe = torch.where(parallel, torch.ones_like(denom), denom)
    t = _cross(ao, e) / safe
    s = _cross(ao, d) / safe
    stol = eps / elen
    hit = ~parallel & (t >= -eps) & (s >= -stol) & (s <= 1 + stol)
    dist = torch.where(hit, t.clamp(min=0.0), math.inf)
    # collinear: the ray runs along the wall's line
    collinear = parallel & (_cross(ao, d).abs() <= eps)
    ta = (ao * d).sum(-1)
    tb = ((b - o[:, None, None, :]) * d).sum(-1)
    ahead = torch.maximum(ta, tb) >= -eps
    tc = torch.minimum(ta, tb).clamp(min=0.0)
    dist = torch.where(collinear & ahead, torch.minimum(dist, tc), dist)
    return dist.min(dim=-1).values


def inside_room(points: Tensor, walls: Tensor, n_rays: int = 8) -> Tensor:
    """Whether each point is enclosed by walls: every one of ``n_rays`` horizontal rays hits one.

    The rays point in ``n_rays`` equally spaced directions starting at ``+z``. A point on a
    wall counts as inside (use :func:`distance_to_walls` to reject it).

    Shape:
        - points: ``(B, 2)``; walls: ``(W, 4)``
        - output: ``(B,)`` bool

    Example:
        >>> from torchnav.scene import box_walls
        >>> box = torch.tensor(box_walls(60.0, 30.0), dtype=torch.float64)
        >>> inside_room(torch.tensor([[0.0, 0.0], [29.0, -14.0], [31.0, 0.0]]), box).tolist()
        [True, True, False]
    """
    p, _ = _points("points", points)
    check_int("n_rays", n_rays, minimum=3)
    ang = torch.arange(n_rays, dtype=p.dtype, device=p.device) * (TWO_PI / n_rays)
    dirs = torch.stack([torch.sin(ang), torch.cos(ang)], dim=-1)
    return torch.isfinite(ray_segment_distance(p, dirs, walls)).all(dim=1)


#: A distance band to the nearest wall: at least the first, under the second (None: no bound).
_Band = tuple[float, float | None]


def _band(clearance: float, max_clearance: float | None) -> _Band:
    low = check_positive("clearance", clearance, allow_zero=True)
    if max_clearance is None:
        return low, None
    high = check_positive("max_clearance", max_clearance)
    if high <= low:
        raise InputError(
            f"max_clearance: expected a number above clearance = {low}, got {max_clearance!r}"
        )
    return low, high


def _candidates(scene: Scene, count: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    xmin, zmin, xmax, zmax = scene.spawn
    u = torch.rand(count, 3, generator=generator, dtype=torch.float64, device=generator.device)
    lo = torch.tensor([xmin, zmin, 0.0], dtype=torch.float64, device=u.device)
    span = torch.tensor([xmax - xmin, zmax - zmin, TWO_PI], dtype=torch.float64, device=u.device)
    poses = lo + u * span
    poses[:, 2] = wrap_heading(poses[:, 2])  # guard against rounding up to 2 pi
    return poses, poses[:, :2]


def _acceptable(points: Tensor, walls: Tensor, band: _Band, inside: bool) -> Tensor:
    dist = distance_to_walls(points, walls)
    ok = dist >= band[0]
    if band[1] is not None:
        ok &= dist < band[1]
    if inside:
        ok &= inside_room(points, walls)
    return ok


def sample_free_poses(
    scene: Scene,
    n: int,
    generator: torch.Generator | int | Sequence[torch.Generator],
    clearance: float = 2.0,
    *,
    max_clearance: float | None = None,
    inside: bool = True,
    batch: int = 64,
    max_tries: int = 100_000,
) -> Tensor:
    """Random collision-free start poses.

    Positions are uniform in ``scene.spawn`` and rejection-sampled to lie at least
    ``clearance`` cm from every wall (with ``max_clearance``, also under ``max_clearance``
    cm from the nearest one: a band along the walls, see :func:`sample_near_wall_poses`;
    and, with ``inside``, inside the room, see :func:`inside_room`); headings are uniform
    in ``[0, 2 pi)``.

    Reproducibility: with one generator (or an int seed) the ``n`` poses are a function of
    its state alone. With a list of ``n`` generators, pose ``k`` is drawn from generator
    ``k`` only, in blocks of ``batch`` candidates (the first acceptable one is taken), so
    robot ``k`` gets the same pose whether sampled alone or among others.

    Args:
        scene: The scene (its ``walls`` and ``spawn``).
        n: Number of poses.
        generator: A ``torch.Generator``, an int seed, or a sequence of ``n`` generators.
        clearance: Minimum distance to every wall in cm (2).
        max_clearance: With a number (above ``clearance``), the distance to the nearest wall
            is also under it, in cm; ``None`` (the default): no upper bound.
        inside: Also require the position to be enclosed by walls.
        batch: Candidates drawn per block.
        max_tries: Give up after this many candidates per call (or per robot).

    Returns:
        Poses ``(x cm, z cm, heading rad)``, float64, on the generator's device.

    Raises:
        SamplingError: if too few acceptable candidates were found.
        InputError: a bad count or distance (``max_clearance`` not above ``clearance``).

    Shape:
        - output: ``(n, 3)``

    Example:
        >>> from torchnav.scene import get_scene
        >>> gens = [torch.Generator().manual_seed(s) for s in (1, 2, 3)]
        >>> together = sample_free_poses(get_scene("simple"), 3, gens)
        >>> alone = sample_free_poses(get_scene("simple"), 1, [torch.Generator().manual_seed(3)])
        >>> bool((together[2] == alone[0]).all())
        True
    """
    check_int("n", n)
    band = _band(clearance, max_clearance)
    check_int("batch", batch, minimum=1)
    check_int("max_tries", max_tries, minimum=1)
    if isinstance(generator, int) and not isinstance(generator, bool):
        generator = torch.Generator().manual_seed(generator)
    if isinstance(generator, torch.Generator):
        return _sample_shared(scene, n, generator, band, inside, batch, max_tries)
    if not isinstance(generator, Sequence):
        raise KinematicsError(
            f"generator: expected a torch.Generator, an int seed or a list of n = {n} "
            f"generators, got {type(generator).__name__}"
        )
    gens = list(generator)
    if len(gens) != n or not all(isinstance(g, torch.Generator) for g in gens):
        raise KinematicsError(
            f"generator: expected a torch.Generator, an int seed or a list of n = {n} "
            f"generators, got {len(gens)} items"
        )
    if n == 0:
        return torch.zeros(0, 3, dtype=torch.float64)
    rows = [_sample_shared(scene, 1, g, band, inside, batch, max_tries) for g in gens]
    device = rows[0].device
    return torch.cat([r.to(device) for r in rows])


def sample_near_wall_poses(
    scene: Scene,
    n: int,
    generator: torch.Generator | int | Sequence[torch.Generator],
    clearance: float = 2.0,
    *,
    inside: bool = True,
    batch: int = 64,
    max_tries: int = 100_000,
) -> Tensor:
    """Random poses near a wall: the nearest wall under ``clearance`` cm away.

    The positions :func:`sample_free_poses` leaves out at the same ``clearance``: uniform
    in ``scene.spawn``, rejection-sampled to a distance in ``[0, clearance)`` from the
    nearest wall (and, with ``inside``, inside the room, so never behind an outer wall);
    headings uniform in ``[0, 2 pi)``. It is ``sample_free_poses(scene, n, generator, 0.0,
    max_clearance=clearance, ...)``, with the same reproducibility per generator.

    Args, returns, shape and errors: as :func:`sample_free_poses`'s, ``clearance`` (2) the
    band's width in cm: the nearest wall is closer than this.

    Example:
        >>> from torchnav.scene import get_scene
        >>> room = get_scene("simple")
        >>> near = sample_near_wall_poses(room, 4, 0)
        >>> bool((distance_to_walls(near[:, :2], room.walls) < 2.0).all())
        True
    """
    check_positive("clearance", clearance)
    return sample_free_poses(scene, n, generator, 0.0, max_clearance=clearance, inside=inside,
                             batch=batch, max_tries=max_tries)  # fmt: skip


def _sample_shared(
    scene: Scene,
    n: int,
    generator: torch.Generator,
    band: _Band,
    inside: bool,
    batch: int,
    max_tries: int,
) -> Tensor:
    walls = scene.walls.to(dtype=torch.float64, device=generator.device)
    found: list[Tensor] = []
    have, tried = 0, 0
    while have < n:
        if tried >= max_tries:
            low, high = band
            where = f"at least {low} cm from every wall"
            if high is not None:
                where = f"at least {low} and under {high} cm from the nearest wall"
            raise SamplingError(
                f"sample_free_poses: found {have} of {n} poses {where}"
                f"{' and inside the room' if inside else ''} after {tried} "
                f"candidates in spawn {list(scene.spawn)} of scene {scene.name!r}"
            )
        count = max(batch, 2 * (n - have))
        poses, points = _candidates(scene, count, generator)
        tried += count
        good = poses[_acceptable(points, walls, band, inside)]
        found.append(good[: n - have])
        have += found[-1].shape[0]
    if not found:
        return torch.zeros(0, 3, dtype=torch.float64, device=generator.device)
    return torch.cat(found)
