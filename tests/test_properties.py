"""Property tests (hypothesis) over random rooms, poses and motions.

Random rooms are axis-aligned boxes of random size, position and wall height with up to four
random internal walls (:func:`torchnav.scene.scene_from_walls`); poses are drawn inside them
by :func:`torchnav.kinematics.sample_free_poses` from a hypothesis-chosen seed and clearance;
cameras are coarse (a few pixels square, random field of view and mount height) so that
each example is cheap.

Properties:

- the renderer equals an independent oracle: the closed-form exit of a ray from a convex
  box (floor plane, four wall planes, wall top), and trimesh's ray–triangle intersector
  on rooms with internal walls;
- eq. 2's analytic flow equals central finite differences of the projected 3-D points of
  a rendered depth image for a random 6-DoF motion about a random rotation centre, and
  eq. 3's flow equals finite differences along the mounted camera's real motion
  (:func:`torchnav.kinematics.step_poses` with ``arm = a``);
- the stereo and flow pipelines never produce NaN or inf, whatever the room, pose and motion
  (walls lower than the camera, poses a fraction of a cm from a wall, no motion);
- the segmentation's labels partition the image (ground and wall disjoint, the rest junk;
  borders and pixels next to an invalid one are junk) on random maps and rendered disparity;
- every backend of distance-only inference (``torch``, and ``native`` where it builds) gives
  the reference pipeline's distances, over the configuration space: segmentation widths and
  threshold, tuning widths, banks (range and size), read-out widths, the mounting offset,
  the visual directions, cameras, random rooms and the fixed scenes, motions;
- in a frame without ground, the flow sensor's visibility bound (``no_ground = "bound"``)
  is an upper bound of the true range, so it never reads a wall near where the view ahead
  is open (random rooms, poses close to and far from walls, motions);
- the state index is always in ``0..26``.

Every test is ``derandomize=True`` with no example database, so CI runs the same examples
each time. :data:`EXAMPLES` records how many each property tries.
"""

from __future__ import annotations

import math

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from layers import (
    Bank,
    FlowParams,
    SegmentationParams,
    StereoParams,
    native,
    segment,
)
from torchnav.camera import Camera
from torchnav.envs.navigation import NUM_STATES, distance_bins, state_index
from torchnav.kinematics import sample_free_poses, step_poses
from torchnav.render import render_depth
from torchnav.scene import Scene, box_walls, get_scene, scene_from_walls
from torchnav.sensors import FlowSensor, GroundTruthSensor, StereoSensor, make_sensor
from torchnav.signals import curvilinear_flow, disparity, optic_flow

F64 = torch.float64

#: Examples per property (the reported counts).
EXAMPLES = {
    "render_box_closed_form": 40,
    "render_trimesh": 30,
    "flow_eq2_finite_differences": 40,
    "flow_eq3_mounted_finite_differences": 40,
    "estimates_finite": 25,
    "segmentation_random_maps": 50,
    "segmentation_rendered_disparity": 30,
    "state_index_range": 50,
    "backends_equal_reference": 40,
    "no_ground_bound": 20,
}


