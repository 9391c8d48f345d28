"""Gaussian tuning over a fixed parameter bank, and the template models' read-out.

A template model (``PAPER.md`` §3, paper §2.4) evaluates Gaussian tuning responses of its
input against a fixed bank of parameter values ``b_k`` and reads the winner out:

    r_k = exp(-(g(v) - g(b_k))^2 / (2 sigma^2)),   g = identity, or log for log banks

**Read-out** (all models): the argmax over the bank, then the response-weighted mean of the
bank values at the argmax and its ``neighbors`` immediate neighbours on each side (``+-1`` by
default, ``0`` is a plain argmax), taken in log space for log-sampled banks. Ties go to the
first (lowest-index) maximum. The signed velocity bank of eq. 11 is read out in ``log|b|``
among the winner's neighbours of the same sign, with the winner's sign.

Everything here is pure torch, batched over any leading dimensions, differentiable in the
responses (the argmax itself is piecewise constant), and NaN-free for masked samples.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor, nn

from layers._checks import (
    ShapeError,
    as_scalar,
    check_bool_mask,
    check_floating,
    check_positive,
    check_shape,
)

__all__ = [
    "GaussianReadout",
    "GaussianTuning",
    "Readout",
    "TuningCurve",
    "TuningReadout",
    "gaussian_readout",
    "gaussian_tuning",
    "linear_bank",
    "log_bank",
    "signed_log_bank",
    "signed_tuning_readout",
    "tuning_curve",
    "tuning_readout",
]


# --------------------------------------------------------------------------------------------
# Banks


def _check_bank_args(lo: float, hi: float, n: int, *, log: bool) -> None:
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n: expected an integer >= 1, got {n!r}")
    for name, v in (("lo", lo), ("hi", hi)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"{name}: expected a finite number, got {v!r}")
        if log and v <= 0:
            raise ValueError(f"{name}: a log-spaced bank needs positive bounds, got {v!r}")
    if not hi > lo and not (n == 1 and hi == lo):
        raise ValueError(f"hi: expected hi > lo, got lo={lo!r}, hi={hi!r}")


def linear_bank(
    lo: float,
    hi: float,
    n: int,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """Linearly spaced bank ``linspace(lo, hi, n)`` (the yaw-rate bank of eq. 9).

    Shape:
        - Output: ``(n,)``.

    Example:
        >>> linear_bank(-100, 100, 101)[[0, 50, 65, 100]].tolist()
        [-100.0, 0.0, 30.0, 100.0]
    """
    _check_bank_args(lo, hi, n, log=False)
    return torch.linspace(lo, hi, n, dtype=dtype, device=device)


def log_bank(
    lo: float,
    hi: float,
    n: int,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """Log-spaced bank ``exp(linspace(log lo, log hi, n))`` (``PAPER.md`` §3), ends exact.

    Shape:
        - Output: ``(n,)``.

    Example:
        >>> b = log_bank(1, 100, 99)
        >>> round(float(b[0]), 6), round(float(b[49]), 6), round(float(b[-1]), 6)
        (1.0, 10.0, 100.0)
    """
    _check_bank_args(lo, hi, n, log=True)
    bank = torch.exp(
        torch.linspace(math.log(lo), math.log(hi), n, dtype=torch.float64, device=device)
    )
    # The ends exactly (exp(log(100)) is 100.00000000000004): "far" reads exactly ``hi``.
    bank[0] = lo
    bank[-1] = hi
    return bank.to(dtype)


def signed_log_bank(
    lo: float,
    hi: float,
    n: int,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """Signed log bank of eq. 11: ``-log_bank(lo, hi, n)`` reversed, then ``+log_bank(lo, hi, n)``.

    Sorted ascending, ``2 n`` values; the default velocity bank is ``signed_log_bank(1e-2,
    1e2, 90)`` (180 values, ``PAPER.md`` §3 step 3).

    Shape:
        - Output: ``(2 n,)``.

    Example:
        >>> b = signed_log_bank(1e-2, 1e2, 90)
        >>> b.shape, float(b[0]), float(b[89]), float(b[90]), float(b[-1])
        (torch.Size([180]), -100.0..., -0.01..., 0.01..., 100.0...)
    """
    pos = log_bank(lo, hi, n, dtype=dtype, device=device)
    return torch.cat([-pos.flip(0), pos])


def module_bank(
    kind: str,
    bank_range: object,
    bank_size: object,
    *,
    range_name: str = "bank_range",
    size_name: str = "bank_size",
) -> Tensor:
    """Build a module's float64 bank, naming the constructor's arguments in any error.

    Args:
        kind: ``"linear"``, ``"log"`` or ``"signed"`` (``bank_size`` then counts both signs
            and must be even).
        bank_range: ``(lo, hi)``.
        bank_size: Number of entries, at least 2.
        range_name: The constructor argument holding ``bank_range``.
        size_name: The constructor argument holding ``bank_size``.

    Example:
        >>> module_bank("log", (1, 100), 99).shape
        torch.Size([99])
        >>> module_bank("log", (0, 100), 99, range_name="distance_range")
        Traceback (most recent call last):
        ...
        ValueError: distance_range: expected (lo, hi) with 0 < lo < hi, got (0, 100)
    """
    ok_size = isinstance(bank_size, int) and not isinstance(bank_size, bool) and bank_size >= 2
    if not ok_size or (kind == "signed" and bank_size % 2):  # type: ignore[operator]
        even = " even" if kind == "signed" else ""
        raise ValueError(f"{size_name}: expected an{even} integer >= 2, got {bank_size!r}")
    try:
        lo, hi = (float(v) for v in bank_range)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise ValueError(f"{range_name}: expected a pair (lo, hi), got {bank_range!r}") from None
    positive = kind != "linear"
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo and (lo > 0 or not positive)):
        cond = "0 < lo < hi" if positive else "lo < hi"
        raise ValueError(f"{range_name}: expected (lo, hi) with {cond}, got {bank_range!r}")
    n = int(bank_size)  # type: ignore[call-overload]
    if kind == "linear":
        return linear_bank(lo, hi, n)
    if kind == "log":
        return log_bank(lo, hi, n)
    if kind == "signed":
        return signed_log_bank(lo, hi, n // 2)
    raise ValueError(f"kind: expected 'linear', 'log' or 'signed', got {kind!r}")


def _check_bank(name: str, bank: object) -> Tensor:
    b = check_shape(name, bank, ("K",))
    check_floating(name, b)
    if b.numel() < 1:
        raise ShapeError(f"{name}: expected shape (K,) with K >= 1, got {tuple(b.shape)}")
    return b


def exp_flush(exponent: Tensor) -> Tensor:
    """``exp(exponent)`` with results below :func:`exp_floor` (``~1e-25`` in float32,
    ``~1e-295`` in float64) flushed to exactly 0.

    Gaussian tunings of far-off inputs have exponents down to ``-1e4`` and beyond; on CPU
    ``exp`` takes a slow path (up to 10x) for results in or near the subnormal range, and so
    does arithmetic on such results (e.g. weighting them by ``1 / N``). Clamping the exponent
    well above ``log(finfo.tiny)`` and zeroing what was clamped keeps exact zeros (an
    all-zero curve still means "no response") and changes only responses that small.

    Example:
        >>> exp_flush(torch.tensor([0.0, -1.0, -1e4]))
        tensor([1.0000, 0.3679, 0.0000])
    """
    floor = exp_floor(exponent.dtype)
    r = torch.exp(exponent.clamp(min=floor))
    return torch.where(exponent > floor, r, 0.0)


def exp_floor(dtype: torch.dtype) -> float:
    """The exponent below which tunings are clamped or flushed: ``log(finfo.tiny) + 30``.

    ``exp`` of it is ``1.07e13 * finfo.tiny`` (``1.3e-25`` in float32, ``2.4e-295`` in
    float64): far below any response that matters, and far enough above the subnormal range
    that weighting it by ``1 / N`` for any realistic sample count ``N`` stays normal.
    """
    return math.log(torch.finfo(dtype).tiny) + 30.0


def gauss_of_difference(z: Tensor, scale: float | Tensor) -> Tensor:
    """``exp(-scale * z^2)`` of a temporary ``z``, the exponent clamped at :func:`exp_floor`.

    Responses below ``exp(exp_floor)`` (about ``1e-25`` in float32) come out as that value
    instead of smaller or zero, which keeps ``exp`` and what follows off the slow subnormal
    path; callers that average such responses treat curve entries at that level as zero.
    When autograd does not track ``z`` it is overwritten in place: pass a fresh tensor.

    Example:
        >>> gauss_of_difference(torch.tensor([0.0, 1.0, 1e3]), 0.5)
        tensor([1.0000e+00, 6.0653e-01, 1.2...e-25])
    """
    floor = exp_floor(z.dtype)
    if z.requires_grad:
        return torch.exp((-(z * z) * scale).clamp(min=floor))
    return z.square_().mul_(-scale).clamp_(min=floor).exp_()


def _safe_log(values: Tensor, ok: Tensor) -> Tensor:
    """``log(values)`` where ``ok``, 0 elsewhere; no NaN/inf forward or backward."""
    return torch.log(torch.where(ok, values, 1.0))


# --------------------------------------------------------------------------------------------
# Tuning


def gaussian_tuning(
    values: Tensor, bank: Tensor, sigma: float | Tensor, *, log_space: bool = False
) -> Tensor:
    """Gaussian tuning responses of every value against every bank entry (eqs. 8–12).

    ``r[..., k] = exp(-(g(values) - g(bank[k]))^2 / (2 sigma^2))`` with ``g`` the identity,
    or the natural log when ``log_space`` (then ``sigma`` is in natural-log units).

    Args:
        values: Input values, any shape.
        bank: The bank ``b_k``, ascending.
        sigma: Tuning width (a positive number or a scalar tensor).
        log_space: Tune ``log values`` against ``log bank``. Values that are not positive
            and finite then respond 0 to every entry (no NaN).

    Returns:
        The responses, in ``[0, 1]``.

    Shape:
        - values: ``(*)``
        - bank: ``(K,)``
        - Output: ``(*, K)``

    Example:
        >>> r = gaussian_tuning(torch.tensor([10.0]), log_bank(1, 100, 5), 0.1, log_space=True)
        >>> r.shape, float(r[0, 2])
        (torch.Size([1, 5]), 1.0)
    """
    if not isinstance(values, Tensor):
        raise TypeError(f"values: expected a torch.Tensor, got {type(values)}")
    check_floating("values", values)
    b = _check_bank("bank", bank).to(dtype=values.dtype, device=values.device)
    s = as_scalar("sigma", sigma, values)
    if log_space:
        ok = torch.isfinite(values) & (values > 0)
        u = _safe_log(values, ok).unsqueeze(-1)
        g = torch.log(b)
    else:
        ok = torch.isfinite(values)
        u = torch.where(ok, values, 0.0).unsqueeze(-1)
        g = b
    r = exp_flush(-((u - g) ** 2) / (2 * s * s))
    return torch.where(ok.unsqueeze(-1), r, 0.0)


def tuning_curve(
    values: Tensor,
    bank: Tensor,
    sigma: float | Tensor,
    mask: Tensor | None = None,
    *,
    log_space: bool = False,
) -> Tensor:
    """Tuning curve averaged over samples: the mean of :func:`gaussian_tuning` over the last dim.

    ``curve[..., k] = sum_n m[..., n] r[..., n, k] / sum_n m[..., n]``, and 0 where a row has
    no sample (``sum_n m = 0``), so an empty row is a zero curve (a read-out then reports its
    fill value with zero confidence). Masked-out samples may hold anything, NaN included.

    Args:
        values: Samples along the last dimension.
        bank: The bank, ascending.
        sigma: Tuning width (natural-log units when ``log_space``).
        mask: Which samples count; all of them if ``None``.
        log_space: Tune in log space (see :func:`gaussian_tuning`).

    Shape:
        - values: ``(*, N)``
        - mask: ``(*, N)``, bool
        - Output: ``(*, K)``

    Example:
        >>> v = torch.tensor([[10.0, 10.0, float("nan")]])
        >>> m = torch.tensor([[True, True, False]])
        >>> c = tuning_curve(v, log_bank(1, 100, 5), 0.1, m, log_space=True)
        >>> c.shape, float(c[0, 2]), float(c[0, 0]) < 1e-10
        (torch.Size([1, 5]), 1.0, True)
    """
    if not isinstance(values, Tensor):
        raise TypeError(f"values: expected a torch.Tensor, got {type(values)}")
    check_floating("values", values)
    if values.dim() < 1:
        raise ShapeError(f"values: expected shape (*, N), got {tuple(values.shape)}")
    if mask is None:
        m = torch.ones(values.shape, dtype=torch.bool, device=values.device)
    else:
        m = check_bool_mask("mask", mask, "values", values.shape, ("*", "N"))
    b = _check_bank("bank", bank).to(dtype=values.dtype, device=values.device)
    s = as_scalar("sigma", sigma, values)
    if log_space:
        ok = torch.isfinite(values) & (values > 0)
        u = torch.log(torch.where(m & ok, values, 1.0))
        g = torch.log(b)
    else:
        ok = torch.isfinite(values)
        u = torch.where(m & ok, values, 0.0)
        g = b
    w = m.to(values.dtype)
    count = w.sum(-1, keepdim=True)  # a sample that cannot respond still counts
    w = torch.where(ok, w, 0.0) / count.clamp(min=1)
    r = gauss_of_difference(u.unsqueeze(-1) - g, 1.0 / (2 * s * s))  # (*, N, K)
    # An elementwise product and a sum over N, not einsum/matmul: BLAS picks kernels by the
    # batch size, which would make a frame's result depend on the batch it is in.
    return drop_floor((r * w.unsqueeze(-1)).sum(-2))


def drop_floor(curve: Tensor) -> Tensor:
    """Zero the entries of an averaged curve (weights summing to at most 1) that only hold
    responses clamped at the exp floor (see :func:`gauss_of_difference`), so that a curve
    without any real response is exactly zero.

    Example:
        >>> drop_floor(torch.tensor([0.5, 1e-26, 1e-20]))
        tensor([5.0000e-01, 0.0000e+00, 1.0000e-20])
    """
    return torch.where(curve > 2 * math.exp(exp_floor(curve.dtype)), curve, 0.0)


# --------------------------------------------------------------------------------------------
# Read-out


class Readout(NamedTuple):
    """A read-out of tuning curves.

    Attributes:
        value: The read-out, in the bank's units; the fill value where the curve is all zero.
        peak: The curve's maximum (the winner's response), 0 for an all-zero curve; use it as
            the estimate's confidence.
    """

    value: Tensor
    peak: Tensor


def _check_neighbors(neighbors: int) -> int:
    if isinstance(neighbors, bool) or not isinstance(neighbors, int) or neighbors < 0:
        raise ValueError(f"neighbors: expected an integer >= 0, got {neighbors!r}")
    return neighbors


def _weighted_mean_around(
    weights: Tensor, coords: Tensor, idx: Tensor, neighbors: int, allowed: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Weighted mean of ``coords`` at ``idx`` and its ``+-neighbors`` along the last dim.

    ``weights`` is ``(*, M)``, ``coords`` either ``(M,)`` or ``(*, M)``; ``allowed`` (same
    shape as the gathered window, bool) further restricts the neighbours. Returns the mean and
    the sum of weights (0 where no weight: the mean is then 0, not NaN).
    """
    m = weights.shape[-1]
    offsets = torch.arange(-neighbors, neighbors + 1, device=weights.device)
    nb = idx.unsqueeze(-1) + offsets
    ok = (nb >= 0) & (nb < m)
    if allowed is not None:
        ok = ok & allowed
    nbc = nb.clamp(0, m - 1)
    w = torch.gather(weights, -1, nbc)
    c = coords[nbc] if coords.dim() == 1 else torch.gather(coords, -1, nbc)
    w = torch.where(ok, w, 0.0)
    total = w.sum(-1)
    mean = (w * c).sum(-1) / torch.where(total > 0, total, 1.0)
    return mean, total


