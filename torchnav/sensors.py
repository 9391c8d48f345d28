"""Distance sensors: one protocol from a signal source to distances and confidences.

A sensor maps poses ``(N, 3)`` (and the velocities of the motion just taken, which the flow
cue needs) to the wall distances ``(N, L)`` in cm along the rig's visual directions
(:class:`torchnav.rig.Rig`; ``beta = (+60, 0, -60)`` deg by default). Every template sensor
is the composition

    source -> transforms -> template pipeline -> distances, confidences

- a *source* gives a cue's signal maps at the poses: :class:`AnalyticSource` renders depth
  with a :class:`torchnav.caster.SceneCaster` and takes its disparity (eq. 1) or its optic
  flow (eq. 3; eq. 2 under a pitch); the image sensors (:mod:`torchnav.images`) measure
  them in rendered images instead;
- zero or more *transforms* perturb the maps, each one perturbation, composable
  (:class:`torchnav.perturb.SignalTransform`: noise, quantisation, dropout, drawn from each
  frame's own stream);
- the *template pipeline* is :class:`layers.StereoPerception` or
  :class:`layers.FlowPerception`; with ``StereoParams.calibration = "ground-plane"`` the
  stereo sensor first levels the map (:class:`layers.calibration.GroundPlaneCalibration`),
  and with ``FlowParams.calibration = "ground-plane"`` the flow sensor estimates its height
  from the known motion (:func:`layers.calibration.height_ratio`), each robot keeping its
  last estimates in a :class:`SensorMemory`.

:class:`Fusion` combines a stereo and a flow sensor per direction
(:func:`torchnav.fusion.fuse`), reading each cue's tuning width from its parameter object.
:func:`make_sensor` builds a sensor by its name (:data:`SENSOR_NAMES`), the table users
choose from.

Each template sensor has three entry points: ``sensor(poses, forward_speed, yaw_rate)``,
the distances alone by the sensor's backend (:mod:`layers.backends`; the stereo sensor
renders only the columns they depend on, the whole image when calibrated; the environment's
every step); ``sensor.read``,
the reference pipeline's whole result on the full images; ``sensor.estimate``, its per-pose
estimates in chunks of at most ``chunk_pixels`` pixels (bounded memory, results independent
of the chunking; :func:`estimate_poses`, ``torchnav estimate``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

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
from layers.calibration import GroundPlaneCalibration
from layers.checks import ConfigError, InputError, as_tensor, check_choice, check_shape, enabled
from torchnav.camera import Camera
from torchnav.caster import SceneCaster
from torchnav.fusion import DEFAULT_RULE, MEASURED_RULES, fuse, stereo_log_variance
from torchnav.perturb import (
    PerturbConfig,
    PerturbStreams,
    SignalTransform,
    apply_transforms,
    frame_streams,
    render_camera,
    signal_transforms,
)
from torchnav.render import check_poses, ground_truth_distances, render_depth
from torchnav.rig import DIRECTIONS_DEG, Rig
from torchnav.scene import Scene
from torchnav.signals import curvilinear_flow, disparity, pitched_curvilinear_flow

__all__ = [
    "ANALYTIC_SENSOR_NAMES", "CHUNK_PIXELS", "IMAGE_SENSOR_NAMES", "MAX_HEADING_DEG",
    "SENSOR_NAMES", "AnalyticSource", "FlowEstimate", "FlowSensor", "FusedEstimate",
    "FusedSensor", "Fusion", "GroundTruthSensor", "SensorMemory", "StereoEstimate",
    "StereoSensor", "TemplateSensor", "check_poses_in_scene", "chunk_frames", "estimate_poses",
    "fuse_estimates", "make_sensor", "poses_tensor", "render_signals",
]  # fmt: skip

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
        variance: ``(N, 3)`` their measured variances in log range
            (:attr:`layers.StereoResult.variance`).
    """

    distances: Tensor
    confidence: Tensor
    variance: Tensor


class FlowEstimate(NamedTuple):
    """Per-pose output of :meth:`FlowSensor.estimate` (the maps are not kept).

    Attributes:
        distances: ``(N, 3)`` wall distances in cm, as :class:`layers.FlowResult`'s.
        confidence: ``(N, 3)`` their confidences.
        variance: ``(N, 3)`` their measured variances in log range
            (:attr:`layers.FlowResult.variance`, the motion's ``vt`` known).
        yaw_rate: ``(N,)`` estimated yaw rate in rad/frame (:attr:`yaw_rate_deg`: deg/frame).
        v: ``(N,)`` estimated forward speed in cm/frame.
        v_trans: ``(N,)`` estimated translational speed in cm/frame.
    """

    distances: Tensor
    confidence: Tensor
    variance: Tensor
    yaw_rate: Tensor
    v: Tensor
    v_trans: Tensor

    @property
    def yaw_rate_deg(self) -> Tensor:
        """``(N,)`` yaw rate in deg/frame."""
        return torch.rad2deg(self.yaw_rate)


