"""Optic-flow template models (eqs. 9–12, paper Table 4; ``docs/model.md``).

Curvilinear motion (eq. 3) with yaw rate ``omega`` (rad/frame, ``> 0`` turns right) and
scaled reciprocal depth ``V = vt / Z``, ``vt = vz - a omega``:

    xdot = V x - omega (f^2 + x^2) / f,      ydot = V y - omega x y / f

1. **Yaw rate (eq. 9).** The translational flow is parallel to ``(x, y)``, so the residual
   ``(ydot + x y w/f) x - (xdot + (f^2 + x^2) w/f) y = (ydot x - xdot y) - f y w`` vanishes
   at ``w = omega``. It is tuned with ``s_omega = 0.573`` deg/frame and averaged over valid
   pixels, over 101 values linear in ``[-100, 100]`` deg/frame.
2. **Scaled reciprocal depth (eq. 10)**, per pixel: the translational flow
   ``(xt, yt) = (xdot + omega (f^2 + x^2)/f, ydot + omega x y / f)`` is tuned
   ``exp(-(log|(xt, yt)| - log|V_k (x, y)|)^2 / 2)`` (``s_V = 1``) over 245 log-spaced
   ``V_k`` in ``[1e-5, 1e2]``; read out ``|V|`` (the bank is positive: the sign is lost).
3. **Translational speed (eq. 11)** from ground pixels, template flow
   ``vt_k / (hcam f) (x y, y^2)``, tuned with the half-wave rectified cosine of the angle
   times ``exp(-(log|input| - log|template|)^2 / (2 s_v^2))``, ``s_v = 0.1``, over the signed
   bank ``-logspace(-2, 2, 90)`` reversed then ``+logspace(-2, 2, 90)`` cm/frame.
4. **Wall distance (eq. 12)** along each direction ``beta``: wall samples of the column
   ``x = f tan(beta)`` (the translational flow magnitude interpolated between pixel columns)
   tuned ``exp(-(log|(xt, yt)| - log|vt / Z_k (x, y)|)^2 / (2 sd^2))``, ``Z_k = d_k cos beta``,
   the 99 distances of eq. 8, ``sd = sqrt(log 2)``.

The parameters are a :class:`layers.params.FlowParams`; the camera's focal length ``f`` and
mount height ``hcam`` are arguments. Degenerate cases (never NaN): no valid pixel gives
``omega = 0`` with confidence 0; pixels without a signal, and the image centre
``|(x, y)| = 0``, have no ``|V|`` (0, invalid); no ground pixel leaves ``vt`` undefined:
``vt = 0`` with confidence 0, and then a direction whose column shows a moving wall reads
the floor's visibility limit at its lowest wall pixel (an upper bound,
:attr:`FlowParams.no_ground`; ``"far"`` is the paper's rule), the others "far" (the bank's
upper end, 100 cm) with confidence 0, as is any direction without wall samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor

from layers.checks import (
    as_scalar,
    check_bool_mask,
    check_floating,
    check_grid,
    check_positive,
    check_shape,
)
from layers.params import FlowParams
from layers.segmentation import SegmentationPlan, segmentation_plan
from layers.stereo import (
    DEFAULT_DIRECTIONS_DEG,
    Columns,
    direction_columns,
    directions_tensor,
    distance_bank_plan,
    log_distance_curve,
    sample_column_mask,
    sample_columns,
)
from layers.tuning import (
    BankPlan,
    PlanModule,
    bank_plan,
    cast,
    drop_floor,
    exp_floor,
    gaussian,
    inverse_width,
    per_element_readout,
    readout,
    signed_readout,
    uniform_step,
    window_curve,
)

__all__ = [
    "FlowDistanceEstimate",
    "FlowPlan",
    "FlowWallDistance",
    "ReciprocalDepth",
    "ReciprocalDepthMap",
    "SpeedEstimate",
    "SpeedPlan",
    "TranslationalSpeed",
    "YawRate",
    "YawRateEstimate",
    "check_flow",
    "flow_plan",
    "flow_wall_distance",
    "flow_wall_distance_kernel",
    "reciprocal_depth",
    "reciprocal_depth_kernel",
    "rotational_flow",
    "rotational_flow_kernel",
    "translational_flow",
    "translational_speed",
    "translational_speed_kernel",
    "yaw_curve_kernel",
    "yaw_rate",
    "yaw_rate_curve",
]

_F64 = torch.float64
_IMG = ("B", "H", "W")
_FLOW = ("B", 2, "H", "W")

# Elements per chunk of the (frames, pixels, bank) yaw-rate responses of the direct
# evaluation (4 frames at 50 x 50): bounds the memory, and keeps the chain of in-place
# passes in cache.
_CHUNK = 1 << 20
#: Pixels per block of the expanded yaw-rate curve (:func:`_yaw_curve_expanded`).
_YAW_BLOCK = 1024


class YawRateEstimate(NamedTuple):
    """Yaw rate from flow (eq. 9).

    Attributes:
        omega: ``(B,)`` yaw rate in rad/frame, ``> 0`` turning right; 0 where
            ``confidence`` is 0.
        confidence: ``(B,)`` peak of the averaged tuning curve; 0 without valid pixels.
        curve: ``(B, K)`` averaged tuning curve over the yaw-rate bank.
    """

    omega: Tensor
    confidence: Tensor
    curve: Tensor


class ReciprocalDepthMap(NamedTuple):
    """Per-pixel scaled reciprocal depth magnitude (eq. 10).

    Attributes:
        magnitude: ``(B, H, W)`` ``|V|`` in 1/frame; 0 at invalid pixels.
        valid: ``(B, H, W)`` bool, pixels with a read-out (a signal, ``|(x, y)| > 0``).
    """

    magnitude: Tensor
    valid: Tensor


class FlowDistanceEstimate(NamedTuple):
    """Wall distances from flow along the visual directions (eq. 12).

    Attributes:
        distance: ``(B, L)`` range in cm; the bank's upper end ("far") where ``confidence``
            is 0 and the distance is not ``bounded``.
        confidence: ``(B, L)`` peak of the averaged tuning curve; 0 without a sample or a
            defined ``vt``.
        curve: ``(B, L, K)`` averaged tuning curves over the distance bank.
        bounded: ``(B, L)`` bool: ``distance`` is the floor's visibility limit, an upper
            bound, not a tuning estimate (:attr:`layers.FlowParams.no_ground`).
    """

    distance: Tensor
    confidence: Tensor
    curve: Tensor
    bounded: Tensor


class SpeedEstimate(NamedTuple):
    """Translational speed from the ground (eq. 11).

    Attributes:
        v_trans: ``(B,)`` signed total translational speed ``vt = vz - a omega`` in
            cm/frame; 0 where ``confidence`` is 0 (no ground pixel: undefined).
        confidence: ``(B,)`` peak of the averaged tuning curve; 0 without ground pixels.
        curve: ``(B, K)`` averaged tuning curve over the signed speed bank.
    """

    v_trans: Tensor
    confidence: Tensor
    curve: Tensor


def check_flow(flow: object, x: Tensor, y: Tensor, valid: Tensor | None) -> tuple[Tensor, ...]:
    """``(flow, x, y, ok)``: the flow ``(B, 2, H, W)`` with invalid and non-finite pixels
    zeroed, the grid ``(H, W)`` in its dtype, and the valid pixels ``(B, H, W)`` (finite,
    and ``valid`` where given).

    Raises:
        ShapeError, DTypeError, InputTypeError: an argument is not as documented.
    """
    dims: dict[str, int] = {}
    fl = check_shape("flow", flow, _FLOW, dims)
    check_floating("flow", fl)
    # Contiguous grids: a meshgrid view and its copy then take the same (vectorised) paths.
    xg = check_shape("x", x, ("H", "W"), dims).to(dtype=fl.dtype, device=fl.device).contiguous()
    yg = check_shape("y", y, ("H", "W"), dims).to(dtype=fl.dtype, device=fl.device).contiguous()
    ok = torch.isfinite(fl).all(dim=1)
    if valid is not None:
        ok = ok & check_bool_mask("valid", valid, "flow[:, 0]", ok.shape, _IMG)
    fl = torch.where(ok.unsqueeze(1), fl, 0.0)
    return fl, xg, yg, ok


def _check_omega(omega: object, batch: int, ref: Tensor) -> Tensor:
    if isinstance(omega, int | float) and not isinstance(omega, bool):
        return torch.full((batch,), float(omega), dtype=ref.dtype, device=ref.device)
    om = check_shape("omega", omega, ("B",), {"B": batch})
    check_floating("omega", om)
    return om.to(dtype=ref.dtype, device=ref.device)


# --------------------------------------------------------------------------------------------
# The plan


class SpeedPlan(NamedTuple):
    """Eq. 11's signed bank split: ``mags`` its distinct magnitudes (a log :class:`BankPlan`
    with the width ``s_v`` and the read-out), ``inverse`` the magnitude of each signed entry,
    ``positive`` the entries' signs, ``log_abs`` ``log|vt_k|``, ``bank`` the signed bank."""

    mags: BankPlan
    inverse: Tensor
    positive: Tensor
    log_abs: Tensor
    bank: Tensor