def tuning_readout(
    curve: Tensor,
    bank: Tensor,
    neighbors: int = 1,
    *,
    log_space: bool = False,
    fill: float | None = None,
) -> Readout:
    """Read a tuning curve out: argmax, then the response-weighted mean of the winner's window.

    The window is the argmax and its ``neighbors`` neighbours on each side (clipped at the
    bank's ends); the mean is taken over ``log bank`` when ``log_space`` and exponentiated.

    Args:
        curve: Non-negative tuning curves over the bank.
        bank: The bank, ascending.
        neighbors: Neighbours on each side of the winner (``0``: plain argmax).
        log_space: Average in log space (log-sampled banks).
        fill: Value reported where a curve is all zero (no samples, or every response
            underflowed): its ``peak`` is then 0. ``None`` means the bank's upper end
            (``bank[-1]``), i.e. "far" for the distance banks.

    Returns:
        :class:`Readout` ``(value, peak)``, each of shape ``(*)``.

    Shape:
        - curve: ``(*, K)``
        - bank: ``(K,)``
        - Output: ``value`` and ``peak`` ``(*)``

    Example:
        >>> bank = torch.tensor([1.0, 2.0, 3.0, 4.0])
        >>> tuning_readout(torch.tensor([0.0, 0.5, 1.0, 0.5]), bank).value
        tensor(3.)
        >>> tuning_readout(torch.zeros(4), bank, fill=0.0)
        Readout(value=tensor(0.), peak=tensor(0.))
    """
    if not isinstance(curve, Tensor):
        raise TypeError(f"curve: expected a torch.Tensor, got {type(curve)}")
    check_floating("curve", curve)
    b = _check_bank("bank", bank).to(dtype=curve.dtype, device=curve.device)
    if curve.dim() < 1 or curve.shape[-1] != b.shape[0]:
        raise ShapeError(
            f"curve: expected shape (*, K) = (*, {b.shape[0]}) (K = len(bank)), "
            f"got {tuple(curve.shape)}"
        )
    k = _check_neighbors(neighbors)
    if log_space and not bool((b > 0).all()):
        raise ValueError("bank: a log-space read-out needs a positive bank")
    coords = torch.log(b) if log_space else b
    idx = torch.argmax(curve, dim=-1)
    peak = torch.gather(curve, -1, idx.unsqueeze(-1)).squeeze(-1)
    mean, total = _weighted_mean_around(curve, coords, idx, k)
    value = torch.exp(mean) if log_space else mean
    good = (peak > 0) & (total > 0)
    value = torch.where(good, value, b[-1] if fill is None else float(fill))
    peak = torch.where(good, peak, 0.0)
    return Readout(value, peak)


