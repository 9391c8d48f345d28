"""Stereo wall distance (eq. 8) and the visual-direction columns it samples.

For each visual direction ``beta_l`` (positive to the camera's right) the image column is
``x = f tan(beta_l)``, generally between two pixel columns: maps are interpolated linearly
between them, and a row counts as a wall sample only where both pixels it interpolates are
wall (with a zero interpolation weight, only the other pixel). Each disparity sample is turned
into the range in the floor plane ``R = f b / (d cos beta_l)`` (the correction of the printed
eq. 8, which tunes the depth ``Z``; see ``docs/model.md``) and tuned against ``d_k``, 99
log-spaced distances in ``[1, 100]`` cm with ``sd = 0.1``:

    curve_l[k] = mean over wall samples of exp(-(log R - log d_k)^2 / (2 sd^2))

Degenerate cases: a direction with no wall sample (or whose samples all lie far outside the
bank) has an all-zero curve; its distance is then reported as "far", the bank's upper end
(100 cm), with confidence 0 — never NaN. Walls beyond 100 cm saturate near 100 cm.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor, nn

from layers.checks import (
    InputError,
    as_scalar,
    check_bool_mask,
    check_floating,
    check_positive,
    check_shape,
)
from layers.params import StereoParams
from layers.tuning import _curve, _readout, _sample_weights

__all__ = [
    "DEFAULT_DIRECTIONS_DEG",
    "Columns",
    "DistanceEstimate",
    "StereoDistance",
    "direction_columns",
    "sample_column_mask",
    "sample_columns",
    "stereo_distance",
]

#: The paper's visual directions ``beta = (+60, 0, -60)`` deg, positive to the camera's right.
DEFAULT_DIRECTIONS_DEG: tuple[float, float, float] = (60.0, 0.0, -60.0)


class Columns(NamedTuple):
    """Where the visual directions fall between pixel columns.

    Attributes:
        column: ``(L,)`` long, the left pixel column ``j0`` of each direction.
        weight: ``(L,)`` float64 interpolation weight ``t`` in ``[0, 1]``: a map reads
            ``(1 - t) M[:, j0] + t M[:, j0 + 1]``.
        x: ``(L,)`` float64 image coordinate ``x = f tan(beta)`` of each direction.
    """

    column: Tensor
    weight: Tensor
    x: Tensor


class DistanceEstimate(NamedTuple):
    """Wall distances along the visual directions (eqs. 8 and 12).

    Attributes:
        distance: ``(B, L)`` range in cm; the bank's upper end ("far") where ``confidence``
            is 0.
        confidence: ``(B, L)`` peak of the averaged tuning curve, in ``[0, 1]``; 0 where the
            direction had no sample.
        curve: ``(B, L, K)`` averaged tuning curves over the distance bank.
    """

    distance: Tensor
    confidence: Tensor
    curve: Tensor


def directions_tensor(directions_deg: Sequence[float] | Tensor) -> Tensor:
    """The directions as a float64 ``(L,)`` tensor on the CPU, checked to lie in (-90, 90).

    Raises:
        InputError: no direction, or one that is not finite or not in ``(-90, 90)`` deg.
    """
    d = torch.as_tensor(
        directions_deg.detach().cpu() if isinstance(directions_deg, Tensor) else directions_deg,
        dtype=torch.float64,
    ).reshape(-1)
    if d.numel() < 1:
        raise InputError("directions_deg: expected at least one direction")
    if not bool(torch.isfinite(d).all()) or not bool((d.abs() < 90).all()):
        raise InputError(
            f"directions_deg: expected finite angles in (-90, 90) deg, got {d.tolist()}"
        )
    return d


def _columns(row: Tensor, f: float, betas_deg: Tensor) -> Columns:
    """:func:`direction_columns` from the grid's ``(W,)`` x row, on its device (no checks)."""
    xb = f * torch.tan(torch.deg2rad(betas_deg.to(row)))
    w = row.shape[0]
    j0 = (torch.searchsorted(row, xb, right=True) - 1).clamp(0, w - 2)
    t = ((xb - row[j0]) / (row[j0 + 1] - row[j0])).clamp(0.0, 1.0)
    return Columns(j0, t, xb)


