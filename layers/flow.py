"""Optic-flow template models (eqs. 9–12, ``PAPER.md`` §3, paper Table 4).

Curvilinear motion (eq. 3) with yaw rate ``omega`` (rad/frame, ``> 0`` turns right) and
scaled reciprocal depth ``V = vt / Z``, ``vt = vz - a omega``:

    xdot = V x - omega (f^2 + x^2) / f,      ydot = V y - omega x y / f

1. **Yaw rate (eq. 9).** The translational flow is parallel to ``(x, y)``, so the residual
   ``(ydot + x y w/f) x - (xdot + (f^2 + x^2) w/f) y = (ydot x - xdot y) - f y w`` vanishes
   at ``w = omega``. It is tuned with ``s_omega = 0.01`` and averaged over valid pixels,
   over 101 values linear in ``[-100, 100]`` deg/frame.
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

Degenerate cases (never NaN): no valid pixel gives ``omega = 0`` with confidence 0; pixels
without a signal, and the image centre ``|(x, y)| = 0``, have no ``|V|`` (0, invalid); no
ground pixel leaves ``vt`` undefined: ``vt = 0`` with confidence 0, and then every flow
distance is "far" (the bank's upper end, 100 cm) with confidence 0, as is any direction
without wall samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor, nn

from layers._checks import (
    as_scalar,
    check_bool_mask,
    check_floating,
    check_grid,
    check_positive,
    check_shape,
)
from layers.stereo import (
    DEFAULT_DIRECTIONS_DEG,
    DistanceEstimate,
    _directions,
    direction_columns,
    sample_column_mask,
    sample_columns,
)
from layers.tuning import (
    drop_floor,
    exp_floor,
    gauss_of_difference,
    gaussian_readout,
    linear_bank,
    log_bank,
    module_bank,
    signed_log_bank,
    signed_tuning_readout,
    tuning_curve,
    tuning_readout,
)

__all__ = [
    "SD_FLOW",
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

#: Width of the flow distance tuning of eq. 12, ``sqrt(log 2)`` (Table 1).
SD_FLOW: float = math.sqrt(math.log(2.0))

# Elements per chunk of the (frames, pixels, bank) yaw-rate responses (4 frames at 50 x 50):
# bounds the memory, and keeps the chain of in-place passes in cache (measured: 1.5x faster
# on one thread than 4M-element chunks).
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


def yaw_rate_curve(
    flow: Tensor,
    x: Tensor,
    y: Tensor,
    f: float,
    bank: Tensor,
    *,
    s_omega: float | Tensor = 0.01,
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
        bank: Yaw rates ``omega_k`` in rad/frame.
        s_omega: Tuning width of the residual (0.01, i.e. 0.573 deg/frame).
        valid: Pixels with a signal; non-finite flow is invalid either way.

    Shape:
        - flow: ``(B, 2, H, W)``; x, y: ``(H, W)``; valid: ``(B, H, W)`` bool
        - bank: ``(K,)``; Output: ``(B, K)``, zero without valid pixels

    Example:
        >>> x, y = torch.meshgrid(torch.linspace(-.4, .4, 5), torch.linspace(-.4, .4, 5),
        ...                       indexing="xy")
        >>> bank = torch.deg2rad(linear_bank(-100, 100, 101))
        >>> flow = rotational_flow(x, y, 0.18, torch.tensor([math.radians(30)]))
        >>> int(yaw_rate_curve(flow, x, y, 0.18, bank).argmax())  # bank[65] = 30 deg
        65
    """
    fl, xg, yg, ok = _check_flow(flow, x, y, valid)
    fv = check_positive("f", f)
    s = as_scalar("s_omega", s_omega, fl)
    om = check_shape("bank", bank, ("K",)).to(dtype=fl.dtype, device=fl.device)
    b = fl.shape[0]
    p = xg.numel()
    a = (fl[:, 1] * xg - fl[:, 0] * yg).reshape(b, p)  # (B, P)
    w = ok.reshape(b, p).to(fl.dtype)
    w = w / w.sum(-1, keepdim=True).clamp(min=1)
    scale = 1.0 / (2 * s * s)
    # float64 without autograd: the expanded exponent (float32 would lose too many digits)
    if fl.dtype == torch.float64 and not (fl.requires_grad or s.requires_grad or om.requires_grad):
        return drop_floor(_yaw_curve_expanded(a, (fv * yg).reshape(-1), om, w, scale))
    shift = (fv * yg).reshape(-1, 1) * om  # (P, K): f y omega_k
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
    the exponents agree with the direct ``(a - c omega)^2`` to about ``1e-14`` absolute and
    the curve to ~1e-13 relative (``tests/layers/test_flow_fast.py``). The pixels are taken
    :data:`_YAW_BLOCK` at a time, so that the ``(block, K)`` responses stay in the CPU's
    cache through the four passes (measured 1.1x with 2 threads, 1.3x with one, over whole
    frames at 50 x 50); each frame is its own sequence of products of the same shapes, so a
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