def signed_tuning_readout(
    curve: Tensor, bank: Tensor, neighbors: int = 1, *, fill: float = 0.0
) -> Readout:
    """Read out a signed log bank (eq. 11): log ``|b|`` among same-sign neighbours.

    The argmax picks the winner; its window (``+-neighbors``, clipped at the bank's ends)
    keeps only entries of the winner's sign; the response-weighted mean of ``log|b|`` there is
    exponentiated and given the winner's sign (``PAPER.md`` §3 step 3).

    Args:
        curve: Non-negative tuning curves over the bank.
        bank: A signed bank without zeros, ascending (e.g. :func:`signed_log_bank`).
        neighbors: Neighbours on each side of the winner.
        fill: Value reported where a curve is all zero (its ``peak`` is then 0).

    Shape:
        - curve: ``(*, K)``
        - bank: ``(K,)``
        - Output: ``value`` and ``peak`` ``(*)``

    Example:
        >>> bank = torch.tensor([-4.0, -2.0, -1.0, 1.0, 2.0, 4.0])
        >>> signed_tuning_readout(torch.tensor([0.0, 0.0, 1.0, 1.0, 0.0, 0.0]), bank).value
        tensor(-1.)
    """
    if not isinstance(curve, Tensor):
        raise TypeError(f"curve: expected a torch.Tensor, got {type(curve)}")
    check_floating("curve", curve)
    b = _check_bank("bank", bank).to(dtype=curve.dtype, device=curve.device)
    if curve.dim() < 1 or curve.shape[-1] != b.shape[0]:
        raise ShapeError(
            f"curve: expected shape (*, K) = (*, {b.shape[0]}) (K = len(bank)), "
            f"got {tuple(curve.shape)}"
        )
    k = _check_neighbors(neighbors)
    if not bool((b != 0).all()):
        raise ValueError("bank: a signed log bank must not contain 0")
    positive = b > 0
    idx = torch.argmax(curve, dim=-1)
    peak = torch.gather(curve, -1, idx.unsqueeze(-1)).squeeze(-1)
    m = b.shape[0]
    nb = (idx.unsqueeze(-1) + torch.arange(-k, k + 1, device=curve.device)).clamp(0, m - 1)
    same = positive[nb] == positive[idx].unsqueeze(-1)
    mean, total = _weighted_mean_around(curve, torch.log(b.abs()), idx, k, same)
    sign = torch.where(positive[idx], 1.0, -1.0).to(curve.dtype)
    value = sign * torch.exp(mean)
    good = (peak > 0) & (total > 0)
    value = torch.where(good, value, float(fill))
    peak = torch.where(good, peak, 0.0)
    return Readout(value, peak)