def _speed_plan(p: FlowParams) -> SpeedPlan:
    bank = p.speed_bank.values()
    mags, inverse = torch.unique(bank.abs(), return_inverse=True)
    log_mags = torch.log(mags)
    m = BankPlan(mags, log_mags, inverse_width(p.sigma_speed), uniform_step(log_mags, 1e-6),
                 p.neighbors, None)  # fmt: skip
    return SpeedPlan(m, inverse, bank > 0, torch.log(bank.abs()), bank)


def _yaw_plan(p: FlowParams) -> BankPlan:
    """Eq. 9's bank in rad/frame with the width ``s_omega`` in rad/frame."""
    return bank_plan(torch.deg2rad(p.yaw_bank_deg.values()), math.radians(p.sigma_yaw_deg),
                     p.neighbors, log_space=False)  # fmt: skip


def _depth_plan(p: FlowParams) -> BankPlan:
    return bank_plan(p.reciprocal_depth_bank.values(), p.sigma_reciprocal_depth,
                     p.depth_neighbors, log_space=True)  # fmt: skip


class FlowPlan(NamedTuple):
    """Everything the flow models read, built once from a :class:`FlowParams` and the camera
    (:func:`flow_plan`); float64, the grid's tensors on its device.

    Attributes:
        x, y: ``(H, W)`` the image grid; ``f``: the focal length.
        hcam: The camera's height above the ground; ``offset``: eq. 3's ``a``.
        r_xy, c_rot, xy: ``(H, W)`` ``|(x, y)|``, ``f^2 + x^2`` and ``x y`` (eq. 3's rotation).
        y_nonzero: ``(H, W)`` bool, ``y != 0``.
        directions_deg, columns, cos_b: The visual directions, their columns, ``(L, 1)``
            ``cos beta`` (``None`` for a plan without directions).
        bound: ``(L, H)`` the visibility limits of :attr:`FlowParams.no_ground` ``"bound"``
            (``None`` for ``"far"`` or without directions).
        yaw, depth, speed, distance: The banks of eqs. 9–12; ``segmentation``: eqs. 4–7.
    """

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
    columns: Columns | None
    cos_b: Tensor | None
    bound: Tensor | None
    yaw: BankPlan
    depth: BankPlan
    segmentation: SegmentationPlan
    speed: SpeedPlan
    distance: BankPlan


