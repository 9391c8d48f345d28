"""The baselines of the benchmark: the template models one frame at a time, in numpy.

Two independent numpy statements of the paper's pseudo-code (Tables 3–4, ``docs/model.md``):
:class:`BaselineStereo`, :class:`BaselineFlow` (every tuning bank a Python loop over its
entries, banks in full; :func:`render_frame`, a per-frame Möller–Trumbore renderer) and
:class:`VectorizedStereo`, :class:`VectorizedFlow` (whole-array numpy, every bank a
``(pixels, bank)`` broadcast). Both follow the conventions of :mod:`layers` and take its
parameter objects, so their outputs equal :class:`layers.StereoPerception` and
:class:`layers.FlowPerception` to rounding.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from torchnav.rig import DIRECTIONS_DEG

__all__ = [
    "BaselineFlow",
    "BaselineStereo",
    "VectorizedFlow",
    "VectorizedStereo",
    "render_frame",
]

#: ``layers.tuning.exp_floor(float64)``: exponents below it are clamped, averaged curve
#: entries that hold only clamped responses are zero.
_FLOOR = math.log(np.finfo(np.float64).tiny) + 30.0
_DROP = 2 * math.exp(_FLOOR)
#: Barycentric slack of the mesh path (``torchnav.render``) in float64.
_EDGE = 1e-9


def _gauss(z: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(np.maximum(-(z * z) / (2.0 * sigma * sigma), _FLOOR))


def _log_bank(lo: float, hi: float, n: int) -> np.ndarray:
    bank = np.exp(np.linspace(math.log(lo), math.log(hi), n))
    bank[0], bank[-1] = lo, hi
    return bank


def _bank(b: Any) -> np.ndarray:
    """The values of a :class:`layers.Bank` (linear, log or signed log), in numpy."""
    if b.spacing == "linear":
        return np.linspace(b.low, b.high, b.count)
    if b.spacing == "log":
        return _log_bank(b.low, b.high, b.count)
    pos = _log_bank(b.low, b.high, b.count // 2)
    return np.concatenate([-pos[::-1], pos])


def _readout(
    curve: np.ndarray, bank: np.ndarray, k: int, *, log_space: bool, fill: float
) -> tuple[float, float]:
    """Argmax, then the response-weighted mean of the bank at the argmax +- ``k``."""
    i = int(np.argmax(curve))
    peak = float(curve[i])
    lo, hi = max(0, i - k), min(len(bank), i + k + 1)
    w = curve[lo:hi]
    total = float(w.sum())
    if not (peak > 0 and total > 0):
        return fill, 0.0
    c = np.log(bank[lo:hi]) if log_space else bank[lo:hi]
    mean = float((w * c).sum() / total)
    return (math.exp(mean) if log_space else mean), peak


def _segment(m: np.ndarray, ok: np.ndarray, sx: float, sy: float, eta: float):
    """Eqs. 4–7: Sobel correlation, tunings, ground/wall (border and junk pixels excluded)."""
    h, w = m.shape
    clean = np.where(ok, m, 0.0)
    kx = np.array([[1.0, 0.0, -1.0], [2.0, 0.0, -2.0], [1.0, 0.0, -1.0]])
    ky = -kx.T
    gx = np.zeros((h - 2, w - 2))
    gy = np.zeros((h - 2, w - 2))
    usable = np.ones((h - 2, w - 2), dtype=bool)
    for a in range(3):  # the 3 x 3 correlation, one kernel entry at a time
        for b in range(3):
            win = clean[a : a + h - 2, b : b + w - 2]
            gx += kx[a, b] * win
            gy += ky[a, b] * win
            usable &= ok[a : a + h - 2, b : b + w - 2]
    ex = -(gx**2) / (2.0 * sx * sx)
    ey = -(gy**2) / (2.0 * sy * sy)
    tx = np.where(ex > _FLOOR, np.exp(np.maximum(ex, _FLOOR)), 0.0)
    ty = np.where(ey > _FLOOR, np.exp(np.maximum(ey, _FLOOR)), 0.0)
    ground = usable & (tx > ty) & (tx > eta)
    wall = usable & ~ground & (ty > eta)
    pad = ((1, 1), (1, 1))
    return np.pad(ground, pad), np.pad(wall, pad)


def _columns(x_row: np.ndarray, f: float, directions_deg) -> list[tuple[int, float, float]]:
    """Per direction: left pixel column, interpolation weight, image x = f tan(beta)."""
    out = []
    for beta in directions_deg:
        xb = f * math.tan(math.radians(beta))
        j0 = int(np.searchsorted(x_row, xb, side="right")) - 1
        j0 = min(max(j0, 0), len(x_row) - 2)
        t = min(max((xb - x_row[j0]) / (x_row[j0 + 1] - x_row[j0]), 0.0), 1.0)
        out.append((j0, t, xb))
    return out


def _distance(ranges: np.ndarray, mask: np.ndarray, bank: np.ndarray, sd: float, k: int):
    """Eq. 8 / 12: mean over samples of the log-distance tuning, bank entry by entry."""
    count = max(int(mask.sum()), 1)
    ok = mask & np.isfinite(ranges) & (ranges > 0)
    logr = np.log(ranges[ok])
    curve = np.zeros(len(bank))
    for i, d in enumerate(bank):
        curve[i] = _gauss(logr - math.log(d), sd).sum() / count
    curve = np.where(curve > _DROP, curve, 0.0)
    return _readout(curve, bank, k, log_space=True, fill=float(bank[-1]))


class BaselineStereo:
    """Disparity -> segmentation -> eq. 8, one frame at a time (numpy), from the ``(H, W)``
    image x coordinates, the focal length ``f`` (cm), a :class:`layers.StereoParams` and the
    visual directions."""

    def __init__(self, x: np.ndarray, f: float, cfg: Any, directions_deg=DIRECTIONS_DEG):
        self.x = np.asarray(x, dtype=np.float64)
        self.f = float(f)
        self.cfg = cfg
        self.directions = tuple(float(d) for d in directions_deg)
        self.bank = _bank(cfg.distance_bank)
        self.cols = _columns(self.x[0], self.f, self.directions)

    def __call__(self, disparity: np.ndarray, valid: np.ndarray) -> dict[str, np.ndarray]:
        """One ``(H, W)`` disparity map -> ``distances``, ``confidence`` ``(L,)``."""
        cfg = self.cfg
        d = np.asarray(disparity, dtype=np.float64)
        ok = np.asarray(valid, dtype=bool) & np.isfinite(d)
        seg = cfg.segmentation
        _, wall = _segment(d, ok, seg.sigma_x, seg.sigma_y, seg.eta)
        dist, conf = [], []
        for (j0, t, _), beta in zip(self.cols, self.directions, strict=True):
            samples = (1 - t) * d[:, j0] + t * d[:, j0 + 1]
            mask = (wall[:, j0] | (t >= 1)) & (wall[:, j0 + 1] | (t <= 0)) & (samples > 0)
            ranges = (
                self.f
                * cfg.baseline
                / (np.where(mask, samples, 1.0) * math.cos(math.radians(beta)))
            )
            v, c = _distance(ranges, mask, self.bank, cfg.sigma_distance, cfg.neighbors)
            dist.append(v)
            conf.append(c)
        return {"distances": np.array(dist), "confidence": np.array(conf)}


class BaselineFlow:
    """Flow -> yaw rate -> ``|V|`` -> segmentation -> speed -> distances, one frame at a
    time, from the ``(H, W)`` image coordinates, the focal length ``f`` and camera height
    ``hcam`` (cm), a :class:`layers.FlowParams` and the visual directions."""

    def __init__(
        self,
        x: np.ndarray,
        y: np.ndarray,
        f: float,
        hcam: float,
        cfg: Any,
        directions_deg=DIRECTIONS_DEG,
    ):
        self.x = np.asarray(x, dtype=np.float64)
        self.y = np.asarray(y, dtype=np.float64)
        self.f = float(f)
        self.hcam = float(hcam)
        self.cfg = cfg
        self.directions = tuple(float(d) for d in directions_deg)
        self.yaw_bank = np.radians(_bank(cfg.yaw_bank_deg))
        self.v_bank = _bank(cfg.reciprocal_depth_bank)
        self.speed_bank = _bank(cfg.speed_bank)
        self.d_bank = _bank(cfg.distance_bank)
        self.cols = _columns(self.x[0], self.f, self.directions)

    def __call__(self, flow: np.ndarray, valid: np.ndarray) -> dict[str, Any]:
        """One ``(2, H, W)`` flow -> ``distances``, ``confidence``, ``omega``, ``v_trans``."""
        cfg = self.cfg
        y = self.y
        k = cfg.neighbors
        fl = np.asarray(flow, dtype=np.float64)
        ok = np.asarray(valid, dtype=bool) & np.isfinite(fl).all(axis=0)
        xdot = np.where(ok, fl[0], 0.0)
        ydot = np.where(ok, fl[1], 0.0)
        omega = self._yaw_rate(xdot, ydot, ok)
        xt, yt, okv, mag = self._translational(xdot, ydot, ok, omega)
        seg = cfg.segmentation
        ground, wall = _segment(mag, okv, seg.sigma_x, seg.sigma_y, seg.eta)
        v_trans, conf_v = self._speed(xt, yt, ground)

        # eq. 12: per direction, every distance of the bank against the wall samples
        mag_t = np.hypot(xt, yt)
        dist, conf = [], []
        for (j0, t, xb), beta in zip(self.cols, self.directions, strict=True):
            t_col = (1 - t) * mag_t[:, j0] + t * mag_t[:, j0 + 1]
            rb = np.hypot(xb, y[:, 0])
            mask = (wall[:, j0] | (t >= 1)) & (wall[:, j0 + 1] | (t <= 0)) & (rb > 0)
            if conf_v <= 0:
                mask &= False
            moving = t_col > 0
            speed = abs(v_trans) if conf_v > 0 else 1.0
            ranges = np.where(
                moving,
                speed
                * np.where(rb > 0, rb, 1.0)
                / (np.where(moving, t_col, 1.0) * math.cos(math.radians(beta))),
                np.inf,
            )
            v, c = _distance(ranges, mask, self.d_bank, cfg.sigma_distance, k)
            dist.append(v)
            conf.append(c)
        return {
            "distances": np.array(dist),
            "confidence": np.array(conf),
            "omega": omega,
            "v_trans": v_trans,
            "v_trans_confidence": conf_v,
        }

    def _yaw_rate(self, xdot: np.ndarray, ydot: np.ndarray, ok: np.ndarray) -> float:
        """Eq. 9: for every yaw rate of the bank, the residual map and its mean response;
        the read-out yaw rate (rad/frame)."""
        x, y, f = self.x, self.y, self.f
        n_ok = max(int(ok.sum()), 1)
        s_om = math.radians(self.cfg.sigma_yaw_deg)
        a = ydot * x - xdot * y
        yaw_curve = np.zeros(len(self.yaw_bank))
        for i, om in enumerate(self.yaw_bank):
            yaw_curve[i] = (_gauss(a - f * y * om, s_om) * ok).sum() / n_ok
        yaw_curve = np.where(yaw_curve > _DROP, yaw_curve, 0.0)
        omega, _ = _readout(yaw_curve, self.yaw_bank, self.cfg.neighbors, log_space=False, fill=0.0)
        return omega

    def _translational(
        self, xdot: np.ndarray, ydot: np.ndarray, ok: np.ndarray, omega: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Eq. 10: the translational flow and, for every ``V_k``, the response map of every
        pixel; returns ``(xt, yt, valid, V)``."""
        cfg = self.cfg
        x, y, f = self.x, self.y, self.f
        kv = cfg.depth_neighbors
        xt = xdot + omega * (f * f + x * x) / f
        yt = ydot + omega * x * y / f
        r_xy = np.hypot(x, y)
        okv = ok & (r_xy > 0)
        xt = np.where(okv, xt, 0.0)
        yt = np.where(okv, yt, 0.0)
        ratio = np.where(okv, np.hypot(xt, yt) / np.where(r_xy > 0, r_xy, 1.0), 1.0)
        g = np.log(self.v_bank)
        span = 1e3 * (g[-1] - g[0] + 1)
        u = np.clip(
            np.log(np.clip(ratio, np.finfo(np.float64).tiny, None)), g[0] - span, g[-1] + span
        )
        s_v = cfg.sigma_reciprocal_depth
        logr = np.empty((len(g), *u.shape))
        for i, gk in enumerate(g):
            logr[i] = -((u - gk) ** 2) / (2 * s_v * s_v)
        win = np.argmax(logr, axis=0)
        best = np.take_along_axis(logr, win[None], 0)[0]
        num = np.zeros_like(u)
        den = np.zeros_like(u)
        for off in range(-kv, kv + 1):
            j = win + off
            inside = (j >= 0) & (j < len(g))
            jc = np.clip(j, 0, len(g) - 1)
            e = np.take_along_axis(logr, jc[None], 0)[0] - best
            wgt = np.where(inside & (e > _FLOOR), np.exp(np.maximum(e, _FLOOR)), 0.0)
            num += wgt * g[jc]
            den += wgt
        mag = np.exp(num / den)
        mag = np.where(ratio <= 0, self.v_bank[0], mag)
        mag = np.where(okv, mag, 0.0)
        return xt, yt, okv, mag

    def _speed(self, xt: np.ndarray, yt: np.ndarray, ground: np.ndarray) -> tuple[float, float]:
        """Eq. 11: every signed speed of the bank against every ground pixel; returns the
        read-out speed ``v_trans`` (cm/frame) and its confidence."""
        cfg = self.cfg
        x, y, f = self.x, self.y, self.f
        k = cfg.neighbors
        use = ground & (y != 0)
        count = max(int(use.sum()), 1)
        tx, ty, px, py = xt[use], yt[use], x[use], y[use]
        tn = np.hypot(tx, ty)
        rp = np.hypot(px, py)
        cos = np.where(
            tn > 0, np.sign(py) * (tx * px + ty * py) / (np.where(tn > 0, tn, 1.0) * rp), 0.0
        )
        u_s = np.log(np.where(tn > 0, tn, 1.0)) - np.log(np.abs(py) * rp / (self.hcam * f))
        v_curve = np.zeros(len(self.speed_bank))
        for i, vk in enumerate(self.speed_bank):
            rect = np.maximum(math.copysign(1.0, vk) * cos, 0.0)
            v_curve[i] = (rect * _gauss(u_s - math.log(abs(vk)), cfg.sigma_speed)).sum() / count
        v_curve = np.where(v_curve > _DROP, v_curve, 0.0)
        i = int(np.argmax(v_curve))
        peak = float(v_curve[i])
        positive = self.speed_bank > 0
        lo, hi = max(0, i - k), min(len(self.speed_bank), i + k + 1)
        same = positive[lo:hi] == positive[i]
        wv = np.where(same, v_curve[lo:hi], 0.0)
        if peak > 0 and wv.sum() > 0:
            mean = (wv * np.log(np.abs(self.speed_bank[lo:hi]))).sum() / wv.sum()
            v_trans = math.copysign(math.exp(mean), self.speed_bank[i])
            conf_v = peak
        else:
            v_trans, conf_v = 0.0, 0.0
        return v_trans, conf_v