def gaussian_readout(
    values: Tensor,
    bank: Tensor,
    sigma: float | Tensor,
    neighbors: int = 1,
    *,
    log_space: bool = False,
    fast: bool = True,
) -> Tensor:
    """Per-element read-out of each value's own tuning curve (the per-pixel ``|V|`` of eq. 10).

    Equivalent to ``tuning_readout(gaussian_tuning(values, bank, sigma), bank, neighbors)``
    (in log space when ``log_space``), evaluated stably: the argmax is taken on the log
    responses ``-(g(v) - g(b_k))^2 / (2 sigma^2)`` and the weights are normalised by the
    winner's response, so values far outside the bank still read out the nearest end instead
    of underflowing.

    ``fast=True`` (the default) never evaluates the whole bank: a Gaussian peaks at the bank
    entry nearest its input, so on a uniformly spaced bank (linear, or log-uniform with
    ``log_space``) the winner is the rounded position ``(g(v) - g(b_0)) / step`` up to one
    entry; only a window of ``2 * neighbors + 3`` entries around it is evaluated. It gives the
    same winner as the full evaluation and the same value up to rounding. ``fast=False`` is the
    full-evaluation reference (``(*, K)`` responses).

    Args:
        values: The inputs. With ``log_space``, values ``<= 0`` read exactly the bank's
            lower end (a zero ``|V|`` is below any positive bank) and ``+inf`` exactly the
            upper end. NaN inputs give NaN: mask them before.
        bank: The bank, ascending; uniformly spaced (in ``log`` when ``log_space``) for
            ``fast``.
        sigma: Tuning width (natural-log units when ``log_space``).
        neighbors: Neighbours on each side of the winner (``0``: plain argmax).
        log_space: Tune and average in log space.
        fast: Use the windowed evaluation (see above).

    Returns:
        The read-out values, in the bank's units.

    Raises:
        ValueError: ``fast`` with a bank that is not uniformly spaced.

    Shape:
        - values: ``(*)``
        - bank: ``(K,)``
        - Output: ``(*)``

    Example:
        >>> bank = log_bank(1e-5, 1e2, 245)
        >>> v = torch.tensor([0.0, 0.3, 0.5, 1e9], dtype=torch.float64)
        >>> gaussian_readout(v, bank, 1.0, log_space=True).tolist()  # bank-quantised
        [1e-05, 0.2988..., 0.5068..., 98.32...]
        >>> full = gaussian_readout(v, bank, 1.0, log_space=True, fast=False)
        >>> torch.allclose(full, gaussian_readout(v, bank, 1.0, log_space=True))
        True
    """
    if not isinstance(values, Tensor):
        raise TypeError(f"values: expected a torch.Tensor, got {type(values)}")
    check_floating("values", values)
    b = _check_bank("bank", bank).to(dtype=values.dtype, device=values.device)
    s = as_scalar("sigma", sigma, values)
    k = _check_neighbors(neighbors)
    if log_space:
        if not bool((b > 0).all()):
            raise ValueError("bank: a log-space read-out needs a positive bank")
        info = torch.finfo(values.dtype)
        u = torch.log(values.clamp(min=info.tiny, max=info.max))
        g = torch.log(b)
    else:
        u = values
        g = b
    n = g.shape[0]
    scale = 1.0 / (2 * s * s)
    # Far outside the bank the read-out is its end: bound u there so no square overflows.
    span = 1e3 * (g[-1] - g[0] + 1)
    u = u.clamp(g[0] - span, g[-1] + span)
    if not fast or n <= 2 * k + 3:
        logr = -((u.unsqueeze(-1) - g) ** 2) * scale
        idx = torch.argmax(logr, dim=-1)
        best = torch.gather(logr, -1, idx.unsqueeze(-1))
        mean, _ = _weighted_mean_around(exp_flush(logr - best), g, idx, k)
    else:
        step = (g[-1] - g[0]) / (n - 1)
        dev = (g.diff() - step).abs().max()
        if not bool(step > 0) or not bool(dev <= 1e-3 * step):
            raise ValueError(
                "bank: fast=True needs a uniformly spaced ascending bank "
                "(log-uniform with log_space=True); use fast=False"
            )
        half = k + 1
        # The bank padded with sentinels so far away that they never win and weigh ~1e-25
        # (tuned on `tuned`), with the end values as their coordinates (`coords`).
        far = 4 * span
        tuned = torch.cat([(g[0] - far).expand(half), g, (g[-1] + far).expand(half)])
        coords = torch.cat([g[0].expand(half), g, g[-1].expand(half)])
        centre = torch.round((u - g[0]) / step).clamp(0, n - 1).to(torch.long)
        if k == 1 and not u.requires_grad:
            mean = _readout_window_planes(u, centre, tuned, coords, scale, half)
            return _log_readout_ends(mean, values, b) if log_space else mean
        # Padded positions centre + j hold bank entries centre - half + j, j = 0 .. 2 half.
        win = centre.unsqueeze(-1) + torch.arange(2 * half + 1, device=values.device)
        logr = -((u.unsqueeze(-1) - tuned[win]) ** 2) * scale
        # The true winner is within one entry of the rounded position: the window's middle 3.
        idx = torch.argmax(logr[..., k : k + 3], dim=-1) + k
        best = torch.gather(logr, -1, idx.unsqueeze(-1))
        nb = idx.unsqueeze(-1) + torch.arange(-k, k + 1, device=values.device)
        # Weights relative to the winner's (1); clamping below ~1e-25 changes nothing.
        w = torch.exp((torch.gather(logr, -1, nb) - best).clamp(min=exp_floor(logr.dtype)))
        mean = (w * coords[torch.gather(win, -1, nb)]).sum(-1) / w.sum(-1)
    if not log_space:
        return mean
    return _log_readout_ends(mean, values, b)


