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
from torch import Tensor, nn

from layers.checks import (
    InputError,
    as_scalar,
    check_bool_mask,
    check_floating,
    check_grid,
    check_positive,
    check_shape,
)
from layers.params import FlowParams
from layers.stereo import (
    DEFAULT_DIRECTIONS_DEG,
    Columns,
    _log_distance,
    direction_columns,
    directions_tensor,
    sample_column_mask,
    sample_columns,
)
from layers.tuning import (
    _gaussian_readout,
    _readout,
    _signed_readout,
    _uniform_step,
    _Window,
    _window,
    drop_floor,
    exp_floor,
    gauss_of_difference,
)

__all__ = [
    "FlowDistanceEstimate",
    "FlowWallDistance",
    "ReciprocalDepth",
    "ReciprocalDepthMap",
    "SpeedEstimate",
    "TranslationalSpeed",
    "YawRate",
    "YawRateEstimate",
    "flow_wall_distance",
    "reciprocal_depth",
    "rotational_flow",
    "translational_flow",
    "translational_speed",
    "yaw_rate",
    "yaw_rate_curve",
]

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


def _check_flow(flow: object, x: Tensor, y: Tensor, valid: Tensor | None) -> tuple[Tensor, ...]:
    """The flow with invalid and non-finite pixels zeroed, the grid in its dtype, and the
    valid pixels."""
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
    om = omega.reshape(-1, 1, 1)
    return torch.stack([-om * (fv * fv + x * x) / fv, -om * (x * y) / fv], dim=1)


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