def direction_columns(
    x: Tensor, f: float, directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG
) -> Columns:
    """Pixel columns and interpolation weights of the visual directions.

    The image column of direction ``beta`` is ``x = f tan(beta)``; between pixel columns it
    is interpolated linearly. Computed on ``x``'s device; the range check reads the grid's
    two outer columns (skipped for a grid on the ``meta`` device).

    Args:
        x: Image x coordinates of the pixel centres (constant down each column, increasing
            along a row).
        f: Focal length in cm.
        directions_deg: Visual directions in degrees, positive to the camera's right.

    Raises:
        InputError: a direction falls outside the image's columns.

    Shape:
        - x: ``(H, W)``
        - Output: :class:`Columns` of ``(L,)`` tensors (float64, long)

    Example:
        >>> import math
        >>> xs = (torch.arange(50.0) + 0.5) / 50 - 0.5
        >>> cols = direction_columns(xs.expand(50, 50), 0.5 / math.tan(math.radians(70)))
        >>> cols.column.tolist(), [round(t, 4) for t in cols.weight.tolist()]
        ([40, 24, 8], [0.2604, 0.5, 0.7396])
    """
    xg = check_shape("x", x, ("H", "W"))
    check_floating("x", xg)
    fv = check_positive("f", f)
    betas = directions_tensor(directions_deg)
    row = xg[0].detach().to(torch.float64)
    if row.numel() < 2:
        raise InputError("x: expected at least 2 image columns")
    cols = _columns(row, fv, betas.to(row.device))
    if not row.is_meta:
        if not bool((row.diff() > 0).all()):
            raise InputError("x: expected image x coordinates strictly increasing along a row")
        lo, hi = float(row[0]), float(row[-1])
        xb = cols.x.cpu()
        outside = (xb < lo) | (xb > hi)
        if bool(outside.any()):
            raise InputError(
                f"directions_deg: directions {betas[outside].tolist()} deg map to "
                f"x = f tan(beta) outside the image columns [{lo:g}, {hi:g}] cm"
            )
    return cols


def sample_columns(map: Tensor, columns: Columns) -> Tensor:
    """Interpolate a map at the direction columns: ``(1 - t) M[..., j0] + t M[..., j0 + 1]``.

    Shape:
        - map: ``(B, H, W)``
        - Output: ``(B, L, H)``

    Example:
        >>> m = torch.arange(4.0).expand(1, 2, 4)
        >>> cols = Columns(torch.tensor([1]), torch.tensor([0.25]), torch.tensor([0.0]))
        >>> sample_columns(m, cols)
        tensor([[[1.2500, 1.2500]]])
    """
    j0 = columns.column.to(map.device)
    t = columns.weight.to(dtype=map.dtype, device=map.device).unsqueeze(-1)
    left = map[..., j0].transpose(-1, -2)
    right = map[..., j0 + 1].transpose(-1, -2)
    return (1 - t) * left + t * right


def sample_column_mask(mask: Tensor, columns: Columns) -> Tensor:
    """A mask at the direction columns: both interpolated pixels set (one, if the other's
    weight is 0).

    Shape:
        - mask: ``(B, H, W)`` bool
        - Output: ``(B, L, H)`` bool

    Example:
        >>> m = torch.tensor([[[True, True, False]]])
        >>> cols = Columns(torch.tensor([0, 1, 1]), torch.tensor([0.5, 0.5, 0.0]),
        ...                torch.zeros(3))
        >>> sample_column_mask(m, cols)[0, :, 0].tolist()
        [True, False, True]
    """
    j0 = columns.column.to(mask.device)
    t = columns.weight.to(mask.device).unsqueeze(-1)
    left = mask[..., j0].transpose(-1, -2)
    right = mask[..., j0 + 1].transpose(-1, -2)
    return (left | (t >= 1)) & (right | (t <= 0))


