"""Optic-flow template models (eqs. 9–12, paper Table 4; ``docs/model.md`` §3).

Eq. 3's curvilinear flow with yaw rate ``omega`` (rad/frame, ``> 0`` turns right) and scaled
reciprocal depth ``V = vt / Z`` (``vt = vz - a omega``) is
``xdot = V x - omega (f^2 + x^2) / f``, ``ydot = V y - omega x y / f``. Eq. 9 tunes the
residual ``(ydot x - xdot y) - f y omega_k`` over the yaw bank; eq. 10 reads each pixel's
``|V|`` from the translational flow ``(xt, yt)``; eq. 11 tunes the ground flow against the
templates ``vt_k / (hcam f) (x y, y^2)`` over the signed speed bank; eq. 12 tunes the wall
samples of each direction's column against ``vt / Z_k (x, y)``, ``Z_k = d_k cos beta``. The
parameters are a :class:`layers.params.FlowParams`. Degenerate cases never give NaN: no
valid pixel gives ``omega = 0``, no ground pixel ``vt = 0``, each with confidence 0, and the
distances then follow :attr:`FlowParams.no_ground`; a direction without wall samples reads
"far" with confidence 0.

The arguments every function shares: ``x``, ``y`` the image grid ``(H, W)`` (``y`` down; the
ground at ``y > 0``), ``f`` the focal length in cm, ``params`` a :class:`FlowParams`
(default Table 1's), ``valid`` ``(B, H, W)`` bool the pixels with a signal (non-finite flow is
invalid either way), ``hcam`` the camera's height above the ground in cm, ``directions_deg``
the visual directions in deg, positive to the right. Flows are ``(B, 2, H, W)`` in image
cm/frame; a tensor argument not as documented raises :class:`layers.checks.ShapeError`,
``DTypeError`` or ``InputTypeError``, a bad number :class:`layers.checks.InputError`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor

from layers import checks, reliability, stereo, tuning
from layers.params import DEFAULT_DIRECTIONS_DEG, DEFAULT_MOUNT_HEIGHT, FlowParams
from layers.segmentation import SegmentationPlan, segmentation_plan

__all__ = [
    "FlowDistanceEstimate", "FlowPlan", "FlowWallDistance", "ReciprocalDepth",
    "ReciprocalDepthMap", "SpeedEstimate", "SpeedPlan", "TranslationalSpeed", "YawRate",
    "YawRateEstimate", "check_flow", "flow_plan", "flow_wall_distance",
    "flow_wall_distance_kernel", "reciprocal_depth", "reciprocal_depth_kernel",
    "rotational_flow", "rotational_flow_kernel", "translational_flow", "translational_speed",
    "translational_speed_kernel", "yaw_curve_kernel", "yaw_rate", "yaw_rate_curve",
]  # fmt: skip

_F64 = torch.float64
_IMG = ("B", "H", "W")
_FLOW = ("B", 2, "H", "W")

# Elements per chunk of the direct evaluation's (frames, pixels, bank) yaw-rate responses.
_CHUNK = 1 << 20
#: Pixels per block of the expanded yaw-rate curve (:func:`_yaw_curve_expanded`).
_YAW_BLOCK = 1024


class YawRateEstimate(NamedTuple):
    """Eq. 9: the yaw rate ``omega`` ``(B,)`` in rad/frame (``> 0`` turns right), its
    ``confidence`` ``(B,)`` (the curve's peak; both 0 without valid pixels) and the averaged
    ``curve`` ``(B, K)`` over the yaw bank."""

    omega: Tensor
    confidence: Tensor
    curve: Tensor


class ReciprocalDepthMap(NamedTuple):
    """Eq. 10: the ``magnitude`` ``|V|`` ``(B, H, W)`` in 1/frame (0 where not ``valid``) and
    the pixels with a read-out, ``valid`` ``(B, H, W)`` bool (a signal, ``|(x, y)| > 0``)."""

    magnitude: Tensor
    valid: Tensor


class FlowDistanceEstimate(NamedTuple):
    """Eq. 12: as :class:`layers.stereo.DistanceEstimate` (confidence 0 also without a
    defined ``vt``), and ``bounded`` ``(B, L)`` bool: the ``distance`` is the floor's
    visibility limit, an upper bound (:attr:`layers.FlowParams.no_ground`); ``variance``
    ``(B, L)``: the readings' spread and the bank's resolution (eqs. R1–R2; the speed's R4
    and R5 are added by :func:`layers.perception.flow_pipeline`), where it was asked for."""

    distance: Tensor
    confidence: Tensor
    curve: Tensor
    bounded: Tensor
    variance: Tensor | None = None


class SpeedEstimate(NamedTuple):
    """Eq. 11: the signed translational speed ``v_trans`` ``vt = vz - a omega`` ``(B,)`` in
    cm/frame, its ``confidence`` ``(B,)`` (both 0 without ground pixels: undefined) and the
    ``curve`` ``(B, K)`` over the signed speed bank; ``variance`` ``(B,)``: the reading's in
    log speed from its moving ground samples (eq. R4), where it was asked for."""

    v_trans: Tensor
    confidence: Tensor
    curve: Tensor
    variance: Tensor | None = None


def check_flow(flow: object, x: Tensor, y: Tensor, valid: Tensor | None) -> tuple[Tensor, ...]:
    """``(flow, x, y, ok)``: the checked flow ``(B, 2, H, W)`` zeroed where not ``ok``, the
    grid ``(H, W)`` in its dtype, and the valid pixels ``ok`` (finite, and ``valid``)."""
    dims: dict[str, int] = {}
    fl = checks.check_shape("flow", flow, _FLOW, dims)
    checks.check_floating("flow", fl)
    # Contiguous grids: a meshgrid view and its copy then take the same (vectorised) paths.
    xg = checks.check_shape("x", x, ("H", "W"), dims).to(fl).contiguous()
    yg = checks.check_shape("y", y, ("H", "W"), dims).to(fl).contiguous()
    ok = torch.isfinite(fl).all(dim=1)
    if valid is not None:
        ok = ok & checks.check_bool_mask("valid", valid, "flow[:, 0]", ok.shape, _IMG)
    fl = torch.where(ok.unsqueeze(1), fl, 0.0)
    return fl, xg, yg, ok


class SpeedPlan(NamedTuple):
    """Eq. 11's signed bank: its distinct magnitudes ``mags`` (a log :class:`BankPlan`), the
    magnitude of each entry ``inverse``, their signs ``positive``, ``log|vt_k|``, the bank."""

    mags: tuning.BankPlan
    inverse: Tensor
    positive: Tensor
    log_abs: Tensor
    bank: Tensor


def _speed_plan(p: FlowParams) -> SpeedPlan:
    bank = p.speed_bank.values()
    mags, inverse = torch.unique(bank.abs(), return_inverse=True)
    log_mags = torch.log(mags)
    m = tuning.BankPlan(mags, log_mags, tuning.inverse_width(p.sigma_speed),
                        tuning.uniform_step(log_mags, 1e-6), p.neighbors, None)  # fmt: skip
    return SpeedPlan(m, inverse, bank > 0, torch.log(bank.abs()), bank)


def _yaw_plan(p: FlowParams) -> tuning.BankPlan:  # in rad/frame
    return tuning.bank_plan(torch.deg2rad(p.yaw_bank_deg.values()), math.radians(p.sigma_yaw_deg),
                     p.neighbors, log_space=False)  # fmt: skip


def _depth_plan(p: FlowParams) -> tuning.BankPlan:
    return tuning.bank_plan(p.reciprocal_depth_bank.values(), p.sigma_reciprocal_depth,
                     p.depth_neighbors, log_space=True)  # fmt: skip


class FlowPlan(NamedTuple):
    """Everything the flow models read, built once from a :class:`FlowParams` and the camera
    (:func:`flow_plan`), float64 on the grid's device: the grid ``x, y`` ``(H, W)``, ``f``,
    ``hcam``, eq. 3's ``offset`` ``a``, ``r_xy = |(x, y)|``, ``c_rot = f^2 + x^2``,
    ``xy = x y``, ``y != 0``; the directions, their columns and ``(L, 1)`` ``cos beta``, the
    ``(L, H)`` visibility limits of ``no_ground = "bound"`` (``None`` without directions or
    for ``"far"``); the banks of eqs. 9–12 and the segmentation's constants; the height
    calibration's rate (``None``: ``calibration = "none"``)."""

    x: Tensor
    y: Tensor
    f: float
    hcam: Tensor
    offset: Tensor
    r_xy: Tensor
    c_rot: Tensor
    xy: Tensor
    y_nonzero: Tensor
    directions_deg: Tensor | None
    columns: stereo.Columns | None
    cos_b: Tensor | None
    bound: Tensor | None
    yaw: tuning.BankPlan
    depth: tuning.BankPlan
    segmentation: SegmentationPlan
    speed: SpeedPlan
    distance: tuning.BankPlan
    calibration_rate: float | None


def flow_plan(
    params: FlowParams, x: Tensor, y: Tensor, f: float, hcam: float = DEFAULT_MOUNT_HEIGHT,
    directions_deg: Sequence[float] | Tensor | None = DEFAULT_DIRECTIONS_DEG,
) -> FlowPlan:  # fmt: skip
    """The :class:`FlowPlan` of a model on the grid ``x, y`` ``(H, W)``; :class:`InputError`
    for a bad ``f`` or ``hcam``, or a direction outside the image."""
    p = params
    xg, yg = (t.detach().to(torch.float64).clone().contiguous() for t in (x, y))
    fv, h = checks.check_positive("f", f), checks.check_positive("hcam", hcam)
    cols = cos_b = bound = dirs = None
    if directions_deg is not None:
        dirs = stereo.directions_tensor(directions_deg)
        cols = stereo.direction_columns(xg, fv, dirs)
        cos_b = torch.cos(torch.deg2rad(dirs)).unsqueeze(-1).to(xg.device)
        bound = _visibility_bound(yg, fv, h, cos_b) if p.no_ground == "bound" else None
        dirs = dirs.to(xg.device)
    return FlowPlan(
        xg, yg, fv, torch.tensor(h, dtype=_F64), torch.tensor(p.offset, dtype=_F64),
        torch.hypot(xg, yg), fv * fv + xg * xg, xg * yg, yg != 0, dirs, cols, cos_b, bound,
        _yaw_plan(p), _depth_plan(p), segmentation_plan(p.segmentation), _speed_plan(p),
        stereo.distance_bank_plan(p),
        p.calibration_rate if p.calibration == "ground-plane" else None,
    )  # fmt: skip


def rotational_flow_kernel(c_rot: Tensor, xy: Tensor, f: float, omega: Tensor) -> Tensor:
    """:func:`rotational_flow` from the grid terms ``c_rot = f^2 + x^2`` and ``xy = x y``
    ``(H, W)`` (:class:`FlowPlan`) and ``omega`` ``(B,)``: ``(B, 2, H, W)``."""
    om = omega.reshape(-1, 1, 1)
    return torch.stack([-om * c_rot / f, -om * xy / f], dim=1)


def rotational_flow(x: Tensor, y: Tensor, f: float, omega: Tensor) -> Tensor:
    """Rotational part of eq. 3, ``(-omega (f^2 + x^2) / f, -omega x y / f)`` in image
    cm/frame, of the grid ``x, y`` ``(H, W)`` (``y`` down), ``f`` in cm and yaw rates
    ``omega`` ``(B,)`` in rad/frame: ``(B, 2, H, W)``.

    Example:
        >>> x = torch.zeros(1, 1); y = torch.zeros(1, 1)
        >>> rotational_flow(x, y, 0.2, torch.tensor([0.5]))[0, :, 0, 0].tolist()  # centre
        [-0.1..., -0.0]
    """
    fv = checks.check_positive("f", f)
    return rotational_flow_kernel(fv * fv + x * x, x * y, fv, omega)


def translational_flow(flow: Tensor, x: Tensor, y: Tensor, f: float, omega: Tensor) -> Tensor:
    """The translational flow ``(xt, yt) = flow - rotational_flow(x, y, f, omega)`` (eq. 10)
    of ``flow`` ``(B, 2, H, W)``; ``omega`` ``(B,)`` or a number, rad/frame."""
    fl = checks.check_floating("flow", checks.check_shape("flow", flow, _FLOW))
    if isinstance(omega, int | float) and not isinstance(omega, bool):
        om = torch.full((fl.shape[0],), float(omega), dtype=fl.dtype, device=fl.device)
    else:
        om = checks.check_shape("omega", omega, ("B",), {"B": fl.shape[0]})
        om = checks.check_floating("omega", om).to(fl)
    xg = checks.check_shape("x", x, fl.shape[-2:]).to(fl).contiguous()
    yg = checks.check_shape("y", y, fl.shape[-2:]).to(fl).contiguous()
    return fl - rotational_flow(xg, yg, f, om)


def yaw_curve_kernel(
    fl: Tensor, ok: Tensor, x: Tensor, y: Tensor, f: float, plan: tuning.BankPlan,
    analytic_omega: Tensor | None = None,
) -> Tensor:  # fmt: skip
    """Eq. 9's averaged curve ``(B, K)`` on trusted inputs (``fl`` zero where not ``ok``;
    ``plan``: the plan's ``yaw`` in ``fl``'s dtype): over every valid pixel (float64 without
    autograd: :func:`_yaw_curve_expanded`; else directly, by chunks of frames), or given
    ``analytic_omega`` ``(B,)``, eq. 3's flow's yaw rate, by rows (:func:`_yaw_by_rows`)."""
    if analytic_omega is not None:
        return _yaw_by_rows(ok, y, f, plan, analytic_omega.to(fl))
    om, scale = plan.bank, plan.scale
    b = fl.shape[0]
    p = x.numel()
    a = (fl[:, 1] * x - fl[:, 0] * y).reshape(b, p)  # (B, P)
    w = ok.reshape(b, p).to(fl.dtype)
    w = w / w.sum(-1, keepdim=True).clamp(min=1)
    # float64 without autograd: the expanded exponent (float32 would lose too many digits)
    if fl.dtype == torch.float64 and not fl.requires_grad:
        return tuning.drop_floor(_yaw_curve_expanded(a, (f * y).reshape(-1), om, w, scale))
    shift = (f * y).reshape(-1, 1) * om  # (P, K): f y omega_k
    rows = max(1, _CHUNK // max(1, shift.numel()))
    parts = [a.new_zeros(0, om.shape[0])]  # an empty batch has an empty curve
    for b0 in range(0, b, rows):  # chunks of frames bound the (frames, P, K) temporary
        r = tuning.gaussian(a[b0 : b0 + rows].unsqueeze(-1) - shift, scale)
        # Product and sum, not bmm: the result of a frame must not depend on its batch.
        parts.append((r * w[b0 : b0 + rows].unsqueeze(-1)).sum(-2))
    return tuning.drop_floor(torch.cat(parts, dim=0))


def _yaw_curve_expanded(
    a: Tensor, c: Tensor, om: Tensor, w: Tensor, scale: float | Tensor
) -> Tensor:
    """``sum_p w_p exp(-scale (a_p - c_p omega_k)^2)``, the exponent expanded as
    ``-scale a^2 + 2 scale a c omega - scale c^2 omega^2``: one ``(P, 3) @ (3, K)`` product
    per frame and block of :data:`_YAW_BLOCK` pixels (cache-sized), then clamp, ``exp`` and a
    matrix-vector product; within about ``1e-14`` of the direct exponents. Each frame is its
    own sequence of products, so its curve does not depend on its batch.

    Shape:
        - a, w: ``(B, P)``; c: ``(P,)``; om: ``(K,)``; output: ``(B, K)``
    """
    floor = tuning.exp_floor(a.dtype)
    basis = torch.stack([torch.ones_like(om), om, om * om])  # (3, K)
    gamma = -scale * c * c
    out = a.new_zeros(a.shape[0], om.shape[0])
    p = a.shape[1]
    for i in range(a.shape[0]):
        ai = a[i]
        coeff = torch.stack([-scale * ai * ai, (2 * scale) * ai * c, gamma], dim=1)  # (P, 3)
        for j in range(0, p, _YAW_BLOCK):
            r = torch.mm(coeff[j : j + _YAW_BLOCK], basis).clamp_(min=floor).exp_()  # (P', K)
            out[i] += torch.mv(r.T, w[i, j : j + _YAW_BLOCK])
    return out


def _yaw_by_rows(ok: Tensor, y: Tensor, f: float, plan: tuning.BankPlan, omega: Tensor) -> Tensor:
    """Eq. 9 for eq. 3's analytic flow of yaw rate ``omega``: the residual ``f y omega`` is
    constant along a row, so the curve is a sum over rows weighted by their valid pixels,
    on the ``2 k + 5`` entries around ``omega`` (its argmax is next to it)."""
    n_row = ok.sum(-1).to(omega.dtype)  # (B, H) valid pixels per row
    w = n_row / n_row.sum(-1, keepdim=True).clamp(min=1)
    fy_row = (f * y[:, 0]).reshape(-1, 1)  # (H, 1)
    a = fy_row.squeeze(-1) * omega.unsqueeze(-1)  # (B, H)
    bank, k = plan.bank, plan.neighbors
    nk = bank.shape[0]
    if plan.step is None:
        r = tuning.gaussian(a.unsqueeze(-1) - fy_row * bank, plan.scale)  # (B, H, K)
        return tuning.drop_floor((r * w.unsqueeze(-1)).sum(-2))
    width = min(nk, 2 * k + 5)
    j = torch.round((omega - bank[0]) / plan.step).clamp_(-1e6, 1e6).long()
    start = (j - (k + 2)).clamp(0, nk - width)
    cols = start.unsqueeze(-1) + torch.arange(width, device=omega.device)  # (B, width)
    shift = fy_row * bank[cols].unsqueeze(1)  # (B, H, width)
    r = tuning.gaussian(a.unsqueeze(-1) - shift, plan.scale)
    part = (r * w.unsqueeze(-1)).sum(-2)
    curve = torch.zeros(omega.shape[0], nk, dtype=omega.dtype, device=omega.device)
    return tuning.drop_floor(curve.scatter_(1, cols, part))


def _yaw_estimate(curve: Tensor, plan: tuning.BankPlan) -> YawRateEstimate:
    out = tuning.readout(curve, plan.bank, plan.neighbors, False, 0.0)
    return YawRateEstimate(out.value, out.peak, curve)


def yaw_rate_curve(
    flow: Tensor, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None, *,
    valid: Tensor | None = None,
) -> Tensor:  # fmt: skip
    """Averaged yaw-rate tuning curve (eq. 9), ``mean_p exp(-r_k(p)^2 / (2 s_omega^2))`` with
    ``r_k = (ydot x - xdot y) - f y omega_k`` over the valid pixels (0 without any).

    Shape:
        - flow: ``(B, 2, H, W)`` ``(xdot, ydot)``; output: ``(B, K)``"""
    return _yaw_curve(flow, x, y, f, params, valid)[0]


def _yaw_curve(
    flow: Tensor, x: Tensor, y: Tensor, f: float, params: FlowParams | None, valid: Tensor | None
) -> tuple[Tensor, tuning.BankPlan]:
    fl, xg, yg, ok = check_flow(flow, x, y, valid)
    plan = tuning.cast(_yaw_plan(params or FlowParams()), fl)
    return yaw_curve_kernel(fl, ok, xg, yg, checks.check_positive("f", f), plan), plan


def yaw_rate(
    flow: Tensor, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None, *,
    valid: Tensor | None = None,
) -> YawRateEstimate:  # fmt: skip
    """Yaw rate of the camera from optic flow (eq. 9): :func:`yaw_rate_curve` read out,
    a :class:`YawRateEstimate` (``omega = 0``, confidence 0 without valid pixels).

    Example:
        >>> x, y = torch.meshgrid(torch.linspace(-.4, .4, 5), torch.linspace(-.4, .4, 5),
        ...                       indexing="xy")
        >>> flow = rotational_flow(x, y, 0.18, torch.tensor([math.radians(-12)]))
        >>> round(math.degrees(float(yaw_rate(flow, x, y, 0.18).omega[0])), 3)
        -12.0
    """
    return _yaw_estimate(*_yaw_curve(flow, x, y, f, params, valid))


def reciprocal_depth_kernel(
    fl: Tensor, ok: Tensor, r_xy: Tensor, plan: tuning.BankPlan
) -> ReciprocalDepthMap:
    """Eq. 10 on trusted inputs (``r_xy = |(x, y)|``; ``plan``: :func:`flow_plan`'s ``depth``
    in ``fl``'s dtype, read out on its window where it has one)."""
    ok = ok & (r_xy > 0)
    ratio = torch.hypot(fl[:, 0], fl[:, 1]) / torch.where(r_xy > 0, r_xy, 1.0)
    ratio = torch.where(ok, ratio, 1.0)
    mag = tuning.per_element_readout(ratio, plan, True)
    return ReciprocalDepthMap(torch.where(ok, mag, 0.0), ok)


def reciprocal_depth(
    flow_t: Tensor, x: Tensor, y: Tensor, params: FlowParams | None = None, *,
    valid: Tensor | None = None,
) -> ReciprocalDepthMap:  # fmt: skip
    """Per-pixel ``|V|`` from the translational flow (eq. 10): each pixel tunes
    ``log|(xt, yt)| - log|(x, y)|`` against ``log V_k`` and reads its own curve out
    (:func:`layers.tuning.gaussian_readout`).

    Returns:
        :class:`ReciprocalDepthMap` of the translational flow ``flow_t``
        (:func:`translational_flow`): 0 at invalid pixels (and the image centre), the bank's
        low end for zero flow.

    Example:
        >>> x = torch.tensor([[0.1, -0.2]], dtype=torch.float64)
        >>> y = torch.tensor([[0.3, 0.3]], dtype=torch.float64)
        >>> flow_t = 0.5 * torch.stack([x, y]).unsqueeze(0)  # V = 0.5
        >>> reciprocal_depth(flow_t, x, y).magnitude  # 0.5 quantised by the 245-entry bank
        tensor([[[0.5069, 0.5069]]], dtype=torch.float64)
    """
    fl, xg, yg, ok = check_flow(flow_t, x, y, valid)
    plan = tuning.cast(_depth_plan(params or FlowParams()), fl)
    return reciprocal_depth_kernel(fl, ok, torch.hypot(xg, yg), plan)


def _ground_samples(
    fl: Tensor, use: Tensor, xg: Tensor, yg: Tensor, f: float, hcam: Tensor | float
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Eq. 11's samples on the pixels ``use``: ``(u, weight, row, count)``: the log speed
    ``u = log|t| - log(|y| |(x, y)| / (hcam f))`` each pixel implies, ``|cos| / count`` (the
    cosine to the template direction ``sign(y) (x, y)``), and the row ``b`` (positive cosine)
    or ``B + b`` (negative): the rectification gives each pixel to one sign."""
    bsz = fl.shape[0]
    count = use.reshape(bsz, use.shape[-2] * use.shape[-1]).sum(-1)
    bi, ii, jj = torch.nonzero(use, as_tuple=True)
    xt = fl[bi, 0, ii, jj]
    yt = fl[bi, 1, ii, jj]
    xp = xg[ii, jj]
    yp = yg[ii, jj]
    t_norm = torch.hypot(xt, yt)
    moving = t_norm > 0
    t_safe = torch.where(moving, t_norm, 1.0)
    r_xy = torch.hypot(xp, yp)
    # cos between t and sign(vt_k) y (x, y): the template's direction up to its sign.
    cos = torch.sign(yp) * (xt * xp + yt * yp) / (t_safe * r_xy)
    cos = torch.where(moving, cos, 0.0)
    u = torch.log(t_safe) - torch.log(yp.abs() * r_xy / (hcam * f))
    w = cos.abs() / count[bi].clamp(min=1).to(fl.dtype)
    rows = bi + bsz * (cos < 0).to(bi.dtype)
    return u, w, rows, count


def translational_speed_kernel(
    fl: Tensor, use: Tensor, x: Tensor, y: Tensor, f: float, hcam: Tensor | float,
    plan: SpeedPlan, windowed: bool = False, variance: bool = False,
) -> SpeedEstimate:  # fmt: skip
    """Eq. 11 on trusted inputs (``use``: ground pixels with a signal and ``y != 0``; ``plan``
    in ``fl``'s dtype). On the CPU or ``windowed`` the ground pixels are gathered and summed
    in order (``windowed``: on the bank window the read-out needs); elsewhere every pixel is
    tuned, the others weighing 0, which reads nothing back from the device. ``variance``:
    also the reading's (eq. R4 over the moving samples)."""
    bsz = fl.shape[0]
    m = plan.mags
    var = None
    if variance:
        u, _, _, moving = _dense_ground_samples(fl, use, x, y, f, hcam)
        spread, n = reliability.log_spread(u, moving)
        var = spread / n.clamp(min=1) + reliability.bank_resolution(m)
    if windowed or fl.device.type == "cpu":
        u, w, rows, _ = _ground_samples(fl, use, x, y, f, hcam)
        step = m.step if windowed else None
        acc = tuning.window_curve(u, w, rows, 2 * bsz, m.coords, step, m.scale, m.neighbors + 2)
        pos, neg = acc[:bsz], acc[bsz:]
    else:
        u, w, negative, _ = _dense_ground_samples(fl, use, x, y, f, hcam)
        g = tuning.gaussian(u.unsqueeze(-1) - m.coords, m.scale)  # (B, P, U)
        pos = (g * (w * ~negative).unsqueeze(-1)).sum(1)
        neg = (g * (w * negative).unsqueeze(-1)).sum(1)
    curve = torch.where(plan.positive, pos[:, plan.inverse], neg[:, plan.inverse])
    curve = tuning.drop_floor(curve)
    out = tuning.signed_readout(curve, plan.positive, plan.log_abs, m.neighbors, 0.0)
    return SpeedEstimate(out.value, out.peak, curve, var)


def _dense_ground_samples(
    fl: Tensor, use: Tensor, xg: Tensor, yg: Tensor, f: float, hcam: Tensor | float
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`_ground_samples` for every pixel: ``(u, weight, negative, moving)``, each
    ``(B, P)``, weight 0 off the pixels ``use``; ``moving``: those of them with translational
    flow."""
    m = use.flatten(1)
    xt, yt = fl[:, 0].flatten(1), fl[:, 1].flatten(1)
    xp, yp = xg.reshape(-1), yg.reshape(-1)
    t_norm = torch.hypot(xt, yt)
    moving = t_norm > 0
    t_safe = torch.where(moving, t_norm, 1.0)
    r_xy = torch.hypot(xp, yp)
    r_safe = torch.where(r_xy > 0, r_xy, 1.0)
    cos = torch.sign(yp) * (xt * xp + yt * yp) / (t_safe * r_safe)
    cos = torch.where(moving & m, cos, 0.0)
    lterm = torch.log(torch.where(m, yp.abs() * r_xy / (hcam * f), 1.0))
    u = torch.where(m, torch.log(t_safe) - lterm, 0.0)
    count = m.sum(-1, keepdim=True).clamp(min=1).to(fl.dtype)
    return u, cos.abs() / count, cos < 0, moving & m


def translational_speed(
    flow_t: Tensor, x: Tensor, y: Tensor, f: float, ground: Tensor,
    params: FlowParams | None = None, *, hcam: float = DEFAULT_MOUNT_HEIGHT,
    valid: Tensor | None = None,
) -> SpeedEstimate:  # fmt: skip
    """Signed total translational speed ``vt = vz - a omega`` from the ground flow (eq. 11).

    A ground pixel responds ``relu(cos angle(t, template)) exp(-(log|t| - log|template|)^2 /
    (2 s_v^2))`` to the template ``vt_k / (hcam f) (x y, y^2)``, averaged over the ground
    pixels; the cosine depends only on the sign of ``vt_k``, the Gaussian only on ``|vt_k|``
    (each evaluated once). Read out by :func:`layers.tuning.signed_tuning_readout`.

    Returns:
        :class:`SpeedEstimate` of the translational flow ``flow_t`` on the ``ground`` pixels
        ``(B, H, W)`` bool (the ``|V|`` map's); without any (within about 3.6 cm of a wall)
        ``vt`` is undefined: 0 with confidence 0.

    Example:
        >>> y, x = torch.meshgrid(torch.linspace(0.1, 0.4, 4), torch.linspace(-.3, .3, 4),
        ...                       indexing="ij")
        >>> f, vt = 0.18, -5.0
        >>> flow_t = (vt / (10 * f) * torch.stack([x * y, y * y])).unsqueeze(0)
        >>> est = translational_speed(flow_t, x, y, f, torch.ones(1, 4, 4, dtype=torch.bool))
        >>> round(float(est.v_trans[0]), 2)
        -4.98
    """
    fl, xg, yg, ok = check_flow(flow_t, x, y, valid)
    gr = checks.check_bool_mask("ground", ground, "flow_t[:, 0]", ok.shape, _IMG)
    plan = tuning.cast(_speed_plan(params or FlowParams()), fl)
    h = checks.as_scalar("hcam", hcam, fl)
    f = checks.check_positive("f", f)
    return translational_speed_kernel(fl, gr & ok & (yg != 0), xg, yg, f, h, plan, variance=True)


def _flow_ranges(
    fl: Tensor, use: Tensor, yg: Tensor, columns: stereo.Columns, cos_b: Tensor, vt: Tensor,
    defined: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:  # fmt: skip
    """Eq. 12's samples: the ranges ``|vt| |(x, y)| / (|t| cos beta)`` at the direction columns
    (infinite without translational flow: it responds 0 and counts), which count (``use`` on
    both pixels, ``|(x, y)| > 0``, ``vt`` defined), and the moving wall samples.

    Shape:
        - fl: ``(B, 2, H, W)``; use: ``(B, H, W)``; yg: ``(H, W)``; cos_b: ``(L, 1)``;
          vt, defined: ``(B,)``
        - Output: ranges, mask, moving wall samples ``(B, L, H)``
    """
    t_col = stereo.sample_columns(torch.hypot(fl[:, 0], fl[:, 1]), columns)  # (B, L, H)
    r_xy = torch.hypot(columns.x.unsqueeze(-1), yg[:, 0])  # (L, H)
    walls = stereo.sample_column_mask(use, columns) & (r_xy > 0)
    mask = walls & defined.view(-1, 1, 1)
    moving = t_col > 0
    speed = torch.where(defined, vt.abs(), 1.0).view(-1, 1, 1)
    num = speed * torch.where(r_xy > 0, r_xy, 1.0)
    den = torch.where(moving, t_col, 1.0) * cos_b
    return torch.where(moving, num / den, math.inf), mask, walls & moving


def _visibility_bound(yg: Tensor, f: float, hcam: Tensor | float, cos_b: Tensor) -> Tensor:
    """``f hcam / (y cos beta)`` ``(L, H)`` of each row (``inf`` not below the horizon): the
    farthest a wall seen there can be (:attr:`FlowParams.no_ground`)."""
    y = yg[:, 0]
    bound = (f * hcam) / (y * cos_b.reshape(-1, 1))
    return torch.where(y > 0, bound, math.inf)


def _no_ground(walls: Tensor, defined: Tensor, bound: Tensor) -> tuple[Tensor, Tensor]:
    """``(bounded, distance)`` ``(B, L)``: the directions of frames without ``vt`` with a
    moving wall sample (``walls`` ``(B, L, H)``) below the horizon, and the bound at the
    lowest one (the tightest)."""
    rows = torch.arange(walls.shape[-1], device=walls.device)
    low = torch.where(walls, rows, -1).amax(-1)  # (B, L), -1: no wall sample
    b = bound.expand(walls.shape).gather(-1, low.clamp(min=0).unsqueeze(-1)).squeeze(-1)
    bounded = (low >= 0) & ~defined.view(-1, 1) & torch.isfinite(b)
    return bounded, b


def flow_wall_distance_kernel(
    fl: Tensor, use: Tensor, y: Tensor, columns: stereo.Columns, cos_b: Tensor, vt: Tensor,
    defined: Tensor, plan: tuning.BankPlan, bound: Tensor | None, windowed: bool = False,
    variance: bool = False,
) -> FlowDistanceEstimate:  # fmt: skip
    """Eq. 12 on trusted inputs (``use``: wall pixels with a signal; ``defined``: frames with
    a finite ``vt``; ``plan``: the distance bank in ``fl``'s dtype; ``bound``: the plan's,
    ``None`` for ``"far"``; ``windowed`` as :func:`layers.stereo.log_distance_curve`;
    ``variance``: also the readings' spread and the bank's resolution, eqs. R1–R2)."""
    ranges, mask, walls = _flow_ranges(fl, use, y, columns, cos_b, vt, defined)
    curve = stereo.log_distance_curve(ranges, mask, plan, windowed)
    out = tuning.readout(curve, plan.coords, plan.neighbors, True, plan.bank[-1])
    floor = reliability.bank_resolution(plan) if variance else 0.0
    var = reliability.reading_variance(ranges, mask, floor) if variance else None
    if bound is None:
        return FlowDistanceEstimate(out.value, out.peak, curve, torch.zeros_like(mask[..., 0]), var)
    bounded, b = _no_ground(walls, defined, bound)
    return FlowDistanceEstimate(torch.where(bounded, b, out.value), out.peak, curve, bounded, var)


def _wall_inputs(
    fl: Tensor, ok: Tensor, wall: object, v_trans: object, v_trans_valid: object
) -> tuple[Tensor, Tensor, Tensor]:
    """The checked ``(wall & ok, vt, defined)`` of eq. 12's arguments."""
    wl = checks.check_bool_mask("wall", wall, "flow_t[:, 0]", ok.shape, _IMG)
    vt = checks.check_shape("v_trans", v_trans, ("B",), {"B": fl.shape[0]})
    vt = checks.check_floating("v_trans", vt).to(fl)
    if v_trans_valid is None:
        defined = vt != 0
    else:
        defined = checks.check_bool_mask("v_trans_valid", v_trans_valid, "v_trans", vt.shape,
                                         ("B",))  # fmt: skip
    return wl & ok, vt, defined & torch.isfinite(vt)


def flow_wall_distance(
    flow_t: Tensor, x: Tensor, y: Tensor, f: float, v_trans: Tensor, wall: Tensor,
    params: FlowParams | None = None, *,
    directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    v_trans_valid: Tensor | None = None, valid: Tensor | None = None,
    hcam: float = DEFAULT_MOUNT_HEIGHT,
) -> FlowDistanceEstimate:  # fmt: skip
    """Wall distance along each visual direction from the translational flow (eq. 12).

    The wall samples of the column ``x = f tan(beta)`` (``|(xt, yt)|`` interpolated between
    pixel columns, a row counting where both are wall) give ranges
    ``R = |vt| |(x, y)| / (|(xt, yt)| cos beta)``, tuned against the distance bank (the
    same Gaussian as ``exp(-(log|t| - log|vt / Z_k (x, y)|)^2 / (2 sd^2))``).

    Args:
        v_trans: ``(B,)`` ``vt`` in cm/frame (only ``|vt|`` enters).
        wall: ``(B, H, W)`` bool, wall pixels (of the ``|V|`` map).
        v_trans_valid: ``(B,)`` bool, frames whose ``vt`` is defined (default
            ``v_trans != 0``); the others follow :attr:`FlowParams.no_ground`.

    Returns:
        :class:`FlowDistanceEstimate` ``(B, L)`` (curves ``(B, L, K)``): "far" with
        confidence 0 without wall samples, and without ``vt`` unless ``bounded``.

    Example:
        >>> y, x = torch.meshgrid(torch.linspace(-.4, .4, 9), torch.linspace(-.4, .4, 9),
        ...                       indexing="ij")
        >>> flow_t = (2.0 / 30.0 * torch.stack([x, y])).unsqueeze(0)  # frontal wall, Z = 30
        >>> est = flow_wall_distance(flow_t, x, y, 0.18, torch.tensor([2.0]),
        ...                          torch.ones(1, 9, 9, dtype=torch.bool), directions_deg=[0])
        >>> round(float(est.distance[0, 0]), 2)  # the bank entry nearest 30 is 29.47
        29.47
    """
    p = params or FlowParams()
    fl, xg, yg, ok = check_flow(flow_t, x, y, valid)
    use, vt, defined = _wall_inputs(fl, ok, wall, v_trans, v_trans_valid)
    plan = tuning.cast(flow_plan(p, xg, yg, f, hcam, directions_deg), fl)
    return flow_wall_distance_kernel(fl, use, plan.y, plan.columns, plan.cos_b, vt, defined,
                                     plan.distance, plan.bound, variance=True)  # fmt: skip


class _FlowModule(tuning.PlanModule):
    """A flow template model on the grid ``x, y`` ``(H, W)``: arguments, shapes and outputs as
    its function's; its buffers are a :class:`FlowPlan`'s tensors."""

    x: Tensor
    y: Tensor

    def __init__(
        self, x: Tensor, y: Tensor, f: float | None, params: FlowParams | None,
        hcam: float = DEFAULT_MOUNT_HEIGHT, directions_deg: Sequence[float] | Tensor | None = None,
    ) -> None:  # fmt: skip
        self.params = params or FlowParams()
        xg, yg = checks.check_grid(x, y)
        super().__init__(flow_plan(self.params, xg, yg, 1.0 if f is None else f, hcam,
                                   directions_deg))  # fmt: skip
        self.f = self.template.f

    def _inputs(self, flow: Tensor, valid: Tensor | None) -> tuple[Tensor, Tensor, FlowPlan]:
        fl, _, _, ok = check_flow(flow, self.x, self.y, valid)
        return fl, ok, self.plan_for(fl)


class YawRate(_FlowModule):
    """Module twin of :func:`yaw_rate` (eq. 9)."""

    def __init__(self, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None) -> None:
        super().__init__(x, y, f, params)

    def forward(self, flow: Tensor, valid: Tensor | None = None) -> YawRateEstimate:
        fl, ok, p = self._inputs(flow, valid)
        return _yaw_estimate(yaw_curve_kernel(fl, ok, p.x, p.y, p.f, p.yaw), p.yaw)


class ReciprocalDepth(_FlowModule):
    """Module twin of :func:`reciprocal_depth` (eq. 10)."""

    def __init__(self, x: Tensor, y: Tensor, params: FlowParams | None = None) -> None:
        super().__init__(x, y, None, params)

    def forward(self, flow_t: Tensor, valid: Tensor | None = None) -> ReciprocalDepthMap:
        fl, ok, p = self._inputs(flow_t, valid)
        return reciprocal_depth_kernel(fl, ok, p.r_xy, p.depth)


class TranslationalSpeed(_FlowModule):
    """Module twin of :func:`translational_speed` (eq. 11)."""

    def __init__(
        self, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None, *,
        hcam: float = DEFAULT_MOUNT_HEIGHT,
    ) -> None:  # fmt: skip
        super().__init__(x, y, f, params, hcam)

    def forward(self, flow_t: Tensor, ground: Tensor, valid: Tensor | None = None) -> SpeedEstimate:
        fl, ok, p = self._inputs(flow_t, valid)
        gr = checks.check_bool_mask("ground", ground, "flow_t[:, 0]", ok.shape, _IMG)
        return translational_speed_kernel(fl, gr & ok & p.y_nonzero, p.x, p.y, p.f, p.hcam,
                                          p.speed, variance=True)  # fmt: skip


class FlowWallDistance(_FlowModule):
    """Module twin of :func:`flow_wall_distance` (eq. 12)."""

    def __init__(
        self, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None, *,
        directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
        hcam: float = DEFAULT_MOUNT_HEIGHT,
    ) -> None:  # fmt: skip
        super().__init__(x, y, f, params, hcam, directions_deg)

    def forward(
        self, flow_t: Tensor, v_trans: Tensor, wall: Tensor, v_trans_valid: Tensor | None = None,
        valid: Tensor | None = None,
    ) -> FlowDistanceEstimate:  # fmt: skip
        fl, ok, p = self._inputs(flow_t, valid)
        use, vt, defined = _wall_inputs(fl, ok, wall, v_trans, v_trans_valid)
        assert p.columns is not None and p.cos_b is not None
        return flow_wall_distance_kernel(fl, use, p.y, p.columns, p.cos_b, vt, defined,
                                         p.distance, p.bound, variance=True)  # fmt: skip