def _yaw_curve(fl: Tensor, ok: Tensor, xg: Tensor, yg: Tensor, f: float, om: Tensor,
               scale: Tensor) -> Tensor:  # fmt: skip
    """Eq. 9's averaged curve on trusted inputs (``fl`` zero where not ``ok``; ``om`` the
    bank in rad/frame; ``scale = 1 / (2 s_omega^2)``)."""
    b = fl.shape[0]
    p = xg.numel()
    a = (fl[:, 1] * xg - fl[:, 0] * yg).reshape(b, p)  # (B, P)
    w = ok.reshape(b, p).to(fl.dtype)
    w = w / w.sum(-1, keepdim=True).clamp(min=1)
    # float64 without autograd: the expanded exponent (float32 would lose too many digits)
    if fl.dtype == torch.float64 and not (fl.requires_grad or scale.requires_grad):
        return drop_floor(_yaw_curve_expanded(a, (f * yg).reshape(-1), om, w, scale))
    shift = (f * yg).reshape(-1, 1) * om  # (P, K): f y omega_k
    rows = max(1, _CHUNK // max(1, shift.numel()))
    parts = [a.new_zeros(0, om.shape[0])]  # an empty batch has an empty curve
    for b0 in range(0, b, rows):  # chunks of frames bound the (frames, P, K) temporary
        r = gauss_of_difference(a[b0 : b0 + rows].unsqueeze(-1) - shift, scale)
        # Product and sum, not bmm: the result of a frame must not depend on its batch.
        parts.append((r * w[b0 : b0 + rows].unsqueeze(-1)).sum(-2))
    return drop_floor(torch.cat(parts, dim=0))


def _yaw_curve_expanded(a: Tensor, c: Tensor, om: Tensor, w: Tensor, scale: Tensor) -> Tensor:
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


def _yaw_terms(params: FlowParams, like: Tensor) -> tuple[Tensor, Tensor]:
    """The yaw bank in rad/frame and ``1 / (2 s_omega^2)``, in ``like``'s dtype and device."""
    bank = torch.deg2rad(params.yaw_bank_deg.values()).to(like)
    s = math.radians(params.sigma_yaw_deg)
    return bank, torch.tensor(1.0 / (2 * s * s), dtype=like.dtype, device=like.device)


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
    fl, xg, yg, ok = _check_flow(flow, x, y, valid)
    om, scale = _yaw_terms(params or FlowParams(), fl)
    return _yaw_curve(fl, ok, xg, yg, check_positive("f", f), om, scale)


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
    p = params or FlowParams()
    fl, xg, yg, ok = _check_flow(flow, x, y, valid)
    om, scale = _yaw_terms(p, fl)
    curve = _yaw_curve(fl, ok, xg, yg, check_positive("f", f), om, scale)
    out = _readout(curve, om, p.neighbors, False, 0.0)
    return YawRateEstimate(out.value, out.peak, curve)


# --------------------------------------------------------------------------------------------
# Eq. 10


def _reciprocal_depth(
    fl: Tensor, ok: Tensor, r_xy: Tensor, bank: Tensor, g: Tensor, scale: Tensor | float,
    neighbors: int, window: _Window | None,
) -> ReciprocalDepthMap:  # fmt: skip
    """Eq. 10 on trusted inputs (``g = log bank``, ``r_xy = |(x, y)|``)."""
    ok = ok & (r_xy > 0)
    ratio = torch.hypot(fl[:, 0], fl[:, 1]) / torch.where(r_xy > 0, r_xy, 1.0)
    ratio = torch.where(ok, ratio, 1.0)
    mag = _gaussian_readout(ratio, g, bank, scale, neighbors, True, window)
    return ReciprocalDepthMap(torch.where(ok, mag, 0.0), ok)


def _depth_terms(params: FlowParams, like: Tensor) -> tuple[Tensor, Tensor, Tensor, _Window | None]:
    """The ``V_k`` bank, its logs, ``1 / (2 s_V^2)`` and its read-out window."""
    bank = params.reciprocal_depth_bank.values(like.dtype, like.device)
    g = torch.log(bank)
    s = params.sigma_reciprocal_depth
    step = _uniform_step(g)
    window = None if step is None else _window(g, step, params.depth_neighbors)
    return bank, g, torch.tensor(1.0 / (2 * s * s), dtype=like.dtype, device=like.device), window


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
    p = params or FlowParams()
    fl, xg, yg, ok = _check_flow(flow_t, x, y, valid)
    bank, g, scale, window = _depth_terms(p, fl)
    return _reciprocal_depth(fl, ok, torch.hypot(xg, yg), bank, g, scale, p.depth_neighbors,
                             window)  # fmt: skip


# --------------------------------------------------------------------------------------------
# Eq. 11


class _SpeedBank(NamedTuple):
    """The signed speed bank split for eq. 11: its distinct magnitudes (log), the magnitude
    of each signed entry, the entries' signs and ``log|vt_k|``."""

    log_mags: Tensor
    inverse: Tensor
    positive: Tensor
    log_abs: Tensor


def _speed_bank(bank: Tensor) -> _SpeedBank:
    if not bool((bank != 0).all()):
        raise InputError("speed_bank: the signed speed bank must not contain 0")
    mags, inverse = torch.unique(bank.abs(), return_inverse=True)
    return _SpeedBank(torch.log(mags), inverse, bank > 0, torch.log(bank.abs()))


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


def _translational_speed(
    fl: Tensor, use: Tensor, xg: Tensor, yg: Tensor, f: float, hcam: Tensor | float,
    sb: _SpeedBank, scale: Tensor | float, neighbors: int,
) -> SpeedEstimate:  # fmt: skip
    """Eq. 11 on trusted inputs (``use``: ground pixels with a signal and ``y != 0``).

    On the CPU only the ground pixels are gathered (:func:`_ground_samples`); elsewhere
    every pixel is tuned and the others weigh 0, which reads nothing back from the device
    (and runs on ``meta`` tensors)."""
    bsz = fl.shape[0]
    if fl.device.type == "cpu":
        u, w, rows, _ = _ground_samples(fl, use, xg, yg, f, hcam)
        g = gauss_of_difference(u.unsqueeze(-1) - sb.log_mags, scale)  # (P, U)
        contrib = g.mul_(w.unsqueeze(-1)) if not g.requires_grad else g * w.unsqueeze(-1)
        acc = torch.zeros(2 * bsz, sb.log_mags.shape[0], dtype=fl.dtype, device=fl.device)
        acc = acc.index_add(0, rows, contrib)
        pos, neg = acc[:bsz], acc[bsz:]
    else:
        u, w, negative = _dense_ground_samples(fl, use, xg, yg, f, hcam)
        g = gauss_of_difference(u.unsqueeze(-1) - sb.log_mags, scale)  # (B, P, U)
        pos = (g * (w * ~negative).unsqueeze(-1)).sum(1)
        neg = (g * (w * negative).unsqueeze(-1)).sum(1)
    curve = drop_floor(torch.where(sb.positive, pos[:, sb.inverse], neg[:, sb.inverse]))
    out = _signed_readout(curve, sb.positive, sb.log_abs, neighbors, 0.0)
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
    p = params or FlowParams()
    fl, xg, yg, ok = _check_flow(flow_t, x, y, valid)
    gr = check_bool_mask("ground", ground, "flow_t[:, 0]", ok.shape, _IMG)
    fv = check_positive("f", f)
    h = as_scalar("hcam", hcam, fl)
    sb = _speed_bank(p.speed_bank.values(fl.dtype, fl.device))
    s = p.sigma_speed
    return _translational_speed(fl, gr & ok & (yg != 0), xg, yg, fv, h, sb, 1.0 / (2 * s * s),
                                p.neighbors)  # fmt: skip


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


def _flow_wall_distance(
    fl: Tensor, use: Tensor, yg: Tensor, columns: Columns, cos_b: Tensor, vt: Tensor,
    defined: Tensor, bank: Tensor, scale: Tensor | float, neighbors: int,
    bound: Tensor | None,
) -> FlowDistanceEstimate:  # fmt: skip
    """Eq. 12 on trusted inputs (``use``: wall pixels with a signal; ``bound``: the
    visibility limits of :attr:`FlowParams.no_ground` ``"bound"``, or ``None`` for
    ``"far"``)."""
    ranges, mask, walls = _flow_ranges(fl, use, yg, columns, cos_b, vt, defined)
    log_bank = torch.log(bank)
    curve = _log_distance(ranges, mask, log_bank, scale)
    out = _readout(curve, log_bank, neighbors, True, bank[-1])
    if bound is None:
        return FlowDistanceEstimate(out.value, out.peak, curve, torch.zeros_like(mask[..., 0]))
    bounded, b = _no_ground(walls, defined, bound)
    return FlowDistanceEstimate(torch.where(bounded, b, out.value), out.peak, curve, bounded)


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
    fl, xg, yg, ok = _check_flow(flow_t, x, y, valid)
    wl = check_bool_mask("wall", wall, "flow_t[:, 0]", ok.shape, _IMG)
    fv = check_positive("f", f)
    bsz = fl.shape[0]
    vt = check_floating("v_trans", check_shape("v_trans", v_trans, ("B",), {"B": bsz}))
    vt = vt.to(fl)
    if v_trans_valid is None:
        defined = vt != 0
    else:
        defined = check_bool_mask("v_trans_valid", v_trans_valid, "v_trans", vt.shape, ("B",))
    cols = direction_columns(xg, fv, directions_deg)
    cols = Columns(cols.column, cols.weight.to(fl), cols.x.to(fl))
    betas = torch.deg2rad(directions_tensor(directions_deg)).to(fl)
    s = p.sigma_distance
    cos_b = torch.cos(betas).unsqueeze(-1)
    bound = None
    if p.no_ground == "bound":
        bound = _visibility_bound(yg, fv, check_positive("hcam", hcam), cos_b)
    return _flow_wall_distance(
        fl, wl & ok, yg, cols, cos_b, vt, defined & torch.isfinite(vt),
        p.distance_bank.values(fl.dtype, fl.device), 1.0 / (2 * s * s), p.neighbors, bound,
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# Module twins


class _GridModule(nn.Module):
    """A flow template model on one pixel grid: the grid and the parameters' banks as buffers."""

    x: Tensor
    y: Tensor

    def __init__(self, x: Tensor, y: Tensor, f: float | None, params: FlowParams | None) -> None:
        super().__init__()
        xg, yg = check_grid(x, y)
        self.register_buffer("x", xg.clone(), persistent=False)
        self.register_buffer("y", yg.clone(), persistent=False)
        self.f = 1.0 if f is None else check_positive("f", f)
        self.params = params or FlowParams()

    def _buffer(self, name: str, value: Tensor) -> None:
        self.register_buffer(name, value.to(self.x.device), persistent=False)


class YawRate(_GridModule):
    """Module twin of :func:`yaw_rate` (eq. 9).

    Args:
        x: Image x coordinates, ``(H, W)``.
        y: Image y coordinates (down), ``(H, W)``.
        f: Focal length in cm.
        params: Default :class:`FlowParams`.

    Attributes:
        bank: ``(K,)`` buffer, the yaw rates in rad/frame.

    Shape:
        - flow: ``(B, 2, H, W)``; valid: ``(B, H, W)`` bool or ``None``
        - Output: :class:`YawRateEstimate`

    Example:
        >>> y, x = torch.meshgrid(torch.linspace(-.4, .4, 5), torch.linspace(-.4, .4, 5),
        ...                       indexing="ij")
        >>> m = YawRate(x, y, 0.18)
        >>> m.bank.shape, round(math.degrees(float(m.bank[65])), 6)
        (torch.Size([101]), 30.0)
    """

    bank: Tensor
    scale: Tensor

    def __init__(self, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None) -> None:
        super().__init__(x, y, f, params)
        bank, scale = _yaw_terms(self.params, self.x)
        self._buffer("bank", bank)
        self._buffer("scale", scale)

    def forward(self, flow: Tensor, valid: Tensor | None = None) -> YawRateEstimate:
        fl, xg, yg, ok = _check_flow(flow, self.x, self.y, valid)
        om = self.bank.to(fl)
        curve = _yaw_curve(fl, ok, xg, yg, self.f, om, self.scale.to(fl))
        out = _readout(curve, om, self.params.neighbors, False, 0.0)
        return YawRateEstimate(out.value, out.peak, curve)


class ReciprocalDepth(_GridModule):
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

    bank: Tensor
    scale: Tensor
    r_xy: Tensor
    tuned: Tensor
    coords: Tensor

    def __init__(self, x: Tensor, y: Tensor, params: FlowParams | None = None) -> None:
        super().__init__(x, y, None, params)
        bank, _, scale, window = _depth_terms(self.params, torch.zeros((), dtype=torch.float64))
        self._buffer("bank", bank)
        self._buffer("scale", scale)
        self._buffer("r_xy", torch.hypot(self.x, self.y))
        self._step = None if window is None else window.step
        if window is not None:
            self._buffer("tuned", window.tuned)
            self._buffer("coords", window.coords)

    def forward(self, flow_t: Tensor, valid: Tensor | None = None) -> ReciprocalDepthMap:
        fl, _, _, ok = _check_flow(flow_t, self.x, self.y, valid)
        bank = self.bank.to(fl)
        g = torch.log(bank)
        window = None
        if self._step is not None:
            window = _Window(g[0], self._step, g.shape[0], self.tuned.to(fl), self.coords.to(fl))
        return _reciprocal_depth(fl, ok, self.r_xy.to(fl), bank, g, self.scale.to(fl),
                                 self.params.depth_neighbors, window)  # fmt: skip


class TranslationalSpeed(_GridModule):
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
        >>> TranslationalSpeed(x, y, 0.18).bank.shape
        torch.Size([180])
    """

    bank: Tensor
    hcam: Tensor
    log_mags: Tensor
    inverse: Tensor
    positive: Tensor
    log_abs: Tensor

    def __init__(
        self, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None, *,
        hcam: float = 10.0,
    ) -> None:  # fmt: skip
        super().__init__(x, y, f, params)
        bank = self.params.speed_bank.values()
        self._buffer("bank", bank)
        self._buffer("hcam", torch.tensor(check_positive("hcam", hcam), dtype=torch.float64))
        for name, value in _speed_bank(bank)._asdict().items():
            self._buffer(name, value)

    def forward(self, flow_t: Tensor, ground: Tensor, valid: Tensor | None = None) -> SpeedEstimate:
        fl, xg, yg, ok = _check_flow(flow_t, self.x, self.y, valid)
        gr = check_bool_mask("ground", ground, "flow_t[:, 0]", ok.shape, _IMG)
        sb = _SpeedBank(self.log_mags.to(fl), self.inverse, self.positive, self.log_abs.to(fl))
        s = self.params.sigma_speed
        return _translational_speed(fl, gr & ok & (yg != 0), xg, yg, self.f, self.hcam.to(fl),
                                    sb, 1.0 / (2 * s * s), self.params.neighbors)  # fmt: skip


class FlowWallDistance(_GridModule):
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

    bank: Tensor
    directions_deg: Tensor
    column: Tensor
    weight: Tensor
    column_x: Tensor
    cos_b: Tensor
    bound: Tensor

    def __init__(
        self, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None, *,
        directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG, hcam: float = 10.0,
    ) -> None:  # fmt: skip
        super().__init__(x, y, f, params)
        dirs = directions_tensor(directions_deg)
        cols = direction_columns(self.x, self.f, dirs)
        self._buffer("directions_deg", dirs)
        self._buffer("bank", self.params.distance_bank.values())
        self._buffer("column", cols.column)
        self._buffer("weight", cols.weight)
        self._buffer("column_x", cols.x)
        self._buffer("cos_b", torch.cos(torch.deg2rad(dirs)).unsqueeze(-1))
        bound = _visibility_bound(self.y, self.f, check_positive("hcam", hcam), self.cos_b)
        self._buffer("bound", bound)

    def forward(
        self,
        flow_t: Tensor,
        v_trans: Tensor,
        wall: Tensor,
        v_trans_valid: Tensor | None = None,
        valid: Tensor | None = None,
    ) -> FlowDistanceEstimate:
        fl, _, yg, ok = _check_flow(flow_t, self.x, self.y, valid)
        wl = check_bool_mask("wall", wall, "flow_t[:, 0]", ok.shape, _IMG)
        vt = check_floating("v_trans", check_shape("v_trans", v_trans, ("B",), {"B": fl.shape[0]}))
        vt = vt.to(fl)
        if v_trans_valid is None:
            defined = vt != 0
        else:
            defined = check_bool_mask("v_trans_valid", v_trans_valid, "v_trans", vt.shape, ("B",))
        cols = Columns(self.column, self.weight.to(fl), self.column_x.to(fl))
        s = self.params.sigma_distance
        return _flow_wall_distance(
            fl, wl & ok, yg, cols, self.cos_b.to(fl), vt, defined & torch.isfinite(vt),
            self.bank.to(fl), 1.0 / (2 * s * s), self.params.neighbors,
            self.bound.to(fl) if self.params.no_ground == "bound" else None,
        )  # fmt: skip
