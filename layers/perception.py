"""The stereo and flow perception pipelines (paper §2.4; ``docs/model.md``).

- :class:`StereoPerception`: disparity -> segmentation (eqs. 4–7) -> three wall distances
  (eq. 8).
- :class:`FlowPerception`: flow -> yaw rate (eq. 9) -> translational flow and the per-pixel
  ``|V|`` map (eq. 10) -> segmentation of ``|V|`` -> translational speed ``vt`` from the
  ground (eq. 11) and forward speed ``v = vt + a omega`` -> three wall distances (eq. 12).

Each has a functional twin (:func:`stereo_perception`, :func:`flow_perception`) and returns
a small typed result carrying the estimates, their confidences (the peak of the averaged
tuning curve, 0 without samples), the intermediate maps and the tuning curves. The modules'
:meth:`~StereoPerception.distances` is distance-only inference on a chosen backend
(:mod:`layers.backends`).

Units: distances in cm along the visual directions ``beta = (+60, 0, -60)`` deg (positive to
the camera's right, always in that order), yaw rate in rad/frame (``> 0`` turns right),
speeds in cm/frame. Degenerate inputs never give NaN: a direction without wall samples, or
a frame without any valid pixel, reads "far" — the distance bank's upper end, 100 cm — with
confidence 0; in a frame without ground pixels (``vt`` undefined) a direction that sees a
moving wall reads the floor's visibility limit instead (``FlowResult.distance_bounded``,
:attr:`layers.FlowParams.no_ground`); an undefined ``vt`` is reported as
``v_trans = v = 0`` with ``v_trans_confidence = 0``; no valid pixel gives ``omega = 0`` with
confidence 0.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

from layers import backends, native
from layers.checks import (
    as_scalar,
    check_bool_mask,
    check_floating,
    check_grid,
    check_positive,
    check_shape,
)
from layers.flow import (
    FlowDistanceEstimate,
    FlowWallDistance,
    ReciprocalDepth,
    ReciprocalDepthMap,
    SpeedEstimate,
    TranslationalSpeed,
    YawRate,
    YawRateEstimate,
    flow_wall_distance,
    reciprocal_depth,
    translational_flow,
    translational_speed,
    yaw_rate,
)
from layers.params import FlowParams, StereoParams
from layers.segmentation import Segmentation, SegmentationResult, segment
from layers.stereo import (
    DEFAULT_DIRECTIONS_DEG,
    StereoDistance,
    stereo_distance,
)

__all__ = [
    "FlowPerception",
    "FlowResult",
    "StereoPerception",
    "StereoResult",
    "flow_perception",
    "stereo_perception",
]


class StereoResult(NamedTuple):
    """Output of :class:`StereoPerception`.

    Attributes:
        distances: ``(B, L)`` wall distances in cm for ``beta = (+60, 0, -60)`` deg; 100 cm
            ("far") where ``confidence`` is 0.
        confidence: ``(B, L)`` peak of each averaged tuning curve; 0 without wall samples.
        curves: ``(B, L, 99)`` averaged distance tuning curves (eq. 8).
        ground: ``(B, H, W)`` bool, ground pixels of the disparity map.
        wall: ``(B, H, W)`` bool, wall pixels of the disparity map.
        tune_x: ``(B, H, W)`` ground tuning map (eq. 5), 0 at junk pixels.
        tune_y: ``(B, H, W)`` wall tuning map (eq. 6), 0 at junk pixels.
    """

    distances: Tensor
    confidence: Tensor
    curves: Tensor
    ground: Tensor
    wall: Tensor
    tune_x: Tensor
    tune_y: Tensor


class FlowResult(NamedTuple):
    """Output of :class:`FlowPerception`.

    Attributes:
        distances: ``(B, L)`` wall distances in cm for ``beta = (+60, 0, -60)`` deg; 100 cm
            ("far") where ``confidence`` is 0.
        confidence: ``(B, L)`` peak of each averaged distance tuning curve; 0 without wall
            samples or without a defined ``vt``.
        yaw_rate: ``(B,)`` yaw rate ``omega`` in rad/frame, ``> 0`` turning right
            (:attr:`yaw_rate_deg` in deg/frame).
        yaw_rate_confidence: ``(B,)`` peak of the yaw-rate curve; 0 without valid pixels.
        v_trans: ``(B,)`` signed total translational speed ``vt = vz - a omega`` in
            cm/frame; 0 where undefined.
        v: ``(B,)`` forward speed ``vz = vt + a omega`` in cm/frame; 0 where ``vt`` is
            undefined.
        v_trans_confidence: ``(B,)`` peak of the speed curve; 0 without ground pixels
            (``vt`` undefined).
        yaw_curve: ``(B, 101)`` yaw-rate tuning curve (eq. 9).
        vt_curve: ``(B, 180)`` signed speed tuning curve (eq. 11).
        distance_curves: ``(B, L, 99)`` distance tuning curves (eq. 12).
        reciprocal_depth: ``(B, H, W)`` the ``|V|`` map in 1/frame (eq. 10), 0 where invalid.
        reciprocal_depth_valid: ``(B, H, W)`` bool, pixels with a ``|V|`` read-out.
        ground: ``(B, H, W)`` bool, ground pixels of the ``|V|`` map.
        wall: ``(B, H, W)`` bool, wall pixels of the ``|V|`` map.
        translational_flow: ``(B, 2, H, W)`` flow with the estimated rotation removed.
        distance_bounded: ``(B, L)`` bool, distances that are the floor's visibility limit
            (an upper bound) in frames without ground (:attr:`layers.FlowParams.no_ground`).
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

    @property
    def yaw_rate_deg(self) -> Tensor:
        """``(B,)`` yaw rate in deg/frame."""
        return torch.rad2deg(self.yaw_rate)


