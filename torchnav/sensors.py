"""Distance sensors: ground truth, and the stereo and flow template pipelines of ``layers``.

A sensor maps poses ``(N, 3)`` (and the velocities of the motion just taken, which the flow
sensor needs) to the three wall distances ``(N, 3)`` in cm along ``beta = (+60, 0, -60)``
deg. The stereo and flow sensors render depth with :func:`torchnav.render.render_depth`,
turn it into disparity (eq. 1) or eq. 3's optic flow, and run
:class:`layers.StereoPerception` / :class:`layers.FlowPerception` on it.

Each sensor has two paths to the same distances: ``read`` (the stereo and flow sensors)
runs the public, validated functions and returns every intermediate map — the reference;
``sense`` (and ``__call__``, which checks the poses first) is the per-step fast path of
:mod:`torchnav.fast` on trusted float64 inputs, with the per-scene data cached. The tests
prove both give the same distances.

``estimate`` (the stereo and flow sensors) is ``read`` for large batches in bounded memory:
it renders and perceives the poses in chunks of at most ``chunk_pixels`` pixels
(:data:`CHUNK_PIXELS`, 2^20, by default; :func:`chunk_frames` frames, at least one) and
keeps only the per-pose estimates, so no ``(N, H, W)`` map of the whole batch is ever made
and the peak memory is that of one chunk, whatever ``N``: measured at 200 x 200 (float64,
2 torch threads), about 110 bytes per chunk pixel for stereo and 370–450 for flow, i.e.
0.1 and 0.45 GB at the default budget (``torchnav bench --full`` measures 4096 poses). Its
results equal ``read``'s bit for bit (a frame's results do not depend on its batch).
:func:`estimate_poses` (``torchnav estimate``) uses it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Literal, NamedTuple

import torch
from torch import Tensor

from torchnav.camera import Camera
from torchnav.config import FlowConfig, StereoConfig
from torchnav.fast import FastStereo, FlowFast, SceneCaster
from torchnav.native import (
    NativeFlow,
    NativeStereo,
    NativeTruth,
    flow_kernel,
    stereo_kernel,
    truth_kernel,
)
from torchnav.render import _check_poses, ground_truth_distances, render_depth
from torchnav.scene import Scene
from torchnav.signals import as_tensor, check_shape, curvilinear_flow, disparity

__all__ = [
    "CHUNK_PIXELS",
    "MAX_HEADING_DEG",
    "SENSOR_NAMES",
    "FlowEstimate",
    "FlowSensor",
    "GroundTruthSensor",
    "StereoEstimate",
    "StereoSensor",
    "check_poses_in_scene",
    "chunk_frames",
    "estimate_poses",
    "flow_module",
    "make_sensor",
    "render_signals",
    "stereo_module",
]

#: The valid sensor names.
SENSOR_NAMES: tuple[str, ...] = ("gt", "stereo", "flow")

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
    the next chunk is computed. Keeping no small tensor per chunk matters: interleaved
    with the chunks' large temporaries such tensors fragment the heap, which then grows
    with the number of chunks (measured, stereo at 4096 frames of 200 x 200: a peak of
    564 MB with a kept copy per chunk, 399 MB without).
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


def _trusted_poses(poses: object) -> Tensor:
    """Poses checked as :func:`torchnav.render.render_depth` does, as float64."""
    return _check_poses(poses).to(torch.float64)


def _trusted_speed(value: object, n: int, name: str) -> Tensor:
    t = torch.as_tensor(value, dtype=torch.float64).reshape(-1)
    if t.shape != (n,) or not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name}: expected {n} finite numbers, got shape {tuple(t.shape)}")
    return t


class GroundTruthSensor:
    """Ground-truth ranges: horizontal ray casts at camera height (``PAPER.md`` §2).

    ``__call__`` is :func:`torchnav.render.ground_truth_distances`; :meth:`sense` the same
    ranges on trusted float64 poses with the scene's data cached.
    """

    def __init__(self, scene: Scene, camera: Camera, directions_deg: Sequence[float]) -> None:
        self.scene = scene
        self.camera = camera
        self.directions_deg = tuple(float(d) for d in directions_deg)
        self._caster: SceneCaster | None = None
        self._native: NativeTruth | Literal[False] | None = None  # False: not available
        self._beta = torch.tensor(
            [math.radians(d) for d in self.directions_deg], dtype=torch.float64
        )

    @property
    def caster(self) -> SceneCaster:
        """The scene's cached ray caster (built on first use)."""
        if self._caster is None:
            self._caster = SceneCaster(self.scene, self.camera)
        return self._caster

    def __call__(
        self, poses: Tensor, forward_speed: Tensor | None = None, yaw_rate: Tensor | None = None
    ) -> Tensor:
        return ground_truth_distances(self.scene, poses, self.camera, self.directions_deg)

    def sense(
        self, poses: Tensor, forward_speed: Tensor | None = None, yaw_rate: Tensor | None = None
    ) -> Tensor:
        """Ranges ``(N, K)`` at trusted float64 poses ``(N, 3)`` (no checks); the C twin
        :class:`torchnav.native.NativeTruth` where it builds (wall scenes)."""
        if self._native is None:
            self._native = truth_kernel(self.caster, self._beta) or False
        if self._native:
            return self._native(poses)
        return self.caster.ground_truth(poses, self._beta)


