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


class FastStereo:
    """Stereo distances from the few image columns they depend on (module docstring).

    Args:
        caster: The scene's :class:`SceneCaster`.
        directions_deg: Visual directions (deg, positive to the right).
        cfg: Stereo parameters.
    """

    def __init__(
        self, caster: SceneCaster, directions_deg: Sequence[float], cfg: StereoConfig
    ) -> None:
        from layers import StereoPerception

        camera = caster.camera
        self.caster = caster
        self.columns, _ = sensor_columns(camera, directions_deg)
        x, y = camera.grid(F64)
        cols = torch.tensor(self.columns, dtype=torch.long)
        lo, hi, n = cfg.distance_bank
        self.module = StereoPerception(
            x[:, cols],
            y[:, cols],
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
        self.fb = camera.focal_length * cfg.baseline

    def __call__(self, poses: Tensor) -> Tensor:
        """``(N, 3)`` trusted float64 poses -> ``(N, L)`` distances."""
        depth, valid = self.caster.render(poses, self.columns)
        # torchnav.signals.disparity: f b / Z where valid (rendered depth is positive there)
        inv = torch.where(valid, 1.0 / torch.where(valid, depth, 1.0), 0.0)
        return self.module(self.fb * inv, valid).distances


class FlowFast:
    """The flow distances of :class:`layers.FlowPerception` on eq. 3's analytic flow.

    Args:
        caster: The scene's :class:`SceneCaster`.
        module: The reference :class:`layers.FlowPerception` (its banks and widths are used).
        cfg: Flow parameters (the mounting offset ``a``).
    """

    def __init__(self, caster: SceneCaster, module, cfg: FlowConfig) -> None:
        from layers.stereo import direction_columns
        from layers.tuning import exp_floor

        cam = caster.camera
        self.caster = caster
        self.offset = float(cfg.offset)
        self.f = f = cam.focal_length
        x, y = cam.grid(F64)
        self.x, self.y = x.contiguous(), y.contiguous()
        self.c_rot = f * f + self.x * self.x  # f^2 + x^2
        self.xy = self.x * self.y
        self.floor = exp_floor(F64)
        self.drop = 2 * math.exp(self.floor)
        # eq. 9, by rows: shift[i, k] = f y_i omega_k
        self.yaw_bank = module.yaw.bank.to(F64)
        self.fy_row = (f * self.y[:, 0]).reshape(-1, 1)  # (H, 1)
        self.yaw_shift = self.fy_row * self.yaw_bank  # (H, K)
        s = module.yaw.s_omega.to(F64)
        self.yaw_scale = 1.0 / (2 * s * s)
        self.yaw_k = module.yaw.neighbors
        # eq. 10: the windowed per-pixel read-out of layers.tuning.gaussian_readout
        vb = module.depth.bank.to(F64)
        g = torch.log(vb)
        n = g.shape[0]
        k = module.depth.neighbors
        s = module.depth.s_V.to(F64)
        self.v_bank0, self.v_bank1 = vb[0], vb[-1]
        self.v_scale = 1.0 / (2 * s * s)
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
        # eq. 11
        sp = module.speed
        self.sp_bank = sp.bank.to(F64)
        self.sp_mags, self.sp_inverse = torch.unique(self.sp_bank.abs(), return_inverse=True)
        self.sp_logm = torch.log(self.sp_mags)
        u = self.sp_logm.shape[0]
        self.sp_step = float((self.sp_logm[-1] - self.sp_logm[0]) / max(1, u - 1))
        self.sp_positive = self.sp_bank > 0
        self.sp_logabs = torch.log(self.sp_bank.abs())
        self.sp_h = sp.hcam.to(F64)
        s = sp.s_v.to(F64)
        self.sp_scale = 1.0 / (2 * s * s)
        self.sp_k = sp.neighbors
        # uniform log spacing lets the window be found by rounding; otherwise use it all
        dev = (self.sp_logm.diff() - self.sp_step).abs().max() if u > 1 else torch.zeros(())
        self.sp_uniform = u > 1 and bool(dev <= 1e-6 * abs(self.sp_step))
        # eq. 12
        dist = module.distance
        cols = direction_columns(self.x, f, dist.directions_deg)
        self.j0 = cols.column
        self.t = cols.weight.to(F64).unsqueeze(-1)  # (L, 1)
        betas = torch.deg2rad(dist.directions_deg.to(F64))
        self.cos_b = torch.cos(betas).unsqueeze(-1)
        rb = torch.hypot(cols.x.to(F64).unsqueeze(-1), self.y[:, 0])  # (L, H)
        self.rb_ok = rb > 0
        self.rb_safe = torch.where(self.rb_ok, rb, 1.0)
        self.d_bank = dist.bank.to(F64)
        self.d_logb = torch.log(self.d_bank)
        s = dist.sd.to(F64)
        self.d_scale = 1.0 / (2 * s * s)
        self.d_k = dist.neighbors

    # ------------------------------------------------------------------ helpers
    def _gauss(self, z: Tensor, scale: Tensor) -> Tensor:
        """layers.tuning.gauss_of_difference (``z`` is overwritten)."""
        return z.square_().mul_(-scale).clamp_(min=self.floor).exp_()

    def _drop(self, curve: Tensor) -> Tensor:
        return torch.where(curve > self.drop, curve, 0.0)

    @staticmethod
    def _mean_around(
        weights: Tensor, coords: Tensor, idx: Tensor, k: int, allowed: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """layers.tuning._weighted_mean_around."""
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

    def _readout(
        self, curve: Tensor, coords: Tensor, k: int, log_space: bool, fill: float | Tensor
    ) -> tuple[Tensor, Tensor]:
        """layers.tuning.tuning_readout: ``(value, peak)``."""
        idx = torch.argmax(curve, dim=-1)
        peak = torch.gather(curve, -1, idx.unsqueeze(-1)).squeeze(-1)
        mean, total = self._mean_around(curve, coords, idx, k)
        value = torch.exp(mean) if log_space else mean
        good = (peak > 0) & (total > 0)
        return torch.where(good, value, fill), torch.where(good, peak, 0.0)

    # ------------------------------------------------------------------ stages
    def _yaw(self, valid: Tensor, om: Tensor) -> Tensor:
        """Eq. 9 by image rows; returns the estimated yaw rate ``(B,)``."""
        n_row = valid.sum(-1).to(F64)  # (B, H) valid pixels per row
        w = n_row / n_row.sum(-1, keepdim=True).clamp(min=1)
        a = self.fy_row.squeeze(-1) * om.unsqueeze(-1)  # (B, H): (ydot x - xdot y) = f y omega
        r = self._gauss(a.unsqueeze(-1) - self.yaw_shift, self.yaw_scale)  # (B, H, K)
        curve = self._drop((r * w.unsqueeze(-1)).sum(-2))
        value, _ = self._readout(curve, self.yaw_bank, self.yaw_k, False, 0.0)
        return value

    def _reciprocal_depth(self, ratio: Tensor) -> Tensor:
        """layers.tuning.gaussian_readout(ratio, bank, s_V, k, log_space=True, fast=True)."""
        info = torch.finfo(F64)
        u = torch.log(ratio.clamp(min=info.tiny, max=info.max))
        u = u.clamp(self.v_lo, self.v_hi)
        k = self.v_k
        centre = torch.round((u - self.v_g0) / self.v_step).clamp(0, self.v_n - 1).to(torch.long)
        win = centre.unsqueeze(-1) + self.v_win
        logr = -((u.unsqueeze(-1) - self.v_tuned[win]) ** 2) * self.v_scale
        idx = torch.argmax(logr[..., k : k + 3], dim=-1) + k
        best = torch.gather(logr, -1, idx.unsqueeze(-1))
        nb = idx.unsqueeze(-1) + self.v_nb
        w = torch.exp((torch.gather(logr, -1, nb) - best).clamp(min=self.floor))
        mean = (w * self.v_coords[torch.gather(win, -1, nb)]).sum(-1) / w.sum(-1)
        out = torch.exp(mean)
        out = torch.where(ratio <= 0, self.v_bank0, out)
        return torch.where(torch.isposinf(ratio), self.v_bank1, out)

    def _segment(self, m: Tensor, ok: Tensor) -> tuple[Tensor, Tensor]:
        """layers.segmentation.segment of the ``|V|`` map (``m`` is 0 where not ``ok``)."""
        dx = m[..., :, :-2] - m[..., :, 2:]
        gx = dx[..., :-2, :] + 2 * dx[..., 1:-1, :] + dx[..., 2:, :]
        dy = m[..., 2:, :] - m[..., :-2, :]
        gy = dy[..., :, :-2] + 2 * dy[..., :, 1:-1] + dy[..., :, 2:]
        ex = -(gx**2) / self.sx2
        ey = -(gy**2) / self.sy2
        tx = torch.where(ex > self.floor, torch.exp(ex.clamp(min=self.floor)), 0.0)
        ty = torch.where(ey > self.floor, torch.exp(ey.clamp(min=self.floor)), 0.0)
        bad = ~ok
        r = bad[..., :, :-2] | bad[..., :, 1:-1] | bad[..., :, 2:]
        usable = ~(r[..., :-2, :] | r[..., 1:-1, :] | r[..., 2:, :])
        ground = usable & (tx > ty) & (tx > self.eta)
        wall = usable & ~ground & (ty > self.eta)
        pad = torch.nn.functional.pad
        return pad(ground, (1, 1, 1, 1), value=False), pad(wall, (1, 1, 1, 1), value=False)

    def _speed(self, xt: Tensor, yt: Tensor, ground: Tensor) -> tuple[Tensor, Tensor]:
        """layers.flow.translational_speed's ``(v_trans, confidence)``, windowed curve."""
        bsz = xt.shape[0]
        use = ground & (self.y != 0)  # ground pixels are valid already
        count = use.reshape(bsz, -1).sum(-1)
        bi, ii, jj = torch.nonzero(use, as_tuple=True)
        x_t = xt[bi, ii, jj]
        y_t = yt[bi, ii, jj]
        xp = self.x[ii, jj]
        yp = self.y[ii, jj]
        t_norm = torch.hypot(x_t, y_t)
        moving = t_norm > 0
        t_safe = torch.where(moving, t_norm, 1.0)
        r_xy = torch.hypot(xp, yp)
        cos = torch.sign(yp) * (x_t * xp + y_t * yp) / (t_safe * r_xy)
        cos = torch.where(moving, cos, 0.0)
        u = torch.log(t_safe) - torch.log(yp.abs() * r_xy / (self.sp_h * self.f))
        w = cos.abs() / count[bi].clamp(min=1).to(F64)
        rows = bi + bsz * (cos < 0).to(bi.dtype)
        nm = self.sp_logm.shape[0]
        if self.sp_uniform and u.numel():
            # Window of bank entries spanning each row's inputs (weight > 0), plus the
            # read-out neighbours: the curve's argmax and the entries read lie inside it.
            live = w > 0
            umin = torch.full((2 * bsz,), math.inf, dtype=F64).scatter_reduce(
                0, rows, torch.where(live, u, math.inf), "amin"
            )
            umax = torch.full((2 * bsz,), -math.inf, dtype=F64).scatter_reduce(
                0, rows, torch.where(live, u, -math.inf), "amax"
            )
            has = umin <= umax
            pos_lo = torch.where(has, (umin - self.sp_logm[0]) / self.sp_step, 0.0)
            pos_hi = torch.where(has, (umax - self.sp_logm[0]) / self.sp_step, 0.0)
            margin = self.sp_k + 2
            j_lo = (torch.floor(pos_lo.clamp(-1e6, 1e6)) - margin).clamp(0, nm - 1).long()
            j_hi = (torch.ceil(pos_hi.clamp(-1e6, 1e6)) + margin).clamp(0, nm - 1).long()
            width = int((j_hi - j_lo).max()) + 1
            start = j_lo.clamp(max=nm - width)
            cols = start.unsqueeze(-1) + torch.arange(width)  # (2B, width)
            g = self._gauss(u.unsqueeze(-1) - self.sp_logm[cols[rows]], self.sp_scale)
            acc_w = torch.zeros(2 * bsz, width, dtype=F64).index_add_(
                0, rows, g.mul_(w.unsqueeze(-1))
            )
            acc = torch.zeros(2 * bsz, nm, dtype=F64).scatter_(1, cols, acc_w)
        else:
            g = self._gauss(u.unsqueeze(-1) - self.sp_logm, self.sp_scale)
            acc = torch.zeros(2 * bsz, nm, dtype=F64).index_add_(0, rows, g.mul_(w.unsqueeze(-1)))
        inv = self.sp_inverse
        curve = self._drop(torch.where(self.sp_positive, acc[:bsz][:, inv], acc[bsz:][:, inv]))
        # layers.tuning.signed_tuning_readout
        k = self.sp_k
        m = curve.shape[-1]
        idx = torch.argmax(curve, dim=-1)
        peak = torch.gather(curve, -1, idx.unsqueeze(-1)).squeeze(-1)
        nb = (idx.unsqueeze(-1) + torch.arange(-k, k + 1)).clamp(0, m - 1)
        same = self.sp_positive[nb] == self.sp_positive[idx].unsqueeze(-1)
        mean, total = self._mean_around(curve, self.sp_logabs, idx, k, same)
        sign = torch.where(self.sp_positive[idx], 1.0, -1.0).to(F64)
        good = (peak > 0) & (total > 0)
        value = torch.where(good, sign * torch.exp(mean), 0.0)
        return value, torch.where(good, peak, 0.0)

    def _distances(
        self, xt: Tensor, yt: Tensor, wall: Tensor, vt: Tensor, defined: Tensor
    ) -> Tensor:
        """layers.flow.flow_wall_distance's distances (wall pixels are valid already)."""
        j0 = self.j0
        t = self.t
        mag_l = torch.hypot(xt[..., j0], yt[..., j0]).transpose(-1, -2)  # (B, L, H)
        mag_r = torch.hypot(xt[..., j0 + 1], yt[..., j0 + 1]).transpose(-1, -2)
        t_col = (1 - t) * mag_l + t * mag_r
        left = wall[..., j0].transpose(-1, -2)
        right = wall[..., j0 + 1].transpose(-1, -2)
        mask = (left | (t >= 1)) & (right | (t <= 0)) & self.rb_ok & defined.view(-1, 1, 1)
        moving = t_col > 0
        speed = torch.where(defined, vt.abs(), 1.0).view(-1, 1, 1)
        num = speed * self.rb_safe
        den = torch.where(moving, t_col, 1.0) * self.cos_b
        ranges = torch.where(moving, num / den, math.inf)
        # layers.tuning.tuning_curve (log space) and tuning_readout
        ok = torch.isfinite(ranges) & (ranges > 0)
        u = torch.log(torch.where(mask & ok, ranges, 1.0))
        wm = mask.to(F64)
        wm = torch.where(ok, wm, 0.0) / wm.sum(-1, keepdim=True).clamp(min=1)
        r = self._gauss(u.unsqueeze(-1) - self.d_logb, self.d_scale)
        curve = self._drop((r * wm.unsqueeze(-1)).sum(-2))
        value, _ = self._readout(curve, self.d_logb, self.d_k, True, self.d_bank[-1])
        return value

    # ------------------------------------------------------------------ API
    def __call__(self, poses: Tensor, vz: Tensor, om: Tensor) -> Tensor:
        """Trusted ``(N, 3)`` poses and ``(N,)`` speeds -> ``(N, L)`` flow distances."""
        depth, valid = self.caster.render(poses)
        x, y, f = self.x, self.y, self.f
        # torchnav.signals.curvilinear_flow (rendered depth is positive where valid)
        inv = torch.where(valid, 1.0 / torch.where(valid, depth, 1.0), 0.0)
        big_v = (vz - self.offset * om)[:, None, None] * inv
        omega = om[:, None, None]
        xdot = torch.where(valid, big_v * x - omega * self.c_rot / f, 0.0)
        ydot = torch.where(valid, big_v * y - omega * x * y / f, 0.0)
        # eq. 9 and the translational flow (layers.flow.translational_flow)
        om_e = self._yaw(valid, om).reshape(-1, 1, 1)
        xt = xdot - (-om_e * self.c_rot / f)
        yt = ydot - (-om_e * self.xy / f)
        # eq. 10 (layers.flow.reciprocal_depth): invalid pixels read nothing
        ok = valid & self.r_ok
        xt = torch.where(valid, xt, 0.0)
        yt = torch.where(valid, yt, 0.0)
        ratio = torch.where(ok, torch.hypot(xt, yt) / self.r_safe, 1.0)
        mag = torch.where(ok, self._reciprocal_depth(ratio), 0.0)
        xt = torch.where(ok, xt, 0.0)
        yt = torch.where(ok, yt, 0.0)
        ground, wall = self._segment(mag, ok)
        vt, conf = self._speed(xt, yt, ground)
        defined = (conf > 0) & torch.isfinite(vt)
        return self._distances(xt, yt, wall, vt, defined)
