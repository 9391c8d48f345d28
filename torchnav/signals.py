"""Analytic stereo disparity (eq. 1) and optic flow (eqs. 2–3) from a depth image.

All functions are batched over ``B`` robots and masked: a pixel is used only where it is
valid **and** its depth is finite and positive; elsewhere the output is exactly ``0``.
Outputs have the dtype and device of ``depth`` (float32 or float64); velocities are cast.

Units (``docs/model.md`` §1–2): depth ``Z`` and image coordinates ``x, y`` in cm (the image plane
is ``[-0.5, 0.5]^2`` cm), focal length in cm, linear velocities in cm/frame, angular
velocities in rad/frame, flow in image-plane cm/frame, disparity in image-plane cm. Frames:
camera ``X`` right, ``Y`` down, ``Z`` forward; a positive yaw rate ``omega`` (rotation about
``+Y``, i.e. down) turns the camera right, so the scene moves left at the image centre.

Bad arguments raise :class:`SignalError`, :class:`layers.checks.ShapeError` or
:class:`layers.checks.DTypeError`, naming the argument.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from layers.checks import InputError, InputTypeError, ShapeError, as_tensor, check_shape
from layers.flow import rotational_flow_kernel

__all__ = [
    "ShapeError", "SignalError", "curvilinear_flow", "curvilinear_flow_kernel", "disparity",
    "disparity_kernel", "optic_flow", "optic_flow_kernel", "pitched_curvilinear_flow",
    "pitched_flow_kernel", "scaled_reciprocal_depth"
]  # fmt: skip

#: Stereo baseline of Table 1 in cm.
DEFAULT_BASELINE = 10.0
#: Rotation-centre offset ``a`` of eq. 3 (Table 1) in cm.
DEFAULT_OFFSET = 10.0


class SignalError(InputError):
    """An argument of a signal or kinematics function is invalid."""


def _positive(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SignalError(f"{name}: expected a finite positive number, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise SignalError(f"{name}: expected a finite positive number, got {value!r}")
    return float(value)


def _tensor(name: str, value: object, like: Tensor | None = None) -> Tensor:
    try:
        if like is None:
            return as_tensor(name, value)
        return as_tensor(name, value, dtype=like.dtype, device=like.device)
    except (InputError, InputTypeError) as err:
        raise SignalError(str(err)) from None


def _check_depth(depth: object, valid: object) -> tuple[Tensor, Tensor, dict[str, int]]:
    depth_t = _tensor("depth", depth)
    if not depth_t.is_floating_point():
        raise SignalError(f"depth: expected a floating-point tensor, got dtype {depth_t.dtype}")
    dims: dict[str, int] = {}
    check_shape("depth", depth_t, ("B", "H", "W"), dims)
    if not isinstance(valid, Tensor):
        raise SignalError(f"valid: expected a bool tensor, got {type(valid).__name__}")
    if valid.dtype != torch.bool:
        raise SignalError(f"valid: expected dtype torch.bool, got {valid.dtype}")
    check_shape("valid", valid, ("B", "H", "W"), dims)
    return depth_t, valid.to(depth_t.device), dims


def _check_grid(name: str, value: object, like: Tensor, dims: dict[str, int]) -> Tensor:
    t = _tensor(name, value, like)
    if t.dim() == 2:
        check_shape(name, t, ("H", "W"), dims)
    else:
        check_shape(name, t, ("B", "H", "W"), dims)
    return t


def _safe_inverse(depth: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """``1/Z`` where usable, else 0, and the usable mask ``valid & finite & Z > 0``."""
    usable = valid & torch.isfinite(depth) & (depth > 0)
    inv = torch.where(usable, 1.0 / torch.where(usable, depth, torch.ones_like(depth)), 0.0)
    return inv, usable


def disparity(
    depth: Tensor, valid: Tensor, focal_length: float, baseline: float = DEFAULT_BASELINE
) -> Tensor:
    """Stereo disparity of two parallel cameras, **eq. 1**: ``d = f b / Z``.

    Args:
        depth: Depth ``Z`` of the reference camera in cm (``0`` or anything where invalid).
        valid: Pixels with a signal.
        focal_length: ``f`` in cm (0.181985 for Table 1).
        baseline: ``b`` in cm (10).

    Returns:
        Disparity in image-plane cm, ``0`` where not valid (or depth not finite positive).

    Shape:
        - depth, valid: ``(B, H, W)``
        - output: ``(B, H, W)``, dtype of ``depth``

    Example:
        >>> f = 0.181985
        >>> d = disparity(torch.tensor([[[10.0, 0.0]]]), torch.tensor([[[True, False]]]), f)
        >>> d.tolist()
        [[[0.181985, 0.0]]]
    """
    depth_t, valid_t, _ = _check_depth(depth, valid)
    f = _positive("focal_length", focal_length)
    b = _positive("baseline", baseline)
    return disparity_kernel(depth_t, valid_t, f * b)


def disparity_kernel(depth: Tensor, valid: Tensor, fb: float) -> Tensor:
    """Eq. 1, :func:`disparity` on trusted inputs (``depth``, ``valid`` ``(B, H, W)``,
    ``fb = f b``): the one statement of eq. 1, which the renderers call."""
    inv, _ = _safe_inverse(depth, valid)
    return fb * inv


def _velocity(name: str, value: object, like: Tensor, dims: dict[str, int]) -> Tensor:
    t = _tensor(name, value, like)
    check_shape(name, t, ("B", 3), dims)
    return t


def optic_flow(
    depth: Tensor,
    valid: Tensor,
    x: Tensor,
    y: Tensor,
    focal_length: float,
    linear_velocity: Tensor,
    angular_velocity: Tensor,
    nodal_offset: Tensor | Sequence[float] | None = None,
) -> Tensor:
    """Instantaneous optic flow of a pinhole camera in a rigid scene, **eq. 2**.

    The camera rotates with ``w = (wx, wy, wz)`` about a rotation centre that moves with
    ``v = (vx, vy, vz)``; ``P0 = (X0, Y0, Z0)`` is the nodal point's position relative to
    the rotation centre (the centre sits at ``-P0`` in camera coordinates), so the nodal
    point moves with ``v - P0 x w``. All vectors are in camera coordinates (``X`` right,
    ``Y`` down, ``Z`` forward)::

        [xdot, ydot] = 1/Z * [[-f, 0, x], [0, -f, y]] @ (v - P0 x w)
                     + 1/f * [[x*y, -(f^2 + x^2), f*y], [f^2 + y^2, -x*y, -f*x]] @ w

    Args:
        depth: Depth ``Z`` in cm.
        valid: Pixels with a signal.
        x: Image-plane x of the pixels in cm (``Camera.grid()[0]``).
        y: Image-plane y of the pixels in cm, growing downward.
        focal_length: ``f`` in cm.
        linear_velocity: ``v`` of the rotation centre in cm/frame.
        angular_velocity: ``w`` in rad/frame (``wy > 0`` turns right).
        nodal_offset: ``P0`` in cm; ``None`` means ``0`` (rotation about the nodal point).

    Returns:
        Flow ``(xdot, ydot)`` in image-plane cm/frame; ``0`` (both components) where not
        valid or where the depth is not finite and positive.

    Shape:
        - depth, valid: ``(B, H, W)``
        - x, y: ``(H, W)`` or ``(B, H, W)``
        - linear_velocity, angular_velocity: ``(B, 3)``
        - nodal_offset: ``(3,)`` or ``(B, 3)``
        - output: ``(B, 2, H, W)``, dtype of ``depth``

    Example:
        A pure right turn moves the image centre left at ``-omega f``:

        >>> z, ok = torch.full((1, 1, 1), 50.0), torch.ones(1, 1, 1, dtype=torch.bool)
        >>> zero = torch.zeros(1, 1)
        >>> w = torch.tensor([[0.0, 0.5, 0.0]])
        >>> optic_flow(z, ok, zero, zero, 0.2, torch.zeros(1, 3), w).flatten().tolist()
        [-0.1, 0.0]
    """
    depth_t, valid_t, dims = _check_depth(depth, valid)
    f = _positive("focal_length", focal_length)
    xt = _check_grid("x", x, depth_t, dims)
    yt = _check_grid("y", y, depth_t, dims)
    v = _velocity("linear_velocity", linear_velocity, depth_t, dims)
    w = _velocity("angular_velocity", angular_velocity, depth_t, dims)
    if nodal_offset is None:
        p0 = torch.zeros_like(v)
    else:
        p0 = _tensor("nodal_offset", nodal_offset, depth_t)
        if p0.dim() == 1:
            check_shape("nodal_offset", p0, (3,))
            p0 = p0.expand_as(v)
        else:
            check_shape("nodal_offset", p0, ("B", 3), dims)
    return optic_flow_kernel(depth_t, valid_t, xt, yt, f, v, w, p0)


def optic_flow_kernel(
    depth: Tensor, valid: Tensor, x: Tensor, y: Tensor, f: float, v: Tensor, w: Tensor,
    p0: Tensor,
) -> Tensor:  # fmt: skip
    """Eq. 2, :func:`optic_flow` on trusted inputs (``v``, ``w``, ``p0``: ``(B, 3)``)."""
    inv, usable = _safe_inverse(depth, valid)
    t = v - torch.linalg.cross(p0, w, dim=-1)  # velocity of the nodal point, [B,3]
    tx, ty, tz = (c[:, None, None] for c in t.unbind(-1))
    wx, wy, wz = (c[:, None, None] for c in w.unbind(-1))
    xdot = inv * (-f * tx + x * tz) + (x * y * wx - (f * f + x * x) * wy + f * y * wz) / f
    ydot = inv * (-f * ty + y * tz) + ((f * f + y * y) * wx - x * y * wy - f * x * wz) / f
    flow = torch.stack([xdot, ydot], dim=1)
    return torch.where(usable[:, None], flow, torch.zeros_like(flow))


def _speeds(
    forward_speed: object, yaw_rate: object, like: Tensor, dims: dict[str, int]
) -> tuple[Tensor, Tensor]:
    vz = _tensor("forward_speed", forward_speed, like)
    check_shape("forward_speed", vz, ("B",), dims)
    om = _tensor("yaw_rate", yaw_rate, like)
    check_shape("yaw_rate", om, ("B",), dims)
    return vz, om


def _check_offset(offset: object) -> float:
    if isinstance(offset, bool) or not isinstance(offset, int | float):
        raise SignalError(f"offset: expected a finite number of cm, got {offset!r}")
    if not math.isfinite(offset):
        raise SignalError(f"offset: expected a finite number of cm, got {offset!r}")
    return float(offset)


def scaled_reciprocal_depth(
    depth: Tensor,
    valid: Tensor,
    forward_speed: Tensor,
    yaw_rate: Tensor,
    offset: float = DEFAULT_OFFSET,
) -> Tensor:
    """The scaled reciprocal depth of **eq. 3**, ``V = (vz - a omega) / Z``.

    Args:
        depth: Depth ``Z`` in cm.
        valid: Pixels with a signal.
        forward_speed: ``vz`` in cm/frame.
        yaw_rate: ``omega`` in rad/frame (positive turns right).
        offset: ``a`` in cm (10): the nodal point sits ``a`` to the right of the rotation
            centre, ``P0 = (a, 0, 0)``.

    Returns:
        ``V`` in 1/frame; ``0`` where not valid or where the depth is not finite positive.

    Shape:
        - depth, valid: ``(B, H, W)``
        - forward_speed, yaw_rate: ``(B,)``
        - output: ``(B, H, W)``
    """
    depth_t, valid_t, dims = _check_depth(depth, valid)
    vz, om = _speeds(forward_speed, yaw_rate, depth_t, dims)
    inv, _ = _safe_inverse(depth_t, valid_t)
    return _scaled_inverse(inv, vz, om, _check_offset(offset))


def _scaled_inverse(inv: Tensor, vz: Tensor, om: Tensor, a: float) -> Tensor:
    """Eq. 3's ``V = (vz - a omega) / Z`` from ``1 / Z`` (``inv``, ``(B, H, W)``)."""
    return (vz - a * om)[:, None, None] * inv


