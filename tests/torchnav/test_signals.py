"""Tests of torchnav.signals: eq. 1 disparity, eq. 2 / eq. 3 optic flow.

The flow tests compare the analytic flow with central finite differences of projected 3-D
points over a tiny rigid motion, independently of the renderer.
"""

from __future__ import annotations

import math

import pytest
import torch

from torchnav.camera import Camera, camera_to_world, world_to_camera
from torchnav.kinematics import step_poses
from torchnav.signals import (
    ShapeError,
    SignalError,
    curvilinear_flow,
    disparity,
    optic_flow,
    scaled_reciprocal_depth,
)

F = Camera().focal_length
DT = 1e-5  # finite-difference step (frames, or rad for the turn tests)
TOL = 1e-8  # absolute tolerance on flow in image-plane cm/frame


def _points(gen: torch.Generator, b: int, n: int) -> tuple[torch.Tensor, ...]:
    """Image coords (B,1,N), depths (B,1,N) and camera-frame points (B,N,3) in front."""
    x = (torch.rand(b, 1, n, generator=gen, dtype=torch.float64) - 0.5) * 1.0
    y = (torch.rand(b, 1, n, generator=gen, dtype=torch.float64) - 0.5) * 1.0
    z = 5.0 + 195.0 * torch.rand(b, 1, n, generator=gen, dtype=torch.float64)
    pts = torch.stack([x * z / F, y * z / F, z], dim=-1)[:, 0]  # [B,N,3]
    return x, y, z, pts


def _skew(w: torch.Tensor) -> torch.Tensor:
    o = torch.zeros_like(w[:, 0])
    wx, wy, wz = w.unbind(-1)
    return torch.stack(
        [
            torch.stack([o, -wz, wy], -1),
            torch.stack([wz, o, -wx], -1),
            torch.stack([-wy, wx, o], -1),
        ],
        dim=-2,
    )


def _project_after(pts, v, w, p0, t):
    """Camera-frame coords of static points after the camera moved rigidly for time t.

    The rotation centre (at -P0 in the initial camera frame) translates by v t and the camera
    rotates about it by R = exp(t [w]x).
    """
    rot = torch.linalg.matrix_exp(t * _skew(w))  # [B,3,3], columns: new camera axes
    nodal = -p0 + v * t + (rot @ p0[..., None])[..., 0]
    rel = pts - nodal[:, None, :]
    cam = torch.einsum("bji,bnj->bni", rot, rel)  # R^T (P - nodal)
    return F * cam[..., 0] / cam[..., 2], F * cam[..., 1] / cam[..., 2]


def _fd_flow(pts, v, w, p0):
    xp, yp = _project_after(pts, v, w, p0, DT)
    xm, ym = _project_after(pts, v, w, p0, -DT)
    return torch.stack([(xp - xm) / (2 * DT), (yp - ym) / (2 * DT)], dim=1)[:, :, None, :]


# --------------------------------------------------------------------------- disparity


def test_disparity_smoke_and_shapes():
    depth = torch.full((3, 4, 5), 20.0, dtype=torch.float64)
    d = disparity(depth, torch.ones(3, 4, 5, dtype=torch.bool), F)
    assert d.shape == (3, 4, 5) and d.dtype == torch.float64


def test_disparity_known_value():
    depth = torch.tensor([[[10.0, 20.0]]], dtype=torch.float64)
    d = disparity(depth, torch.ones(1, 1, 2, dtype=torch.bool), F, baseline=10.0)
    torch.testing.assert_close(d, torch.tensor([[[F, F / 2]]], dtype=torch.float64))


def test_disparity_masked_and_zero_depth_give_zero_not_nan():
    depth = torch.tensor([[[0.0, 10.0, 0.0, -3.0, math.inf, math.nan]]], dtype=torch.float64)
    valid = torch.tensor([[[False, False, True, True, True, True]]])
    d = disparity(depth, valid, F)
    assert torch.equal(d, torch.zeros_like(d))


def test_disparity_float32():
    depth = torch.tensor([[[10.0, 0.0]]], dtype=torch.float32)
    d = disparity(depth, torch.tensor([[[True, False]]]), F)
    assert d.dtype == torch.float32
    assert d[0, 0, 0].item() == pytest.approx(F, rel=1e-6)
    assert d[0, 0, 1].item() == 0.0


