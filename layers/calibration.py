"""The camera's pitch from the ground plane's disparity, the disparity a level camera would
see, and the mount height from the ground's flow of a known motion (``docs/model.md`` §3.11;
:attr:`layers.StereoParams.calibration`, :attr:`layers.FlowParams.calibration`).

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

Flow: eq. 11's templates ``vt_k / (hcam f) (x y, y^2)`` depend on ``vt / hcam`` alone, so the
ground of a camera at the true height ``h`` reads ``vt_hat = vt hcam / h``. A robot knows the
motion it just made (``vt = v - a omega``, :attr:`layers.FlowParams.offset`), and each frame
with a speed estimate of the known sign gives the ratio

    q = |vt| / |vt_hat| = h / hcam                                             (G4)

kept as a running estimate ``log r_t = log r_(t-1) + rate (log q_t - log r_(t-1))`` (the first
``r = q``; ``rate = 1``: each frame alone). Eqs. 11 and 12 at height ``r hcam`` give the speed
``r vt_hat`` and scale every range and visibility limit by ``r`` (G5), on the same banks.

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

__all__ = [
    "GroundPlaneCalibration", "PitchEstimate", "ground_plane_pitch", "height_ratio",
    "level_disparity",
]  # fmt: skip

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
        disparity: ``d = f b / Z`` in cm (any columns of the image: a crop too).
        valid: Pixels with a disparity (the others are not read).
        y: ``(H,)`` the rows' ``y`` in cm (``y`` down).
        f: The focal length in cm.
        slope: ``b / hcam``, the level ground's disparity per cm of ``y``.
        params: The thresholds (``calibration_*``; default :class:`StereoParams`').
        previous: ``(B,)`` pitches (rad) that hold where a frame has no estimate of its own
            (default 0, a level camera); NaN entries count as 0.

    Returns:
        A :class:`PitchEstimate`; a frame is ``seen`` with at least ``calibration_min_pixels``
        ground pixels, a rising floor line, and a pitch within ``calibration_max_pitch_deg``.

    Shape:
        - disparity, valid: ``(B, H, C)``, ``H >= 3``
        - pitch, seen: ``(B,)``

    Raises:
        InputError: a bad shape, dtype, ``f`` or ``slope``.
    """
    p = params or StereoParams()
    d = checks.check_floating("disparity", checks.check_shape("disparity", disparity,
                                                             ("B", "H", "C")))  # fmt: skip
    dims = {"B": d.shape[0], "H": d.shape[1], "C": d.shape[2]}
    ok = checks.check_shape("valid", valid, ("B", "H", "C"), dims).bool()
    if d.shape[1] < 3:
        raise checks.ShapeError(f"disparity: expected at least 3 rows, got {d.shape[1]}")
    ys = checks.check_shape("y", torch.as_tensor(y), ("H",), dims).to(d).view(-1, 1)
    if previous is not None:
        previous = checks.check_shape("previous", previous, ("B",), dims).to(d)
    fv, s0 = checks.check_positive("f", f), checks.check_positive("slope", slope)
    d = torch.where(ok, d, 0.0)  # invalid pixels are never read, whatever they hold
    up, mid, down = d[:, :-2], d[:, 1:-1], d[:, 2:]
    yc = ys[1:-1].expand(mid.shape[1:])
    g_up = (mid - up) / (ys[1:-1] - ys[:-2])
    g_down = (down - mid) / (ys[2:] - ys[1:-1])
    lo, hi = (1 - p.calibration_band) * s0, (1 + p.calibration_band) * s0
    ground = ok[:, :-2] & ok[:, 1:-1] & ok[:, 2:]
    ground &= (g_up >= lo) & (g_up <= hi) & (g_down >= lo) & (g_down <= hi)
    max_pitch = math.radians(p.calibration_max_pitch_deg)
    ground &= (mid - s0 * yc).abs() <= s0 * fv * math.tan(max_pitch)
    w = ground.to(d.dtype)
    s, c, _, _ = _line(w, yc, mid)
    off = (mid - s.view(-1, 1, 1) * yc - c.view(-1, 1, 1)).abs()
    w = w * (off <= _TRIM * s0 * fv)
    s, c, n, spread = _line(w, yc, mid)
    pitch = torch.atan2(c, fv * s)
    seen = (n >= p.calibration_min_pixels) & (spread > 0) & (s > 0) & (pitch.abs() <= max_pitch)
    fallback = d.new_zeros(d.shape[0]) if previous is None else previous.nan_to_num(0.0)
    return PitchEstimate(torch.where(seen, pitch, fallback), seen)


