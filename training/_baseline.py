"""The straightforward baseline of the benchmark: one frame at a time, in numpy.

This is the paper's pseudo-code (Tables 3–4, ``PAPER.md`` §3) written the obvious way, so
that ``torchnav bench`` compares the torch implementation against the same work done
without batching: every function takes **one** frame; within a frame the pixels are
vectorised with numpy, but every tuning bank is a Python loop over its entries (one
response map per entry, as the pseudo-code's ``for k = 1 .. N``), the banks are evaluated
in full (all 101 yaw rates, all 245 ``V_k`` for every pixel, all 180 signed speeds, all 99
distances), and nothing is skipped or windowed. The renderer is a per-frame numpy
Möller–Trumbore test of every pixel's ray against every triangle.

It follows the conventions of :mod:`layers` (read-out, validity, degenerate cases, the
exponent floor), so its outputs equal :class:`layers.StereoPerception` and
:class:`layers.FlowPerception` to rounding: ``tests/training/test_bench.py`` checks it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "BaselineFlow",
    "BaselineStereo",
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
    """Disparity -> segmentation -> eq. 8, one frame at a time (numpy).

    Args:
        x: ``(H, W)`` image x coordinates.
        f: Focal length (cm).
        cfg: A :class:`torchnav.config.StereoConfig` (or anything with its fields).
        directions_deg: Visual directions.
    """

    def __init__(self, x: np.ndarray, f: float, cfg: Any, directions_deg=(60.0, 0.0, -60.0)):
        self.x = np.asarray(x, dtype=np.float64)
        self.f = float(f)
        self.cfg = cfg
        self.directions = tuple(float(d) for d in directions_deg)
        lo, hi, n = cfg.distance_bank
        self.bank = _log_bank(lo, hi, n)
        self.cols = _columns(self.x[0], self.f, self.directions)

    def __call__(self, disparity: np.ndarray, valid: np.ndarray) -> dict[str, np.ndarray]:
        """One ``(H, W)`` disparity map -> ``distances``, ``confidence`` ``(L,)``."""
        cfg = self.cfg
        d = np.asarray(disparity, dtype=np.float64)
        ok = np.asarray(valid, dtype=bool) & np.isfinite(d)
        _, wall = _segment(d, ok, cfg.sigma_x, cfg.sigma_y, cfg.eta)
        dist, conf = [], []
        for (j0, t, _), beta in zip(self.cols, self.directions, strict=True):
            samples = (1 - t) * d[:, j0] + t * d[:, j0 + 1]
            mask = (wall[:, j0] | (t >= 1)) & (wall[:, j0 + 1] | (t <= 0)) & (samples > 0)
            ranges = (
                self.f
                * cfg.baseline
                / (np.where(mask, samples, 1.0) * math.cos(math.radians(beta)))
            )
            v, c = _distance(ranges, mask, self.bank, cfg.sigma_distance, cfg.neighbours)
            dist.append(v)
            conf.append(c)
        return {"distances": np.array(dist), "confidence": np.array(conf)}


class BaselineFlow:
    """Flow -> yaw rate -> ``|V|`` -> segmentation -> speed -> distances, one frame at a time.

    Args:
        x, y: ``(H, W)`` image coordinates.
        f: Focal length (cm).
        hcam: Camera height (cm).
        cfg: A :class:`torchnav.config.FlowConfig` (or anything with its fields).
        directions_deg: Visual directions.
    """

    def __init__(
        self,
        x: np.ndarray,
        y: np.ndarray,
        f: float,
        hcam: float,
        cfg: Any,
        directions_deg=(60.0, 0.0, -60.0),
    ):
        self.x = np.asarray(x, dtype=np.float64)
        self.y = np.asarray(y, dtype=np.float64)
        self.f = float(f)
        self.hcam = float(hcam)
        self.cfg = cfg
        self.directions = tuple(float(d) for d in directions_deg)
        lo, hi, n = cfg.yaw_bank_deg
        self.yaw_bank = np.radians(np.linspace(lo, hi, n))
        lo, hi, n = cfg.reciprocal_depth_bank
        self.v_bank = _log_bank(lo, hi, n)
        lo, hi, n = cfg.speed_bank
        pos = _log_bank(lo, hi, n)
        self.speed_bank = np.concatenate([-pos[::-1], pos])
        lo, hi, n = cfg.distance_bank
        self.d_bank = _log_bank(lo, hi, n)
        self.cols = _columns(self.x[0], self.f, self.directions)

    def __call__(self, flow: np.ndarray, valid: np.ndarray) -> dict[str, Any]:
        """One ``(2, H, W)`` flow -> ``distances``, ``confidence``, ``omega``, ``v_trans``."""
        cfg = self.cfg
        x, y, f = self.x, self.y, self.f
        k = cfg.neighbours
        fl = np.asarray(flow, dtype=np.float64)
        ok = np.asarray(valid, dtype=bool) & np.isfinite(fl).all(axis=0)
        xdot = np.where(ok, fl[0], 0.0)
        ydot = np.where(ok, fl[1], 0.0)
        n_ok = max(int(ok.sum()), 1)

        # eq. 9: for every yaw rate of the bank, the residual map and its mean response
        s_om = math.radians(cfg.sigma_yaw_deg)
        a = ydot * x - xdot * y
        yaw_curve = np.zeros(len(self.yaw_bank))
        for i, om in enumerate(self.yaw_bank):
            yaw_curve[i] = (_gauss(a - f * y * om, s_om) * ok).sum() / n_ok
        yaw_curve = np.where(yaw_curve > _DROP, yaw_curve, 0.0)
        omega, _ = _readout(yaw_curve, self.yaw_bank, k, log_space=False, fill=0.0)

        # eq. 10: translational flow; for every V_k the response map of every pixel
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
        for off in range(-k, k + 1):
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

        ground, wall = _segment(mag, okv, cfg.sigma_x, cfg.sigma_y, cfg.eta)

        # eq. 11: every signed speed of the bank against every ground pixel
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
