"""Ground/wall segmentation of a disparity or ``|V|`` map (eqs. 4–7, ``docs/model.md`` §3).

The un-normalised 3x3 Sobel correlations ``DiffX * M`` (``DiffX = [[1, 0, -1], [2, 0, -2],
[1, 0, -1]]``) and ``DiffY * M`` (``DiffY = -DiffX^T``) of the raw map are tuned
``tune_x = exp(-(DiffX * M)^2 / (2 sx^2))`` (high on the ground) and ``tune_y`` likewise
(high on walls); ground: ``tune_x > tune_y`` and ``tune_x > eta``; wall: not ground and
``tune_y > eta``; else junk, as are the border and pixels with an invalid neighbour (tunings
0). The paper's eq. 5/6 labels are swapped; its Table 3 and this module have them right.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from layers.checks import ShapeError, check_bool_mask, check_floating, check_shape
from layers.params import SegmentationParams
from layers.tuning import PlanModule, cast, gaussian

__all__ = [
    "SOBEL_X", "Segmentation", "SegmentationPlan", "SegmentationResult", "segment",
    "segment_kernel", "segmentation_plan", "sobel",
]  # fmt: skip

#: The un-normalised Sobel kernel ``DiffX`` of eq. 4 (correlation); ``DiffY = -DiffX^T``.
SOBEL_X: tuple[tuple[float, ...], ...] = ((1.0, 0.0, -1.0), (2.0, 0.0, -2.0), (1.0, 0.0, -1.0))


class SegmentationResult(NamedTuple):
    """Output of :func:`segment`.

    Attributes:
        ground: ``(B, H, W)`` bool, ground pixels.
        wall: ``(B, H, W)`` bool, wall pixels (never also ground).
        tune_x: ``(B, H, W)`` ground tuning ``exp(-(DiffX*M)^2 / (2 sx^2))``, 0 at junk pixels.
        tune_y: ``(B, H, W)`` wall tuning ``exp(-(DiffY*M)^2 / (2 sy^2))``, 0 at junk pixels.
    """

    ground: Tensor
    wall: Tensor
    tune_x: Tensor
    tune_y: Tensor


def _check_map(name: str, value: object, valid: Tensor | None) -> tuple[Tensor, Tensor]:
    m = check_shape(name, value, ("B", "H", "W"))
    check_floating(name, m)
    if m.shape[-2] < 3 or m.shape[-1] < 3:
        raise ShapeError(f"{name}: expected an image of at least 3 x 3, got {tuple(m.shape)}")
    finite = torch.isfinite(m)
    if valid is None:
        ok = finite
    else:
        ok = check_bool_mask("valid", valid, name, m.shape, ("B", "H", "W")) & finite
    return m, ok


def sobel(map: Tensor) -> Tensor:
    """Un-normalised Sobel correlations ``(DiffX * M, DiffY * M)`` on the interior (eq. 4).

    Shape:
        - map: ``(B, H, W)``
        - Output: ``(B, 2, H - 2, W - 2)``, channel 0 ``DiffX * M``, channel 1 ``DiffY * M``"""
    m, _ = _check_map("map", map, None)
    return _sobel(m)


def _sobel(m: Tensor) -> Tensor:
    # Separable: DiffX * M = [1, 2, 1]^T (rows) x [1, 0, -1] (columns); DiffY = -DiffX^T.
    dx = m[..., :, :-2] - m[..., :, 2:]
    gx = dx[..., :-2, :] + 2 * dx[..., 1:-1, :] + dx[..., 2:, :]
    dy = m[..., 2:, :] - m[..., :-2, :]
    gy = dy[..., :, :-2] + 2 * dy[..., :, 1:-1] + dy[..., :, 2:]
    return torch.stack([gx, gy], dim=1)


def _any_in_window(bad: Tensor) -> Tensor:
    """``(B, H - 2, W - 2)``: whether any pixel of each interior pixel's 3x3 window is set."""
    r = bad[..., :, :-2] | bad[..., :, 1:-1] | bad[..., :, 2:]
    return r[..., :-2, :] | r[..., 1:-1, :] | r[..., 2:, :]


