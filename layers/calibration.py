"""The camera's pitch from the ground plane's disparity, and the disparity a level camera
would see (``docs/model.md`` §3.11; :attr:`layers.StereoParams.calibration`).

A camera at height ``h`` pitched down by ``p`` sees the floor at the disparity

    d_ground(y) = (b / h) (y cos p + f sin p)                                   (G1)

linear in the image row ``y`` (``y`` down), whatever the column, and a wall at horizontal
distance ``D`` straight ahead at ``d_wall(y) = b (f cos p - y sin p) / D``: at a pitch the
wall's disparity changes down its column, which eqs. 4–7 read as ground. The ground line's
slope ``s = b cos p / h`` and intercept ``c = b f sin p / h`` give the pitch without ``b`` or
``h``:

    p = atan2(c, f s)                                                          (G2)

fitted by least squares over the pixels that look like level ground: both one-sided vertical
differences of the disparity within ``calibration_band`` of ``b / hcam``, and the disparity
within the ground line of a pitch of at most ``calibration_max_pitch_deg`` (walls near the
camera have large disparities); a second fit keeps the pixels within 0.02 ``b f / hcam``
(about 1°) of the first line.

The pitched camera is the level one rotated about its ``x`` axis, so the level camera's map
follows from the pitched one: the level pixel ``(x, y)`` sees what the pitched camera sees at
``x_p = f x / (f cos p + y sin p)``, ``y_p = f (y cos p - f sin p) / (f cos p + y sin p)``, at
the level disparity

    d_level = d(x_p, y_p) / (cos p - (y_p / f) sin p)                          (G3)

(the level camera's depth is the ray's forward part), interpolated bilinearly between the
pitched pixels: a wall's level disparity is constant down its column again, and eqs. 4–8 run
on the levelled map unchanged. A frame with fewer than
``calibration_min_pixels`` ground pixels gets no estimate; the caller's previous one (a
robot's running estimate) or a level camera holds.

Example:
    >>> import torch
    >>> from layers import StereoParams
    >>> ys = torch.linspace(-0.09, 0.09, 50, dtype=torch.float64)
    >>> y, x = torch.meshgrid(ys, ys, indexing="ij")
    >>> f, b, h, p = 0.18, 10.0, 10.0, torch.tensor(0.1, dtype=torch.float64)
    >>> ground = (b / h) * (y * torch.cos(p) + f * torch.sin(p))  # eq. G1
    >>> cal = GroundPlaneCalibration(x, y, f, StereoParams(calibration="ground-plane"), hcam=h)
    >>> level, ok, pitch, seen = cal(ground[None], ground[None] > 0)
    >>> round(float(pitch[0]), 6), bool(seen[0])
    (0.1, True)
    >>> float((level - (b / h) * y)[ok].abs().max()) < 1e-3  # a level camera's ground: b y / h
    True
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor, nn

from layers import checks
from layers.params import DEFAULT_MOUNT_HEIGHT, StereoParams

__all__ = ["GroundPlaneCalibration", "PitchEstimate", "ground_plane_pitch", "level_disparity"]

#: A second fit keeps the pixels within this share of ``b f / hcam`` of the first line.
_TRIM = 0.02


class PitchEstimate(NamedTuple):
    """Eq. G2: the ``pitch`` ``(B,)`` in rad (``> 0``: down; the fallback where not seen) and
    whether each frame had enough ground pixels for its own estimate, ``seen`` ``(B,)``."""

    pitch: Tensor
    seen: Tensor


def _line(w: Tensor, y: Tensor, d: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Weighted least squares ``d = s y + c`` per frame: ``s, c``, the weight and ``y``'s
    spread."""
    n = w.sum((-2, -1))
    m = n.clamp(min=1).view(-1, 1, 1)
    my = (w * y).sum((-2, -1), keepdim=True) / m
    md = (w * d).sum((-2, -1), keepdim=True) / m
    syy = (w * (y - my) ** 2).sum((-2, -1))
    s = (w * (y - my) * (d - md)).sum((-2, -1)) / syy.clamp(min=torch.finfo(d.dtype).tiny)
    return s, md.flatten() - s * my.flatten(), n, syy