def stereo_ranges(
    disparity: Tensor, wall: Tensor, columns: Columns, fb: Tensor, cos_b: Tensor
) -> tuple[Tensor, Tensor]:
    """Eq. 8's samples: the ranges ``R = f b / (d cos beta)`` at the direction columns and
    which of them count (wall on both interpolated pixels, finite positive disparity).

    Only the columns ``j0`` and ``j0 + 1`` are read: they are taken first (direction ``l``'s
    pair becomes columns ``2 l`` and ``2 l + 1``), then cleaned, instead of the whole map.

    Shape:
        - disparity: ``(B, H, W)``; wall: ``(B, H, W)`` bool; cos_b: ``(L, 1)``
        - Output: ranges, mask ``(B, L, H)``
    """
    pair = torch.stack([columns.column, columns.column + 1], dim=-1).reshape(-1)
    d_c = disparity.index_select(-1, pair)  # [B,H,2L]
    finite = torch.isfinite(d_c)
    sub = Columns(torch.arange(0, pair.numel(), 2, device=pair.device), columns.weight, columns.x)
    samples = sample_columns(torch.where(finite, d_c, 0.0), sub)
    mask = sample_column_mask(wall.index_select(-1, pair) & finite, sub) & (samples > 0)
    safe = torch.where(mask, samples, 1.0)
    return fb / (safe * cos_b), mask


def _log_distance(ranges: Tensor, mask: Tensor, log_bank: Tensor, scale: Tensor | float) -> Tensor:
    """Eqs. 8 and 12's averaged curves over the log distance bank (trusted inputs)."""
    ok = torch.isfinite(ranges) & (ranges > 0)
    u = torch.log(torch.where(mask & ok, ranges, 1.0))
    return _curve(u, _sample_weights(mask, ok, ranges.dtype), log_bank, scale)


def _stereo_distance(
    disparity: Tensor,
    wall: Tensor,
    columns: Columns,
    fb: Tensor,
    cos_b: Tensor,
    bank: Tensor,
    scale: Tensor | float,
    neighbors: int,
) -> DistanceEstimate:
    """:func:`stereo_distance` on trusted inputs (``bank`` the distances in cm)."""
    ranges, mask = stereo_ranges(disparity, wall, columns, fb, cos_b)
    log_bank = torch.log(bank)
    curve = _log_distance(ranges, mask, log_bank, scale)
    out = _readout(curve, log_bank, neighbors, True, bank[-1])
    return DistanceEstimate(out.value, out.peak, curve)


def _check_disparity(disparity: object, x: object, valid: object, wall: object) -> Tensor:
    dims: dict[str, int] = {}
    d = check_shape("disparity", disparity, ("B", "H", "W"), dims)
    check_floating("disparity", d)
    check_bool_mask("wall", wall, "disparity", d.shape, ("B", "H", "W"))
    check_shape("x", x, ("H", "W"), dims)
    if valid is not None:
        check_bool_mask("valid", valid, "disparity", d.shape, ("B", "H", "W"))
    return d


def stereo_distance(
    disparity: Tensor,
    wall: Tensor,
    x: Tensor,
    f: float,
    params: StereoParams | None = None,
    *,
    directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    valid: Tensor | None = None,
) -> DistanceEstimate:
    """Wall distance along each visual direction from a disparity map (eq. 8).

    Args:
        disparity: Disparity map ``d = f b / Z`` in cm.
        wall: Wall pixels of the disparity segmentation (:func:`layers.segmentation.segment`).
        x: Image x coordinates of the pixel centres.
        f: Focal length in cm.
        params: The baseline, bank, width and read-out (default :class:`StereoParams`).
        directions_deg: Visual directions, deg, positive to the right (``(60, 0, -60)``).
        valid: Pixels with a signal (optional; ``wall`` pixels are valid already). Samples
            with a non-positive or non-finite disparity are dropped either way.

    Returns:
        :class:`DistanceEstimate`; a direction without wall samples reads "far"
        (``bank[-1]``, 100 cm) with confidence 0.

    Raises:
        ShapeError, DTypeError, InputTypeError: a tensor argument is not as documented.
        InputError: ``f`` is not positive, or a direction falls outside the image.

    Shape:
        - disparity: ``(B, H, W)``; wall, valid: ``(B, H, W)`` bool; x: ``(H, W)``
        - Output: distance, confidence ``(B, L)``; curve ``(B, L, K)``

    Example:
        >>> import math
        >>> f = 0.5 / math.tan(math.radians(70))
        >>> xs = (torch.arange(50.0, dtype=torch.float64) + 0.5) / 50 - 0.5
        >>> disp = torch.full((1, 50, 50), f * 10 / 20.0, dtype=torch.float64)  # Z = 20 cm
        >>> wall = torch.ones(1, 50, 50, dtype=torch.bool)
        >>> est = stereo_distance(disp, wall, xs.expand(50, 50), f, directions_deg=(0.0,))
        >>> round(float(est.distance[0, 0]), 1), round(float(est.confidence[0, 0]), 2)
        (20.2, 0.99)
    """
    p = params or StereoParams()
    d = _check_disparity(disparity, x, valid, wall)
    wl = wall if valid is None else wall & valid
    fv = check_positive("f", f)
    cols = direction_columns(x, fv, directions_deg)
    cols = Columns(cols.column.to(d.device), cols.weight.to(d), cols.x.to(d))
    betas = torch.deg2rad(directions_tensor(directions_deg)).to(d)
    fb = fv * as_scalar("baseline", p.baseline, d)
    return _stereo_distance(
        d,
        wl,
        cols,
        fb,
        torch.cos(betas).unsqueeze(-1),
        p.distance_bank.values(d.dtype, d.device),
        1.0 / (2 * as_scalar("sigma_distance", p.sigma_distance, d) ** 2),
        p.neighbors,
    )


