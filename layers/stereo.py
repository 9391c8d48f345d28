"""Stereo wall distance (eq. 8, ``PAPER.md`` §3) and the visual-direction columns it samples.

For each visual direction ``beta_l`` (positive to the camera's right) the image column is
``x = f tan(beta_l)``, generally between two pixel columns: maps are interpolated linearly
between them, and a row counts as a wall sample only where both pixels it interpolates are
wall (with a zero interpolation weight, only the other pixel). Each disparity sample is turned
into the range in the floor plane ``R = f b / (d cos beta_l)`` (``PAPER.md``'s correction of
the printed eq. 8, which tunes the depth ``Z``) and tuned against ``d_k``, 99 log-spaced
distances in ``[1, 100]`` cm with ``sd = 0.1``:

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

from layers._checks import (
    as_scalar,
    check_bool_mask,
    check_floating,
    check_positive,
    check_shape,
)
from layers.tuning import log_bank, module_bank, tuning_curve, tuning_readout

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


def _directions(directions_deg: Sequence[float] | Tensor) -> Tensor:
    d = torch.as_tensor(
        directions_deg.detach().cpu() if isinstance(directions_deg, Tensor) else directions_deg,
        dtype=torch.float64,
    ).reshape(-1)
    if d.numel() < 1:
        raise ValueError("directions_deg: expected at least one direction")
    if not bool(torch.isfinite(d).all()) or not bool((d.abs() < 90).all()):
        raise ValueError(
            f"directions_deg: expected finite angles in (-90, 90) deg, got {d.tolist()}"
        )
    return d


def direction_columns(
    x: Tensor, f: float, directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG
) -> Columns:
    """Pixel columns and interpolation weights of the visual directions (``PAPER.md`` §1).

    The image column of direction ``beta`` is ``x = f tan(beta)``; between pixel columns it
    is interpolated linearly.

    Args:
        x: Image x coordinates of the pixel centres (constant down each column, increasing
            along a row).
        f: Focal length in cm.
        directions_deg: Visual directions in degrees, positive to the camera's right.

    Raises:
        ValueError: a direction falls outside the image's columns.

    Shape:
        - x: ``(H, W)``
        - Output: :class:`Columns` of ``(L,)`` tensors

    Example:
        >>> import math
        >>> xs = (torch.arange(50.0) + 0.5) / 50 - 0.5
        >>> grid = xs.expand(50, 50)
        >>> cols = direction_columns(grid, 0.5 / math.tan(math.radians(70)))
        >>> cols.column.tolist(), [round(t, 4) for t in cols.weight.tolist()]
        ([40, 24, 8], [0.2604, 0.5, 0.7396])
    """
    xg = check_shape("x", x, ("H", "W"))
    check_floating("x", xg)
    fv = check_positive("f", f)
    row = xg[0].detach().to(device="cpu", dtype=torch.float64)
    if row.numel() < 2 or not bool((row.diff() > 0).all()):
        raise ValueError("x: expected image x coordinates strictly increasing along a row")
    betas = _directions(directions_deg)
    xb = fv * torch.tan(torch.deg2rad(betas))
    outside = (xb < row[0]) | (xb > row[-1])
    if bool(outside.any()):
        bad = betas[outside].tolist()
        raise ValueError(
            f"directions_deg: directions {bad} deg map to x = f tan(beta) outside the image "
            f"columns [{float(row[0]):g}, {float(row[-1]):g}] cm"
        )
    w = row.numel()
    j0 = (torch.searchsorted(row, xb, right=True) - 1).clamp(0, w - 2)
    t = ((xb - row[j0]) / (row[j0 + 1] - row[j0])).clamp(0.0, 1.0)
    return Columns(j0.to(xg.device), t.to(xg.device), xb.to(xg.device))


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


def stereo_distance(
    disparity: Tensor,
    wall: Tensor,
    x: Tensor,
    f: float,
    *,
    baseline: float | Tensor = 10.0,
    directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    bank: Tensor | None = None,
    sd: float | Tensor = 0.1,
    neighbors: int = 1,
    valid: Tensor | None = None,
) -> DistanceEstimate:
    """Wall distance along each visual direction from a disparity map (eq. 8).

    Args:
        disparity: Disparity map ``d = f b / Z`` in cm.
        wall: Wall pixels of the disparity segmentation (:func:`layers.segmentation.segment`).
        x: Image x coordinates of the pixel centres.
        f: Focal length in cm.
        baseline: Stereo baseline ``b`` in cm (10).
        directions_deg: Visual directions, deg, positive to the right (``(60, 0, -60)``).
        bank: Distance bank in cm; default ``log_bank(1, 100, 99)``.
        sd: Tuning width in natural-log units (0.1).
        neighbors: Read-out neighbours on each side of the winner (1).
        valid: Pixels with a signal (optional; ``wall`` pixels are valid already). Samples
            with a non-positive or non-finite disparity are dropped either way.

    Returns:
        :class:`DistanceEstimate`; a direction without wall samples reads "far"
        (``bank[-1]``, 100 cm) with confidence 0.

    Shape:
        - disparity: ``(B, H, W)``; wall, valid: ``(B, H, W)`` bool; x: ``(H, W)``
        - Output: distance, confidence ``(B, L)``; curve ``(B, L, K)``

    Example:
        >>> import math
        >>> f = 0.5 / math.tan(math.radians(70))
        >>> xs = (torch.arange(50.0, dtype=torch.float64) + 0.5) / 50 - 0.5
        >>> grid = xs.expand(50, 50)
        >>> disp = torch.full((1, 50, 50), f * 10 / 20.0, dtype=torch.float64)  # Z = 20 cm
        >>> wall = torch.ones(1, 50, 50, dtype=torch.bool)
        >>> est = stereo_distance(disp, wall, grid, f, directions_deg=(0.0,))
        >>> round(float(est.distance[0, 0]), 1), round(float(est.confidence[0, 0]), 2)
        (20.2, 0.99)
    """
    dims: dict[str, int] = {}
    d = check_shape("disparity", disparity, ("B", "H", "W"), dims)
    check_floating("disparity", d)
    wl = check_bool_mask("wall", wall, "disparity", d.shape, ("B", "H", "W"))
    check_shape("x", x, ("H", "W"), dims)
    if valid is not None:
        wl = wl & check_bool_mask("valid", valid, "disparity", d.shape, ("B", "H", "W"))
    fv = check_positive("f", f)
    b_ = as_scalar("baseline", baseline, d)
    sd_ = as_scalar("sd", sd, d)
    db = log_bank(1.0, 100.0, 99, dtype=d.dtype, device=d.device) if bank is None else bank
    db = db.to(dtype=d.dtype, device=d.device)
    cols = direction_columns(x, fv, directions_deg)
    betas = torch.deg2rad(_directions(directions_deg)).to(dtype=d.dtype, device=d.device)

    # Only the columns j0 and j0 + 1 are read: take them first (direction l's pair becomes
    # columns 2 l and 2 l + 1), then clean them, instead of checking every pixel of the map.
    pair = torch.stack([cols.column, cols.column + 1], dim=-1).reshape(-1).to(d.device)
    d_c = d.index_select(-1, pair)  # [B,H,2L]
    finite = torch.isfinite(d_c)
    sub = Columns(torch.arange(0, 2 * cols.column.numel(), 2), cols.weight, cols.x)
    samples = sample_columns(torch.where(finite, d_c, 0.0), sub)
    mask = sample_column_mask(wl.index_select(-1, pair) & finite, sub) & (samples > 0)
    safe = torch.where(mask, samples, 1.0)
    ranges = fv * b_ / (safe * torch.cos(betas).unsqueeze(-1))
    curve = tuning_curve(ranges, db, sd_, mask, log_space=True)
    out = tuning_readout(curve, db, neighbors, log_space=True)
    return DistanceEstimate(out.value, out.peak, curve)


class StereoDistance(nn.Module):
    """Module twin of :func:`stereo_distance` (eq. 8); bank, width and grid are buffers.

    Args:
        x: Image x coordinates of the pixel centres, ``(H, W)``.
        f: Focal length in cm.
        baseline: Stereo baseline in cm (10).
        directions_deg: Visual directions, deg, positive to the right (``(60, 0, -60)``).
        bank_range: Distance bank ends in cm (``(1, 100)``), log-spaced.
        bank_size: Number of distances (99).
        sd: Tuning width, natural-log units (0.1).
        neighbors: Read-out neighbours (1).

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
    sd: Tensor
    baseline: Tensor
    directions_deg: Tensor

    def __init__(
        self,
        x: Tensor,
        f: float,
        *,
        baseline: float = 10.0,
        directions_deg: Sequence[float] = DEFAULT_DIRECTIONS_DEG,
        bank_range: tuple[float, float] = (1.0, 100.0),
        bank_size: int = 99,
        sd: float = 0.1,
        neighbors: int = 1,
    ) -> None:
        super().__init__()
        xg = check_shape("x", x, ("H", "W"))
        check_floating("x", xg)
        self.f = check_positive("f", f)
        dirs = _directions(directions_deg)
        direction_columns(xg, self.f, dirs)  # validates the grid row and the directions
        self.register_buffer("x", xg.detach().to(torch.float64).clone(), persistent=False)
        self.register_buffer("directions_deg", dirs, persistent=False)
        self.register_buffer("bank", module_bank("log", bank_range, bank_size), persistent=False)
        for name, v in (("baseline", baseline), ("sd", sd)):
            value = torch.tensor(check_positive(name, v), dtype=torch.float64)
            self.register_buffer(name, value, persistent=False)
        if isinstance(neighbors, bool) or not isinstance(neighbors, int) or neighbors < 0:
            raise ValueError(f"neighbors: expected an integer >= 0, got {neighbors!r}")
        self.neighbors = neighbors

    def forward(
        self, disparity: Tensor, wall: Tensor, valid: Tensor | None = None
    ) -> DistanceEstimate:
        return stereo_distance(
            disparity,
            wall,
            self.x,
            self.f,
            baseline=self.baseline,
            directions_deg=self.directions_deg,
            bank=self.bank,
            sd=self.sd,
            neighbors=self.neighbors,
            valid=valid,
        )