def _log_readout_ends(mean: Tensor, values: Tensor, b: Tensor) -> Tensor:
    """``exp(mean)``; the limits v -> 0 and v -> inf read exactly the bank's ends."""
    out = torch.exp(mean)
    out = torch.where(values <= 0, b[0], out)
    return torch.where(torch.isposinf(values), b[-1], out)


def _readout_window_planes(
    u: Tensor, centre: Tensor, tuned: Tensor, coords: Tensor, scale: Tensor, half: int
) -> Tensor:
    """The windowed read-out of :func:`gaussian_readout` for ``neighbors = 1``, by planes.

    The same arithmetic as the general window (log responses against the padded bank, the
    winner among the middle three entries, weights relative to the winner's), with each
    window entry a separate ``(*)`` tensor instead of a trailing dimension of 5, whose
    gathers, arg-max and sums are slow. Where the winner is the middle entry (nearly every
    value) its neighbours are the window's entries 1 and 3; the few others take the general
    window. ``half`` is 2 (padded position ``centre + 2`` holds bank entry ``centre``).
    """
    c = centre.reshape(-1)
    uf = u.reshape(-1)
    floor = exp_floor(u.dtype)

    def logr(pos: Tensor) -> Tensor:
        return -((uf - tuned.index_select(0, pos)) ** 2) * scale

    lm, l0, lp = logr(c + (half - 1)), logr(c + half), logr(c + (half + 1))
    wl = torch.exp((lm - l0).clamp_(min=floor))
    wr = torch.exp((lp - l0).clamp_(min=floor))
    num = wl * coords.index_select(0, c + (half - 1)) + coords.index_select(0, c + half)
    mean = (num + wr * coords.index_select(0, c + (half + 1))) / ((wl + 1.0) + wr)
    middle = (l0 > lm) & (l0 >= lp)  # first maximum of the middle three is the middle one
    if not bool(middle.all()):
        other = (~middle).nonzero().squeeze(1)
        win = c.index_select(0, other).unsqueeze(-1) + torch.arange(2 * half + 1, device=u.device)
        lr = -((uf.index_select(0, other).unsqueeze(-1) - tuned[win]) ** 2) * scale
        idx = torch.argmax(lr[..., 1:4], dim=-1) + 1
        best = torch.gather(lr, -1, idx.unsqueeze(-1))
        nb = idx.unsqueeze(-1) + torch.arange(-1, 2, device=u.device)
        w = torch.exp((torch.gather(lr, -1, nb) - best).clamp(min=floor))
        mo = (w * coords[torch.gather(win, -1, nb)]).sum(-1) / w.sum(-1)
        mean = mean.index_copy(0, other, mo)
    return mean.view_as(u)