def _settings(name: str):
    return settings(
        max_examples=EXAMPLES[name],
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


# ------------------------------------------------------------------------ strategies


class Room:
    """A random box room: the scene and its box ``(xmin, zmin, xmax, zmax)``, wall height."""

    def __init__(self, scene: Scene, box: tuple[float, float, float, float], height: float):
        self.scene, self.box, self.height = scene, box, height

    def __repr__(self) -> str:  # what hypothesis prints for a failing example
        return f"Room(box={self.box}, height={self.height}, inner={self.scene.walls[4:].tolist()})"


@st.composite
def rooms(draw, max_inner: int = 4) -> Room:
    sx = draw(st.floats(20.0, 150.0))
    sz = draw(st.floats(20.0, 150.0))
    cx = draw(st.floats(-100.0, 100.0))
    cz = draw(st.floats(-100.0, 100.0))
    height = draw(st.floats(4.0, 200.0))  # walls lower than the camera included
    inner = []
    for _ in range(draw(st.integers(0, max_inner))):
        u = [draw(st.floats(0.05, 0.95)) for _ in range(4)]
        x1, x2 = cx - sx / 2 + u[0] * sx, cx - sx / 2 + u[2] * sx
        z1, z2 = cz - sz / 2 + u[1] * sz, cz - sz / 2 + u[3] * sz
        if math.hypot(x2 - x1, z2 - z1) >= 1.0:
            inner.append([x1, z1, x2, z2])
    scene = scene_from_walls(box_walls(sx, sz, (cx, cz)) + inner, wall_height=height)
    return Room(scene, (cx - sx / 2, cz - sz / 2, cx + sx / 2, cz + sz / 2), height)


def cameras() -> st.SearchStrategy[Camera]:
    side, fov, mount = st.integers(8, 14), st.floats(60.0, 150.0), st.floats(2.0, 30.0)
    return st.builds(Camera, width=side, height=side, fov_deg=fov, mount_height=mount)


@st.composite
def poses_in(draw, room: Room, max_poses: int = 3, clearances=(0.05, 0.5, 2.0, 5.0)):
    """Poses ``(B, 3)`` (radians) inside ``room``, at least a drawn clearance from walls."""
    seed = draw(st.integers(0, 2**31 - 1))
    count = draw(st.integers(1, max_poses))
    clearance = draw(st.sampled_from(clearances))
    return sample_free_poses(room.scene, count, seed, clearance=clearance)


# ------------------------------------------------------------------------ geometry (numpy)


def _pixel_dirs(camera: Camera) -> np.ndarray:
    """Camera-frame ray directions ``(x, y, f)`` through the pixel centres, ``(H, W, 3)``,
    from docs/model.md §1 directly (not from Camera.grid)."""
    half = camera.plane_size / 2
    xs = -half + (np.arange(camera.width) + 0.5) * camera.plane_size / camera.width
    ys = -half + (np.arange(camera.height) + 0.5) * camera.plane_size / camera.height
    gx, gy = np.meshgrid(xs, ys)  # x along columns, y down the rows
    return np.stack([gx, gy, np.full_like(gx, camera.focal_length)], axis=-1)


def _world_rays(camera: Camera, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World eye ``(3,)`` and unnormalised world ray directions ``(H, W, 3)`` of one pose.

    Camera ``X`` right = world ``(cos h, 0, -sin h)``, ``Y`` down = world ``-y``, ``Z``
    forward = world ``(sin h, 0, cos h)``.
    """
    x, z, h = pose
    d = _pixel_dirs(camera)
    cx, cy, cz = d[..., 0], d[..., 1], d[..., 2]
    world = np.stack(
        [cx * math.cos(h) + cz * math.sin(h), -cy, -cx * math.sin(h) + cz * math.cos(h)], -1
    )
    return np.array([x, camera.mount_height, z]), world


def _to_camera(points: np.ndarray, pose: np.ndarray, hcam: float) -> np.ndarray:
    """World points ``(..., 3)`` in the camera frame of ``pose`` (docs/model.md §1)."""
    x, z, h = pose
    dx, dz = points[..., 0] - x, points[..., 2] - z
    big_x = dx * math.cos(h) - dz * math.sin(h)
    big_z = dx * math.sin(h) + dz * math.cos(h)
    return np.stack([big_x, hcam - points[..., 1], big_z], axis=-1)


def _box_oracle(room: Room, camera: Camera, pose: np.ndarray) -> tuple[np.ndarray, ...]:
    """Closed-form depth, validity and ambiguity of every pixel of a convex box room.

    From inside the box a ray leaves through the floor (``y = 0``), through one of the four
    wall planes below the wall top, or over the wall top into the sky (no signal). A pixel is
    ambiguous when its ray meets a wall plane within 1e-7 cm of the wall top (grazing).
    """
    x0, z0, x1, z1 = room.box
    eye, d = _world_rays(camera, pose)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(d[..., 0] > 0, (x1 - eye[0]) / d[..., 0], (x0 - eye[0]) / d[..., 0])
        tz = np.where(d[..., 2] > 0, (z1 - eye[2]) / d[..., 2], (z0 - eye[2]) / d[..., 2])
        tx = np.where(d[..., 0] == 0, np.inf, tx)
        tz = np.where(d[..., 2] == 0, np.inf, tz)
        t_floor = np.where(d[..., 1] < 0, -eye[1] / d[..., 1], np.inf)
    t_wall = np.minimum(tx, tz)
    floor = t_floor <= t_wall
    y_top = eye[1] + d[..., 1] * t_wall
    wall = ~floor & (y_top <= room.height)
    t = np.where(floor, t_floor, t_wall)
    ray_length = t * np.linalg.norm(d, axis=-1)
    valid = (floor | wall) & (ray_length <= camera.max_range)
    depth = np.where(valid, t * camera.focal_length, 0.0)  # the ray's Z grows by f per unit t
    ambiguous = ~floor & (np.abs(y_top - room.height) < 1e-7)
    return depth, valid, ambiguous


def _trimesh_depth(scene: Scene, camera: Camera, pose: np.ndarray) -> tuple[np.ndarray, ...]:
    """Depth and validity by trimesh's ray–triangle intersector (independent of ours)."""
    trimesh = pytest.importorskip("trimesh")
    pytest.importorskip("rtree")
    from trimesh.ray.ray_triangle import RayMeshIntersector

    tris = scene.triangles.numpy()
    mesh = trimesh.Trimesh(
        vertices=tris.reshape(-1, 3), faces=np.arange(3 * len(tris)).reshape(-1, 3), process=False
    )
    eye, d = _world_rays(camera, pose)
    norm = np.linalg.norm(d, axis=-1)
    unit = (d / norm[..., None]).reshape(-1, 3)
    origins = np.broadcast_to(eye, unit.shape).copy()
    _, index_ray, loc = RayMeshIntersector(mesh).intersects_id(
        origins, unit, multiple_hits=False, return_locations=True
    )
    dist = np.full(unit.shape[0], np.inf)
    dist[index_ray] = np.linalg.norm(loc - origins[index_ray], axis=1)
    dist = dist.reshape(d.shape[:2])
    valid = dist <= camera.max_range
    depth = np.where(valid, dist * camera.focal_length / norm, 0.0)
    return depth, valid, _grazing(origins, unit, tris).reshape(d.shape[:2])


def _grazing(origins: np.ndarray, dirs: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Rays passing within 1e-7 (barycentric) of some triangle's edge in front of the eye."""
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    p = np.cross(dirs[:, None], e2[None])
    det = (e1[None] * p).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = origins[:, None] - v0[None]
        u = (s * p).sum(-1) / det
        q = np.cross(s, e1[None])
        v = (dirs[:, None] * q).sum(-1) / det
        t = (e2[None] * q).sum(-1) / det
        margin = np.minimum(np.minimum(u, v), 1 - u - v)
    return ((np.abs(margin) < 1e-7) & (t > 0)).any(axis=1)


def _assert_depth_matches(depth, valid, ref_depth, ref_valid, unsure) -> None:
    differ = valid != ref_valid
    both = valid & ref_valid
    differ |= both & ~np.isclose(depth, ref_depth, rtol=1e-9, atol=1e-7)
    assert not (differ & ~unsure).any(), (
        f"{int((differ & ~unsure).sum())} pixels differ: ours {depth[differ & ~unsure]}, "
        f"oracle {ref_depth[differ & ~unsure]}"
    )
    assert (depth[~valid] == 0).all() and np.isfinite(depth).all()


# ------------------------------------------------------------------------ renderer


@_settings("render_box_closed_form")
@given(data=st.data(), room=rooms(max_inner=0), camera=cameras())
def test_render_box_matches_closed_form(data, room, camera):
    poses = data.draw(poses_in(room))
    depth, valid = render_depth(room.scene, poses, camera)
    for k in range(poses.shape[0]):
        ref_depth, ref_valid, unsure = _box_oracle(room, camera, poses[k].numpy())
        _assert_depth_matches(depth[k].numpy(), valid[k].numpy(), ref_depth, ref_valid, unsure)


@_settings("render_trimesh")
@given(data=st.data(), room=rooms(max_inner=4), camera=cameras())
def test_render_matches_trimesh_with_internal_walls(data, room, camera):
    poses = data.draw(poses_in(room, max_poses=2))
    depth, valid = render_depth(room.scene, poses, camera)
    for k in range(poses.shape[0]):
        ref_depth, ref_valid, unsure = _trimesh_depth(room.scene, camera, poses[k].numpy())
        _assert_depth_matches(depth[k].numpy(), valid[k].numpy(), ref_depth, ref_valid, unsure)


# ------------------------------------------------------------------------ optic flow

DT = 1e-6  # finite-difference step (frames)


def _vectors(scale: float):
    return st.lists(st.floats(-scale, scale), min_size=3, max_size=3)


def _rotation(w: np.ndarray, t: float) -> np.ndarray:
    """``exp(t [w]x)`` by Rodrigues' formula; columns are the rotated camera axes."""
    theta = float(np.linalg.norm(w)) * t
    if theta == 0.0:
        return np.eye(3)
    k = w / np.linalg.norm(w)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1 - math.cos(theta)) * kx @ kx


def _points(depth: np.ndarray, camera: Camera) -> np.ndarray:
    """Camera-frame 3-D points ``Z / f * (x, y, f)`` of a depth image, ``(H, W, 3)``."""
    return depth[..., None] / camera.focal_length * _pixel_dirs(camera)


@_settings("flow_eq2_finite_differences")
@given(
    data=st.data(),
    room=rooms(),
    camera=cameras(),
    v=_vectors(3.0),
    w=_vectors(0.5),
    p0=_vectors(15.0),
)
def test_optic_flow_eq2_matches_finite_differences(data, room, camera, v, w, p0):
    """Static scene points seen from a camera rotating with ``w`` about a centre at ``-P0``
    (camera frame) that moves with ``v``: the projections' time derivative is eq. 2."""
    pose = data.draw(poses_in(room, max_poses=1, clearances=(0.5, 2.0, 5.0)))
    depth, valid = render_depth(room.scene, pose, camera)
    f = camera.focal_length
    x, y = camera.grid(F64)
    vt, wt, pt = (torch.tensor([c], dtype=F64) for c in (v, w, p0))
    flow = optic_flow(depth, valid, x, y, f, vt, wt, pt)[0].numpy()
    ok = valid[0].numpy()
    pts = _points(depth[0].numpy(), camera)[ok]  # (N, 3)
    v_, w_, p0_ = np.array(v), np.array(w), np.array(p0)

    def project(t: float) -> np.ndarray:
        rot = _rotation(w_, t)
        nodal = -p0_ + v_ * t + rot @ p0_
        cam = (pts - nodal) @ rot  # R^T (P - nodal), row-wise
        return f * cam[:, :2] / cam[:, 2:3]

    fd = (project(DT) - project(-DT)) / (2 * DT)
    err = np.abs(flow[:, ok].T - fd)
    assert (err <= 1e-6 + 1e-6 * np.abs(fd)).all(), float(err.max())
    assert (flow[:, ~ok] == 0).all() and np.isfinite(flow).all()


@_settings("flow_eq3_mounted_finite_differences")
@given(
    data=st.data(),
    room=rooms(),
    camera=cameras(),
    vz=st.floats(-3.0, 3.0),
    omega=st.floats(-1.0, 1.0),
    arm=st.floats(0.0, 20.0),
)
def test_curvilinear_flow_eq3_matches_mounted_camera_motion(data, room, camera, vz, omega, arm):
    """World points re-projected after the mounted camera's step (forward ``vz dt``, turn
    ``omega dt`` about an axis ``a`` cm to its left): their image velocity is eq. 3."""
    pose = data.draw(poses_in(room, max_poses=1, clearances=(0.5, 2.0, 5.0)))
    depth, valid = render_depth(room.scene, pose, camera)
    f, hcam = camera.focal_length, camera.mount_height
    x, y = camera.grid(F64)
    vzt, omt = torch.tensor([vz], dtype=F64), torch.tensor([omega], dtype=F64)
    flow = curvilinear_flow(depth, valid, x, y, f, vzt, omt, offset=arm)[0].numpy()
    ok = valid[0].numpy()
    p = pose[0].numpy()
    cam = _points(depth[0].numpy(), camera)[ok]
    right = np.array([math.cos(p[2]), 0.0, -math.sin(p[2])])
    fwd = np.array([math.sin(p[2]), 0.0, math.cos(p[2])])
    eye = np.array([p[0], 0.0, p[1]])
    world = eye + np.outer(cam[:, 0], right) + np.outer(cam[:, 2], fwd)
    world[:, 1] = hcam - cam[:, 1]

    def project(t: float) -> np.ndarray:
        moved = step_poses(pose, vzt * t, omt * t, arm=arm)[0].numpy()
        c = _to_camera(world, moved, hcam)
        return f * c[:, :2] / c[:, 2:3]

    fd = (project(DT) - project(-DT)) / (2 * DT)
    err = np.abs(flow[:, ok].T - fd)
    assert (err <= 1e-6 + 1e-6 * np.abs(fd)).all(), float(err.max())
    assert (flow[:, ~ok] == 0).all() and np.isfinite(flow).all()


# ------------------------------------------------------------------------ perception


def _all_finite(result) -> list[str]:
    """Names of the floating tensors in a result that hold NaN or inf."""
    bad = []
    for name, value in result._asdict().items():
        if isinstance(value, torch.Tensor) and value.is_floating_point():
            if not bool(torch.isfinite(value).all()):
                bad.append(name)
        elif isinstance(value, tuple) and hasattr(value, "_asdict"):
            bad += [f"{name}.{n}" for n in _all_finite(value)]
    return bad


@_settings("estimates_finite")
@given(
    data=st.data(),
    room=rooms(),
    size=st.sampled_from([12, 24, 50]),
    motion=st.lists(
        st.tuples(
            st.one_of(st.just(0.0), st.floats(-5.0, 5.0)),
            st.one_of(st.just(0.0), st.floats(-90.0, 90.0)),
        ),
        min_size=3,
        max_size=3,
    ),
)
def test_stereo_and_flow_estimates_never_nan(data, room, size, motion):
    poses = data.draw(poses_in(room))
    n = poses.shape[0]
    camera = Camera(width=size, height=size)
    speeds = torch.tensor([m[0] for m in motion[:n]], dtype=F64)
    yaw = torch.deg2rad(torch.tensor([m[1] for m in motion[:n]], dtype=F64))
    stereo = make_sensor("stereo", room.scene, camera).read(poses)
    flow = make_sensor("flow", room.scene, camera).read(poses, speeds, yaw)
    assert _all_finite(stereo) == [] and _all_finite(flow) == []
    for res in (stereo, flow):
        assert res.distances.shape == (n, 3)
        assert bool(((res.distances >= 1.0 - 1e-9) & (res.distances <= 100.0 + 1e-9)).all())
        assert bool(((res.confidence >= 0) & (res.confidence <= 1.0 + 1e-12)).all())


# ------------------------------------------------------------------------ segmentation


def _check_partition(seg, ok: torch.Tensor) -> None:
    """Ground and wall disjoint; every pixel exactly one of ground / wall / junk; border
    pixels and pixels with an unusable pixel in their 3x3 neighbourhood are junk."""
    ground, wall = seg.ground, seg.wall
    assert ground.dtype == torch.bool and wall.dtype == torch.bool
    junk = ~(ground | wall)
    labels = ground.long() + wall.long() + junk.long()
    assert bool((labels == 1).all())
    assert not bool((ground & wall).any())
    labelled = ground | wall
    assert not bool(labelled[:, 0].any() or labelled[:, -1].any())
    assert not bool(labelled[:, :, 0].any() or labelled[:, :, -1].any())
    bad = torch.nn.functional.max_pool2d((~ok).double()[:, None], 3, stride=1, padding=1)[:, 0]
    assert not bool((labelled & (bad > 0)).any())
    for tune in (seg.tune_x, seg.tune_y):
        assert bool(torch.isfinite(tune).all()) and bool(((tune >= 0) & (tune <= 1)).all())


_MAP_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(-1.0, 1.0),
    st.sampled_from([0.0, 0.5, 1e-3]),
)


@_settings("segmentation_random_maps")
@given(
    data=st.data(),
    shape=st.tuples(st.integers(1, 2), st.integers(3, 9), st.integers(3, 9)),
    with_mask=st.booleans(),
    sx=st.floats(1e-3, 1.0),
    sy=st.floats(1e-3, 1.0),
    eta=st.floats(0.01, 0.99),
)
def test_segmentation_partitions_random_maps(data, shape, with_mask, sx, sy, eta):
    values = data.draw(hnp.arrays(np.float64, shape, elements=_MAP_VALUES))
    m = torch.from_numpy(values)
    mask = None
    if with_mask:
        mask = torch.from_numpy(data.draw(hnp.arrays(np.bool_, shape)))
    seg = segment(m, mask, SegmentationParams(sigma_x=sx, sigma_y=sy, eta=eta))
    ok = torch.isfinite(m) if mask is None else mask & torch.isfinite(m)
    _check_partition(seg, ok)


@_settings("segmentation_rendered_disparity")
@given(data=st.data(), room=rooms(), size=st.integers(8, 30))
def test_segmentation_partitions_rendered_disparity(data, room, size):
    poses = data.draw(poses_in(room))
    camera = Camera(width=size, height=size)
    depth, valid = render_depth(room.scene, poses, camera)
    disp = disparity(depth, valid, camera.focal_length, 10.0)
    seg = segment(disp, valid)
    _check_partition(seg, valid)


# ------------------------------------------------------------------------ state index

_DISTANCES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 10.0, 20.0, 40.0, 1e300, -1e300]),
    st.floats(-50.0, 100.0),
)


