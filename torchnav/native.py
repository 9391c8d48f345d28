"""Native kernels of the per-step sensors: the environment's hot loop in one C call per step.

The torch fast paths of :mod:`torchnav.fast` are bound by per-operation overhead, not by
arithmetic: with 4 robots one flow step is about 490 torch operations of 1–25 µs each, on
maps of 10 000 pixels. :file:`_native.c` does the same arithmetic as
:class:`torchnav.fast.FastStereo` and :class:`torchnav.fast.FlowFast` (walls scenes only) in
plain loops, one robot after the other, so a step is one call.

Why hand-written C and not a library: of what the project depends on, ``torch.compile``
was measured and gains little here (the per-pixel ``|V|`` read-out and segmentation of 4
frames at 50 x 50: 1.77–1.81 ms compiled against 2.1–2.6 ms eager on this machine, after 12 s
of compiling, 4 s with inductor's cache warm), and numba is not a dependency. The C file
needs no headers beyond the C library, so it builds with the system's C compiler in about a
second and is cached.

- **Build**: on first use, ``$CC`` (default ``cc``) compiles :file:`_native.c` with
  ``-O2 -ffp-contract=off`` (no fused multiply-adds: each product and sum is rounded as in
  torch) and, where they work, ``-march=native -fopenmp-simd`` with glibc's vector
  ``exp``/``log`` (libmvec; the per-pixel ``|V|`` read-out runs 4 pixels at a time); else
  without them. The library goes to ``$TORCHNAV_CACHE`` (default ``~/.cache/torchnav``),
  named by a hash of the source, flags and CPU, written to a temporary file and renamed
  (parallel workers are safe).
- **Opting out**: ``TORCHNAV_NATIVE=0`` uses the torch fast paths. Without a working
  compiler the sensors warn once and use them too; :func:`status` says which is in use.
- **Equality**: every native distance equals the torch path's (hence the reference
  pipeline's) to rounding, 1e-12 relative in the tests: libm's ``exp``, ``log``, ``sin``,
  ``cos`` and ``hypot`` round differently from torch's vectorised ones in the last bits,
  and the window curves' Gaussians come from a recurrence (3 ``exp`` a sample instead of
  one per bank entry; within 5e-12 relative of the direct ``exp`` over a whole bank,
  8e-13 within 10 entries of the sample, measured by replaying it in Python).
  ``tests/torchnav/test_native.py`` checks this on the fixed and random wall scenes, and
  that the environment's states and trajectories are the same on either path; the full
  protocol's metrics are byte for byte those of the torch paths (README).
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "NativeFlow",
    "NativeStereo",
    "NativeTruth",
    "flow_kernel",
    "status",
    "stereo_kernel",
    "truth_kernel",
]

_SOURCE = Path(__file__).with_name("_native.c")
_FLAGS = (
    "-O2", "-fPIC", "-shared", "-std=c11", "-ffp-contract=off", "-fno-fast-math", "-fno-math-errno"
)  # fmt: skip
#: Tried first: this CPU's vector instructions and glibc's vector exp/log (libmvec).
_VECTOR = ("-march=native", "-fopenmp-simd", "-DTN_MVEC")
_F64 = torch.float64

_lib: ctypes.CDLL | None = None
_tried = False
_reason = ""


def _cache_dir() -> Path:
    """``$TORCHNAV_CACHE``, else ``$XDG_CACHE_HOME/torchnav`` or ``~/.cache/torchnav``; a
    folder under the system's temporary directory where that cannot be created or written."""
    env = os.environ.get("TORCHNAV_CACHE")
    if env:
        return Path(env)
    try:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        folder = Path(base) / "torchnav"
        folder.mkdir(parents=True, exist_ok=True)
        if os.access(folder, os.W_OK):
            return folder
    except (OSError, RuntimeError, KeyError):  # no home folder, or not writable
        pass
    return Path(tempfile.gettempdir()) / "torchnav-cache"


def _enabled() -> bool:
    return os.environ.get("TORCHNAV_NATIVE", "1").strip().lower() not in ("0", "false", "no", "off")