def flow_plan(
    params: FlowParams, x: Tensor, y: Tensor, f: float, hcam: float = 10.0,
    directions_deg: Sequence[float] | Tensor | None = DEFAULT_DIRECTIONS_DEG,
) -> FlowPlan:  # fmt: skip
    """The :class:`FlowPlan` of a model on the grid ``x, y`` ``(H, W)`` (checked).

    Raises:
        InputError: a bad grid, ``f`` or ``hcam``, or a direction outside the image.
    """
    p = params
    xg, yg = (t.detach().to(torch.float64).clone().contiguous() for t in (x, y))
    fv, h = check_positive("f", f), check_positive("hcam", hcam)
    cols = cos_b = bound = dirs = None
    if directions_deg is not None:
        dirs = directions_tensor(directions_deg)
        cols = direction_columns(xg, fv, dirs)
        cos_b = torch.cos(torch.deg2rad(dirs)).unsqueeze(-1).to(xg.device)
        bound = _visibility_bound(yg, fv, h, cos_b) if p.no_ground == "bound" else None
        dirs = dirs.to(xg.device)
    return FlowPlan(
        xg, yg, fv, torch.tensor(h, dtype=_F64), torch.tensor(p.offset, dtype=_F64),
        torch.hypot(xg, yg), fv * fv + xg * xg, xg * yg, yg != 0, dirs, cols, cos_b, bound,
        _yaw_plan(p), _depth_plan(p), segmentation_plan(p.segmentation), _speed_plan(p),
        distance_bank_plan(p),
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# Eq. 3's rotation


def rotational_flow_kernel(c_rot: Tensor, xy: Tensor, f: float, omega: Tensor) -> Tensor:
    """:func:`rotational_flow` from the grid terms ``c_rot = f^2 + x^2`` and ``xy = x y``
    ``(H, W)`` (:class:`FlowPlan`) and ``omega`` ``(B,)``: ``(B, 2, H, W)``."""
    om = omega.reshape(-1, 1, 1)
    return torch.stack([-om * c_rot / f, -om * xy / f], dim=1)


def rotational_flow(x: Tensor, y: Tensor, f: float, omega: Tensor) -> Tensor:
    """Rotational part of eq. 3: ``(-omega (f^2 + x^2) / f, -omega x y / f)``.

    Args:
        x: Image x coordinates, ``(H, W)``.
        y: Image y coordinates (down), ``(H, W)``.
        f: Focal length in cm.
        omega: Yaw rate in rad/frame, ``(B,)``.

    Shape:
        - Output: ``(B, 2, H, W)``, image cm/frame

    Example:
        >>> x = torch.zeros(1, 1); y = torch.zeros(1, 1)
        >>> rotational_flow(x, y, 0.2, torch.tensor([0.5]))[0, :, 0, 0].tolist()  # centre
        [-0.1..., -0.0]
    """
    fv = check_positive("f", f)
    return rotational_flow_kernel(fv * fv + x * x, x * y, fv, omega)


def translational_flow(flow: Tensor, x: Tensor, y: Tensor, f: float, omega: Tensor) -> Tensor:
    """Remove the rotational flow of yaw rate ``omega`` (eq. 10): ``(xt, yt)``.

    ``xt = xdot + omega (f^2 + x^2) / f``, ``yt = ydot + omega x y / f``.

    Shape:
        - flow: ``(B, 2, H, W)``; x, y: ``(H, W)``; omega: ``(B,)`` rad/frame
        - Output: ``(B, 2, H, W)``

    Example:
        >>> x = torch.tensor([[0.1]]); y = torch.tensor([[0.2]])
        >>> om = torch.tensor([0.3])
        >>> rot = rotational_flow(x, y, 0.2, om)
        >>> translational_flow(rot, x, y, 0.2, om).abs().max().item() < 1e-7
        True
    """
    fl = check_shape("flow", flow, _FLOW)
    check_floating("flow", fl)
    om = _check_omega(omega, fl.shape[0], fl)
    xg = check_shape("x", x, fl.shape[-2:]).to(fl).contiguous()
    yg = check_shape("y", y, fl.shape[-2:]).to(fl).contiguous()
    return fl - rotational_flow(xg, yg, f, om)


# --------------------------------------------------------------------------------------------
# Eq. 9


def yaw_curve_kernel(
    fl: Tensor, ok: Tensor, x: Tensor, y: Tensor, f: float, plan: BankPlan,
    analytic_omega: Tensor | None = None,
) -> Tensor:  # fmt: skip
    """Eq. 9's averaged curve ``(B, K)`` on trusted inputs (``fl`` zero where not ``ok``;
    ``plan``: :func:`flow_plan`'s ``yaw``, in ``fl``'s dtype).

    Strategies: over every valid pixel (the float64 exponents expanded, without autograd:
    :func:`_yaw_curve_expanded`; otherwise directly, in chunks of frames); or, given
    ``analytic_omega`` ``(B,)``, the yaw rate of eq. 3's analytic flow, by image rows
    (:func:`_yaw_by_rows`).
    """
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
        return drop_floor(_yaw_curve_expanded(a, (f * y).reshape(-1), om, w, scale))
    shift = (f * y).reshape(-1, 1) * om  # (P, K): f y omega_k
    rows = max(1, _CHUNK // max(1, shift.numel()))
    parts = [a.new_zeros(0, om.shape[0])]  # an empty batch has an empty curve
    for b0 in range(0, b, rows):  # chunks of frames bound the (frames, P, K) temporary
        r = gaussian(a[b0 : b0 + rows].unsqueeze(-1) - shift, scale)
        # Product and sum, not bmm: the result of a frame must not depend on its batch.
        parts.append((r * w[b0 : b0 + rows].unsqueeze(-1)).sum(-2))
    return drop_floor(torch.cat(parts, dim=0))


def _yaw_curve_expanded(
    a: Tensor, c: Tensor, om: Tensor, w: Tensor, scale: float | Tensor
) -> Tensor:
    """``sum_p w_p exp(-scale (a_p - c_p omega_k)^2)`` with the exponent expanded.

    ``-scale (a - c omega)^2 = alpha + beta omega + gamma omega^2`` (``alpha = -scale a^2``,
    ``beta = 2 scale a c``, ``gamma = -scale c^2``): one ``(P, 3) @ (3, K)`` product per
    frame forms all exponents, then the clamp at :func:`layers.tuning.exp_floor`, ``exp``
    and the weighted sum (a matrix-vector product) — four passes over the ``(P, K)``
    responses instead of seven. The expanded terms stay small (``|alpha| = scale a^2``), so
    the exponents agree with the direct ``(a - c omega)^2`` to about ``1e-14`` absolute. The
    pixels are taken :data:`_YAW_BLOCK` at a time, so that the ``(block, K)`` responses stay
    in the CPU's cache; each frame is its own sequence of products of the same shapes, so a
    frame's curve does not depend on its batch.

    Shape:
        - a, w: ``(B, P)``; c: ``(P,)``; om: ``(K,)``; output: ``(B, K)``
    """
    floor = exp_floor(a.dtype)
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


def _yaw_by_rows(ok: Tensor, y: Tensor, f: float, plan: BankPlan, omega: Tensor) -> Tensor:
    """Eq. 9 for eq. 3's analytic flow of yaw rate ``omega``: the residual
    ``(ydot x - xdot y) = f y omega`` is the same along an image row, so the averaged curve is
    a sum over rows weighted by their valid-pixel counts, and its argmax is a bank entry next
    to ``omega``: only a window of ``2 k + 5`` entries around it is evaluated."""
    n_row = ok.sum(-1).to(omega.dtype)  # (B, H) valid pixels per row
    w = n_row / n_row.sum(-1, keepdim=True).clamp(min=1)
    fy_row = (f * y[:, 0]).reshape(-1, 1)  # (H, 1)
    a = fy_row.squeeze(-1) * omega.unsqueeze(-1)  # (B, H)
    bank, k = plan.bank, plan.neighbors
    nk = bank.shape[0]
    if plan.step is None:
        r = gaussian(a.unsqueeze(-1) - fy_row * bank, plan.scale)  # (B, H, K)
        return drop_floor((r * w.unsqueeze(-1)).sum(-2))
    width = min(nk, 2 * k + 5)
    j = torch.round((omega - bank[0]) / plan.step).clamp_(-1e6, 1e6).long()
    start = (j - (k + 2)).clamp(0, nk - width)
    cols = start.unsqueeze(-1) + torch.arange(width, device=omega.device)  # (B, width)
    shift = fy_row * bank[cols].unsqueeze(1)  # (B, H, width)
    r = gaussian(a.unsqueeze(-1) - shift, plan.scale)
    part = (r * w.unsqueeze(-1)).sum(-2)
    curve = torch.zeros(omega.shape[0], nk, dtype=omega.dtype, device=omega.device)
    return drop_floor(curve.scatter_(1, cols, part))


def _yaw_estimate(curve: Tensor, plan: BankPlan) -> YawRateEstimate:
    out = readout(curve, plan.bank, plan.neighbors, False, 0.0)
    return YawRateEstimate(out.value, out.peak, curve)


def yaw_rate_curve(
    flow: Tensor,
    x: Tensor,
    y: Tensor,
    f: float,
    params: FlowParams | None = None,
    *,
    valid: Tensor | None = None,
) -> Tensor:
    """Averaged yaw-rate tuning curve (eq. 9), ``mean_p exp(-r_k(p)^2 / (2 s_omega^2))``.

    ``r_k = (ydot x - xdot y) - f y omega_k``, i.e. the residual
    ``(ydot + x y omega_k/f) x - (xdot + (f^2 + x^2) omega_k/f) y`` with ``x^2 y`` cancelled.

    Args:
        flow: Optic flow ``(xdot, ydot)`` in image cm/frame.
        x: Image x coordinates.
        y: Image y coordinates (down).
        f: Focal length in cm.
        params: The bank ``yaw_bank_deg`` and width ``sigma_yaw_deg`` (default
            :class:`FlowParams`).
        valid: Pixels with a signal; non-finite flow is invalid either way.

    Shape:
        - flow: ``(B, 2, H, W)``; x, y: ``(H, W)``; valid: ``(B, H, W)`` bool
        - Output: ``(B, K)``, zero without valid pixels

    Example:
        >>> x, y = torch.meshgrid(torch.linspace(-.4, .4, 5), torch.linspace(-.4, .4, 5),
        ...                       indexing="xy")
        >>> flow = rotational_flow(x, y, 0.18, torch.tensor([math.radians(30)]))
        >>> int(yaw_rate_curve(flow, x, y, 0.18).argmax())  # bank[65] = 30 deg
        65
    """
    fl, xg, yg, ok = check_flow(flow, x, y, valid)
    plan = cast(_yaw_plan(params or FlowParams()), fl)
    return yaw_curve_kernel(fl, ok, xg, yg, check_positive("f", f), plan)


def yaw_rate(
    flow: Tensor,
    x: Tensor,
    y: Tensor,
    f: float,
    params: FlowParams | None = None,
    *,
    valid: Tensor | None = None,
) -> YawRateEstimate:
    """Yaw rate of the camera from optic flow (eq. 9).

    Args:
        flow: Optic flow in image cm/frame.
        x: Image x coordinates.
        y: Image y coordinates (down).
        f: Focal length in cm.
        params: Default :class:`FlowParams` (``yaw_bank_deg``, ``sigma_yaw_deg``,
            ``neighbors``).
        valid: Pixels with a signal.

    Returns:
        :class:`YawRateEstimate`; without valid pixels ``omega = 0``, confidence 0.

    Shape:
        - flow: ``(B, 2, H, W)``; x, y: ``(H, W)``; valid: ``(B, H, W)`` bool
        - Output: omega, confidence ``(B,)``; curve ``(B, K)``

    Example:
        >>> x, y = torch.meshgrid(torch.linspace(-.4, .4, 5), torch.linspace(-.4, .4, 5),
        ...                       indexing="xy")
        >>> flow = rotational_flow(x, y, 0.18, torch.tensor([math.radians(-12)]))
        >>> round(math.degrees(float(yaw_rate(flow, x, y, 0.18).omega[0])), 3)
        -12.0
    """
    fl, xg, yg, ok = check_flow(flow, x, y, valid)
    plan = cast(_yaw_plan(params or FlowParams()), fl)
    return _yaw_estimate(yaw_curve_kernel(fl, ok, xg, yg, check_positive("f", f), plan), plan)


# --------------------------------------------------------------------------------------------
# Eq. 10


def reciprocal_depth_kernel(
    fl: Tensor, ok: Tensor, r_xy: Tensor, plan: BankPlan
) -> ReciprocalDepthMap:
    """Eq. 10 on trusted inputs (``r_xy = |(x, y)|``; ``plan``: :func:`flow_plan`'s ``depth``
    in ``fl``'s dtype, read out on its window where it has one)."""
    ok = ok & (r_xy > 0)
    ratio = torch.hypot(fl[:, 0], fl[:, 1]) / torch.where(r_xy > 0, r_xy, 1.0)
    ratio = torch.where(ok, ratio, 1.0)
    mag = per_element_readout(ratio, plan, True)
    return ReciprocalDepthMap(torch.where(ok, mag, 0.0), ok)


def reciprocal_depth(
    flow_t: Tensor,
    x: Tensor,
    y: Tensor,
    params: FlowParams | None = None,
    *,
    valid: Tensor | None = None,
) -> ReciprocalDepthMap:
    """Per-pixel ``|V|`` from the translational flow (eq. 10).

    Each pixel tunes ``log|(xt, yt)| - log|(x, y)|`` against ``log V_k`` with width ``s_V``
    and is read out on its own curve (:func:`layers.tuning.gaussian_readout`: only the
    window of bank entries around the nearest one is evaluated).

    Args:
        flow_t: Translational flow ``(xt, yt)`` (:func:`translational_flow`).
        x: Image x coordinates.
        y: Image y coordinates (down).
        params: Default :class:`FlowParams` (``reciprocal_depth_bank``,
            ``sigma_reciprocal_depth``, ``depth_neighbors``).
        valid: Pixels with a signal; the image centre ``|(x, y)| = 0`` and non-finite flow
            are invalid either way.

    Returns:
        :class:`ReciprocalDepthMap`; ``magnitude`` is 0 at invalid pixels, and a pixel with
        zero translational flow reads the bank's lower end.

    Shape:
        - flow_t: ``(B, 2, H, W)``; x, y: ``(H, W)``; valid: ``(B, H, W)`` bool
        - Output: two ``(B, H, W)`` tensors

    Example:
        >>> x = torch.tensor([[0.1, -0.2]], dtype=torch.float64)
        >>> y = torch.tensor([[0.3, 0.3]], dtype=torch.float64)
        >>> flow_t = 0.5 * torch.stack([x, y]).unsqueeze(0)  # V = 0.5
        >>> reciprocal_depth(flow_t, x, y).magnitude  # 0.5 quantised by the 245-entry bank
        tensor([[[0.5069, 0.5069]]], dtype=torch.float64)
    """
    fl, xg, yg, ok = check_flow(flow_t, x, y, valid)
    plan = cast(_depth_plan(params or FlowParams()), fl)
    return reciprocal_depth_kernel(fl, ok, torch.hypot(xg, yg), plan)


# --------------------------------------------------------------------------------------------
# Eq. 11


def _ground_samples(
    fl: Tensor, use: Tensor, xg: Tensor, yg: Tensor, f: float, hcam: Tensor | float
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Eq. 11's samples on the pixels ``use``: ``(u, weight, row, count)``.

    ``u = log|t| - log(|y| |(x, y)| / (hcam f))`` is the log of the speed each pixel implies,
    its weight ``|cos| / count`` the rectified cosine to the template direction
    ``sign(y) (x, y)`` over the frame's pixel count, and its row ``b`` (positive cosine) or
    ``B + b`` (negative): the rectification gives each pixel to one sign only.
    """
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
    plan: SpeedPlan, windowed: bool = False,
) -> SpeedEstimate:  # fmt: skip
    """Eq. 11 on trusted inputs (``use``: ground pixels with a signal and ``y != 0``;
    ``plan`` in ``fl``'s dtype).

    On the CPU, or ``windowed``, only the ground pixels are gathered
    (:func:`_ground_samples`) and summed one after the other; ``windowed`` evaluates only the
    bank window the read-out needs (:func:`layers.tuning.window_curve`: the distance-only
    path). Elsewhere every pixel is tuned and the others weigh 0, which reads nothing back
    from the device (and runs on ``meta`` tensors)."""
    bsz = fl.shape[0]
    m = plan.mags
    if windowed or fl.device.type == "cpu":
        u, w, rows, _ = _ground_samples(fl, use, x, y, f, hcam)
        step = m.step if windowed else None
        acc = window_curve(u, w, rows, 2 * bsz, m.coords, step, m.scale, m.neighbors + 2)
        pos, neg = acc[:bsz], acc[bsz:]
    else:
        u, w, negative = _dense_ground_samples(fl, use, x, y, f, hcam)
        g = gaussian(u.unsqueeze(-1) - m.coords, m.scale)  # (B, P, U)
        pos = (g * (w * ~negative).unsqueeze(-1)).sum(1)
        neg = (g * (w * negative).unsqueeze(-1)).sum(1)
    curve = drop_floor(torch.where(plan.positive, pos[:, plan.inverse], neg[:, plan.inverse]))
    out = signed_readout(curve, plan.positive, plan.log_abs, m.neighbors, 0.0)
    return SpeedEstimate(out.value, out.peak, curve)


def _dense_ground_samples(
    fl: Tensor, use: Tensor, xg: Tensor, yg: Tensor, f: float, hcam: Tensor | float
) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`_ground_samples` for every pixel: ``(u, weight, negative)``, each ``(B, P)``,
    weight 0 off the pixels ``use``."""
    bsz = fl.shape[0]
    m = use.reshape(bsz, -1)
    xt, yt = fl[:, 0].reshape(bsz, -1), fl[:, 1].reshape(bsz, -1)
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
    return u, cos.abs() / count, cos < 0


def translational_speed(
    flow_t: Tensor,
    x: Tensor,
    y: Tensor,
    f: float,
    ground: Tensor,
    params: FlowParams | None = None,
    *,
    hcam: float = 10.0,
    valid: Tensor | None = None,
) -> SpeedEstimate:
    """Signed total translational speed ``vt = vz - a omega`` from the ground flow (eq. 11).

    On a ground pixel the template for ``vt_k`` is ``vt_k / (hcam f) (x y, y^2)``; the
    response is ``relu(cos angle(t, template)) * exp(-(log|t| - log|template|)^2 /
    (2 s_v^2))``, averaged over ground pixels. The cosine only depends on the template's sign
    and the Gaussian only on ``|vt_k|``, so each distinct ``|vt_k|`` is evaluated once per
    pixel, and only on ground pixels. The read-out is
    :func:`layers.tuning.signed_tuning_readout`.

    Args:
        flow_t: Translational flow ``(xt, yt)`` in image cm/frame.
        x: Image x coordinates.
        y: Image y coordinates (down; the ground is at ``y > 0``).
        f: Focal length in cm.
        ground: Ground pixels (segmentation of the ``|V|`` map).
        params: Default :class:`FlowParams` (``speed_bank``, ``sigma_speed``,
            ``neighbors``).
        hcam: The camera's height above the ground in cm (10).
        valid: Pixels with a signal (optional; ground pixels are valid already).

    Returns:
        :class:`SpeedEstimate`; without ground pixels (e.g. within about 3.6 cm of a wall)
        ``vt`` is undefined: 0 with confidence 0.

    Shape:
        - flow_t: ``(B, 2, H, W)``; x, y: ``(H, W)``; ground, valid: ``(B, H, W)`` bool
        - Output: v_trans, confidence ``(B,)``; curve ``(B, K)``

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
    gr = check_bool_mask("ground", ground, "flow_t[:, 0]", ok.shape, _IMG)
    plan = cast(_speed_plan(params or FlowParams()), fl)
    h = as_scalar("hcam", hcam, fl)
    return translational_speed_kernel(fl, gr & ok & (yg != 0), xg, yg, check_positive("f", f),
                                      h, plan)  # fmt: skip


# --------------------------------------------------------------------------------------------
# Eq. 12


def _flow_ranges(
    fl: Tensor, use: Tensor, yg: Tensor, columns: Columns, cos_b: Tensor, vt: Tensor,
    defined: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:  # fmt: skip
    """Eq. 12's samples: the ranges ``|vt| |(x, y)| / (|t| cos beta)`` at the direction columns
    and which count (``use`` on both interpolated pixels, ``|(x, y)| > 0``, ``vt`` defined);
    a sample without translational flow is infinitely far (it responds 0 and still counts).
    Also the wall samples that have translational flow, whether ``vt`` is defined or not
    (for :func:`_no_ground`).

    Shape:
        - fl: ``(B, 2, H, W)``; use: ``(B, H, W)``; yg: ``(H, W)``; cos_b: ``(L, 1)``;
          vt, defined: ``(B,)``
        - Output: ranges, mask, moving wall samples ``(B, L, H)``
    """
    t_col = sample_columns(torch.hypot(fl[:, 0], fl[:, 1]), columns)  # (B, L, H)
    r_xy = torch.hypot(columns.x.unsqueeze(-1), yg[:, 0])  # (L, H)
    walls = sample_column_mask(use, columns) & (r_xy > 0)
    mask = walls & defined.view(-1, 1, 1)
    moving = t_col > 0
    speed = torch.where(defined, vt.abs(), 1.0).view(-1, 1, 1)
    num = speed * torch.where(r_xy > 0, r_xy, 1.0)
    den = torch.where(moving, t_col, 1.0) * cos_b
    return torch.where(moving, num / den, math.inf), mask, walls & moving


def _visibility_bound(yg: Tensor, f: float, hcam: Tensor | float, cos_b: Tensor) -> Tensor:
    """``f hcam / (y cos beta)`` ``(L, H)`` for every image row: a wall seen in a row hides
    the floor, which that row would see at depth ``f hcam / y``, so the wall is at most
    this range away along ``beta`` (``inf`` for rows not below the horizon)."""
    y = yg[:, 0]
    bound = (f * hcam) / (y * cos_b.reshape(-1, 1))
    return torch.where(y > 0, bound, math.inf)


def _no_ground(walls: Tensor, defined: Tensor, bound: Tensor) -> tuple[Tensor, Tensor]:
    """``(bounded, distance)`` ``(B, L)``: the directions of frames without ``vt`` whose
    column has a wall sample with translational flow (``walls``, ``(B, L, H)``: without
    motion nothing is seen to be near) below the horizon, and the bound at the column's
    lowest such sample (the tightest)."""
    rows = torch.arange(walls.shape[-1], device=walls.device)
    low = torch.where(walls, rows, -1).amax(-1)  # (B, L), -1: no wall sample
    b = bound.expand(walls.shape).gather(-1, low.clamp(min=0).unsqueeze(-1)).squeeze(-1)
    bounded = (low >= 0) & ~defined.view(-1, 1) & torch.isfinite(b)
    return bounded, b


def flow_wall_distance_kernel(
    fl: Tensor, use: Tensor, y: Tensor, columns: Columns, cos_b: Tensor, vt: Tensor,
    defined: Tensor, plan: BankPlan, bound: Tensor | None, windowed: bool = False,
) -> FlowDistanceEstimate:  # fmt: skip
    """Eq. 12 on trusted inputs (``use``: wall pixels with a signal; ``defined``: frames with
    a finite ``vt``; ``plan``: the distance bank in ``fl``'s dtype; ``bound``: the visibility
    limits of :attr:`FlowParams.no_ground` ``"bound"``, or ``None`` for ``"far"``;
    ``windowed``: :func:`layers.stereo.log_distance_curve`'s distance-only evaluation)."""
    ranges, mask, walls = _flow_ranges(fl, use, y, columns, cos_b, vt, defined)
    curve = log_distance_curve(ranges, mask, plan, windowed)
    out = readout(curve, plan.coords, plan.neighbors, True, plan.bank[-1])
    if bound is None:
        return FlowDistanceEstimate(out.value, out.peak, curve, torch.zeros_like(mask[..., 0]))
    bounded, b = _no_ground(walls, defined, bound)
    return FlowDistanceEstimate(torch.where(bounded, b, out.value), out.peak, curve, bounded)


def _wall_inputs(
    fl: Tensor, ok: Tensor, wall: object, v_trans: object, v_trans_valid: object
) -> tuple[Tensor, Tensor, Tensor]:
    """The checked ``(wall & ok, vt, defined)`` of eq. 12's arguments."""
    wl = check_bool_mask("wall", wall, "flow_t[:, 0]", ok.shape, _IMG)
    vt = check_floating("v_trans", check_shape("v_trans", v_trans, ("B",), {"B": fl.shape[0]}))
    vt = vt.to(fl)
    if v_trans_valid is None:
        defined = vt != 0
    else:
        defined = check_bool_mask("v_trans_valid", v_trans_valid, "v_trans", vt.shape, ("B",))
    return wl & ok, vt, defined & torch.isfinite(vt)


def flow_wall_distance(
    flow_t: Tensor,
    x: Tensor,
    y: Tensor,
    f: float,
    v_trans: Tensor,
    wall: Tensor,
    params: FlowParams | None = None,
    *,
    directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    v_trans_valid: Tensor | None = None,
    valid: Tensor | None = None,
    hcam: float = 10.0,
) -> FlowDistanceEstimate:
    """Wall distance along each visual direction from the translational flow (eq. 12).

    Over wall samples of the column ``x = f tan(beta)`` (``|(xt, yt)|`` interpolated
    linearly between pixel columns, a row counting where both pixels are wall), the implied
    range ``R = |vt| |(x, y)| / (|(xt, yt)| cos beta)`` is tuned against the distance bank:
    ``exp(-(log|t| - log|vt / Z_k (x, y)|)^2 / (2 sd^2))`` with ``Z_k = d_k cos beta`` is the
    same Gaussian.

    Args:
        flow_t: Translational flow in image cm/frame.
        x: Image x coordinates.
        y: Image y coordinates (down).
        f: Focal length in cm.
        v_trans: Translational speed ``vt`` in cm/frame (only ``|vt|`` enters).
        wall: Wall pixels (segmentation of the ``|V|`` map).
        params: Default :class:`FlowParams` (``distance_bank``, ``sigma_distance``,
            ``neighbors``).
        directions_deg: Visual directions, deg, positive to the right.
        v_trans_valid: Frames whose ``vt`` is defined; default ``v_trans != 0``. Frames
            without it follow :attr:`FlowParams.no_ground`.
        valid: Pixels with a signal (optional; wall pixels are valid already).
        hcam: The camera's height above the ground in cm (10), for the visibility bound.

    Returns:
        :class:`FlowDistanceEstimate`; "far" (``bank[-1]``, 100 cm) with confidence 0
        where a direction has no wall sample, and where ``vt`` is undefined unless the
        direction is ``bounded``.

    Shape:
        - flow_t: ``(B, 2, H, W)``; x, y: ``(H, W)``; v_trans, v_trans_valid: ``(B,)``;
          wall, valid: ``(B, H, W)`` bool
        - Output: distance, confidence ``(B, L)``; curve ``(B, L, K)``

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
    plan = cast(flow_plan(p, xg, yg, f, hcam, directions_deg), fl)
    return flow_wall_distance_kernel(fl, use, plan.y, plan.columns, plan.cos_b, vt, defined,
                                     plan.distance, plan.bound)  # fmt: skip


# --------------------------------------------------------------------------------------------
# Module twins: their buffers are the tensors of a FlowPlan


class _FlowModule(PlanModule):
    """A flow template model on one pixel grid; its buffers are a :class:`FlowPlan`'s."""

    x: Tensor
    y: Tensor

    def __init__(
        self, x: Tensor, y: Tensor, f: float | None, params: FlowParams | None, hcam: float = 10.0,
        directions_deg: Sequence[float] | Tensor | None = None,
    ) -> None:  # fmt: skip
        self.params = params or FlowParams()
        xg, yg = check_grid(x, y)
        super().__init__(flow_plan(self.params, xg, yg, 1.0 if f is None else f, hcam,
                                   directions_deg))  # fmt: skip
        self.f = self._template.f

    def _inputs(self, flow: Tensor, valid: Tensor | None) -> tuple[Tensor, Tensor, FlowPlan]:
        fl, _, _, ok = check_flow(flow, self.x, self.y, valid)
        return fl, ok, self.plan_for(fl)


class YawRate(_FlowModule):
    """Module twin of :func:`yaw_rate` (eq. 9).

    Args:
        x: Image x coordinates, ``(H, W)``.
        y: Image y coordinates (down), ``(H, W)``.
        f: Focal length in cm.
        params: Default :class:`FlowParams`.

    Shape:
        - flow: ``(B, 2, H, W)``; valid: ``(B, H, W)`` bool or ``None``
        - Output: :class:`YawRateEstimate`

    Example:
        >>> y, x = torch.meshgrid(torch.linspace(-.4, .4, 5), torch.linspace(-.4, .4, 5),
        ...                       indexing="ij")
        >>> m = YawRate(x, y, 0.18)
        >>> m.yaw_bank.shape, round(math.degrees(float(m.yaw_bank[65])), 6)
        (torch.Size([101]), 30.0)
    """

    def __init__(self, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None) -> None:
        super().__init__(x, y, f, params)

    def forward(self, flow: Tensor, valid: Tensor | None = None) -> YawRateEstimate:
        fl, ok, p = self._inputs(flow, valid)
        return _yaw_estimate(yaw_curve_kernel(fl, ok, p.x, p.y, p.f, p.yaw), p.yaw)


class ReciprocalDepth(_FlowModule):
    """Module twin of :func:`reciprocal_depth` (eq. 10): per-pixel ``|V|``.

    Args:
        x: Image x coordinates, ``(H, W)``.
        y: Image y coordinates, ``(H, W)``.
        params: Default :class:`FlowParams`.

    Shape:
        - flow_t: ``(B, 2, H, W)``; valid: ``(B, H, W)`` bool or ``None``
        - Output: :class:`ReciprocalDepthMap`

    Example:
        >>> y, x = torch.meshgrid(torch.linspace(-.4, .4, 4), torch.linspace(-.4, .4, 4),
        ...                       indexing="ij")
        >>> m = ReciprocalDepth(x, y)
        >>> m(0.3 * torch.stack([x, y]).unsqueeze(0)).magnitude.shape
        torch.Size([1, 4, 4])
    """

    def __init__(self, x: Tensor, y: Tensor, params: FlowParams | None = None) -> None:
        super().__init__(x, y, None, params)

    def forward(self, flow_t: Tensor, valid: Tensor | None = None) -> ReciprocalDepthMap:
        fl, ok, p = self._inputs(flow_t, valid)
        return reciprocal_depth_kernel(fl, ok, p.r_xy, p.depth)


class TranslationalSpeed(_FlowModule):
    """Module twin of :func:`translational_speed` (eq. 11).

    Args:
        x: Image x coordinates, ``(H, W)``.
        y: Image y coordinates (down), ``(H, W)``.
        f: Focal length in cm.
        params: Default :class:`FlowParams`.
        hcam: The camera's height above the ground in cm (10).

    Shape:
        - flow_t: ``(B, 2, H, W)``; ground, valid: ``(B, H, W)`` bool
        - Output: :class:`SpeedEstimate`

    Example:
        >>> y, x = torch.meshgrid(torch.linspace(-.4, .4, 4), torch.linspace(-.4, .4, 4),
        ...                       indexing="ij")
        >>> TranslationalSpeed(x, y, 0.18).speed_bank.shape
        torch.Size([180])
    """

    def __init__(
        self, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None, *,
        hcam: float = 10.0,
    ) -> None:  # fmt: skip
        super().__init__(x, y, f, params, hcam)

    def forward(self, flow_t: Tensor, ground: Tensor, valid: Tensor | None = None) -> SpeedEstimate:
        fl, ok, p = self._inputs(flow_t, valid)
        gr = check_bool_mask("ground", ground, "flow_t[:, 0]", ok.shape, _IMG)
        return translational_speed_kernel(fl, gr & ok & p.y_nonzero, p.x, p.y, p.f, p.hcam,
                                          p.speed)  # fmt: skip


class FlowWallDistance(_FlowModule):
    """Module twin of :func:`flow_wall_distance` (eq. 12).

    The direction columns are found once, when the module is built.

    Args:
        x: Image x coordinates, ``(H, W)``.
        y: Image y coordinates (down), ``(H, W)``.
        f: Focal length in cm.
        params: Default :class:`FlowParams`.
        directions_deg: Visual directions, deg, positive to the right (``(60, 0, -60)``).
        hcam: The camera's height above the ground in cm (10), for the visibility bound.

    Shape:
        - flow_t: ``(B, 2, H, W)``; v_trans, v_trans_valid: ``(B,)``; wall, valid:
          ``(B, H, W)`` bool
        - Output: :class:`FlowDistanceEstimate`

    Example:
        >>> y, x = torch.meshgrid(torch.linspace(-.4, .4, 5), torch.linspace(-.4, .4, 5),
        ...                       indexing="ij")
        >>> FlowWallDistance(x, y, 0.18).directions_deg.tolist()
        [60.0, 0.0, -60.0]
    """

    def __init__(
        self, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None, *,
        directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG, hcam: float = 10.0,
    ) -> None:  # fmt: skip
        super().__init__(x, y, f, params, hcam, directions_deg)

    def forward(
        self,
        flow_t: Tensor,
        v_trans: Tensor,
        wall: Tensor,
        v_trans_valid: Tensor | None = None,
        valid: Tensor | None = None,
    ) -> FlowDistanceEstimate:
        fl, ok, p = self._inputs(flow_t, valid)
        use, vt, defined = _wall_inputs(fl, ok, wall, v_trans, v_trans_valid)
        assert p.columns is not None and p.cos_b is not None
        return flow_wall_distance_kernel(fl, use, p.y, p.columns, p.cos_b, vt, defined,
                                         p.distance, p.bound)  # fmt: skip