def curvilinear_flow(
    depth: Tensor,
    valid: Tensor,
    x: Tensor,
    y: Tensor,
    focal_length: float,
    forward_speed: Tensor,
    yaw_rate: Tensor,
    offset: float = DEFAULT_OFFSET,
) -> Tensor:
    """Optic flow of curvilinear motion, **eq. 3**.

    With ``V = (vz - a omega) / Z`` (:func:`scaled_reciprocal_depth`)::

        xdot = V * x - omega * (f^2 + x^2) / f
        ydot = V * y - omega * x * y / f

    This is exactly :func:`optic_flow` with ``v = (0, 0, vz)``, ``w = (0, omega, 0)`` and
    ``P0 = (a, 0, 0)``: the rotation centre is ``a`` cm to the camera's left, so the nodal
    point moves forward with ``vz - a omega``. It is also the exact flow of the physically
    mounted camera of :func:`torchnav.kinematics.step_poses` with ``arm = a``.

    Args:
        depth, valid, x, y, focal_length: As :func:`optic_flow`.
        forward_speed: ``vz`` in cm/frame, ``(B,)``.
        yaw_rate: ``omega`` in rad/frame (positive turns right), ``(B,)``.
        offset: ``a`` in cm (Table 1: 10).

    Returns:
        Flow ``(B, 2, H, W)`` ``(xdot, ydot)`` in image-plane cm/frame, ``0`` where not
        valid; the dtype of ``depth``.

    Example:
        Forward motion at 2 cm/frame toward a pixel at ``x = 0.1`` and depth 20 cm:

        >>> z, ok = torch.full((1, 1, 1), 20.0), torch.ones(1, 1, 1, dtype=torch.bool)
        >>> px, py = torch.full((1, 1), 0.1), torch.zeros(1, 1)
        >>> flow = curvilinear_flow(z, ok, px, py, 0.2, torch.tensor([2.0]), torch.zeros(1))
        >>> [round(v, 6) for v in flow.flatten().tolist()]
        [0.01, 0.0]
    """
    depth_t, valid_t, xt, yt, f, vz, om = _flow_args(
        depth, valid, x, y, focal_length, forward_speed, yaw_rate
    )
    return curvilinear_flow_kernel(depth_t, valid_t, xt, yt, f, vz, om, _check_offset(offset))


