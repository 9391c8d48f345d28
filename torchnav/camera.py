"""The Table 1 pinhole camera, its pixel grid and the world-to-camera transform.

Conventions (``docs/model.md`` §1): the world floor is the ``x``–``z`` plane with ``+y`` up; a
pose is ``(x, z, heading)`` of the camera's nodal point with ``heading`` measured from
``+z`` toward ``+x`` (clockwise seen from above). The camera frame has ``X`` right, ``Y``
down and ``Z`` forward, so the floor is the plane ``Y = +height``. Image coordinates are
``x = f X / Z`` and ``y = f Y / Z`` on a ``[-0.5, 0.5]^2`` cm plane sampled at cell centres,
row 0 at the top.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from layers.checks import InputError, check_int, check_positive
from layers.params import DEFAULT_MOUNT_HEIGHT

__all__ = ["Camera", "camera_to_world", "pose_frame", "world_to_camera"]


@dataclass(frozen=True)
class Camera:
    """Pinhole camera of Table 1.

    Attributes:
        fov_deg: Field of view in degrees, the same horizontally and vertically (140).
        width: Number of pixel columns (50).
        height: Number of pixel rows (50).
        plane_size: Side of the square image plane in cm (1 cm, i.e. ``[-0.5, 0.5]``).
        max_range: Range of visibility in cm (1000); no hit within it is "no signal".
        mount_height: Height of the nodal point above the floor in cm (``hcam = 10``).

    Example:
        >>> cam = Camera()
        >>> round(cam.focal_length, 6)
        0.181985
        >>> x, y = cam.grid()
        >>> tuple(x.shape), float(x[0, 0]), float(y[0, 0])
        ((50, 50), -0.49, -0.49)
    """

    fov_deg: float = 140.0
    width: int = 50
    height: int = 50
    plane_size: float = 1.0
    max_range: float = 1000.0
    mount_height: float = DEFAULT_MOUNT_HEIGHT

    def __post_init__(self) -> None:
        check_positive("fov_deg", self.fov_deg)
        if not self.fov_deg < 180.0:
            raise InputError(f"fov_deg: expected a value in (0, 180) degrees, got {self.fov_deg}")
        check_int("width", self.width, minimum=3)
        check_int("height", self.height, minimum=3)
        check_positive("plane_size", self.plane_size)
        check_positive("max_range", self.max_range)
        check_positive("mount_height", self.mount_height)

    @property
    def focal_length(self) -> float:
        """Focal length ``f = (plane_size / 2) / tan(fov / 2)`` in cm (0.181985 for Table 1)."""
        return 0.5 * self.plane_size / math.tan(math.radians(self.fov_deg) / 2.0)

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(height, width)``."""
        return (self.height, self.width)

    def grid(
        self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
    ) -> tuple[Tensor, Tensor]:
        """Image-plane coordinates of the pixel centres.

        Returns:
            ``(x, y)``, each of shape ``(H, W)``; ``x`` grows to the right along columns,
            ``y`` grows downward along rows (row 0 is the top of the image).
        """
        half = 0.5 * self.plane_size
        xs = -half + (torch.arange(self.width, dtype=dtype, device=device) + 0.5) * (
            self.plane_size / self.width
        )
        ys = -half + (torch.arange(self.height, dtype=dtype, device=device) + 0.5) * (
            self.plane_size / self.height
        )
        y, x = torch.meshgrid(ys, xs, indexing="ij")
        return x, y

    def column_of(self, beta_deg: float) -> float:
        """Fractional pixel column of the visual direction ``beta`` (positive to the right).

        The image column of a direction is ``x = f tan(beta)`` (``docs/model.md`` §1); the return
        value is in pixel units, ``0`` being the centre of the first column.
        """
        x = self.focal_length * math.tan(math.radians(beta_deg))
        return (x + 0.5 * self.plane_size) * self.width / self.plane_size - 0.5

    def ray_directions(
        self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
    ) -> Tensor:
        """Camera-frame ray directions ``(x, y, f)`` through the pixel centres, shape ``(H, W, 3)``.

        A point at depth ``Z`` along pixel ``(i, j)`` is ``Z / f * (x, y, f)``.
        """
        x, y = self.grid(dtype, device)
        return torch.stack([x, y, torch.full_like(x, self.focal_length)], dim=-1)


def pose_frame(poses: Tensor) -> tuple[Tensor, Tensor]:
    """``(forward, right)`` unit vectors ``(B, 2)`` in the floor plane of poses ``(B, 3)``
    ``(x, z, heading rad)``: ``(sin h, cos h)`` and ``(cos h, -sin h)``."""
    h = poses[:, 2]
    forward = torch.stack([torch.sin(h), torch.cos(h)], dim=-1)
    right = torch.stack([torch.cos(h), -torch.sin(h)], dim=-1)
    return forward, right


def world_to_camera(points: Tensor, poses: Tensor, mount_height: float) -> Tensor:
    """Express world points ``(x, y, z)`` in each pose's camera frame ``(X, Y, Z)``.

    Args:
        points: ``(B, N, 3)`` or ``(N, 3)`` world points in cm.
        poses: ``(B, 3)`` rows ``(x, z, heading)``.
        mount_height: Height of the nodal point above the floor (cm).

    Returns:
        ``(B, N, 3)`` camera coordinates: ``X`` right, ``Y`` down, ``Z`` forward.
    """
    if points.dim() == 2:
        points = points.unsqueeze(0).expand(poses.shape[0], -1, -1)
    forward, right = pose_frame(poses)  # [B,2] each
    dx = points[..., 0] - poses[:, None, 0]
    dz = points[..., 2] - poses[:, None, 1]
    big_x = dx * right[:, None, 0] + dz * right[:, None, 1]
    big_y = mount_height - points[..., 1]
    big_z = dx * forward[:, None, 0] + dz * forward[:, None, 1]
    return torch.stack([big_x, big_y, big_z], dim=-1)


def camera_to_world(points: Tensor, poses: Tensor, mount_height: float) -> Tensor:
    """Inverse of :func:`world_to_camera` (its arguments, ``points`` ``(B, N, 3)`` in the
    camera frame): ``(B, N, 3)`` world points ``(x, y, z)``."""
    forward, right = pose_frame(poses)
    big_x, big_y, big_z = points.unbind(-1)
    wx = poses[:, None, 0] + big_x * right[:, None, 0] + big_z * forward[:, None, 0]
    wz = poses[:, None, 1] + big_x * right[:, None, 1] + big_z * forward[:, None, 1]
    wy = mount_height - big_y
    return torch.stack([wx, wy, wz], dim=-1)
