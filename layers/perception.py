"""The stereo and flow perception pipelines (paper §2.4, ``PAPER.md`` §3).

- :class:`StereoPerception`: disparity -> segmentation (eqs. 4–7) -> three wall distances
  (eq. 8).
- :class:`FlowPerception`: flow -> yaw rate (eq. 9) -> translational flow and the per-pixel
  ``|V|`` map (eq. 10) -> segmentation of ``|V|`` -> translational speed ``vt`` from the
  ground (eq. 11) and forward speed ``v = vt + a omega`` -> three wall distances (eq. 12).

Each has a functional twin (:func:`stereo_perception`, :func:`flow_perception`) and returns
a small typed result carrying the estimates, their confidences (the peak of the averaged
tuning curve, 0 without samples), the intermediate maps and the tuning curves.

Units: distances in cm along the visual directions ``beta = (+60, 0, -60)`` deg (positive to
the camera's right, always in that order), yaw rate in rad/frame (``> 0`` turns right),
speeds in cm/frame. Degenerate inputs never give NaN: a direction without wall samples, a
frame without ground pixels (``vt`` undefined) or without any valid pixel reads "far" — the
distance bank's upper end, 100 cm — with confidence 0; an undefined ``vt`` is reported as
``v_trans = v = 0`` with ``v_trans_confidence = 0``; no valid pixel gives ``omega = 0`` with
confidence 0.
"""

