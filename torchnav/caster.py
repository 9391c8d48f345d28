"""Ray casting for one scene and camera, its per-scene data cached: the sensors' renderer.

:class:`SceneCaster` renders depth images (all columns, or only some) and ground-truth
ranges at trusted float64 poses, as :func:`torchnav.render.render_depth` and
:func:`torchnav.render.ground_truth_distances` do, without checking them again and with the
scene's data built once. Scenes of vertical walls on a flat floor take the exact walls path
(:func:`torchnav.render.wall_geometry`), in C (:file:`_render.c`, built and loaded like the
``native`` backend of ``layers``: :func:`layers.native.load_library`) where native code is
enabled and builds, in torch otherwise; other scenes take the mesh path with its triangle
table built once. Both walls paths give the same images to the last bits of libm's
``sin``/``cos``/``hypot`` (``tests/torchnav/test_caster.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from layers.native import CStruct, library_reason, load_library
from torchnav.camera import Camera
from torchnav.render import (
    EDGE_TOL,
    PARALLEL_TOL,
    ColumnGrid,
    WallGeometry,
    check_pitch,
    default_chunk_size,
    gt_mesh,
    gt_walls,
    prepare_mesh,
    render_mesh,
    render_walls,
    wall_geometry,
)
from torchnav.scene import Scene
from torchnav.signals import curvilinear_flow_kernel, disparity_kernel, pitched_flow_kernel

__all__ = ["SceneCaster", "native_library", "native_status"]

F64 = torch.float64
_HERE = Path(__file__).parent
_SOURCES = (_HERE / "_render.c", _HERE / "_env.c")


def native_library() -> tuple[Any, Any] | None:
    """The compiled walls renderer (and environment step), or ``None`` (disabled, or it
    does not build)."""
    return load_library("torchnav-render", _SOURCES, _HERE / "_render.h")


def native_status() -> dict[str, Any]:
    """``{"native": bool, "reason": str}``: whether the C walls renderer is in use."""
    got = native_library()
    return {"native": got is not None, "reason": library_reason("torchnav-render")}


def _ptr(ffi: Any, kind: str, t: Tensor) -> Any:
    """A C pointer into a contiguous CPU tensor (float64 or bool/uint8)."""
    return ffi.cast(kind, t.data_ptr())


class _Native:
    """The C walls renderer for one geometry and set of columns."""

    def __init__(self, geometry: WallGeometry, grid: ColumnGrid, lib: tuple[Any, Any]) -> None:
        self.ffi, self.lib = lib
        ax, az, ex, ez, elen = geometry.parts
        xmin, zmin, xmax, zmax = geometry.floor
        h, c = grid.norm.shape
        values = {
            "nwalls": ax.numel(), "ax": ax, "az": az, "ex": ex, "ez": ez, "elen": elen,
            "height": geometry.height, "xmin": xmin, "zmin": zmin, "xmax": xmax, "zmax": zmax,
            "edge_tol": EDGE_TOL[F64], "par_tol": PARALLEL_TOL[F64], "h": h, "c": c,
            "xs": grid.xs, "ys": grid.ys, "norm": grid.norm, "s_floor": grid.s_floor,
            "f": grid.f, "hcam": grid.hcam, "max_range": grid.max_range,
            "pitched": int(grid.fwd is not None),
            "fwd": grid.fwd if grid.fwd is not None else torch.zeros(h, dtype=F64),
            "drop": grid.drop,
        }  # fmt: skip
        self.struct = CStruct(self.ffi, "tn_caster", values)
        self.shape = (h, c)

    def _images(self, poses: Tensor, channels: int) -> tuple[Tensor, Tensor, Tensor, Any]:
        p = poses.contiguous()
        n = p.shape[0]
        out = torch.empty((n, channels, *self.shape) if channels > 1 else (n, *self.shape),
                          dtype=F64)  # fmt: skip
        valid = torch.empty((n, *self.shape), dtype=torch.bool)
        return p, out, valid, self.struct.ptr

    def render(self, poses: Tensor) -> tuple[Tensor, Tensor]:
        p, depth, valid, s = self._images(poses, 1)
        ffi = self.ffi
        self.lib.tn_render(s, p.shape[0], _ptr(ffi, "double *", p), _ptr(ffi, "double *", depth),
                           _ptr(ffi, "uint8_t *", valid))  # fmt: skip
        return depth, valid

    def disparity(self, poses: Tensor, fb: float) -> tuple[Tensor, Tensor]:
        p, disp, valid, s = self._images(poses, 1)
        ffi = self.ffi
        self.lib.tn_render_disparity(s, p.shape[0], _ptr(ffi, "double *", p), fb,
                                     _ptr(ffi, "double *", disp),
                                     _ptr(ffi, "uint8_t *", valid))  # fmt: skip
        return disp, valid

    def flow(self, poses: Tensor, vz: Tensor, om: Tensor, a: float) -> tuple[Tensor, Tensor]:
        p, flow, valid, s = self._images(poses, 2)
        ffi = self.ffi
        vz, om = vz.contiguous(), om.contiguous()
        self.lib.tn_render_flow(s, p.shape[0], _ptr(ffi, "double *", p),
                                _ptr(ffi, "double *", vz), _ptr(ffi, "double *", om), a,
                                _ptr(ffi, "double *", flow),
                                _ptr(ffi, "uint8_t *", valid))  # fmt: skip
        return flow, valid

    def ground_truth(self, poses: Tensor, beta: Tensor) -> Tensor:
        p = poses.contiguous()
        out = torch.empty((p.shape[0], beta.shape[0]), dtype=F64)
        ffi = self.ffi
        self.lib.tn_ground_truth(self.struct.ptr, p.shape[0], _ptr(ffi, "double *", p),
                                 beta.shape[0], _ptr(ffi, "double *", beta),
                                 _ptr(ffi, "double *", out))  # fmt: skip
        return out


class SceneCaster:
    """Ground-truth rays and depth images of one scene and camera, per-scene data cached.

    Args:
        scene: The scene.
        camera: The camera.
        native: Use the C walls renderer: ``None`` (default) where it builds, ``False``
            never (the torch walls path).
        pitch_deg: Tilt of the optical axis, degrees down (:func:`torchnav.render.
            render_depth`'s): the walls renderers (C and torch) then cast one ray per
            pixel; a pitched camera's flow is eq. 2's of its depth
            (:func:`torchnav.signals.pitched_curvilinear_flow`).

    Shape:
        - poses: ``(B, 3)`` float64 on the CPU, trusted (finite, as built by the caller)
    """

    def __init__(
        self, scene: Scene, camera: Camera, native: bool | None = None, pitch_deg: float = 0.0
    ) -> None:
        self.scene = scene
        self.camera = camera
        self.use_native = native is not False
        self.pitch = check_pitch(pitch_deg)
        geom = wall_geometry(scene)
        self.geometry: WallGeometry | None = geom.to(F64) if geom is not None else None
        self.walls_images = self.geometry is not None and (
            camera.mount_height <= self.geometry.height
        )
        self._tri = scene.triangles.to(F64)
        self._mesh: tuple[Tensor, Tensor] | None = None
        self._grids: dict[tuple[int, ...] | None, ColumnGrid] = {}
        self._native: dict[tuple[int, ...] | None, _Native | None] = {}
        self._xy: tuple[Tensor, Tensor] | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_native"] = {}  # C structures do not pickle: a copy builds its own
        return state

    @property
    def mesh(self) -> tuple[Tensor, Tensor]:
        """The mesh path's ``(centre, table)``, built on first use."""
        if self._mesh is None:
            self._mesh = prepare_mesh(self._tri)
        return self._mesh

    def _grid(self, key: tuple[int, ...] | None) -> ColumnGrid:
        grid = self._grids.get(key)
        if grid is None:
            cols = None if key is None else torch.tensor(key, dtype=torch.long)
            grid = self._grids[key] = ColumnGrid(
                self.camera, F64, torch.device("cpu"), cols, self.pitch
            )
        return grid

    def _image_kernel(self, key: tuple[int, ...] | None) -> _Native | None:
        """The C renderer of images (walls scenes below the wall tops)."""
        return self._kernel(key) if self.walls_images else None

    def _kernel(self, key: tuple[int, ...] | None) -> _Native | None:
        if key not in self._native:
            lib = native_library() if self.use_native and self.geometry is not None else None
            self._native[key] = (
                None if lib is None else _Native(self.geometry, self._grid(key), lib)  # type: ignore[arg-type]
            )
        return self._native[key]

    @property
    def native(self) -> bool:
        """Whether the C walls renderer runs (a walls scene, enabled, and it builds)."""
        return self._kernel(None) is not None

    def ground_truth_struct(self) -> Any:
        """The C renderer's structure (a cffi ``tn_caster *``) that :meth:`ground_truth`
        casts with, for other C code of the same library; ``None`` where that runs in torch
        (a mesh scene, native code disabled, or it does not build)."""
        kernel = self._kernel((0,)) if self.geometry is not None else None
        return None if kernel is None else kernel.struct.ptr

    def image_struct(self) -> tuple[Any, Any, Any] | None:
        """``(ffi, lib, struct)``: the C library and its renderer's structure of whole images
        (a cffi ``tn_caster *``) for other C code of the same library (the textured images
        of :class:`torchnav.images.ImageRenderer`); ``None`` where images render in torch
        (a mesh scene, a pitched camera, native code disabled, or it does not build)."""
        kernel = self._image_kernel(None) if self.pitch == 0 else None
        return None if kernel is None else (kernel.ffi, kernel.lib, kernel.struct.ptr)

    def ground_truth(self, poses: Tensor, beta: Tensor) -> Tensor:
        """:func:`torchnav.render.ground_truth_distances` of trusted ``poses``, ``beta`` rad.

        Shape:
            - poses: ``(B, 3)``; beta: ``(K,)``; output: ``(B, K)``
        """
        if self.geometry is not None:
            kernel = self._kernel((0,))
            if kernel is not None:
                return kernel.ground_truth(poses, beta)
            return gt_walls(self.geometry, poses, self.camera, beta)
        return gt_mesh(self._tri, poses, self.camera, beta, self.mesh)

    def disparity(
        self, poses: Tensor, fb: float, columns: Sequence[int] | None = None
    ) -> tuple[Tensor, Tensor]:
        """Eq. 1's disparity ``f b / Z`` (:func:`torchnav.signals.disparity`) of the depth
        :meth:`render` gives, and its validity; ``fb`` is ``f b`` in cm^2.

        Shape:
            - poses: ``(B, 3)``; output: disparity, valid ``(B, H, C)``
        """
        key = None if columns is None else tuple(int(c) for c in columns)
        kernel = self._image_kernel(key)
        if kernel is not None:
            return kernel.disparity(poses, fb)
        depth, valid = self.render(poses, columns)
        return disparity_kernel(depth, valid, fb), valid

    def flow(
        self, poses: Tensor, forward_speed: Tensor, yaw_rate: Tensor, offset: float
    ) -> tuple[Tensor, Tensor]:
        """Eq. 3's flow (eq. 2's when pitched: :func:`torchnav.signals.curvilinear_flow`,
        :func:`~torchnav.signals.pitched_curvilinear_flow`) of :meth:`render`'s depth.

        Shape:
            - poses: ``(B, 3)``; forward_speed, yaw_rate: ``(B,)``; output: flow
              ``(B, 2, H, W)``, valid ``(B, H, W)``
        """
        kernel = self._image_kernel(None) if self.pitch == 0 else None
        if kernel is not None:
            return kernel.flow(poses, forward_speed, yaw_rate, offset)
        depth, valid = self.render(poses)
        x, y = self._grid_xy()
        f = self.camera.focal_length
        if self.pitch != 0:
            flow = pitched_flow_kernel(depth, valid, x, y, f, forward_speed, yaw_rate, offset,
                                 self.pitch)  # fmt: skip
            return flow, valid
        flow = curvilinear_flow_kernel(depth, valid, x, y, f, forward_speed, yaw_rate, offset)
        return flow, valid

    def _grid_xy(self) -> tuple[Tensor, Tensor]:
        if self._xy is None:
            self._xy = self.camera.grid(F64)
        return self._xy

    def render(self, poses: Tensor, columns: Sequence[int] | None = None) -> tuple[Tensor, Tensor]:
        """:func:`torchnav.render.render_depth` of trusted ``poses``, only ``columns`` if given.

        Shape:
            - poses: ``(B, 3)``; output: depth, valid ``(B, H, C)`` (``C = W`` without
              ``columns``)
        """
        key = None if columns is None else tuple(int(c) for c in columns)
        if self.walls_images:
            assert self.geometry is not None
            kernel = self._image_kernel(key)
            if kernel is not None:
                return kernel.render(poses)
            return render_walls(self.geometry, poses, self._grid(key))
        cols = None if key is None else torch.tensor(key, dtype=torch.long)
        chunk = default_chunk_size(self._tri.shape[0])
        return render_mesh(self._tri, poses, self.camera, chunk, self.mesh, cols, self.pitch)