def yaw_rate(
    flow: Tensor,
    x: Tensor,
    y: Tensor,
    f: float,
    *,
    bank: Tensor | None = None,
    s_omega: float | Tensor = 0.01,
    neighbors: int = 1,
    valid: Tensor | None = None,
) -> YawRateEstimate:
    """Yaw rate of the camera from optic flow (eq. 9).

    Args:
        flow: Optic flow in image cm/frame.
        x: Image x coordinates.
        y: Image y coordinates (down).
        f: Focal length in cm.
        bank: Yaw rates in rad/frame; default 101 values linear in ``[-100, 100]`` deg/frame.
        s_omega: Residual tuning width (0.01).
        neighbors: Read-out neighbours on each side (1).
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
    fl = check_shape("flow", flow, _FLOW)
    check_floating("flow", fl)
    om = (
        torch.deg2rad(linear_bank(-100.0, 100.0, 101, dtype=fl.dtype, device=fl.device))
        if bank is None
        else bank
    )
    curve = yaw_rate_curve(fl, x, y, f, om, s_omega=s_omega, valid=valid)
    out = tuning_readout(curve, om.to(curve), neighbors, fill=0.0)
    return YawRateEstimate(out.value, out.peak, curve)


def reciprocal_depth(
    flow_t: Tensor,
    x: Tensor,
    y: Tensor,
    *,
    bank: Tensor | None = None,
    s_V: float | Tensor = 1.0,
    neighbors: int = 1,
    valid: Tensor | None = None,
    fast: bool = True,
) -> ReciprocalDepthMap:
    """Per-pixel ``|V|`` from the translational flow (eq. 10).

    Each pixel tunes ``log|(xt, yt)| - log|(x, y)|`` against ``log V_k`` with width ``s_V``
    and is read out on its own curve (:func:`layers.tuning.gaussian_readout`). With
    ``fast=True`` only a window of ``2 * neighbors + 3`` bank entries around the nearest
    entry is evaluated instead of all 245; ``fast=False`` evaluates the whole bank (the
    reference; both give the same winner and agree to rounding).

    Args:
        flow_t: Translational flow ``(xt, yt)`` (:func:`translational_flow`).
        x: Image x coordinates.
        y: Image y coordinates (down).
        bank: ``V_k`` in 1/frame, log-uniform for ``fast``; default
            ``log_bank(1e-5, 1e2, 245)``.
        s_V: Tuning width in natural-log units (1).
        neighbors: Read-out neighbours (1; 0 is a plain argmax).
        valid: Pixels with a signal; the image centre ``|(x, y)| = 0`` and non-finite flow
            are invalid either way.
        fast: Windowed evaluation.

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
    fl, xg, yg, ok = _check_flow(flow_t, x, y, valid)
    r_xy = torch.hypot(xg, yg)
    ok = ok & (r_xy > 0)
    vb = log_bank(1e-5, 1e2, 245, dtype=fl.dtype, device=fl.device) if bank is None else bank
    ratio = torch.hypot(fl[:, 0], fl[:, 1]) / torch.where(r_xy > 0, r_xy, 1.0)
    ratio = torch.where(ok, ratio, 1.0)
    mag = gaussian_readout(
        ratio, vb, as_scalar("s_V", s_V, fl), neighbors, log_space=True, fast=fast
    )
    return ReciprocalDepthMap(torch.where(ok, mag, 0.0), ok)


