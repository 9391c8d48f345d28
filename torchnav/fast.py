"""Fast paths of the per-step hot loop: cached scene data and trusted-input pipelines.

The public functions (:func:`torchnav.render.render_depth`, :func:`torchnav.signals.disparity`,
:func:`torchnav.signals.curvilinear_flow`, :class:`layers.StereoPerception`,
:class:`layers.FlowPerception`) validate every argument and compute every intermediate map;
they stay the reference. The sensors of :mod:`torchnav.sensors` call the classes here once
per environment step, on inputs they built themselves (float64 poses ``(N, 3)``, speeds
``(N,)``), so nothing is validated again and per-scene data is built once:

- :class:`SceneCaster`: the scene's wall geometry (the exact walls path of
  :mod:`torchnav.render`) or its triangle table (the mesh path), and the per-column camera
  constants, cached.
- :class:`FastStereo`: the stereo distances need the disparity of the two pixel columns
  each visual direction is interpolated between, and their segmentation, whose 3x3 Sobel
  window reaches one column further on each side: four columns per direction. Only those
  columns are rendered, and :class:`layers.StereoPerception` runs on that cropped image
  (its Sobel and interpolation see exactly the pixels they see in the full image), so the
  distances are those of the full image.
- :class:`FlowFast`: the flow pipeline of :class:`layers.FlowPerception` on the analytic
  flow of eq. 3, stage by stage with the same arithmetic, minus work the distances do not
  need: (1) for eq. 3's flow the yaw residual of eq. 9 is ``f y (omega - omega_k)``, the
  same along an image row, so the averaged curve is a sum over rows weighted by their
  valid-pixel counts (50 x 101 exponentials per frame instead of 2500 x 101); (2) the
  speed curve of eq. 11 is a sum of Gaussians of one width, which rises below the
  smallest and falls above the largest input, so its argmax and read-out neighbours lie in
  the window of bank entries spanning the inputs, and only that window is evaluated.

Every fast result is batch-independent (elementwise arithmetic and per-frame sums only)
and equals the reference path to rounding; ``tests/torchnav/test_fastpaths.py`` proves it
on the fixed scenes and on random wall scenes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from torchnav.camera import Camera
from torchnav.config import FlowConfig, StereoConfig
from torchnav.render import (
    WallGeometry,
    _ColumnGrid,
    _gt_mesh,
    _gt_walls,
    _prepare_mesh,
    _render_mesh,
    _render_walls,
    default_chunk_size,
    wall_geometry,
)
from torchnav.scene import Scene

__all__ = ["FastStereo", "FlowFast", "SceneCaster", "sensor_columns"]

F64 = torch.float64


class SceneCaster:
    """Ground-truth rays and depth images of one scene and camera, per-scene data cached.

    Uses the walls path where it is exact (:func:`torchnav.render.wall_geometry`), the mesh
    path (with its triangle table built once) otherwise; float64 on the CPU.
    """

    def __init__(self, scene: Scene, camera: Camera) -> None:
        self.scene = scene
        self.camera = camera
        geom = wall_geometry(scene)
        self.geometry: WallGeometry | None = geom.to(F64) if geom is not None else None
        self.walls_images = self.geometry is not None and (
            camera.mount_height <= self.geometry.height
        )
        self._tri = scene.triangles.to(F64)
        self._mesh: tuple[Tensor, Tensor] | None = None
        self._grids: dict[tuple[int, ...] | None, _ColumnGrid] = {}

    @property
    def mesh(self) -> tuple[Tensor, Tensor]:
        """The mesh path's ``(centre, table)``, built on first use."""
        if self._mesh is None:
            self._mesh = _prepare_mesh(self._tri)
        return self._mesh

    def ground_truth(self, poses: Tensor, beta: Tensor) -> Tensor:
        """:func:`torchnav.render.ground_truth_distances` of trusted ``poses``, ``beta`` rad."""
        if self.geometry is not None:
            return _gt_walls(self.geometry, poses, self.camera, beta)
        return _gt_mesh(self._tri, poses, self.camera, beta, self.mesh)

    def render(self, poses: Tensor, columns: Sequence[int] | None = None) -> tuple[Tensor, Tensor]:
        """:func:`torchnav.render.render_depth` of trusted ``poses``, only ``columns`` if given.

        Shape:
            - poses: ``(B, 3)``; output: ``(B, H, C)`` (``C = W`` without ``columns``)
        """
        key = None if columns is None else tuple(int(c) for c in columns)
        if self.walls_images:
            assert self.geometry is not None
            grid = self._grids.get(key)
            if grid is None:
                cols = None if key is None else torch.tensor(key, dtype=torch.long)
                grid = self._grids[key] = _ColumnGrid(self.camera, F64, poses.device, cols)
            return _render_walls(self.geometry, poses, grid)
        cols = None if key is None else torch.tensor(key, dtype=torch.long)
        chunk = default_chunk_size(self._tri.shape[0])
        return _render_mesh(self._tri, poses, self.camera, chunk, self.mesh, cols)


