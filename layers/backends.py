"""Distance-only inference: one operation, three named backends, one rule to choose.

:meth:`layers.StereoPerception.distances` and :meth:`layers.FlowPerception.distances` (and
the environment's per-step sensors, which call them) return only the ``(B, L)`` wall
distances. They run on one of the backends of :data:`BACKENDS`:

- ``reference`` — the full pipeline (:meth:`~layers.StereoPerception.forward`): every map
  and curve, autograd, any device and dtype. The definition the others are tested against.
- ``torch`` — the same kernels (:mod:`layers.tuning`, :mod:`layers.segmentation`,
  :mod:`layers.stereo`, :mod:`layers.flow`) on the work the distances need, plus what is
  new here: stereo reads only the pixel columns its distances depend on (:func:`crop_columns`),
  the averaged distance and speed curves are evaluated on the bank window their read-out
  needs (:func:`layers.tuning.window_curve`), and, for flow known to be eq. 3's analytic
  flow, eq. 9 is evaluated by image rows. Any device; no autograd.
- ``native`` — :mod:`layers.native`: the ``torch`` backend's arithmetic in C, one call per
  batch, on the CPU (float32 inputs are computed in float64); built on first use where a C
  compiler is found.

``auto`` (the default) picks, in this order: ``reference`` where an input requires
gradients; ``native`` for CPU inputs where it is available and supports the parameters
(uniformly spaced banks); ``torch`` otherwise. Every backend gives the reference's
distances to rounding (``tests/layers/test_backends.py`` checks it over the configuration
space); a wrong name raises :class:`layers.checks.InputError` listing the valid ones.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch
from torch import Tensor

from layers.checks import InputError, check_choice
from layers.flow import (
    _depth_terms,
    _flow_ranges,
    _ground_samples,
    _no_ground,
    _reciprocal_depth,
    _speed_bank,
    _SpeedBank,
    _visibility_bound,
    _yaw_curve,
    _yaw_terms,
)
from layers.params import FlowParams, StereoParams
from layers.segmentation import _segment
from layers.stereo import Columns, stereo_ranges
from layers.tuning import (
    _readout,
    _signed_readout,
    _uniform_step,
    _Window,
    drop_floor,
    gauss_of_difference,
    window_curve,
)

__all__ = ["BACKENDS", "crop_columns", "resolve"]

#: The backends of distance-only inference (``auto`` chooses among them, see the module).
BACKENDS: tuple[str, ...] = ("reference", "torch", "native")


def resolve(backend: str, inputs: tuple[Tensor, ...], native_ok: bool, why_not: str = "") -> str:
    """The backend that runs: ``backend`` itself, or the one ``auto`` picks.

    Args:
        backend: ``auto`` or one of :data:`BACKENDS`.
        inputs: The call's tensors (their device and ``requires_grad`` decide).
        native_ok: Whether the native backend can run this model's parameters.
        why_not: Why it cannot (for the error where it is asked for by name).

    Raises:
        InputError: an unknown name, ``torch`` or ``native`` for inputs that require
            gradients, or ``native`` where it cannot run.
    """
    check_choice("backend", backend, (*BACKENDS, "auto"))
    grad = any(t.requires_grad for t in inputs)
    if backend == "auto":
        if grad:
            return "reference"
        cpu = all(t.device.type == "cpu" for t in inputs)
        return "native" if native_ok and cpu else "torch"
    if grad and backend != "reference":
        raise InputError(
            f"backend: {backend!r} computes no gradients; use 'reference' for inputs that "
            "require them"
        )
    if backend == "native":
        if not native_ok:
            raise InputError(f"backend: 'native' is not available ({why_not})")
        if any(t.device.type != "cpu" for t in inputs):
            raise InputError("backend: 'native' runs on the CPU; move the inputs or use 'torch'")
    return backend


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


# --------------------------------------------------------------------------------------------
# Plans: the constants a backend needs, built once per model, device and dtype


class _Curve(NamedTuple):
    """A bank read out in log space: values, their logs, spacing of the logs, width, k."""

    bank: Tensor
    log_bank: Tensor
    step: float | None
    scale: float
    neighbors: int


def _log_curve(bank: Tensor, sigma: float, neighbors: int) -> _Curve:
    log_bank = torch.log(bank)
    return _Curve(bank, log_bank, _uniform_step(log_bank, 1e-6), 1.0 / (2 * sigma * sigma),
                  neighbors)  # fmt: skip


class StereoPlan(NamedTuple):
    """What distance-only stereo needs, on one device and dtype."""

    crop: Tensor  # (C,) long: the image columns read
    columns: Columns  # the directions' columns in crop coordinates
    fb: Tensor  # f b
    cos_b: Tensor  # (L, 1)
    sx: Tensor
    sy: Tensor
    eta: Tensor
    curve: _Curve


def stereo_plan(
    column: Tensor, weight: Tensor, column_x: Tensor, width: int, f: float,
    params: StereoParams, betas_deg: Tensor, device: torch.device, dtype: torch.dtype,
) -> StereoPlan:  # fmt: skip
    """The :class:`StereoPlan` of a model's direction columns (image coordinates)."""
    crop = crop_columns(column.cpu(), width)
    pos = {c: i for i, c in enumerate(crop)}
    j0 = torch.tensor([pos[int(c)] for c in column.tolist()], dtype=torch.long)

    def t(v: float | Tensor) -> Tensor:
        return torch.as_tensor(v, dtype=torch.float64).to(device=device, dtype=dtype)

    seg = params.segmentation
    return StereoPlan(
        torch.tensor(crop, dtype=torch.long, device=device),
        Columns(j0.to(device), t(weight.cpu()), t(column_x.cpu())),
        t(f * params.baseline),
        t(torch.cos(torch.deg2rad(betas_deg.cpu().to(torch.float64))).unsqueeze(-1)),
        t(seg.sigma_x), t(seg.sigma_y), t(seg.eta),
        _log_curve(params.distance_bank.values(dtype, device), params.sigma_distance,
                   params.neighbors),
    )  # fmt: skip