# --------------------------------------------------------------------------------------------
# Module twins


class GaussianTuning(nn.Module):
    """Module twin of :func:`gaussian_tuning`: a fixed bank and width as buffers.

    Args:
        bank: The bank ``b_k``, ascending (copied into a float64 buffer).
        sigma: Tuning width (natural-log units when ``log_space``).
        log_space: Tune in log space.

    Shape:
        - Input: ``(*)``
        - Output: ``(*, K)``

    Example:
        >>> m = GaussianTuning(log_bank(1, 100, 99), 0.1, log_space=True)
        >>> m(torch.rand(2, 7) * 50 + 1).shape
        torch.Size([2, 7, 99])
    """

    bank: Tensor
    sigma: Tensor

    def __init__(self, bank: Tensor, sigma: float, *, log_space: bool = False) -> None:
        super().__init__()
        b = _check_bank("bank", bank).detach().to(torch.float64)
        if log_space and not bool((b > 0).all()):
            raise ValueError("bank: a log-space tuning needs a positive bank")
        self.register_buffer("bank", b.clone(), persistent=False)
        self.register_buffer(
            "sigma",
            torch.tensor(check_positive("sigma", sigma), dtype=torch.float64),
            persistent=False,
        )
        self.log_space = log_space

    def forward(self, values: Tensor) -> Tensor:
        return gaussian_tuning(values, self.bank, self.sigma, log_space=self.log_space)

    def extra_repr(self) -> str:
        return f"K={self.bank.numel()}, sigma={float(self.sigma):g}, log_space={self.log_space}"