def _flow_args(
    depth: object, valid: object, x: object, y: object, focal_length: object,
    forward_speed: object, yaw_rate: object,
) -> tuple[Tensor, Tensor, Tensor, Tensor, float, Tensor, Tensor]:  # fmt: skip
    """The checked arguments of a flow function: depth, valid, x, y, f, vz, omega."""
    depth_t, valid_t, dims = _check_depth(depth, valid)
    f = _positive("focal_length", focal_length)
    xt = _check_grid("x", x, depth_t, dims)
    yt = _check_grid("y", y, depth_t, dims)
    vz, om = _speeds(forward_speed, yaw_rate, depth_t, dims)
    return depth_t, valid_t, xt, yt, f, vz, om


def curvilinear_flow_kernel(
    depth: Tensor, valid: Tensor, x: Tensor, y: Tensor, f: float, vz: Tensor, om: Tensor,
    a: float,
) -> Tensor:  # fmt: skip
    """Eq. 3, :func:`curvilinear_flow` on trusted inputs (``vz``, ``om``: ``(B,)`` in the
    depth's dtype; ``x``, ``y`` ``(H, W)`` or ``(B, H, W)``): the one statement of eq. 3's
    flow, which the torch renderers call: ``V (x, y)`` plus the rotational part of the
    template model's own :func:`layers.flow.rotational_flow_kernel`."""
    inv, usable = _safe_inverse(depth, valid)
    big_v = _scaled_inverse(inv, vz, om, a)
    rotation = rotational_flow_kernel(f * f + x * x, x * y, f, om)
    flow = torch.stack([big_v * x, big_v * y], dim=1) + rotation
    return torch.where(usable[:, None], flow, torch.zeros_like(flow))