#: Frames per chunk of the pipeline modules' forward. A frame's results do not depend on
#: the batch it is in, so a large batch is run in chunks of this many frames, which keeps
#: the temporaries (``(frames, 3, H, 99)`` tunings, ``(frames, H, W)`` maps) cache-sized;
#: the outputs are the same, bit for bit.
CHUNK_FRAMES = 32


def _in_chunks(fn: Callable[..., Any], n: int, *tensors: Tensor | None) -> Any:
    """``fn(*tensors)`` over chunks of :data:`CHUNK_FRAMES` frames, results concatenated."""
    if n <= CHUNK_FRAMES:
        return fn(*tensors)
    parts = [
        fn(*(t if t is None else t[i : i + CHUNK_FRAMES] for t in tensors))
        for i in range(0, n, CHUNK_FRAMES)
    ]
    return type(parts[0])(*(torch.cat(field) for field in zip(*parts, strict=True)))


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


def stereo_perception(
    disparity: Tensor,
    x: Tensor,
    f: float,
    params: StereoParams | None = None,
    *,
    valid: Tensor | None = None,
    directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
) -> StereoResult:
    """Functional twin of :class:`StereoPerception`: segment, then eq. 8.

    Args:
        disparity: Disparity ``f b / Z`` in cm.
        x: Image x coordinates of the pixel centres.
        f: Focal length in cm.
        params: Default :class:`StereoParams` (Table 1).
        valid: Pixels with a signal (bool); all finite pixels if ``None``.
        directions_deg: Visual directions, deg, positive to the right.

    Shape:
        - disparity: ``(B, H, W)``; valid: ``(B, H, W)`` bool; x: ``(H, W)``
        - Output: :class:`StereoResult`

    Example:
        >>> import math
        >>> f = 0.5 / math.tan(math.radians(70))
        >>> xs = (torch.arange(50.0, dtype=torch.float64) + 0.5) / 50 - 0.5
        >>> disp = torch.full((2, 50, 50), f * 10 / 30.0, dtype=torch.float64)  # frontal wall
        >>> out = stereo_perception(disp, xs.expand(50, 50), f)
        >>> out.distances[:, 1].tolist()  # 30 cm ahead, read out on the 99-distance bank
        [29.54..., 29.54...]
    """
    p = params or StereoParams()
    _check_image("disparity", disparity, valid, None)
    seg = segment(disparity, valid, p.segmentation)
    est = stereo_distance(disparity, seg.wall, x, f, p, directions_deg=directions_deg, valid=valid)
    return StereoResult(
        est.distance, est.confidence, est.curve, seg.ground, seg.wall, seg.tune_x, seg.tune_y
    )