from __future__ import annotations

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
from layers.flow import (
    SD_FLOW,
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
from layers.segmentation import Segmentation, SegmentationResult, segment
from layers.stereo import (
    DEFAULT_DIRECTIONS_DEG,
    DistanceEstimate,
    StereoDistance,
    stereo_distance,
)
from layers.tuning import module_bank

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
        distances: ``(B, 3)`` wall distances in cm for ``beta = (+60, 0, -60)`` deg; 100 cm
            ("far") where ``confidence`` is 0.
        confidence: ``(B, 3)`` peak of each averaged tuning curve; 0 without wall samples.
        curves: ``(B, 3, 99)`` averaged distance tuning curves (eq. 8).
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
        distances: ``(B, 3)`` wall distances in cm for ``beta = (+60, 0, -60)`` deg; 100 cm
            ("far") where ``confidence`` is 0.
        confidence: ``(B, 3)`` peak of each averaged distance tuning curve; 0 without wall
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
        distance_curves: ``(B, 3, 99)`` distance tuning curves (eq. 12).
        reciprocal_depth: ``(B, H, W)`` the ``|V|`` map in 1/frame (eq. 10), 0 where invalid.
        reciprocal_depth_valid: ``(B, H, W)`` bool, pixels with a ``|V|`` read-out.
        ground: ``(B, H, W)`` bool, ground pixels of the ``|V|`` map.
        wall: ``(B, H, W)`` bool, wall pixels of the ``|V|`` map.
        translational_flow: ``(B, 2, H, W)`` flow with the estimated rotation removed.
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

    @property
    def yaw_rate_deg(self) -> Tensor:
        """``(B,)`` yaw rate in deg/frame."""
        return torch.rad2deg(self.yaw_rate)


#: Frames per chunk of the pipeline modules' forward. A frame's results do not depend on
#: the batch it is in, so a large batch is run in chunks of this many frames, which keeps
#: the temporaries (``(frames, 3, H, 99)`` tunings, ``(frames, H, W)`` maps) cache-sized;
#: the outputs are the same, bit for bit.
CHUNK_FRAMES = 32


def _in_chunks(fn, n: int, *tensors: Tensor | None):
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
    *,
    valid: Tensor | None = None,
    baseline: float | Tensor = 10.0,
    directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    sx: float | Tensor = 0.01,
    sy: float | Tensor = 0.1,
    eta: float | Tensor = 0.4,
    sd: float | Tensor = 0.1,
    bank: Tensor | None = None,
    neighbors: int = 1,
) -> StereoResult:
    """Functional twin of :class:`StereoPerception`: segment, then eq. 8.

    Args:
        disparity: Disparity ``f b / Z`` in cm.
        x: Image x coordinates of the pixel centres.
        f: Focal length in cm.
        valid: Pixels with a signal (bool); all finite pixels if ``None``.
        baseline: Stereo baseline in cm (10).
        directions_deg: Visual directions, deg, positive to the right.
        sx: Ground tuning width (0.01).
        sy: Wall tuning width (0.1).
        eta: Segmentation threshold (0.4).
        sd: Distance tuning width, natural-log units (0.1).
        bank: Distance bank in cm; default ``log_bank(1, 100, 99)``.
        neighbors: Read-out neighbours (1).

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
    _check_image("disparity", disparity, valid, None)
    seg = segment(disparity, valid, sx=sx, sy=sy, eta=eta)
    est = stereo_distance(
        disparity,
        seg.wall,
        x,
        f,
        baseline=baseline,
        directions_deg=directions_deg,
        bank=bank,
        sd=sd,
        neighbors=neighbors,
        valid=valid,
    )
    return StereoResult(
        est.distance, est.confidence, est.curve, seg.ground, seg.wall, seg.tune_x, seg.tune_y
    )


def flow_perception(
    flow: Tensor,
    x: Tensor,
    y: Tensor,
    f: float,
    *,
    valid: Tensor | None = None,
    offset: float | Tensor = 10.0,
    hcam: float | Tensor = 10.0,
    directions_deg: Sequence[float] | Tensor = DEFAULT_DIRECTIONS_DEG,
    sx: float | Tensor = 0.01,
    sy: float | Tensor = 0.1,
    eta: float | Tensor = 0.4,
    s_omega: float | Tensor = 0.01,
    s_V: float | Tensor = 1.0,
    s_v: float | Tensor = 0.1,
    sd: float | Tensor = SD_FLOW,
    yaw_bank: Tensor | None = None,
    depth_bank: Tensor | None = None,
    speed_bank: Tensor | None = None,
    distance_bank: Tensor | None = None,
    neighbors: int = 1,
    depth_neighbors: int = 1,
    fast: bool = True,
) -> FlowResult:
    """Functional twin of :class:`FlowPerception`: eqs. 9, 10, 4–7 on ``|V|``, 11, 12.

    Args:
        flow: Optic flow ``(xdot, ydot)`` in image cm/frame.
        x: Image x coordinates.
        y: Image y coordinates (down; ground at ``y > 0``).
        f: Focal length in cm.
        valid: Pixels with a signal (bool); all pixels with finite flow if ``None``.
        offset: Camera mounting offset ``a`` of eq. 3 in cm (10): ``v = vt + a omega``.
        hcam: Camera height in cm (10).
        directions_deg: Visual directions, deg, positive to the right.
        sx: Ground tuning width of the ``|V|`` segmentation (0.01).
        sy: Wall tuning width (0.1).
        eta: Segmentation threshold (0.4, assumed equal to the disparity one).
        s_omega: Yaw-rate residual width (0.01).
        s_V: ``|V|`` tuning width, natural-log units (1).
        s_v: Speed tuning width, natural-log units (0.1).
        sd: Distance tuning width, natural-log units (``sqrt(log 2)``).
        yaw_bank: Yaw rates in rad/frame; default 101 linear in ``[-100, 100]`` deg/frame.
        depth_bank: ``V_k`` in 1/frame; default ``log_bank(1e-5, 1e2, 245)``.
        speed_bank: Signed speeds in cm/frame; default ``signed_log_bank(1e-2, 1e2, 90)``.
        distance_bank: Distances in cm; default ``log_bank(1, 100, 99)``.
        neighbors: Read-out neighbours of the averaged curves (yaw, speed, distances) (1).
        depth_neighbors: Read-out neighbours of the per-pixel ``|V|`` (1; 0 = argmax).
        fast: Windowed per-pixel ``|V|`` read-out (see :func:`layers.flow.reciprocal_depth`).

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
    fl = _check_image("flow", flow, valid, None)
    fv = check_positive("f", f)
    yaw = yaw_rate(fl, x, y, fv, bank=yaw_bank, s_omega=s_omega, neighbors=neighbors, valid=valid)
    flow_t = translational_flow(fl, x, y, fv, yaw.omega)
    depth = reciprocal_depth(
        flow_t,
        x,
        y,
        bank=depth_bank,
        s_V=s_V,
        neighbors=depth_neighbors,
        valid=valid,
        fast=fast,
    )
    flow_t = torch.where(depth.valid.unsqueeze(1), flow_t, 0.0)
    seg = segment(depth.magnitude, depth.valid, sx=sx, sy=sy, eta=eta)
    speed = translational_speed(
        flow_t,
        x,
        y,
        fv,
        seg.ground,
        hcam=hcam,
        bank=speed_bank,
        s_v=s_v,
        neighbors=neighbors,
        valid=depth.valid,
    )
    defined = speed.confidence > 0
    dist = flow_wall_distance(
        flow_t,
        x,
        y,
        fv,
        speed.v_trans,
        seg.wall,
        v_trans_valid=defined,
        directions_deg=directions_deg,
        bank=distance_bank,
        sd=sd,
        neighbors=neighbors,
        valid=depth.valid,
    )
    a = as_scalar("offset", offset, fl, allow_zero=True)
    return _flow_result(yaw, flow_t, depth, seg, speed, dist, a)