def ground_plane_pitch(
    disparity: Tensor, valid: Tensor, y: Tensor, f: float, slope: float,
    params: StereoParams | None = None, previous: Tensor | None = None,
) -> PitchEstimate:  # fmt: skip
    """The camera's pitch from the ground pixels of a disparity map (eqs. G1, G2; module
    docstring).

    Args:
        disparity: ``d = f b / Z`` in cm, any columns of the image (a crop too).
        valid: Pixels with a disparity.
        y: The image rows' ``y`` in cm (``y`` down), broadcastable to ``(H, C)``.
        f: The focal length in cm.
        slope: ``b / hcam``, the level ground's disparity per cm of ``y``.
        params: The thresholds (``calibration_*``; default :class:`StereoParams`').
        previous: ``(B,)`` pitches (rad) that hold where a frame has too few ground pixels
            (default 0, a level camera); NaN entries count as 0.

    Returns:
        A :class:`PitchEstimate`.

    Shape:
        - disparity, valid: ``(B, H, C)``, ``H >= 3``
        - pitch, seen: ``(B,)``
    """
    p = params or StereoParams()
    d = checks.check_floating("disparity", checks.check_shape("disparity", disparity,
                                                             ("B", "H", "C")))  # fmt: skip
    ok = checks.check_shape("valid", valid, ("B", "H", "C"), {"B": d.shape[0]}).bool()
    yy = torch.as_tensor(y, dtype=d.dtype, device=d.device).expand(d.shape[1:])
    fv, s0 = checks.check_positive("f", f), checks.check_positive("slope", slope)
    up, mid, down = d[:, :-2], d[:, 1:-1], d[:, 2:]
    yc = yy[1:-1].expand_as(mid)
    g_up = (mid - up) / (yy[1:-1] - yy[:-2])
    g_down = (down - mid) / (yy[2:] - yy[1:-1])
    lo, hi = (1 - p.calibration_band) * s0, (1 + p.calibration_band) * s0
    ground = ok[:, :-2] & ok[:, 1:-1] & ok[:, 2:]
    ground &= (g_up >= lo) & (g_up <= hi) & (g_down >= lo) & (g_down <= hi)
    reach = s0 * fv * math.tan(math.radians(p.calibration_max_pitch_deg))
    ground &= (mid - s0 * yc).abs() <= reach
    w = ground.to(d.dtype)
    s, c, _, _ = _line(w, yc, mid)
    off = (mid - s.view(-1, 1, 1) * yc - c.view(-1, 1, 1)).abs()
    w = w * (off <= _TRIM * s0 * fv)
    s, c, n, spread = _line(w, yc, mid)
    seen = (n >= p.calibration_min_pixels) & (spread > 0) & (s > 0)
    fallback = d.new_zeros(d.shape[0]) if previous is None else previous.to(d).nan_to_num(0.0)
    return PitchEstimate(torch.where(seen, torch.atan2(c, fv * s), fallback), seen)