def flow_perception(
    flow: Tensor,
    x: Tensor,
    y: Tensor,
    f: float,
    params: FlowParams | None = None,
    *,
    hcam: float = 10.0,
    valid: Tensor | None = None,
    directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
) -> FlowResult:
    """Functional twin of :class:`FlowPerception`: eqs. 9, 10, 4–7 on ``|V|``, 11, 12.

    Args:
        flow: Optic flow ``(xdot, ydot)`` in image cm/frame.
        x: Image x coordinates.
        y: Image y coordinates (down; ground at ``y > 0``).
        f: Focal length in cm.
        params: Default :class:`FlowParams` (Table 1).
        hcam: The camera's height above the ground in cm (10).
        valid: Pixels with a signal (bool); all pixels with finite flow if ``None``.
        directions_deg: Visual directions, deg, positive to the right.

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
        >>> truth = (40.0, 20.0, 40.0)   # ranges to the wall along beta = 60, 0, -60 deg
        >>> [abs(d - t) < 1.0 for d, t in zip(out.distances[0].tolist(), truth)]
        [True, True, True]
    """
    p = params or FlowParams()
    fl = _check_image("flow", flow, valid, None)
    fv = check_positive("f", f)
    yaw = yaw_rate(fl, x, y, fv, p, valid=valid)
    flow_t = translational_flow(fl, x, y, fv, yaw.omega)
    depth = reciprocal_depth(flow_t, x, y, p, valid=valid)
    flow_t = torch.where(depth.valid.unsqueeze(1), flow_t, 0.0)
    seg = segment(depth.magnitude, depth.valid, p.segmentation)
    speed = translational_speed(flow_t, x, y, fv, seg.ground, p, hcam=hcam, valid=depth.valid)
    dist = flow_wall_distance(
        flow_t, x, y, fv, speed.v_trans, seg.wall, p, directions_deg=directions_deg,
        v_trans_valid=speed.confidence > 0, valid=depth.valid, hcam=hcam,
    )  # fmt: skip
    a = as_scalar("offset", p.offset, fl, allow_zero=True)
    return _flow_result(yaw, flow_t, depth, seg, speed, dist, a)


def _flow_result(
    yaw: YawRateEstimate,
    flow_t: Tensor,
    depth: ReciprocalDepthMap,
    seg: SegmentationResult,
    speed: SpeedEstimate,
    dist: FlowDistanceEstimate,
    offset: Tensor,
) -> FlowResult:
    defined = speed.confidence > 0
    v = speed.v_trans + offset * yaw.omega
    v = torch.where(defined, v, 0.0)
    return FlowResult(
        distances=dist.distance,
        confidence=dist.confidence,
        yaw_rate=yaw.omega,
        yaw_rate_confidence=yaw.confidence,
        v_trans=speed.v_trans,
        v=v,
        v_trans_confidence=speed.confidence,
        yaw_curve=yaw.curve,
        vt_curve=speed.curve,
        distance_curves=dist.curve,
        reciprocal_depth=depth.magnitude,
        reciprocal_depth_valid=depth.valid,
        ground=seg.ground,
        wall=seg.wall,
        translational_flow=flow_t,
        distance_bounded=dist.bounded,
    )


class _Backends:
    """The distance-only plans of one model, per backend, device and dtype (built once), and
    whether the native backend runs its parameters here (asked once)."""

    def __init__(self, params: StereoParams | FlowParams) -> None:
        self.plans: dict[tuple[str, str, torch.dtype], Any] = {}
        self._params = params
        self._ok: bool | None = None
        self._resolved: dict[tuple[Any, ...], str] = {}

    def resolve(self, backend: str, inputs: tuple[Tensor, ...]) -> str:
        """:func:`layers.backends.resolve` for this model (memoised per kind of input)."""
        key = (backend, *((t.device.type, t.requires_grad) for t in inputs))
        name = self._resolved.get(key)
        if name is None:
            name = self._resolved[key] = self._resolve(backend, inputs)
        return name

    def _resolve(self, backend: str, inputs: tuple[Tensor, ...]) -> str:
        if self._ok is None:
            p = self._params
            ok = (
                native.supports_stereo(p)
                if isinstance(p, StereoParams)
                else native.supports_flow(p)
            )
            self._ok = ok
        return backends.resolve(backend, inputs, self._ok, native.why_not(self._ok))

    def get(self, key: tuple[str, str, torch.dtype], build: Callable[[], Any]) -> Any:
        plan = self.plans.get(key)
        if plan is None:
            plan = self.plans[key] = build()
        return plan