def _flow_result(
    yaw: YawRateEstimate,
    flow_t: Tensor,
    depth: ReciprocalDepthMap,
    seg: SegmentationResult,
    speed: SpeedEstimate,
    dist: DistanceEstimate,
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
    )


class StereoPerception(nn.Module):
    """Disparity -> segmentation (eqs. 4–7) -> wall distances (eq. 8).

    Args:
        x: Image x coordinates of the pixel centres, ``(H, W)``.
        y: Image y coordinates (down), ``(H, W)`` (checked with ``x`` as a grid).
        f: Focal length in cm (``0.5 / tan(70 deg)`` for Table 1).
        baseline: Stereo baseline ``b`` in cm (10).
        directions_deg: Visual directions, deg, positive to the right (``(60, 0, -60)``).
        sx: Ground tuning width (0.01).
        sy: Wall tuning width (0.1).
        eta: Segmentation threshold (0.4).
        sd: Distance tuning width, natural-log units (0.1).
        bank_range: Distance bank ends in cm (``(1, 100)``), log-spaced.
        bank_size: Number of distances (99).
        neighbors: Read-out neighbours (1).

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
    """

    def __init__(
        self,
        x: Tensor,
        y: Tensor,
        f: float,
        *,
        baseline: float = 10.0,
        directions_deg: Sequence[float] = DEFAULT_DIRECTIONS_DEG,
        sx: float = 0.01,
        sy: float = 0.1,
        eta: float = 0.4,
        sd: float = 0.1,
        bank_range: tuple[float, float] = (1.0, 100.0),
        bank_size: int = 99,
        neighbors: int = 1,
    ) -> None:
        super().__init__()
        xg, _ = check_grid(x, y)
        self.segmentation = Segmentation(sx, sy, eta)
        self.distance = StereoDistance(
            xg,
            f,
            baseline=baseline,
            directions_deg=directions_deg,
            bank_range=bank_range,
            bank_size=bank_size,
            sd=sd,
            neighbors=neighbors,
        )

    def forward(self, disparity: Tensor, valid: Tensor | None = None) -> StereoResult:
        d = _check_image("disparity", disparity, valid, self.distance.x.shape)
        return _in_chunks(self._forward, d.shape[0], d, valid)

    def _forward(self, disparity: Tensor, valid: Tensor | None) -> StereoResult:
        seg = self.segmentation(disparity, valid)
        est = self.distance(disparity, seg.wall, valid)
        return StereoResult(
            est.distance, est.confidence, est.curve, seg.ground, seg.wall, seg.tune_x, seg.tune_y
        )