class FlowPlan(NamedTuple):
    """What distance-only flow needs, on one device and dtype."""

    x: Tensor
    y: Tensor
    f: float
    hcam: Tensor
    r_xy: Tensor  # |(x, y)|
    c_rot: Tensor  # f^2 + x^2 and x y: eq. 3's rotational flow is -omega (c_rot, xy) / f
    xy: Tensor
    yaw_bank: Tensor  # rad/frame
    yaw_scale: Tensor
    yaw_step: float | None
    yaw_k: int
    depth_bank: Tensor
    depth_g: Tensor
    depth_scale: Tensor
    depth_window: _Window | None
    depth_k: int
    sx: Tensor
    sy: Tensor
    eta: Tensor
    speed: _SpeedBank
    speed_step: float | None
    speed_scale: float
    speed_k: int
    y_nonzero: Tensor
    columns: Columns
    cos_b: Tensor
    curve: _Curve
    bound: Tensor | None  # the visibility limits of FlowParams.no_ground "bound", (L, H)


def flow_plan(
    x: Tensor, y: Tensor, f: float, hcam: float, params: FlowParams, column: Tensor,
    weight: Tensor, column_x: Tensor, betas_deg: Tensor, device: torch.device,
    dtype: torch.dtype,
) -> FlowPlan:  # fmt: skip
    """The :class:`FlowPlan` of a model on the grid ``x, y`` (float64 CPU tensors)."""
    x64 = x.detach().to("cpu", torch.float64).contiguous()
    y64 = y.detach().to("cpu", torch.float64).contiguous()
    like = torch.zeros((), dtype=torch.float64)
    yaw_bank, yaw_scale = _yaw_terms(params, like)
    depth_bank, depth_g, depth_scale, window = _depth_terms(params, like)
    sb = _speed_bank(params.speed_bank.values())
    seg = params.segmentation

    def t(v: Any) -> Any:
        if isinstance(v, Tensor) and v.is_floating_point():
            return v.to(device=device, dtype=dtype)
        if isinstance(v, Tensor):
            return v.to(device)
        if isinstance(v, float):
            return torch.tensor(v, dtype=dtype, device=device)
        return v

    s = params.sigma_speed
    cos_b = torch.cos(torch.deg2rad(betas_deg.cpu().to(torch.float64))).unsqueeze(-1)
    bound = _visibility_bound(y64, f, hcam, cos_b) if params.no_ground == "bound" else None
    return FlowPlan(
        t(x64), t(y64), f, t(float(hcam)), t(torch.hypot(x64, y64)),
        t(f * f + x64 * x64), t(x64 * y64),
        t(yaw_bank), t(yaw_scale), _uniform_step(yaw_bank, 1e-6), params.neighbors,
        t(depth_bank), t(depth_g), t(depth_scale),
        None if window is None else _Window(*(t(v) for v in window)),
        params.depth_neighbors,
        t(seg.sigma_x), t(seg.sigma_y), t(seg.eta),
        _SpeedBank(*(t(v) for v in sb)), _uniform_step(sb.log_mags, 1e-6), 1.0 / (2 * s * s),
        params.neighbors,
        t(y64 != 0),
        Columns(column.to(device), t(weight.cpu()), t(column_x.cpu())),
        t(cos_b),
        _log_curve(params.distance_bank.values(dtype, device), params.sigma_distance,
                   params.neighbors),
        None if bound is None else t(bound),
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# The torch backend


def _windowed_log_distance(ranges: Tensor, mask: Tensor, curve: _Curve) -> Tensor:
    """Eqs. 8 and 12's averaged curves (``layers.stereo._log_distance``) where only the
    read-out's window is needed (:func:`layers.tuning.window_curve`; entries outside are 0).

    Shape:
        - ranges, mask: ``(B, L, N)``; output: ``(B, L, K)``
    """
    b, ll, n = ranges.shape
    live = mask & torch.isfinite(ranges) & (ranges > 0)
    count = mask.sum(-1).clamp_(min=1).to(ranges.dtype)  # a sample that cannot respond counts
    flat = live.reshape(-1).nonzero().squeeze(1)
    rows = flat // n
    u = torch.log(ranges.reshape(-1).index_select(0, flat))
    w = (1.0 / count).reshape(-1).index_select(0, rows)
    k = curve.neighbors
    acc = window_curve(u, w, rows, b * ll, curve.log_bank, curve.step, curve.scale, k + 2)
    return drop_floor(acc).view(b, ll, curve.log_bank.shape[0])


def _distances(ranges: Tensor, mask: Tensor, curve: _Curve) -> tuple[Tensor, Tensor]:
    """The read-out ``(distance, confidence)`` of eqs. 8 and 12's curves."""
    c = _windowed_log_distance(ranges, mask, curve)
    out = _readout(c, curve.log_bank, curve.neighbors, True, curve.bank[-1])
    return out.value, out.peak


def torch_stereo(
    plan: StereoPlan, disparity: Tensor, valid: Tensor, confidence: bool = False
) -> Tensor | tuple[Tensor, Tensor]:
    """Stereo distances ``(B, L)`` from the cropped disparity and validity ``(B, H, C)``;
    with ``confidence``, ``(distances, confidences)`` (the curves' peaks)."""
    ok = valid & torch.isfinite(disparity)
    clean = torch.where(ok, disparity, 0.0)
    wall = _segment(clean, ok, plan.sx, plan.sy, plan.eta).wall
    ranges, mask = stereo_ranges(clean, wall, plan.columns, plan.fb, plan.cos_b)
    dist, peak = _distances(ranges, mask, plan.curve)
    return (dist, peak) if confidence else dist


def _yaw_by_rows(plan: FlowPlan, ok: Tensor, omega: Tensor) -> Tensor:
    """Eq. 9 for eq. 3's analytic flow of yaw rate ``omega``: the residual
    ``(ydot x - xdot y) = f y omega`` is the same along an image row, so the averaged curve is
    a sum over rows weighted by their valid-pixel counts, and its argmax is a bank entry next
    to ``omega``: only a window of ``2 k + 5`` entries around it is evaluated."""
    n_row = ok.sum(-1).to(omega.dtype)  # (B, H) valid pixels per row
    w = n_row / n_row.sum(-1, keepdim=True).clamp(min=1)
    fy_row = (plan.f * plan.y[:, 0]).reshape(-1, 1)  # (H, 1)
    a = fy_row.squeeze(-1) * omega.unsqueeze(-1)  # (B, H)
    bank, k = plan.yaw_bank, plan.yaw_k
    nk = bank.shape[0]
    if plan.yaw_step is None:
        r = gauss_of_difference(a.unsqueeze(-1) - fy_row * bank, plan.yaw_scale)  # (B, H, K)
        curve = drop_floor((r * w.unsqueeze(-1)).sum(-2))
    else:
        width = min(nk, 2 * k + 5)
        j = torch.round((omega - bank[0]) / plan.yaw_step).clamp_(-1e6, 1e6).long()
        start = (j - (k + 2)).clamp(0, nk - width)
        cols = start.unsqueeze(-1) + torch.arange(width, device=omega.device)  # (B, width)
        shift = fy_row * bank[cols].unsqueeze(1)  # (B, H, width)
        r = gauss_of_difference(a.unsqueeze(-1) - shift, plan.yaw_scale)
        part = (r * w.unsqueeze(-1)).sum(-2)
        curve = drop_floor(torch.zeros(omega.shape[0], nk, dtype=omega.dtype,
                                       device=omega.device).scatter_(1, cols, part))  # fmt: skip
    return _readout(curve, bank, k, False, 0.0).value


def _speed(plan: FlowPlan, flow_t: Tensor, ground: Tensor) -> tuple[Tensor, Tensor]:
    """Eq. 11's ``(vt, confidence)`` with the curve evaluated on its read-out's window."""
    bsz = flow_t.shape[0]
    use = ground & plan.y_nonzero
    u, w, rows, _ = _ground_samples(flow_t, use, plan.x, plan.y, plan.f, plan.hcam)
    sb, k = plan.speed, plan.speed_k
    acc = window_curve(u, w, rows, 2 * bsz, sb.log_mags, plan.speed_step, plan.speed_scale,
                       k + 2)  # fmt: skip
    curve = drop_floor(torch.where(sb.positive, acc[:bsz][:, sb.inverse], acc[bsz:][:, sb.inverse]))
    out = _signed_readout(curve, sb.positive, sb.log_abs, k, 0.0)
    return out.value, out.peak


def torch_flow(
    plan: FlowPlan, flow: Tensor, valid: Tensor, omega: Tensor | None, confidence: bool = False
) -> Tensor | tuple[Tensor, Tensor]:
    """Flow distances ``(B, L)`` from the flow ``(B, 2, H, W)`` and its validity ``(B, H, W)``;
    ``omega`` ``(B,)``: the yaw rate of eq. 3's analytic flow (eq. 9 by rows), or ``None``.
    With ``confidence``, ``(distances, confidences)`` (the curves' peaks; 0 where a distance
    is a visibility bound)."""
    ok = valid & torch.isfinite(flow).all(dim=1)
    fl = torch.where(ok.unsqueeze(1), flow, 0.0)
    if omega is None:
        curve = _yaw_curve(fl, ok, plan.x, plan.y, plan.f, plan.yaw_bank, plan.yaw_scale)
        om_e = _readout(curve, plan.yaw_bank, plan.yaw_k, False, 0.0).value
    else:
        om_e = _yaw_by_rows(plan, ok, omega.to(fl))
    om = -om_e.reshape(-1, 1, 1)  # layers.flow.translational_flow: fl - rotational_flow
    flow_t = fl - torch.stack([om * plan.c_rot / plan.f, om * plan.xy / plan.f], dim=1)
    depth = _reciprocal_depth(flow_t, ok, plan.r_xy, plan.depth_bank, plan.depth_g,
                              plan.depth_scale, plan.depth_k, plan.depth_window)  # fmt: skip
    flow_t = torch.where(depth.valid.unsqueeze(1), flow_t, 0.0)
    seg = _segment(depth.magnitude, depth.valid, plan.sx, plan.sy, plan.eta)
    vt, conf = _speed(plan, flow_t, seg.ground)
    defined = (conf > 0) & torch.isfinite(vt)
    use = seg.wall & depth.valid
    ranges, mask, walls = _flow_ranges(flow_t, use, plan.y, plan.columns, plan.cos_b, vt, defined)
    out, peak = _distances(ranges, mask, plan.curve)
    if plan.bound is not None:
        bounded, bound = _no_ground(walls, defined, plan.bound)
        out = torch.where(bounded, bound, out)
    return (out, peak) if confidence else out