@_settings("state_index_range")
@given(
    rows=hnp.arrays(np.float64, st.tuples(st.integers(1, 20), st.just(3)), elements=_DISTANCES),
    float32=st.booleans(),
)
def test_state_index_always_in_range(rows, float32):
    d = torch.from_numpy(rows)
    if float32:
        d = d.float()
    s = state_index(d)
    assert s.dtype == torch.long and s.shape == (rows.shape[0],)
    assert bool(((s >= 0) & (s < NUM_STATES)).all())
    b = distance_bins(d)
    assert bool(((b >= 0) & (b <= 2)).all())
    assert torch.equal(s, 9 * b[:, 0] + 3 * b[:, 1] + b[:, 2])
    far = torch.isnan(d) | (d > 20.0)
    assert bool((b[far] == 2).all())  # no estimate (NaN) and beyond 20 cm count as far
    assert bool((b[~torch.isnan(d) & (d <= 10.0)] == 0).all())


# ------------------------------------------------------------------------ backends

_BACKENDS = ("torch", "native") if native.available() else ("torch",)


def segmentation_params() -> st.SearchStrategy[SegmentationParams]:
    sigma_x, sigma_y, eta = st.floats(0.003, 0.05), st.floats(0.03, 0.5), st.floats(0.1, 0.9)
    return st.builds(SegmentationParams, sigma_x=sigma_x, sigma_y=sigma_y, eta=eta)


