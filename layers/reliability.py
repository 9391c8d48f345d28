"""How far a read-out may be off, measured from the samples it read (``docs/model.md``
§3.12, eqs. R1–R5).

A distance read-out (eqs. 8 and 12) reads one value from the ``n`` samples
``u_i = log r_i`` of its direction's columns. Its variance in log range is measured in the
same frame:

- **R1**, the samples' robust spread ``s^2 = (1.4826 MAD)^2 n / (n - 1)``, ``MAD`` the
  median of ``|u_i - median(u)|`` (the read-out, the peak of averaged Gaussians, ignores
  outlying samples as the median does), joined with the frame's pooled spread
  ``P = sum_l (n_l - 1) s_l^2 / sum_l (n_l - 1)`` as one more degree of freedom:
  ``((n - 1) s^2 + P) / n`` (``P`` alone where ``n < 2``);
- **R2**, the reading's variance: R1 over ``n``, plus ``h^2 / 12``, the resolution of a
  read-out on a bank of coordinate spacing ``h`` (the log distance bank's): the floor of
  what a template reads, even from samples that all agree;
- **R3** (stereo), the signal's resolution: ``delta``, the smallest positive difference
  between the disparities at the read-out columns (as small as rounding for a continuous
  matcher), adds ``((1 - t)^2 + t^2) (delta^2 / 12) / d^2`` with ``d = f b / (R cos beta)``
  the reading's disparity and ``t`` the direction's interpolation weight between its two
  columns: a rounding error that a column's samples share (a wall's disparity is constant
  down a column), so no ``n`` divides it, and the two columns' are independent;
- **R4** (flow), eq. 11's speed read-out: the plain variance of its moving ground samples
  over their number, plus its bank's ``h^2 / 12``, an error every direction shares;
- **R5** (flow, a known motion), ``(log(|vt| / |vt_known|))^2``: the speed's error where
  the motion is known (``vt_known`` the motion's ``v - a omega``; the signs are not
  compared, as the distances use ``|vt|``).

Flow's variance is R2 + R4 + R5, stereo's R2 + R3. :func:`torchnav.fusion.fuse`'s
``reliability`` rule weighs two readings by the inverse of these.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from layers.tuning import BankPlan

__all__ = ["bank_resolution", "log_spread", "reading_variance", "resolution",
           "resolution_variance", "robust_spread", "scale_variance"]  # fmt: skip

#: The MAD's factor to a Gaussian's standard deviation, ``1 / Phi^-1(3/4)``.
MAD_TO_SD = 1.4826


def log_spread(u: Tensor, ok: Tensor) -> tuple[Tensor, Tensor]:
    """Eq. R4's spread of the samples ``u`` on ``ok`` along the last dimension: the unbiased
    variance (0 with fewer than two samples) and the counts, in ``u``'s dtype.

    Shape:
        - u, ok: ``(..., N)``; outputs: ``(...)``

    Example:
        >>> var, n = log_spread(torch.tensor([[0.0, 2.0, 5.0], [1.0, 7.0, 7.0]]),
        ...                     torch.tensor([[True, True, False], [True, False, False]]))
        >>> var.tolist(), n.tolist()
        ([2.0, 0.0], [2.0, 1.0])
    """
    w = ok.to(u.dtype)
    n = w.sum(-1)
    mean = (u * w).sum(-1) / n.clamp(min=1)
    dev = torch.where(ok, u - mean.unsqueeze(-1), 0.0)
    return torch.where(n >= 2, (dev * dev).sum(-1) / (n - 1).clamp(min=1), 0.0), n


def robust_spread(u: Tensor, ok: Tensor) -> tuple[Tensor, Tensor]:
    """Eq. R1's robust spread of the samples ``u`` on ``ok`` along the last dimension,
    ``(MAD_TO_SD MAD)^2 n / (n - 1)`` (0 with fewer than two samples), and the counts;
    medians of an even count are the mean of the two middle values.

    Shape:
        - u, ok: ``(..., N)``; outputs: ``(...)``

    Example:
        >>> var, n = robust_spread(torch.tensor([[0.0, 1.0, 2.0, 40.0]]), torch.ones(1, 4) > 0)
        >>> round(float(var), 4), float(n)  # median 1.5, MAD 1: the outlier ignored
        (2.9308, 4.0)
    """
    n = ok.to(u.dtype).sum(-1)
    if u.numel() == 0:  # quantile refuses empty inputs
        return torch.zeros_like(n), n
    x = torch.where(ok, u, math.nan)
    med = x.nanquantile(0.5, dim=-1, keepdim=True)
    mad = (x - med).abs().nanquantile(0.5, dim=-1)
    var = (MAD_TO_SD * mad) ** 2 * n / (n - 1).clamp(min=1)
    return torch.where(n >= 2, torch.nan_to_num(var), 0.0), n


def bank_resolution(plan: BankPlan) -> Tensor | float:
    """Eqs. R2 and R4's ``h^2 / 12`` of a bank plan: ``h`` its coordinates' spacing (their
    mean spacing where it is not uniform)."""
    if plan.step is not None:
        return plan.step**2 / 12
    c = plan.coords
    h = (c[-1] - c[0]) / max(c.numel() - 1, 1)
    return h * h / 12


def reading_variance(ranges: Tensor, mask: Tensor, floor: Tensor | float = 0.0) -> Tensor:
    """Eqs. R1–R2: the variance in log range of each direction's reading from its samples
    (those of ``mask`` with a finite positive range), with the frame's pooled spread;
    ``floor``: the bank's resolution (:func:`bank_resolution`). A direction without samples
    takes the pool (its reading, "far" with confidence 0, is not weighed).

    Shape:
        - ranges, mask: ``(B, L, N)``; output: ``(B, L)``

    Example:
        >>> r = torch.tensor([[[1.0, math.e, math.e**2], [5.0, 0.0, 0.0]]], dtype=torch.float64)
        >>> m = torch.tensor([[[True, True, True], [True, False, False]]])
        >>> [round(v, 4) for v in reading_variance(r, m)[0].tolist()]  # s^2 = 1.4826^2 * 3 / 2
        [1.0991, 3.2972]
    """
    ok = mask & torch.isfinite(ranges) & (ranges > 0)
    var, count = robust_spread(torch.log(torch.where(ok, ranges, 1.0)), ok)
    dof = (count - 1).clamp(min=0)
    pool = (var * dof).sum(-1, keepdim=True) / dof.sum(-1, keepdim=True).clamp(min=1)
    return (var * dof + pool) / (dof + 1) / count.clamp(min=1) + floor


def resolution(values: Tensor, ok: Tensor) -> Tensor:
    """Eq. R3's ``delta``: the smallest positive difference between a frame's ``values`` on
    ``ok`` (0 where there is none).

    Shape:
        - values, ok: ``(B, N)``; output: ``(B,)``

    Example:
        >>> resolution(torch.tensor([[1.0, 3.0, 2.0, 3.0], [1.0, 1.0, 1.0, 9.0]]),
        ...            torch.tensor([[True] * 4, [True, True, True, False]])).tolist()
        [1.0, 0.0]
    """
    x = torch.where(ok, values, math.inf).sort(-1).values
    d = x.diff(dim=-1)
    smallest = torch.where(torch.isfinite(d) & (d > 0), d, math.inf).amin(-1)
    return torch.where(torch.isfinite(smallest), smallest, 0.0)


def resolution_variance(
    delta: Tensor, distance: Tensor, fb: Tensor | float, cos_b: Tensor, weight: Tensor
) -> Tensor:
    """Eq. R3: ``((1 - t)^2 + t^2) (delta^2 / 12) (R cos beta / (f b))^2``, the rounding error
    of disparities of step ``delta`` interpolated with weight ``t`` between two columns, in
    log range at the reading ``R``.

    Shape:
        - delta: ``(B,)``; distance: ``(B, L)`` cm; cos_b, weight: ``(L,)``; output:
          ``(B, L)``
    """
    d = distance * cos_b / fb
    mix = (1 - weight) ** 2 + weight**2
    return mix * delta.unsqueeze(-1) ** 2 / 12 * d * d


def scale_variance(vt: Tensor, known: Tensor | None) -> Tensor:
    """Eq. R5: ``(log(|vt| / |known|))^2`` per frame, 0 where either is 0 or not finite, or
    without a known motion (``None``).

    Shape:
        - vt, known: ``(B,)``; output: ``(B,)``
    """
    if known is None:
        return torch.zeros_like(vt)
    a, k = vt.abs(), known.to(vt).abs()
    ok = torch.isfinite(a) & torch.isfinite(k) & (a > 0) & (k > 0)
    q = torch.log(torch.where(ok, a, 1.0) / torch.where(ok, k, 1.0))
    return q * q