def translational_speed(
    flow_t: Tensor,
    x: Tensor,
    y: Tensor,
    f: float,
    ground: Tensor,
    *,
    hcam: float | Tensor = 10.0,
    bank: Tensor | None = None,
    s_v: float | Tensor = 0.1,
    neighbors: int = 1,
    valid: Tensor | None = None,
) -> SpeedEstimate:
    """Signed total translational speed ``vt = vz - a omega`` from the ground flow (eq. 11).

    On a ground pixel the template for ``vt_k`` is ``vt_k / (hcam f) (x y, y^2)``; the
    response is ``relu(cos angle(t, template)) * exp(-(log|t| - log|template|)^2 /
    (2 s_v^2))``, averaged over ground pixels. The cosine only depends on the template's sign
    and the Gaussian only on ``|vt_k|``, so each distinct ``|vt_k|`` is evaluated once per
    pixel (90 exponentials for the default symmetric bank, not 180), and only on ground
    pixels. The read-out is :func:`layers.tuning.signed_tuning_readout`.

    Args:
        flow_t: Translational flow ``(xt, yt)`` in image cm/frame.
        x: Image x coordinates.
        y: Image y coordinates (down; the ground is at ``y > 0``).
        f: Focal length in cm.
        ground: Ground pixels (segmentation of the ``|V|`` map).
        hcam: Camera height above the floor in cm (10).
        bank: Signed speeds in cm/frame, no zero; default ``signed_log_bank(1e-2, 1e2, 90)``.
        s_v: Tuning width in natural-log units (0.1).
        neighbors: Read-out neighbours (1; same sign only).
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
    fl, xg, yg, ok = _check_flow(flow_t, x, y, valid)
    gr = check_bool_mask("ground", ground, "flow_t[:, 0]", ok.shape, _IMG)
    fv = check_positive("f", f)
    h = as_scalar("hcam", hcam, fl)
    s = as_scalar("s_v", s_v, fl)
    vb = signed_log_bank(1e-2, 1e2, 90, dtype=fl.dtype, device=fl.device) if bank is None else bank
    vb = check_shape("bank", vb, ("K",)).to(dtype=fl.dtype, device=fl.device)
    if not bool((vb != 0).all()):
        raise ValueError("bank: the signed speed bank must not contain 0")
    mags, inverse = torch.unique(vb.abs(), return_inverse=True)
    positive = vb > 0
    bsz = fl.shape[0]
    use = gr & ok & (yg != 0)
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
    u = torch.log(t_safe) - torch.log(yp.abs() * r_xy / (h * fv))
    g = gauss_of_difference(u.unsqueeze(-1) - torch.log(mags), 1.0 / (2 * s * s))  # (P, U)
    w = cos.abs() / count[bi].clamp(min=1).to(fl.dtype)
    contrib = g.mul_(w.unsqueeze(-1)) if not g.requires_grad else g * w.unsqueeze(-1)
    # Row b collects pixels whose flow points like a positive template (cos > 0), row B + b
    # the negative ones; the rectification gives each pixel to one sign only.
    rows = bi + bsz * (cos < 0).to(bi.dtype)
    acc = torch.zeros(2 * bsz, mags.shape[0], dtype=fl.dtype, device=fl.device)
    acc = acc.index_add(0, rows, contrib)
    curve = drop_floor(torch.where(positive, acc[:bsz][:, inverse], acc[bsz:][:, inverse]))
    out = signed_tuning_readout(curve, vb, neighbors, fill=0.0)
    return SpeedEstimate(out.value, out.peak, curve)


def flow_wall_distance(
    flow_t: Tensor,
    x: Tensor,
    y: Tensor,
    f: float,
    v_trans: Tensor,
    wall: Tensor,
    *,
    v_trans_valid: Tensor | None = None,
    directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    bank: Tensor | None = None,
    sd: float | Tensor = SD_FLOW,
    neighbors: int = 1,
    valid: Tensor | None = None,
) -> DistanceEstimate:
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
        v_trans_valid: Frames whose ``vt`` is defined; default ``v_trans != 0``. Frames
            without it read "far" with confidence 0.
        directions_deg: Visual directions, deg, positive to the right.
        bank: Distance bank in cm; default ``log_bank(1, 100, 99)``.
        sd: Tuning width in natural-log units (``sqrt(log 2)``).
        neighbors: Read-out neighbours (1).
        valid: Pixels with a signal (optional; wall pixels are valid already).

    Returns:
        :class:`layers.stereo.DistanceEstimate`; "far" (``bank[-1]``, 100 cm) with
        confidence 0 where a direction has no wall sample or ``vt`` is undefined.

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
    fl, xg, yg, ok = _check_flow(flow_t, x, y, valid)
    wl = check_bool_mask("wall", wall, "flow_t[:, 0]", ok.shape, _IMG)
    fv = check_positive("f", f)
    bsz = fl.shape[0]
    vt = check_shape("v_trans", v_trans, ("B",), {"B": bsz})
    check_floating("v_trans", vt)
    vt = vt.to(dtype=fl.dtype, device=fl.device)
    if v_trans_valid is None:
        defined = vt != 0
    else:
        defined = check_bool_mask("v_trans_valid", v_trans_valid, "v_trans", vt.shape, ("B",))
    defined = defined & torch.isfinite(vt)
    sd_ = as_scalar("sd", sd, fl)
    db = log_bank(1.0, 100.0, 99, dtype=fl.dtype, device=fl.device) if bank is None else bank
    db = db.to(dtype=fl.dtype, device=fl.device)
    cols = direction_columns(xg, fv, directions_deg)
    betas = torch.deg2rad(_directions(directions_deg)).to(dtype=fl.dtype, device=fl.device)
    xb = cols.x.to(dtype=fl.dtype, device=fl.device)

    t_col = sample_columns(torch.hypot(fl[:, 0], fl[:, 1]), cols)  # (B, L, H)
    r_xy = torch.hypot(xb.unsqueeze(-1), yg[:, 0])  # (L, H)
    mask = sample_column_mask(wl & ok, cols) & (r_xy > 0) & defined.view(-1, 1, 1)
    moving = t_col > 0
    speed = torch.where(defined, vt.abs(), 1.0).view(-1, 1, 1)
    num = speed * torch.where(r_xy > 0, r_xy, 1.0)
    den = torch.where(moving, t_col, 1.0) * torch.cos(betas).unsqueeze(-1)
    # A sample without translational flow is infinitely far: it responds 0 and still counts.
    ranges = torch.where(moving, num / den, math.inf)
    curve = tuning_curve(ranges, db, sd_, mask, log_space=True)
    out = tuning_readout(curve, db, neighbors, log_space=True)
    return DistanceEstimate(out.value, out.peak, curve)


# --------------------------------------------------------------------------------------------
# Module twins


def _check_neighbors(neighbors: int) -> int:
    if isinstance(neighbors, bool) or not isinstance(neighbors, int) or neighbors < 0:
        raise ValueError(f"neighbors: expected an integer >= 0, got {neighbors!r}")
    return neighbors


class _GridModule(nn.Module):
    x: Tensor
    y: Tensor

    def __init__(self, x: Tensor, y: Tensor, f: float) -> None:
        super().__init__()
        xg, yg = check_grid(x, y)
        self.register_buffer("x", xg.clone(), persistent=False)
        self.register_buffer("y", yg.clone(), persistent=False)
        self.f = check_positive("f", f)

    def _scalar(self, name: str, value: float) -> None:
        self.register_buffer(
            name, torch.tensor(check_positive(name, value), dtype=torch.float64), persistent=False
        )


class YawRate(_GridModule):
    """Module twin of :func:`yaw_rate` (eq. 9).

    Args:
        x: Image x coordinates, ``(H, W)``.
        y: Image y coordinates (down), ``(H, W)``.
        f: Focal length in cm.
        s_omega: Residual tuning width (0.01).
        bank_range_deg: Yaw-rate bank ends in deg/frame (``(-100, 100)``), linear.
        bank_size: Number of yaw rates (101).
        neighbors: Read-out neighbours (1).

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
    s_omega: Tensor

    def __init__(
        self,
        x: Tensor,
        y: Tensor,
        f: float,
        *,
        s_omega: float = 0.01,
        bank_range_deg: tuple[float, float] = (-100.0, 100.0),
        bank_size: int = 101,
        neighbors: int = 1,
    ) -> None:
        super().__init__(x, y, f)
        self._scalar("s_omega", s_omega)
        bank = torch.deg2rad(
            module_bank("linear", bank_range_deg, bank_size, range_name="bank_range_deg")
        )
        self.register_buffer("bank", bank, persistent=False)
        self.neighbors = _check_neighbors(neighbors)

    def forward(self, flow: Tensor, valid: Tensor | None = None) -> YawRateEstimate:
        return yaw_rate(
            flow,
            self.x,
            self.y,
            self.f,
            bank=self.bank,
            s_omega=self.s_omega,
            neighbors=self.neighbors,
            valid=valid,
        )