def _log_bank_of(draw, low: tuple[float, float], high: tuple[float, float], count, spacing="log"):
    return Bank(draw(st.floats(*low)), draw(st.floats(*high)), draw(count), spacing)


@st.composite
def stereo_params(draw) -> StereoParams:
    return StereoParams(
        baseline=draw(st.floats(2.0, 20.0)),
        segmentation=draw(segmentation_params()),
        sigma_distance=draw(st.floats(0.05, 0.4)),
        distance_bank=_log_bank_of(draw, (0.5, 2.0), (60.0, 300.0), st.integers(20, 150)),
        neighbors=draw(st.integers(0, 2)),
    )


@st.composite
def flow_params(draw) -> FlowParams:
    # odd yaw bank sizes on a symmetric range: 0 deg/frame is an entry, not a midpoint
    yaw = draw(st.sampled_from([(-100.0, 100.0, 101), (-100.0, 100.0, 51), (-60.0, 60.0, 121)]))
    return FlowParams(
        offset=draw(st.floats(0.0, 20.0)),
        segmentation=draw(segmentation_params()),
        sigma_yaw_deg=draw(st.floats(0.2, 2.0)),
        yaw_bank_deg=Bank(*yaw, "linear"),
        sigma_reciprocal_depth=draw(st.floats(0.3, 2.0)),
        reciprocal_depth_bank=_log_bank_of(draw, (1e-6, 1e-4), (10.0, 1e3), st.integers(100, 300)),
        depth_neighbors=draw(st.integers(0, 2)),
        sigma_speed=draw(st.floats(0.05, 0.3)),
        speed_bank=_log_bank_of(
            draw, (1e-3, 1e-1), (10.0, 1e3), st.integers(30, 120).map(lambda n: 2 * n), "signed_log"
        ),
        sigma_distance=draw(st.floats(0.4, 1.2)),
        distance_bank=_log_bank_of(draw, (0.5, 2.0), (60.0, 300.0), st.integers(20, 150)),
        neighbors=draw(st.integers(0, 2)),
    )