def make_sensor(
    name: str,
    scene: Scene,
    camera: Camera,
    directions_deg: Sequence[float] = (60.0, 0.0, -60.0),
    stereo: StereoConfig | None = None,
    flow: FlowConfig | None = None,
):
    """The sensor called ``name`` (one of :data:`SENSOR_NAMES`)."""
    if name == "gt":
        return GroundTruthSensor(scene, camera, directions_deg)
    if name == "stereo":
        return StereoSensor(scene, camera, directions_deg, stereo or StereoConfig())
    if name == "flow":
        return FlowSensor(scene, camera, directions_deg, flow or FlowConfig())
    raise ValueError(f"sensor: unknown name {name!r}; expected one of {list(SENSOR_NAMES)}")


def stereo_module(camera: Camera, directions_deg: Sequence[float], cfg: StereoConfig):
    """:class:`layers.StereoPerception` on the camera's grid with ``cfg``'s parameters."""
    from layers import StereoPerception

    x, y = camera.grid(torch.float64)
    lo, hi, n = cfg.distance_bank
    return StereoPerception(
        x,
        y,
        camera.focal_length,
        baseline=cfg.baseline,
        directions_deg=tuple(directions_deg),
        sx=cfg.sigma_x,
        sy=cfg.sigma_y,
        eta=cfg.eta,
        sd=cfg.sigma_distance,
        bank_range=(lo, hi),
        bank_size=n,
        neighbors=cfg.neighbours,
    )


def flow_module(camera: Camera, directions_deg: Sequence[float], cfg: FlowConfig):
    """:class:`layers.FlowPerception` on the camera's grid with ``cfg``'s parameters."""
    from layers import FlowPerception

    x, y = camera.grid(torch.float64)
    ylo, yhi, yn = cfg.yaw_bank_deg
    vlo, vhi, vn = cfg.reciprocal_depth_bank
    slo, shi, sn = cfg.speed_bank
    dlo, dhi, dn = cfg.distance_bank
    return FlowPerception(
        x,
        y,
        camera.focal_length,
        offset=cfg.offset,
        hcam=camera.mount_height,
        directions_deg=tuple(directions_deg),
        sx=cfg.sigma_x,
        sy=cfg.sigma_y,
        eta=cfg.eta,
        s_omega=math.radians(cfg.sigma_yaw_deg),
        s_V=cfg.sigma_reciprocal_depth,
        s_v=cfg.sigma_speed,
        sd=cfg.sigma_distance,
        yaw_range_deg=(ylo, yhi),
        yaw_size=yn,
        depth_range=(vlo, vhi),
        depth_size=vn,
        speed_range=(slo, shi),
        speed_size=2 * sn,
        distance_range=(dlo, dhi),
        distance_size=dn,
        neighbors=cfg.neighbours,
    )


