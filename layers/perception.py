"""The stereo and flow perception pipelines (paper §2.4; ``docs/model.md`` §3).

:class:`StereoPerception`: disparity -> segmentation (eqs. 4–7) -> wall distances (eq. 8).
:class:`FlowPerception`: flow -> yaw rate (eq. 9) -> translational flow and ``|V|`` map
(eq. 10) -> its segmentation -> ``vt`` from the ground (eq. 11), ``v = vt + a omega`` -> wall
distances (eq. 12). Each pipeline is one composition (:func:`stereo_pipeline`,
:func:`flow_pipeline`) that the functions, the modules and their distance-only backends
(:meth:`StereoPerception.distances`, :mod:`layers.backends`) run. Distances are in cm along
the visual directions, yaw rates in rad/frame, speeds in cm/frame; degenerate inputs read
"far" (the distance bank's upper end) or 0 with confidence 0, never NaN (:mod:`layers.flow`).
The arguments are those of :mod:`layers.stereo` and :mod:`layers.flow`; ``valid`` defaults
to every pixel with a finite signal.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import torch
from torch import Tensor

from layers import backends, native, reliability
from layers.calibration import height_ratio
from layers.checks import (
    check_bool_mask,
    check_floating,
    check_grid,
    check_positive_or_nan,
    check_shape,
)
from layers.flow import (
    FlowPlan,
    flow_plan,
    flow_wall_distance_kernel,
    reciprocal_depth_kernel,
    rotational_flow_kernel,
    translational_speed_kernel,
    yaw_curve_kernel,
)
from layers.params import DEFAULT_DIRECTIONS_DEG, DEFAULT_MOUNT_HEIGHT, FlowParams, StereoParams
from layers.segmentation import segment_kernel
from layers.stereo import StereoPlan, stereo_distance_kernel, stereo_plan
from layers.tuning import PlanModule, cast, readout

__all__ = [
    "FlowPerception", "FlowResult", "StereoPerception", "StereoResult", "flow_perception",
    "flow_pipeline", "stereo_perception", "stereo_pipeline",
]  # fmt: skip


class StereoResult(NamedTuple):
    """Output of :class:`StereoPerception`.

    Attributes:
        distances: ``(B, L)`` wall distances in cm along the directions; "far" (100 cm)
            where ``confidence`` is 0.
        confidence: ``(B, L)`` the peak of each averaged curve; 0 without wall samples.
        curves: ``(B, L, K)`` the averaged distance tuning curves (eq. 8).
        ground, wall: ``(B, H, W)`` bool, the disparity map's ground and wall pixels.
        tune_x, tune_y: ``(B, H, W)`` the ground and wall tunings (eqs. 5, 6), 0 at junk.
        variance: ``(B, L)`` each reading's measured variance in log range (eqs. R1–R3,
            :mod:`layers.reliability`); ``None`` from a distance-only path not asked for it.
    """

    distances: Tensor
    confidence: Tensor
    curves: Tensor
    ground: Tensor
    wall: Tensor
    tune_x: Tensor
    tune_y: Tensor
    variance: Tensor | None = None


class FlowResult(NamedTuple):
    """Output of :class:`FlowPerception`.

    Attributes:
        distances, confidence: As :class:`StereoResult`'s (eq. 12); confidence 0 also where
            ``vt`` is undefined.
        yaw_rate: ``(B,)`` ``omega`` in rad/frame, ``> 0`` turning right (:attr:`yaw_rate_deg`).
        yaw_rate_confidence: ``(B,)`` peak of the yaw-rate curve; 0 without valid pixels.
        v_trans: ``(B,)`` signed ``vt = vz - a omega`` in cm/frame; 0 where undefined.
        v: ``(B,)`` forward speed ``vz = vt + a omega`` in cm/frame; 0 where ``vt`` is not.
        v_trans_confidence: ``(B,)`` peak of the speed curve; 0 without ground pixels.
        yaw_curve, vt_curve, distance_curves: ``(B, 101)``, ``(B, 180)``, ``(B, L, 99)``
            the tuning curves of eqs. 9, 11, 12 (for Table 1's banks).
        reciprocal_depth, reciprocal_depth_valid: ``(B, H, W)`` the ``|V|`` map in 1/frame
            (eq. 10; 0 where invalid), and bool, the pixels with a read-out.
        ground, wall: ``(B, H, W)`` bool, the ``|V|`` map's ground and wall pixels.
        translational_flow: ``(B, 2, H, W)`` the flow, the estimated rotation removed.
        distance_bounded: ``(B, L)`` bool, distances that are the floor's visibility limit
            (an upper bound) in frames without ground (:attr:`layers.FlowParams.no_ground`).
        height_ratio: ``(B,)`` the estimate of ``h / hcam`` that ``v_trans`` and the
            distances use: 1 without a calibration (:attr:`layers.FlowParams.calibration`),
            NaN with one but no estimate yet (``hcam`` used).
        variance: ``(B, L)`` each reading's measured variance in log range (eqs. R1, R2,
            R4, R5 with the ``known_speed`` given; :mod:`layers.reliability`); ``None`` as
            :attr:`StereoResult.variance`.
    """

    distances: Tensor
    confidence: Tensor
    yaw_rate: Tensor
    yaw_rate_confidence: Tensor
    v_trans: Tensor
    v: Tensor
    v_trans_confidence: Tensor
    yaw_curve: Tensor
    vt_curve: Tensor
    distance_curves: Tensor
    reciprocal_depth: Tensor
    reciprocal_depth_valid: Tensor
    ground: Tensor
    wall: Tensor
    translational_flow: Tensor
    distance_bounded: Tensor
    height_ratio: Tensor
    variance: Tensor | None = None

    @property
    def yaw_rate_deg(self) -> Tensor:
        """``(B,)`` yaw rate in deg/frame."""
        return torch.rad2deg(self.yaw_rate)


#: Frames per chunk of the modules' forward: a frame's results do not depend on its batch, so
#: a large batch runs in chunks, keeping the temporaries cache-sized (the same bits).
CHUNK_FRAMES = 32


def _check_image(
    name: str, value: object, valid: object, grid_shape: Sequence[int] | None
) -> Tensor:
    """Check a ``(B, H, W)`` disparity or ``(B, 2, H, W)`` flow against the grid and mask."""
    dims: dict[str, int] = {}
    if grid_shape is not None:
        dims = {"H": int(grid_shape[0]), "W": int(grid_shape[1])}
    spec: tuple[int | str, ...] = ("B", 2, "H", "W") if name == "flow" else ("B", "H", "W")
    t = check_shape(name, value, spec, dims)
    check_floating(name, t)
    if valid is not None:
        shape = (t.shape[0], t.shape[-2], t.shape[-1])
        like = "flow[:, 0]" if name == "flow" else name
        check_bool_mask("valid", valid, like, shape, ("B", "H", "W"))
    return t


def stereo_pipeline(
    plan: StereoPlan, disparity: Tensor, valid: Tensor | None, *, distances_only: bool = False,
    cropped: bool = False, variance: bool = False,
) -> StereoResult:  # fmt: skip
    """The stereo pipeline on trusted inputs, ``plan`` in the disparity's dtype and device
    (:func:`layers.tuning.cast`): segmentation (eqs. 4–7), then eq. 8. ``distances_only``
    evaluates each curve only on the window its read-out needs (the ``torch`` backend: 0
    outside, the distances equal to rounding), and the variances only with ``variance``;
    ``cropped``: only the plan's ``crop`` columns.

    Shape:
        - disparity: ``(B, H, W)`` (``(B, H, C)`` cropped); valid: the same, bool, or ``None``
    """
    ok = torch.isfinite(disparity)
    if valid is not None:
        ok = valid & ok
    clean = torch.where(ok, disparity, 0.0)
    seg = segment_kernel(clean, ok, plan.segmentation)
    cols = plan.crop_columns if cropped else plan.columns
    est = stereo_distance_kernel(clean, seg.wall, cols, plan, distances_only,
                                 variance or not distances_only)  # fmt: skip
    return StereoResult(est.distance, est.confidence, est.curve, *seg, est.variance)


def stereo_perception(
    disparity: Tensor, x: Tensor, f: float, params: StereoParams | None = None, *,
    valid: Tensor | None = None, directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
) -> StereoResult:  # fmt: skip
    """Functional twin of :class:`StereoPerception`: segment, then eq. 8.

    Shape:
        - disparity: ``(B, H, W)``; valid: ``(B, H, W)`` bool; x: ``(H, W)``
        - Output: :class:`StereoResult`"""
    d = _check_image("disparity", disparity, valid, None)
    plan = stereo_plan(params or StereoParams(), x, f, directions_deg)
    return stereo_pipeline(cast(plan, d), d, valid)


def flow_pipeline(
    plan: FlowPlan, flow: Tensor, valid: Tensor | None, *, distances_only: bool = False,
    analytic_yaw_rate: Tensor | None = None, known_speed: Tensor | None = None,
    previous: Tensor | None = None, variance: bool = False,
) -> FlowResult:  # fmt: skip
    """The flow pipeline on trusted inputs, ``plan`` (with directions) in the flow's dtype
    and device: eqs. 9, 10, 4–7 on ``|V|``, 11 and 12. ``distances_only`` as in
    :func:`stereo_pipeline` (for the speed and distance curves); ``analytic_yaw_rate``
    ``(B,)``: eq. 9 by image rows (:meth:`FlowPerception.distances`); ``known_speed``,
    ``previous`` ``(B,)``: the height calibration's (:func:`layers.calibration.height_ratio`;
    read only where the plan calibrates; ``known_speed`` also by eq. R5); ``variance`` as
    in :func:`stereo_pipeline`.

    Shape:
        - flow: ``(B, 2, H, W)``; valid: ``(B, H, W)`` bool or ``None``
    """
    p = plan
    assert p.columns is not None and p.cos_b is not None
    ok = torch.isfinite(flow).all(dim=1)
    if valid is not None:
        ok = valid & ok
    fl = torch.where(ok.unsqueeze(1), flow, 0.0)
    yaw_curve = yaw_curve_kernel(fl, ok, p.x, p.y, p.f, p.yaw, analytic_yaw_rate)
    yaw = readout(yaw_curve, p.yaw.bank, p.yaw.neighbors, False, 0.0)
    flow_t = fl - rotational_flow_kernel(p.c_rot, p.xy, p.f, yaw.value)
    depth = reciprocal_depth_kernel(flow_t, ok, p.r_xy, p.depth)
    flow_t = torch.where(depth.valid.unsqueeze(1), flow_t, 0.0)
    seg = segment_kernel(depth.magnitude, depth.valid, p.segmentation)
    variance = variance or not distances_only
    speed = translational_speed_kernel(flow_t, seg.ground & p.y_nonzero, p.x, p.y, p.f, p.hcam,
                                       p.speed, distances_only, variance)  # fmt: skip
    defined = speed.confidence > 0
    vt, bound, ratio = speed.v_trans, p.bound, torch.ones_like(speed.v_trans)
    if p.calibration_rate is not None:  # eqs. G4, G5: the templates at height r hcam
        ratio = height_ratio(vt, defined & torch.isfinite(vt), known_speed, previous,
                             p.calibration_rate)  # fmt: skip
        scale = torch.where(torch.isnan(ratio), 1.0, ratio)
        vt = vt * scale
        bound = None if bound is None else bound * scale.view(-1, 1, 1)
    dist = flow_wall_distance_kernel(
        flow_t, seg.wall & depth.valid, p.y, p.columns, p.cos_b, vt,
        defined & torch.isfinite(vt), p.distance, bound, distances_only, variance,
    )  # fmt: skip
    v = torch.where(defined, vt + p.offset * yaw.value, 0.0)
    var = None
    if variance:  # eqs. R2 + R4 + R5
        assert dist.variance is not None and speed.variance is not None
        shared = speed.variance + reliability.scale_variance(vt, known_speed)
        var = dist.variance + shared.unsqueeze(-1)
    return FlowResult(
        dist.distance, dist.confidence, yaw.value, yaw.peak, vt, v, speed.confidence,
        yaw_curve, speed.curve, dist.curve, depth.magnitude, depth.valid, seg.ground, seg.wall,
        flow_t, dist.bounded, ratio, var,
    )  # fmt: skip


def flow_perception(
    flow: Tensor, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None, *,
    hcam: float = DEFAULT_MOUNT_HEIGHT, valid: Tensor | None = None,
    directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
) -> FlowResult:  # fmt: skip
    """Functional twin of :class:`FlowPerception`: eqs. 9, 10, 4–7 on ``|V|``, 11, 12.

    Shape:
        - flow: ``(B, 2, H, W)``; valid: ``(B, H, W)`` bool; x, y: ``(H, W)``
        - Output: :class:`FlowResult`

    Example:
        >>> import math
        >>> f = 0.5 / math.tan(math.radians(70))
        >>> c = (torch.arange(50.0, dtype=torch.float64) + 0.5) / 50 - 0.5
        >>> y, x = torch.meshgrid(c, c, indexing="ij")
        >>> z = torch.where(y > 0, f * 10 / y.clamp(min=1e-9), torch.full_like(y, 20.0))
        >>> z = z.clamp(max=20.0)   # ground, and a frontal wall 20 cm ahead
        >>> flow = (2.0 / z * torch.stack([x, y])).unsqueeze(0)   # 2 cm/frame forward
        >>> out = flow_perception(flow, x, y, f)
        >>> round(float(out.yaw_rate_deg[0]), 3), round(float(out.v[0]), 1)
        (0.0, 2.0)
        >>> [abs(d - t) < 1 for d, t in zip(out.distances[0].tolist(), (40, 20, 40))]
        [True, True, True]
    """
    fl = _check_image("flow", flow, valid, None)
    xg, yg = check_grid(x, y)
    plan = flow_plan(params or FlowParams(), xg, yg, f, hcam, directions_deg)
    return flow_pipeline(cast(plan, fl), fl, valid)


class _Pipeline(PlanModule):
    """A pipeline module: its plan's tensors as buffers, the backend each kind of input
    resolves to (memoised), its native kernel (built on first use)."""

    x: Tensor
    crop: Tensor

    def __init__(self, plan: Any, params: StereoParams | FlowParams) -> None:
        super().__init__(plan)
        self.params = params
        self._native_ok: bool | None = None
        self._resolved: dict[tuple[Any, ...], str] = {}
        self._kernel: Any = None

    def _backend(self, backend: str, t: Tensor) -> str:
        """:func:`layers.backends.resolve` for this model and input."""
        key = (backend, t.device.type, t.requires_grad)
        if key not in self._resolved:
            if self._native_ok is None:
                self._native_ok = native.supports(self.params)
            why = native.why_not(self._native_ok)
            self._resolved[key] = backends.resolve(backend, (t,), self._native_ok, why)
        return self._resolved[key]

    def _native(self) -> Any:
        if self._kernel is None:
            self._kernel = native.kernel(cast(self.plan, torch.zeros((), dtype=torch.float64)))
        return self._kernel

    def _in_chunks(
        self, pipeline: Callable[..., Any], t: Tensor, valid: Tensor | None,
        frames: dict[str, Tensor | None] | None = None, **kw: Any,
    ) -> Any:  # fmt: skip
        """``pipeline`` on the checked input ``t`` over chunks of :data:`CHUNK_FRAMES`
        frames, results concatenated; ``frames``: keyword arguments with one row per frame,
        chunked with ``t``."""
        plan = self.plan_for(t)
        frames = frames or {}
        if t.shape[0] <= CHUNK_FRAMES:
            return pipeline(plan, t, valid, **frames, **kw)

        def rows(v: Tensor | None, i: int) -> Tensor | None:
            return v if v is None else v[i : i + CHUNK_FRAMES]

        parts = [
            pipeline(plan, rows(t, i), rows(valid, i),
                     **{k: rows(v, i) for k, v in frames.items()}, **kw)
            for i in range(0, t.shape[0], CHUNK_FRAMES)
        ]  # fmt: skip
        return type(parts[0])(*(torch.cat(field) for field in zip(*parts, strict=True)))


def _valid_or_all(valid: Tensor | None, shape: torch.Size, device: torch.device) -> Tensor:
    return torch.ones(shape, dtype=torch.bool, device=device) if valid is None else valid


def _outputs(res: StereoResult | FlowResult, confidence: bool, variance: bool) -> Any:
    """The distances, then the confidences and the variances where asked for: one tensor
    alone, else a tuple."""
    out: tuple[Any, ...] = (res.distances,) + ((res.confidence,) if confidence else ())
    out += (res.variance,) if variance else ()
    return out if len(out) > 1 else out[0]


class StereoPerception(_Pipeline):
    """Disparity -> segmentation (eqs. 4–7) -> wall distances (eq. 8): arguments and shapes
    as :func:`stereo_perception`, on the grid ``x, y`` ``(H, W)``. :attr:`columns`: the
    image columns the distances depend on (:func:`layers.stereo.crop_columns`)."""

    def __init__(
        self, x: Tensor, y: Tensor, f: float, params: StereoParams | None = None, *,
        directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    ) -> None:  # fmt: skip
        p = params or StereoParams()
        xg, _ = check_grid(x, y)
        super().__init__(stereo_plan(p, xg, f, directions_deg), p)
        self.f = float(f)
        self.columns: list[int] = [] if self.crop.is_meta else self.crop.tolist()

    def forward(self, disparity: Tensor, valid: Tensor | None = None) -> StereoResult:
        return self._in_chunks(stereo_pipeline, _check_image("disparity", disparity, valid,
                                                             self.x.shape), valid)  # fmt: skip

    def distances(
        self, disparity: Tensor, valid: Tensor | None = None, *, backend: str = "auto",
        confidence: bool = False, variance: bool = False,
    ) -> Any:  # fmt: skip
        """The wall distances of :meth:`forward` alone, on a backend of :mod:`layers.backends`.

        Args:
            backend: ``auto`` (default), ``reference``, ``torch`` or ``native``.
            confidence: Also return the confidences (the curves' peaks).
            variance: Also return the readings' measured variances in log range
                (:attr:`StereoResult.variance`, eqs. R1–R3).

        Returns:
            ``(B, L)`` distances in cm in the input's dtype and device, equal to
            ``self(disparity, valid).distances`` to rounding; with ``confidence`` and
            ``variance`` the tuple ``(distances, confidences, variances)`` (those asked
            for, in that order), equal to ``.confidence`` and ``.variance`` to rounding.

        Raises:
            InputError: an unknown or unusable backend (the message lists the valid ones).
        """
        d = _check_image("disparity", disparity, valid, self.x.shape)
        name = self._backend(backend, d)
        if name == "reference":
            return _outputs(self(d, valid), confidence, variance)
        crop = self.crop.to(d.device)
        mask = _valid_or_all(valid, d.shape, d.device)
        return self.column_distances(
            d.index_select(-1, crop), mask.index_select(-1, crop), backend=name,
            confidence=confidence, variance=variance,
        )  # fmt: skip

    def column_distances(
        self, disparity: Tensor, valid: Tensor, *, backend: str = "auto", confidence: bool = False,
        variance: bool = False,
    ) -> Any:  # fmt: skip
        """:meth:`distances` of an image of only the :attr:`columns`, ``(B, H, C)`` (the
        per-step sensor renders only these; ``valid`` is required): the entry point of the
        ``torch`` and ``native`` backends; ``reference`` runs the full pipeline on them."""
        d = _check_image("disparity", disparity, valid, (self.x.shape[0], len(self.columns)))
        name = self._backend(backend, d)
        if name == "native":
            return self._native()(d, valid, confidence, variance)
        if name == "reference":
            res = self._in_chunks(stereo_pipeline, d, valid, cropped=True)
        else:
            res = stereo_pipeline(self.plan_for(d), d, valid, distances_only=True, cropped=True,
                                  variance=variance)  # fmt: skip
        return _outputs(res, confidence, variance)


class FlowPerception(_Pipeline):
    """Flow -> yaw rate -> ``|V|`` map -> segmentation -> ``vt``, ``v`` -> wall distances
    (eqs. 9, 10, 4–7, 11, 12): arguments and shapes as :func:`flow_perception`."""

    def __init__(
        self, x: Tensor, y: Tensor, f: float, params: FlowParams | None = None, *,
        hcam: float = DEFAULT_MOUNT_HEIGHT,
        directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    ) -> None:  # fmt: skip
        p = params or FlowParams()
        xg, yg = check_grid(x, y)
        super().__init__(flow_plan(p, xg, yg, f, hcam, directions_deg), p)
        self.f = self.template.f

    def forward(
        self, flow: Tensor, valid: Tensor | None = None, *, known_speed: Tensor | None = None,
        previous: Tensor | None = None,
    ) -> FlowResult:  # fmt: skip
        """The pipeline's every output; ``known_speed`` ``(B,)``: the ``vt = v - a omega``
        in cm/frame of the motion that made each frame, and ``previous`` ``(B,)`` the height
        ratios before it (NaN: none), for ``calibration = "ground-plane"``
        (:func:`layers.calibration.height_ratio`; otherwise not read)."""
        fl = _check_image("flow", flow, valid, self.x.shape)
        frames = self._calibration_inputs(fl, known_speed, previous)
        return self._in_chunks(flow_pipeline, fl, valid, frames)

    @property
    def calibrates(self) -> bool:
        """Whether the model estimates its height (:attr:`FlowParams.calibration`)."""
        return self.params.calibration != "none"

    def _calibration_inputs(
        self, fl: Tensor, known_speed: object, previous: object
    ) -> dict[str, Tensor | None]:
        dims = {"B": fl.shape[0]}
        out: dict[str, Tensor | None] = {}
        for name, value in (("known_speed", known_speed), ("previous", previous)):
            if value is not None:
                value = check_floating(name, check_shape(name, value, ("B",), dims)).to(fl)
            if name == "previous" and value is not None:
                check_positive_or_nan(name, value)
            out[name] = value
        return out

    def distances(
        self, flow: Tensor, valid: Tensor | None = None, *, backend: str = "auto",
        analytic_yaw_rate: Tensor | None = None, confidence: bool = False,
        known_speed: Tensor | None = None, previous: Tensor | None = None,
        variance: bool = False, with_ratio: bool = False,
    ) -> Any:  # fmt: skip
        """The wall distances of :meth:`forward` alone: as :meth:`StereoPerception.distances`
        of a flow ``(B, 2, H, W)`` in image cm/frame (a confidence is 0 where its distance is
        "far" or a visibility bound).

        ``analytic_yaw_rate`` ``(B,)`` rad/frame is only for flow that is exactly eq. 3's
        curvilinear flow of that yaw rate (no noise, no pitch): eq. 9's residual is then
        ``f y omega`` on every valid pixel, and ``torch`` and ``native`` evaluate eq. 9 by
        image rows (the same curve to rounding, 50 times fewer exponentials; the yaw rate is
        still read from the curve). ``reference`` ignores it. ``known_speed``, ``previous``:
        as :meth:`forward`'s (``known_speed`` also read by eq. R5 of the variances);
        ``variance``: also the readings' measured variances (:attr:`FlowResult.variance`),
        after the confidences; ``with_ratio``: also the height ratios ``(B,)`` last
        (:attr:`FlowResult.height_ratio`; 1 where the model does not calibrate,
        :attr:`calibrates`).
        """
        fl = _check_image("flow", flow, valid, self.x.shape)
        if analytic_yaw_rate is not None:
            check_shape("analytic_yaw_rate", analytic_yaw_rate, ("B",), {"B": fl.shape[0]})
        frames = self._calibration_inputs(fl, known_speed, previous)
        name = self._backend(backend, fl)
        if name == "reference":
            res = self._in_chunks(flow_pipeline, fl, valid, frames)
            d, c, v, ratio = res.distances, res.confidence, res.variance, res.height_ratio
        else:
            mask = _valid_or_all(valid, fl.shape[:1] + fl.shape[2:], fl.device)
            if name == "native":
                d, c, v, ratio = self._native().run(fl, mask, analytic_yaw_rate, confidence,
                                                    variance=variance, **frames)  # fmt: skip
            else:
                res = flow_pipeline(self.plan_for(fl), fl, mask, distances_only=True,
                                    analytic_yaw_rate=analytic_yaw_rate, variance=variance,
                                    **frames)  # fmt: skip
                d, c, v, ratio = res.distances, res.confidence, res.variance, res.height_ratio
        out = ((d, c) if confidence else (d,)) + ((v,) if variance else ())
        if with_ratio:
            out += (torch.ones_like(d[:, 0]) if ratio is None else ratio,)
        return out if len(out) > 1 else out[0]
