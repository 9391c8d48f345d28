"""Distance sensors: ground truth, and the stereo and flow template pipelines of ``layers``.

A sensor maps poses ``(N, 3)`` (and the velocities of the motion just taken, which the flow
sensor needs) to the wall distances ``(N, L)`` in cm along the visual directions (``beta =
(+60, 0, -60)`` deg by default). The stereo and flow sensors render depth with a
:class:`torchnav.caster.SceneCaster`, turn it into disparity (eq. 1) or eq. 3's optic flow,
and run :class:`layers.StereoPerception` / :class:`layers.FlowPerception` on it.

Each sensor has three entry points:

- ``sensor(poses, forward_speed, yaw_rate)`` — the distances alone, computed by the
  sensor's backend (:mod:`layers.backends`; ``auto`` by default: the C kernels where they
  build, torch otherwise). The stereo sensor renders only the image columns its distances
  depend on; the flow sensor tells the backend that its flow is eq. 3's analytic flow
  (:meth:`layers.FlowPerception.distances`). The environment calls this every step, with
  the input checks switched off (:func:`layers.checks.disabled`).
- ``sensor.read(...)`` — the reference pipeline's whole result (:class:`layers.StereoResult`
  or :class:`layers.FlowResult`: every map and tuning curve) on the full rendered images.
- ``sensor.estimate(...)`` — the reference pipeline's per-pose estimates (distances,
  confidences, and for flow the yaw rate and speeds), in bounded memory: the poses are
  rendered and perceived in chunks of at most ``chunk_pixels`` pixels
  (:data:`CHUNK_PIXELS`, 2^20, by default; :func:`chunk_frames` frames, at least one) and
  only the per-pose estimates are kept. Its results do not depend on the chunking.
  :func:`estimate_poses` (``torchnav estimate``) uses it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import torch
from torch import Tensor

from layers import (
    FlowParams,
    FlowPerception,
    FlowResult,
    StereoParams,
    StereoPerception,
    StereoResult,
)
from layers.checks import ConfigError, as_tensor, check_shape, enabled
from torchnav.camera import Camera
from torchnav.caster import SceneCaster
from torchnav.fusion import DEFAULT_RULE, fuse, stereo_log_variance
from torchnav.perturb import (
    PerturbConfig,
    PerturbStreams,
    frame_streams,
    perturb_disparity,
    perturb_flow,
    render_camera,
)
from torchnav.render import _check_poses, ground_truth_distances, render_depth
from torchnav.scene import Scene
from torchnav.signals import curvilinear_flow, disparity, pitched_curvilinear_flow

__all__ = [
    "ANALYTIC_SENSOR_NAMES",
    "CHUNK_PIXELS",
    "IMAGE_SENSOR_NAMES",
    "MAX_HEADING_DEG",
    "SENSOR_NAMES",
    "FlowEstimate",
    "FlowSensor",
    "FusedEstimate",
    "FusedSensor",
    "GroundTruthSensor",
    "StereoEstimate",
    "StereoSensor",
    "check_poses_in_scene",
    "chunk_frames",
    "estimate_poses",
    "fuse_estimates",
    "make_sensor",
    "render_signals",
]

#: The sensors fed by the simulator's analytic signals: the ground truth, the two template
#: pipelines and their fusion (:class:`FusedSensor`).
ANALYTIC_SENSOR_NAMES: tuple[str, ...] = ("gt", "stereo", "flow", "fused")
#: The sensors that measure disparity and flow in rendered images (:mod:`torchnav.images`;
#: they need the extra ``images``, OpenCV).
IMAGE_SENSOR_NAMES: tuple[str, ...] = ("stereo-image", "flow-image", "fused-image")
#: The valid sensor names.
SENSOR_NAMES: tuple[str, ...] = ANALYTIC_SENSOR_NAMES + IMAGE_SENSOR_NAMES

#: Default pixel budget of one chunk of :meth:`StereoSensor.estimate` and
#: :meth:`FlowSensor.estimate` (2^20 pixels: 26 frames at 200 x 200, 419 at 50 x 50).
CHUNK_PIXELS = 1 << 20


class StereoEstimate(NamedTuple):
    """Per-pose output of :meth:`StereoSensor.estimate` (the maps are not kept).

    Attributes:
        distances: ``(N, 3)`` wall distances in cm, as :class:`layers.StereoResult`'s.
        confidence: ``(N, 3)`` their confidences.
    """

    distances: Tensor
    confidence: Tensor


class FlowEstimate(NamedTuple):
    """Per-pose output of :meth:`FlowSensor.estimate` (the maps are not kept).

    Attributes:
        distances: ``(N, 3)`` wall distances in cm, as :class:`layers.FlowResult`'s.
        confidence: ``(N, 3)`` their confidences.
        yaw_rate: ``(N,)`` estimated yaw rate in rad/frame (:attr:`yaw_rate_deg`: deg/frame).
        v: ``(N,)`` estimated forward speed in cm/frame.
        v_trans: ``(N,)`` estimated translational speed in cm/frame.
    """

    distances: Tensor
    confidence: Tensor
    yaw_rate: Tensor
    v: Tensor
    v_trans: Tensor

    @property
    def yaw_rate_deg(self) -> Tensor:
        """``(N,)`` yaw rate in deg/frame."""
        return torch.rad2deg(self.yaw_rate)


class FusedEstimate(NamedTuple):
    """Per-pose output of :meth:`FusedSensor.estimate`.

    Attributes:
        distances: ``(N, 3)`` fused wall distances in cm (:func:`torchnav.fusion.fuse`).
        confidence: ``(N, 3)`` the larger of the two cues' confidences.
        stereo: The stereo cue's :class:`StereoEstimate`.
        flow: The flow cue's :class:`FlowEstimate`.
    """

    distances: Tensor
    confidence: Tensor
    stereo: StereoEstimate
    flow: FlowEstimate


def chunk_frames(camera: Camera, chunk_pixels: int = CHUNK_PIXELS) -> int:
    """Frames per chunk of the bounded-memory paths: ``max(1, chunk_pixels // (H W))``.

    Raises:
        ValueError: if ``chunk_pixels`` is not a positive integer.

    Example:
        >>> chunk_frames(Camera(width=200, height=200)), chunk_frames(Camera(), 1)
        (26, 1)
    """
    if isinstance(chunk_pixels, bool) or not isinstance(chunk_pixels, int) or chunk_pixels < 1:
        raise ValueError(
            f"chunk_pixels: expected a positive integer number of pixels, got {chunk_pixels!r}"
        )
    h, w = camera.shape
    return max(1, chunk_pixels // (h * w))


def _chunk_slices(n: int, step: int) -> list[slice]:
    """Slices of at most ``step`` frames covering ``n`` (one empty slice for ``n = 0``)."""
    return [slice(i, min(n, i + step)) for i in range(0, n, step)] or [slice(0, 0)]


def _gather(
    read: Callable[[slice], tuple], n: int, step: int, fields: Sequence[str]
) -> list[Tensor]:
    """The named per-pose fields of ``read(s)`` over chunks ``s`` of ``step`` frames.

    Each chunk's fields are copied into outputs allocated once, after the first chunk
    (``(n, ...)``, its dtypes), and the rest of its result (the maps) is dropped before
    the next chunk is computed: no small tensor is kept per chunk, which, interleaved with
    the chunks' large temporaries, would fragment the heap (``docs/benchmarks.md``).
    """
    out: list[Tensor] = []
    for s in _chunk_slices(n, step):
        res = read(s)
        if not out:
            out = [
                getattr(res, name).new_empty((n, *getattr(res, name).shape[1:])) for name in fields
            ]
        for t, name in zip(out, fields, strict=True):
            t[s] = getattr(res, name)
        del res
    return out


def _poses_arg(poses: object) -> Tensor:
    """Poses checked as :func:`torchnav.render.render_depth` does, as float64 (trusted as
    they are inside :func:`layers.checks.disabled`)."""
    if not enabled() and isinstance(poses, Tensor):
        return poses
    return _check_poses(poses).to(torch.float64)


def _speed_arg(value: object, n: int, name: str) -> Tensor:
    if not enabled() and isinstance(value, Tensor):
        return value
    t = as_tensor(name, value, dtype=torch.float64).reshape(-1)
    if t.shape != (n,) or not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name}: expected {n} finite numbers, got shape {tuple(t.shape)}")
    return t


class GroundTruthSensor:
    """Ground-truth ranges: what the robot can hit (:func:`torchnav.render.ground_truth_distances`).

    ``sensor(poses)`` is :func:`torchnav.render.ground_truth_distances` with the scene's data
    cached (in C for wall scenes where it builds, :class:`torchnav.caster.SceneCaster`).

    Args:
        scene: The scene.
        camera: The camera (its height and range of visibility).
        directions_deg: Visual directions, deg, positive to the right.
        native: The C walls renderer where it builds (``None``), or never (``False``).
    """

    def __init__(
        self, scene: Scene, camera: Camera, directions_deg: Sequence[float],
        native: bool | None = None,
    ) -> None:  # fmt: skip
        self.scene = scene
        self.camera = camera
        self.directions_deg = tuple(float(d) for d in directions_deg)
        self.caster = SceneCaster(scene, camera, native)
        self._beta = torch.tensor(
            [math.radians(d) for d in self.directions_deg], dtype=torch.float64
        )

    def __call__(
        self, poses: Tensor, forward_speed: Tensor | None = None, yaw_rate: Tensor | None = None
    ) -> Tensor:
        """Ranges ``(N, L)`` in cm at poses ``(N, 3)`` (the speeds are not used)."""
        return self.caster.ground_truth(_poses_arg(poses), self._beta)


def make_sensor(
    name: str,
    scene: Scene,
    camera: Camera,
    directions_deg: Sequence[float] = (60.0, 0.0, -60.0),
    stereo: StereoParams | None = None,
    flow: FlowParams | None = None,
    *,
    backend: str = "auto",
    images: object = None,
    perturb: PerturbConfig | None = None,
):
    """The sensor called ``name`` (one of :data:`SENSOR_NAMES`) on ``backend``, its signals
    perturbed by ``perturb`` (ground truth never is).

    ``images`` is the image sensors' :class:`torchnav.images.ImageParams` (default
    ``ImageParams()``); the other sensors ignore it. The image sensors take no
    perturbation (their errors are the matchers' own).

    Raises:
        ConfigError: a perturbation for an image sensor.
    """
    native = None if backend in ("auto", "native") else False
    if name in IMAGE_SENSOR_NAMES:
        from torchnav.images import FlowImageSensor, FusedImageSensor, StereoImageSensor

        if perturb is not None and perturb.active:
            raise ConfigError(
                f"perturb: the image sensor {name!r} takes no perturbation; set every "
                "perturb level to 0 or use an analytic sensor"
            )

        if name == "stereo-image":
            return StereoImageSensor(scene, camera, directions_deg, stereo, images,  # type: ignore[arg-type]
                                     backend=backend)  # fmt: skip
        if name == "flow-image":
            return FlowImageSensor(scene, camera, directions_deg, flow, images,  # type: ignore[arg-type]
                                   backend=backend)  # fmt: skip
        return FusedImageSensor(scene, camera, directions_deg, stereo, flow, images,  # type: ignore[arg-type]
                                backend=backend)  # fmt: skip
    if name == "gt":
        return GroundTruthSensor(scene, camera, directions_deg, native)
    if name == "stereo":
        return StereoSensor(scene, camera, directions_deg, stereo, backend=backend,
                            perturb=perturb)  # fmt: skip
    if name == "flow":
        return FlowSensor(scene, camera, directions_deg, flow, backend=backend, perturb=perturb)
    if name == "fused":
        return FusedSensor(scene, camera, directions_deg, stereo, flow, backend=backend,
                           perturb=perturb)  # fmt: skip
    raise ValueError(f"sensor: unknown name {name!r}; expected one of {list(SENSOR_NAMES)}")


def _streams_arg(streams: PerturbStreams | None, n: int, perturb: PerturbConfig) -> PerturbStreams:
    """The caller's per-frame streams, or frames ``0 .. n - 1``'s (:func:`frame_streams`)."""
    if streams is None:
        return frame_streams(n, perturb.seed)
    if len(streams) != n:
        raise ValueError(f"streams: expected one per pose ({n}), got {len(streams)}")
    return streams


def _caster(scene: Scene, camera: Camera, backend: str, perturb: PerturbConfig) -> SceneCaster:
    """The renderer of a perturbed sensor: the true mount height, the pitch."""
    native = None if backend in ("auto", "native") else False
    return SceneCaster(scene, render_camera(camera, perturb), native, pitch_deg=perturb.pitch_deg)


class StereoSensor:
    """Render depth, take its disparity (eq. 1), run :class:`layers.StereoPerception`.

    Args:
        scene: The scene.
        camera: The camera (its grid and focal length; the templates' mount height).
        directions_deg: Visual directions, deg, positive to the right.
        params: The stereo template parameters (default :class:`layers.StereoParams`).
        backend: The backend of ``sensor(poses)`` (:mod:`layers.backends`).
        perturb: Perturbations between the simulator and the templates (default none):
            the camera renders pitched and at its true height, the disparity is perturbed
            (:func:`torchnav.perturb.perturb_disparity`) with each frame's ``stereo`` stream.
    """

    def __init__(
        self, scene: Scene, camera: Camera, directions_deg: Sequence[float],
        params: StereoParams | None = None, *, backend: str = "auto",
        perturb: PerturbConfig | None = None,
    ) -> None:  # fmt: skip
        self.scene = scene
        self.camera = camera
        self.params = params or StereoParams()
        self.backend = backend
        self.perturb = perturb or PerturbConfig()
        self.directions_deg = tuple(float(d) for d in directions_deg)
        x, y = camera.grid(torch.float64)
        self.module = StereoPerception(
            x, y, camera.focal_length, self.params, directions_deg=self.directions_deg
        )
        self.caster = _caster(scene, camera, backend, self.perturb)
        self._fb = camera.focal_length * self.params.baseline

    def __call__(
        self, poses: Tensor, forward_speed: Tensor | None = None, yaw_rate: Tensor | None = None,
        *, streams: PerturbStreams | None = None, confidence: bool = False,
    ) -> Tensor | tuple[Tensor, Tensor]:  # fmt: skip
        """Distances ``(N, L)`` in cm at poses ``(N, 3)`` (the speeds are not used).

        ``streams``: each pose's perturbation streams (default :func:`torchnav.perturb.
        frame_streams`); with ``confidence``, ``(distances, confidences)``.
        """
        p = _poses_arg(poses)
        cols = self.module.columns
        disp, valid = self.caster.disparity(p, self._fb, cols)
        if self.perturb.stereo_noise:
            gens = _streams_arg(streams, p.shape[0], self.perturb).generators["stereo"]
            disp, valid = perturb_disparity(disp, valid, self.perturb, self.camera, gens, cols)
        return self.module.column_distances(
            disp, valid, backend=self.backend, confidence=confidence
        )

    def signals(
        self, poses: Tensor, *, method: str = "auto", streams: PerturbStreams | None = None
    ) -> tuple[Tensor, Tensor]:
        """The disparity the templates see at ``poses`` ``(N, 3)``, and its validity, full
        images ``(N, H, W)`` (perturbed as configured; ``method``:
        :func:`torchnav.render.render_depth`'s)."""
        depth, valid = render_depth(self.scene, poses, render_camera(self.camera, self.perturb),
                                    method=method, pitch_deg=self.perturb.pitch_deg)  # fmt: skip
        disp = disparity(depth, valid, self.camera.focal_length, self.params.baseline)
        if self.perturb.stereo_noise:
            gens = _streams_arg(streams, depth.shape[0], self.perturb).generators["stereo"]
            disp, valid = perturb_disparity(disp, valid, self.perturb, self.camera, gens)
        return disp, valid

    def read(
        self, poses: Tensor, *, method: str = "auto", streams: PerturbStreams | None = None
    ) -> StereoResult:
        """The reference pipeline's whole :class:`layers.StereoResult` at ``poses`` ``(N, 3)``
        (``method``: :func:`torchnav.render.render_depth`'s; ``streams``: as in
        :meth:`__call__`)."""
        disp, valid = self.signals(poses, method=method, streams=streams)
        return self.module(disp, valid)

    def estimate(
        self,
        poses: Tensor,
        forward_speed: Tensor | None = None,
        yaw_rate: Tensor | None = None,
        *,
        chunk_pixels: int = CHUNK_PIXELS,
        method: str = "auto",
        streams: PerturbStreams | None = None,
    ) -> StereoEstimate:
        """The reference pipeline's distances and confidences, in chunks (bounded memory).

        The poses are rendered (:func:`torchnav.render.render_depth`) and perceived
        :func:`chunk_frames` frames at a time; only the ``(N, L)`` outputs are kept, so
        the peak memory is that of one chunk whatever ``N``, and the results do not depend
        on the chunking. ``docs/benchmarks.md`` has measured peaks.

        Args:
            poses: Rows ``(x, z, heading)``, cm and radians.
            forward_speed: Unused (the sensors' common signature).
            yaw_rate: Unused.
            chunk_pixels: Pixel budget of one chunk (default :data:`CHUNK_PIXELS`); a chunk
                holds ``max(1, chunk_pixels // (H W))`` frames.
            method: :func:`torchnav.render.render_depth`'s.
            streams: Each pose's perturbation streams (default: pose ``k`` draws from
                :func:`torchnav.perturb.frame_streams`'s stream ``k``, whatever the chunks).

        Returns:
            A :class:`StereoEstimate`.

        Shape:
            - poses: ``(N, 3)``
            - distances, confidence: ``(N, L)``

        Raises:
            ValueError: if ``chunk_pixels`` is not a positive integer, or the poses are bad.
        """
        step = chunk_frames(self.camera, chunk_pixels)
        p = _check_poses(poses)
        st = _streams_arg(streams, p.shape[0], self.perturb)
        fields = _gather(lambda s: self.read(p[s], method=method, streams=st.select(s)),
                         p.shape[0], step, StereoEstimate._fields)  # fmt: skip
        return StereoEstimate(*fields)


class FlowSensor:
    """Render depth, take eq. 3's optic flow for the motion, run :class:`layers.FlowPerception`.

    The flow seen is that of the motion just taken: forward speed ``v`` (cm/frame) and yaw
    rate ``omega`` (rad/frame), with the mounting offset ``a`` of the parameters.

    Args:
        scene: The scene.
        camera: The camera (its grid, focal length and the templates' mount height ``hcam``).
        directions_deg: Visual directions, deg, positive to the right.
        params: The flow template parameters (default :class:`layers.FlowParams`).
        backend: The backend of ``sensor(poses, v, omega)`` (:mod:`layers.backends`).
        perturb: Perturbations between the simulator and the templates (default none):
            the camera renders pitched (its flow is then eq. 2's,
            :func:`torchnav.signals.pitched_curvilinear_flow`) and at its true height, and
            the flow is perturbed (:func:`torchnav.perturb.perturb_flow`) with each frame's
            ``flow`` stream; the templates keep ``hcam = camera.mount_height``.
    """

    def __init__(
        self, scene: Scene, camera: Camera, directions_deg: Sequence[float],
        params: FlowParams | None = None, *, backend: str = "auto",
        perturb: PerturbConfig | None = None,
    ) -> None:  # fmt: skip
        self.scene = scene
        self.camera = camera
        self.params = params or FlowParams()
        self.backend = backend
        self.perturb = perturb or PerturbConfig()
        self.x, self.y = camera.grid(torch.float64)
        self.module = FlowPerception(
            self.x, self.y, camera.focal_length, self.params, hcam=camera.mount_height,
            directions_deg=tuple(directions_deg),
        )  # fmt: skip
        self.caster = _caster(scene, camera, backend, self.perturb)

    def __call__(
        self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor, *,
        streams: PerturbStreams | None = None, confidence: bool = False,
    ) -> Tensor | tuple[Tensor, Tensor]:  # fmt: skip
        """Distances ``(N, L)`` in cm at poses ``(N, 3)`` after the motion ``(v, omega)``.

        The backend is told the flow is eq. 3's (eq. 9 by rows) only where it is: no noise
        or dropout on it and a level camera (:attr:`torchnav.perturb.PerturbConfig.
        exact_flow`). ``streams`` and ``confidence``: as :meth:`StereoSensor.__call__`'s.
        """
        p = _poses_arg(poses)
        n = p.shape[0]
        vz = _speed_arg(forward_speed, n, "forward_speed")
        om = _speed_arg(yaw_rate, n, "yaw_rate")
        flow, valid = self.caster.flow(p, vz, om, self.params.offset)
        if self.perturb.flow_noise:
            gens = _streams_arg(streams, n, self.perturb).generators["flow"]
            flow, valid = perturb_flow(flow, valid, self.perturb, self.camera, gens)
        analytic = om if self.perturb.exact_flow else None
        return self.module.distances(flow, valid, backend=self.backend,
                                     analytic_yaw_rate=analytic, confidence=confidence)  # fmt: skip

    def signals(
        self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor, *, method: str = "auto",
        streams: PerturbStreams | None = None,
    ) -> tuple[Tensor, Tensor]:  # fmt: skip
        """The flow the templates see at ``poses`` ``(N, 3)`` after the motion
        ``(v, omega)``, ``(N, 2, H, W)``, and its validity ``(N, H, W)`` (perturbed as
        configured)."""
        vz, om = forward_speed, yaw_rate
        pitch = self.perturb.pitch_deg
        depth, valid = render_depth(self.scene, poses, render_camera(self.camera, self.perturb),
                                    method=method, pitch_deg=pitch)  # fmt: skip
        f, a = self.camera.focal_length, self.params.offset
        if pitch == 0:
            flow = curvilinear_flow(depth, valid, self.x, self.y, f, vz, om, offset=a)
        else:
            flow = pitched_curvilinear_flow(depth, valid, self.x, self.y, f, vz, om, offset=a,
                                            pitch_deg=pitch)  # fmt: skip
        if self.perturb.flow_noise:
            gens = _streams_arg(streams, depth.shape[0], self.perturb).generators["flow"]
            flow, valid = perturb_flow(flow, valid, self.perturb, self.camera, gens)
        return flow, valid

    def read(
        self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor, *, method: str = "auto",
        streams: PerturbStreams | None = None,
    ) -> FlowResult:  # fmt: skip
        """The reference pipeline's whole :class:`layers.FlowResult` at ``poses`` ``(N, 3)``
        after the motion ``(v, omega)`` (``method``: :func:`torchnav.render.render_depth`'s;
        ``streams``: as in :meth:`__call__`)."""
        flow, valid = self.signals(poses, forward_speed, yaw_rate, method=method,
                                   streams=streams)  # fmt: skip
        return self.module(flow, valid)

    def estimate(
        self,
        poses: Tensor,
        forward_speed: Tensor,
        yaw_rate: Tensor,
        *,
        chunk_pixels: int = CHUNK_PIXELS,
        method: str = "auto",
        streams: PerturbStreams | None = None,
    ) -> FlowEstimate:
        """The reference pipeline's per-pose estimates, in chunks (bounded memory).

        As :meth:`StereoSensor.estimate`, for the flow of the motion ``(v, omega)``.

        Args:
            poses: Rows ``(x, z, heading)``, cm and radians.
            forward_speed: ``v`` in cm/frame of the motion just taken, one per pose.
            yaw_rate: ``omega`` in rad/frame (``> 0`` turns right), one per pose.
            chunk_pixels: Pixel budget of one chunk (default :data:`CHUNK_PIXELS`).
            method: :func:`torchnav.render.render_depth`'s.
            streams: As :meth:`StereoSensor.estimate`'s.

        Returns:
            A :class:`FlowEstimate`.

        Shape:
            - poses: ``(N, 3)``; forward_speed, yaw_rate: ``(N,)``
            - distances, confidence: ``(N, L)``; yaw_rate, v, v_trans: ``(N,)``

        Raises:
            ValueError: if ``chunk_pixels`` is not a positive integer, the speeds are not
                ``(N,)``, or the poses are bad.
        """
        step = chunk_frames(self.camera, chunk_pixels)
        p = _check_poses(poses)
        dims = {"B": p.shape[0]}
        vz = as_tensor("forward_speed", forward_speed, dtype=p.dtype)
        check_shape("forward_speed", vz, ("B",), dims)
        om = as_tensor("yaw_rate", yaw_rate, dtype=p.dtype)
        check_shape("yaw_rate", om, ("B",), dims)
        st = _streams_arg(streams, p.shape[0], self.perturb)
        fields = _gather(
            lambda s: self.read(p[s], vz[s], om[s], method=method, streams=st.select(s)),
            p.shape[0], step, FlowEstimate._fields,
        )  # fmt: skip
        return FlowEstimate(*fields)


class FusedSensor:
    """Stereo and flow at once, their distances fused per direction (:func:`torchnav.fusion.fuse`).

    Each cue runs as its own sensor (:class:`StereoSensor`, :class:`FlowSensor`, the same
    backend and perturbations, each with its own stream), so the fused sensor's cues are
    exactly what the single sensors read. The fusion rule is
    :data:`torchnav.fusion.DEFAULT_RULE` (``docs/robustness.md`` compares the rules).

    Args:
        scene: The scene.
        camera: The camera.
        directions_deg: Visual directions, deg, positive to the right.
        stereo: The stereo template parameters.
        flow: The flow template parameters.
        backend: Both cues' backend.
        perturb: Both cues' perturbations.
        rule: A rule of :data:`torchnav.fusion.RULES` computed from distances and
            confidences.
    """

    def __init__(
        self, scene: Scene, camera: Camera, directions_deg: Sequence[float],
        stereo: StereoParams | None = None, flow: FlowParams | None = None, *,
        backend: str = "auto", perturb: PerturbConfig | None = None, rule: str = DEFAULT_RULE,
    ) -> None:  # fmt: skip
        self.stereo = StereoSensor(scene, camera, directions_deg, stereo, backend=backend,
                                   perturb=perturb)  # fmt: skip
        self.flow = FlowSensor(scene, camera, directions_deg, flow, backend=backend,
                               perturb=perturb)  # fmt: skip
        fuse(torch.ones(1, 1), torch.ones(1, 1), torch.ones(1, 1), torch.ones(1, 1), rule)
        self.rule = rule
        self.perturb = self.stereo.perturb
        self.camera = camera
        self._cos_b = torch.cos(torch.deg2rad(torch.tensor(self.stereo.directions_deg,
                                                           dtype=torch.float64)))  # fmt: skip

    def fuse(self, stereo: Tensor, cs: Tensor, flow: Tensor, cf: Tensor) -> tuple[Tensor, Tensor]:
        """:func:`torchnav.fusion.fuse` by :attr:`rule`, with this sensor's known matcher
        error (:func:`torchnav.fusion.stereo_log_variance`)."""
        return fuse_estimates(stereo, cs, flow, cf, self.rule, self.perturb, self.camera,
                              self.stereo.params, self._cos_b,
                              flow_params=self.flow.params)  # fmt: skip

    def __call__(
        self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor, *,
        streams: PerturbStreams | None = None, confidence: bool = False,
    ) -> Tensor | tuple[Tensor, Tensor]:  # fmt: skip
        """Fused distances ``(N, L)`` in cm at poses ``(N, 3)`` after the motion
        ``(v, omega)`` (``streams``, ``confidence``: as :meth:`StereoSensor.__call__`'s)."""
        p = _poses_arg(poses)
        st = _streams_arg(streams, p.shape[0], self.perturb) if self.perturb.signal_noise else None
        ds, cs = self.stereo(p, streams=st, confidence=True)
        df, cf = self.flow(p, forward_speed, yaw_rate, streams=st, confidence=True)
        d, c = self.fuse(ds, cs, df, cf)
        return (d, c) if confidence else d

    def estimate(
        self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor, *,
        chunk_pixels: int = CHUNK_PIXELS, method: str = "auto",
        streams: PerturbStreams | None = None,
    ) -> FusedEstimate:  # fmt: skip
        """The reference pipelines' estimates of both cues and their fusion, in chunks.

        Returns:
            A :class:`FusedEstimate`.

        Shape:
            As :meth:`FlowSensor.estimate`'s; distances, confidence ``(N, L)``.
        """
        p = _check_poses(poses)
        st = _streams_arg(streams, p.shape[0], self.perturb)
        s = self.stereo.estimate(p, chunk_pixels=chunk_pixels, method=method, streams=st)
        f = self.flow.estimate(p, forward_speed, yaw_rate, chunk_pixels=chunk_pixels,
                               method=method, streams=st)  # fmt: skip
        d, c = self.fuse(s.distances, s.confidence, f.distances, f.confidence)
        return FusedEstimate(d, c, s, f)


def fuse_estimates(
    stereo: Tensor, cs: Tensor, flow: Tensor, cf: Tensor, rule: str, perturb: PerturbConfig,
    camera: Camera, params: StereoParams, cos_beta: Tensor, *,
    flow_params: FlowParams | None = None,
) -> tuple[Tensor, Tensor]:  # fmt: skip
    """:func:`torchnav.fusion.fuse` of a stereo and a flow estimate ``(N, L)``, with the
    stereo matcher's known error under ``perturb`` (its disparity noise and steps).

    The cues' tuning widths are those of ``params`` (stereo) and ``flow_params`` (default
    :class:`layers.FlowParams`), the parameters the estimates were made with."""
    px = camera.plane_size / camera.width
    var = stereo_log_variance(
        stereo,
        cos_beta,
        camera.focal_length * params.baseline,
        perturb.disparity_sigma_px * px,
        perturb.disparity_step_px * px,
    )
    return fuse(stereo, cs, flow, cf, rule, stereo_params=params, flow_params=flow_params,
                stereo_variance=var)  # fmt: skip


def _pose_label(labels: Sequence[str] | None, k: int) -> str:
    return labels[k] if labels is not None else f"pose {k}"


def check_poses_in_scene(scene: Scene, poses: Tensor, labels: Sequence[str] | None = None) -> None:
    """Raise ``ValueError`` for a pose outside the room or on (inside) a wall.

    A pose is outside when some horizontal ray from it meets no wall
    (:func:`torchnav.kinematics.inside_room`); it is inside a wall when it lies within
    ``1e-6`` cm of a wall segment.

    Args:
        scene: The scene.
        poses: ``(N, 3)`` rows ``(x, z, heading)``.
        labels: How the messages name pose ``k`` (default ``"pose k"``), e.g. a file's
            line.
    """
    from torchnav.kinematics import distance_to_walls, inside_room

    if not torch.isfinite(poses).all():
        raise ValueError("pose: expected finite numbers, got NaN or inf")
    points = poses[:, :2]
    inside = inside_room(points, scene.walls)
    gap = distance_to_walls(points, scene.walls)
    for k in range(poses.shape[0]):
        x, z = points[k].tolist()
        name = _pose_label(labels, k)
        if not bool(inside[k]):
            raise ValueError(f"{name}: ({x:g}, {z:g}) is outside the room of scene {scene.name!r}")
        if float(gap[k]) < 1e-6:
            raise ValueError(f"{name}: ({x:g}, {z:g}) lies on a wall of scene {scene.name!r}")


#: The largest ``|heading|`` in degrees that :func:`estimate_poses` and
#: :func:`render_signals` accept. Up to it float64 holds a heading to 2^-23 deg (1.2e-7
#: deg) or finer; a larger value is refused as an input error.
MAX_HEADING_DEG = 1e9


def _heading_rad(heading_deg: float) -> float:
    """``heading_deg`` reduced exactly to ``(-180, 180]`` degrees, then in radians, so that
    ``h`` and ``h + 360 k`` are one pose to the bit on every path (torch and C reduce large
    arguments of sin and cos differently). Non-finite values pass through.

    :func:`math.fmod` is exact, and so is the one step of 360 after it (Sterbenz: both
    operands lie within a factor of two of each other).
    """
    if not math.isfinite(heading_deg):
        return heading_deg
    r = math.fmod(heading_deg, 360.0)  # (-360, 360), exact
    if r > 180.0:
        r -= 360.0
    elif r <= -180.0:
        r += 360.0
    return math.radians(r)


def _poses_tensor(
    poses_deg: Sequence[Sequence[float]], labels: Sequence[str] | None = None
) -> Tensor:
    """Rows ``(x, z, heading_deg)`` as ``(N, 3)`` float64 ``(x, z, heading rad)``.

    Raises:
        ValueError: for rows that are not three numbers, or ``|heading| >``
            :data:`MAX_HEADING_DEG`.
    """
    p = torch.tensor([list(map(float, row)) for row in poses_deg], dtype=torch.float64)
    if p.dim() != 2 or p.shape[1] != 3:
        raise ValueError(f"poses: expected rows (x, z, heading_deg), got shape {tuple(p.shape)}")
    headings = p[:, 2].tolist()
    for k, h in enumerate(headings):
        if math.isfinite(h) and abs(h) > MAX_HEADING_DEG:
            raise ValueError(
                f"{_pose_label(labels, k)}: heading {h:g} deg is too large; expected "
                f"|heading| <= {MAX_HEADING_DEG:g} deg"
            )
    p[:, 2] = torch.tensor([_heading_rad(h) for h in headings], dtype=torch.float64)
    return p


def estimate_poses(
    scene: Scene,
    poses_deg: Sequence[Sequence[float]],
    motions: Sequence[Sequence[float]],
    sensors: Sequence[str] = ("gt", "stereo", "flow"),
    camera: Camera | None = None,
    directions_deg: Sequence[float] = (60.0, 0.0, -60.0),
    stereo: StereoParams | None = None,
    flow: FlowParams | None = None,
    *,
    chunk_pixels: int = CHUNK_PIXELS,
    labels: Sequence[str] | None = None,
    progress: Callable[[int], object] | None = None,
    perturb: PerturbConfig | None = None,
    images: object = None,
) -> list[dict]:
    """Distances from each sensor at a batch of poses, as JSON-ready dictionaries.

    The stereo and flow sensors run in bounded memory (:meth:`StereoSensor.estimate`,
    :meth:`FlowSensor.estimate`): blocks of :func:`chunk_frames` poses (at most
    ``chunk_pixels`` pixels), stereo then flow for each block, whatever the number of
    poses. The results do not depend on the blocks.

    Headings are reduced exactly to ``(-180, 180]`` degrees before they become radians, so
    ``h`` and ``h + 360 k`` give the same results to the bit; ``|heading|`` above
    :data:`MAX_HEADING_DEG` is refused.

    Args:
        scene: The scene.
        poses_deg: Rows ``(x, z, heading_deg)``, ``|heading_deg| <=`` :data:`MAX_HEADING_DEG`.
        motions: Rows ``(v cm/frame, omega deg/frame)``, one per pose (the flow sensor's
            motion; ``omega > 0`` turns right).
        sensors: Any of :data:`SENSOR_NAMES`; ground truth is always given; ``"fused"``
            fuses the stereo and flow estimates (:class:`FusedSensor`). The image sensors
            (``stereo-image``, ``flow-image``) render and measure 8 poses at a time.
        camera: The camera (default: Table 1's :class:`Camera`).
        directions_deg: The visual directions of the distances.
        stereo: The stereo sensor's parameters (default :class:`layers.StereoParams`).
        flow: The flow sensor's parameters (default :class:`layers.FlowParams`).
        chunk_pixels: Pixel budget of one chunk (default :data:`CHUNK_PIXELS`).
        labels: How error messages name pose ``k`` (default ``"pose k"``).
        progress: Called with the number of poses done after each block (e.g. a progress
            bar's ``update``).
        perturb: Perturbations of the sensors' signals and camera (default none); pose
            ``k`` draws its noise from stream ``k`` (:func:`torchnav.perturb.frame_streams`),
            whatever the blocks.
        images: The image sensors' :class:`torchnav.images.ImageParams` (default
            ``ImageParams()``).

    Returns:
        One dictionary per pose: ``pose``, ``motion``, ``directions_deg``, ``ground_truth``
        and, if asked for, ``stereo: {distances, confidence}``,
        ``flow: {distances, confidence, omega_deg, v, v_trans}`` (cm, cm/frame, deg/frame),
        ``fused: {distances, confidence}``, and ``stereo-image`` and ``flow-image`` as
        ``stereo`` and ``flow``.
    """
    unknown = [s for s in sensors if s not in SENSOR_NAMES]
    if unknown:
        raise ValueError(
            f"sensor: unknown name {unknown[0]!r}; expected one of {list(SENSOR_NAMES)}"
        )
    camera = camera or Camera()
    step = chunk_frames(camera, chunk_pixels)  # a bad budget fails before any work
    poses = _poses_tensor(poses_deg, labels)
    mot = torch.tensor([list(map(float, m)) for m in motions], dtype=torch.float64)
    if mot.shape != (poses.shape[0], 2):
        raise ValueError(
            f"motions: expected {poses.shape[0]} rows (v, omega_deg), got {tuple(mot.shape)}"
        )
    if not torch.isfinite(mot).all():
        raise ValueError("motion: expected finite numbers, got NaN or inf")
    check_poses_in_scene(scene, poses, labels)
    gt = ground_truth_distances(scene, poses, camera, tuple(directions_deg))
    out: list[dict] = [
        {
            "pose": [float(v) for v in row],
            "motion": [float(v) for v in m],
            "directions_deg": [float(d) for d in directions_deg],
            "ground_truth": gt[k].tolist(),
        }
        for k, (row, m) in enumerate(zip(poses_deg, mot.tolist(), strict=True))
    ]
    perturb = perturb or PerturbConfig()
    perturb.check_camera(camera)
    fused = "fused" in sensors
    stereo_sensor = (
        StereoSensor(scene, camera, directions_deg, stereo, perturb=perturb)
        if "stereo" in sensors or fused
        else None
    )
    flow_sensor = (
        FlowSensor(scene, camera, directions_deg, flow, perturb=perturb)
        if "flow" in sensors or fused
        else None
    )
    image_sensors = {
        name: make_sensor(
            name, scene, camera, directions_deg, stereo, flow, perturb=perturb, images=images
        )
        for name in sensors
        if name in IMAGE_SENSOR_NAMES
    }
    omega = torch.deg2rad(mot[:, 1])
    streams = frame_streams(len(out), perturb.seed)
    for start in range(0, len(out), step):
        block = slice(start, min(start + step, len(out)))
        st = streams.select(block)
        if stereo_sensor is not None:
            res = stereo_sensor.estimate(poses[block], chunk_pixels=chunk_pixels, streams=st)
            for k, item in enumerate(out[block]):
                if "stereo" in sensors:
                    item["stereo"] = {
                        "distances": res.distances[k].tolist(),
                        "confidence": res.confidence[k].tolist(),
                    }
        if flow_sensor is not None:
            fres = flow_sensor.estimate(
                poses[block], mot[block, 0], omega[block], chunk_pixels=chunk_pixels, streams=st
            )
            for k, item in enumerate(out[block] if "flow" in sensors else []):
                item["flow"] = {
                    "distances": fres.distances[k].tolist(),
                    "confidence": fres.confidence[k].tolist(),
                    "omega_deg": float(fres.yaw_rate_deg[k]),
                    "v": float(fres.v[k]),
                    "v_trans": float(fres.v_trans[k]),
                }
        if fused:
            assert stereo_sensor is not None and flow_sensor is not None
            cos_b = torch.cos(
                torch.deg2rad(torch.tensor(list(directions_deg), dtype=torch.float64))
            )
            d, c = fuse_estimates(
                res.distances, res.confidence, fres.distances, fres.confidence, DEFAULT_RULE,
                perturb, camera, stereo_sensor.params, cos_b, flow_params=flow_sensor.params,
            )  # fmt: skip
            for k, item in enumerate(out[block]):
                item["fused"] = {"distances": d[k].tolist(), "confidence": c[k].tolist()}
        if image_sensors:
            from torchnav.images import image_estimates

            for name, sensor in image_sensors.items():
                found = image_estimates(sensor, poses[block], mot[block, 0], omega[block])
                for item, est in zip(out[block], found, strict=True):
                    item[name] = est
        if progress is not None:
            progress(block.stop - block.start)
    return out


def render_signals(
    scene: Scene,
    pose_deg: Sequence[float],
    motion: Sequence[float] = (0.0, 0.0),
    camera: Camera | None = None,
    baseline: float = 10.0,
    offset: float = 10.0,
    *,
    label: str = "pose",
    perturb: PerturbConfig | None = None,
) -> dict:
    """Depth, validity, disparity (eq. 1) and eq. 3's flow at one pose, as numpy arrays.

    ``pose_deg`` is ``(x, z, heading_deg)``; the heading is reduced exactly to
    ``(-180, 180]`` degrees, and ``|heading_deg| >`` :data:`MAX_HEADING_DEG` is refused
    (``ValueError``, naming the pose ``label``).

    With ``perturb``, the signals are those the perturbed sensors see: the camera rendered
    pitched and at its true height (eq. 2's flow for a pitch), the disparity and flow
    perturbed from stream 0 (:func:`torchnav.perturb.frame_streams`), each with its own
    validity (``disparity_valid``, ``flow_valid``); ``valid`` is the rendered image's.

    Returns:
        ``depth (H, W)``, ``valid (H, W)``, ``disparity (H, W)``, ``flow (2, H, W)``,
        ``x (H, W)``, ``y (H, W)``; with a signal perturbation also ``disparity_valid`` and
        ``flow_valid`` ``(H, W)``.
    """
    camera = camera or Camera()
    perturb = perturb or PerturbConfig()
    poses = _poses_tensor([pose_deg], [label])
    check_poses_in_scene(scene, poses, [label])
    v, omega_deg = (float(m) for m in motion)
    if not (math.isfinite(v) and math.isfinite(omega_deg)):
        raise ValueError("motion: expected finite numbers, got NaN or inf")
    depth, valid = render_depth(scene, poses, render_camera(camera, perturb),
                                pitch_deg=perturb.pitch_deg)  # fmt: skip
    x, y = camera.grid(torch.float64)
    disp = disparity(depth, valid, camera.focal_length, baseline)
    vz = torch.tensor([v], dtype=torch.float64)
    om = torch.tensor([math.radians(omega_deg)], dtype=torch.float64)
    f = camera.focal_length
    if perturb.pitch_deg == 0:
        flow = curvilinear_flow(depth, valid, x, y, f, vz, om, offset=offset)
    else:
        flow = pitched_curvilinear_flow(depth, valid, x, y, f, vz, om, offset=offset,
                                        pitch_deg=perturb.pitch_deg)  # fmt: skip
    out = {}
    if perturb.signal_noise:
        streams = frame_streams(1, perturb.seed)
        disp, disp_ok = perturb_disparity(disp, valid, perturb, camera,
                                          streams.generators["stereo"])  # fmt: skip
        flow, flow_ok = perturb_flow(flow, valid, perturb, camera, streams.generators["flow"])
        out = {"disparity_valid": disp_ok[0].numpy(), "flow_valid": flow_ok[0].numpy()}
    return {
        "depth": depth[0].numpy(),
        "valid": valid[0].numpy(),
        "disparity": disp[0].numpy(),
        "flow": flow[0].numpy(),
        "x": x.numpy(),
        "y": y.numpy(),
        **out,
    }
