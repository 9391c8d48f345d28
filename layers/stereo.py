"""Stereo wall distance (eq. 8) and the visual-direction columns it samples.

Direction ``beta_l`` (positive to the right) falls at the image column ``x = f tan(beta_l)``,
between two pixel columns: maps are interpolated linearly, and a row is a wall sample where
both pixels are wall. Each disparity sample gives the floor-plane range
``R = f b / (d cos beta_l)`` (``docs/model.md`` corrects the printed eq. 8), tuned in log space
against the distance bank; a direction without samples reads "far" (the bank's upper end)
with confidence 0, never NaN. Arguments: ``disparity`` ``(B, H, W)`` in cm; ``x`` the image
x coordinates ``(H, W)`` of the pixel centres; ``f`` the focal length in cm; ``params`` a
:class:`StereoParams` (default Table 1's); ``directions_deg`` in deg, positive to the right;
``valid`` ``(B, H, W)`` bool, the pixels with a signal. Bad tensors raise ``ShapeError``,
``DTypeError`` or ``InputTypeError``, bad numbers ``InputError`` (:mod:`layers.checks`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import torch
from torch import Tensor

from layers import checks, reliability, tuning
from layers.params import DEFAULT_DIRECTIONS_DEG, StereoParams
from layers.segmentation import SegmentationPlan, segmentation_plan
from layers.tuning import BankPlan, PlanModule

__all__ = [
    "DEFAULT_DIRECTIONS_DEG", "Columns", "DistanceEstimate", "StereoDistance", "StereoPlan",
    "crop_columns", "direction_columns", "directions_tensor", "distance_bank_plan",
    "log_distance_curve", "sample_column_mask", "sample_columns", "stereo_distance",
    "stereo_distance_kernel", "stereo_plan", "stereo_ranges",
]  # fmt: skip


class Columns(NamedTuple):
    """Where the visual directions fall between pixel columns: the left ``column`` ``j0``
    ``(L,)`` long, the interpolation ``weight`` ``t`` ``(L,)`` in ``[0, 1]`` (a map reads
    ``(1 - t) M[:, j0] + t M[:, j0 + 1]``) and ``x = f tan(beta)`` ``(L,)``."""

    column: Tensor
    weight: Tensor
    x: Tensor


class DistanceEstimate(NamedTuple):
    """Wall distances along the visual directions (eq. 8): the range ``distance`` ``(B, L)``
    in cm ("far", the bank's upper end, where ``confidence`` is 0), the ``confidence``
    ``(B, L)`` in ``[0, 1]`` (the curve's peak; 0 without samples) and the averaged ``curve``
    ``(B, L, K)`` over the distance bank; the reading's measured ``variance`` ``(B, L)`` in
    log range (eqs. R1–R3, :mod:`layers.reliability`), where it was asked for (else
    ``None``)."""

    distance: Tensor
    confidence: Tensor
    curve: Tensor
    variance: Tensor | None = None


def directions_tensor(directions_deg: Sequence[float] | Tensor) -> Tensor:
    """The directions as a float64 CPU ``(L,)`` tensor; :class:`InputError` for none, or one
    that is not finite in ``(-90, 90)`` deg."""
    d = torch.as_tensor(
        directions_deg.detach().cpu() if isinstance(directions_deg, Tensor) else directions_deg,
        dtype=torch.float64,
    ).reshape(-1)
    if d.numel() < 1:
        raise checks.InputError("directions_deg: expected at least one direction")
    if not bool(torch.isfinite(d).all()) or not bool((d.abs() < 90).all()):
        raise checks.InputError(
            f"directions_deg: expected finite angles in (-90, 90) deg, got {d.tolist()}"
        )
    return d


def direction_columns(
    x: Tensor, f: float, directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG
) -> Columns:
    """Pixel columns and interpolation weights of the visual directions ``x = f tan(beta)``
    on the image x coordinates ``x`` (``f`` in cm, directions in deg, positive to the right),
    computed on ``x``'s device (not range-checked on ``meta``).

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
    xg = checks.check_shape("x", x, ("H", "W"))
    checks.check_floating("x", xg)
    fv = checks.check_positive("f", f)
    betas = directions_tensor(directions_deg)
    row = xg[0].detach().to(torch.float64)
    if row.numel() < 2:
        raise checks.InputError("x: expected at least 2 image columns")
    xb = fv * torch.tan(torch.deg2rad(betas.to(row)))
    j0 = (torch.searchsorted(row, xb, right=True) - 1).clamp(0, row.shape[0] - 2)
    t = ((xb - row[j0]) / (row[j0 + 1] - row[j0])).clamp(0.0, 1.0)
    if row.is_meta:
        return Columns(j0, t, xb)
    if not bool((row.diff() > 0).all()):
        raise checks.InputError("x: expected image x coordinates strictly increasing along a row")
    lo, hi = float(row[0]), float(row[-1])
    outside = [b for b, v in zip(betas.tolist(), xb.tolist(), strict=True) if not lo <= v <= hi]
    if outside:
        raise checks.InputError(f"directions_deg: directions {outside} deg map to x = f tan(beta) "
                         f"outside the image columns [{lo:g}, {hi:g}] cm")  # fmt: skip
    return Columns(j0, t, xb)


def sample_columns(map: Tensor, columns: Columns) -> Tensor:
    """Interpolate a map at the direction columns: ``(1 - t) M[..., j0] + t M[..., j0 + 1]``.

    Shape:
        - map: ``(B, H, W)``
        - Output: ``(B, L, H)``"""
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
        - Output: ``(B, L, H)`` bool"""
    j0 = columns.column.to(mask.device)
    t = columns.weight.to(mask.device).unsqueeze(-1)
    left = mask[..., j0].transpose(-1, -2)
    right = mask[..., j0 + 1].transpose(-1, -2)
    return (left | (t >= 1)) & (right | (t <= 0))


def stereo_ranges(
    disparity: Tensor, wall: Tensor, columns: Columns, fb: Tensor, cos_b: Tensor
) -> tuple[Tensor, Tensor]:
    """Eq. 8's samples: the ranges ``R = f b / (d cos beta)`` at the direction columns and
    which count (wall on both interpolated pixels, finite positive disparity). Only the
    columns ``j0``, ``j0 + 1`` are read (direction ``l``'s become ``2 l``, ``2 l + 1``).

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


def log_distance_curve(ranges: Tensor, mask: Tensor, plan: BankPlan, windowed: bool) -> Tensor:
    """Eqs. 8 and 12's averaged curves over the log distance bank (trusted inputs): every
    entry (:func:`layers.tuning.averaged_curve`), or ``windowed`` only the window the
    read-out needs (:func:`layers.tuning.window_curve`; the same to rounding).

    Shape:
        - ranges, mask: ``(B, L, N)``; output: ``(B, L, K)``
    """
    ok = torch.isfinite(ranges) & (ranges > 0)
    if not windowed:
        u = torch.log(torch.where(mask & ok, ranges, 1.0))
        w = tuning.sample_weights(mask, ok, ranges.dtype)
        return tuning.averaged_curve(u, w, plan.coords, plan.scale)
    b, ll, n = ranges.shape
    count = mask.sum(-1).clamp_(min=1).to(ranges.dtype)  # a sample that cannot respond counts
    flat = (mask & ok).reshape(-1).nonzero().squeeze(1)
    rows = flat // n
    u = torch.log(ranges.reshape(-1).index_select(0, flat))
    w = (1.0 / count).reshape(-1).index_select(0, rows)
    margin = plan.neighbors + 2
    acc = tuning.window_curve(u, w, rows, b * ll, plan.coords, plan.step, plan.scale, margin)
    return tuning.drop_floor(acc).view(b, ll, plan.coords.shape[0])


def stereo_distance_kernel(
    disparity: Tensor, wall: Tensor, columns: Columns, plan: StereoPlan, windowed: bool = False,
    variance: bool = False,
) -> DistanceEstimate:  # fmt: skip
    """:func:`stereo_distance` on trusted inputs: ``plan`` in the disparity's dtype and device
    (:func:`layers.tuning.cast`), ``columns`` ``plan.columns`` (or ``plan.crop_columns`` for
    an image of the ``plan.crop`` columns); ``windowed`` as :func:`log_distance_curve`;
    ``variance``: also the readings' (eqs. R1–R3; ``disparity`` 0 where it is invalid)."""
    ranges, mask = stereo_ranges(disparity, wall, columns, plan.fb, plan.cos_b)
    curve = log_distance_curve(ranges, mask, plan.distance, windowed)
    d = plan.distance
    out = tuning.readout(curve, d.coords, d.neighbors, True, d.bank[-1])
    if not variance:
        return DistanceEstimate(out.value, out.peak, curve)
    pair = torch.stack([columns.column, columns.column + 1], dim=-1).reshape(-1)
    values = disparity.index_select(-1, pair).flatten(1)
    delta = reliability.resolution(values, values > 0)
    v = reliability.reading_variance(ranges, mask, reliability.bank_resolution(d))
    v = v + reliability.resolution_variance(delta, out.value, plan.fb, plan.cos_b.reshape(-1),
                                            columns.weight)  # fmt: skip
    return DistanceEstimate(out.value, out.peak, curve, v)


def crop_columns(column: Tensor, width: int) -> list[int]:
    """The pixel columns the stereo distances depend on, sorted: ``j0 - 1 .. j0 + 2`` of each
    direction (its pair and their 3x3 windows) inside the image. Segmented on their own they
    give the needed pixels the labels they have in the whole image."""
    near = {int(c) + d for c in column.tolist() for d in (-1, 0, 1, 2)}
    return sorted(j for j in near if 0 <= j < width)


class StereoPlan(NamedTuple):
    """Everything the stereo models read, built once from a :class:`StereoParams` and the
    camera (:func:`stereo_plan`), float64 on the grid's device: ``x`` ``(H, W)``, the
    directions, their ``columns``, the ``crop`` ``(C,)`` of :func:`crop_columns` and the
    directions' columns in it, eq. 8's ``f b``, ``cos beta`` ``(L, 1)``, the log distance
    bank and the segmentation's constants."""

    x: Tensor
    directions_deg: Tensor
    columns: Columns
    crop: Tensor
    crop_columns: Columns
    fb: Tensor
    cos_b: Tensor
    distance: BankPlan
    segmentation: SegmentationPlan


def distance_bank_plan(params: StereoParams | Any) -> BankPlan:
    """The log distance bank of eq. 8 or 12 (``distance_bank``, ``sigma_distance``,
    ``neighbors`` of a :class:`StereoParams` or :class:`layers.params.FlowParams`)."""
    p = params
    return tuning.bank_plan(p.distance_bank.values(), p.sigma_distance, p.neighbors, log_space=True)


def stereo_plan(
    params: StereoParams, x: Tensor, f: float, directions_deg: Sequence[float] | Tensor
) -> StereoPlan:
    """The :class:`StereoPlan` of a model on the image x coordinates ``x`` ``(H, W)``;
    :class:`InputError` where ``f`` is not positive or a direction is outside the image."""
    xg = x.detach().to(torch.float64)
    fv = checks.check_positive("f", f)
    dirs = directions_tensor(directions_deg)
    cols = direction_columns(xg, fv, dirs)
    crop = [] if xg.is_meta else crop_columns(cols.column, int(xg.shape[1]))
    pos = {c: i for i, c in enumerate(crop)}
    j0 = [pos[int(c)] for c in cols.column.tolist()] if crop else []
    dev = xg.device
    return StereoPlan(
        xg, dirs.to(dev), cols, torch.tensor(crop, dtype=torch.long, device=dev),
        Columns(torch.tensor(j0, dtype=torch.long, device=dev), cols.weight, cols.x),
        torch.tensor(fv * params.baseline, dtype=torch.float64, device=dev),
        torch.cos(torch.deg2rad(dirs)).unsqueeze(-1).to(dev), distance_bank_plan(params),
        segmentation_plan(params.segmentation),
    )  # fmt: skip


def _wall_samples(
    disparity: object, x: object, valid: Tensor | None, wall: Tensor
) -> tuple[Tensor, Tensor]:
    """The checked disparity and ``wall & valid``."""
    dims: dict[str, int] = {}
    d = checks.check_shape("disparity", disparity, ("B", "H", "W"), dims)
    checks.check_floating("disparity", d)
    checks.check_bool_mask("wall", wall, "disparity", d.shape, ("B", "H", "W"))
    checks.check_shape("x", x, ("H", "W"), dims)
    if valid is None:
        return d, wall
    return d, wall & checks.check_bool_mask("valid", valid, "disparity", d.shape, ("B", "H", "W"))


def _zero_invalid(d: Tensor, valid: Tensor | None) -> Tensor:
    """``d`` with 0 off ``valid`` and where it is not finite (eq. R3 reads the rest)."""
    ok = torch.isfinite(d) if valid is None else valid & torch.isfinite(d)
    return torch.where(ok, d, 0.0)


def stereo_distance(
    disparity: Tensor, wall: Tensor, x: Tensor, f: float, params: StereoParams | None = None, *,
    directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG, valid: Tensor | None = None,
) -> DistanceEstimate:  # fmt: skip
    """Wall distance along each visual direction from a disparity map (eq. 8), over the
    ``wall`` pixels ``(B, H, W)`` bool (:func:`layers.segmentation.segment`; with ``valid``);
    samples with a non-positive or non-finite disparity are dropped.

    Returns:
        :class:`DistanceEstimate` ``(B, L)`` (curves ``(B, L, K)``); a direction without
        wall samples reads "far" (``bank[-1]``, 100 cm) with confidence 0.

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
    d, wl = _wall_samples(disparity, x, valid, wall)
    plan = tuning.cast(stereo_plan(params or StereoParams(), x, f, directions_deg), d)
    return stereo_distance_kernel(_zero_invalid(d, valid), wl, plan.columns, plan, variance=True)


class StereoDistance(PlanModule):
    """Module twin of :func:`stereo_distance` (arguments and shapes as there), its buffers
    the :class:`StereoPlan`'s tensors: the forward pass reads no value back from the device."""

    def __init__(
        self, x: Tensor, f: float, params: StereoParams | None = None, *,
        directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    ) -> None:  # fmt: skip
        self.params = params or StereoParams()
        xg = checks.check_floating("x", checks.check_shape("x", x, ("H", "W")))
        super().__init__(stereo_plan(self.params, xg, f, directions_deg))
        self.f = checks.check_positive("f", f)

    def forward(
        self, disparity: Tensor, wall: Tensor, valid: Tensor | None = None
    ) -> DistanceEstimate:
        d, wl = _wall_samples(disparity, self.x, valid, wall)
        plan = self.plan_for(d)
        return stereo_distance_kernel(_zero_invalid(d, valid), wl, plan.columns, plan,
                                      variance=True)  # fmt: skip