def _snap(v: Tensor) -> Tensor:
    """``v`` with values within 1e-9 of an integer on it (a level camera's pixels map onto
    pixels, not a rounding error beside them)."""
    r = torch.round(v)
    return torch.where((v - r).abs() < 1e-9, r, v)


def level_disparity(
    disparity: Tensor, valid: Tensor, x: Tensor, y: Tensor, f: float, pitch: Tensor
) -> tuple[Tensor, Tensor]:
    """Eq. G3: the disparity map a level camera at the same place would see, on the same
    pixel grid, and its validity.

    A level pixel ``(x, y)`` looks along the ray that the pitched camera sees at
    ``x_p = f x / (f cos p + y sin p)``, ``y_p = f (y cos p - f sin p) / (f cos p + y sin p)``;
    there the level disparity of the world point is ``d / (cos p - (y_p / f) sin p)`` (the
    level camera's depth is the forward part of the ray). The map is interpolated bilinearly
    at ``(x_p, y_p)``; a level pixel is valid where the pitched pixels it weighs are (inside
    the image, valid, and the rays pointing forward).

    Args:
        disparity, valid: The pitched camera's whole map.
        x: ``(W,)`` the columns' ``x`` in cm (uniform).
        y: ``(H,)`` the rows' ``y`` in cm (uniform, ``y`` down).
        f: The focal length in cm.
        pitch: ``(B,)`` rad, ``> 0`` down.

    Shape:
        - disparity, valid: ``(B, H, W)``; output: ``(B, H, W)`` each

    Raises:
        InputError: a bad shape, dtype or ``f``.
    """
    d = checks.check_floating("disparity", checks.check_shape("disparity", disparity,
                                                             ("B", "H", "W")))  # fmt: skip
    b, h, w = d.shape
    dims = {"B": b, "H": h, "W": w}
    ok = checks.check_shape("valid", valid, ("B", "H", "W"), dims).bool()
    xs = checks.check_shape("x", torch.as_tensor(x), ("W",), dims).to(d)
    ys = checks.check_shape("y", torch.as_tensor(y), ("H",), dims).to(d)
    pv = checks.check_shape("pitch", pitch, ("B",), dims).to(d).view(-1, 1, 1)
    fv = checks.check_positive("f", f)
    cp, sp = torch.cos(pv), torch.sin(pv)
    yl, xl = ys.view(1, -1, 1), xs.view(1, 1, -1)
    fwd = fv * cp + yl * sp  # (B, H, 1): the level ray's forward part in the pitched frame
    den = cp - (yl / fv) * sp  # the pitched ray's forward part over f
    usable = ok & (den > 0)
    m = torch.where(usable, d / den.clamp(min=1e-300), 0.0)
    safe = fwd.clamp(min=1e-300)
    rf = _snap(((fv * (yl * cp - fv * sp) / safe) - ys[0]) / (ys[1] - ys[0])).expand(b, h, w)
    cf = _snap((fv * xl / safe - xs[0]) / (xs[1] - xs[0]))
    r0, c0 = torch.floor(rf), torch.floor(cf)
    wr, wc = rf - r0, cf - c0
    flat_m, flat_ok = m.reshape(b, h * w), usable.reshape(b, h * w)
    value, good = torch.zeros_like(d), (fwd > 0).expand(b, h, w).clone()
    for dr in (0, 1):
        for dc in (0, 1):
            weight = (wr if dr else 1 - wr) * (wc if dc else 1 - wc)
            r, c = (r0 + dr).long(), (c0 + dc).long()
            inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            index = (r.clamp(0, h - 1) * w + c.clamp(0, w - 1)).reshape(b, h * w)
            sample = torch.gather(flat_m, 1, index).view(b, h, w)
            sample_ok = torch.gather(flat_ok, 1, index).view(b, h, w)
            needed = weight > 0
            good &= ~needed | (inside & sample_ok)
            value = value + torch.where(needed, weight * sample, 0.0)
    return torch.where(good, value, 0.0), good