@_settings("backends_equal_reference")
@given(
    data=st.data(),
    scene_name=st.sampled_from(["room", "simple", "complex"]),
    size=st.sampled_from([(16, 16), (31, 24), (50, 50)]),
    fov=st.sampled_from([100.0, 140.0]),
    directions=st.lists(st.floats(-40.0, 40.0), min_size=1, max_size=5),
    stereo=stereo_params(),
    flow=flow_params(),
)
def test_every_backend_equals_the_reference(data, scene_name, size, fov, directions, stereo, flow):
    """Distance-only inference on every backend against the reference pipeline's
    distances, at rendered poses with the learning motions or arbitrary ones."""
    if scene_name == "room":
        room = data.draw(rooms())
        scene, height = room.scene, room.height
    else:
        scene, height = get_scene(scene_name), 100.0
        room = Room(scene, (0.0, 0.0, 0.0, 0.0), height)
    camera = Camera(width=size[0], height=size[1], fov_deg=fov,
                    mount_height=min(10.0, 0.9 * height))  # fmt: skip
    poses = data.draw(poses_in(room, max_poses=4))
    n = poses.shape[0]
    # arbitrary motions are offset off round numbers: a yaw rate exactly halfway between two
    # bank entries is a tie that rounding breaks differently on each backend
    motion = data.draw(st.lists(st.tuples(st.floats(-1.0, 4.0), st.floats(-70.0, 70.0)),
                                min_size=n, max_size=n))  # fmt: skip
    v = torch.tensor([m[0] + 1e-3 * math.sqrt(2) for m in motion], dtype=F64)
    w = torch.deg2rad(torch.tensor([m[1] + 1e-3 * math.sqrt(3) for m in motion], dtype=F64))
    dirs = tuple(directions)
    ref_s = StereoSensor(scene, camera, dirs, stereo).read(poses).distances
    ref_f = FlowSensor(scene, camera, dirs, flow).read(poses, v, w).distances
    for backend in _BACKENDS:
        got_s = StereoSensor(scene, camera, dirs, stereo, backend=backend)(poses)
        got_f = FlowSensor(scene, camera, dirs, flow, backend=backend)(poses, v, w)
        torch.testing.assert_close(got_s, ref_s, rtol=1e-9, atol=1e-12, msg=backend)
        torch.testing.assert_close(got_f, ref_f, rtol=1e-9, atol=1e-12, msg=backend)


