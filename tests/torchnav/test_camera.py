"""Tests of the Table 1 camera, its pixel grid and the world/camera transforms (docs/model.md)."""

from __future__ import annotations

import math

import pytest
import torch

from layers.checks import InputError
from torchnav.camera import Camera, camera_to_world, pose_frame, world_to_camera


def test_camera_smoke_defaults() -> None:
    cam = Camera()
    assert (cam.fov_deg, cam.width, cam.height, cam.plane_size) == (140.0, 50, 50, 1.0)
    assert (cam.max_range, cam.mount_height) == (1000.0, 10.0)
    assert cam.shape == (50, 50)


def test_camera_focal_length_known_value() -> None:
    # f = 0.5 / tan(70 deg) (docs/model.md §1).
    assert Camera().focal_length == pytest.approx(0.181985, abs=5e-7)
    assert Camera().focal_length == pytest.approx(0.5 / math.tan(math.radians(70.0)), rel=1e-15)
    assert Camera(fov_deg=90.0).focal_length == pytest.approx(0.5, rel=1e-12)


def test_camera_grid_shapes_and_cell_centres() -> None:
    cam = Camera()
    x, y = cam.grid()
    assert x.shape == y.shape == (50, 50)
    assert x.dtype == torch.float64
    expected = -0.5 + (torch.arange(50, dtype=torch.float64) + 0.5) / 50
    torch.testing.assert_close(x[0], expected, rtol=0, atol=1e-15)
    torch.testing.assert_close(y[:, 0], expected, rtol=0, atol=1e-15)
    # Columns grow to the right, rows grow downward: row 0 is the top (y < 0).
    assert float(x[0, 0]) == pytest.approx(-0.49) and float(x[0, -1]) == pytest.approx(0.49)
    assert float(y[0, 0]) == pytest.approx(-0.49) and float(y[-1, 0]) == pytest.approx(0.49)
    assert bool((y[0] == y[0, 0]).all()) and bool((x[:, 0] == x[0, 0]).all())


def test_camera_grid_non_square_and_float32() -> None:
    cam = Camera(width=4, height=3)
    x, y = cam.grid(torch.float32)
    assert x.shape == (3, 4) and x.dtype == torch.float32
    torch.testing.assert_close(x[0], torch.tensor([-0.375, -0.125, 0.125, 0.375]))
    torch.testing.assert_close(y[:, 0], torch.tensor([-1 / 3, 0.0, 1 / 3]))


def test_camera_ray_directions_shape_and_values() -> None:
    cam = Camera()
    d = cam.ray_directions()
    x, y = cam.grid()
    assert d.shape == (50, 50, 3)
    torch.testing.assert_close(d[..., 0], x)
    torch.testing.assert_close(d[..., 1], y)
    assert bool((d[..., 2] == cam.focal_length).all())


def test_camera_column_of_known_values() -> None:
    cam = Camera()
    assert cam.column_of(0.0) == pytest.approx(24.5)
    # beta = +60 deg is to the right: x = f tan(60 deg) = 0.31521 cm -> column 40.26.
    x = cam.focal_length * math.tan(math.radians(60.0))
    assert cam.column_of(60.0) == pytest.approx((x + 0.5) * 50 - 0.5)
    assert cam.column_of(60.0) == pytest.approx(40.2604, abs=1e-4)
    assert cam.column_of(-60.0) == pytest.approx(49.0 - cam.column_of(60.0))


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"fov_deg": 180.0}, "fov_deg"),
        ({"fov_deg": 0.0}, "fov_deg"),
        ({"fov_deg": float("nan")}, "fov_deg"),
        ({"width": 2}, "width"),
        ({"width": 3.5}, "width"),
        ({"height": True}, "height"),
        ({"plane_size": -1.0}, "plane_size"),
        ({"max_range": 0.0}, "max_range"),
        ({"max_range": float("inf")}, "max_range"),
        ({"mount_height": float("nan")}, "mount_height"),
        ({"mount_height": "10"}, "mount_height"),
    ],
)
def test_camera_exceptions(kwargs: dict, fragment: str) -> None:
    with pytest.raises(InputError, match=fragment):
        Camera(**kwargs)


def test_pose_frame_known_values() -> None:
    poses = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, math.pi / 2]], dtype=torch.float64)
    forward, right = pose_frame(poses)
    torch.testing.assert_close(forward, torch.tensor([[0.0, 1.0], [1.0, 0.0]], dtype=torch.float64))
    torch.testing.assert_close(right, torch.tensor([[1.0, 0.0], [0.0, -1.0]], dtype=torch.float64))


def test_world_to_camera_known_values_heading_30() -> None:
    h = math.radians(30.0)
    pose = torch.tensor([[1.0, 2.0, h]], dtype=torch.float64)
    ahead = [1.0 + 10 * math.sin(h), 10.0, 2.0 + 10 * math.cos(h)]  # 10 cm straight ahead
    right_floor = [1.0 + 5 * math.cos(h), 0.0, 2.0 - 5 * math.sin(h)]  # 5 cm right, on floor
    above = [1.0, 25.0, 2.0]  # 15 cm above the nodal point
    pts = torch.tensor([ahead, right_floor, above], dtype=torch.float64)
    cam = world_to_camera(pts, pose, 10.0)
    expected = torch.tensor([[[0.0, 0.0, 10.0], [5.0, 10.0, 0.0], [0.0, -15.0, 0.0]]])
    torch.testing.assert_close(cam, expected.double(), rtol=0, atol=1e-12)


def test_world_camera_round_trip_batched() -> None:
    g = torch.Generator().manual_seed(3)
    poses = torch.stack(
        [
            torch.empty(4, dtype=torch.float64).uniform_(-30, 30, generator=g),
            torch.empty(4, dtype=torch.float64).uniform_(-15, 15, generator=g),
            torch.empty(4, dtype=torch.float64).uniform_(-7, 7, generator=g),
        ],
        dim=1,
    )
    pts = torch.randn(4, 6, 3, dtype=torch.float64, generator=g) * 20
    back = camera_to_world(world_to_camera(pts, poses, 10.0), poses, 10.0)
    torch.testing.assert_close(back, pts, rtol=0, atol=1e-12)
    # A (N, 3) point set is broadcast over the poses, and batched equals single.
    shared = world_to_camera(pts[0], poses, 10.0)
    for b in range(4):
        single = world_to_camera(pts[0], poses[b : b + 1], 10.0)
        torch.testing.assert_close(shared[b : b + 1], single, rtol=0, atol=0)
