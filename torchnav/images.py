"""Camera images of textured rooms, and disparity and optic flow measured from them.

The image sensors see what a robot's cameras would see and measure both signals from the
pictures (``docs/images.md`` describes each stage and measures its defaults):
:class:`ImageRenderer` shades the caster's depth with the scene's textures (in C in the same
call where the C walls renderer runs; :meth:`ImageRenderer.shade` is the reference); the
stereo pair is the sensor's camera and one ``stereo_baseline`` to its right, the disparity
scaled by ``b / b_s`` to eq. 1's; the flow camera takes frames at ``-dt``, 0, ``+dt`` on
eq. 3's arm, the flow being their central difference; OpenCV (the extra ``images``)
estimates both (:data:`STEREO_METHODS`, :data:`FLOW_METHODS`), pixels without texture
invalid; :func:`pool_valid` averages each template pixel's ``scale x scale`` block for the
same :class:`layers.StereoPerception` and :class:`layers.FlowPerception`.

:class:`StereoImageSensor` and :class:`FlowImageSensor` are the sensors ``stereo-image``
and ``flow-image`` of :func:`torchnav.sensors.make_sensor`. :func:`write_image_set`,
:func:`read_image_set` and :func:`estimate_image_set` keep and measure a set of images with
its calibration (``camera.toml``) in a folder.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as nnf
from torch import Tensor

from layers import FlowParams, FlowPerception, FlowResult, StereoParams, StereoPerception
from layers.checks import ConfigError, InputError, TorchnavError, as_tensor, check_shape, enabled
from torchnav.camera import Camera
from torchnav.caster import SceneCaster
from torchnav.fusion import DEFAULT_RULE, MEASURED_RULES, fuse
from torchnav.io import load_toml_table
from torchnav.kinematics import advance
from torchnav.render import check_poses, segment_hits, wall_geometry
from torchnav.rig import DIRECTIONS_DEG
from torchnav.rng import derive_seed
from torchnav.scene import Scene
from torchnav.textures import DEFAULT_TEXTURES, TEXEL_CM, TILE_TEXELS, Texture, TextureBank

__all__ = [
    "FLOW_METHODS", "IMAGE_FILES", "STEREO_METHODS", "Calibration", "ExtraMissingError",
    "FlowImageSensor", "FusedImageSensor", "ImageError", "ImageParams", "ImageRenderer", "ImageSet",
    "StereoImageSensor", "estimate_disparity", "estimate_flow", "estimate_image_set",
    "flow_frame_poses", "pool_valid", "read_image_set", "stereo_poses", "write_image_set"
]  # fmt: skip

F64 = torch.float64

#: Stereo matchers of :func:`estimate_disparity`.
STEREO_METHODS: tuple[str, ...] = ("dis", "sgbm", "bm")
#: Optic-flow estimators of :func:`estimate_flow`.
FLOW_METHODS: tuple[str, ...] = ("dis", "farneback")
#: The image files of an image set, in the order they are checked.
IMAGE_FILES: tuple[str, ...] = ("left.png", "right.png", "prev.png", "next.png")


class ImageError(InputError):
    """Images or their calibration are missing, unreadable or inconsistent (also a
    :class:`ValueError`)."""


class ExtraMissingError(TorchnavError, ImportError):
    """An optional extra of torchnav is not installed; ``extra`` names it (also an
    :class:`ImportError`)."""

    def __init__(self, extra: str, message: str) -> None:
        super().__init__(message)
        self.extra = extra


def _cv2() -> Any:
    """The ``cv2`` module, or :class:`ExtraMissingError` naming the ``images`` extra."""
    try:
        import cv2
    except ImportError:
        raise ExtraMissingError(
            "images",
            "the image sensors need OpenCV: install the extra 'images' "
            "(pip install 'torchnav[images]', which brings opencv-python-headless)",
        ) from None
    return cv2


@dataclass(frozen=True)
class ImageParams:
    """How the image sensors render and measure (module docstring; ``docs/images.md``
    justifies the defaults with measurements).

    The template models' own parameters stay in :class:`layers.StereoParams` (its
    ``baseline`` is eq. 1's, to which the rig's disparity is scaled) and
    :class:`layers.FlowParams` (its ``offset`` is the flow camera's arm).
    """

    scale: int = 4
    """Image pixels per template pixel along each axis (4: 200 x 200 images for 50 x 50)."""
    supersample: int = 1
    """Ray samples per image pixel along each axis, averaged (1: one ray per pixel; the
    textures are filtered to each sample's footprint either way)."""
    sky: float = 0.8
    """Intensity in [0, 1] of pixels without a surface."""
    texture_seed: int = 0
    """Added to every texture's seed: another value gives the same room other textures."""
    stereo: str = "dis"
    """Stereo matcher, one of :data:`STEREO_METHODS`: ``dis``, DIS optic flow from the
    left to the right image along the rows; ``sgbm``, semi-global block matching; ``bm``,
    block matching."""
    stereo_baseline: float = 2.0
    """Baseline of the cameras in cm; their disparity is scaled by ``StereoParams.baseline /
    stereo_baseline`` to eq. 1's (a short baseline keeps the two views alike enough to
    match: with 10 cm at 10 cm from a wall, one view is twice as wide as the other)."""
    block_size: int = 5
    """Matching window of the stereo matcher in pixels (odd)."""
    min_depth: float = 2.0
    """Smallest depth in cm the stereo matcher searches for (its disparity range is
    ``f stereo_baseline / min_depth``, rounded up to a multiple of 16 pixels)."""
    flow: str = "dis"
    """Optic-flow estimator, one of :data:`FLOW_METHODS`."""
    dis_finest_scale: int = 0
    """DIS's finest pyramid level (0: the full resolution; OpenCV's medium preset stops at
    1, half of it)."""
    flow_patch_stride: int = 4
    """DIS's patch stride in pixels for the optic flow (OpenCV's medium preset, which the
    disparity keeps: 3). The flow has the margin to its accuracy target that the
    disparity lacks in the complex room (``docs/images.md`` measures both)."""
    flow_descent_iterations: int = 12
    """DIS's gradient-descent iterations per patch for the optic flow (medium preset: 25)."""
    flow_refinement_iterations: int = 1
    """DIS's variational refinement iterations per level for the optic flow (medium
    preset: 5)."""
    frame_interval: float = 0.125
    """Time between the flow camera's frames in steps (``dt``)."""
    central: bool = True
    """Flow as the central difference of ``prev``, ``left`` and ``next`` (``True``), or the
    forward difference of ``left`` and ``next`` alone."""
    flow_tolerance: float = 0.5
    """Largest disagreement in pixels between the two flows of the central difference,
    ``|F(left -> next) + F(left -> prev)|``, plus ``flow_tolerance_rel`` of their size."""
    flow_tolerance_rel: float = 0.5
    """The relative part of the disagreement allowed (the second-order terms of a turn)."""
    min_texture: float = 1.5
    """Smallest local standard deviation of the intensity, in grey levels (0–255), over the
    matching window, for a pixel to be matched."""
    min_valid: float = 0.5
    """Share of a template pixel's image pixels that must be valid for it to be valid."""

    def __post_init__(self) -> None:
        for name in ("scale", "supersample", "block_size", "dis_finest_scale",
                     "flow_patch_stride", "flow_descent_iterations",
                     "flow_refinement_iterations"):  # fmt: skip
            value = getattr(self, name)
            least = 0 if name in ("dis_finest_scale", "flow_refinement_iterations") else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ConfigError(f"{name}: expected an integer >= {least}, got {value!r}")
        if self.block_size % 2 == 0 or self.block_size < 3:
            raise ConfigError(f"block_size: expected an odd integer >= 3, got {self.block_size}")
        seed = self.texture_seed
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"texture_seed: expected a non-negative integer, got {seed!r}")
        if self.stereo not in STEREO_METHODS:
            raise ConfigError(
                f"stereo: expected one of {list(STEREO_METHODS)}, got {self.stereo!r}"
            )
        if not isinstance(self.central, bool):
            raise ConfigError(f"central: expected true or false, got {self.central!r}")
        if self.flow not in FLOW_METHODS:
            raise ConfigError(f"flow: expected one of {list(FLOW_METHODS)}, got {self.flow!r}")
        for name, low, high, closed in (
            ("sky", 0.0, 1.0, True),
            ("stereo_baseline", 0.0, math.inf, False),
            ("min_depth", 0.0, math.inf, False),
            ("frame_interval", 0.0, 1.0, False),
            ("flow_tolerance", 0.0, math.inf, False),
            ("flow_tolerance_rel", 0.0, math.inf, True),
            ("min_texture", 0.0, math.inf, True),
            ("min_valid", 0.0, 1.0, True),
        ):
            value = getattr(self, name)
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            ok = ok and math.isfinite(value) and low <= value <= high
            if not ok or (not closed and value == low):
                raise ConfigError(f"{name}: expected a finite number in range, got {value!r}")


def stereo_poses(poses: Tensor, baseline: float) -> Tensor:
    """The right camera of eq. 1's rig: each pose moved ``baseline`` cm to its right.

    Shape:
        - poses: ``(B, 3)``; output ``(B, 3)``

    Example:
        >>> stereo_poses(torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64), 10.0).tolist()
        [[10.0, 0.0, 0.0]]
    """
    h = poses[:, 2]
    right = torch.stack([torch.cos(h), -torch.sin(h)], dim=-1)
    return torch.cat([poses[:, :2] + baseline * right, poses[:, 2:3]], dim=-1)


def flow_frame_poses(
    poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor, dt: float, arm: float
) -> tuple[Tensor, Tensor]:
    """The flow camera's poses at ``-dt`` and ``+dt`` steps of the motion ``(v, omega)``.

    A share ``dt`` of the step (:func:`torchnav.kinematics.step_poses` with ``arm``: the
    forward part, then the turn) taken backward and forward from each pose.

    Shape:
        - poses: ``(B, 3)``; forward_speed, yaw_rate: ``(B,)``; outputs ``(B, 3)`` each
    """
    prev = advance(poses, -dt * forward_speed, -dt * yaw_rate, arm)
    nxt = advance(poses, dt * forward_speed, dt * yaw_rate, arm)
    return prev, nxt


def _materials(scene: Scene, params: ImageParams) -> tuple[list[Texture], list[int]]:
    """The scene's textures (material 0 the floor, 1 the walls, then the walls' own) and
    each wall's material."""
    given = dict(getattr(scene, "textures", None) or {})
    floor = given.get("floor", DEFAULT_TEXTURES["floor"])
    walls = given.get("walls", DEFAULT_TEXTURES["walls"])
    textures = [floor, walls]
    wall_material = []
    for k in range(scene.walls.shape[0]):
        own = given.get(f"wall{k}")
        if own is None:
            wall_material.append(1)
        else:
            wall_material.append(len(textures))
            textures.append(own)
    shifted = [replace(t, seed=t.seed + params.texture_seed) for t in textures]
    return shifted, wall_material


class ImageRenderer:
    """Intensity images of one scene and camera (``docs/images.md``).

    Args:
        scene: The scene; its ``textures`` (:mod:`torchnav.textures`) or the defaults.
        camera: The template grid's camera: the images are ``scale`` times its size, with
            its field of view, plane, range and mount height.
        params: :class:`ImageParams` (``scale``, ``supersample``, ``sky``,
            ``texture_seed``).
        native: The C renderer where it builds (``None``) or never (``False``;
            :attr:`native`).

    Attributes:
        image_camera: The camera of the images (``scale`` times the grid).

    Example:
        >>> from torchnav.scene import get_scene
        >>> r = ImageRenderer(get_scene("simple"), Camera(width=10, height=10))
        >>> img = r.render(torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64))
        >>> tuple(img.shape), img.dtype
        ((1, 40, 40), torch.uint8)
    """

    def __init__(
        self,
        scene: Scene,
        camera: Camera,
        params: ImageParams | None = None,
        native: bool | None = None,
    ) -> None:
        self.scene = scene
        self.camera = camera
        self.params = p = params or ImageParams()
        self.image_camera = replace(camera, width=camera.width * p.scale,
                                    height=camera.height * p.scale)  # fmt: skip
        ss = p.supersample
        self.sample_camera = replace(self.image_camera, width=self.image_camera.width * ss,
                                     height=self.image_camera.height * ss)  # fmt: skip
        self.caster = SceneCaster(scene, self.sample_camera, native)
        x, y = self.sample_camera.grid(F64)
        self._x, self._y = x, y
        self._f = self.sample_camera.focal_length
        self._pitch = self.sample_camera.plane_size / self.sample_camera.width
        self._pitch_y = self.sample_camera.plane_size / self.sample_camera.height
        #: A hit at most this high (cm) is on the floor.
        self._floor_tol = 1e-5 * max(1.0, self.camera.mount_height)
        textures, wall_material = _materials(scene, p)
        self.textures = textures
        self.bank = TextureBank(textures)
        self._wall_material = torch.tensor(wall_material or [1], dtype=torch.long)
        w = scene.walls.to(F64)
        self._walls = w
        ex, ez = w[:, 2] - w[:, 0], w[:, 3] - w[:, 1]
        length = torch.hypot(ex, ez)
        self._wall_dir = torch.stack([ex / length, ez / length], dim=-1).to(torch.float32)
        self._wall_start = w[:, :2].to(torch.float32)
        gen = torch.Generator().manual_seed(derive_seed(int(textures[1].seed), "wall offsets"))
        tile_cm = TILE_TEXELS * TEXEL_CM
        self._wall_offset = (torch.rand((max(1, w.shape[0]), 2), generator=gen,
                                        dtype=F64) * tile_cm).to(torch.float32)  # fmt: skip
        geom = wall_geometry(scene)
        self._geometry = geom.to(F64) if geom is not None else None
        # Per-column wall look-up is exact where the caster takes the walls path.
        self._by_column = self._geometry is not None and self.caster.walls_images
        self._shader = self._native_shader() if self._by_column else None

    def _native_shader(self) -> tuple[Any, Any, Any, Any, list[Tensor]] | None:
        """``(ffi, lib, caster, shader, kept)`` of the C renderer of textured images
        (``tn_render_image``), or ``None`` where the caster renders in torch."""
        got = self.caster.image_struct()
        if got is None:
            return None
        ffi, lib, caster = got
        bank = self.bank
        kept = [t.contiguous() for t in (
            self._wall_dir, self._wall_start, self._wall_offset, self._wall_material,
            bank.data.to(torch.float32), bank.offsets, bank.sizes - 1,
        )]  # fmt: skip
        s = ffi.new("tn_shader *")
        for name, t in zip(("wall_dir", "wall_start", "wall_offset"), kept, strict=False):
            setattr(s, name, ffi.cast("const float *", t.data_ptr()))
        s.wall_material = ffi.cast("const int64_t *", kept[3].data_ptr())
        s.texels = ffi.cast("const float *", kept[4].data_ptr())
        s.offsets = ffi.cast("const int64_t *", kept[5].data_ptr())
        s.masks = ffi.cast("const int64_t *", kept[6].data_ptr())
        s.pitch_x, s.pitch_y = self._pitch, self._pitch_y
        s.floor_tol = self._floor_tol
        s.sky = float(self.params.sky)
        s.depth = bank.depth
        s.texel_cm = TEXEL_CM
        return ffi, lib, caster, s, kept

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_shader"] = None  # C structures do not pickle: a copy builds its own
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if self._by_column and self.caster.use_native:
            self._shader = self._native_shader()

    @property
    def native(self) -> bool:
        """Whether the images are shaded in C (``tn_render_image``: a walls scene, native
        code enabled and built), else in torch (:meth:`shade`, the reference)."""
        return self._shader is not None

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the images."""
        return self.image_camera.shape

    def render(self, poses: Tensor) -> Tensor:
        """Grey-level images at trusted ``(B, 3)`` float64 poses: ``(B, H, W)`` uint8."""
        p = poses.to(F64)
        if p.shape[0] == 0:
            return torch.zeros((0, *self.shape), dtype=torch.uint8)
        if self._shader is not None:
            value = self._render_native(p)
        else:
            depth, valid = self.caster.render(p)
            value = self.shade(p, depth, valid)
        ss = self.params.supersample
        if ss > 1:
            value = nnf.avg_pool2d(value.unsqueeze(1), ss).squeeze(1)
        return (value * 255.0).round_().clamp_(0, 255).to(torch.uint8)

    def _render_native(self, p: Tensor) -> Tensor:
        """:meth:`shade` of the caster's depth, both in one C call: ``(B, Hs, Ws)`` float32."""
        assert self._shader is not None
        ffi, lib, caster, shader, _ = self._shader
        p = p.contiguous()
        columns = ffi.new("shade_column[]", self.sample_camera.width)  # per call: reentrant
        shape = (p.shape[0], *self.sample_camera.shape)
        depth = torch.empty(shape, dtype=F64)
        valid = torch.empty(shape, dtype=torch.bool)
        value = torch.empty(shape, dtype=torch.float32)
        lib.tn_render_image(caster, shader, p.shape[0], ffi.cast("double *", p.data_ptr()),
                            ffi.cast("double *", depth.data_ptr()),
                            ffi.cast("uint8_t *", valid.data_ptr()),
                            ffi.cast("float *", value.data_ptr()), columns)  # fmt: skip
        return value

    def shade(self, p: Tensor, depth: Tensor, valid: Tensor) -> Tensor:
        """Intensities ``(B, Hs, Ws)`` float32 of the samples at depth ``(B, Hs, Ws)`` from
        trusted poses ``p`` ``(B, 3)``: textures, sky elsewhere (the reference of the C
        renderer, which shades the same way in ``tn_render_image``).

        A sample at depth ``Z`` lies at ``E + t D``, ``t = Z / f``, on the ray ``D = x R - y U
        + f F`` (camera right ``R``, up ``U``, forward ``F``). Its footprint on a plane of
        normal ``n`` is ``t |R - (n.R / n.D) D|`` per unit of ``x`` and ``t |-U + (n.U / n.D)
        D|`` per unit of ``y`` (the derivatives of ``E + c D / n.D``), times the sample
        pitch; the larger of the two picks the mip level.
        """
        b = depth.shape[0]
        f = self._f
        y = self._y.to(torch.float32)  # [Hs,Ws]
        xs = self._x[0]  # [Ws]
        sin_h = torch.sin(p[:, 2:3])
        cos_h = torch.cos(p[:, 2:3])
        dx = (xs * cos_h + f * sin_h).unsqueeze(1)  # [B,1,Ws]: D's world x (a column's)
        dz = (f * cos_h - xs * sin_h).unsqueeze(1)
        t64 = depth / f
        px = (p[:, 0].view(b, 1, 1) + t64 * dx).to(torch.float32)
        pz = (p[:, 1].view(b, 1, 1) + t64 * dz).to(torch.float32)
        t = t64.to(torch.float32)
        py = self.camera.mount_height - t * y
        floor = valid & (py <= self._floor_tol)
        wall = valid & ~floor
        dx32, dz32 = dx.to(torch.float32), dz.to(torch.float32)
        sin32, cos32 = sin_h.to(torch.float32).unsqueeze(1), cos_h.to(torch.float32).unsqueeze(1)
        index = self._wall_index(p, px, pz, wall)  # [B,1,Ws] or [B,Hs,Ws]
        wd = self._wall_dir[index]  # [..., 2] unit wall direction in the floor plane
        w0 = self._wall_start[index]
        off = self._wall_offset[index]
        # Walls: u along the wall from its start, v the height; floor: u = x, v = z.
        u = torch.where(floor, px, (px - w0[..., 0]) * wd[..., 0]
                        + (pz - w0[..., 1]) * wd[..., 1] + off[..., 0])  # fmt: skip
        v = torch.where(floor, pz, py + off[..., 1])
        # Walls: n = (-wd_z, 0, wd_x), n.U = 0, so the y footprint is t and the x one
        # t |R - (n.R / n.D) D|, n.D = x n.R + f n.F, a column's value.
        n_r = -wd[..., 1] * cos32 - wd[..., 0] * sin32
        n_f = -wd[..., 1] * sin32 + wd[..., 0] * cos32
        xs32 = xs.to(torch.float32)
        n_d = xs32 * n_r + f * n_f
        rx = n_r / torch.where(n_d.abs() > 1e-9, n_d, 1e-9)
        g_wall = torch.sqrt((cos32 - rx * dx32) ** 2 + (rx * y) ** 2 + (sin32 + rx * dz32) ** 2)
        # Floor: n = U, n.R = 0 (x footprint t), n.D = -y, y footprint t |-U - D / y|.
        ry = -1.0 / torch.where(y.abs() > 1e-9, y, 1e-9)
        g_floor = torch.sqrt((ry * dx32) ** 2 + (1.0 + ry * y) ** 2 + (ry * dz32) ** 2)
        fp_wall = t * torch.maximum(g_wall * self._pitch, torch.full_like(g_wall, self._pitch_y))
        fp_floor = t * torch.maximum(torch.full_like(g_floor, self._pitch), g_floor * self._pitch_y)
        footprint = torch.where(floor, fp_floor, fp_wall)
        material = torch.where(floor, 0, self._wall_material[index])
        values = self.bank.sample(material, u, v, footprint)
        return torch.where(floor | wall, values, float(self.params.sky))

    def _wall_index(self, p: Tensor, px: Tensor, pz: Tensor, wall: Tensor) -> Tensor:
        """The wall of each sample: the nearest wall of its column where the caster takes
        the walls path (``(B, 1, Ws)``), else the wall segment nearest to the hit point
        (``(B, Hs, Ws)``)."""
        b, hs, ws = px.shape
        nw = self._walls.shape[0]
        if nw == 0 or not bool(wall.any()):
            return torch.zeros((b, 1, ws), dtype=torch.long)
        if self._by_column:
            assert self._geometry is not None
            xs = self._x[0]
            sin_h = torch.sin(p[:, 2:3])
            cos_h = torch.cos(p[:, 2:3])
            cdx = xs * cos_h + self._f * sin_h  # [B,Ws]
            cdz = self._f * cos_h - xs * sin_h
            hits = segment_hits(p[:, 0:1], p[:, 1:2], cdx, cdz, self._geometry)  # [B,Ws,W]
            return hits.argmin(dim=-1).unsqueeze(1)  # [B,1,Ws]
        # General scenes: the wall segment nearest to each hit point (in the floor plane).
        w = self._walls
        a = w[:, :2]
        e = w[:, 2:] - a
        ee = (e * e).sum(-1).clamp(min=1e-300)
        pts = torch.stack([px.reshape(-1), pz.reshape(-1)], dim=-1).to(F64)
        out = torch.zeros(pts.shape[0], dtype=torch.long)
        step = max(1, (1 << 22) // nw)
        for s in range(0, pts.shape[0], step):
            q = pts[s : s + step, None, :] - a  # [P,W,2]
            tt = ((q * e).sum(-1) / ee).clamp(0, 1)
            d = ((q - tt[..., None] * e) ** 2).sum(-1)
            out[s : s + step] = d.argmin(dim=-1)
        return out.view(b, hs, ws)


def _num_disparities(params: ImageParams, width: int, f_px: float) -> int:
    """The disparity range in pixels: ``f stereo_baseline / min_depth`` rounded up to a
    multiple of 16, at least 16."""
    px = f_px * params.stereo_baseline / params.min_depth
    return max(16, 16 * math.ceil(px / 16))


def _textured(cv2: Any, image: np.ndarray, window: int, min_std: float) -> np.ndarray:
    """Pixels whose ``window x window`` neighbourhood has a standard deviation of at least
    ``min_std`` grey levels."""
    img = image.astype(np.float32)
    mean = cv2.blur(img, (window, window), borderType=cv2.BORDER_REFLECT)
    sq = cv2.blur(img * img, (window, window), borderType=cv2.BORDER_REFLECT)
    return np.sqrt(np.maximum(sq - mean * mean, 0.0)) >= min_std


def estimate_disparity(
    left: np.ndarray, right: np.ndarray, params: ImageParams, f_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Disparity of a rectified pair, in pixels, with OpenCV's matcher (``docs/images.md``).

    Both images are padded on the left by the search range, so that the matcher returns
    disparities over the whole left image (OpenCV leaves the first ``numDisparities``
    columns unmatched); the padding is cut away again. Invalid: OpenCV's markers (its
    uniqueness and left-right checks, speckles), non-positive disparities and pixels
    without texture.

    Args:
        left: ``(H, W)`` uint8, the reference camera.
        right: ``(H, W)`` uint8, the camera ``b`` to its right.
        params: The matcher's settings.
        f_px: The focal length in pixels (for the disparity range, ``min_depth``).

    Returns:
        ``(disparity, valid)``: ``(H, W)`` float32 pixels (0 where invalid), bool.

    Raises:
        ExtraMissingError: without OpenCV.
    """
    cv2 = _cv2()
    if params.stereo == "dis":
        return _dis_disparity(cv2, left, right, params)
    w = left.shape[1]
    nd = _num_disparities(params, w, f_px)
    bs = params.block_size
    pad = ((0, 0), (nd, 0))
    lp = np.ascontiguousarray(np.pad(left, pad, mode="edge"))
    rp = np.ascontiguousarray(np.pad(right, pad, mode="edge"))
    if params.stereo == "sgbm":
        matcher = cv2.StereoSGBM_create(
            minDisparity=0, numDisparities=nd, blockSize=bs, P1=8 * bs * bs, P2=32 * bs * bs,
            disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=50, speckleRange=2,
            preFilterCap=31, mode=cv2.STEREO_SGBM_MODE_SGBM,
        )  # fmt: skip
    else:
        matcher = cv2.StereoBM_create(numDisparities=nd, blockSize=max(5, bs))
        matcher.setUniquenessRatio(10)
        matcher.setSpeckleWindowSize(50)
        matcher.setSpeckleRange(2)
        matcher.setDisp12MaxDiff(1)
    raw = matcher.compute(lp, rp)[:, nd:]
    disp = raw.astype(np.float32) / 16.0
    valid = (raw > 0) & _textured(cv2, left, bs, params.min_texture)
    return np.where(valid, disp, 0.0).astype(np.float32), valid


def _dis_disparity(
    cv2: Any, left: np.ndarray, right: np.ndarray, params: ImageParams
) -> tuple[np.ndarray, np.ndarray]:
    """Disparity as DIS's flow from the left image to the right one, ``d = -flow_x``; valid
    where the flow keeps to the row (``|flow_y| <= 0.5`` pixel: the pair is rectified),
    ``d > 0``, the match lies inside the right image and the left pixel has texture."""
    flow = _flow_px(cv2, left, right, params)
    d = -flow[..., 0]
    w = left.shape[1]
    cols = np.arange(w, dtype=np.float32)[None, :]
    valid = (np.abs(flow[..., 1]) <= 0.5) & (d > 0) & (cols - d >= 0)
    valid &= _textured(cv2, left, params.block_size, params.min_texture)
    return np.where(valid, d, 0.0).astype(np.float32), valid


def _flow_px(
    cv2: Any, a: np.ndarray, b: np.ndarray, params: ImageParams, motion: bool = False
) -> np.ndarray:
    """Dense flow ``(H, W, 2)`` float32 pixels with ``a(p) = b(p + flow(p))``: DIS of
    OpenCV's medium preset from ``dis_finest_scale``, for the optic flow (``motion``) with
    the ``flow_*`` patch stride and iterations (or Farneback's where ``flow`` says so)."""
    if params.flow == "dis" or not motion:
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        dis.setFinestScale(params.dis_finest_scale)
        if motion:
            dis.setPatchStride(params.flow_patch_stride)
            dis.setGradientDescentIterations(params.flow_descent_iterations)
            dis.setVariationalRefinementIterations(params.flow_refinement_iterations)
        return dis.calc(a, b, None)
    return cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 5, 15, 3, 5, 1.1, 0)


def estimate_flow(
    frame: np.ndarray,
    nxt: np.ndarray,
    prev: np.ndarray | None,
    params: ImageParams,
    window: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Optic flow at ``frame``'s pixels, in pixels per frame interval (``docs/images.md``).

    With ``prev`` it is the central difference ``(F(frame -> next) - F(frame -> prev)) / 2``,
    invalid where ``|F(frame -> next) + F(frame -> prev)|`` exceeds ``flow_tolerance +
    flow_tolerance_rel |F(frame -> next) - F(frame -> prev)| / 2``; without it the forward
    flow ``F(frame -> next)``. Invalid too: pixels whose flow leaves the image and pixels
    without texture.

    Returns:
        ``(flow, valid)``: ``(2, H, W)`` float32 pixels (0 where invalid), ``(H, W)`` bool.

    Raises:
        ExtraMissingError: without OpenCV.
    """
    cv2 = _cv2()
    h, w = frame.shape
    fwd = _flow_px(cv2, frame, nxt, params, motion=True)
    if prev is not None:
        bwd = _flow_px(cv2, frame, prev, params, motion=True)
        flow = 0.5 * (fwd - bwd)
        gap = np.hypot(fwd[..., 0] + bwd[..., 0], fwd[..., 1] + bwd[..., 1])
        size = np.hypot(flow[..., 0], flow[..., 1])
        valid = gap <= params.flow_tolerance + params.flow_tolerance_rel * size
        ends = [fwd, bwd]
    else:
        flow = fwd
        valid = np.ones((h, w), dtype=bool)
        ends = [fwd]
    cols = np.arange(w, dtype=np.float32)[None, :]
    rows = np.arange(h, dtype=np.float32)[:, None]
    for f in ends:
        tx = cols + f[..., 0]
        ty = rows + f[..., 1]
        valid &= (tx >= 0) & (tx <= w - 1) & (ty >= 0) & (ty <= h - 1)
    valid &= _textured(cv2, frame, window or params.block_size, params.min_texture)
    out = np.where(valid[..., None], flow, 0.0).astype(np.float32)
    return np.ascontiguousarray(out.transpose(2, 0, 1)), valid


def pool_valid(
    values: Tensor, valid: Tensor, factor: int, min_valid: float
) -> tuple[Tensor, Tensor]:
    """Average ``values`` over ``factor x factor`` blocks, valid pixels only.

    A block is valid where at least ``min_valid`` of its pixels are (and at least one);
    its value is then the mean of its valid pixels, else 0.

    Shape:
        - values: ``(B, C, H, W)``; valid: ``(B, H, W)`` bool
        - outputs: ``(B, C, H / factor, W / factor)``, ``(B, H / factor, W / factor)``

    Example:
        >>> v = torch.arange(16.0).reshape(1, 1, 4, 4)
        >>> ok = torch.ones(1, 4, 4, dtype=torch.bool); ok[0, 0, 0] = False
        >>> out, good = pool_valid(v, ok, 2, 0.5)
        >>> out[0, 0].round(decimals=3).tolist(), good[0].tolist()
        ([[3.333, 4.5], [10.5, 12.5]], [[True, True], [True, True]])
    """
    w = valid.to(values.dtype).unsqueeze(1)
    count = nnf.avg_pool2d(w, factor)
    total = nnf.avg_pool2d(values * w, factor)
    good = (count >= min_valid - 1e-9) & (count > 0)
    mean = torch.where(good, total / torch.where(good, count, 1.0), 0.0)
    return mean, good.squeeze(1)


def _to_cm(values: Tensor, camera: Camera) -> Tensor:
    """Pixels of ``camera``'s images to image-plane cm: ``plane_size / W`` per pixel (``x``),
    ``plane_size / H`` (``y``)."""
    return values * (camera.plane_size / camera.width)


class _ImageSensor:
    """What both image sensors share: the renderer, the grid and the chunked estimate.

    Args:
        scene: The scene (and its textures); ``None`` for a sensor that only measures
            images it is given (:meth:`maps_from_images`).
        camera, directions_deg: The template grid's camera and the visual directions.
        params: The template parameters (default: those of the sensor's model).
        images: :class:`ImageParams`.
        backend: The template model's backend of ``sensor(...)`` (:mod:`layers.backends`).
        renderer: An :class:`ImageRenderer` of the same scene, camera and ``images`` to share
            (``None``: the sensor builds its own).

    Raises:
        ExtraMissingError: without OpenCV (the extra ``images``).
    """

    params_type: Any

    def __init__(
        self, scene: Scene | None, camera: Camera, directions_deg: Sequence[float],
        params: Any = None, images: ImageParams | None = None, *,
        backend: str = "auto", renderer: ImageRenderer | None = None,
    ) -> None:  # fmt: skip
        _cv2()  # fail now, with the extra's name, rather than at the first step
        self.scene = scene
        self.camera = camera
        self.images = p = images or ImageParams()
        self.backend = backend
        self.directions_deg = tuple(float(d) for d in directions_deg)
        native = None if backend in ("auto", "native") else False
        # Without a scene the sensor measures images it is given (maps_from_images).
        if renderer is None and scene is not None:
            renderer = ImageRenderer(scene, camera, p, native)
        self._renderer = renderer
        self.image_camera = replace(camera, width=camera.width * p.scale,
                                    height=camera.height * p.scale)  # fmt: skip
        self.params = params or self.params_type()
        _refuse_calibration(self.params)
        self.module = self._module(*camera.grid(F64))

    def _module(self, x: Tensor, y: Tensor) -> Any:
        raise NotImplementedError

    @property
    def renderer(self) -> ImageRenderer:
        """The :class:`ImageRenderer` of the sensor's scene."""
        if self._renderer is None:
            raise InputError("scene: this sensor was built without a scene; it cannot render")
        return self._renderer

    def _pool(self, values: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
        return pool_valid(values, valid, self.images.scale, self.images.min_valid)

    def render_frames(self, frames: dict[str, Tensor]) -> dict[str, Tensor]:
        """The images of the cameras at the poses ``frames`` (name -> ``(B, 3)``), all in one
        call of the renderer: name -> ``(B, H, W)`` uint8."""
        names = list(frames)
        images = self.renderer.render(torch.cat([frames[k] for k in names]))
        if images.shape[0] == 0:
            return dict.fromkeys(names, images)
        return dict(zip(names, images.split(images.shape[0] // len(names)), strict=True))


def _refuse_calibration(params: StereoParams | FlowParams) -> None:
    """Raise :class:`InputError` for a calibrated cue: the calibrations are steps of the
    analytic sensors (:mod:`layers.calibration`), which the image sensors do not take."""
    if params.calibration == "none":
        return
    if isinstance(params, StereoParams):
        cue, what = "stereo", "levels the analytic stereo sensor's disparity only"
    else:
        cue, what = "flow", "calibrates the analytic flow sensor's height only"
    raise InputError(f"{cue}.calibration: {params.calibration!r} {what}; the image sensors "
                     "need 'none'")  # fmt: skip


class StereoImageSensor(_ImageSensor):
    """Disparity matched in rendered images, then :class:`layers.StereoPerception`.

    The sensor's camera and one ``stereo_baseline`` cm to its right render their images
    (:class:`ImageRenderer`); the disparity at the sensor camera's pixels
    (:func:`estimate_disparity`), in image-plane cm and scaled to eq. 1's baseline
    (``params.baseline / stereo_baseline``), is pooled onto the template grid
    (:func:`pool_valid`) and read by the same template model as
    :class:`torchnav.sensors.StereoSensor`'s.

    Args: those of every image sensor, ``params`` a :class:`layers.StereoParams` (its
    ``baseline`` is eq. 1's).
    """

    params_type = StereoParams

    def _module(self, x: Tensor, y: Tensor) -> StereoPerception:
        f = self.camera.focal_length
        return StereoPerception(x, y, f, self.params, directions_deg=self.directions_deg)

    def frame_poses(self, poses: Tensor) -> dict[str, Tensor]:
        """The rig's cameras at trusted poses: ``left`` (the sensor's camera) and ``right``
        (``stereo_baseline`` cm to its right), each ``(B, 3)``."""
        return {"left": poses, "right": stereo_poses(poses, self.images.stereo_baseline)}

    def render(self, poses: Tensor) -> dict[str, Tensor]:
        """The rig's images at trusted poses (:meth:`frame_poses`), each ``(B, H, W)``
        uint8."""
        return self.render_frames(self.frame_poses(poses))

    def maps(self, poses: Tensor) -> tuple[Tensor, Tensor]:
        """Disparity on the template grid in cm, and its validity, at trusted poses.

        Shape:
            - poses: ``(B, 3)``; outputs ``(B, H, W)`` float64 and bool (the grid's shape)
        """
        return self.maps_from_images(self.render(poses))

    def maps_from_images(self, images: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """:meth:`maps` of the images :meth:`render` gives (or read from files)."""
        left, right = images["left"].numpy(), images["right"].numpy()
        cam = self.image_camera
        f_px = cam.focal_length * cam.width / cam.plane_size
        disp, valid = [], []
        for k in range(left.shape[0]):
            d, ok = estimate_disparity(left[k], right[k], self.images, f_px)
            disp.append(torch.from_numpy(d))
            valid.append(torch.from_numpy(ok))
        # eq. 1's disparity for the templates' baseline: the rig's, scaled
        gain = self.params.baseline / self.images.stereo_baseline
        d_cm = _to_cm(torch.stack(disp).to(F64), cam).unsqueeze(1) * gain
        pooled, good = self._pool(d_cm, torch.stack(valid))
        return pooled.squeeze(1), good

    def __call__(
        self, poses: Tensor, forward_speed: Tensor | None = None, yaw_rate: Tensor | None = None
    ) -> Tensor:
        """Distances ``(N, L)`` in cm at poses ``(N, 3)`` (the speeds are not used)."""
        p = _trusted_poses(poses)
        disp, valid = self.maps(p)
        return self.module.distances(disp, valid, backend=self.backend)

    def read(self, poses: Tensor, forward_speed: Tensor | None = None,
             yaw_rate: Tensor | None = None) -> Any:  # fmt: skip
        """The reference pipeline's whole :class:`layers.StereoResult` at ``poses``."""
        disp, valid = self.maps(check_poses(poses).to(F64))
        return self.module(disp, valid)


class FlowImageSensor(_ImageSensor):
    """Optic flow measured in rendered frames, then :class:`layers.FlowPerception`.

    The sensor's camera renders three frames, ``dt = frame_interval`` steps of the motion
    ``(v, omega)`` before, at and after each pose, on eq. 3's arm ``a`` (``params.offset``;
    :func:`flow_frame_poses`); the central difference of the measured flows
    (:func:`estimate_flow`), in image-plane cm per step, is pooled onto the template grid
    and read by the same template model as :class:`torchnav.sensors.FlowSensor`'s (without
    its shortcut for analytic flow).

    Args: those of every image sensor, ``params`` a :class:`layers.FlowParams`.
    """

    params_type = FlowParams

    def _module(self, x: Tensor, y: Tensor) -> FlowPerception:
        return FlowPerception(
            x, y, self.camera.focal_length, self.params, hcam=self.camera.mount_height,
            directions_deg=self.directions_deg,
        )  # fmt: skip

    def frame_poses(
        self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor
    ) -> dict[str, Tensor]:
        """The camera's poses ``left`` (the poses), ``next`` and (``central``) ``prev``
        (:func:`flow_frame_poses`), each ``(B, 3)``."""
        prev, nxt = flow_frame_poses(poses, forward_speed, yaw_rate,
                                     self.images.frame_interval, self.params.offset)  # fmt: skip
        out = {"left": poses, "next": nxt}
        if self.images.central:
            out["prev"] = prev
        return out

    def render(self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor) -> dict[str, Tensor]:
        """The frames at :meth:`frame_poses`, each ``(B, H, W)`` uint8."""
        return self.render_frames(self.frame_poses(poses, forward_speed, yaw_rate))

    def maps(self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor) -> tuple[Tensor, Tensor]:
        """Flow per step on the template grid in image-plane cm, and its validity.

        Shape:
            - poses: ``(B, 3)``; forward_speed, yaw_rate: ``(B,)``
            - outputs ``(B, 2, H, W)`` float64 and ``(B, H, W)`` bool
        """
        return self.maps_from_images(self.render(poses, forward_speed, yaw_rate),
                                     self.images.frame_interval)  # fmt: skip

    def maps_from_images(self, images: dict[str, Tensor], dt: float) -> tuple[Tensor, Tensor]:
        """:meth:`maps` of frames ``dt`` steps apart (``prev`` optional: then the forward
        difference ``F(left -> next) / dt``)."""
        frame, nxt = images["left"].numpy(), images["next"].numpy()
        prev = images["prev"].numpy() if "prev" in images else None
        flows, valid = [], []
        for k in range(frame.shape[0]):
            fl, ok = estimate_flow(frame[k], nxt[k], None if prev is None else prev[k],
                                   self.images)  # fmt: skip
            flows.append(torch.from_numpy(fl))
            valid.append(torch.from_numpy(ok))
        f_cm = _to_cm(torch.stack(flows).to(F64), self.image_camera) / dt
        return self._pool(f_cm, torch.stack(valid))

    def __call__(self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor) -> Tensor:
        """Distances ``(N, L)`` in cm at poses ``(N, 3)`` after the motion ``(v, omega)``."""
        p = _trusted_poses(poses)
        n = p.shape[0]
        vz = _speeds(forward_speed, n, "forward_speed")
        om = _speeds(yaw_rate, n, "yaw_rate")
        flow, valid = self.maps(p, vz, om)
        return self.module.distances(flow, valid, backend=self.backend)

    def read(self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor) -> FlowResult:
        """The reference pipeline's whole :class:`layers.FlowResult` at ``poses``."""
        p = check_poses(poses).to(F64)
        n = p.shape[0]
        flow, valid = self.maps(p, _speeds(forward_speed, n, "forward_speed"),
                                _speeds(yaw_rate, n, "yaw_rate"))  # fmt: skip
        return self.module(flow, valid)


class FusedImageSensor:
    """:class:`StereoImageSensor` and :class:`FlowImageSensor` at once, their distances fused
    per direction by :func:`torchnav.fusion.fuse` (the ``fused-image`` sensor).

    The rule is :data:`torchnav.fusion.DEFAULT_RULE`, as for the analytic ``fused`` sensor:
    each reading weighed by the variance its pipeline measures from the matchers' maps
    (:mod:`layers.reliability`, from the images alone: no eq. R5, as for a folder of images,
    ``torchnav estimate --images``, which carries no motion; a rule of fixed weights has no
    known matcher error here, the image matchers' errors being measured in
    ``docs/images.md``, not modelled). Each cue measures its own frames (the stereo rig's
    and the flow camera's), rendered in one call, the sensor's camera (``left``, in both)
    once.

    Args: those of every image sensor, ``stereo`` and ``flow`` the two cues' ``params``,
    ``backend`` both models'. Raises :class:`ExtraMissingError` without OpenCV.
    """

    def __init__(
        self, scene: Scene | None, camera: Camera, directions_deg: Sequence[float],
        stereo: StereoParams | None = None, flow: FlowParams | None = None,
        images: ImageParams | None = None, *, backend: str = "auto",
    ) -> None:  # fmt: skip
        self.stereo = StereoImageSensor(scene, camera, directions_deg, stereo, images,
                                        backend=backend)  # fmt: skip
        self.flow = FlowImageSensor(scene, camera, directions_deg, flow, images, backend=backend,
                                    renderer=self.stereo._renderer)  # fmt: skip
        self.rule = DEFAULT_RULE

    def estimate(
        self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor, backend: str
    ) -> tuple[Tensor, Tensor]:
        """Fused ``(distances, confidences)``, each ``(N, L)``, on ``backend``."""
        p = _trusted_poses(poses)
        n = p.shape[0]
        vz = _speeds(forward_speed, n, "forward_speed")
        om = _speeds(yaw_rate, n, "yaw_rate")
        frames = {**self.stereo.frame_poses(p), **self.flow.frame_poses(p, vz, om)}
        images = self.stereo.render_frames(frames)
        measured = self.rule in MEASURED_RULES
        kw = {"backend": backend, "confidence": True, "variance": measured}
        ds, cs, *vs = self.stereo.module.distances(*self.stereo.maps_from_images(images), **kw)
        dt = self.flow.images.frame_interval
        df, cf, *vf = self.flow.module.distances(*self.flow.maps_from_images(images, dt), **kw)
        return self.fuse(ds, cs, df, cf, (vs[0], vf[0]) if measured else None)

    def fuse(
        self, stereo: Tensor, cs: Tensor, flow: Tensor, cf: Tensor,
        measured: tuple[Tensor, Tensor] | None = None,
    ) -> tuple[Tensor, Tensor]:  # fmt: skip
        """:func:`torchnav.fusion.fuse` by :attr:`rule` of the two cues' distances and
        confidences ``(N, L)``, each cue weighted by the tuning width of its own parameter
        object, or by its ``measured`` variances (:data:`torchnav.fusion.MEASURED_RULES`)."""
        return fuse(stereo, cs, flow, cf, self.rule, stereo_params=self.stereo.params,
                    flow_params=self.flow.params, measured=measured)  # fmt: skip

    def __call__(self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor) -> Tensor:
        """Fused distances ``(N, L)`` in cm at poses ``(N, 3)`` after the motion."""
        return self.estimate(poses, forward_speed, yaw_rate, self.stereo.backend)[0]


def _trusted_poses(poses: object) -> Tensor:
    if not enabled() and isinstance(poses, Tensor):
        return poses
    return check_poses(poses).to(F64)


def _speeds(value: object, n: int, name: str) -> Tensor:
    if not enabled() and isinstance(value, Tensor):
        return value
    t = as_tensor(name, value, dtype=F64).reshape(-1)
    check_shape(name, t, (n,))
    if not bool(torch.isfinite(t).all()):
        raise InputError(f"{name}: expected {n} finite numbers, got NaN or inf")
    return t


#: The template grid's side that :func:`read_image_set` pools onto (Table 1's 50).
GRID = 50

_CALIBRATION_KEYS = ("width", "height", "focal_length_px", "baseline_cm", "mount_height_cm",
                     "frame_interval", "motion")  # fmt: skip


@dataclass(frozen=True)
class Calibration:
    """A camera's calibration for :func:`estimate_image_set` (``camera.toml``).

    Attributes:
        width: Image width in pixels.
        height: Image height in pixels.
        focal_length_px: Focal length in pixels.
        baseline_cm: Distance of ``right.png``'s camera to the right of ``left.png``'s, cm.
        mount_height_cm: Height of the camera above the floor, cm.
        frame_interval: Time between ``prev.png``, ``left.png`` and ``next.png`` in steps
            (the templates' frames).
        v_cm: The motion's forward speed in cm per step (a record: the templates estimate
            it).
        omega_deg: The motion's yaw rate in deg per step, ``> 0`` turning right (a
            record).
    """

    width: int
    height: int
    focal_length_px: float
    baseline_cm: float
    mount_height_cm: float
    frame_interval: float
    v_cm: float = 0.0
    omega_deg: float = 0.0

    def to_toml(self) -> str:
        """The ``camera.toml`` text (numbers written to the bit: ``repr``)."""
        return (
            "# Calibration of the images in this folder (torchnav estimate --images)\n"
            f"width = {self.width}  # pixels\n"
            f"height = {self.height}  # pixels\n"
            f"focal_length_px = {self.focal_length_px!r}\n"
            f"baseline_cm = {self.baseline_cm!r}  # right.png's camera, right of left.png's\n"
            f"mount_height_cm = {self.mount_height_cm!r}  # above the floor\n"
            f"frame_interval = {self.frame_interval!r}  # steps between prev, left, next\n"
            "\n[motion]  # of the step the frames sample (a record)\n"
            f"v_cm = {self.v_cm!r}  # forward, cm per step\n"
            f"omega_deg = {self.omega_deg!r}  # yaw, deg per step, > 0 turns right\n"
        )

    @classmethod
    def from_toml(cls, text: str, source: str = "camera.toml") -> Calibration:
        """Parse ``camera.toml``; :class:`ImageError` naming ``source`` and the key."""
        data = load_toml_table(text, source, _CALIBRATION_KEYS, ImageError)
        values: dict[str, Any] = {}
        for key in ("width", "height"):
            v = data.get(key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 3:
                raise ImageError(f"{source}: '{key}' must be an integer number of pixels >= 3, "
                                 f"got {v!r}")  # fmt: skip
            values[key] = v
        for key in ("focal_length_px", "baseline_cm", "mount_height_cm", "frame_interval"):
            values[key] = _positive_number(source, key, data.get(key))
        motion = data.get("motion", {})
        if not isinstance(motion, dict):
            raise ImageError(f"{source}: 'motion' must be a table of v_cm, omega_deg, got "
                             f"{motion!r}")  # fmt: skip
        bad = sorted(set(motion) - {"v_cm", "omega_deg"})
        if bad:
            raise ImageError(f"{source}: unknown key 'motion.{bad[0]}'; expected v_cm, omega_deg")
        for key in ("v_cm", "omega_deg"):
            v = motion.get(key, 0.0)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ImageError(f"{source}: 'motion.{key}' must be a finite number, got {v!r}")
            values[key] = float(v)
        return cls(**values)

    def template_camera(self, source: str = "camera.toml") -> tuple[Camera, int]:
        """The template grid's camera (:data:`GRID` x :data:`GRID`, this field of view and
        mount height) and the image pixels per grid pixel.

        Raises:
            ImageError: for images that are not square with a side that is a multiple of
                :data:`GRID`.
        """
        if self.width != self.height or self.width % GRID:
            raise ImageError(
                f"{source}: the images are {self.width} x {self.height} pixels; expected "
                f"square images whose side is a multiple of {GRID} (the template grid)"
            )
        fov = 2.0 * math.degrees(math.atan(0.5 * self.width / self.focal_length_px))
        camera = Camera(fov_deg=fov, width=GRID, height=GRID, mount_height=self.mount_height_cm)
        return camera, self.width // GRID


def _positive_number(source: str, key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ImageError(f"{source}: '{key}' must be a finite positive number, got {value!r}")
    if value <= 0:
        raise ImageError(f"{source}: '{key}' must be a finite positive number, got {value!r}")
    return float(value)


class ImageSet(NamedTuple):
    """Images with their calibration.

    Attributes:
        images: File name (:data:`IMAGE_FILES`) -> ``(H, W)`` uint8 grey levels.
        calibration: Their :class:`Calibration`.
    """

    images: dict[str, np.ndarray]
    calibration: Calibration


def render_image_set(
    scene: Scene,
    pose: Tensor,
    forward_speed: float,
    yaw_rate: float,
    camera: Camera | None = None,
    stereo: StereoParams | None = None,
    flow: FlowParams | None = None,
    images: ImageParams | None = None,
) -> ImageSet:
    """The images of both image sensors at one pose ``(1, 3)`` (``x, z`` cm, heading rad)
    after the motion ``(v cm/step, omega rad/step)``: ``left.png``, ``right.png``,
    ``prev.png``, ``next.png`` (:meth:`StereoImageSensor.render`,
    :meth:`FlowImageSensor.render`; OpenCV is not needed) and their calibration.
    """
    camera = camera or Camera()
    stereo = stereo or StereoParams()
    flow = flow or FlowParams()
    prm = images or ImageParams()
    p = check_poses(pose).to(F64)
    renderer = ImageRenderer(scene, camera, prm)
    v = torch.tensor([float(forward_speed)], dtype=F64)
    om = torch.tensor([float(yaw_rate)], dtype=F64)
    prev, nxt = flow_frame_poses(p, v, om, prm.frame_interval, flow.offset)
    poses = {"left.png": p, "right.png": stereo_poses(p, prm.stereo_baseline),
             "prev.png": prev, "next.png": nxt}  # fmt: skip
    if not prm.central:
        del poses["prev.png"]
    out = {name: renderer.render(q)[0].numpy() for name, q in poses.items()}
    cam = renderer.image_camera
    cal = Calibration(
        width=cam.width, height=cam.height,
        focal_length_px=cam.focal_length * cam.width / cam.plane_size,
        baseline_cm=prm.stereo_baseline, mount_height_cm=cam.mount_height,
        frame_interval=prm.frame_interval, v_cm=float(forward_speed),
        omega_deg=math.degrees(float(yaw_rate)),
    )  # fmt: skip
    return ImageSet(out, cal)


def png_bytes(image: np.ndarray) -> bytes:
    """An ``(H, W)`` uint8 image as 8-bit grey PNG bytes (Pillow; the same image, the same
    bytes)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image), mode="L").save(buf, format="PNG")
    return buf.getvalue()


def write_image_set(folder: str | Path, image_set: ImageSet) -> list[Path]:
    """Write the images and ``camera.toml`` into ``folder``, all or none
    (:func:`torchnav.io.atomic_write_many`); the folder is created if missing (its parent
    must exist) and removed again if nothing could be written.

    Returns:
        The paths written.

    Raises:
        torchnav.io.OutputError: a file cannot be written (naming it).
    """
    from torchnav.io import atomic_write_many

    out = Path(folder)
    created = not out.exists()
    out.mkdir(exist_ok=True)
    items: list[tuple[str | Path, bytes]] = [
        (out / name, png_bytes(img)) for name, img in image_set.images.items()
    ]
    items.append((out / "camera.toml", image_set.calibration.to_toml().encode()))
    try:
        atomic_write_many(items)
    finally:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
    return [Path(p) for p, _ in items]


def _read_png(path: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    if not path.exists():
        raise ImageError(f"{path}: no such file")
    if not path.is_file():
        raise ImageError(f"{path}: not a regular file")
    try:
        with Image.open(path) as img:
            if img.format != "PNG":
                raise ImageError(f"{path}: not a PNG image (it is {img.format})")
            if img.mode not in ("L", "LA", "RGB", "RGBA", "P"):
                raise ImageError(
                    f"{path}: image mode {img.mode!r}; expected an 8-bit grey or colour PNG"
                )
            return np.asarray(img.convert("L"), dtype=np.uint8).copy()
    except UnidentifiedImageError:
        raise ImageError(f"{path}: not a PNG image (cannot be decoded)") from None
    except OSError as err:
        raise ImageError(f"{path}: cannot read the image ({err})") from None


def read_image_set(folder: str | Path, names: Sequence[str] = IMAGE_FILES) -> ImageSet:
    """Read ``camera.toml`` and the images ``names`` of ``folder`` (missing optional files,
    ``prev.png``, are left out where not in ``names``).

    Raises:
        ImageError: one sentence naming the file: a folder or file that is missing or
            unreadable, a bad calibration, or an image whose size is not the calibration's.
    """
    root = Path(folder)
    if not root.is_dir():
        raise ImageError(f"{root}: no such folder")
    cal_path = root / "camera.toml"
    if not cal_path.is_file():
        raise ImageError(f"{cal_path}: no such file (the images' calibration)")
    try:
        text = cal_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ImageError(f"{cal_path}: cannot read the file ({err})") from None
    cal = Calibration.from_toml(text, str(cal_path))
    out: dict[str, np.ndarray] = {}
    for name in names:
        img = _read_png(root / name)
        if img.shape != (cal.height, cal.width):
            raise ImageError(
                f"{root / name}: {img.shape[1]} x {img.shape[0]} pixels; expected "
                f"{cal.width} x {cal.height} as {cal_path} says"
            )
        out[name] = img
    cal.template_camera(str(cal_path))
    return ImageSet(out, cal)


def estimate_image_set(
    folder: str | Path,
    sensors: Sequence[str] = ("stereo", "flow"),
    stereo: StereoParams | None = None,
    flow: FlowParams | None = None,
    images: ImageParams | None = None,
    directions_deg: Sequence[float] = DIRECTIONS_DEG,
) -> dict[str, Any]:
    """Distances from a folder of images: stereo from ``left.png`` and ``right.png``, flow
    from ``left.png`` and ``next.png`` (and ``prev.png`` where present: the central
    difference), with ``camera.toml``'s calibration, by the reference pipelines.

    The stereo disparity is scaled from the file's baseline to eq. 1's
    (``stereo.baseline``), the flow from the frame interval to one step. The images are
    pooled onto a :data:`GRID` x :data:`GRID` template grid of the calibration's field of
    view.

    Returns:
        ``directions_deg``, ``calibration`` (its fields) and, as asked for, ``stereo:
        {distances, confidence, variance}`` and ``flow: {distances, confidence, variance,
        omega_deg, v, v_trans}`` (cm, log range squared, cm/step, deg/step; the flow's
        variance without eq. R5, the motion being unknown), as
        :func:`torchnav.sensors.estimate_poses`.

    Raises:
        ImageError: bad files (:func:`read_image_set`).
        ExtraMissingError: without OpenCV.
    """
    root = Path(folder)
    need = ["left.png"]
    if "stereo" in sensors:
        need.append("right.png")
    if "flow" in sensors:
        need.append("next.png")
        if (root / "prev.png").exists():
            need.append("prev.png")
    found = read_image_set(root, need)
    cal = found.calibration
    camera, scale = cal.template_camera(str(root / "camera.toml"))
    prm = replace(images or ImageParams(), scale=scale, stereo_baseline=cal.baseline_cm,
                  frame_interval=cal.frame_interval)  # fmt: skip
    tensors = {k[:-4]: torch.from_numpy(v)[None] for k, v in found.images.items()}
    out: dict[str, Any] = {
        "directions_deg": [float(d) for d in directions_deg],
        "calibration": {f.name: getattr(cal, f.name) for f in fields(cal)},
    }
    scene = None
    if "stereo" in sensors:
        s = StereoImageSensor(scene, camera, directions_deg, stereo, prm)
        res = s.module(*s.maps_from_images(tensors))
        out["stereo"] = {"distances": res.distances[0].tolist(),
                         "confidence": res.confidence[0].tolist(),
                         "variance": res.variance[0].tolist()}  # fmt: skip
    if "flow" in sensors:
        fs = FlowImageSensor(scene, camera, directions_deg, flow, prm)
        fres = fs.module(*fs.maps_from_images(tensors, cal.frame_interval))
        out["flow"] = {
            "distances": fres.distances[0].tolist(),
            "confidence": fres.confidence[0].tolist(),
            "variance": fres.variance[0].tolist(),
            "omega_deg": float(fres.yaw_rate_deg[0]),
            "v": float(fres.v[0]),
            "v_trans": float(fres.v_trans[0]),
        }
    return out


def image_estimates(
    sensor: StereoImageSensor | FlowImageSensor | FusedImageSensor,
    poses: Tensor,
    forward_speed: Tensor,
    yaw_rate: Tensor,
    chunk: int = 8,
) -> list[dict[str, Any]]:
    """Per-pose estimates of an image sensor's reference pipeline, ``chunk`` poses at a time,
    as :func:`torchnav.sensors.estimate_poses` reports them: ``distances``, ``confidence``
    and, for flow, ``omega_deg``, ``v``, ``v_trans`` (cm, cm/step, deg/step)."""
    out: list[dict[str, Any]] = []
    for s in range(0, poses.shape[0], chunk):
        p = poses[s : s + chunk]
        if isinstance(sensor, FusedImageSensor):
            d, c = sensor.estimate(p, forward_speed[s : s + chunk], yaw_rate[s : s + chunk],
                                   "reference")  # fmt: skip
            out += [
                {"distances": d[k].tolist(), "confidence": c[k].tolist()} for k in range(p.shape[0])
            ]
        elif isinstance(sensor, StereoImageSensor):
            res = sensor.read(p)
            out += [
                {"distances": res.distances[k].tolist(), "confidence": res.confidence[k].tolist()}
                for k in range(p.shape[0])
            ]
        else:
            fr = sensor.read(p, forward_speed[s : s + chunk], yaw_rate[s : s + chunk])
            out += [
                {
                    "distances": fr.distances[k].tolist(),
                    "confidence": fr.confidence[k].tolist(),
                    "omega_deg": float(fr.yaw_rate_deg[k]),
                    "v": float(fr.v[k]),
                    "v_trans": float(fr.v_trans[k]),
                }
                for k in range(p.shape[0])
            ]
    return out