def test_disparity_batched_equals_single():
    gen = torch.Generator().manual_seed(0)
    depth = 1 + 100 * torch.rand(4, 6, 7, generator=gen, dtype=torch.float64)
    valid = torch.rand(4, 6, 7, generator=gen) > 0.3
    full = disparity(depth, valid, F)
    for k in range(4):
        assert torch.equal(full[k : k + 1], disparity(depth[k : k + 1], valid[k : k + 1], F))


def test_disparity_exceptions():
    depth = torch.ones(2, 3, 4, dtype=torch.float64)
    ok = torch.ones(2, 3, 4, dtype=torch.bool)
    with pytest.raises(ShapeError, match=r"valid: expected shape \(B, H, W\) = \(2, 3, 4\), got"):
        disparity(depth, ok[0], F)
    with pytest.raises(ShapeError, match=r"depth: expected shape \(B, H, W\), got \(3, 4\)"):
        disparity(depth[0], ok[0], F)
    with pytest.raises(SignalError, match=r"valid: expected dtype torch\.bool"):
        disparity(depth, ok.double(), F)
    with pytest.raises(SignalError, match="focal_length"):
        disparity(depth, ok, -1.0)
    with pytest.raises(SignalError, match="baseline"):
        disparity(depth, ok, F, baseline=math.nan)
    with pytest.raises(SignalError, match="depth: expected a floating-point"):
        disparity(torch.ones(2, 3, 4, dtype=torch.long), ok, F)
    assert issubclass(ShapeError, ValueError)


# --------------------------------------------------------------------------- eq. 2


def test_optic_flow_smoke_and_shapes():
    cam = Camera()
    x, y = cam.grid()
    depth = torch.full((2, *cam.shape), 30.0, dtype=torch.float64)
    valid = torch.ones_like(depth, dtype=torch.bool)
    flow = optic_flow(depth, valid, x, y, F, torch.zeros(2, 3), torch.zeros(2, 3))
    assert flow.shape == (2, 2, 50, 50) and flow.dtype == torch.float64
    assert torch.equal(flow, torch.zeros_like(flow))
    # per-robot grids (B,H,W) and offsets (B,3) are accepted too
    flow_b = optic_flow(
        depth, valid, x.expand(2, -1, -1), y.expand(2, -1, -1), F,
        torch.ones(2, 3), torch.ones(2, 3), torch.ones(2, 3),
    )  # fmt: skip
    assert flow_b.shape == (2, 2, 50, 50)


def test_optic_flow_matches_finite_differences_random_6dof_with_offset():
    gen = torch.Generator().manual_seed(1)
    b, n = 6, 400
    x, y, z, pts = _points(gen, b, n)
    v = 4 * (torch.rand(b, 3, generator=gen, dtype=torch.float64) - 0.5)
    w = 0.6 * (torch.rand(b, 3, generator=gen, dtype=torch.float64) - 0.5)
    p0 = 20 * (torch.rand(b, 3, generator=gen, dtype=torch.float64) - 0.5)
    valid = torch.ones_like(z, dtype=torch.bool)
    flow = optic_flow(z, valid, x, y, F, v, w, p0)
    fd = _fd_flow(pts, v, w, p0)
    assert flow.abs().max() > 1e-2  # a non-trivial motion
    assert (flow - fd).abs().max() < TOL


def test_optic_flow_translation_only_and_rotation_only_fd():
    gen = torch.Generator().manual_seed(2)
    x, y, z, pts = _points(gen, 2, 100)
    valid = torch.ones_like(z, dtype=torch.bool)
    v = torch.tensor([[1.0, -0.5, 2.0], [0.0, 0.0, -1.0]], dtype=torch.float64)
    zero = torch.zeros(2, 3, dtype=torch.float64)
    fd_t = _fd_flow(pts, v, zero, zero)
    assert (optic_flow(z, valid, x, y, F, v, zero) - fd_t).abs().max() < TOL
    w = torch.tensor([[0.1, 0.2, -0.3], [0.0, 0.5, 0.0]], dtype=torch.float64)
    fd_r = _fd_flow(pts, zero, w, zero)
    assert (optic_flow(z, valid, x, y, F, zero, w) - fd_r).abs().max() < TOL


def test_optic_flow_known_value_right_turn_moves_centre_left():
    z = torch.full((1, 1, 1), 50.0, dtype=torch.float64)
    ok = torch.ones(1, 1, 1, dtype=torch.bool)
    zero = torch.zeros(1, 1, dtype=torch.float64)
    w = torch.tensor([[0.0, 0.5, 0.0]], dtype=torch.float64)
    flow = optic_flow(z, ok, zero, zero, F, torch.zeros(1, 3, dtype=torch.float64), w)
    torch.testing.assert_close(flow.flatten(), torch.tensor([-0.5 * F, 0.0], dtype=torch.float64))


