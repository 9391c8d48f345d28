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
from typing import Any, NamedTuple

import torch
from torch import Tensor

from layers.checks import (
    InputError,
    check_bool_mask,
    check_floating,
    check_positive,
    check_shape,
)
from layers.params import StereoParams
from layers.segmentation import SegmentationPlan, segmentation_plan
from layers.tuning import (
    BankPlan,
    PlanModule,
    averaged_curve,
    bank_plan,
    cast,
    drop_floor,
    readout,
    sample_weights,
    window_curve,
)

__all__ = [
    "DEFAULT_DIRECTIONS_DEG",
    "Columns",
    "DistanceEstimate",
    "StereoDistance",
    "StereoPlan",
    "crop_columns",
    "direction_columns",
    "directions_tensor",
    "distance_bank_plan",
    "log_distance_curve",
    "sample_column_mask",
    "sample_columns",
    "stereo_distance",
    "stereo_distance_kernel",
    "stereo_plan",
    "stereo_ranges",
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


def log_distance_curve(ranges: Tensor, mask: Tensor, plan: BankPlan, windowed: bool) -> Tensor:
    """Eqs. 8 and 12's averaged curves over the log distance bank (trusted inputs).

    ``windowed`` evaluates only the bank window the read-out needs
    (:func:`layers.tuning.window_curve`, entries outside are 0: the distance-only path);
    otherwise every entry (:func:`layers.tuning.averaged_curve`). The two agree to rounding.

    Shape:
        - ranges, mask: ``(B, L, N)``; output: ``(B, L, K)``
    """
    ok = torch.isfinite(ranges) & (ranges > 0)
    if not windowed:
        u = torch.log(torch.where(mask & ok, ranges, 1.0))
        return averaged_curve(u, sample_weights(mask, ok, ranges.dtype), plan.coords, plan.scale)
    b, ll, n = ranges.shape
    count = mask.sum(-1).clamp_(min=1).to(ranges.dtype)  # a sample that cannot respond counts
    flat = (mask & ok).reshape(-1).nonzero().squeeze(1)
    rows = flat // n
    u = torch.log(ranges.reshape(-1).index_select(0, flat))
    w = (1.0 / count).reshape(-1).index_select(0, rows)
    margin = plan.neighbors + 2
    acc = window_curve(u, w, rows, b * ll, plan.coords, plan.step, plan.scale, margin)
    return drop_floor(acc).view(b, ll, plan.coords.shape[0])


def stereo_distance_kernel(
    disparity: Tensor, wall: Tensor, columns: Columns, plan: StereoPlan, windowed: bool = False
) -> DistanceEstimate:
    """:func:`stereo_distance` on trusted inputs, ``plan`` in the disparity's dtype and device
    (:func:`layers.tuning.cast`) and ``columns`` the plan's columns of the image given
    (``plan.columns``, or ``plan.crop_columns`` for an image of the ``plan.crop`` columns);
    ``windowed``: :func:`log_distance_curve`'s distance-only evaluation."""
    ranges, mask = stereo_ranges(disparity, wall, columns, plan.fb, plan.cos_b)
    curve = log_distance_curve(ranges, mask, plan.distance, windowed)
    d = plan.distance
    out = readout(curve, d.coords, d.neighbors, True, d.bank[-1])
    return DistanceEstimate(out.value, out.peak, curve)


def crop_columns(column: Tensor, width: int) -> list[int]:
    """The pixel columns the stereo distances depend on, sorted.

    A direction is interpolated between columns ``j0`` and ``j0 + 1``, whose segmentation's
    3x3 windows reach ``j0 - 1`` and ``j0 + 2``: the union of those four per direction,
    inside the image. Segmented on their own, these columns give the needed pixels exactly
    the labels they have in the whole image (their windows are contiguous in the crop, and
    the image's border columns stay the crop's border).

    Example:
        >>> crop_columns(torch.tensor([40, 24, 8]), 50)
        [7, 8, 9, 10, 23, 24, 25, 26, 39, 40, 41, 42]
    """
    near = {int(c) + d for c in column.tolist() for d in (-1, 0, 1, 2)}
    return sorted(j for j in near if 0 <= j < width)


class StereoPlan(NamedTuple):
    """Everything the stereo models read, built once from a :class:`StereoParams` and the
    camera (:func:`stereo_plan`); float64, the grid's tensors on its device.

    Attributes:
        x: ``(H, W)`` image x coordinates.
        directions_deg: ``(L,)`` the visual directions.
        columns: The directions' columns in the image.
        crop: ``(C,)`` long, the image columns the distances depend on (:func:`crop_columns`).
        crop_columns: The directions' columns in an image of only the ``crop`` columns.
        fb: ``f b``, eq. 8's numerator.
        cos_b: ``(L, 1)`` ``cos beta``.
        distance: The distance bank ``d_k`` (log space) and its read-out.
        segmentation: Eqs. 4–7 on the disparity.
    """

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
    return bank_plan(p.distance_bank.values(), p.sigma_distance, p.neighbors, log_space=True)


def stereo_plan(
    params: StereoParams, x: Tensor, f: float, directions_deg: Sequence[float] | Tensor
) -> StereoPlan:
    """The :class:`StereoPlan` of a model on the image x coordinates ``x`` ``(H, W)``.

    Raises:
        InputError: ``f`` is not positive, or a direction falls outside the image.
    """
    xg = x.detach().to(torch.float64)
    fv = check_positive("f", f)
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
    d = _check_disparity(disparity, x, valid, wall)
    wl = wall if valid is None else wall & valid
    plan = cast(stereo_plan(params or StereoParams(), x, f, directions_deg), d)
    return stereo_distance_kernel(d, wl, plan.columns, plan)


class StereoDistance(PlanModule):
    """Module twin of :func:`stereo_distance` (eq. 8); its buffers are the
    :class:`StereoPlan`'s tensors.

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
        >>> m.distance_bank.shape, m.directions_deg.tolist()
        (torch.Size([99]), [60.0, 0.0, -60.0])
    """

    def __init__(
        self,
        x: Tensor,
        f: float,
        params: StereoParams | None = None,
        *,
        directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    ) -> None:
        self.params = params or StereoParams()
        xg = check_floating("x", check_shape("x", x, ("H", "W")))
        super().__init__(stereo_plan(self.params, xg, f, directions_deg))
        self.f = check_positive("f", f)

    def forward(
        self, disparity: Tensor, wall: Tensor, valid: Tensor | None = None
    ) -> DistanceEstimate:
        d = _check_disparity(disparity, self.x, valid, wall)
        wl = wall if valid is None else wall & valid
        plan = self.plan_for(d)
        return stereo_distance_kernel(d, wl, plan.columns, plan)