def pitched_curvilinear_flow(
    depth: Tensor,
    valid: Tensor,
    x: Tensor,
    y: Tensor,
    focal_length: float,
    forward_speed: Tensor,
    yaw_rate: Tensor,
    offset: float = DEFAULT_OFFSET,
    pitch_deg: float = 0.0,
) -> Tensor:
    """Eq. 2's flow of the robot's curvilinear motion seen by a pitched camera.

    The robot moves forward with ``vz`` along the floor and turns with ``omega`` about the
    world vertical, the nodal point ``a`` to the right of the rotation axis (eq. 3's
    motion); the camera's optical axis is tilted ``p = pitch_deg`` below the horizon (up for
    ``p < 0``), its ``X`` axis still horizontal. In the pitched camera frame the forward
    direction is ``(0, -sin p, cos p)`` and the world's downward vertical ``(0, cos p,
    sin p)``, so this is :func:`optic_flow` with::

        v  = vz    (0, -sin p, cos p)
        w  = omega (0,  cos p, sin p)
        P0 = (a, 0, 0)

    At ``p = 0`` it is eq. 3's :func:`curvilinear_flow` (equal to rounding).

    Args, returns and shapes are :func:`curvilinear_flow`'s (``depth`` along the pitched
    optical axis), with ``pitch_deg``: ``p`` in degrees, down ``+``, in ``(-90, 90)``.

    Example:
        A camera pitched 10 deg down turning in place about its nodal point sees the image
        centre move left at ``omega f cos p`` (the part of the yaw about its own ``Y``):

        >>> z, ok = torch.full((1, 1, 1), 50.0), torch.ones(1, 1, 1, dtype=torch.bool)
        >>> zero = torch.zeros(1, 1)
        >>> flow = pitched_curvilinear_flow(z, ok, zero, zero, 0.2, torch.zeros(1),
        ...                                 torch.tensor([0.1]), offset=0.0, pitch_deg=10.0)
        >>> [round(v, 5) for v in flow.flatten().tolist()]
        [-0.0197, 0.0]
    """
    depth_t, valid_t, xt, yt, f, vz, om = _flow_args(
        depth, valid, x, y, focal_length, forward_speed, yaw_rate
    )
    if isinstance(pitch_deg, bool) or not isinstance(pitch_deg, int | float):
        raise SignalError(f"pitch_deg: expected a number of degrees, got {pitch_deg!r}")
    if not (math.isfinite(pitch_deg) and abs(pitch_deg) < 90):
        raise SignalError(f"pitch_deg: expected degrees in (-90, 90), got {pitch_deg!r}")
    a = _check_offset(offset)
    return pitched_flow_kernel(depth_t, valid_t, xt, yt, f, vz, om, a, math.radians(pitch_deg))


def pitched_flow_kernel(
    depth: Tensor, valid: Tensor, x: Tensor, y: Tensor, f: float, vz: Tensor, om: Tensor,
    a: float, pitch: float,
) -> Tensor:  # fmt: skip
    """:func:`pitched_curvilinear_flow` on trusted inputs (``pitch`` in radians): eq. 2's
    :func:`optic_flow_kernel` of the pitched camera's motion."""
    cp, sp = math.cos(pitch), math.sin(pitch)
    zero = torch.zeros_like(vz)
    v = torch.stack([zero, -sp * vz, cp * vz], dim=-1)
    w = torch.stack([zero, cp * om, sp * om], dim=-1)
    p0 = torch.tensor([a, 0.0, 0.0], dtype=depth.dtype, device=depth.device).expand_as(v)
    return optic_flow_kernel(depth, valid, x, y, f, v, w, p0)