class SegmentationPlan(NamedTuple):
    """The constants of eqs. 4–7, built once (:func:`segmentation_plan`): ``2 sigma^2`` of
    each tuning (0-dim float64; eqs. 5–6 divide by it) and the threshold ``eta``."""

    two_var_x: Tensor
    two_var_y: Tensor
    eta: Tensor


def segmentation_plan(params: SegmentationParams) -> SegmentationPlan:
    """The :class:`SegmentationPlan` of a :class:`SegmentationParams`."""
    p = params
    return SegmentationPlan(
        *(torch.tensor(v, dtype=torch.float64) for v in
          (2.0 * p.sigma_x * p.sigma_x, 2.0 * p.sigma_y * p.sigma_y, p.eta))
    )  # fmt: skip


def segment_kernel(clean: Tensor, ok: Tensor, plan: SegmentationPlan) -> SegmentationResult:
    """:func:`segment` of a trusted map ``clean`` ``(B, H, W)``, 0 where not ``ok``, ``plan``
    in its dtype (:func:`layers.tuning.cast`)."""
    g = _sobel(clean)
    tx = gaussian(g[:, 0], plan.two_var_x, flush=True, divide=True)
    ty = gaussian(g[:, 1], plan.two_var_y, flush=True, divide=True)
    usable = F.pad(~_any_in_window(~ok), (1, 1, 1, 1), value=False)
    tx = torch.where(usable, F.pad(tx, (1, 1, 1, 1)), 0.0)
    ty = torch.where(usable, F.pad(ty, (1, 1, 1, 1)), 0.0)
    ground = usable & (tx > ty) & (tx > plan.eta)
    wall = usable & ~ground & (ty > plan.eta)
    return SegmentationResult(ground, wall, tx, ty)


def segment(
    map: Tensor, valid: Tensor | None = None, params: SegmentationParams | None = None
) -> SegmentationResult:
    """Segment a disparity or ``|V|`` map into ground and wall pixels (eqs. 4–7).

    Args:
        map: The map ``M`` (disparity in cm, or the ``|V|`` map in 1/frame).
        valid: Pixels with a signal; all finite pixels if ``None``. Non-finite pixels are
            invalid either way, and their values never reach the output.
        params: The tuning widths and threshold (default :class:`SegmentationParams`:
            Table 1's ``sx = 0.01``, ``sy = 0.1``, ``eta = 0.4``).

    Raises:
        InputTypeError, DTypeError: not a tensor, not floating (``valid``: not bool).
        ShapeError: ``map`` is not ``(B, H, W)`` with ``H, W >= 3``, or ``valid`` differs.

    Shape:
        - map, valid (bool): ``(B, H, W)``; output: :class:`SegmentationResult`

    Example:
        >>> rows = torch.arange(6.0).view(1, 6, 1).expand(1, 6, 6)  # varies down the image
        >>> seg = segment(rows)
        >>> seg.ground[0, 1:-1, 1:-1].all().item(), seg.wall.any().item()
        (True, False)
        >>> seg.ground[0, 0].any().item()  # the border is junk
        False
    """
    return _segment_map(map, valid, segmentation_plan(params or SegmentationParams()))


def _segment_map(map: object, valid: Tensor | None, plan: SegmentationPlan) -> SegmentationResult:
    """The checks of :func:`segment`, then its kernel."""
    m, ok = _check_map("map", map, valid)
    return segment_kernel(torch.where(ok, m, 0.0), ok, cast(plan, m))


class Segmentation(PlanModule):
    """Module twin of :func:`segment` (arguments and shapes as there); the
    :class:`SegmentationPlan` is its buffers."""

    def __init__(self, params: SegmentationParams | None = None) -> None:
        self.params = params or SegmentationParams()
        super().__init__(segmentation_plan(self.params))

    def forward(self, map: Tensor, valid: Tensor | None = None) -> SegmentationResult:
        return _segment_map(map, valid, self.plan)

    def extra_repr(self) -> str:
        return repr(self.params)