@st.composite
def poses_facing_the_box(draw, room: Room, count: int = 4) -> torch.Tensor:
    """Poses ``(count, 3)`` 0.3–8 cm from the room's box walls, facing them within 40 deg."""
    xmin, zmin, xmax, zmax = room.box
    rows = []
    for _ in range(count):
        side = draw(st.integers(0, 3))
        u = draw(st.floats(0.1, 0.9))
        d = draw(st.floats(0.3, 8.0))
        off = math.radians(draw(st.floats(-40.0, 40.0)))
        # heading 0 faces +z; the walls at zmax, xmax, zmin, xmin face headings 0, 90, 180, 270
        if side == 0:
            x, z, h = xmin + u * (xmax - xmin), zmax - d, 0.0
        elif side == 1:
            x, z, h = xmax - d, zmin + u * (zmax - zmin), math.pi / 2
        elif side == 2:
            x, z, h = xmin + u * (xmax - xmin), zmin + d, math.pi
        else:
            x, z, h = xmin + d, zmin + u * (zmax - zmin), 1.5 * math.pi
        rows.append([x, z, h + off])
    return torch.tensor(rows, dtype=F64)


@_settings("no_ground_bound")
@given(data=st.data(), room=rooms(), fov=st.sampled_from([130.0, 140.0]))
def test_visibility_bound_never_invents_a_near_wall(data, room, fov):
    camera = Camera(fov_deg=fov, mount_height=min(10.0, 0.9 * room.height))
    anywhere = data.draw(poses_in(room, max_poses=2, clearances=(0.05, 1.0, 4.0)))
    poses = torch.cat([anywhere, data.draw(poses_facing_the_box(room))])
    inside = GroundTruthSensor(room.scene, camera, (0.0,))(poses)[:, 0] > 0.05
    poses = poses[inside]  # not on (or through) an inner wall
    n = poses.shape[0]
    motion = data.draw(st.lists(st.tuples(st.floats(0.5, 4.0), st.floats(-45.0, 45.0)),
                                min_size=n, max_size=n))  # fmt: skip
    v = torch.tensor([m[0] for m in motion], dtype=F64)
    w = torch.deg2rad(torch.tensor([m[1] for m in motion], dtype=F64))
    res = FlowSensor(room.scene, camera, (60.0, 0.0, -60.0)).read(poses, v, w)
    truth = GroundTruthSensor(room.scene, camera, (60.0, 0.0, -60.0))(poses)
    b = res.distance_bounded
    # an upper bound up to the labels' reach: a floor strip of up to two rows under a wall
    # is labelled wall, so the bound holds at the row two above its own (FlowParams.no_ground)
    cos_b = torch.cos(torch.deg2rad(torch.tensor([60.0, 0.0, -60.0], dtype=F64)))
    f = 0.5 * camera.plane_size / math.tan(math.radians(fov / 2))
    y = f * camera.mount_height / (res.distances * cos_b)  # the row the bound was read at
    reach = y / (y - 2 * camera.plane_size / camera.height)
    assert bool((truth[b] <= (res.distances * reach)[b] * (1 + 1e-9)).all())
    open_ahead = truth > 20.0
    assert not bool((b & open_ahead).any())
    assert not bool((b & (res.confidence > 0)).any())