class TuningCurve(GaussianTuning):
    """Module twin of :func:`tuning_curve`: responses averaged over the last input dimension.

    Shape:
        - values: ``(*, N)``; mask: ``(*, N)`` bool or ``None``
        - Output: ``(*, K)``

    Example:
        >>> m = TuningCurve(log_bank(1, 100, 99), 0.1, log_space=True)
        >>> m(torch.full((2, 3, 40), 20.0)).shape
        torch.Size([2, 3, 99])
    """

    def forward(self, values: Tensor, mask: Tensor | None = None) -> Tensor:
        return tuning_curve(values, self.bank, self.sigma, mask, log_space=self.log_space)


class TuningReadout(nn.Module):
    """Module twin of :func:`tuning_readout` (and, with ``signed``, :func:`signed_tuning_readout`).

    Args:
        bank: The bank, ascending.
        neighbors: Neighbours on each side of the winner.
        log_space: Average in log space (ignored when ``signed``, which always is).
        signed: Read a signed log bank out (eq. 11).
        fill: Value for all-zero curves; ``None``: ``bank[-1]`` (``0.0`` when ``signed``).

    Shape:
        - Input: ``(*, K)``
        - Output: :class:`Readout` of ``(*)`` tensors

    Example:
        >>> m = TuningReadout(torch.tensor([1.0, 2.0, 3.0]))
        >>> m(torch.tensor([[0.2, 1.0, 0.2]])).value
        tensor([2.])
    """

    bank: Tensor

    def __init__(
        self,
        bank: Tensor,
        neighbors: int = 1,
        *,
        log_space: bool = False,
        signed: bool = False,
        fill: float | None = None,
    ) -> None:
        super().__init__()
        b = _check_bank("bank", bank).detach().to(torch.float64)
        self.register_buffer("bank", b.clone(), persistent=False)
        self.neighbors = _check_neighbors(neighbors)
        self.log_space = log_space
        self.signed = signed
        self.fill = fill
        if signed and not bool((b != 0).all()):
            raise ValueError("bank: a signed log bank must not contain 0")
        if log_space and not signed and not bool((b > 0).all()):
            raise ValueError("bank: a log-space read-out needs a positive bank")

    def forward(self, curve: Tensor) -> Readout:
        if self.signed:
            fill = 0.0 if self.fill is None else self.fill
            return signed_tuning_readout(curve, self.bank, self.neighbors, fill=fill)
        return tuning_readout(
            curve, self.bank, self.neighbors, log_space=self.log_space, fill=self.fill
        )