def test_optic_flow_masked_and_zero_depth():
    cam = Camera(width=5, height=5)
    x, y = cam.grid()
    depth = torch.zeros(1, 5, 5, dtype=torch.float64)
    depth[0, 2] = 10.0
    valid = depth > 0
    valid[0, 0, 0] = True  # valid but zero depth: treated as no signal
    v = torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64)
    w = torch.tensor([[0.0, 0.3, 0.0]], dtype=torch.float64)
    flow = optic_flow(depth, valid, x, y, F, v, w, torch.tensor([10.0, 0.0, 0.0]))
    assert torch.isfinite(flow).all()
    assert torch.equal(flow[:, :, ~(depth[0] > 0)], torch.zeros(1, 2, 20, dtype=torch.float64))
    assert (flow[0, :, 2] != 0).any()


def test_optic_flow_float32():
    cam = Camera()
    x, y = cam.grid(torch.float32)
    depth = torch.full((1, 50, 50), 30.0)
    valid = torch.ones(1, 50, 50, dtype=torch.bool)
    flow = optic_flow(depth, valid, x, y, F, torch.tensor([[0.0, 0.0, 2.0]]), torch.zeros(1, 3))
    ref = optic_flow(
        depth.double(), valid, x.double(), y.double(), F,
        torch.tensor([[0.0, 0.0, 2.0]]), torch.zeros(1, 3),
    )  # fmt: skip
    assert flow.dtype == torch.float32
    torch.testing.assert_close(flow.double(), ref, rtol=1e-5, atol=1e-7)


def test_optic_flow_batched_equals_single():
    gen = torch.Generator().manual_seed(3)
    x, y, z, _ = _points(gen, 5, 50)
    valid = torch.rand(5, 1, 50, generator=gen) > 0.2
    v = torch.randn(5, 3, generator=gen, dtype=torch.float64)
    w = torch.randn(5, 3, generator=gen, dtype=torch.float64)
    p0 = torch.randn(5, 3, generator=gen, dtype=torch.float64)
    full = optic_flow(z, valid, x, y, F, v, w, p0)
    for k in range(5):
        s = slice(k, k + 1)
        one = optic_flow(z[s], valid[s], x[s], y[s], F, v[s], w[s], p0[s])
        torch.testing.assert_close(full[s], one, rtol=0, atol=0)


def test_optic_flow_exceptions():
    z = torch.ones(2, 3, 4, dtype=torch.float64)
    ok = torch.ones(2, 3, 4, dtype=torch.bool)
    x = torch.zeros(3, 4, dtype=torch.float64)
    v = torch.zeros(2, 3, dtype=torch.float64)
    with pytest.raises(ShapeError, match=r"x: expected shape \(H, W\) = \(3, 4\), got \(4, 3\)"):
        optic_flow(z, ok, x.T, x, F, v, v)
    with pytest.raises(ShapeError, match=r"linear_velocity: expected shape \(B, 3\) = \(2, 3\)"):
        optic_flow(z, ok, x, x, F, v[:1], v)
    with pytest.raises(ShapeError, match="angular_velocity"):
        optic_flow(z, ok, x, x, F, v, v[:, :2])
    with pytest.raises(ShapeError, match=r"nodal_offset: expected shape \(3,\), got \(2,\)"):
        optic_flow(z, ok, x, x, F, v, v, torch.zeros(2))
    with pytest.raises(ShapeError, match="nodal_offset"):
        optic_flow(z, ok, x, x, F, v, v, torch.zeros(3, 3))


# --------------------------------------------------------------------------- eq. 3


def test_curvilinear_flow_smoke_and_shapes():
    cam = Camera()
    x, y = cam.grid()
    depth = torch.full((3, 50, 50), 25.0, dtype=torch.float64)
    valid = torch.ones_like(depth, dtype=torch.bool)
    flow = curvilinear_flow(depth, valid, x, y, F, torch.full((3,), 2.0), torch.zeros(3))
    assert flow.shape == (3, 2, 50, 50)
    big_v = scaled_reciprocal_depth(depth, valid, torch.full((3,), 2.0), torch.zeros(3))
    assert big_v.shape == (3, 50, 50)
    torch.testing.assert_close(big_v, torch.full_like(depth, 2.0 / 25.0))