class ReciprocalDepth(_GridModule):
    """Module twin of :func:`reciprocal_depth` (eq. 10): per-pixel ``|V|``.

    Args:
        x: Image x coordinates, ``(H, W)``.
        y: Image y coordinates, ``(H, W)``.
        f: Focal length in cm (kept for a uniform signature; eq. 10 does not use it).
        s_V: Tuning width, natural-log units (1).
        bank_range: ``V_k`` bank ends in 1/frame (``(1e-5, 1e2)``), log-spaced.
        bank_size: Number of ``V_k`` (245).
        neighbors: Read-out neighbours (1; 0 is a plain argmax).
        fast: Windowed evaluation (default) instead of the whole bank.

    Shape:
        - flow_t: ``(B, 2, H, W)``; valid: ``(B, H, W)`` bool or ``None``
        - Output: :class:`ReciprocalDepthMap`

    Example:
        >>> y, x = torch.meshgrid(torch.linspace(-.4, .4, 4), torch.linspace(-.4, .4, 4),
        ...                       indexing="ij")
        >>> m = ReciprocalDepth(x, y, 0.18)
        >>> m(0.3 * torch.stack([x, y]).unsqueeze(0)).magnitude.shape
        torch.Size([1, 4, 4])
    """

    bank: Tensor
    s_V: Tensor

    def __init__(
        self,
        x: Tensor,
        y: Tensor,
        f: float,
        *,
        s_V: float = 1.0,
        bank_range: tuple[float, float] = (1e-5, 1e2),
        bank_size: int = 245,
        neighbors: int = 1,
        fast: bool = True,
    ) -> None:
        super().__init__(x, y, f)
        self._scalar("s_V", s_V)
        self.register_buffer("bank", module_bank("log", bank_range, bank_size), persistent=False)
        self.neighbors = _check_neighbors(neighbors)
        self.fast = fast

    def forward(self, flow_t: Tensor, valid: Tensor | None = None) -> ReciprocalDepthMap:
        return reciprocal_depth(
            flow_t,
            self.x,
            self.y,
            bank=self.bank,
            s_V=self.s_V,
            neighbors=self.neighbors,
            valid=valid,
            fast=self.fast,
        )