class StereoSensor:
    """Render depth, take its disparity (eq. 1), run :class:`layers.StereoPerception`.

    :meth:`read` is the reference (the whole image, every map); :meth:`sense` renders only
    the columns the distances depend on (:class:`torchnav.fast.FastStereo`, run by its C
    twin :class:`torchnav.native.NativeStereo` where that builds: wall scenes).
    """

    def __init__(
        self, scene: Scene, camera: Camera, directions_deg: Sequence[float], cfg: StereoConfig
    ) -> None:
        self.scene = scene
        self.camera = camera
        self.config = cfg
        self.directions_deg = tuple(float(d) for d in directions_deg)
        self.module = stereo_module(camera, directions_deg, cfg)
        self._fast: FastStereo | None = None
        self._native: NativeStereo | None = None

    def read(
        self,
        poses: Tensor,
        forward_speed: Tensor | None = None,
        yaw_rate: Tensor | None = None,
        *,
        method: str = "auto",
    ):
        """The full :class:`layers.StereoResult` at ``poses`` ``(N, 3)``.

        ``method`` is :func:`torchnav.render.render_depth`'s.
        """
        depth, valid = render_depth(self.scene, poses, self.camera, method=method)
        disp = disparity(depth, valid, self.camera.focal_length, self.config.baseline)
        return self.module(disp, valid)

    def estimate(
        self,
        poses: Tensor,
        forward_speed: Tensor | None = None,
        yaw_rate: Tensor | None = None,
        *,
        chunk_pixels: int = CHUNK_PIXELS,
        method: str = "auto",
    ) -> StereoEstimate:
        """:meth:`read`'s distances and confidences, in chunks of frames (bounded memory).

        The poses are rendered and perceived :func:`chunk_frames` frames at a time; only
        the ``(N, 3)`` outputs are kept, so memory does not grow with ``N`` beyond them.
        The results equal :meth:`read`'s bit for bit.

        Memory: beyond the ``(N, 3)`` outputs, the peak is that of :meth:`read` on one
        chunk, about 110 bytes per pixel of the chunk, whatever ``N``. Measured as the
        peak resident memory over the process's after setup (float64, 200 x 200, walls
        renderer, 2 torch threads, glibc's default allocator, default 2^20-pixel chunks
        of 26 frames): 107 MB for one chunk, 105 MB for 4096 poses (158 chunks).

        Args:
            poses: Rows ``(x, z, heading)``, cm and radians.
            forward_speed: Unused (the sensors' common signature).
            yaw_rate: Unused.
            chunk_pixels: Pixel budget of one chunk (default :data:`CHUNK_PIXELS`); a chunk
                holds ``max(1, chunk_pixels // (H W))`` frames.
            method: :func:`torchnav.render.render_depth`'s.

        Returns:
            A :class:`StereoEstimate`.

        Shape:
            - poses: ``(N, 3)``
            - distances, confidence: ``(N, 3)``

        Raises:
            ValueError: if ``chunk_pixels`` is not a positive integer, or as :meth:`read`.
        """
        step = chunk_frames(self.camera, chunk_pixels)
        p = _check_poses(poses)
        fields = _gather(
            lambda s: self.read(p[s], method=method), p.shape[0], step, StereoEstimate._fields
        )
        return StereoEstimate(*fields)

    def sense(
        self, poses: Tensor, forward_speed: Tensor | None = None, yaw_rate: Tensor | None = None
    ) -> Tensor:
        """Distances ``(N, 3)`` at trusted float64 poses ``(N, 3)`` (no checks)."""
        if self._fast is None:
            caster = SceneCaster(self.scene, self.camera)
            self._fast = FastStereo(caster, self.module, self.config)
            self._native = stereo_kernel(self._fast)
        if self._native is not None:
            return self._native(poses)
        return self._fast(poses)

    def __call__(
        self, poses: Tensor, forward_speed: Tensor | None = None, yaw_rate: Tensor | None = None
    ) -> Tensor:
        return self.sense(_trusted_poses(poses))