def test_curvilinear_flow_equals_optic_flow_special_case():
    gen = torch.Generator().manual_seed(4)
    x, y, z, _ = _points(gen, 8, 300)
    valid = torch.rand(8, 1, 300, generator=gen) > 0.1
    vz = 4 * torch.rand(8, generator=gen, dtype=torch.float64) - 2
    om = torch.rand(8, generator=gen, dtype=torch.float64) - 0.5
    a = 10.0
    curvi = curvilinear_flow(z, valid, x, y, F, vz, om, offset=a)
    zero = torch.zeros_like(vz)
    v = torch.stack([zero, zero, vz], -1)
    w = torch.stack([zero, om, zero], -1)
    general = optic_flow(z, valid, x, y, F, v, w, torch.tensor([a, 0.0, 0.0]))
    torch.testing.assert_close(curvi, general, rtol=1e-12, atol=1e-14)


def test_curvilinear_flow_matches_finite_differences_with_offset():
    gen = torch.Generator().manual_seed(5)
    b, n = 6, 400
    x, y, z, pts = _points(gen, b, n)
    valid = torch.ones_like(z, dtype=torch.bool)
    vz = 4 * torch.rand(b, generator=gen, dtype=torch.float64) - 2
    om = torch.rand(b, generator=gen, dtype=torch.float64) - 0.5
    zero = torch.zeros_like(vz)
    v = torch.stack([zero, zero, vz], -1)
    w = torch.stack([zero, om, zero], -1)
    p0 = torch.tensor([10.0, 0.0, 0.0], dtype=torch.float64).expand(b, 3)
    fd = _fd_flow(pts, v, w, p0)
    flow = curvilinear_flow(z, valid, x, y, F, vz, om, offset=10.0)
    assert (flow - fd).abs().max() < TOL


def _mounted_fd(poses, forward, turn, arm, x, y, z, mount):
    """FD flow of world points seen before/after step_poses(±tiny) (per unit of motion)."""
    cam = torch.stack([x * z / F, y * z / F, z], dim=-1)[:, 0]  # [B,N,3]
    world = camera_to_world(cam, poses, mount)
    # check the round trip so the FD starts from the sampled image coordinates
    torch.testing.assert_close(world_to_camera(world, poses, mount), cam)
    out = []
    for sign in (1.0, -1.0):
        moved = step_poses(poses, sign * DT * forward, sign * DT * turn, arm=arm)
        c = world_to_camera(world, moved, mount)
        out.append(torch.stack([F * c[..., 0] / c[..., 2], F * c[..., 1] / c[..., 2]], dim=1))
    return ((out[0] - out[1]) / (2 * DT))[:, :, None, :]


def _random_poses(gen, b):
    xz = 40 * (torch.rand(b, 2, generator=gen, dtype=torch.float64) - 0.5)
    h = 2 * math.pi * torch.rand(b, 1, generator=gen, dtype=torch.float64)
    return torch.cat([xz, h], dim=1)


def _pure_turn(seed: int, arm: float):
    """Six random poses, 400 points each, six turn rates (rad/s) and the FD flow per rad of a
    tiny pure turn of the camera mounted ``arm`` cm ahead of the turning axis."""
    gen = torch.Generator().manual_seed(seed)
    b, n = 6, 400
    x, y, z, _ = _points(gen, b, n)
    poses = _random_poses(gen, b)
    om = torch.tensor([0.5236, -0.5236, 0.1, -0.3, 1.0, 0.05], dtype=torch.float64)
    still, unit = torch.zeros(b, dtype=torch.float64), torch.ones(b, dtype=torch.float64)
    return x, y, z, om, _mounted_fd(poses, still, unit, arm, x, y, z, 10.0)


def test_mounted_camera_turn_makes_eq3_exact():
    """step_poses(arm=10) by a tiny turn: FD flow per rad times omega == eq. 3 with vz = 0."""
    x, y, z, om, fd_per_rad = _pure_turn(6, arm=10.0)
    b = om.shape[0]
    valid = torch.ones_like(z, dtype=torch.bool)
    flow = curvilinear_flow(z, valid, x, y, F, torch.zeros(b), om, offset=10.0)
    assert (fd_per_rad * om[:, None, None, None] - flow).abs().max() < TOL
    # the offset matters: eq. 3 without it does not match the mounted camera
    flow0 = curvilinear_flow(z, valid, x, y, F, torch.zeros(b), om, offset=0.0)
    assert (fd_per_rad * om[:, None, None, None] - flow0).abs().max() > 1e-3