class TranslationalSpeed(_GridModule):
    """Module twin of :func:`translational_speed` (eq. 11).

    Args:
        x: Image x coordinates, ``(H, W)``.
        y: Image y coordinates (down), ``(H, W)``.
        f: Focal length in cm.
        hcam: Camera height in cm (10).
        s_v: Tuning width, natural-log units (0.1).
        bank_range: Speed magnitudes in cm/frame (``(1e-2, 1e2)``), log-spaced per sign.
        bank_size: Total number of signed speeds (180: 90 per sign).
        neighbors: Read-out neighbours (1).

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
    s_v: Tensor

    def __init__(
        self,
        x: Tensor,
        y: Tensor,
        f: float,
        *,
        hcam: float = 10.0,
        s_v: float = 0.1,
        bank_range: tuple[float, float] = (1e-2, 1e2),
        bank_size: int = 180,
        neighbors: int = 1,
    ) -> None:
        super().__init__(x, y, f)
        self._scalar("hcam", hcam)
        self._scalar("s_v", s_v)
        bank = module_bank("signed", bank_range, bank_size)
        self.register_buffer("bank", bank, persistent=False)
        self.neighbors = _check_neighbors(neighbors)

    def forward(self, flow_t: Tensor, ground: Tensor, valid: Tensor | None = None) -> SpeedEstimate:
        return translational_speed(
            flow_t,
            self.x,
            self.y,
            self.f,
            ground,
            hcam=self.hcam,
            bank=self.bank,
            s_v=self.s_v,
            neighbors=self.neighbors,
            valid=valid,
        )


class FlowWallDistance(_GridModule):
    """Module twin of :func:`flow_wall_distance` (eq. 12).

    Args:
        x: Image x coordinates, ``(H, W)``.
        y: Image y coordinates (down), ``(H, W)``.
        f: Focal length in cm.
        directions_deg: Visual directions, deg, positive to the right (``(60, 0, -60)``).
        bank_range: Distance bank ends in cm (``(1, 100)``), log-spaced.
        bank_size: Number of distances (99).
        sd: Tuning width, natural-log units (``sqrt(log 2)``).
        neighbors: Read-out neighbours (1).

    Shape:
        - flow_t: ``(B, 2, H, W)``; v_trans, v_trans_valid: ``(B,)``; wall, valid:
          ``(B, H, W)`` bool
        - Output: :class:`layers.stereo.DistanceEstimate`

    Example:
        >>> y, x = torch.meshgrid(torch.linspace(-.4, .4, 5), torch.linspace(-.4, .4, 5),
        ...                       indexing="ij")
        >>> FlowWallDistance(x, y, 0.18).directions_deg.tolist()
        [60.0, 0.0, -60.0]
    """

    bank: Tensor
    sd: Tensor
    directions_deg: Tensor

    def __init__(
        self,
        x: Tensor,
        y: Tensor,
        f: float,
        *,
        directions_deg: Sequence[float] = DEFAULT_DIRECTIONS_DEG,
        bank_range: tuple[float, float] = (1.0, 100.0),
        bank_size: int = 99,
        sd: float = SD_FLOW,
        neighbors: int = 1,
    ) -> None:
        super().__init__(x, y, f)
        dirs = _directions(directions_deg)
        direction_columns(self.x, self.f, dirs)  # raises for directions outside the image
        self.register_buffer("directions_deg", dirs, persistent=False)
        self.register_buffer("bank", module_bank("log", bank_range, bank_size), persistent=False)
        self._scalar("sd", sd)
        self.neighbors = _check_neighbors(neighbors)

    def forward(
        self,
        flow_t: Tensor,
        v_trans: Tensor,
        wall: Tensor,
        v_trans_valid: Tensor | None = None,
        valid: Tensor | None = None,
    ) -> DistanceEstimate:
        return flow_wall_distance(
            flow_t,
            self.x,
            self.y,
            self.f,
            v_trans,
            wall,
            v_trans_valid=v_trans_valid,
            directions_deg=self.directions_deg,
            bank=self.bank,
            sd=self.sd,
            neighbors=self.neighbors,
            valid=valid,
        )
