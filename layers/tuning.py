"""Gaussian tuning over a fixed bank, and the read-out of every template model.

``r_k = exp(-(g(v) - g(b_k))^2 / (2 sigma^2))`` with ``g`` the identity, or the log for log
banks (paper §2.4). **Read-out**: the argmax (ties: the first), then the response-weighted
mean of the bank values at it and its ``neighbors`` on each side (in log space for log
banks); the signed bank of eq. 11 is averaged in ``log|b|`` over same-sign neighbours. Each
public function checks its arguments and calls an unchecked kernel, which the pipelines
call directly. Pure torch, batched, differentiable in the responses, NaN-free when masked.

The arguments the functions share: ``bank`` the bank ``b_k`` ``(K,)``, ascending; ``sigma``
the tuning width, a positive number or scalar tensor (natural-log units when ``log_space``);
``neighbors`` the read-out's neighbours on each side of the winner (``0``: plain argmax);
``log_space`` tune and average in log space (values that are not positive and finite then
respond 0). Tensors must be float32 or float64 (:class:`layers.checks.DTypeError`,
``InputTypeError``, ``ShapeError``); a bad number raises :class:`layers.checks.InputError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

from layers import checks
from layers.checks import ConfigError, InputError, ShapeError

__all__ = [
    "SPACINGS", "Bank", "GaussianReadout", "GaussianTuning", "Readout", "TuningCurve",
    "TuningReadout", "gaussian_readout", "gaussian_tuning", "linear_bank", "log_bank",
    "signed_log_bank", "signed_tuning_readout", "tuning_curve", "tuning_readout", "window_curve",
]  # fmt: skip


def _bank_values(lo: float, hi: float, n: int, log: bool, dtype: torch.dtype,
                 device: torch.device | str | None) -> Tensor:  # fmt: skip
    checks.check_int("n", n, minimum=1)
    for name, v in (("lo", lo), ("hi", hi)):
        checks.check_number(name, v)
        if log and v <= 0:
            raise InputError(f"{name}: a log-spaced bank needs positive bounds, got {v!r}")
    if not hi > lo and not (n == 1 and hi == lo):
        raise InputError(f"hi: expected hi > lo, got lo={lo!r}, hi={hi!r}")
    if not log:
        return torch.linspace(lo, hi, n, dtype=dtype, device=device)
    bank = torch.exp(torch.linspace(math.log(lo), math.log(hi), n, dtype=torch.float64,
                                    device=device))  # fmt: skip
    bank[0], bank[-1] = lo, hi  # the ends exactly: "far" reads exactly ``hi``
    return bank.to(dtype)


def linear_bank(lo: float, hi: float, n: int, *, dtype: torch.dtype = torch.float64,
                device: torch.device | str | None = None) -> Tensor:  # fmt: skip
    """Linearly spaced bank ``linspace(lo, hi, n)``, shape ``(n,)`` (eq. 9's yaw rates).

    Raises:
        InputError: ``n < 1``, bounds not finite, or ``hi <= lo``.

    Example:
        >>> linear_bank(-100, 100, 101)[[0, 50, 65, 100]].tolist()
        [-100.0, 0.0, 30.0, 100.0]
    """
    return _bank_values(lo, hi, n, False, dtype, device)


def log_bank(lo: float, hi: float, n: int, *, dtype: torch.dtype = torch.float64,
             device: torch.device | str | None = None) -> Tensor:  # fmt: skip
    """Log-spaced bank ``exp(linspace(log lo, log hi, n))``, shape ``(n,)``, its ends exactly
    ``lo`` and ``hi``; errors as :func:`linear_bank`, and bounds must be positive."""
    return _bank_values(lo, hi, n, True, dtype, device)


def signed_log_bank(lo: float, hi: float, n: int, *, dtype: torch.dtype = torch.float64,
                    device: torch.device | str | None = None) -> Tensor:  # fmt: skip
    """Signed log bank of eq. 11, ascending, shape ``(2 n,)``: ``-log_bank(lo, hi, n)``
    reversed, then ``+log_bank(lo, hi, n)`` (the speeds: ``signed_log_bank(1e-2, 1e2, 90)``)."""
    pos = log_bank(lo, hi, n, dtype=dtype, device=device)
    return torch.cat([-pos.flip(0), pos])


#: The spacings of a :class:`Bank` and the function that builds each (``count`` entries).
SPACINGS = {
    "linear": lambda b, **kw: linear_bank(b.low, b.high, b.count, **kw),
    "log": lambda b, **kw: log_bank(b.low, b.high, b.count, **kw),
    "signed_log": lambda b, **kw: signed_log_bank(b.low, b.high, b.count // 2, **kw),
}


@dataclass(frozen=True)
class Bank:
    """A fixed bank of ``count`` ascending values, in the unit of the field that holds it.

    ``spacing``: ``"linear"`` (:func:`linear_bank`), ``"log"`` (:func:`log_bank`) or
    ``"signed_log"`` (:func:`signed_log_bank`: ``count / 2`` magnitudes in ``[low, high]``
    of each sign). A bad value raises :class:`ConfigError` naming the field."""

    low: float
    """Lowest value (the smallest magnitude for ``signed_log``)."""
    high: float
    """Highest value (the largest magnitude for ``signed_log``)."""
    count: int
    """Number of entries (both signs together for ``signed_log``: even)."""
    spacing: str = "log"
    """``linear``, ``log`` or ``signed_log``."""

    def __post_init__(self) -> None:
        try:
            checks.check_choice("spacing", self.spacing, tuple(SPACINGS))
            checks.check_int("count", self.count, minimum=2)
            checks.check_number("low", self.low)
            checks.check_number("high", self.high)
            if self.spacing == "signed_log" and self.count % 2:
                raise InputError(f"count: a signed_log bank needs an even count, got {self.count}")
            if self.spacing != "linear" and not self.low > 0:
                raise InputError(f"low: a {self.spacing} bank needs low > 0, got {self.low!r}")
            if not self.high > self.low:
                raise InputError(f"high: expected high > low, got {self.low!r}, {self.high!r}")
        except InputError as err:
            raise ConfigError(str(err)) from None

    def values(
        self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
    ) -> Tensor:
        """The ``(count,)`` bank values."""
        return SPACINGS[self.spacing](self, dtype=dtype, device=device)


def check_bank(name: str, bank: object) -> Tensor:
    """``bank`` after checking that it is a floating ``(K,)`` tensor with ``K >= 1``."""
    b = checks.check_shape(name, bank, ("K",))
    checks.check_floating(name, b)
    if b.numel() < 1:
        raise ShapeError(f"{name}: expected shape (K,) with K >= 1, got {tuple(b.shape)}")
    return b


def _positive_bank(b: Tensor, what: str, log_space: bool = True) -> None:
    if log_space and not bool((b > 0).all()):
        raise InputError(f"bank: {what} needs a positive bank")


def exp_floor(dtype: torch.dtype) -> float:
    """The exponent below which tunings are clamped or flushed: ``log(finfo.tiny) + 30``.

    ``exp`` of it (``1.3e-25`` in float32, ``2.4e-295`` in float64) is far below any response
    that matters and far enough above the subnormal range (where CPUs take a slow path) that
    weighting it by ``1 / N`` stays normal.
    """
    return math.log(torch.finfo(dtype).tiny) + 30.0


def inverse_width(sigma: float | Tensor) -> float | Tensor:
    """``1 / (2 sigma^2)``, the factor of every tuning's exponent, computed once where a
    model's banks are built (:func:`bank_plan`)."""
    return 1.0 / (2 * sigma * sigma)


def exp_flush(exponent: Tensor) -> Tensor:
    """``exp(exponent)``, results below ``exp(exp_floor)`` flushed to exactly 0."""
    floor = exp_floor(exponent.dtype)
    r = torch.exp(exponent.clamp(min=floor))
    return torch.where(exponent > floor, r, 0.0)


def log_gaussian(z: Tensor, scale: float | Tensor, *, divide: bool = False) -> Tensor:
    """The exponent of the Gaussian tuning of a difference ``z``: ``-z^2 scale``.

    ``scale`` is :func:`inverse_width` of the width; with ``divide`` it is ``2 sigma^2`` and
    divides (the rounding of eqs. 4–7 and :func:`gaussian_tuning`). Where autograd tracks
    neither argument ``z`` is overwritten in place: pass a fresh tensor.
    """
    grad = z.requires_grad or (isinstance(scale, Tensor) and scale.requires_grad)
    sq = z * z if grad else z.square_()
    if divide:
        return -sq / scale if grad else sq.neg_().div_(scale)
    return -sq * scale if grad else sq.mul_(-scale)


def gaussian(
    z: Tensor, scale: float | Tensor, *, flush: bool = False, divide: bool = False
) -> Tensor:
    """The Gaussian tuning of every model, ``exp(log_gaussian(z, scale))``, the exponent
    clamped at :func:`exp_floor` (with ``flush``: such responses are exactly 0; otherwise
    averaging callers drop them, :func:`drop_floor`). ``z`` may be overwritten in place.

    Example:
        >>> gaussian(torch.tensor([0.0, 1.0, 1e3]), 0.5)
        tensor([1.0000e+00, 6.0653e-01, 1.2...e-25])
    """
    e = log_gaussian(z, scale, divide=divide)
    if flush:
        return exp_flush(e)
    floor = exp_floor(e.dtype)
    return torch.exp(e.clamp(min=floor)) if e.requires_grad else e.clamp_(min=floor).exp_()


def drop_floor(curve: Tensor) -> Tensor:
    """Zero the entries of an averaged curve (weights summing to at most 1) that hold only
    floor-level responses, so that a curve without a real response is 0."""
    return torch.where(curve > 2 * math.exp(exp_floor(curve.dtype)), curve, 0.0)


def tuning_inputs(values: Tensor, mask: Tensor, log_space: bool) -> tuple[Tensor, Tensor]:
    """``(u, ok)``: ``g(values)`` (0, or log 1, where not ``mask & ok``) and the samples that
    can respond (finite, and positive for ``log_space``)."""
    if log_space:
        ok = torch.isfinite(values) & (values > 0)
        return torch.log(torch.where(mask & ok, values, 1.0)), ok
    ok = torch.isfinite(values)
    return torch.where(mask & ok, values, 0.0), ok


def coordinates(bank: Tensor, log_space: bool) -> Tensor:
    """The tuning coordinates of a bank: ``log bank`` when ``log_space``, else the values."""
    return torch.log(bank) if log_space else bank


def gaussian_tuning(
    values: Tensor, bank: Tensor, sigma: float | Tensor, *, log_space: bool = False
) -> Tensor:
    """Responses of every value to every bank entry (eqs. 8–12), in ``[0, 1]``:
    ``r[..., k] = exp(-(g(values) - g(bank[k]))^2 / (2 sigma^2))``, ``g = log`` in log space.

    Shape:
        - values: ``(*)``; bank: ``(K,)``; output: ``(*, K)``"""
    v = checks.check_floating("values", checks.check_tensor("values", values))
    b = check_bank("bank", bank).to(dtype=v.dtype, device=v.device)
    s = checks.as_scalar("sigma", sigma, v)
    u, ok = tuning_inputs(v, torch.ones_like(v, dtype=torch.bool), log_space)
    r = gaussian(u.unsqueeze(-1) - coordinates(b, log_space), 2 * s * s, flush=True, divide=True)
    return torch.where(ok.unsqueeze(-1), r, 0.0)


def averaged_curve(u: Tensor, w: Tensor, g: Tensor, scale: Tensor | float) -> Tensor:
    """``sum_n w[..., n] exp(-scale (u[..., n] - g_k)^2)`` ``(*, K)`` of ``u, w`` ``(*, N)``,
    floor dropped. A product and a sum, not a matmul: BLAS picks kernels by batch size,
    which would make a frame's result depend on its batch."""
    r = gaussian(u.unsqueeze(-1) - g, scale)  # (*, N, K)
    return drop_floor((r * w.unsqueeze(-1)).sum(-2))


def sample_weights(mask: Tensor, ok: Tensor, dtype: torch.dtype) -> Tensor:
    """``mask / count`` where the sample can respond, 0 elsewhere; a masked sample that cannot
    respond still counts in ``count``."""
    w = mask.to(dtype)
    count = w.sum(-1, keepdim=True)
    return torch.where(ok, w, 0.0) / count.clamp(min=1)


def tuning_curve(
    values: Tensor, bank: Tensor, sigma: float | Tensor, mask: Tensor | None = None, *,
    log_space: bool = False,
) -> Tensor:  # fmt: skip
    """The mean of :func:`gaussian_tuning` over the last dimension's (masked) samples.

    ``curve[..., k] = sum_n m_n r[..., n, k] / sum_n m_n``; a row without samples is a zero
    curve (read out as its fill value, confidence 0). ``mask``: the samples that count
    (all if ``None``); masked-out samples may hold NaN.

    Shape:
        - values, mask (bool): ``(*, N)``; output: ``(*, K)``

    Example:
        >>> v = torch.tensor([[10.0, 10.0, float("nan")]])
        >>> m = torch.tensor([[True, True, False]])
        >>> c = tuning_curve(v, log_bank(1, 100, 5), 0.1, m, log_space=True)
        >>> c.shape, float(c[0, 2]), float(c[0, 0]) < 1e-10
        (torch.Size([1, 5]), 1.0, True)
    """
    checks.check_floating("values", checks.check_tensor("values", values))
    if values.dim() < 1:
        raise ShapeError(f"values: expected shape (*, N), got {tuple(values.shape)}")
    if mask is None:
        m = torch.ones(values.shape, dtype=torch.bool, device=values.device)
    else:
        m = checks.check_bool_mask("mask", mask, "values", values.shape, ("*", "N"))
    b = check_bank("bank", bank).to(dtype=values.dtype, device=values.device)
    s = checks.as_scalar("sigma", sigma, values)
    u, ok = tuning_inputs(values, m, log_space)
    w = sample_weights(m, ok, values.dtype)
    return averaged_curve(u, w, coordinates(b, log_space), inverse_width(s))


def window_curve(
    u: Tensor, w: Tensor, rows: Tensor, n_rows: int, coords: Tensor, step: float | None,
    scale: Tensor | float, margin: int,
) -> Tensor:  # fmt: skip
    """The averaged curves ``curve[r, k] = sum_p w_p exp(-scale (u_p - coords_k)^2)`` over the
    samples ``p`` of each row ``r``, evaluated only on the bank window their read-out needs.

    A sum of equal-width Gaussians rises below its smallest centre and falls above its
    largest, so its argmax lies between the entries bracketing ``[min u, max u]``; with
    ``margin`` entries more on each side every entry a read-out looks at is evaluated, the
    others are 0. ``step``: the coordinates' uniform spacing (``None``: the whole bank).
    Samples are summed in order (``index_add``), so an entry does not depend on the window.
    Floor-level entries are not dropped here.

    Shape:
        - u, w, rows: ``(P,)`` (``rows`` long, in ``[0, n_rows)``); coords: ``(K,)``
        - output: ``(n_rows, K)``
    """
    nk = coords.shape[0]
    dt, dev = u.dtype, u.device
    if step is None or u.numel() == 0:
        g = gaussian(u.unsqueeze(-1) - coords, scale)
        g = g * w.unsqueeze(-1) if g.requires_grad else g.mul_(w.unsqueeze(-1))
        return torch.zeros(n_rows, nk, dtype=dt, device=dev).index_add(0, rows, g)
    live = w > 0
    umin, umax = (torch.full((n_rows,), v, dtype=dt, device=dev) for v in (math.inf, -math.inf))
    umin = umin.scatter_reduce_(0, rows, torch.where(live, u, math.inf), "amin")
    umax = umax.scatter_reduce_(0, rows, torch.where(live, u, -math.inf), "amax")
    has = umin <= umax
    lo = torch.where(has, (umin - coords[0]) / step, 0.0).clamp_(-1e6, 1e6)
    hi = torch.where(has, (umax - coords[0]) / step, 0.0).clamp_(-1e6, 1e6)
    # the bracket clamped into the bank, then widened by the margin (inputs beyond an end
    # read that end, and its read-out neighbours must be in the window too)
    j_lo = (torch.floor(lo).clamp_(0, nk - 1) - margin).clamp_(min=0).long()
    j_hi = (torch.ceil(hi).clamp_(0, nk - 1) + margin).clamp_(max=nk - 1).long()
    width = int((j_hi - j_lo).max()) + 1
    start = j_lo.clamp(max=nk - width)
    cols = start.unsqueeze(-1) + torch.arange(width, device=dev)  # (n_rows, width)
    g = gaussian(u.unsqueeze(-1) - coords[cols.index_select(0, rows)], scale)
    acc = torch.zeros(n_rows, width, dtype=dt, device=dev)
    acc = acc.index_add_(0, rows, g.mul_(w.unsqueeze(-1)))
    return torch.zeros(n_rows, nk, dtype=dt, device=dev).scatter_(1, cols, acc)


class Readout(NamedTuple):
    """A read-out of tuning curves.

    Attributes:
        value: The read-out, in the bank's units; the fill value where the curve is all zero.
        peak: The curve's maximum (the winner's response; 0 for an all-zero curve): the
            estimate's confidence.
    """

    value: Tensor
    peak: Tensor


def _weighted_mean_around(
    weights: Tensor, coords: Tensor, idx: Tensor, neighbors: int, allowed: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """``(mean, total)``: the ``weights``-weighted mean of ``coords`` (``(M,)`` or like
    ``weights`` ``(*, M)``) at ``idx`` and its ``+-neighbors`` (and ``allowed``), and the
    sum of the weights (the mean is 0, not NaN, without weight)."""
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


def _argmax_peak(curve: Tensor) -> tuple[Tensor, Tensor]:
    idx = torch.argmax(curve, dim=-1)
    return idx, torch.gather(curve, -1, idx.unsqueeze(-1)).squeeze(-1)


def readout(
    curve: Tensor, coords: Tensor, neighbors: int, log_space: bool, fill: float | Tensor
) -> Readout:
    """:func:`tuning_readout` on trusted inputs: ``coords`` is ``log bank`` when ``log_space``."""
    idx, peak = _argmax_peak(curve)
    mean, total = _weighted_mean_around(curve, coords, idx, neighbors)
    value = torch.exp(mean) if log_space else mean
    good = (peak > 0) & (total > 0)
    return Readout(torch.where(good, value, fill), torch.where(good, peak, 0.0))


def signed_readout(
    curve: Tensor, positive: Tensor, log_abs: Tensor, neighbors: int, fill: float
) -> Readout:
    """:func:`signed_tuning_readout` on trusted inputs (``positive = bank > 0``,
    ``log_abs = log|bank|``)."""
    m = curve.shape[-1]
    idx, peak = _argmax_peak(curve)
    offsets = torch.arange(-neighbors, neighbors + 1, device=curve.device)
    nb = (idx.unsqueeze(-1) + offsets).clamp(0, m - 1)
    same = positive[nb] == positive[idx].unsqueeze(-1)
    mean, total = _weighted_mean_around(curve, log_abs, idx, neighbors, same)
    sign = torch.where(positive[idx], 1.0, -1.0).to(curve.dtype)
    good = (peak > 0) & (total > 0)
    return Readout(torch.where(good, sign * torch.exp(mean), fill), torch.where(good, peak, 0.0))


def _check_curve(curve: object, bank: object, neighbors: object) -> tuple[Tensor, Tensor, int]:
    c = checks.check_floating("curve", checks.check_tensor("curve", curve))
    b = check_bank("bank", bank).to(dtype=c.dtype, device=c.device)
    if c.dim() < 1 or c.shape[-1] != b.shape[0]:
        raise ShapeError(
            f"curve: expected shape (*, K) = (*, {b.shape[0]}) (K = len(bank)), "
            f"got {tuple(c.shape)}"
        )
    return c, b, checks.check_int("neighbors", neighbors)


def tuning_readout(
    curve: Tensor, bank: Tensor, neighbors: int = 1, *, log_space: bool = False,
    fill: float | None = None,
) -> Readout:  # fmt: skip
    """Read tuning curves out: the argmax, then the response-weighted mean of it and its
    ``neighbors`` on each side (clipped at the ends; over ``log bank`` when ``log_space``).

    ``fill``: the value where a curve is all zero (its ``peak`` is then 0); ``None``: the
    bank's upper end, "far" for the distance banks.

    Shape:
        - curve: ``(*, K)``; bank: ``(K,)``; output: :class:`Readout` of ``(*)`` tensors

    Example:
        >>> bank = torch.tensor([1.0, 2.0, 3.0, 4.0])
        >>> tuning_readout(torch.tensor([0.0, 0.5, 1.0, 0.5]), bank).value
        tensor(3.)
        >>> tuning_readout(torch.zeros(4), bank, fill=0.0)
        Readout(value=tensor(0.), peak=tensor(0.))
    """
    c, b, k = _check_curve(curve, bank, neighbors)
    _positive_bank(b, "a log-space read-out", log_space)
    return readout(c, coordinates(b, log_space), k, log_space, b[-1] if fill is None else fill)


def signed_tuning_readout(
    curve: Tensor, bank: Tensor, neighbors: int = 1, *, fill: float = 0.0
) -> Readout:
    """Read out a signed log bank (eq. 11): as :func:`tuning_readout`, the window keeping
    only entries of the winner's sign, averaged in ``log|b|``, with the winner's sign.
    ``bank``: a signed bank without zeros (:func:`signed_log_bank`)."""
    c, b, k = _check_curve(curve, bank, neighbors)
    _nonzero_bank(b)
    return signed_readout(c, b > 0, torch.log(b.abs()), k, float(fill))


def _nonzero_bank(b: Tensor) -> None:
    if not bool((b != 0).all()):
        raise InputError("bank: a signed log bank must not contain 0")


def uniform_step(coords: Tensor, rtol: float = 1e-3) -> float | None:
    """The spacing of uniformly spaced ascending coordinates, ``None`` if they are not."""
    n = coords.shape[0]
    if n < 2 or coords.is_meta:
        return None
    step = float((coords[-1] - coords[0]) / (n - 1))
    dev = float((coords.diff() - step).abs().max())
    return step if step > 0 and dev <= rtol * step else None


def _readout_full(u: Tensor, g: Tensor, scale: Tensor | float, neighbors: int) -> Tensor:
    """The per-element read-out's mean coordinate, every bank entry evaluated (reference)."""
    logr = log_gaussian(u.unsqueeze(-1) - g, scale)
    idx = torch.argmax(logr, dim=-1)
    best = torch.gather(logr, -1, idx.unsqueeze(-1))
    mean, _ = _weighted_mean_around(exp_flush(logr - best), g, idx, neighbors)
    return mean


class Window(NamedTuple):
    """A uniform bank padded for the windowed read-out (:func:`bank_window`)."""

    g0: Tensor  # first coordinate
    step: float  # spacing
    n: int  # bank size
    tuned: Tensor  # the coordinates padded with far sentinels (never win, weigh ~1e-25)
    coords: Tensor  # the coordinates padded with the end values


def bank_window(g: Tensor, step: float, neighbors: int) -> Window:
    """The :class:`Window` of uniform coordinates ``g`` with spacing ``step``."""
    half = neighbors + 1
    span = 1e3 * (g[-1] - g[0] + 1)
    far = 4 * span
    tuned = torch.cat([(g[0] - far).expand(half), g, (g[-1] + far).expand(half)])
    coords = torch.cat([g[0].expand(half), g, g[-1].expand(half)])
    return Window(g[0], step, g.shape[0], tuned, coords)


def _readout_window(u: Tensor, win: Window, scale: Tensor | float, neighbors: int) -> Tensor:
    """The per-element read-out's mean coordinate on a uniform bank: the winner is the
    rounded position ``(u - g_0) / step`` up to one entry, so only ``2 neighbors + 3``
    entries around it are evaluated (the full evaluation's winner, its value to rounding)."""
    k = neighbors
    half = k + 1
    centre = torch.round((u - win.g0) / win.step).clamp(0, win.n - 1).to(torch.long)
    if k == 1 and not u.requires_grad and u.device.type == "cpu":  # (it reads a flag back)
        return _readout_window_planes(u, centre, win.tuned, win.coords, scale, half)
    # Padded positions centre + j hold bank entries centre - half + j, j = 0 .. 2 half.
    idx_win = centre.unsqueeze(-1) + torch.arange(2 * half + 1, device=u.device)
    logr = log_gaussian(u.unsqueeze(-1) - win.tuned[idx_win], scale)
    # The true winner is within one entry of the rounded position: the window's middle 3.
    idx = torch.argmax(logr[..., k : k + 3], dim=-1) + k
    best = torch.gather(logr, -1, idx.unsqueeze(-1))
    nb = idx.unsqueeze(-1) + torch.arange(-k, k + 1, device=u.device)
    # Weights relative to the winner's (1); clamping below ~1e-25 changes nothing.
    w = torch.exp((torch.gather(logr, -1, nb) - best).clamp(min=exp_floor(logr.dtype)))
    return (w * win.coords[torch.gather(idx_win, -1, nb)]).sum(-1) / w.sum(-1)


def _readout_window_planes(
    u: Tensor, centre: Tensor, tuned: Tensor, coords: Tensor, scale: Tensor | float, half: int
) -> Tensor:
    """:func:`_readout_window` for ``neighbors = 1`` (``half = 2``) by planes: each window
    entry a ``(*)`` tensor, not a trailing dimension of 5 (slow gathers and sums). Where the
    middle entry wins (nearly always) its neighbours are entries 1 and 3; the others take
    the general window."""
    c = centre.reshape(-1)
    uf = u.reshape(-1)
    floor = exp_floor(u.dtype)

    def logr(pos: Tensor) -> Tensor:
        return log_gaussian(uf - tuned.index_select(0, pos), scale)

    lm, l0, lp = logr(c + (half - 1)), logr(c + half), logr(c + (half + 1))
    wl = torch.exp((lm - l0).clamp_(min=floor))
    wr = torch.exp((lp - l0).clamp_(min=floor))
    num = wl * coords.index_select(0, c + (half - 1)) + coords.index_select(0, c + half)
    mean = (num + wr * coords.index_select(0, c + (half + 1))) / ((wl + 1.0) + wr)
    middle = (l0 > lm) & (l0 >= lp)  # first maximum of the middle three is the middle one
    if not bool(middle.all()):
        other = (~middle).nonzero().squeeze(1)
        win = c.index_select(0, other).unsqueeze(-1) + torch.arange(2 * half + 1, device=u.device)
        lr = log_gaussian(uf.index_select(0, other).unsqueeze(-1) - tuned[win], scale)
        idx = torch.argmax(lr[..., 1:4], dim=-1) + 1
        best = torch.gather(lr, -1, idx.unsqueeze(-1))
        nb = idx.unsqueeze(-1) + torch.arange(-1, 2, device=u.device)
        w = torch.exp((torch.gather(lr, -1, nb) - best).clamp(min=floor))
        mo = (w * coords[torch.gather(win, -1, nb)]).sum(-1) / w.sum(-1)
        mean = mean.index_copy(0, other, mo)
    return mean.view_as(u)


def per_element_readout(values: Tensor, plan: BankPlan, log_space: bool) -> Tensor:
    """:func:`gaussian_readout` on trusted inputs, the bank a :class:`BankPlan` (evaluated in
    full where its ``window`` is ``None``)."""
    g, bank, scale = plan.coords, plan.bank, plan.scale
    neighbors, window = plan.neighbors, plan.window
    if log_space:
        info = torch.finfo(values.dtype)
        u = torch.log(values.clamp(min=info.tiny, max=info.max))
    else:
        u = values
    # Far outside the bank the read-out is its end: bound u there so no square overflows.
    span = 1e3 * (g[-1] - g[0] + 1)
    u = u.clamp(g[0] - span, g[-1] + span)
    if window is None or g.shape[0] <= 2 * neighbors + 3:
        mean = _readout_full(u, g, scale, neighbors)
    else:
        mean = _readout_window(u, window, scale, neighbors)
    if not log_space:
        return mean
    # exp(mean); the limits v -> 0 and v -> inf read exactly the bank's ends
    out = torch.exp(mean)
    out = torch.where(values <= 0, bank[0], out)
    return torch.where(torch.isposinf(values), bank[-1], out)


def gaussian_readout(
    values: Tensor, bank: Tensor, sigma: float | Tensor, neighbors: int = 1, *,
    log_space: bool = False,
) -> Tensor:  # fmt: skip
    """Per-element read-out of each value's own tuning curve (eq. 10's per-pixel ``|V|``).

    ``tuning_readout(gaussian_tuning(values, bank, sigma), bank, neighbors)``, evaluated
    stably: the argmax is taken on the exponents and the weights are relative to the
    winner's, so values far outside the bank read the nearest end instead of underflowing.
    On a uniformly spaced bank (log-uniform with ``log_space``) only the ``2 neighbors + 3``
    entries around the nearest one are evaluated (same winner, same value to rounding).
    With ``log_space``, values ``<= 0`` read exactly the bank's lower end and ``+inf`` its
    upper end; NaN gives NaN.

    Shape:
        - values: ``(*)``; bank: ``(K,)``; output: ``(*)``, the bank's units

    Example:
        >>> bank = log_bank(1e-5, 1e2, 245)
        >>> v = torch.tensor([0.0, 0.3, 0.5, 1e9], dtype=torch.float64)
        >>> gaussian_readout(v, bank, 1.0, log_space=True).tolist()  # bank-quantised
        [1e-05, 0.2988..., 0.5068..., 98.32...]
    """
    checks.check_floating("values", checks.check_tensor("values", values))
    b = check_bank("bank", bank).to(dtype=values.dtype, device=values.device)
    s = checks.as_scalar("sigma", sigma, values)
    k = checks.check_int("neighbors", neighbors)
    _positive_bank(b, "a log-space read-out", log_space)
    return per_element_readout(
        values, bank_plan(b, s, k, log_space=log_space, rtol=1e-3), log_space
    )


class BankPlan(NamedTuple):
    """A model's bank as its plan holds it (:func:`bank_plan`).

    Attributes:
        bank: ``(K,)`` the values, ascending.
        coords: ``(K,)`` the tuning coordinates: ``log bank`` for a log bank, else the values.
        scale: ``1 / (2 sigma^2)`` (:func:`inverse_width`).
        step: The coordinates' uniform spacing; ``None`` where they are not uniform.
        neighbors: Read-out neighbours on each side of the winner.
        window: The padded coordinates of the windowed read-out (:func:`bank_window`), or
            ``None`` where the coordinates are not uniform.
    """

    bank: Tensor
    coords: Tensor
    scale: float | Tensor
    step: float | None
    neighbors: int
    window: Window | None


def bank_plan(
    bank: Tensor, sigma: float | Tensor, neighbors: int, *, log_space: bool, rtol: float = 1e-6
) -> BankPlan:
    """The :class:`BankPlan` of a float64 bank tuned with width ``sigma`` (natural-log units
    when ``log_space``) and read out with ``neighbors``."""
    coords = coordinates(bank, log_space)
    step = uniform_step(coords, rtol)
    window = None if step is None else bank_window(coords, step, neighbors)
    return BankPlan(bank, coords, inverse_width(sigma), step, neighbors, window)


def cast(value: Any, like: Tensor) -> Any:
    """A plan (nested named tuples of tensors and numbers) with its floating-point tensors in
    ``like``'s dtype and every tensor on its device; numbers and ``None`` unchanged."""
    if isinstance(value, Tensor):
        if value.is_floating_point():
            return value.to(dtype=like.dtype, device=like.device)
        return value.to(like.device)
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return type(value)(*(cast(v, like) for v in value))
    return value


def _walk(plan: Any, prefix: str, leaf: Any) -> Any:
    """``plan`` rebuilt with each tensor ``t`` at field path ``name`` as ``leaf(name, t)``."""
    fields = []
    for name, value in zip(plan._fields, plan, strict=True):
        if isinstance(value, Tensor):
            value = leaf(prefix + name, value)
        elif isinstance(value, tuple) and hasattr(value, "_fields"):
            value = _walk(value, f"{prefix}{name}_", leaf)
        fields.append(value)
    return type(plan)(*fields)


class PlanModule(nn.Module):
    """A module whose buffers are the tensors of one plan (nested named tuples, e.g.
    :class:`BankPlan`), named by their field paths joined with ``_`` (``distance_bank``).

    :attr:`plan` rebuilds the plan from the buffers (so it follows ``.to()``);
    :meth:`plan_for` is it in an input's dtype and device (:func:`cast`, kept per both).
    """

    def __init__(self, plan: Any) -> None:
        super().__init__()
        self.template = plan
        self._casts: dict[tuple[torch.dtype, torch.device], Any] = {}
        _walk(plan, "", lambda name, t: self.register_buffer(name, t, persistent=False))

    @property
    def plan(self) -> Any:
        """The plan, its tensors the module's buffers."""
        return _walk(self.template, "", lambda name, _: getattr(self, name))

    def plan_for(self, like: Tensor) -> Any:
        """:attr:`plan` in ``like``'s dtype and on its device."""
        key = (like.dtype, like.device)
        if key not in self._casts:
            self._casts[key] = cast(self.plan, like)
        return self._casts[key]

    def _apply(self, fn: Any, recurse: bool = True) -> Any:
        self._casts = {}
        return super()._apply(fn, recurse)


def _buffer_bank(bank: Tensor | Bank) -> Tensor:
    if isinstance(bank, Bank):
        return bank.values()
    return check_bank("bank", bank).detach().to(torch.float64).clone()


class GaussianTuning(nn.Module):
    """Module twin of :func:`gaussian_tuning`; ``bank`` a tensor or a :class:`Bank`."""

    bank: Tensor
    sigma: Tensor

    def __init__(self, bank: Tensor | Bank, sigma: float, *, log_space: bool = False) -> None:
        super().__init__()
        b = _buffer_bank(bank)
        _positive_bank(b, "log-space tuning", log_space)
        self.register_buffer("bank", b, persistent=False)
        sd = torch.tensor(checks.check_positive("sigma", sigma), dtype=torch.float64)
        self.register_buffer("sigma", sd, persistent=False)
        self.log_space = log_space

    def forward(self, values: Tensor) -> Tensor:
        return gaussian_tuning(values, self.bank, self.sigma, log_space=self.log_space)

    def extra_repr(self) -> str:
        return f"K={self.bank.numel()}, sigma={float(self.sigma):g}, log_space={self.log_space}"


class TuningCurve(GaussianTuning):
    """Module twin of :func:`tuning_curve`; arguments as :class:`GaussianTuning`."""

    def forward(self, values: Tensor, mask: Tensor | None = None) -> Tensor:
        return tuning_curve(values, self.bank, self.sigma, mask, log_space=self.log_space)


class TuningReadout(nn.Module):
    """Module twin of :func:`tuning_readout`, and with ``signed`` of
    :func:`signed_tuning_readout` (then ``fill`` ``None`` is 0 and ``log_space`` ignored)."""

    bank: Tensor

    def __init__(
        self, bank: Tensor | Bank, neighbors: int = 1, *, log_space: bool = False,
        signed: bool = False, fill: float | None = None,
    ) -> None:  # fmt: skip
        super().__init__()
        b = _buffer_bank(bank)
        self.register_buffer("bank", b, persistent=False)
        self.neighbors = checks.check_int("neighbors", neighbors)
        self.log_space = log_space
        self.signed = signed
        self.fill = fill
        if signed:
            _nonzero_bank(b)
        else:
            _positive_bank(b, "a log-space read-out", log_space)

    def forward(self, curve: Tensor) -> Readout:
        if self.signed:
            fill = 0.0 if self.fill is None else self.fill
            return signed_tuning_readout(curve, self.bank, self.neighbors, fill=fill)
        return tuning_readout(
            curve, self.bank, self.neighbors, log_space=self.log_space, fill=self.fill
        )


class GaussianReadout(GaussianTuning):
    """Module twin of :func:`gaussian_readout`; arguments as :class:`GaussianTuning`, and
    ``neighbors``."""

    def __init__(
        self, bank: Tensor | Bank, sigma: float, neighbors: int = 1, *, log_space: bool = False
    ) -> None:
        super().__init__(bank, sigma, log_space=log_space)
        self.neighbors = checks.check_int("neighbors", neighbors)

    def forward(self, values: Tensor) -> Tensor:
        return gaussian_readout(
            values, self.bank, self.sigma, self.neighbors, log_space=self.log_space
        )