def test_mounted_camera_forward_and_turn_step_matches_eq3():
    gen = torch.Generator().manual_seed(7)
    b, n = 4, 300
    x, y, z, _ = _points(gen, b, n)
    poses = _random_poses(gen, b)
    vz = torch.tensor([2.0, 0.0, -1.0, 3.0], dtype=torch.float64)
    om = torch.tensor([0.5236, -0.5236, 0.2, 0.0], dtype=torch.float64)
    fd = _mounted_fd(poses, vz, om, 10.0, x, y, z, 10.0)
    flow = curvilinear_flow(z, torch.ones_like(z, dtype=torch.bool), x, y, F, vz, om, 10.0)
    assert (fd - flow).abs().max() < TOL


def test_turn_in_place_matches_eq2_without_offset():
    """arm = 0: a pure tiny turn is a rotation about the nodal point, eq. 2 with P0 = 0."""
    x, y, z, om, fd_per_rad = _pure_turn(8, arm=0.0)
    b = om.shape[0]
    zero = torch.zeros_like(om)
    w = torch.stack([zero, om, zero], -1)
    valid = torch.ones_like(z, dtype=torch.bool)
    flow = optic_flow(z, valid, x, y, F, torch.zeros(b, 3, dtype=torch.float64), w)
    assert (fd_per_rad * om[:, None, None, None] - flow).abs().max() < TOL


def test_curvilinear_flow_known_values():
    z = torch.tensor([[[20.0]]], dtype=torch.float64)
    ok = torch.ones(1, 1, 1, dtype=torch.bool)
    px = torch.full((1, 1), 0.1, dtype=torch.float64)
    py = torch.full((1, 1), 0.2, dtype=torch.float64)
    vz, om = torch.tensor([2.0]), torch.tensor([0.1])
    flow = curvilinear_flow(z, ok, px, py, F, vz, om, offset=10.0)
    big_v = (2.0 - 10.0 * 0.1) / 20.0
    expected = [big_v * 0.1 - 0.1 * (F * F + 0.01) / F, big_v * 0.2 - 0.1 * 0.1 * 0.2 / F]
    torch.testing.assert_close(flow.flatten(), torch.tensor(expected, dtype=torch.float64))


def test_curvilinear_flow_masked_zero_depth_float32():
    depth = torch.tensor([[[0.0, 10.0]]], dtype=torch.float32)
    valid = torch.tensor([[[True, True]]])
    px = torch.tensor([[0.1, 0.1]])
    flow = curvilinear_flow(depth, valid, px, px, F, torch.tensor([2.0]), torch.tensor([0.5]))
    assert flow.dtype == torch.float32 and torch.isfinite(flow).all()
    assert flow[0, :, 0, 0].tolist() == [0.0, 0.0]
    assert (flow[0, :, 0, 1] != 0).all()
    big_v = scaled_reciprocal_depth(depth, valid, torch.tensor([2.0]), torch.tensor([0.5]))
    assert big_v[0, 0, 0].item() == 0.0 and big_v[0, 0, 1].item() == pytest.approx(-0.3)


def test_curvilinear_flow_batched_equals_single():
    gen = torch.Generator().manual_seed(9)
    x, y, z, _ = _points(gen, 4, 60)
    valid = torch.rand(4, 1, 60, generator=gen) > 0.2
    vz = torch.randn(4, generator=gen, dtype=torch.float64)
    om = torch.randn(4, generator=gen, dtype=torch.float64)
    full = curvilinear_flow(z, valid, x, y, F, vz, om)
    for k in range(4):
        s = slice(k, k + 1)
        torch.testing.assert_close(
            full[s], curvilinear_flow(z[s], valid[s], x[s], y[s], F, vz[s], om[s]), rtol=0, atol=0
        )


def test_curvilinear_flow_exceptions():
    z = torch.ones(2, 3, 4, dtype=torch.float64)
    ok = torch.ones(2, 3, 4, dtype=torch.bool)
    x = torch.zeros(3, 4, dtype=torch.float64)
    with pytest.raises(ShapeError, match=r"forward_speed: expected shape \(B,\) = \(2,\), got"):
        curvilinear_flow(z, ok, x, x, F, torch.zeros(3), torch.zeros(2))
    with pytest.raises(ShapeError, match="yaw_rate"):
        curvilinear_flow(z, ok, x, x, F, torch.zeros(2), torch.zeros(2, 1))
    with pytest.raises(SignalError, match="offset"):
        curvilinear_flow(z, ok, x, x, F, torch.zeros(2), torch.zeros(2), offset=math.inf)
    with pytest.raises(ShapeError, match="y: expected shape"):
        curvilinear_flow(z, ok, x, torch.zeros(5, 3, 4), F, torch.zeros(2), torch.zeros(2))