def sensor_columns(camera: Camera, directions_deg: Sequence[float]) -> tuple[list[int], Tensor]:
    """Pixel columns the distances of ``directions_deg`` depend on, and each one's left column.

    A direction is interpolated between columns ``j0`` and ``j0 + 1``; their segmentation's
    3x3 windows add ``j0 - 1`` and ``j0 + 2``. Returns the sorted union (inside the image)
    and the ``(L,)`` left columns ``j0``.
    """
    from layers.stereo import direction_columns

    x, _ = camera.grid(F64)
    j0 = direction_columns(x, camera.focal_length, tuple(directions_deg)).column
    need = sorted(
        {j for j in (int(c) + d for c in j0.tolist() for d in (-1, 0, 1, 2)) if 0 <= j < x.shape[1]}
    )
    return need, j0


class _Tuning:
    """The template models' arithmetic (:mod:`layers.tuning`) on trusted float64 tensors."""

    def __init__(self) -> None:
        from layers.tuning import exp_floor

        self.floor = exp_floor(F64)
        self.drop = 2 * math.exp(self.floor)

    def gauss(self, z: Tensor, scale: Tensor | float) -> Tensor:
        """``layers.tuning.gauss_of_difference`` (``z`` is overwritten)."""
        return z.square_().mul_(-scale).clamp_(min=self.floor).exp_()

    def drop_floor(self, curve: Tensor) -> Tensor:
        """``layers.tuning.drop_floor``."""
        return torch.where(curve > self.drop, curve, 0.0)

    @staticmethod
    def mean_around(
        weights: Tensor, coords: Tensor, idx: Tensor, k: int, allowed: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """``layers.tuning._weighted_mean_around``."""
        m = weights.shape[-1]
        nb = idx.unsqueeze(-1) + torch.arange(-k, k + 1)
        ok = (nb >= 0) & (nb < m)
        if allowed is not None:
            ok = ok & allowed
        nbc = nb.clamp(0, m - 1)
        w = torch.where(ok, torch.gather(weights, -1, nbc), 0.0)
        total = w.sum(-1)
        mean = (w * coords[nbc]).sum(-1) / torch.where(total > 0, total, 1.0)
        return mean, total

    def readout(
        self, curve: Tensor, coords: Tensor, k: int, log_space: bool, fill: float | Tensor
    ) -> tuple[Tensor, Tensor]:
        """``layers.tuning.tuning_readout``: ``(value, peak)``."""
        idx = torch.argmax(curve, dim=-1)
        peak = torch.gather(curve, -1, idx.unsqueeze(-1)).squeeze(-1)
        mean, total = self.mean_around(curve, coords, idx, k)
        value = torch.exp(mean) if log_space else mean
        good = (peak > 0) & (total > 0)
        return torch.where(good, value, fill), torch.where(good, peak, 0.0)

    def window_curve(
        self,
        u: Tensor,
        w: Tensor,
        rows: Tensor,
        n_rows: int,
        bank: Tensor,
        step: float | None,
        scale: Tensor | float,
        margin: int,
    ) -> Tensor:
        """``curve[r, k] = sum_p w_p exp(-scale (u_p - bank_k)^2)`` over the samples ``p`` of
        row ``r``, evaluated only on the bank window that spans the row's inputs.

        A sum of Gaussians of one width rises below its smallest centre and falls above its
        largest, so the argmax lies between the bank entries bracketing ``[min u, max u]``;
        with ``margin`` more entries on each side (the read-out's neighbours and rounding)
        every entry a read-out looks at is evaluated. Entries outside are left 0. ``step``
        is the bank's uniform spacing (``None``: not uniform, evaluate it all).

        Shape:
            - u, w, rows: ``(P,)``; bank: ``(K,)``; output: ``(n_rows, K)``
        """
        nk = bank.shape[0]
        if step is None or u.numel() == 0:
            g = self.gauss(u.unsqueeze(-1) - bank, scale)
            return torch.zeros(n_rows, nk, dtype=F64).index_add_(0, rows, g.mul_(w.unsqueeze(-1)))
        live = w > 0
        umin = torch.full((n_rows,), math.inf, dtype=F64).scatter_reduce_(
            0, rows, torch.where(live, u, math.inf), "amin"
        )
        umax = torch.full((n_rows,), -math.inf, dtype=F64).scatter_reduce_(
            0, rows, torch.where(live, u, -math.inf), "amax"
        )
        has = umin <= umax
        lo = torch.where(has, (umin - bank[0]) / step, 0.0).clamp_(-1e6, 1e6)
        hi = torch.where(has, (umax - bank[0]) / step, 0.0).clamp_(-1e6, 1e6)
        # the bracket, clamped into the bank, then widened by the margin: where every input
        # lies beyond an end of the bank the argmax is that end, and its read-out neighbours
        # must be in the window too
        j_lo = (torch.floor(lo).clamp_(0, nk - 1) - margin).clamp_(min=0).long()
        j_hi = (torch.ceil(hi).clamp_(0, nk - 1) + margin).clamp_(max=nk - 1).long()
        width = int((j_hi - j_lo).max()) + 1
        start = j_lo.clamp(max=nk - width)
        cols = start.unsqueeze(-1) + torch.arange(width)  # (n_rows, width)
        g = self.gauss(u.unsqueeze(-1) - bank[cols.index_select(0, rows)], scale)
        acc = torch.zeros(n_rows, width, dtype=F64).index_add_(0, rows, g.mul_(w.unsqueeze(-1)))
        return torch.zeros(n_rows, nk, dtype=F64).scatter_(1, cols, acc)

    def column_curve(
        self,
        ranges: Tensor,
        mask: Tensor,
        logb: Tensor,
        step: float | None,
        scale: Tensor,
        margin: int,
    ) -> Tensor:
        """``layers.tuning.tuning_curve(ranges, bank, sd, mask, log_space=True)`` where only
        the read-out's window is needed (see :meth:`window_curve`; entries outside are 0).

        The samples are summed one after the other (``index_add``), so an entry does not
        depend on the window's width, hence not on the other frames of the batch.

        Shape:
            - ranges, mask: ``(B, L, N)``; output: ``(B, L, K)``
        """
        b, ll, n = ranges.shape
        live = mask & torch.isfinite(ranges) & (ranges > 0)
        count = mask.sum(-1).clamp_(min=1).to(F64)  # a sample that cannot respond still counts
        flat = live.reshape(-1).nonzero().squeeze(1)
        rows = flat // n
        u = torch.log(ranges.reshape(-1).index_select(0, flat))
        w = (1.0 / count).reshape(-1).index_select(0, rows)
        curve = self.window_curve(u, w, rows, b * ll, logb, step, scale, margin)
        return self.drop_floor(curve).view(b, ll, logb.shape[0])

    def segment(
        self, m: Tensor, ok: Tensor, sx2: Tensor, sy2: Tensor, eta: Tensor
    ) -> tuple[Tensor, Tensor]:
        """``layers.segmentation.segment`` of a map ``m`` that is 0 where not ``ok``.

        Returns ``(ground, wall)``.
        """
        dx = m[..., :, :-2] - m[..., :, 2:]
        gx = dx[..., :-2, :] + 2 * dx[..., 1:-1, :] + dx[..., 2:, :]
        dy = m[..., 2:, :] - m[..., :-2, :]
        gy = dy[..., :, :-2] + 2 * dy[..., :, 1:-1] + dy[..., :, 2:]
        ex = -(gx**2) / sx2
        ey = -(gy**2) / sy2
        tx = torch.where(ex > self.floor, torch.exp(ex.clamp(min=self.floor)), 0.0)
        ty = torch.where(ey > self.floor, torch.exp(ey.clamp(min=self.floor)), 0.0)
        bad = ~ok
        r = bad[..., :, :-2] | bad[..., :, 1:-1] | bad[..., :, 2:]
        usable = ~(r[..., :-2, :] | r[..., 1:-1, :] | r[..., 2:, :])
        ground = usable & (tx > ty) & (tx > eta)
        wall = usable & ~ground & (ty > eta)
        pad = torch.nn.functional.pad
        return pad(ground, (1, 1, 1, 1), value=False), pad(wall, (1, 1, 1, 1), value=False)


def _reciprocal(depth: Tensor, valid: Tensor) -> Tensor:
    """``1 / depth`` where ``valid``, else 0, for a rendered depth (positive where valid, 0
    elsewhere): ``valid / (depth + (1 - valid))`` is that quotient exactly, without
    ``torch.where``'s slower kernel."""
    vf = valid.to(F64)
    return vf / (depth + (1.0 - vf))


def _uniform_step(bank: Tensor) -> float | None:
    """The spacing of a uniformly spaced ascending bank, ``None`` if it is not."""
    n = bank.shape[0]
    if n < 2:
        return None
    step = float((bank[-1] - bank[0]) / (n - 1))
    dev = float((bank.diff() - step).abs().max())
    return step if step > 0 and dev <= 1e-6 * step else None


def _scale(sigma: Tensor) -> Tensor:
    s = sigma.to(F64)
    return 1.0 / (2 * s * s)


class FastStereo(_Tuning):
    """Stereo distances from the few image columns they depend on (module docstring).

    The stages are those of :class:`layers.StereoPerception` on the cropped image
    (segmentation, column sampling, eq. 8's tuning and read-out); the distance curve is
    evaluated on the window its read-out needs.

    Args:
        caster: The scene's :class:`SceneCaster`.
        module: The reference :class:`layers.StereoPerception` (its bank and widths).
        cfg: Stereo parameters.
    """

    def __init__(self, caster: SceneCaster, module, cfg: StereoConfig) -> None:
        super().__init__()
        camera = caster.camera
        self.caster = caster
        dist = module.distance
        self.columns, _ = sensor_columns(camera, dist.directions_deg.tolist())
        from layers.stereo import direction_columns

        cols = direction_columns(dist.x, dist.f, dist.directions_deg)
        pos = {c: i for i, c in enumerate(self.columns)}
        j0 = torch.tensor([pos[int(c)] for c in cols.column.tolist()], dtype=torch.long)
        self.pair = torch.cat([j0, j0 + 1])  # the columns each direction interpolates
        self.t = cols.weight.to(F64).unsqueeze(-1)
        self.fb = camera.focal_length * cfg.baseline  # signals.disparity's f b
        self.fb_t = dist.f * dist.baseline.to(F64)  # stereo_distance's f b
        self.cos_b = torch.cos(torch.deg2rad(dist.directions_deg.to(F64))).unsqueeze(-1)
        seg = module.segmentation
        self.sx2 = 2.0 * seg.sx.to(F64) * seg.sx.to(F64)
        self.sy2 = 2.0 * seg.sy.to(F64) * seg.sy.to(F64)
        self.eta = seg.eta.to(F64)
        self.bank = dist.bank.to(F64)
        self.logb = torch.log(self.bank)
        self.step = _uniform_step(self.logb)
        self.scale = _scale(dist.sd)
        self.k = dist.neighbors

    def __call__(self, poses: Tensor) -> Tensor:
        """``(N, 3)`` trusted float64 poses -> ``(N, L)`` distances."""
        with torch.inference_mode():  # no autograd bookkeeping; the result is a plain copy
            out = self._distances(poses)
        return out.clone()

    def _distances(self, poses: Tensor) -> Tensor:
        depth, valid = self.caster.render(poses, self.columns)
        # torchnav.signals.disparity: f b / Z where valid (rendered depth is positive there)
        disp = self.fb * _reciprocal(depth, valid)
        _, wall = self.segment(disp, valid, self.sx2, self.sy2, self.eta)
        # layers.stereo.stereo_distance
        t, n = self.t, self.t.shape[0]
        d_c = disp.index_select(-1, self.pair).transpose(-1, -2)  # [B,2L,H]: j0s, then j0+1s
        w_c = wall.index_select(-1, self.pair).transpose(-1, -2)
        samples = (1 - t) * d_c[:, :n] + t * d_c[:, n:]
        left, right = w_c[:, :n], w_c[:, n:]
        mask = (left | (t >= 1)) & (right | (t <= 0)) & (samples > 0)
        ranges = self.fb_t / (torch.where(mask, samples, 1.0) * self.cos_b)
        curve = self.column_curve(ranges, mask, self.logb, self.step, self.scale, self.k + 2)
        value, _ = self.readout(curve, self.logb, self.k, True, self.bank[-1])
        return value


class FlowFast(_Tuning):
    """The flow distances of :class:`layers.FlowPerception` on eq. 3's analytic flow.

    Args:
        caster: The scene's :class:`SceneCaster`.
        module: The reference :class:`layers.FlowPerception` (its banks and widths are used).
        cfg: Flow parameters (the mounting offset ``a``).
    """

    def __init__(self, caster: SceneCaster, module, cfg: FlowConfig) -> None:
        super().__init__()
        from layers.stereo import direction_columns

        cam = caster.camera
        self.caster = caster
        self.offset = float(cfg.offset)
        self.f = f = cam.focal_length
        x, y = cam.grid(F64)
        self.x, self.y = x.contiguous(), y.contiguous()
        self.c_rot = f * f + self.x * self.x  # f^2 + x^2
        self.xy = self.x * self.y
        h, w = self.x.shape
        # eq. 9 by rows: shift[i, k] = f y_i omega_k
        self.yaw_bank = module.yaw.bank.to(F64)
        self.fy_row = (f * self.y[:, 0]).reshape(-1, 1)  # (H, 1)
        self.yaw_shift = self.fy_row * self.yaw_bank  # (H, K)
        self.yaw_scale = _scale(module.yaw.s_omega)
        self.yaw_k = module.yaw.neighbors
        self.yaw_step = _uniform_step(self.yaw_bank)
        # eq. 10: layers.tuning.gaussian_readout(fast=True) in log space
        vb = module.depth.bank.to(F64)
        g = torch.log(vb)
        n = g.shape[0]
        k = module.depth.neighbors
        self.v_bank0, self.v_bank1 = vb[0], vb[-1]
        self.v_scale = _scale(module.depth.s_V)
        span = 1e3 * (g[-1] - g[0] + 1)
        self.v_lo, self.v_hi = g[0] - span, g[-1] + span
        self.v_g0 = g[0]
        self.v_step = (g[-1] - g[0]) / (n - 1)
        self.v_n = n
        half = k + 1
        far = 4 * span
        self.v_tuned = torch.cat([(g[0] - far).expand(half), g, (g[-1] + far).expand(half)])
        self.v_coords = torch.cat([g[0].expand(half), g, g[-1].expand(half)])
        self.v_k = k
        self.v_win = torch.arange(2 * half + 1)
        self.v_nb = torch.arange(-k, k + 1)
        r_xy = torch.hypot(self.x, self.y)
        self.r_ok = r_xy > 0
        self.r_safe = torch.where(self.r_ok, r_xy, 1.0)
        # segmentation of |V|
        seg = module.segmentation
        self.sx2 = 2.0 * seg.sx.to(F64) * seg.sx.to(F64)
        self.sy2 = 2.0 * seg.sy.to(F64) * seg.sy.to(F64)
        self.eta = seg.eta.to(F64)
        # eq. 11, per pixel: sign(y), |(x, y)| and log(|y| |(x, y)| / (hcam f))
        sp = module.speed
        self.sp_bank = sp.bank.to(F64)
        mags, self.sp_inverse = torch.unique(self.sp_bank.abs(), return_inverse=True)
        self.sp_logm = torch.log(mags)
        self.sp_step = _uniform_step(self.sp_logm)
        self.sp_positive = self.sp_bank > 0
        self.sp_logabs = torch.log(self.sp_bank.abs())
        self.sp_scale = _scale(sp.s_v)
        self.sp_k = sp.neighbors
        hcam = sp.hcam.to(F64)
        self.hw = h * w
        self.flat_x = self.x.reshape(-1)
        self.flat_y = self.y.reshape(-1)
        self.flat_sign_y = torch.sign(self.flat_y)
        self.flat_r = torch.hypot(self.flat_x, self.flat_y)
        self.flat_lterm = torch.log(self.flat_y.abs() * self.flat_r / (hcam * f))
        self.y_nonzero = self.y != 0
        self.all_y_nonzero = bool(self.y_nonzero.all())
        # eq. 12
        dist = module.distance
        cols = direction_columns(self.x, f, dist.directions_deg)
        self.pair = torch.cat([cols.column, cols.column + 1])  # columns j0, then j0 + 1
        self.t = cols.weight.to(F64).unsqueeze(-1)  # (L, 1)
        self.cos_b = torch.cos(torch.deg2rad(dist.directions_deg.to(F64))).unsqueeze(-1)
        rb = torch.hypot(cols.x.to(F64).unsqueeze(-1), self.y[:, 0])  # (L, H)
        self.rb_ok = rb > 0
        self.rb_safe = torch.where(self.rb_ok, rb, 1.0)
        self.d_bank = dist.bank.to(F64)
        self.d_logb = torch.log(self.d_bank)
        self.d_step = _uniform_step(self.d_logb)
        self.d_scale = _scale(dist.sd)
        self.d_k = dist.neighbors

    # ------------------------------------------------------------------ stages
    def _yaw(self, valid: Tensor, om: Tensor) -> Tensor:
        """Eq. 9 by image rows; returns the estimated yaw rate ``(B,)``.

        Every row's residual ``f y (omega - omega_k)`` peaks at the true ``omega``, so the
        curve's argmax is a bank entry next to it: only a window around it is evaluated.
        """
        n_row = valid.sum(-1).to(F64)  # (B, H) valid pixels per row
        w = n_row / n_row.sum(-1, keepdim=True).clamp(min=1)
        a = self.fy_row.squeeze(-1) * om.unsqueeze(-1)  # (B, H): (ydot x - xdot y) = f y omega
        nk = self.yaw_bank.shape[0]
        k = self.yaw_k
        if self.yaw_step is None:
            r = self.gauss(a.unsqueeze(-1) - self.yaw_shift, self.yaw_scale)  # (B, H, K)
            curve = self.drop_floor((r * w.unsqueeze(-1)).sum(-2))
        else:
            width = min(nk, 2 * k + 5)
            j = torch.round((om - self.yaw_bank[0]) / self.yaw_step).clamp_(-1e6, 1e6).long()
            start = (j - (k + 2)).clamp(0, nk - width)
            cols = start.unsqueeze(-1) + torch.arange(width)  # (B, width)
            shift = self.fy_row * self.yaw_bank[cols].unsqueeze(1)  # (B, H, width)
            r = self.gauss(a.unsqueeze(-1) - shift, self.yaw_scale)
            part = (r * w.unsqueeze(-1)).sum(-2)
            curve = self.drop_floor(torch.zeros(om.shape[0], nk, dtype=F64).scatter_(1, cols, part))
        value, _ = self.readout(curve, self.yaw_bank, k, False, 0.0)
        return value

    def _reciprocal_depth(self, ratio: Tensor) -> Tensor:
        """``layers.tuning.gaussian_readout(ratio, bank, s_V, k, log_space=True, fast=True)``."""
        info = torch.finfo(F64)
        u = torch.log(ratio.clamp(min=info.tiny, max=info.max)).clamp_(self.v_lo, self.v_hi)
        k = self.v_k
        centre = torch.round((u - self.v_g0) / self.v_step).clamp_(0, self.v_n - 1).long()
        if k == 1:
            mean = self._readout_k1(u, centre)
        else:
            win = centre.unsqueeze(-1) + self.v_win
            logr = -((u.unsqueeze(-1) - self.v_tuned[win]) ** 2) * self.v_scale
            idx = torch.argmax(logr[..., k : k + 3], dim=-1) + k
            best = torch.gather(logr, -1, idx.unsqueeze(-1))
            nb = idx.unsqueeze(-1) + self.v_nb
            wt = torch.exp((torch.gather(logr, -1, nb) - best).clamp(min=self.floor))
            mean = (wt * self.v_coords[torch.gather(win, -1, nb)]).sum(-1) / wt.sum(-1)
        out = torch.exp(mean)
        out = torch.where(ratio <= 0, self.v_bank0, out)
        return torch.where(torch.isposinf(ratio), self.v_bank1, out)

    def _readout_k1(self, u: Tensor, centre: Tensor) -> Tensor:
        """The ``neighbors = 1`` read-out as separate planes (no small trailing dims).

        The window of padded positions ``centre .. centre + 4`` holds the bank entries
        ``centre - 2 .. centre + 2``; the winner is among the middle three. Where it is the
        middle one (nearly everywhere) the weighted mean needs the middle three only; the
        other pixels take the general window.
        """
        c = centre.reshape(-1)
        uf = u.reshape(-1)
        scale = self.v_scale

        def logr(pos: Tensor) -> Tensor:
            return -((uf - self.v_tuned.index_select(0, pos)) ** 2) * scale

        lm, l0, lp = logr(c + 1), logr(c + 2), logr(c + 3)
        wl = torch.exp((lm - l0).clamp_(min=self.floor))
        wr = torch.exp((lp - l0).clamp_(min=self.floor))
        coords = self.v_coords
        num = wl * coords.index_select(0, c + 1) + coords.index_select(0, c + 2)
        num = num + wr * coords.index_select(0, c + 3)
        mean = num / ((wl + 1.0) + wr)
        middle = (l0 > lm) & (l0 >= lp)  # argmax of the middle three is the middle one
        if not bool(middle.all()):
            other = (~middle).nonzero().squeeze(1)
            uo = uf.index_select(0, other).unsqueeze(-1)
            win = c.index_select(0, other).unsqueeze(-1) + self.v_win
            lr = -((uo - self.v_tuned[win]) ** 2) * scale
            idx = torch.argmax(lr[..., 1:4], dim=-1) + 1
            best = torch.gather(lr, -1, idx.unsqueeze(-1))
            nb = idx.unsqueeze(-1) + self.v_nb
            wt = torch.exp((torch.gather(lr, -1, nb) - best).clamp(min=self.floor))
            mo = (wt * coords[torch.gather(win, -1, nb)]).sum(-1) / wt.sum(-1)
            mean = mean.index_copy(0, other, mo)
        return mean.view_as(u)

    def _speed(self, xt: Tensor, yt: Tensor, ground: Tensor) -> tuple[Tensor, Tensor]:
        """``layers.flow.translational_speed``'s ``(v_trans, confidence)``, windowed curve."""
        bsz = xt.shape[0]
        use = ground if self.all_y_nonzero else ground & self.y_nonzero
        count = use.reshape(bsz, self.hw).sum(-1)
        flat = use.reshape(-1).nonzero().squeeze(1)
        bi = flat // self.hw
        pix = flat - bi * self.hw
        x_t = xt.reshape(-1).index_select(0, flat)
        y_t = yt.reshape(-1).index_select(0, flat)
        xp = self.flat_x.index_select(0, pix)
        yp = self.flat_y.index_select(0, pix)
        t_norm = torch.hypot(x_t, y_t)
        moving = t_norm > 0
        t_safe = torch.where(moving, t_norm, 1.0)
        cos = self.flat_sign_y.index_select(0, pix) * (x_t * xp + y_t * yp)
        cos = torch.where(moving, cos / (t_safe * self.flat_r.index_select(0, pix)), 0.0)
        u = torch.log(t_safe) - self.flat_lterm.index_select(0, pix)
        w = cos.abs() / count.clamp(min=1).to(F64).index_select(0, bi)
        rows = bi + bsz * (cos < 0).to(bi.dtype)
        acc = self.window_curve(
            u, w, rows, 2 * bsz, self.sp_logm, self.sp_step, self.sp_scale, self.sp_k + 2
        )
        inv = self.sp_inverse
        curve = self.drop_floor(
            torch.where(
                self.sp_positive, acc[:bsz].index_select(1, inv), acc[bsz:].index_select(1, inv)
            )
        )
        # layers.tuning.signed_tuning_readout
        k = self.sp_k
        m = curve.shape[-1]
        idx = torch.argmax(curve, dim=-1)
        peak = torch.gather(curve, -1, idx.unsqueeze(-1)).squeeze(-1)
        nb = (idx.unsqueeze(-1) + torch.arange(-k, k + 1)).clamp(0, m - 1)
        same = self.sp_positive[nb] == self.sp_positive[idx].unsqueeze(-1)
        mean, total = self.mean_around(curve, self.sp_logabs, idx, k, same)
        sign = torch.where(self.sp_positive[idx], 1.0, -1.0).to(F64)
        good = (peak > 0) & (total > 0)
        value = torch.where(good, sign * torch.exp(mean), 0.0)
        return value, torch.where(good, peak, 0.0)

    def _distances(
        self, xt: Tensor, yt: Tensor, wall: Tensor, vt: Tensor, defined: Tensor
    ) -> Tensor:
        """``layers.flow.flow_wall_distance``'s distances (wall pixels are valid already)."""
        t, n, pair = self.t, self.t.shape[0], self.pair
        mag = torch.hypot(xt.index_select(-1, pair), yt.index_select(-1, pair))
        mag = mag.transpose(-1, -2)  # [B,2L,H]: columns j0, then j0 + 1
        t_col = (1 - t) * mag[:, :n] + t * mag[:, n:]
        w_c = wall.index_select(-1, pair).transpose(-1, -2)
        left, right = w_c[:, :n], w_c[:, n:]
        mask = (left | (t >= 1)) & (right | (t <= 0)) & self.rb_ok & defined.view(-1, 1, 1)
        moving = t_col > 0
        speed = torch.where(defined, vt.abs(), 1.0).view(-1, 1, 1)
        den = torch.where(moving, t_col, 1.0) * self.cos_b
        ranges = torch.where(moving, (speed * self.rb_safe) / den, math.inf)
        curve = self.column_curve(
            ranges, mask, self.d_logb, self.d_step, self.d_scale, self.d_k + 2
        )
        value, _ = self.readout(curve, self.d_logb, self.d_k, True, self.d_bank[-1])
        return value

    # ------------------------------------------------------------------ API
    def __call__(self, poses: Tensor, vz: Tensor, om: Tensor) -> Tensor:
        """Trusted ``(N, 3)`` poses and ``(N,)`` speeds -> ``(N, L)`` flow distances."""
        with torch.inference_mode():  # no autograd bookkeeping; the result is a plain copy
            out = self._flow_distances(poses, vz, om)
        return out.clone()

    def _flow_distances(self, poses: Tensor, vz: Tensor, om: Tensor) -> Tensor:
        depth, valid = self.caster.render(poses)
        x, y, f = self.x, self.y, self.f
        # torchnav.signals.curvilinear_flow (rendered depth is positive where valid)
        inv = _reciprocal(depth, valid)
        big_v = (vz - self.offset * om)[:, None, None] * inv
        omega = om[:, None, None]
        # eq. 9 and the translational flow (layers.flow.translational_flow); invalid pixels
        # have no flow and read nothing (layers.flow.reciprocal_depth)
        om_e = self._yaw(valid, om).reshape(-1, 1, 1)
        ok = valid & self.r_ok
        okf = ok.to(F64)  # masks by a product: exact for these finite maps (-0.0 is harmless)
        xt = ((big_v * x - omega * self.c_rot / f) - (-om_e * self.c_rot / f)) * okf
        yt = ((big_v * y - omega * x * y / f) - (-om_e * self.xy / f)) * okf
        ratio = torch.where(ok, torch.hypot(xt, yt) / self.r_safe, 1.0)
        mag = self._reciprocal_depth(ratio) * okf
        ground, wall = self.segment(mag, ok, self.sx2, self.sy2, self.eta)
        vt, conf = self._speed(xt, yt, ground)
        defined = (conf > 0) & torch.isfinite(vt)
        return self._distances(xt, yt, wall, vt, defined)