def _readouts(curves: np.ndarray, coords: np.ndarray, k: int, fill: float, log_space: bool,
              allowed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """:func:`_readout` of every row of ``curves`` ``(R, K)`` at once; ``allowed(R, 2k+1)``
    restricts the neighbours (the signed read-out). Returns ``(values, peaks)``."""
    n = curves.shape[-1]
    idx = np.argmax(curves, axis=-1)  # the first maximum, as torch.argmax
    peak = np.take_along_axis(curves, idx[:, None], -1)[:, 0]
    nb = idx[:, None] + np.arange(-k, k + 1)
    inside = (nb >= 0) & (nb < n)
    if allowed is not None:
        inside &= allowed
    nbc = np.clip(nb, 0, n - 1)
    w = np.where(inside, np.take_along_axis(curves, nbc, -1), 0.0)
    total = w.sum(-1)
    mean = (w * coords[nbc]).sum(-1) / np.where(total > 0, total, 1.0)
    value = np.exp(mean) if log_space else mean
    good = (peak > 0) & (total > 0)
    return np.where(good, value, fill), np.where(good, peak, 0.0)


def _mean_curves(u: np.ndarray, w: np.ndarray, coords: np.ndarray, sigma: float) -> np.ndarray:
    """``sum_n w[r, n] exp(-(u[r, n] - coords_k)^2 / (2 sigma^2))`` for every row ``r``: the
    ``(R, N, K)`` responses at once, the exponent clamped at the floor, floor-level entries
    dropped."""
    r = np.exp(np.maximum(-((u[..., None] - coords) ** 2) / (2 * sigma * sigma), _FLOOR))
    curve = (r * w[..., None]).sum(-2)
    return np.where(curve > _DROP, curve, 0.0)


def _vector_distances(ranges: np.ndarray, mask: np.ndarray, bank: np.ndarray, sigma: float,
                      k: int) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Eqs. 8 / 12 for all directions at once: ``ranges, mask (L, H)`` -> ``(L,)`` twice."""
    ok = mask & np.isfinite(ranges) & (ranges > 0)
    u = np.log(np.where(ok, ranges, 1.0))
    w = np.where(ok, 1.0, 0.0) / np.maximum(mask.sum(-1, keepdims=True), 1)
    logb = np.log(bank)
    return _readouts(_mean_curves(u, w, logb, sigma), logb, k, float(bank[-1]), True)


class VectorizedStereo(BaselineStereo):
    """:class:`BaselineStereo` in whole-array numpy: no Python loop over bank entries or
    directions (one frame at a time)."""

    def __init__(self, x: np.ndarray, f: float, cfg: Any, directions_deg=DIRECTIONS_DEG):
        super().__init__(x, f, cfg, directions_deg)
        self.j0 = np.array([c[0] for c in self.cols])
        self.t = np.array([c[1] for c in self.cols])[:, None]
        self.cos_b = np.cos(np.radians(self.directions))[:, None]

    def __call__(self, disparity: np.ndarray, valid: np.ndarray) -> dict[str, np.ndarray]:
        cfg, seg = self.cfg, self.cfg.segmentation
        d = np.asarray(disparity, dtype=np.float64)
        ok = np.asarray(valid, dtype=bool) & np.isfinite(d)
        m = np.where(ok, d, 0.0)
        _, wall = _segment(m, ok, seg.sigma_x, seg.sigma_y, seg.eta)
        t, j0 = self.t, self.j0
        samples = (1 - t) * m[:, j0].T + t * m[:, j0 + 1].T  # (L, H)
        mask = (wall[:, j0].T | (t >= 1)) & (wall[:, j0 + 1].T | (t <= 0)) & (samples > 0)
        ranges = self.f * cfg.baseline / (np.where(mask, samples, 1.0) * self.cos_b)
        dist, conf = _vector_distances(ranges, mask, self.bank, cfg.sigma_distance,
                                       cfg.neighbors)  # fmt: skip
        return {"distances": dist, "confidence": conf}


class VectorizedFlow(BaselineFlow):
    """:class:`BaselineFlow` in whole-array numpy: every bank a ``(pixels, bank)`` broadcast
    (one frame at a time)."""

    def __init__(self, x: np.ndarray, y: np.ndarray, f: float, hcam: float, cfg: Any,
                 directions_deg=DIRECTIONS_DEG):  # fmt: skip
        super().__init__(x, y, f, hcam, cfg, directions_deg)
        self.j0 = np.array([c[0] for c in self.cols])
        self.t = np.array([c[1] for c in self.cols])[:, None]
        self.xb = np.array([c[2] for c in self.cols])[:, None]
        self.cos_b = np.cos(np.radians(self.directions))[:, None]
        self.r_xy = np.hypot(self.x, self.y)
        self.g = np.log(self.v_bank)
        self.positive = self.speed_bank > 0
        self.log_abs = np.log(np.abs(self.speed_bank))

    def __call__(self, flow: np.ndarray, valid: np.ndarray) -> dict[str, Any]:
        cfg, seg = self.cfg, self.cfg.segmentation
        x, y, f = self.x, self.y, self.f
        k, kv = cfg.neighbors, cfg.depth_neighbors
        fl = np.asarray(flow, dtype=np.float64)
        ok = np.asarray(valid, dtype=bool) & np.isfinite(fl).all(axis=0)
        xdot, ydot = np.where(ok, fl[0], 0.0), np.where(ok, fl[1], 0.0)
        # eq. 9: the (pixels, yaw rates) residuals
        a = (ydot * x - xdot * y).reshape(-1, 1)
        z = a - (f * y).reshape(-1, 1) * self.yaw_bank
        s_om = math.radians(cfg.sigma_yaw_deg)
        r = np.exp(np.maximum(-(z * z) / (2 * s_om * s_om), _FLOOR))
        yaw = (r * ok.reshape(-1, 1)).sum(0) / max(int(ok.sum()), 1)
        yaw = np.where(yaw > _DROP, yaw, 0.0)
        (omega,), _ = _readouts(yaw[None], self.yaw_bank, k, 0.0, False)
        # eq. 10: the (pixels, V_k) log responses, read out per pixel
        okv = ok & (self.r_xy > 0)
        xt = np.where(okv, xdot + omega * (f * f + x * x) / f, 0.0)
        yt = np.where(okv, ydot + omega * x * y / f, 0.0)
        ratio = np.where(okv, np.hypot(xt, yt) / np.where(self.r_xy > 0, self.r_xy, 1.0), 1.0)
        g = self.g
        span = 1e3 * (g[-1] - g[0] + 1)
        u = np.clip(np.log(np.clip(ratio, np.finfo(np.float64).tiny, None)), g[0] - span,
                    g[-1] + span).reshape(-1, 1)  # fmt: skip
        s_v = cfg.sigma_reciprocal_depth
        logr = -((u - g) ** 2) / (2 * s_v * s_v)  # (P, K)
        win = np.argmax(logr, axis=1)
        rel = logr - np.take_along_axis(logr, win[:, None], 1)
        nb = win[:, None] + np.arange(-kv, kv + 1)
        inside = (nb >= 0) & (nb < len(g))
        nbc = np.clip(nb, 0, len(g) - 1)
        e = np.take_along_axis(rel, nbc, 1)
        wgt = np.where(inside & (e > _FLOOR), np.exp(np.maximum(e, _FLOOR)), 0.0)
        mag = np.exp((wgt * g[nbc]).sum(1) / wgt.sum(1)).reshape(x.shape)
        mag = np.where(okv, np.where(ratio <= 0, self.v_bank[0], mag), 0.0)
        ground, wall = _segment(mag, okv, seg.sigma_x, seg.sigma_y, seg.eta)
        # eq. 11: the (ground pixels, signed speeds) templates
        use = ground & (y != 0)
        tx, ty, px, py = xt[use], yt[use], x[use], y[use]
        tn, rp = np.hypot(tx, ty), np.hypot(px, py)
        cos = np.where(tn > 0, np.sign(py) * (tx * px + ty * py) / (np.where(tn > 0, tn, 1.0) * rp),
                       0.0)  # fmt: skip
        u_s = np.log(np.where(tn > 0, tn, 1.0)) - np.log(np.abs(py) * rp / (self.hcam * f))
        rect = np.maximum(np.sign(self.speed_bank) * cos[:, None], 0.0)
        gs = np.exp(np.maximum(-((u_s[:, None] - self.log_abs) ** 2) / (2 * cfg.sigma_speed**2),
                               _FLOOR))  # fmt: skip
        v_curve = (rect * gs).sum(0) / max(int(use.sum()), 1)
        v_curve = np.where(v_curve > _DROP, v_curve, 0.0)[None]
        i = int(np.argmax(v_curve[0]))
        nb = np.clip(i + np.arange(-k, k + 1), 0, len(self.speed_bank) - 1)
        same = (self.positive[nb] == self.positive[i])[None]
        (mag_vt,), (conf_v,) = _readouts(v_curve, self.log_abs, k, 0.0, True, same)
        v_trans = math.copysign(mag_vt, self.speed_bank[i]) if conf_v > 0 else 0.0
        # eq. 12: all directions at once
        mag_t = np.hypot(xt, yt)
        t, j0 = self.t, self.j0
        t_col = (1 - t) * mag_t[:, j0].T + t * mag_t[:, j0 + 1].T  # (L, H)
        rb = np.hypot(self.xb, y[:, 0])
        mask = (wall[:, j0].T | (t >= 1)) & (wall[:, j0 + 1].T | (t <= 0)) & (rb > 0)
        mask &= conf_v > 0
        speed = abs(v_trans) if conf_v > 0 else 1.0
        moving = t_col > 0
        ranges = np.where(moving, speed * np.where(rb > 0, rb, 1.0)
                          / (np.where(moving, t_col, 1.0) * self.cos_b), np.inf)  # fmt: skip
        dist, conf = _vector_distances(ranges, mask, self.d_bank, cfg.sigma_distance, k)
        return {"distances": dist, "confidence": conf, "omega": float(omega),
                "v_trans": v_trans, "v_trans_confidence": float(conf_v)}  # fmt: skip


def render_frame(
    triangles: np.ndarray,
    pose: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    f: float,
    hcam: float,
    max_range: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Depth and validity of one frame: every pixel's ray against every triangle (numpy).

    The textbook Möller–Trumbore test (``p = d x e2``, ``det = e1 . p``, ``u``, ``v``,
    ``t``) with the mesh path's edge slack; the depth is the camera ``Z`` of the nearest hit
    within ``max_range`` along the ray, 0 where invalid.
    """
    px, pz, h = (float(v) for v in pose)
    dirs = np.stack([x, y, np.full_like(x, f)], axis=-1).reshape(-1, 3)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    s, c = math.sin(h), math.cos(h)
    world = np.stack(
        [dirs[:, 0] * c + dirs[:, 2] * s, -dirs[:, 1], dirs[:, 2] * c - dirs[:, 0] * s], axis=1
    )
    o = np.array([px, hcam, pz])
    v0, v1, v2 = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(world[:, None, :], e2[None])  # (R, T, 3)
    det = (e1[None] * p).sum(-1)
    nn = np.linalg.norm(np.cross(e1, e2), axis=1)
    par = np.abs(det) <= 1e-12 * nn[None]
    inv = 1.0 / np.where(par, 1.0, det)
    sv = o[None] - v0  # (T, 3)
    u = (sv[None] * p).sum(-1) * inv
    q = np.cross(sv, e1)  # (T, 3)
    v = (world[:, None, :] * q[None]).sum(-1) * inv
    t = (e2 * q).sum(-1)[None] * inv
    hit = ~par & (u >= -_EDGE) & (v >= -_EDGE) & (u + v <= 1 + _EDGE) & (t > 0) & (nn[None] > 0)
    tmin = np.where(hit, t, np.inf).min(axis=1)
    ok = tmin <= max_range
    depth = np.where(ok, tmin * dirs[:, 2], 0.0)
    return depth.reshape(x.shape), ok.reshape(x.shape)