def _cpu() -> str:
    """What ``-march=native`` depends on: the CPU's model and flags where Linux says."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor()
    keep = [ln for ln in lines if ln.startswith(("model name", "flags"))]
    return "\n".join(sorted(set(keep)))


def _compile(cc: str, tmp: str) -> None:
    """Compile with the vector flags, or without them where that fails (no libmvec)."""
    errors = []
    for extra, libs in ((_VECTOR, ("-lmvec", "-lm")), ((), ("-lm",))):
        cmd = [cc, *_FLAGS, *extra, "-o", tmp, str(_SOURCE), *libs]
        run = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if run.returncode == 0:
            return
        errors.append(run.stderr.strip()[:300])
    raise OSError(f"{cc} failed: {errors[-1]}")


def _build() -> ctypes.CDLL:
    source = _SOURCE.read_bytes()
    cc = os.environ.get("CC", "cc")
    key = hashlib.sha256(
        source
        + " ".join((cc, *_FLAGS, *_VECTOR, platform.machine(), sys.platform, _cpu())).encode()
    ).hexdigest()[:16]
    folder = _cache_dir()
    target = folder / f"_native-{key}.so"
    if not target.exists():
        if shutil.which(cc) is None:
            raise OSError(f"no C compiler {cc!r} on PATH (set CC)")
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=folder)
        os.close(fd)
        try:
            _compile(cc, tmp)
            os.replace(tmp, target)  # builds of other sources stay: another checkout may use one
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    lib = ctypes.CDLL(str(target))
    truth = lib.tn_ground_truth
    truth.restype = ctypes.c_int
    ptr = ctypes.c_void_p
    truth.argtypes = [ctypes.POINTER(_Caster), ctypes.c_int64, ptr, ctypes.c_int64, ptr, ptr]
    lib.tn_vectorized.restype = ctypes.c_int
    lib.tn_vectorized.argtypes = []
    for name, struct in (("tn_stereo_distances", _Stereo), ("tn_flow_distances", _Flow)):
        fn = getattr(lib, name)
        fn.restype = ctypes.c_int
        speeds = [ctypes.c_void_p] * (2 if name == "tn_flow_distances" else 0)
        fn.argtypes = [ctypes.POINTER(struct), ctypes.c_int64, ptr, *speeds, ptr]
    return lib


def _library() -> ctypes.CDLL | None:
    """The compiled kernels, or ``None`` (disabled, or the build failed: warned once)."""
    global _lib, _tried, _reason
    if not _enabled():
        return None
    if not _tried:
        _tried = True
        try:
            _lib = _build()
            _reason = ""
        except OSError as err:  # no compiler, a failed build, an unloadable library
            _reason = str(err)
            warnings.warn(
                f"torchnav: native sensor kernels unavailable ({_reason}); using the torch "
                "fast paths (TORCHNAV_NATIVE=0 silences this)",
                RuntimeWarning,
                stacklevel=3,
            )
    return _lib


def status() -> dict[str, Any]:
    """Whether the native kernels are used: ``{"native": bool, "vector": bool, "reason":
    str}`` (``vector``: built with this CPU's vector instructions and libmvec's exp/log;
    ``reason``: why not native)."""
    lib = _library()
    if lib is not None:
        return {"native": True, "vector": bool(lib.tn_vectorized()), "reason": ""}
    reason = "TORCHNAV_NATIVE=0" if not _enabled() else _reason
    return {"native": False, "vector": False, "reason": reason}


# ---------------------------------------------------------------------- structures
_P = ctypes.c_void_p
_D = ctypes.c_double
_I = ctypes.c_int64


class _Caster(ctypes.Structure):
    _fields_ = [
        ("nwalls", _I), ("ax", _P), ("az", _P), ("ex", _P), ("ez", _P), ("elen", _P),
        ("height", _D), ("xmin", _D), ("zmin", _D), ("xmax", _D), ("zmax", _D),
        ("edge_tol", _D), ("par_tol", _D),
        ("h", _I), ("c", _I), ("xs", _P), ("ys", _P), ("norm", _P), ("s_floor", _P),
        ("f", _D), ("hcam", _D), ("max_range", _D),
    ]  # fmt: skip


class _Bank(ctypes.Structure):
    _fields_ = [("n", _I), ("k", _I), ("bank", _P), ("step", _D), ("scale", _D), ("q", _D)]


class _Stereo(ctypes.Structure):
    _fields_ = [
        ("cast", _Caster),
        ("fb", _D), ("fb_t", _D), ("sx2", _D), ("sy2", _D), ("eta", _D), ("floor", _D),
        ("drop", _D), ("fill", _D),
        ("ndir", _I), ("pair", _P), ("t", _P), ("cos_b", _P),
        ("dist", _Bank),
    ]  # fmt: skip


class _Flow(ctypes.Structure):
    _fields_ = [
        ("cast", _Caster),
        ("offset", _D), ("f", _D), ("floor", _D), ("drop", _D),
        ("x", _P), ("y", _P), ("c_rot", _P), ("xy", _P), ("r_ok", _P), ("r_safe", _P),
        ("yaw", _Bank), ("fy_row", _P),
        ("v_n", _I), ("v_k", _I), ("v_tuned", _P), ("v_coords", _P),
        ("v_scale", _D), ("v_lo", _D), ("v_hi", _D), ("v_g0", _D), ("v_step", _D),
        ("v_bank0", _D), ("v_bank1", _D),
        ("sx2", _D), ("sy2", _D), ("eta", _D),
        ("speed", _Bank), ("sp_m", _I), ("sp_inverse", _P), ("sp_positive", _P),
        ("sp_logabs", _P), ("y_nonzero", _P), ("sign_y", _P), ("flat_r", _P), ("lterm", _P),
        ("ndir", _I), ("j0", _P), ("t", _P), ("cos_b", _P), ("rb_ok", _P), ("rb_safe", _P),
        ("dist", _Bank), ("dist_fill", _D),
    ]  # fmt: skip


class _Arrays:
    """Keeps the C-contiguous numpy copies that a structure points into alive."""

    def __init__(self) -> None:
        self.keep: list[np.ndarray] = []

    def __call__(self, t: Tensor | np.ndarray | list[float], dtype: Any = np.float64) -> int:
        a = t.detach().cpu().numpy() if isinstance(t, Tensor) else np.asarray(t)
        a = np.ascontiguousarray(a, dtype=dtype).reshape(-1)
        self.keep.append(a)
        return a.ctypes.data


def _bank(arr: _Arrays, bank: Tensor, step: float, sd_scale: Tensor | float, k: int) -> _Bank:
    scale = float(sd_scale)
    q = math.exp(-2.0 * scale * step * step)
    return _Bank(bank.numel(), int(k), arr(bank), float(step), scale, q)


def _caster(arr: _Arrays, caster: Any, columns: Tensor | None) -> _Caster:
    from torchnav.render import _EDGE_TOL, _PARALLEL_TOL, _ColumnGrid

    geom = caster.geometry
    grid = _ColumnGrid(caster.camera, _F64, torch.device("cpu"), columns)
    ax, az, ex, ez, elen = geom.parts
    xmin, zmin, xmax, zmax = geom.floor
    h, c = grid.norm.shape
    return _Caster(
        ax.numel(), arr(ax), arr(az), arr(ex), arr(ez), arr(elen),
        float(geom.height), xmin, zmin, xmax, zmax, _EDGE_TOL[_F64], _PARALLEL_TOL[_F64],
        h, c, arr(grid.xs), arr(grid.ys), arr(grid.norm), arr(grid.s_floor),
        float(grid.f), float(grid.hcam), float(grid.max_range),
    )  # fmt: skip


def _usable(fast: Any, steps: tuple[float | None, ...]) -> ctypes.CDLL | None:
    caster = fast.caster
    if not (caster.walls_images and caster.geometry is not None) or None in steps:
        return None  # the mesh path, or a bank that is not uniformly spaced
    return _library()


def _poses_arg(poses: Tensor) -> np.ndarray:
    return np.ascontiguousarray(poses.detach().cpu().numpy(), dtype=np.float64)


class NativeStereo:
    """:class:`torchnav.fast.FastStereo` in one C call (see the module docstring)."""

    def __init__(self, fast: Any, lib: ctypes.CDLL) -> None:
        self._source = fast
        arr = self._arrays = _Arrays()
        n_dir = fast.t.shape[0]
        self._fn = lib.tn_stereo_distances
        self.ndir = n_dir
        self._s = _Stereo(
            _caster(arr, fast.caster, torch.tensor(fast.columns, dtype=torch.long)),
            float(fast.fb), float(fast.fb_t), float(fast.sx2), float(fast.sy2),
            float(fast.eta), float(fast.floor), float(fast.drop), float(fast.bank[-1]),
            n_dir, arr(fast.pair, np.int64), arr(fast.t), arr(fast.cos_b),
            _bank(arr, fast.logb, fast.step, fast.scale, fast.k),
        )  # fmt: skip

    def __reduce__(self) -> tuple[Any, ...]:
        # ctypes pointers do not pickle: a copy builds its kernel again (or runs the torch
        # path where the copy's process cannot)
        return (stereo_kernel, (self._source,))

    def __call__(self, poses: Tensor) -> Tensor:
        """``(N, 3)`` trusted float64 poses -> ``(N, L)`` distances."""
        p = _poses_arg(poses)
        out = np.empty((p.shape[0], self.ndir), dtype=np.float64)
        if self._fn(ctypes.byref(self._s), p.shape[0], p.ctypes.data, out.ctypes.data) != 0:
            raise MemoryError("torchnav native stereo kernel: out of memory")
        return torch.from_numpy(out)


class NativeFlow:
    """:class:`torchnav.fast.FlowFast` in one C call (see the module docstring)."""

    def __init__(self, fast: Any, lib: ctypes.CDLL) -> None:
        self._source = fast
        arr = self._arrays = _Arrays()
        u8 = np.uint8
        n_dir = fast.t.shape[0]
        self._fn = lib.tn_flow_distances
        self.ndir = n_dir
        self._s = _Flow(
            _caster(arr, fast.caster, None),
            float(fast.offset), float(fast.f), float(fast.floor), float(fast.drop),
            arr(fast.x), arr(fast.y), arr(fast.c_rot), arr(fast.xy), arr(fast.r_ok, u8),
            arr(fast.r_safe),
            _bank(arr, fast.yaw_bank, fast.yaw_step, fast.yaw_scale, fast.yaw_k),
            arr(fast.fy_row),
            fast.v_n, fast.v_k, arr(fast.v_tuned), arr(fast.v_coords),
            float(fast.v_scale), float(fast.v_lo), float(fast.v_hi), float(fast.v_g0),
            float(fast.v_step), float(fast.v_bank0), float(fast.v_bank1),
            float(fast.sx2), float(fast.sy2), float(fast.eta),
            _bank(arr, fast.sp_logm, fast.sp_step, fast.sp_scale, fast.sp_k),
            fast.sp_bank.numel(), arr(fast.sp_inverse, np.int64), arr(fast.sp_positive, u8),
            arr(fast.sp_logabs), arr(fast.y_nonzero, u8), arr(fast.flat_sign_y),
            arr(fast.flat_r), arr(fast.flat_lterm),
            n_dir, arr(fast.pair[:n_dir], np.int64), arr(fast.t), arr(fast.cos_b),
            arr(fast.rb_ok, u8), arr(fast.rb_safe),
            _bank(arr, fast.d_logb, fast.d_step, fast.d_scale, fast.d_k), float(fast.d_bank[-1]),
        )  # fmt: skip

    def __reduce__(self) -> tuple[Any, ...]:
        return (flow_kernel, (self._source,))

    def __call__(self, poses: Tensor, vz: Tensor, om: Tensor) -> Tensor:
        """Trusted ``(N, 3)`` poses and ``(N,)`` speeds -> ``(N, L)`` flow distances."""
        p = _poses_arg(poses)
        v = np.ascontiguousarray(vz.detach().cpu().numpy(), dtype=np.float64)
        w = np.ascontiguousarray(om.detach().cpu().numpy(), dtype=np.float64)
        out = np.empty((p.shape[0], self.ndir), dtype=np.float64)
        args = (p.shape[0], p.ctypes.data, v.ctypes.data, w.ctypes.data, out.ctypes.data)
        if self._fn(ctypes.byref(self._s), *args) != 0:
            raise MemoryError("torchnav native flow kernel: out of memory")
        return torch.from_numpy(out)


class NativeTruth:
    """:meth:`torchnav.fast.SceneCaster.ground_truth` (the walls path) in one C call."""

    def __init__(self, caster: Any, beta: Tensor, lib: ctypes.CDLL) -> None:
        self._source = (caster, beta)
        self._arrays = _Arrays()
        self._fn = lib.tn_ground_truth
        self._beta = np.ascontiguousarray(beta.numpy(), dtype=np.float64)
        self._c = _caster(self._arrays, caster, torch.zeros(1, dtype=torch.long))

    def __reduce__(self) -> tuple[Any, ...]:
        return (truth_kernel, self._source)

    def __call__(self, poses: Tensor) -> Tensor:
        """``(N, 3)`` trusted float64 poses -> ``(N, K)`` ranges."""
        p = _poses_arg(poses)
        nb = self._beta.shape[0]
        out = np.empty((p.shape[0], nb), dtype=np.float64)
        self._fn(ctypes.byref(self._c), p.shape[0], p.ctypes.data, nb, self._beta.ctypes.data,
                 out.ctypes.data)  # fmt: skip
        return torch.from_numpy(out)


def truth_kernel(caster: Any, beta: Tensor) -> NativeTruth | None:
    """The native twin of a walls scene's ground truth, ``None`` for a mesh scene (or
    disabled, or no compiler)."""
    if caster.geometry is None:
        return None
    lib = _library()
    return None if lib is None else NativeTruth(caster, beta, lib)


def stereo_kernel(fast: Any) -> NativeStereo | None:
    """The native twin of a :class:`torchnav.fast.FastStereo`, ``None`` where it cannot run
    (a mesh scene, a non-uniform bank, disabled or no compiler)."""
    lib = _usable(fast, (fast.step,))
    return None if lib is None else NativeStereo(fast, lib)


def flow_kernel(fast: Any) -> NativeFlow | None:
    """The native twin of a :class:`torchnav.fast.FlowFast`, ``None`` where it cannot run."""
    lib = _usable(fast, (fast.yaw_step, fast.sp_step, fast.d_step))
    return None if lib is None else NativeFlow(fast, lib)