class GroundPlaneCalibration(nn.Module):
    """:func:`ground_plane_pitch` then :func:`level_disparity`: a pitched camera's disparity
    map as a level camera's, for the templates of :class:`layers.StereoPerception` (which
    assume a level camera and do not level by themselves).

    Args:
        x, y: The image grid ``(H, W)`` in cm.
        f: The focal length in cm.
        params: The stereo parameters (``baseline`` and the ``calibration_*`` thresholds).
        hcam: The mount height in cm the templates assume.

    ``forward(disparity, valid, previous=None)`` returns ``(levelled, levelled_valid, pitch,
    seen)``: ``previous`` ``(B,)`` rad holds where a frame has no estimate (NaN or ``None``:
    a level camera).

    Shape:
        - disparity, valid, levelled, levelled_valid: ``(B, H, W)``; pitch, seen: ``(B,)``

    Raises:
        InputError: a bad grid, ``f`` or ``hcam`` (here), or bad inputs (``forward``).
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
        self, disparity: Tensor, valid: Tensor, previous: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        x, y = self.x.to(disparity), self.y.to(disparity)
        est = ground_plane_pitch(disparity, valid, y, self.f, self.slope, self.params, previous)
        level, ok = level_disparity(disparity, valid, x, y, self.f, est.pitch)
        return level, ok, est.pitch, est.seen


def height_ratio(
    v_trans: Tensor, defined: Tensor, known: Tensor | None, previous: Tensor | None,
    rate: float,
) -> Tensor:  # fmt: skip
    """The running estimate of ``h / hcam`` after a frame (eqs. G4, G5; module docstring).

    Args:
        v_trans: Eq. 11's ``vt_hat`` in cm/frame, read at the assumed ``hcam``.
        defined: The frames whose ``vt_hat`` is defined (ground pixels seen).
        known: The motion's ``vt = v - a omega`` in cm/frame (``None`` or NaN: unknown).
        previous: The estimates before the frame (``None`` or NaN: none yet; else positive
            and finite).
        rate: The share of the new frame, in ``(0, 1]``
            (:attr:`layers.FlowParams.calibration_rate`).

    Returns:
        ``(B,)`` the estimate after the frame; ``previous`` where the frame gives none
        (``vt_hat`` undefined or 0, the motion unknown, 0 or of the other sign); NaN where
        there is none yet. A frame's ratio is not bounded: near a wall eq. 11 can be far off,
        and the known speed then mends it (``docs/model.md`` §3.11).

    Raises:
        InputError: ``rate`` out of range, a ``previous`` neither NaN nor positive and
            finite.

    Shape:
        - all: ``(B,)``

    Example:
        >>> vt_hat = torch.tensor([2.0 * 10 / 11, 0.0], dtype=torch.float64)  # h = 11
        >>> r = height_ratio(vt_hat, vt_hat != 0, torch.tensor([2.0, 2.0]), None, 1.0)
        >>> round(float(r[0]), 6), bool(r[1].isnan())
        (1.1, True)
    """
    if not 0 < rate <= 1:
        raise checks.InputError(f"rate: expected a share in (0, 1], got {rate!r}")
    prev = torch.full_like(v_trans, math.nan) if previous is None else previous.to(v_trans)
    checks.check_positive_or_nan("previous", prev)
    if known is None:
        return prev
    kn = known.to(v_trans)
    seen = defined & torch.isfinite(kn) & (kn != 0) & (v_trans != 0)
    seen &= (kn > 0) == (v_trans > 0)
    q = torch.log(torch.where(seen, kn.abs() / torch.where(seen, v_trans.abs(), 1.0), 1.0))
    lp = torch.log(prev)
    new = torch.where(torch.isnan(prev), torch.exp(q), torch.exp(lp + rate * (q - lp)))
    return torch.where(seen, new, prev)