class FlowPerception(nn.Module):
    """Flow -> yaw rate -> ``|V|`` map -> segmentation -> ``vt``, ``v`` -> wall distances.

    Eqs. 9, 10, 4–7 (on ``|V|``), 11 and 12; see :func:`flow_perception` for the steps and
    the degenerate cases.

    Args:
        x: Image x coordinates, ``(H, W)``.
        y: Image y coordinates (down), ``(H, W)``.
        f: Focal length in cm.
        offset: Mounting offset ``a`` in cm (10): ``v = vt + a omega``.
        hcam: Camera height in cm (10).
        directions_deg: Visual directions, deg, positive to the right (``(60, 0, -60)``).
        sx: Ground tuning width of the ``|V|`` segmentation (0.01).
        sy: Wall tuning width (0.1).
        eta: Segmentation threshold (0.4).
        s_omega: Yaw-rate residual width (0.01 rad).
        s_V: ``|V|`` tuning width, natural-log units (1).
        s_v: Speed tuning width, natural-log units (0.1).
        sd: Distance tuning width, natural-log units (``sqrt(log 2)``).
        yaw_range_deg: Yaw-rate bank ends in deg/frame (``(-100, 100)``), linear.
        yaw_size: Number of yaw rates (101).
        depth_range: ``V_k`` bank ends in 1/frame (``(1e-5, 1e2)``), log-spaced.
        depth_size: Number of ``V_k`` (245).
        speed_range: Speed magnitudes in cm/frame (``(1e-2, 1e2)``), log-spaced per sign.
        speed_size: Number of signed speeds (180).
        distance_range: Distance bank ends in cm (``(1, 100)``), log-spaced.
        distance_size: Number of distances (99).
        neighbors: Read-out neighbours of the averaged curves (1).
        depth_neighbors: Read-out neighbours of the per-pixel ``|V|`` (1; 0 = plain argmax).
        fast: Windowed per-pixel ``|V|`` read-out (default) rather than the whole bank.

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
        *,
        offset: float = 10.0,
        hcam: float = 10.0,
        directions_deg: Sequence[float] = DEFAULT_DIRECTIONS_DEG,
        sx: float = 0.01,
        sy: float = 0.1,
        eta: float = 0.4,
        s_omega: float = 0.01,
        s_V: float = 1.0,
        s_v: float = 0.1,
        sd: float = SD_FLOW,
        yaw_range_deg: tuple[float, float] = (-100.0, 100.0),
        yaw_size: int = 101,
        depth_range: tuple[float, float] = (1e-5, 1e2),
        depth_size: int = 245,
        speed_range: tuple[float, float] = (1e-2, 1e2),
        speed_size: int = 180,
        distance_range: tuple[float, float] = (1.0, 100.0),
        distance_size: int = 99,
        neighbors: int = 1,
        depth_neighbors: int = 1,
        fast: bool = True,
    ) -> None:
        super().__init__()
        xg, yg = check_grid(x, y)
        self.f = check_positive("f", f)
        for kind, rng, size, names in (
            ("linear", yaw_range_deg, yaw_size, ("yaw_range_deg", "yaw_size")),
            ("log", depth_range, depth_size, ("depth_range", "depth_size")),
            ("signed", speed_range, speed_size, ("speed_range", "speed_size")),
            ("log", distance_range, distance_size, ("distance_range", "distance_size")),
        ):
            module_bank(kind, rng, size, range_name=names[0], size_name=names[1])
        if not isinstance(fast, bool):
            raise ValueError(f"fast: expected a bool, got {fast!r}")
        a = check_positive("offset", offset, allow_zero=True)
        self.register_buffer("offset", torch.tensor(a, dtype=torch.float64), persistent=False)
        self.yaw = YawRate(
            xg,
            yg,
            f,
            s_omega=s_omega,
            bank_range_deg=yaw_range_deg,
            bank_size=yaw_size,
            neighbors=neighbors,
        )
        self.depth = ReciprocalDepth(
            xg,
            yg,
            f,
            s_V=s_V,
            bank_range=depth_range,
            bank_size=depth_size,
            neighbors=depth_neighbors,
            fast=fast,
        )
        self.segmentation = Segmentation(sx, sy, eta)
        self.speed = TranslationalSpeed(
            xg,
            yg,
            f,
            hcam=hcam,
            s_v=s_v,
            bank_range=speed_range,
            bank_size=speed_size,
            neighbors=neighbors,
        )
        self.distance = FlowWallDistance(
            xg,
            yg,
            f,
            directions_deg=directions_deg,
            bank_range=distance_range,
            bank_size=distance_size,
            sd=sd,
            neighbors=neighbors,
        )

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