class FlowSensor:
    """Render depth, take eq. 3's optic flow for the motion, run :class:`layers.FlowPerception`.

    The flow seen is that of the motion just taken: forward speed ``v`` (cm/frame) and yaw
    rate ``omega`` (rad/frame), with the mounting offset ``a`` of :class:`FlowConfig`.
    :meth:`read` is the reference; :meth:`sense` is :class:`torchnav.fast.FlowFast` (run by its
    C twin :class:`torchnav.native.NativeFlow` where that builds: wall scenes).
    """

    def __init__(
        self, scene: Scene, camera: Camera, directions_deg: Sequence[float], cfg: FlowConfig
    ) -> None:
        self.scene = scene
        self.camera = camera
        self.config = cfg
        self.x, self.y = camera.grid(torch.float64)
        self.module = flow_module(camera, directions_deg, cfg)
        self._fast: FlowFast | None = None
        self._native: NativeFlow | None = None

    def read(self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor, *, method: str = "auto"):
        """The full :class:`layers.FlowResult` at ``poses`` ``(N, 3)``.

        ``method`` is :func:`torchnav.render.render_depth`'s.
        """
        depth, valid = render_depth(self.scene, poses, self.camera, method=method)
        flow = curvilinear_flow(
            depth,
            valid,
            self.x,
            self.y,
            self.camera.focal_length,
            forward_speed,
            yaw_rate,
            offset=self.config.offset,
        )
        return self.module(flow, valid)

    def estimate(
        self,
        poses: Tensor,
        forward_speed: Tensor,
        yaw_rate: Tensor,
        *,
        chunk_pixels: int = CHUNK_PIXELS,
        method: str = "auto",
    ) -> FlowEstimate:
        """:meth:`read`'s per-pose estimates, in chunks of frames (bounded memory).

        The poses are rendered, turned into flow and perceived :func:`chunk_frames` frames
        at a time; only the per-pose outputs are kept, so memory does not grow with ``N``
        beyond them. The results equal :meth:`read`'s bit for bit.

        Memory: beyond the per-pose outputs, the peak is that of :meth:`read` on one
        chunk, about 370–450 bytes per pixel of the chunk, whatever ``N``. Measured as
        the peak resident memory over the process's after setup (float64, 200 x 200,
        walls renderer, 2 torch threads, glibc's default allocator, default 2^20-pixel
        chunks of 26 frames): 366 MB for one chunk, 448 MB for 4096 poses (158 chunks;
        the difference is the allocator's fragmentation, not kept results).

        Args:
            poses: Rows ``(x, z, heading)``, cm and radians.
            forward_speed: ``v`` in cm/frame of the motion just taken, one per pose.
            yaw_rate: ``omega`` in rad/frame (``> 0`` turns right), one per pose.
            chunk_pixels: Pixel budget of one chunk (default :data:`CHUNK_PIXELS`); a chunk
                holds ``max(1, chunk_pixels // (H W))`` frames.
            method: :func:`torchnav.render.render_depth`'s.

        Returns:
            A :class:`FlowEstimate`.

        Shape:
            - poses: ``(N, 3)``; forward_speed, yaw_rate: ``(N,)``
            - distances, confidence: ``(N, 3)``; yaw_rate, v, v_trans: ``(N,)``

        Raises:
            ValueError: if ``chunk_pixels`` is not a positive integer, the speeds are not
                ``(N,)``, or as :meth:`read`.
        """
        step = chunk_frames(self.camera, chunk_pixels)
        p = _check_poses(poses)
        dims = {"B": p.shape[0]}
        vz = as_tensor("forward_speed", forward_speed, dtype=p.dtype)
        check_shape("forward_speed", vz, ("B",), dims)
        om = as_tensor("yaw_rate", yaw_rate, dtype=p.dtype)
        check_shape("yaw_rate", om, ("B",), dims)
        fields = _gather(
            lambda s: self.read(p[s], vz[s], om[s], method=method),
            p.shape[0],
            step,
            FlowEstimate._fields,
        )
        return FlowEstimate(*fields)

    def sense(self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor) -> Tensor:
        """Distances ``(N, 3)`` at trusted float64 poses and speeds (no checks)."""
        if self._fast is None:
            self._fast = FlowFast(SceneCaster(self.scene, self.camera), self.module, self.config)
            self._native = flow_kernel(self._fast)
        if self._native is not None:
            return self._native(poses, forward_speed, yaw_rate)
        return self._fast(poses, forward_speed, yaw_rate)

    def __call__(self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor) -> Tensor:
        p = _trusted_poses(poses)
        n = p.shape[0]
        v = _trusted_speed(forward_speed, n, "forward_speed")
        return self.sense(p, v, _trusted_speed(yaw_rate, n, "yaw_rate"))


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
    stereo: StereoConfig | None = None,
    flow: FlowConfig | None = None,
    *,
    chunk_pixels: int = CHUNK_PIXELS,
    labels: Sequence[str] | None = None,
    progress: Callable[[int], object] | None = None,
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
        sensors: Any of ``"gt"``, ``"stereo"``, ``"flow"``; ground truth is always given.
        camera: The camera (default: Table 1's :class:`Camera`).
        directions_deg: The visual directions of the distances.
        stereo: The stereo sensor's parameters (default :class:`StereoConfig`).
        flow: The flow sensor's parameters (default :class:`FlowConfig`).
        chunk_pixels: Pixel budget of one chunk (default :data:`CHUNK_PIXELS`).
        labels: How error messages name pose ``k`` (default ``"pose k"``).
        progress: Called with the number of poses done after each block (e.g. a progress
            bar's ``update``).

    Returns:
        One dictionary per pose: ``pose``, ``motion``, ``directions_deg``, ``ground_truth``
        and, if asked for, ``stereo: {distances, confidence}`` and
        ``flow: {distances, confidence, omega_deg, v, v_trans}`` (cm, cm/frame, deg/frame).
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
    stereo_sensor = (
        StereoSensor(scene, camera, directions_deg, stereo or StereoConfig())
        if "stereo" in sensors
        else None
    )
    flow_sensor = (
        FlowSensor(scene, camera, directions_deg, flow or FlowConfig())
        if "flow" in sensors
        else None
    )
    omega = torch.deg2rad(mot[:, 1])
    for start in range(0, len(out), step):
        block = slice(start, min(start + step, len(out)))
        if stereo_sensor is not None:
            res = stereo_sensor.estimate(poses[block], chunk_pixels=chunk_pixels)
            for k, item in enumerate(out[block]):
                item["stereo"] = {
                    "distances": res.distances[k].tolist(),
                    "confidence": res.confidence[k].tolist(),
                }
        if flow_sensor is not None:
            fres = flow_sensor.estimate(
                poses[block], mot[block, 0], omega[block], chunk_pixels=chunk_pixels
            )
            for k, item in enumerate(out[block]):
                item["flow"] = {
                    "distances": fres.distances[k].tolist(),
                    "confidence": fres.confidence[k].tolist(),
                    "omega_deg": float(fres.yaw_rate_deg[k]),
                    "v": float(fres.v[k]),
                    "v_trans": float(fres.v_trans[k]),
                }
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
) -> dict:
    """Depth, validity, disparity (eq. 1) and eq. 3's flow at one pose, as numpy arrays.

    ``pose_deg`` is ``(x, z, heading_deg)``; the heading is reduced exactly to
    ``(-180, 180]`` degrees, and ``|heading_deg| >`` :data:`MAX_HEADING_DEG` is refused
    (``ValueError``, naming the pose ``label``).

    Returns:
        ``depth (H, W)``, ``valid (H, W)``, ``disparity (H, W)``, ``flow (2, H, W)``,
        ``x (H, W)``, ``y (H, W)``.
    """
    camera = camera or Camera()
    poses = _poses_tensor([pose_deg], [label])
    check_poses_in_scene(scene, poses, [label])
    v, omega_deg = (float(m) for m in motion)
    if not (math.isfinite(v) and math.isfinite(omega_deg)):
        raise ValueError("motion: expected finite numbers, got NaN or inf")
    depth, valid = render_depth(scene, poses, camera)
    x, y = camera.grid(torch.float64)
    disp = disparity(depth, valid, camera.focal_length, baseline)
    flow = curvilinear_flow(
        depth,
        valid,
        x,
        y,
        camera.focal_length,
        torch.tensor([v], dtype=torch.float64),
        torch.tensor([math.radians(omega_deg)], dtype=torch.float64),
        offset=offset,
    )
    return {
        "depth": depth[0].numpy(),
        "valid": valid[0].numpy(),
        "disparity": disp[0].numpy(),
        "flow": flow[0].numpy(),
        "x": x.numpy(),
        "y": y.numpy(),
    }