def _valid_or_all(valid: Tensor | None, shape: torch.Size, device: torch.device) -> Tensor:
    return torch.ones(shape, dtype=torch.bool, device=device) if valid is None else valid


class StereoPerception(nn.Module):
    """Disparity -> segmentation (eqs. 4–7) -> wall distances (eq. 8).

    Args:
        x: Image x coordinates of the pixel centres, ``(H, W)``.
        y: Image y coordinates (down), ``(H, W)`` (checked with ``x`` as a grid).
        f: Focal length in cm (``0.5 / tan(70 deg)`` for Table 1).
        params: Default :class:`StereoParams` (Table 1).
        directions_deg: Visual directions, deg, positive to the right (``(60, 0, -60)``).

    Attributes:
        columns: The image columns the distances depend on (:func:`layers.backends.crop_columns`).

    Shape:
        - disparity: ``(B, H, W)`` float32 or float64; valid: ``(B, H, W)`` bool or ``None``
        - Output: :class:`StereoResult`

    Example:
        >>> import math
        >>> c = (torch.arange(50.0) + 0.5) / 50 - 0.5
        >>> y, x = torch.meshgrid(c, c, indexing="ij")
        >>> sensor = StereoPerception(x, y, 0.5 / math.tan(math.radians(70)))
        >>> out = sensor(torch.full((4, 50, 50), 0.05))   # a frontal wall, Z = 36.4 cm
        >>> out.distances.shape, out.curves.shape
        (torch.Size([4, 3]), torch.Size([4, 3, 99]))
        >>> torch.allclose(sensor.distances(torch.full((4, 50, 50), 0.05)), out.distances)
        True
    """

    def __init__(
        self,
        x: Tensor,
        y: Tensor,
        f: float,
        params: StereoParams | None = None,
        *,
        directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    ) -> None:
        super().__init__()
        self.params = p = params or StereoParams()
        xg, _ = check_grid(x, y)
        self.segmentation = Segmentation(p.segmentation)
        self.distance = StereoDistance(xg, f, p, directions_deg=directions_deg)
        self.width = int(xg.shape[1])
        self.columns: list[int] = (
            [] if xg.is_meta else backends.crop_columns(self.distance.column, self.width)
        )
        self._backends = _Backends(p)

    def forward(self, disparity: Tensor, valid: Tensor | None = None) -> StereoResult:
        d = _check_image("disparity", disparity, valid, self.distance.x.shape)
        return _in_chunks(self._forward, d.shape[0], d, valid)

    def _forward(self, disparity: Tensor, valid: Tensor | None) -> StereoResult:
        seg = self.segmentation(disparity, valid)
        est = self.distance(disparity, seg.wall, valid)
        return StereoResult(
            est.distance, est.confidence, est.curve, seg.ground, seg.wall, seg.tune_x, seg.tune_y
        )

    def _plan(self, kind: str, like: Tensor) -> Any:
        def build() -> Any:
            plan = backends.stereo_plan(
                self.distance.column, self.distance.weight, self.distance.column_x, self.width,
                self.distance.f, self.params, self.distance.directions_deg,
                like.device, torch.float64 if kind == "native" else like.dtype,
            )  # fmt: skip
            return (
                native.stereo_kernel(plan, self.distance.x.shape[0]) if kind == "native" else plan
            )

        return self._backends.get((kind, str(like.device), like.dtype), build)

    def distances(
        self, disparity: Tensor, valid: Tensor | None = None, *, backend: str = "auto",
        confidence: bool = False,
    ) -> Any:  # fmt: skip
        """The wall distances of :meth:`forward` alone, on a backend of :mod:`layers.backends`.

        Args:
            disparity: Disparity in cm.
            valid: Pixels with a signal (all finite pixels if ``None``).
            backend: ``auto`` (default), ``reference``, ``torch`` or ``native``.
            confidence: Also return the confidences (the curves' peaks).

        Returns:
            ``(B, L)`` distances in cm, ``disparity``'s dtype and device; equal to
            ``self(disparity, valid).distances`` to rounding. With ``confidence``, the pair
            ``(distances, confidences)``, the latter equal to ``.confidence`` to rounding.

        Raises:
            InputError: an unknown or unusable backend (the message lists the valid ones).

        Shape:
            - disparity: ``(B, H, W)``; valid: ``(B, H, W)`` bool or ``None``
            - Output: ``(B, L)``
        """
        d = _check_image("disparity", disparity, valid, self.distance.x.shape)
        name = self._backends.resolve(backend, (d,))
        if name == "reference":
            res = self(d, valid)
            return (res.distances, res.confidence) if confidence else res.distances
        crop = torch.tensor(self.columns, dtype=torch.long, device=d.device)
        mask = _valid_or_all(valid, d.shape, d.device)
        return self.column_distances(
            d.index_select(-1, crop), mask.index_select(-1, crop), backend=name,
            confidence=confidence,
        )  # fmt: skip

    def column_distances(
        self, disparity: Tensor, valid: Tensor, *, backend: str = "auto", confidence: bool = False
    ) -> Any:
        """:meth:`distances` of an image of which only :attr:`columns` are given.

        The per-step stereo sensor renders only these columns (a quarter of a 50-column
        image): this is the one entry point of the ``torch`` and ``native`` backends, and
        ``reference`` runs the full pipeline on a grid of these columns. With
        ``confidence``, returns ``(distances, confidences)``.

        Shape:
            - disparity: ``(B, H, C)``; valid: ``(B, H, C)`` bool, ``C = len(columns)``
            - Output: ``(B, L)`` (each of the pair with ``confidence``)
        """
        shape = (self.distance.x.shape[0], len(self.columns))
        d = _check_image("disparity", disparity, valid, shape)
        name = self._backends.resolve(backend, (d,))
        if name == "reference":
            res = self._cropped_reference()(d, valid)
            return (res.distances, res.confidence) if confidence else res.distances
        plan = self._plan(name, d)
        if name == "native":
            return plan(d, valid, confidence)
        return backends.torch_stereo(plan, d, valid, confidence)

    def _cropped_reference(self) -> StereoPerception:
        def build() -> StereoPerception:
            crop = torch.tensor(self.columns, dtype=torch.long)
            x = self.distance.x.cpu()[:, crop]
            y = torch.zeros_like(x) + torch.arange(x.shape[0], dtype=x.dtype).unsqueeze(-1)
            return StereoPerception(x, y, self.distance.f, self.params,
                                    directions_deg=self.distance.directions_deg.cpu())  # fmt: skip

        module = self._backends.get(("crop", "cpu", torch.float64), build)
        return module.to(self.distance.x.device)