def level_disparity(
    disparity: Tensor, valid: Tensor, x: Tensor, y: Tensor, f: float, pitch: Tensor,
    columns: Tensor | None = None,
) -> tuple[Tensor, Tensor]:  # fmt: skip
    """Eq. G3: the disparity map a level camera at the same place would see, on the same
    pixel grid, and its validity.

    A level pixel ``(x, y)`` looks along the ray that the pitched camera sees at
    ``x_p = f x / (f cos p + y sin p)``, ``y_p = f (y cos p - f sin p) / (f cos p + y sin p)``;
    there the level disparity of the world point is ``d / (cos p - (y_p / f) sin p)`` (the
    level camera's depth is the forward part of the ray). The map is interpolated bilinearly
    at ``(x_p, y_p)`` from the given columns; a level pixel is valid where its four pitched
    neighbours are (and present among ``columns``).

    Args:
        disparity, valid: The pitched camera's map of the image columns ``columns``.
        x: ``(W,)`` every image column's ``x`` in cm (uniform).
        y: ``(H,)`` the rows' ``y`` in cm (uniform, ``y`` down).
        f: The focal length in cm.
        pitch: ``(B,)`` rad, ``> 0`` down.
        columns: ``(C,)`` the columns' indices among the ``W`` (default all).

    Shape:
        - disparity, valid: ``(B, H, C)``; output: ``(B, H, C)`` each
    """
    d, ok = disparity, valid.bool()
    b, h, c = d.shape
    xs = torch.as_tensor(x, dtype=d.dtype, device=d.device)
    ys = torch.as_tensor(y, dtype=d.dtype, device=d.device)
    cols = torch.arange(c, device=d.device) if columns is None else columns.to(d.device).long()
    pv = pitch.to(d).view(-1, 1, 1)
    cp, sp = torch.cos(pv), torch.sin(pv)
    yl, xl = ys.view(1, -1, 1), xs[cols].view(1, 1, -1)
    fwd = f * cp + yl * sp
    xp, yp = f * xl / fwd, f * (yl * cp - f * sp) / fwd  # (B, H, C), (B, H, 1)
    m = torch.where(ok, d / (cp - (ys.view(1, -1, 1) / f) * sp), 0.0)
    # fractional row and (whole-image) column of each level pixel in the pitched image
    rf = (yp - ys[0]) / (ys[1] - ys[0])
    cf = (xp - xs[0]) / (xs[1] - xs[0])
    r0, c0 = torch.floor(rf), torch.floor(cf)
    wr, wc = (rf - r0).expand(b, h, c), cf - c0
    where = torch.full((xs.numel() + 2,), -1, dtype=torch.long, device=d.device)
    where[cols + 1] = torch.arange(c, device=d.device)  # whole-image column -> its position
    rows = [(r0 + k).long().expand(b, h, c) for k in (0, 1)]
    pos = [where[(c0 + k).long().clamp(-1, xs.numel()) + 1] for k in (0, 1)]
    value = torch.zeros_like(d)
    good = torch.ones_like(ok)
    flat_m, flat_ok = m.reshape(b, -1), ok.reshape(b, -1)
    for i, row in enumerate(rows):
        for j, col in enumerate(pos):
            inside = (row >= 0) & (row < h) & (col >= 0)
            index = (row.clamp(0, h - 1) * c + col.clamp(min=0)).reshape(b, -1)
            sample = torch.gather(flat_m, 1, index).view(b, h, c)
            good &= inside & torch.gather(flat_ok, 1, index).view(b, h, c)
            weight = (wr if i else 1 - wr) * (wc if j else 1 - wc)
            value = value + weight * sample
    return torch.where(good, value, 0.0), good


class GroundPlaneCalibration(nn.Module):
    """:func:`ground_plane_pitch` then :func:`level_disparity` on the image grid ``x, y``
    ``(H, W)``, for a rig of focal length ``f``, baseline ``params.baseline`` and mount
    height ``hcam``.
    """

    x: Tensor
    y: Tensor

    def __init__(
        self, x: Tensor, y: Tensor, f: float, params: StereoParams | None = None, *,
        hcam: float = DEFAULT_MOUNT_HEIGHT,
    ) -> None:  # fmt: skip
        super().__init__()
        xg, yg = checks.check_grid(x, y)
        self.params = params or StereoParams()
        self.f = checks.check_positive("f", f)
        self.slope = self.params.baseline / checks.check_positive("hcam", hcam)
        self.register_buffer("x", xg[0].clone(), persistent=False)
        self.register_buffer("y", yg[:, 0].clone(), persistent=False)

    def forward(
        self, disparity: Tensor, valid: Tensor, previous: Tensor | None = None,
        columns: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:  # fmt: skip
        """``(levelled, levelled_valid, pitch, seen)`` of the map of ``columns`` (default
        all): :func:`ground_plane_pitch`, then :func:`level_disparity`."""
        x, y = self.x.to(disparity), self.y.to(disparity)
        est = ground_plane_pitch(disparity, valid, y.view(-1, 1), self.f, self.slope,
                                 self.params, previous)  # fmt: skip
        level, ok = level_disparity(disparity, valid, x, y, self.f, est.pitch, columns)
        return level, ok, est.pitch, est.seen