class GaussianReadout(nn.Module):
    """Module twin of :func:`gaussian_readout` (per-element tuning and read-out).

    Args:
        bank: The bank, ascending (uniformly spaced for ``fast``; checked here).
        sigma: Tuning width.
        neighbors: Neighbours on each side of the winner.
        log_space: Tune and average in log space.
        fast: Windowed evaluation (see :func:`gaussian_readout`).

    Shape:
        - Input: ``(*)``
        - Output: ``(*)``

    Example:
        >>> m = GaussianReadout(log_bank(1e-5, 1e2, 245), 1.0, log_space=True)
        >>> m(torch.tensor([0.5])).shape
        torch.Size([1])
    """

    bank: Tensor
    sigma: Tensor

    def __init__(
        self,
        bank: Tensor,
        sigma: float,
        neighbors: int = 1,
        *,
        log_space: bool = False,
        fast: bool = True,
    ) -> None:
        super().__init__()
        b = _check_bank("bank", bank).detach().to(torch.float64)
        self.register_buffer("bank", b.clone(), persistent=False)
        self.register_buffer(
            "sigma",
            torch.tensor(check_positive("sigma", sigma), dtype=torch.float64),
            persistent=False,
        )
        self.neighbors = _check_neighbors(neighbors)
        self.log_space = log_space
        self.fast = fast
        # Validate the bank once (raises for log banks with non-positive entries, and for a
        # non-uniform bank with fast=True).
        gaussian_readout(b[:1], b, self.sigma, self.neighbors, log_space=log_space, fast=fast)

    def forward(self, values: Tensor) -> Tensor:
        return gaussian_readout(
            values,
            self.bank,
            self.sigma,
            self.neighbors,
            log_space=self.log_space,
            fast=self.fast,
        )