class StereoDistance(nn.Module):
    """Module twin of :func:`stereo_distance` (eq. 8); bank, columns and widths are buffers.

    The direction columns are found once, when the module is built, so the forward pass
    reads no value back from the device.

    Args:
        x: Image x coordinates of the pixel centres, ``(H, W)``.
        f: Focal length in cm.
        params: Default :class:`StereoParams`.
        directions_deg: Visual directions, deg, positive to the right (``(60, 0, -60)``).

    Shape:
        - disparity: ``(B, H, W)``; wall, valid: ``(B, H, W)`` bool
        - Output: :class:`DistanceEstimate` with ``(B, L)`` and ``(B, L, K)`` tensors

    Example:
        >>> import math
        >>> xs = (torch.arange(50.0) + 0.5) / 50 - 0.5
        >>> m = StereoDistance(xs.expand(50, 50), 0.5 / math.tan(math.radians(70)))
        >>> m.bank.shape, m.directions_deg.tolist()
        (torch.Size([99]), [60.0, 0.0, -60.0])
    """

    x: Tensor
    bank: Tensor
    directions_deg: Tensor
    column: Tensor
    weight: Tensor
    column_x: Tensor
    cos_b: Tensor
    fb: Tensor
    scale: Tensor

    def __init__(
        self,
        x: Tensor,
        f: float,
        params: StereoParams | None = None,
        *,
        directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    ) -> None:
        super().__init__()
        self.params = p = params or StereoParams()
        xg = check_floating("x", check_shape("x", x, ("H", "W"))).detach().to(torch.float64)
        self.f = check_positive("f", f)
        dirs = directions_tensor(directions_deg)
        cols = direction_columns(xg, self.f, dirs)
        buffers = {
            "x": xg.clone(),
            "directions_deg": dirs.to(xg.device),
            "bank": p.distance_bank.values(device=xg.device),
            "column": cols.column,
            "weight": cols.weight,
            "column_x": cols.x,
            "cos_b": torch.cos(torch.deg2rad(dirs)).unsqueeze(-1).to(xg.device),
            "fb": torch.tensor(self.f * p.baseline, dtype=torch.float64, device=xg.device),
            "scale": torch.tensor(
                1.0 / (2 * p.sigma_distance**2), dtype=torch.float64, device=xg.device
            ),
        }
        for name, value in buffers.items():
            self.register_buffer(name, value, persistent=False)

    @property
    def columns(self) -> Columns:
        """The direction columns (on the module's device)."""
        return Columns(self.column, self.weight, self.column_x)

    def forward(
        self, disparity: Tensor, wall: Tensor, valid: Tensor | None = None
    ) -> DistanceEstimate:
        d = _check_disparity(disparity, self.x, valid, wall)
        wl = wall if valid is None else wall & valid
        cols = Columns(self.column, self.weight.to(d), self.column_x.to(d))
        return _stereo_distance(
            d,
            wl,
            cols,
            self.fb.to(d),
            self.cos_b.to(d),
            self.bank.to(d),
            self.scale.to(d),
            self.params.neighbors,
        )