class FlowPerception(nn.Module):
    """Flow -> yaw rate -> ``|V|`` map -> segmentation -> ``vt``, ``v`` -> wall distances.

    Eqs. 9, 10, 4–7 (on ``|V|``), 11 and 12; see :func:`flow_perception` for the steps and
    the degenerate cases.

    Args:
        x: Image x coordinates, ``(H, W)``.
        y: Image y coordinates (down), ``(H, W)``.
        f: Focal length in cm.
        params: Default :class:`FlowParams` (Table 1).
        hcam: The camera's height above the ground in cm (10).
        directions_deg: Visual directions, deg, positive to the right (``(60, 0, -60)``).

    Shape:
        - flow: ``(B, 2, H, W)`` float32 or float64; valid: ``(B, H, W)`` bool or ``None``
        - Output: :class:`FlowResult`

    Example:
        >>> import math
        >>> c = (torch.arange(50.0) + 0.5) / 50 - 0.5
        >>> y, x = torch.meshgrid(c, c, indexing="ij")
        >>> sensor = FlowPerception(x, y, 0.5 / math.tan(math.radians(70)))
        >>> out = sensor(torch.zeros(3, 2, 50, 50))   # no motion: no depth
        >>> out.distances.tolist()[0], out.v_trans_confidence.tolist()
        ([100.0, 100.0, 100.0], [0.0, 0.0, 0.0])
    """

    offset: Tensor

    def __init__(
        self,
        x: Tensor,
        y: Tensor,
        f: float,
        params: FlowParams | None = None,
        *,
        hcam: float = 10.0,
        directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    ) -> None:
        super().__init__()
        self.params = p = params or FlowParams()
        xg, yg = check_grid(x, y)
        self.f = check_positive("f", f)
        self.hcam = check_positive("hcam", hcam)
        self.register_buffer("offset", torch.tensor(p.offset, dtype=torch.float64),
                             persistent=False)  # fmt: skip
        self.yaw = YawRate(xg, yg, f, p)
        self.depth = ReciprocalDepth(xg, yg, p)
        self.segmentation = Segmentation(p.segmentation)
        self.speed = TranslationalSpeed(xg, yg, f, p, hcam=hcam)
        self.distance = FlowWallDistance(xg, yg, f, p, directions_deg=directions_deg, hcam=hcam)
        self._backends = _Backends(p)

    def forward(self, flow: Tensor, valid: Tensor | None = None) -> FlowResult:
        fl = _check_image("flow", flow, valid, self.yaw.x.shape)
        return _in_chunks(self._forward, fl.shape[0], fl, valid)

    def _forward(self, fl: Tensor, valid: Tensor | None) -> FlowResult:
        yaw = self.yaw(fl, valid)
        flow_t = translational_flow(fl, self.yaw.x, self.yaw.y, self.f, yaw.omega)
        depth = self.depth(flow_t, valid)
        flow_t = torch.where(depth.valid.unsqueeze(1), flow_t, 0.0)
        seg = self.segmentation(depth.magnitude, depth.valid)
        speed = self.speed(flow_t, seg.ground, depth.valid)
        defined = speed.confidence > 0
        dist = self.distance(flow_t, speed.v_trans, seg.wall, defined, depth.valid)
        a = as_scalar("offset", self.offset, fl)
        return _flow_result(yaw, flow_t, depth, seg, speed, dist, a)

    def distances(
        self,
        flow: Tensor,
        valid: Tensor | None = None,
        *,
        backend: str = "auto",
        analytic_yaw_rate: Tensor | None = None,
        confidence: bool = False,
    ) -> Any:
        """The wall distances of :meth:`forward` alone, on a backend of :mod:`layers.backends`.

        Args:
            flow: Optic flow in image cm/frame.
            valid: Pixels with a signal (all pixels with finite flow if ``None``).
            backend: ``auto`` (default), ``reference``, ``torch`` or ``native``.
            analytic_yaw_rate: ``(B,)`` rad/frame, only for flow that is exactly eq. 3's
                curvilinear flow of this yaw rate (no noise): eq. 9's residual is then
                ``f y omega`` on every valid pixel, and the ``torch`` and ``native``
                backends evaluate eq. 9 by image rows — the same curve to rounding, 50
                times fewer exponentials. The yaw rate is still estimated from the curve;
                ``reference`` ignores the argument. Wrong for any other flow (noisy, or
                seen by a pitched camera).
            confidence: Also return the confidences (the curves' peaks; 0 where a distance
                is "far" or a visibility bound, ``FlowResult.distance_bounded``).

        Returns:
            ``(B, L)`` distances in cm, ``flow``'s dtype and device; equal to
            ``self(flow, valid).distances`` to rounding. With ``confidence``, the pair
            ``(distances, confidences)``, the latter equal to ``.confidence`` to rounding.

        Raises:
            InputError: an unknown or unusable backend (the message lists the valid ones).

        Shape:
            - flow: ``(B, 2, H, W)``; valid: ``(B, H, W)`` bool or ``None``;
              analytic_yaw_rate: ``(B,)``
            - Output: ``(B, L)``
        """
        fl = _check_image("flow", flow, valid, self.yaw.x.shape)
        if analytic_yaw_rate is not None:
            check_shape("analytic_yaw_rate", analytic_yaw_rate, ("B",), {"B": fl.shape[0]})
        name = self._backends.resolve(backend, (fl,))
        if name == "reference":
            res = self(fl, valid)
            return (res.distances, res.confidence) if confidence else res.distances
        mask = _valid_or_all(valid, fl.shape[:1] + fl.shape[2:], fl.device)
        dtype = torch.float64 if name == "native" else fl.dtype

        def build() -> Any:
            plan = backends.flow_plan(
                self.yaw.x, self.yaw.y, self.f, self.hcam, self.params, self.distance.column,
                self.distance.weight, self.distance.column_x, self.distance.directions_deg,
                fl.device, dtype,
            )  # fmt: skip
            return native.flow_kernel(plan) if name == "native" else plan

        plan = self._backends.get((name, str(fl.device), fl.dtype), build)
        if name == "native":
            return plan(fl, mask, analytic_yaw_rate, confidence)
        return backends.torch_flow(plan, fl, mask, analytic_yaw_rate, confidence)