class FusedEstimate(NamedTuple):
    """Per-pose output of :meth:`Fusion.estimate`.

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
        InputError: if ``chunk_pixels`` is not a positive integer (a ``ValueError``).

    Example:
        >>> chunk_frames(Camera(width=200, height=200)), chunk_frames(Camera(), 1)
        (26, 1)
    """
    if isinstance(chunk_pixels, bool) or not isinstance(chunk_pixels, int) or chunk_pixels < 1:
        raise InputError(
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
    return check_poses(poses).to(torch.float64)


def _speed_arg(value: object, n: int, name: str) -> Tensor:
    if not enabled() and isinstance(value, Tensor):
        return value
    t = as_tensor(name, value, dtype=torch.float64).reshape(-1)
    if t.shape != (n,) or not bool(torch.isfinite(t).all()):
        raise InputError(f"{name}: expected {n} finite numbers, got shape {tuple(t.shape)}")
    return t


def _streams_arg(streams: PerturbStreams | None, n: int, perturb: PerturbConfig) -> PerturbStreams:
    """The caller's per-frame streams, or frames ``0 .. n - 1``'s (:func:`frame_streams`)."""
    if streams is None:
        return frame_streams(n, perturb.seed)
    if len(streams) != n:
        raise InputError(f"streams: expected one per pose ({n}), got {len(streams)}")
    return streams


def _native(backend: str) -> bool | None:
    """The C renderer where it builds (``None``) for these backends, else never (``False``)."""
    return None if backend in ("auto", "native") else False


class GroundTruthSensor:
    """Ground-truth ranges: what the robot can hit (:func:`torchnav.render.ground_truth_distances`).

    ``sensor(poses)`` is :func:`torchnav.render.ground_truth_distances` with the scene's data
    cached (in C for wall scenes where it builds, :class:`torchnav.caster.SceneCaster`).

    Args:
        scene, camera, directions_deg: As :class:`StereoSensor`'s (the camera's height and
            range of visibility are read).
        native: The C walls renderer where it builds (``None``), or never (``False``).

    Attributes:
        beta: ``(L,)`` the directions in radians.
    """

    def __init__(
        self, scene: Scene, camera: Camera, directions_deg: Sequence[float],
        native: bool | None = None,
    ) -> None:  # fmt: skip
        rig = Rig.of(camera, directions_deg=directions_deg)
        self.scene = scene
        self.camera = camera
        self.directions_deg = rig.directions_deg
        self.caster = SceneCaster(scene, camera, native)
        self.beta = rig.beta()

    def __call__(
        self, poses: Tensor, forward_speed: Tensor | None = None, yaw_rate: Tensor | None = None
    ) -> Tensor:
        """Ranges ``(N, L)`` in cm at poses ``(N, 3)`` (the speeds are not used)."""
        return self.caster.ground_truth(_poses_arg(poses), self.beta)


class AnalyticSource:
    """A cue's analytic signal maps: depth rendered by the simulator, then eq. 1's disparity
    (``cue="stereo"``) or eq. 3's optic flow of the motion just taken (``cue="flow"``;
    eq. 2's under a pitch, :func:`torchnav.signals.pitched_curvilinear_flow`).

    The geometric perturbations act here: the camera renders at its true height
    (``camera.mount_height + perturb.height_error_cm``) and pitched by ``perturb.pitch_deg``,
    while the rig keeps the geometry the templates assume.

    Args:
        cue: ``"stereo"`` or ``"flow"``.
        scene: The scene.
        rig: The rig (camera, baseline, flow arm, directions).
        perturb: The perturbations (only ``pitch_deg`` and ``height_error_cm`` are read).
        native: The C walls renderer where it builds (``None``), or never (``False``).
    """

    def __init__(
        self, cue: str, scene: Scene, rig: Rig, perturb: PerturbConfig,
        native: bool | None = None,
    ) -> None:  # fmt: skip
        if cue not in ("stereo", "flow"):
            raise InputError(f"cue: expected 'stereo' or 'flow', got {cue!r}")
        self.cue, self.scene, self.rig = cue, scene, rig
        self.pitch_deg = perturb.pitch_deg
        self.render_camera = render_camera(rig.camera, perturb)
        self.caster = SceneCaster(scene, self.render_camera, native, pitch_deg=self.pitch_deg)
        self.x, self.y = rig.camera.grid(torch.float64)

    @property
    def exact(self) -> bool:
        """Whether the maps are exactly eq. 3's flow (a level camera): eq. 9 by rows."""
        return self.cue == "flow" and self.pitch_deg == 0

    def __call__(
        self, poses: Tensor, forward_speed: Tensor | None, yaw_rate: Tensor | None,
        columns: Sequence[int] | None = None,
    ) -> tuple[Tensor, Tensor]:  # fmt: skip
        """The maps at trusted float64 ``poses`` ``(N, 3)``, by the scene's caster: the
        disparity of image ``columns`` (default all) ``(N, H, C)``, or the flow
        ``(N, 2, H, W)``; and their validity."""
        if self.cue == "stereo":
            return self.caster.disparity(poses, self.rig.fb, columns)
        assert forward_speed is not None and yaw_rate is not None
        return self.caster.flow(poses, forward_speed, yaw_rate, self.rig.arm)

    def from_depth(
        self, depth: Tensor, valid: Tensor, forward_speed: Tensor | None, yaw_rate: Tensor | None
    ) -> Tensor:
        """The cue's maps of rendered ``depth`` ``(N, H, W)`` (full images)."""
        f = self.rig.camera.focal_length
        if self.cue == "stereo":
            return disparity(depth, valid, f, self.rig.baseline)
        vz, om, a = forward_speed, yaw_rate, self.rig.arm
        assert vz is not None and om is not None, "the flow source needs the motion"
        if self.pitch_deg == 0:
            return curvilinear_flow(depth, valid, self.x, self.y, f, vz, om, offset=a)
        return pitched_curvilinear_flow(depth, valid, self.x, self.y, f, vz, om, offset=a,
                                        pitch_deg=self.pitch_deg)  # fmt: skip

    def images(
        self, poses: Tensor, forward_speed: Tensor | None, yaw_rate: Tensor | None,
        method: str = "auto",
    ) -> tuple[Tensor, Tensor]:  # fmt: skip
        """The full maps at ``poses`` and their validity, rendered by
        :func:`torchnav.render.render_depth` (``method``: its)."""
        depth, valid = render_depth(self.scene, poses, self.render_camera, method=method,
                                    pitch_deg=self.pitch_deg)  # fmt: skip
        return self.from_depth(depth, valid, forward_speed, yaw_rate), valid


class SensorMemory:
    """What a sensor keeps from one frame to the next, per robot one entry of each field:
    ``pitch``, the stereo sensor's last pitch estimate (rad), and ``height``, the flow
    sensor's running ``h / hcam``, each under its ``calibration = "ground-plane"`` (NaN: none
    yet, a level camera at ``hcam`` holds; a frame without an estimate keeps the entry).
    :class:`torchnav.envs.NavigationEnv` keeps one per run, forgets a robot's entries when
    the robot restarts, and saves it in its ``state_dict``.

    Args:
        n: The robots.
        fields: The entries per robot (a sensor's :attr:`TemplateSensor.memory_fields`).
    """

    def __init__(self, n: int, fields: Sequence[str] = ("pitch",)) -> None:
        if isinstance(fields, str) or not all(isinstance(f, str) for f in fields):
            raise InputError(f"fields: expected a sequence of field names, got {fields!r}")
        self.fields = tuple(fields)
        self.values = torch.full((int(n), len(self.fields)), math.nan, dtype=torch.float64)
        self.rows: list[int] | None = None

    def select(self, rows: Sequence[int]) -> SensorMemory:
        """The entries of ``rows`` (the same storage: :meth:`set` writes through)."""
        out = SensorMemory.__new__(SensorMemory)
        out.fields, out.values, out.rows = self.fields, self.values, [int(r) for r in rows]
        return out

    def _column(self, field: str) -> int:
        return self.fields.index(check_choice("field", field, self.fields))

    def get(self, field: str = "pitch") -> Tensor:
        """The entries ``(N,)`` of ``field``."""
        col = self.values[:, self._column(field)]
        return col.clone() if self.rows is None else col[self.rows]

    def set(self, values: Tensor, field: str = "pitch") -> None:
        """Replace the entries of ``field`` with ``values`` ``(N,)``."""
        col = self._column(field)
        if self.rows is None:
            self.values[:, col] = values.to(self.values)
        else:
            self.values[self.rows, col] = values.to(self.values)

    def forget(self, rows: Sequence[int]) -> None:
        """Clear the entries of ``rows`` (robots that restart)."""
        self.values[[int(r) for r in rows]] = math.nan

    def state_dict(self) -> dict[str, Any]:
        """The fields and their entries (for checkpoints)."""
        return {"fields": list(self.fields), "values": self.values.clone()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (a state without ``fields``, one entry
        per robot, is a pitch memory's)."""
        values = state["values"]
        fields = tuple(state.get("fields", ("pitch",)))
        if values.dim() == 1:
            values = values.unsqueeze(-1)
        if fields != self.fields or values.shape != self.values.shape:
            raise InputError(
                f"state: expected a sensor memory of {list(self.fields)} for "
                f"{self.values.shape[0]} robots, got {list(fields)} of shape {tuple(values.shape)}"
            )
        self.values = values.to(torch.float64).clone()


class TemplateSensor:
    """A source, its transforms and a template pipeline: ``source -> transforms ->
    pipeline -> (distances, confidences)`` (the module docstring).

    Args:
        source: The signal source (:class:`AnalyticSource`).
        transforms: The perturbations of its maps, applied in order.
        module: The template pipeline (:class:`layers.StereoPerception` or
            :class:`layers.FlowPerception`).
        params: The pipeline's parameter object.
        backend: The backend of ``sensor(poses, ...)`` (:mod:`layers.backends`).
        perturb: The run's perturbations (their ``seed`` gives the default streams).
    """

    #: The per-pose fields :meth:`estimate` keeps.
    estimate_type: type = StereoEstimate
    #: The :class:`SensorMemory` fields the sensor keeps from frame to frame (none: each
    #: frame stands alone).
    memory_fields: tuple[str, ...] = ()

    def __init__(
        self, source: AnalyticSource, transforms: Sequence[SignalTransform], module: Any,
        params: Any, *, backend: str = "auto", perturb: PerturbConfig | None = None,
    ) -> None:  # fmt: skip
        self.source = source
        self.transforms = tuple(transforms)
        self.module = module
        self.params = params
        self.backend = backend
        self.perturb = perturb or PerturbConfig()
        self.rig = source.rig
        self.scene, self.camera = source.scene, source.rig.camera
        self.directions_deg = source.rig.directions_deg
        self.caster = source.caster

    @property
    def stateful(self) -> bool:
        """Whether the sensor keeps a :class:`SensorMemory` (:attr:`memory_fields`)."""
        return bool(self.memory_fields)

    @property
    def columns(self) -> Sequence[int] | None:
        """The image columns the distance-only path renders (``None``: all)."""
        return None

    def _speeds(self, forward_speed: object, yaw_rate: object, n: int) -> tuple[Any, Any]:
        return None, None

    def _estimate_speeds(self, p: Tensor, forward_speed: object, yaw_rate: object) -> tuple:
        return None, None

    def _distances(
        self, signal: Tensor, valid: Tensor, motion: tuple[Any, Any], confidence: bool,
        memory: SensorMemory | None = None, variance: bool = False,
    ) -> Any:  # fmt: skip
        """The distances (and the confidences and variances asked for, in that order) of the
        maps after the motion ``(v, omega)`` (``None`` for stereo), reading and updating
        ``memory``."""
        raise NotImplementedError

    def _reference(self, signal: Tensor, valid: Tensor, motion: tuple[Any, Any]) -> Any:
        """The reference pipeline's result on whole-image maps (a frame on its own, no
        memory)."""
        return self.module(signal, valid)

    def _transformed(
        self, signal: Tensor, valid: Tensor, n: int, streams: PerturbStreams | None,
        columns: Sequence[int] | None,
    ) -> tuple[Tensor, Tensor]:  # fmt: skip
        if not self.transforms:
            return signal, valid
        st = _streams_arg(streams, n, self.perturb)
        return apply_transforms(self.transforms, signal, valid, st.generators, columns)

    def __call__(
        self, poses: Tensor, forward_speed: Tensor | None = None, yaw_rate: Tensor | None = None,
        *, streams: PerturbStreams | None = None, confidence: bool = False,
        memory: SensorMemory | None = None, variance: bool = False,
    ) -> Any:  # fmt: skip
        """Distances ``(N, L)`` in cm at poses ``(N, 3)`` after the motion ``(v, omega)``
        (the stereo sensor does not use it).

        ``streams``: each pose's perturbation streams (default :func:`torchnav.perturb.
        frame_streams`); with ``confidence`` and ``variance``, the tuple of the distances
        and those asked for, in that order (the variances: each reading's, measured in the
        frame, :attr:`layers.StereoResult.variance`); ``memory``: each pose's
        :class:`SensorMemory` entry, read and updated (a :attr:`stateful` sensor; without
        it each frame stands alone).
        """
        p = _poses_arg(poses)
        n = p.shape[0]
        vz, om = self._speeds(forward_speed, yaw_rate, n)
        signal, valid = self.source(p, vz, om, self.columns)
        signal, valid = self._transformed(signal, valid, n, streams, self.columns)
        return self._distances(signal, valid, (vz, om), confidence, memory, variance)

    def signals(
        self, poses: Tensor, forward_speed: Tensor | None = None, yaw_rate: Tensor | None = None,
        *, method: str = "auto", streams: PerturbStreams | None = None,
    ) -> tuple[Tensor, Tensor]:  # fmt: skip
        """The full maps the templates see at ``poses`` ``(N, 3)`` (after the motion, for
        flow), and their validity ``(N, H, W)``, perturbed as configured (``method``:
        :func:`torchnav.render.render_depth`'s)."""
        signal, valid = self.source.images(poses, forward_speed, yaw_rate, method)
        return self._transformed(signal, valid, signal.shape[0], streams, None)

    def read(
        self, poses: Tensor, forward_speed: Tensor | None = None, yaw_rate: Tensor | None = None,
        *, method: str = "auto", streams: PerturbStreams | None = None,
    ) -> StereoResult | FlowResult:  # fmt: skip
        """The reference pipeline's whole result on :meth:`signals`: a
        :class:`layers.StereoResult` or :class:`layers.FlowResult` (every map and curve)."""
        signal, valid = self.signals(poses, forward_speed, yaw_rate, method=method,
                                     streams=streams)  # fmt: skip
        return self._reference(signal, valid, (forward_speed, yaw_rate))

    def estimate(
        self, poses: Tensor, forward_speed: Tensor | None = None, yaw_rate: Tensor | None = None,
        *, chunk_pixels: int = CHUNK_PIXELS, method: str = "auto",
        streams: PerturbStreams | None = None,
    ) -> Any:  # fmt: skip
        """The reference pipeline's per-pose estimates, in chunks (bounded memory).

        The poses are rendered and perceived :func:`chunk_frames` frames at a time,
        keeping only the per-pose outputs (``docs/benchmarks.md`` measures the peaks).

        Args:
            poses: Rows ``(x, z, heading)``, cm and radians.
            forward_speed: ``v`` in cm/frame of the motion just taken, one per pose (flow).
            yaw_rate: ``omega`` in rad/frame (``> 0`` turns right), one per pose (flow).
            chunk_pixels: Pixel budget of one chunk (default :data:`CHUNK_PIXELS`); a chunk
                holds ``max(1, chunk_pixels // (H W))`` frames.
            method: :func:`torchnav.render.render_depth`'s.
            streams: Each pose's perturbation streams (default: pose ``k`` draws from
                :func:`torchnav.perturb.frame_streams`'s stream ``k``, whatever the chunks).

        Returns:
            A :class:`StereoEstimate` or :class:`FlowEstimate`.

        Shape:
            - poses: ``(N, 3)``; forward_speed, yaw_rate: ``(N,)``
            - distances, confidence: ``(N, L)``; yaw_rate, v, v_trans: ``(N,)``

        Raises:
            ValueError: if ``chunk_pixels`` is not a positive integer, the speeds are not
                ``(N,)``, or the poses are bad.
        """
        step = chunk_frames(self.camera, chunk_pixels)
        p = check_poses(poses)
        vz, om = self._estimate_speeds(p, forward_speed, yaw_rate)
        st = _streams_arg(streams, p.shape[0], self.perturb)

        def read(s: slice) -> Any:
            v_s, om_s = (None, None) if vz is None else (vz[s], om[s])
            return self.read(p[s], v_s, om_s, method=method, streams=st.select(s))

        fields = _gather(read, p.shape[0], step, self.estimate_type._fields)  # type: ignore[attr-defined]
        return self.estimate_type(*fields)


class StereoSensor(TemplateSensor):
    """Eq. 1's disparity of the rendered depth, perturbed, into :class:`layers.StereoPerception`.

    Args:
        scene: The scene.
        camera: The camera (its grid and focal length; the templates' mount height).
        directions_deg: Visual directions, deg, positive to the right.
        params: The stereo template parameters (default :class:`layers.StereoParams`).
        backend: The backend of ``sensor(poses)`` (:mod:`layers.backends`).
        perturb: Perturbations between the simulator and the templates (default none):
            the camera renders pitched and at its true height, the disparity is perturbed
            (:func:`torchnav.perturb.signal_transforms`) with each frame's ``stereo`` stream.
    """

    estimate_type = StereoEstimate

    def __init__(
        self, scene: Scene, camera: Camera, directions_deg: Sequence[float],
        params: StereoParams | None = None, *, backend: str = "auto",
        perturb: PerturbConfig | None = None,
    ) -> None:  # fmt: skip
        perturb = perturb or PerturbConfig()
        rig = Rig.of(camera, params, None, directions_deg)
        x, y = camera.grid(torch.float64)
        module = StereoPerception(
            x, y, camera.focal_length, rig.stereo, directions_deg=rig.directions_deg
        )
        super().__init__(
            AnalyticSource("stereo", scene, rig, perturb, _native(backend)),
            signal_transforms(perturb, "stereo", camera), module, rig.stereo,
            backend=backend, perturb=perturb,
        )  # fmt: skip
        #: The pitch calibration before the templates (``None``: a level camera assumed).
        self.calibration: GroundPlaneCalibration | None = None
        if rig.stereo.calibration == "ground-plane":
            self.calibration = GroundPlaneCalibration(
                x, y, camera.focal_length, rig.stereo, hcam=rig.height
            )
            self._pick = torch.tensor(module.columns)
            self.memory_fields = ("pitch",)

    @property
    def columns(self) -> Sequence[int] | None:
        """The image columns the distances depend on (:attr:`layers.StereoPerception.columns`;
        calibrated, the whole image: the pitch is fitted on every column and levelling moves
        pixels sideways)."""
        return self.module.columns if self.calibration is None else None

    def _distances(self, signal, valid, motion, confidence, memory=None, variance=False):
        if self.calibration is not None:
            previous = None if memory is None else memory.get("pitch")
            signal, valid, pitch, seen = self.calibration(signal, valid, previous)
            if memory is not None and previous is not None:  # no estimate: the last one holds
                memory.set(torch.where(seen, pitch, previous), "pitch")
            signal, valid = signal[..., self._pick], valid[..., self._pick]
        return self.module.column_distances(
            signal, valid, backend=self.backend, confidence=confidence, variance=variance
        )

    def _reference(self, signal: Tensor, valid: Tensor, motion: tuple[Any, Any]) -> Any:
        if self.calibration is not None:
            signal, valid, _, _ = self.calibration(signal, valid)
        return self.module(signal, valid)


class FlowSensor(TemplateSensor):
    """Eq. 3's optic flow of the motion just taken, perturbed, into :class:`layers.FlowPerception`.

    The flow seen is that of the motion just taken: forward speed ``v`` (cm/frame) and yaw
    rate ``omega`` (rad/frame), with the rig's arm ``a`` (``params.offset``).

    Args: as :class:`StereoSensor`'s, ``params`` a :class:`layers.FlowParams`; under a pitch
    the flow is eq. 2's (:func:`torchnav.signals.pitched_curvilinear_flow`), perturbed with
    each frame's ``flow`` stream; the templates assume ``hcam = camera.mount_height``. With
    ``params.calibration = "ground-plane"`` the motion's ``vt = v - a omega`` is the known
    speed of the height calibration (:meth:`layers.FlowPerception.forward`): a frame on its
    own uses its own ratio, a robot with a :class:`SensorMemory` its running estimate.
    """

    estimate_type = FlowEstimate

    def __init__(
        self, scene: Scene, camera: Camera, directions_deg: Sequence[float],
        params: FlowParams | None = None, *, backend: str = "auto",
        perturb: PerturbConfig | None = None,
    ) -> None:  # fmt: skip
        perturb = perturb or PerturbConfig()
        rig = Rig.of(camera, None, params, directions_deg)
        source = AnalyticSource("flow", scene, rig, perturb, _native(backend))
        module = FlowPerception(
            source.x, source.y, camera.focal_length, rig.flow, hcam=rig.height,
            directions_deg=rig.directions_deg,
        )  # fmt: skip
        super().__init__(source, signal_transforms(perturb, "flow", camera), module, rig.flow,
                         backend=backend, perturb=perturb)  # fmt: skip
        self.x, self.y = source.x, source.y
        if rig.flow.calibration != "none":
            self.memory_fields = ("height",)

    def _speeds(self, forward_speed: object, yaw_rate: object, n: int) -> tuple[Any, Any]:
        return _speed_arg(forward_speed, n, "forward_speed"), _speed_arg(yaw_rate, n, "yaw_rate")

    def _estimate_speeds(self, p: Tensor, forward_speed: object, yaw_rate: object) -> tuple:
        dims = {"B": p.shape[0]}
        vz = as_tensor("forward_speed", forward_speed, dtype=p.dtype)
        check_shape("forward_speed", vz, ("B",), dims)
        om = as_tensor("yaw_rate", yaw_rate, dtype=p.dtype)
        check_shape("yaw_rate", om, ("B",), dims)
        return vz, om

    def _known_speed(self, motion: tuple[Any, Any]) -> Tensor | None:
        """The motion's ``vt = v - a omega``, read by the height calibration and by eq. R5
        of the variances (``None`` without a motion)."""
        vz, om = motion
        if vz is None:
            return None
        v = torch.as_tensor(vz, dtype=torch.float64)
        return v - self.params.offset * torch.as_tensor(om, dtype=torch.float64)

    def _distances(self, signal, valid, motion, confidence, memory=None, variance=False):
        # eq. 9 by rows only where the flow is eq. 3's: no noise or dropout, a level camera
        analytic = motion[1] if self.source.exact and not self.transforms else None
        kw = {"backend": self.backend, "analytic_yaw_rate": analytic, "confidence": confidence,
              "variance": variance}  # fmt: skip
        if self.module.calibrates or variance:
            kw["known_speed"] = self._known_speed(motion)
        if not self.memory_fields:
            return self.module.distances(signal, valid, **kw)
        previous = None if memory is None else memory.get("height")
        *out, ratio = self.module.distances(signal, valid, previous=previous, with_ratio=True,
                                            **kw)  # fmt: skip
        if memory is not None:
            memory.set(ratio, "height")
        return tuple(out) if len(out) > 1 else out[0]

    def _reference(self, signal: Tensor, valid: Tensor, motion: tuple[Any, Any]) -> Any:
        return self.module(signal, valid, known_speed=self._known_speed(motion))


class Fusion:
    """A stereo and a flow sensor combined per direction (:func:`torchnav.fusion.fuse`).

    Each cue runs as its own sensor, each with its own stream, so the fused cues are
    exactly what the single sensors read; each cue's tuning width is read from its
    sensor's parameter object. A rule of :data:`torchnav.fusion.MEASURED_RULES` (the
    default) reads the variances each cue measures in the frame (:mod:`layers.reliability`);
    the others' known matcher error of the stereo cue
    (:func:`torchnav.fusion.stereo_log_variance`) is that of the stereo sensor's
    perturbations.

    Args:
        stereo, flow: The two sensors.
        rule: A rule of :data:`torchnav.fusion.RULES` (default
            :data:`torchnav.fusion.DEFAULT_RULE`, ``docs/robustness.md``).

    Raises:
        InputError: an unknown rule.
    """

    def __init__(self, stereo: StereoSensor, flow: FlowSensor, rule: str = DEFAULT_RULE) -> None:
        one = torch.ones(1, 1)
        fuse(one, one, one, one, rule, measured=(one, one))  # an unknown rule raises here
        self.stereo, self.flow, self.rule = stereo, flow, rule
        self.perturb = stereo.perturb
        self.camera = stereo.camera
        self._cos_b = stereo.rig.cos_beta()
        #: The cues' :class:`SensorMemory` fields (:attr:`TemplateSensor.memory_fields`).
        self.memory_fields = stereo.memory_fields + flow.memory_fields

    @property
    def stateful(self) -> bool:
        """Whether either cue keeps a :class:`SensorMemory` (:attr:`memory_fields`)."""
        return bool(self.memory_fields)

    @property
    def measures(self) -> bool:
        """Whether :attr:`rule` reads the cues' measured variances
        (:data:`torchnav.fusion.MEASURED_RULES`)."""
        return self.rule in MEASURED_RULES

    def fuse(
        self, stereo: Tensor, cs: Tensor, flow: Tensor, cf: Tensor,
        measured: tuple[Tensor, Tensor] | None = None,
    ) -> tuple[Tensor, Tensor]:  # fmt: skip
        """:func:`torchnav.fusion.fuse` by :attr:`rule` of the two cues' ``(N, L)``
        estimates, with this sensor's known matcher error, the cues' tuning widths and
        their ``measured`` variances."""
        return fuse_estimates(stereo, cs, flow, cf, self.rule, self.perturb, self.camera,
                              self.stereo.params, self._cos_b, flow_params=self.flow.params,
                              measured=measured)  # fmt: skip

    def __call__(
        self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor, *,
        streams: PerturbStreams | None = None, confidence: bool = False,
        memory: SensorMemory | None = None,
    ) -> Tensor | tuple[Tensor, Tensor]:  # fmt: skip
        """Fused distances ``(N, L)`` in cm at poses ``(N, 3)`` after the motion
        ``(v, omega)`` (``streams``, ``confidence``, ``memory``: as
        :meth:`TemplateSensor.__call__`'s, holding both cues' fields)."""
        p = _poses_arg(poses)
        noisy = bool(self.stereo.transforms or self.flow.transforms)
        st = _streams_arg(streams, p.shape[0], self.perturb) if noisy else None
        measures = self.measures
        ds, cs, *vs = self.stereo(p, streams=st, confidence=True, memory=memory,
                                  variance=measures)  # fmt: skip
        df, cf, *vf = self.flow(p, forward_speed, yaw_rate, streams=st, confidence=True,
                                memory=memory, variance=measures)  # fmt: skip
        d, c = self.fuse(ds, cs, df, cf, (vs[0], vf[0]) if self.measures else None)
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
            As :meth:`TemplateSensor.estimate`'s; distances, confidence ``(N, L)``.
        """
        p = check_poses(poses)
        st = _streams_arg(streams, p.shape[0], self.perturb)
        s = self.stereo.estimate(p, chunk_pixels=chunk_pixels, method=method, streams=st)
        f = self.flow.estimate(p, forward_speed, yaw_rate, chunk_pixels=chunk_pixels,
                               method=method, streams=st)  # fmt: skip
        d, c = self.fuse(s.distances, s.confidence, f.distances, f.confidence,
                         (s.variance, f.variance))  # fmt: skip
        return FusedEstimate(d, c, s, f)


class FusedSensor(Fusion):
    """:class:`Fusion` of a :class:`StereoSensor` and a :class:`FlowSensor` built from the
    same scene, camera, directions, backend and perturbations (the ``fused`` sensor).

    Args: as :class:`StereoSensor`'s and :class:`FlowSensor`'s (``stereo``, ``flow``: their
    ``params``; ``backend`` and ``perturb`` both cues'), ``rule`` as :class:`Fusion`'s.
    """

    def __init__(
        self, scene: Scene, camera: Camera, directions_deg: Sequence[float],
        stereo: StereoParams | None = None, flow: FlowParams | None = None, *,
        backend: str = "auto", perturb: PerturbConfig | None = None, rule: str = DEFAULT_RULE,
    ) -> None:  # fmt: skip
        super().__init__(
            StereoSensor(scene, camera, directions_deg, stereo, backend=backend, perturb=perturb),
            FlowSensor(scene, camera, directions_deg, flow, backend=backend, perturb=perturb),
            rule,
        )


def fuse_estimates(
    stereo: Tensor, cs: Tensor, flow: Tensor, cf: Tensor, rule: str, perturb: PerturbConfig,
    camera: Camera, params: StereoParams, cos_beta: Tensor, *,
    flow_params: FlowParams | None = None, measured: tuple[Tensor, Tensor] | None = None,
) -> tuple[Tensor, Tensor]:  # fmt: skip
    """:func:`torchnav.fusion.fuse` of a stereo and a flow estimate ``(N, L)``, with the
    stereo matcher's known error under ``perturb`` (its disparity noise and steps) and the
    cues' ``measured`` variances (the ``reliability`` rule's).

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
                stereo_variance=var, measured=measured)  # fmt: skip


def _image_sensor(name: str, scene: Scene, rig: Rig, backend: str, images: object) -> Any:
    """The image sensor ``name`` (:data:`IMAGE_SENSOR_NAMES`, :mod:`torchnav.images`)."""
    from torchnav.images import FlowImageSensor, FusedImageSensor, StereoImageSensor

    cam, dirs = rig.camera, rig.directions_deg
    if name == "stereo-image":
        return StereoImageSensor(scene, cam, dirs, rig.stereo, images, backend=backend)  # type: ignore[arg-type]
    if name == "flow-image":
        return FlowImageSensor(scene, cam, dirs, rig.flow, images, backend=backend)  # type: ignore[arg-type]
    return FusedImageSensor(scene, cam, dirs, rig.stereo, rig.flow, images, backend=backend)  # type: ignore[arg-type]


#: How :func:`make_sensor` builds each analytic sensor from ``(scene, rig, backend, perturb)``.
_ANALYTIC: dict[str, Callable[[Scene, Rig, str, PerturbConfig], Any]] = {
    "gt": lambda sc, rig, backend, _: GroundTruthSensor(sc, rig.camera, rig.directions_deg,
                                                        _native(backend)),
    "stereo": lambda sc, rig, backend, pt: StereoSensor(sc, rig.camera, rig.directions_deg,
                                                        rig.stereo, backend=backend, perturb=pt),
    "flow": lambda sc, rig, backend, pt: FlowSensor(sc, rig.camera, rig.directions_deg,
                                                    rig.flow, backend=backend, perturb=pt),
    "fused": lambda sc, rig, backend, pt: FusedSensor(sc, rig.camera, rig.directions_deg,
                                                      rig.stereo, rig.flow, backend=backend,
                                                      perturb=pt),
}  # fmt: skip


def make_sensor(
    name: str,
    scene: Scene,
    camera: Camera,
    directions_deg: Sequence[float] = DIRECTIONS_DEG,
    stereo: StereoParams | None = None,
    flow: FlowParams | None = None,
    *,
    backend: str = "auto",
    images: object = None,
    perturb: PerturbConfig | None = None,
) -> Any:
    """The sensor called ``name`` (one of :data:`SENSOR_NAMES`) on ``backend``, its signals
    perturbed by ``perturb`` (ground truth never is).

    ``images`` is the image sensors' :class:`torchnav.images.ImageParams` (default
    ``ImageParams()``); the other sensors ignore it. The image sensors take no
    perturbation (their errors are the matchers' own).

    Raises:
        ConfigError: a perturbation for an image sensor.
        InputError: an unknown name (a ``ValueError``).
    """
    rig = Rig.of(camera, stereo, flow, directions_deg)
    if name in IMAGE_SENSOR_NAMES:
        if perturb is not None and perturb.active:
            raise ConfigError(
                f"perturb: the image sensor {name!r} takes no perturbation; set every "
                "perturb level to 0 or use an analytic sensor"
            )
        return _image_sensor(name, scene, rig, backend, images)
    if name not in _ANALYTIC:
        raise InputError(f"sensor: unknown name {name!r}; expected one of {list(SENSOR_NAMES)}")
    return _ANALYTIC[name](scene, rig, backend, perturb or PerturbConfig())


def _pose_label(labels: Sequence[str] | None, k: int) -> str:
    return labels[k] if labels is not None else f"pose {k}"


def check_poses_in_scene(scene: Scene, poses: Tensor, labels: Sequence[str] | None = None) -> None:
    """Raise :class:`layers.checks.InputError` (a ``ValueError``) for a pose outside the
    room or on (inside) a wall.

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
        raise InputError("pose: expected finite numbers, got NaN or inf")
    points = poses[:, :2]
    inside = inside_room(points, scene.walls)
    gap = distance_to_walls(points, scene.walls)
    for k in range(poses.shape[0]):
        x, z = points[k].tolist()
        name = _pose_label(labels, k)
        if not bool(inside[k]):
            raise InputError(f"{name}: ({x:g}, {z:g}) is outside the room of scene {scene.name!r}")
        if float(gap[k]) < 1e-6:
            raise InputError(f"{name}: ({x:g}, {z:g}) lies on a wall of scene {scene.name!r}")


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


def poses_tensor(
    poses_deg: Sequence[Sequence[float]], labels: Sequence[str] | None = None
) -> Tensor:
    """Rows ``(x, z, heading_deg)`` as ``(N, 3)`` float64 ``(x, z, heading rad)``.

    Raises:
        InputError: for rows that are not three numbers, or ``|heading| >``
            :data:`MAX_HEADING_DEG`.
    """
    p = torch.tensor([list(map(float, row)) for row in poses_deg], dtype=torch.float64)
    if p.dim() != 2 or p.shape[1] != 3:
        raise InputError(f"poses: expected rows (x, z, heading_deg), got shape {tuple(p.shape)}")
    headings = p[:, 2].tolist()
    for k, h in enumerate(headings):
        if math.isfinite(h) and abs(h) > MAX_HEADING_DEG:
            raise InputError(
                f"{_pose_label(labels, k)}: heading {h:g} deg is too large; expected "
                f"|heading| <= {MAX_HEADING_DEG:g} deg"
            )
    p[:, 2] = torch.tensor([_heading_rad(h) for h in headings], dtype=torch.float64)
    return p


def _motions_tensor(motions: Sequence[Sequence[float]], n: int) -> Tensor:
    """Rows ``(v, omega_deg)`` as ``(n, 2)`` float64.

    Raises:
        InputError: not ``n`` rows of two finite numbers.
    """
    mot = torch.tensor([list(map(float, m)) for m in motions], dtype=torch.float64)
    if mot.shape != (n, 2):
        raise InputError(f"motions: expected {n} rows (v, omega_deg), got {tuple(mot.shape)}")
    if not torch.isfinite(mot).all():
        raise InputError("motion: expected finite numbers, got NaN or inf")
    return mot


def _template_sensors(
    scene: Scene, rig: Rig, sensors: Sequence[str], perturb: PerturbConfig
) -> tuple[StereoSensor | None, FlowSensor | None, Fusion | None]:
    """The stereo and flow sensors ``sensors`` needs (``fused`` needs both), and their
    fusion where asked for."""
    fused = "fused" in sensors
    stereo = (
        StereoSensor(scene, rig.camera, rig.directions_deg, rig.stereo, perturb=perturb)
        if "stereo" in sensors or fused
        else None
    )
    flow = (
        FlowSensor(scene, rig.camera, rig.directions_deg, rig.flow, perturb=perturb)
        if "flow" in sensors or fused
        else None
    )
    fusion = Fusion(stereo, flow) if fused and stereo is not None and flow is not None else None
    return stereo, flow, fusion


def _pose_items(
    poses_deg: Sequence[Sequence[float]], motions: Tensor, rig: Rig, truth: Tensor
) -> list[dict]:
    """:func:`estimate_poses`'s dictionaries before the sensors' entries."""
    return [
        {
            "pose": [float(v) for v in row],
            "motion": [float(v) for v in m],
            "directions_deg": list(rig.directions_deg),
            "ground_truth": truth[k].tolist(),
        }
        for k, (row, m) in enumerate(zip(poses_deg, motions.tolist(), strict=True))
    ]


def _flow_item(est: FlowEstimate, k: int) -> dict[str, Any]:
    return {
        "distances": est.distances[k].tolist(),
        "confidence": est.confidence[k].tolist(),
        "variance": est.variance[k].tolist(),
        "omega_deg": float(est.yaw_rate_deg[k]),
        "v": float(est.v[k]),
        "v_trans": float(est.v_trans[k]),
    }


def _pair_item(
    distances: Tensor, confidence: Tensor, k: int, variance: Tensor | None = None
) -> dict[str, Any]:
    out = {"distances": distances[k].tolist(), "confidence": confidence[k].tolist()}
    return out if variance is None else {**out, "variance": variance[k].tolist()}


def _estimate_block(
    sensors: Sequence[str],
    cues: tuple[StereoSensor | None, FlowSensor | None, Fusion | None],
    image_sensors: dict[str, Any],
    items: list[dict],
    poses: Tensor,
    v: Tensor,
    omega: Tensor,
    streams: PerturbStreams,
    chunk_pixels: int,
) -> None:
    """:func:`estimate_poses`'s results of one block of poses, written into its ``items``."""
    stereo, flow, fusion = cues
    if stereo is not None:
        res = stereo.estimate(poses, chunk_pixels=chunk_pixels, streams=streams)
        for k, item in enumerate(items if "stereo" in sensors else []):
            item["stereo"] = _pair_item(res.distances, res.confidence, k, res.variance)
    if flow is not None:
        fres = flow.estimate(poses, v, omega, chunk_pixels=chunk_pixels, streams=streams)
        for k, item in enumerate(items if "flow" in sensors else []):
            item["flow"] = _flow_item(fres, k)
    if fusion is not None:
        d, c = fusion.fuse(res.distances, res.confidence, fres.distances, fres.confidence,
                           (res.variance, fres.variance))  # fmt: skip
        for k, item in enumerate(items):
            item["fused"] = _pair_item(d, c, k)
    if image_sensors:
        from torchnav.images import image_estimates

        for name, sensor in image_sensors.items():
            found = image_estimates(sensor, poses, v, omega)
            for item, est in zip(items, found, strict=True):
                item[name] = est


def estimate_poses(
    scene: Scene,
    poses_deg: Sequence[Sequence[float]],
    motions: Sequence[Sequence[float]],
    sensors: Sequence[str] = ("gt", "stereo", "flow"),
    camera: Camera | None = None,
    directions_deg: Sequence[float] = DIRECTIONS_DEG,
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

    Blocks of :func:`chunk_frames` poses run through each sensor's ``estimate`` (bounded
    memory; the results do not depend on the blocks). Headings are reduced exactly to
    ``(-180, 180]`` degrees, so ``h`` and ``h + 360 k`` give the same results to the bit.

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
        and, if asked for, ``stereo: {distances, confidence, variance}``,
        ``flow: {distances, confidence, variance, omega_deg, v, v_trans}`` (cm, log range
        squared, cm/frame, deg/frame; :attr:`StereoEstimate.variance`), ``fused:
        {distances, confidence}``, and ``stereo-image`` and ``flow-image`` as ``stereo`` and
        ``flow`` without the variance.
    """
    unknown = [s for s in sensors if s not in SENSOR_NAMES]
    if unknown:
        raise InputError(
            f"sensor: unknown name {unknown[0]!r}; expected one of {list(SENSOR_NAMES)}"
        )
    rig = Rig.of(camera, stereo, flow, directions_deg)
    step = chunk_frames(rig.camera, chunk_pixels)  # a bad budget fails before any work
    poses = poses_tensor(poses_deg, labels)
    mot = _motions_tensor(motions, poses.shape[0])
    check_poses_in_scene(scene, poses, labels)
    gt = ground_truth_distances(scene, poses, rig.camera, rig.directions_deg)
    out = _pose_items(poses_deg, mot, rig, gt)
    perturb = perturb or PerturbConfig()
    perturb.check_camera(rig.camera)
    cues = _template_sensors(scene, rig, sensors, perturb)
    image_sensors = {
        name: make_sensor(
            name,
            scene,
            rig.camera,
            rig.directions_deg,
            rig.stereo,
            rig.flow,
            perturb=perturb,
            images=images,
        )
        for name in sensors
        if name in IMAGE_SENSOR_NAMES
    }
    omega = torch.deg2rad(mot[:, 1])
    streams = frame_streams(len(out), perturb.seed)
    for start in range(0, len(out), step):
        block = slice(start, min(start + step, len(out)))
        _estimate_block(sensors, cues, image_sensors, out[block], poses[block], mot[block, 0],
                        omega[block], streams.select(block), chunk_pixels)  # fmt: skip
        if progress is not None:
            progress(block.stop - block.start)
    return out


def render_signals(
    scene: Scene,
    pose_deg: Sequence[float],
    motion: Sequence[float] = (0.0, 0.0),
    camera: Camera | None = None,
    baseline: float | None = None,
    offset: float | None = None,
    *,
    label: str = "pose",
    perturb: PerturbConfig | None = None,
) -> dict:
    """Depth, validity, disparity (eq. 1) and eq. 3's flow at one pose, as numpy arrays.

    ``pose_deg`` is ``(x, z, heading_deg)``; the heading is reduced exactly to
    ``(-180, 180]`` degrees, and ``|heading_deg| >`` :data:`MAX_HEADING_DEG` is refused
    (``InputError``, a ``ValueError``, naming the pose ``label``). ``baseline`` and
    ``offset`` (the flow arm ``a``) are the rig's, cm (default: those of
    :class:`layers.StereoParams` and :class:`layers.FlowParams`).

    With ``perturb``, the signals are those the perturbed sensors see: the camera rendered
    pitched and at its true height (eq. 2's flow for a pitch), the disparity and flow
    perturbed from stream 0 (:func:`torchnav.perturb.frame_streams`), each with its own
    validity (``disparity_valid``, ``flow_valid``); ``valid`` is the rendered image's.

    Returns:
        ``depth (H, W)``, ``valid (H, W)``, ``disparity (H, W)``, ``flow (2, H, W)``,
        ``x (H, W)``, ``y (H, W)``; with a signal perturbation also ``disparity_valid`` and
        ``flow_valid`` ``(H, W)``.
    """
    perturb = perturb or PerturbConfig()
    rig = Rig.of(
        camera,
        None if baseline is None else StereoParams(baseline=baseline),
        None if offset is None else FlowParams(offset=offset),
    )
    poses = poses_tensor([pose_deg], [label])
    check_poses_in_scene(scene, poses, [label])
    v, omega_deg = (float(m) for m in motion)
    if not (math.isfinite(v) and math.isfinite(omega_deg)):
        raise InputError("motion: expected finite numbers, got NaN or inf")
    stereo = AnalyticSource("stereo", scene, rig, perturb)
    flow_source = AnalyticSource("flow", scene, rig, perturb)
    depth, valid = render_depth(scene, poses, stereo.render_camera, pitch_deg=perturb.pitch_deg)
    vz = torch.tensor([v], dtype=torch.float64)
    om = torch.tensor([math.radians(omega_deg)], dtype=torch.float64)
    disp = stereo.from_depth(depth, valid, None, None)
    flow = flow_source.from_depth(depth, valid, vz, om)
    out = {}
    if perturb.signal_noise:
        gens = frame_streams(1, perturb.seed).generators
        disp, disp_ok = apply_transforms(signal_transforms(perturb, "stereo", rig.camera),
                                         disp, valid, gens)  # fmt: skip
        flow, flow_ok = apply_transforms(signal_transforms(perturb, "flow", rig.camera),
                                         flow, valid, gens)  # fmt: skip
        out = {"disparity_valid": disp_ok[0].numpy(), "flow_valid": flow_ok[0].numpy()}
    return {
        "depth": depth[0].numpy(),
        "valid": valid[0].numpy(),
        "disparity": disp[0].numpy(),
        "flow": flow[0].numpy(),
        "x": stereo.x.numpy(),
        "y": stereo.y.numpy(),
        **out,
    }
