"""The ``native`` backend of :mod:`layers.backends`, and how its C code is built and loaded.

:file:`_native.c` does the arithmetic of the distance-only pipelines in plain loops, a frame
at a time, a batch per call; :file:`_native.h` declares its parameter layout, which `cffi
<https://cffi.readthedocs.io>`_ fills by field name from the model's plan (a field missing
on either side is an error). C rather than ``torch.compile`` (little gain on these chains of
scalar branches) or numba (a JIT compile of seconds in every worker).

- **Build** (:func:`build_library`): ``$CC`` (default ``cc``) with ``-O2 -ffp-contract=off``
  (each product and sum rounded as in torch) and, where they work, ``-march=native
  -fopenmp-simd`` with glibc's vector ``exp``/``log`` (``TORCHNAV_NATIVE_VECTOR=0``: never);
  the library is named by a hash of the source, header, flags and CPU.
- **Cache** (:func:`cache_dir`): ``$TORCHNAV_CACHE``, else ``$XDG_CACHE_HOME/torchnav`` or
  ``~/.cache/torchnav``, used only if it is a real folder of the user's, writable by nobody
  else (else a private temporary folder); a library is loaded only if it is a regular file
  of the user's writable by nobody else, and rebuilt otherwise (with a warning).
- ``TORCHNAV_NATIVE=0`` disables it; without a compiler it is unavailable (:func:`status`
  says why, ``auto`` runs ``torch``). A batch is split over ``torch.get_num_threads()``
  threads (the call releases the GIL); a frame's result does not depend on its batch.
"""

from __future__ import annotations

import atexit
import hashlib
import math
import os
import platform
import shutil
import stat
import subprocess
import sys
import tempfile
import threading
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from layers.checks import TorchnavError
from layers.flow import FlowPlan
from layers.params import FlowParams, StereoParams
from layers.stereo import StereoPlan
from layers.tuning import BankPlan, exp_floor, uniform_step

__all__ = [
    "CStruct", "FlowKernel", "NativeBuildError", "StereoKernel", "available", "build_library",
    "cache_dir", "forget_libraries", "kernel", "library", "library_reason", "load_library",
    "status", "supports", "why_not",
]  # fmt: skip

_HERE = Path(__file__).parent
_FLAGS = (
    "-O2", "-fPIC", "-shared", "-std=c11", "-ffp-contract=off", "-fno-fast-math",
    "-fno-math-errno",
)  # fmt: skip
#: Tried first: this CPU's vector instructions and glibc's vector exp/log (libmvec).
_VECTOR = ("-march=native", "-fopenmp-simd", "-DTN_MVEC")
_F64 = torch.float64


class NativeBuildError(TorchnavError, OSError):
    """The native code cannot be built or loaded (no compiler, a failed build, no cffi)."""


def _flag(name: str) -> bool:
    """Whether the switch ``name`` is on (unset, or anything but ``0``/``false``/``no``/``off``)."""
    return os.environ.get(name, "1").strip().lower() not in ("0", "false", "no", "off")


def _cpu() -> str:
    """What ``-march=native`` depends on: the CPU's model and flags where Linux says."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor()
    keep = [ln for ln in lines if ln.startswith(("model name", "flags"))]
    return "\n".join(sorted(set(keep)))


def _private(path: Path, *, folder: bool) -> bool:
    """Whether ``path`` is a real folder (``folder``) or regular file, not a link, owned by
    this user and writable by nobody else."""
    try:
        st = os.lstat(path)
    except OSError:
        return False
    kind = stat.S_ISDIR(st.st_mode) if folder else stat.S_ISREG(st.st_mode)
    mine = not hasattr(os, "getuid") or st.st_uid == os.getuid()
    return kind and mine and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)


def cache_dir() -> Path | None:
    """The user's cache folder for compiled libraries (see the module), made private where
    it is new; ``None`` where it is another user's, writable by others, or cannot be made."""
    env = os.environ.get("TORCHNAV_CACHE")
    try:
        if env:
            folder = Path(env)
        else:
            base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
            folder = Path(base) / "torchnav"
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    except (OSError, RuntimeError, KeyError):  # no home folder, or not writable
        return None
    return folder if _private(folder, folder=True) and os.access(folder, os.W_OK) else None


_scratch: list[Path] = []
_scratch_lock = threading.Lock()


def _scratch_dir() -> Path:
    """A private temporary folder of this process (mode 0700), removed at exit."""
    with _scratch_lock:
        if not _scratch:
            _scratch.append(Path(tempfile.mkdtemp(prefix="torchnav-native-")))
            atexit.register(shutil.rmtree, _scratch[0], True)
        return _scratch[0]


def _compile(cc: str, sources: Sequence[Path], include: Path, out: Path) -> bool:
    """Compile ``sources`` into ``out``; returns whether the vector build was the one made."""
    errors = []
    tries = [(_VECTOR, ("-lmvec", "-lm"))] if _flag("TORCHNAV_NATIVE_VECTOR") else []
    for extra, libs in (*tries, ((), ("-lm",))):
        cmd = [cc, *_FLAGS, *extra, f"-I{include}", "-o", str(out), *map(str, sources), *libs]
        run = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if run.returncode == 0:
            return bool(extra)
        errors.append(run.stderr.strip()[:300])
    raise NativeBuildError(f"{cc} failed: {errors[-1]}")


def _build_into(folder: Path, name: str, key: str, cc: str, sources: Sequence[Path],
                header: Path) -> Path:  # fmt: skip
    target = folder / f"{name}-{key}.so"
    if target.exists() and _private(target, folder=False):
        return target
    if target.exists() or target.is_symlink():
        warnings.warn(f"torchnav: not loading {target}: it is not a private file of this "
                      "user; building it again", RuntimeWarning, stacklevel=4)  # fmt: skip
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=folder)
    os.close(fd)
    try:
        _compile(cc, sources, header.parent, Path(tmp))
        os.chmod(tmp, 0o700)
        os.replace(tmp, target)  # builds of other sources stay: another checkout may use one
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def build_library(name: str, sources: Sequence[Path], header: Path) -> tuple[Any, Any]:
    """Build (or find cached) and load the C library ``name`` (file ``<name>-<hash>.so``) of
    ``sources``; ``header`` holds plain declarations, included by them and read by cffi.

    Returns:
        ``(ffi, lib)``: the :class:`cffi.FFI` of the header and the loaded library.

    Raises:
        NativeBuildError: disabled, cffi or a compiler missing, or the build failed.
    """
    if not _flag("TORCHNAV_NATIVE"):
        raise NativeBuildError("disabled by TORCHNAV_NATIVE=0")
    try:
        import cffi
    except ImportError:
        raise NativeBuildError("cffi is not installed (pip install 'torchnav[native]')") from None
    cc = os.environ.get("CC", "cc")
    text = header.read_text()
    blob = b"".join(p.read_bytes() for p in sources) + text.encode()
    flags = " ".join((cc, *_FLAGS, *_VECTOR, str(_flag("TORCHNAV_NATIVE_VECTOR"))))
    meta = " ".join((flags, platform.machine(), sys.platform, _cpu())).encode()
    key = hashlib.sha256(blob + meta).hexdigest()[:16]
    if shutil.which(cc) is None:
        raise NativeBuildError(f"no C compiler {cc!r} on PATH (set CC)")
    folder = cache_dir()
    if folder is None:
        folder = _scratch_dir()
    path = _build_into(folder, name, key, cc, sources, header)
    if not _private(path, folder=False):  # replaced since it was checked: never load it
        path = _build_into(_scratch_dir(), name, key, cc, sources, header)
    ffi = cffi.FFI()
    ffi.cdef(text)
    try:
        return ffi, ffi.dlopen(str(path))
    except OSError as err:
        raise NativeBuildError(f"cannot load {path}: {err}") from None


_loaded: dict[str, tuple[tuple[Any, Any] | None, str]] = {}
_loaded_lock = threading.Lock()


def load_library(name: str, sources: Sequence[Path], header: Path) -> tuple[Any, Any] | None:
    """:func:`build_library`'s ``(ffi, lib)``, built once per process and ``name`` (also
    ``torchnav``'s C code); ``None`` where disabled or failed (:func:`library_reason`)."""
    with _loaded_lock:
        if name not in _loaded:
            try:
                _loaded[name] = (build_library(name, sources, header), "")
            except NativeBuildError as err:
                _loaded[name] = (None, str(err))
    return _loaded[name][0]


def library_reason(name: str) -> str:
    """Why :func:`load_library` returned ``None`` for ``name`` (empty where it loaded or
    was not tried)."""
    return _loaded[name][1] if name in _loaded else ""


def forget_libraries() -> None:
    """Forget what :func:`load_library` loaded or failed to build in this process, so that
    its next call looks again (after the environment or the cache has changed)."""
    with _loaded_lock:
        _loaded.clear()


_NAME = "layers-native"


def library() -> tuple[Any, Any] | None:
    """``(ffi, lib)`` of the compiled kernels (:func:`load_library`), or ``None`` (disabled,
    or the build failed)."""
    if not _flag("TORCHNAV_NATIVE"):
        return None
    return load_library(_NAME, [_HERE / "_native.c"], _HERE / "_native.h")


def available() -> bool:
    """Whether the native backend can run here (enabled, and the library built)."""
    return library() is not None


def status() -> dict[str, Any]:
    """``{"native": bool, "vector": bool, "reason": str}``: whether the backend is available,
    built with the vector instructions and exp/log, and why not where it is unavailable."""
    got = library()
    if got is not None:
        return {"native": True, "vector": bool(got[1].tn_vectorized()), "reason": ""}
    reason = library_reason(_NAME) if _flag("TORCHNAV_NATIVE") else "disabled by TORCHNAV_NATIVE=0"
    return {"native": False, "vector": False, "reason": reason}


def supports(params: StereoParams | FlowParams) -> bool:
    """Whether the native backend runs these parameters here: it needs uniform banks (the
    distance, ``|V|`` and speed-magnitude banks in log space, the yaw bank)."""
    banks = [torch.log(params.distance_bank.values())]
    if isinstance(params, FlowParams):
        speeds = params.speed_bank.values()
        banks += [params.yaw_bank_deg.values(), torch.log(params.reciprocal_depth_bank.values()),
                  torch.log(speeds[speeds > 0])]  # fmt: skip
    return all(uniform_step(c, 1e-6) is not None for c in banks) and available()


def why_not(ok: bool) -> str:
    """Why the native backend cannot run (for an error message); empty where it can."""
    if ok:
        return ""
    info = status()
    return info["reason"] or "it needs uniformly spaced banks"


class CStruct:
    """A C structure of the header filled by field name, with the arrays it points into."""

    def __init__(self, ffi: Any, kind: str, values: dict[str, Any]) -> None:
        self.ffi = ffi
        self.keep: list[np.ndarray] = []
        self.ptr = ffi.new(f"{kind} *")
        self._fill(self.ptr[0], kind, values)

    def _fill(self, target: Any, kind: str, values: dict[str, Any]) -> None:
        fields = dict(self.ffi.typeof(kind).fields)
        missing = sorted(set(fields) - set(values))
        extra = sorted(set(values) - set(fields))
        if missing or extra:
            raise NativeBuildError(f"{kind}: fields {missing} not given, {extra} not in the header")
        for name, field in fields.items():
            value = values[name]
            ctype = field.type
            if ctype.kind == "struct":
                self._fill(getattr(target, name), ctype.cname, value)
            elif ctype.kind == "pointer":
                setattr(target, name, self._array(value, ctype.item.cname))
            else:
                setattr(target, name, int(value) if "int" in ctype.cname else float(value))

    def _array(self, value: Tensor | np.ndarray, cname: str) -> Any:
        dtype = {"double": np.float64, "int64_t": np.int64, "uint8_t": np.uint8}[cname]
        a = value.detach().cpu().numpy() if isinstance(value, Tensor) else np.asarray(value)
        a = np.ascontiguousarray(a, dtype=dtype).reshape(-1)
        self.keep.append(a)
        return self.ffi.cast(f"{cname} *", a.ctypes.data)


def _bank(b: BankPlan) -> dict[str, Any]:
    """A :class:`BankPlan` as the header's ``tn_bank``."""
    assert b.step is not None
    return {"n": b.coords.numel(), "k": b.neighbors, "bank": b.coords, "step": b.step,
            "scale": b.scale, "q": float(np.exp(-2.0 * b.scale * b.step * b.step))}  # fmt: skip


_FLOOR = exp_floor(_F64)
_DROP = 2 * float(np.exp(_FLOOR))


#: Pixels per call below which a batch runs on one thread (a thread pool costs ~0.1 ms).
_THREAD_PIXELS = 1 << 16
_POOL: dict[int, ThreadPoolExecutor] = {}  # threads -> the pool kept for them


def _pool(threads: int) -> ThreadPoolExecutor:
    """A pool of ``threads`` threads, kept between calls (a new one costs more than a few
    hundred stereo frames; a child after ``fork`` starts without)."""
    if threads not in _POOL:
        _POOL[threads] = ThreadPoolExecutor(threads, thread_name_prefix="torchnav-native")
    return _POOL[threads]


os.register_at_fork(after_in_child=_POOL.clear)


class _Kernel:
    """A native kernel with its filled structure; large batches split over torch's threads."""

    def __init__(self, plan: Any, kind: str, values: dict[str, Any], ndir: int) -> None:
        got = library()
        if got is None:
            raise NativeBuildError(status()["reason"])
        self.plan = plan
        self.ffi, self.lib = got
        self.struct = CStruct(self.ffi, kind, values)
        self.ndir = ndir

    def __reduce__(self) -> tuple[Any, ...]:
        # cffi pointers do not pickle: a copy builds its structure again
        return (type(self), (self.plan,))

    def _run(
        self, call: Callable[..., int], n: int, pixels: int, confidence: bool, variance: bool
    ) -> tuple[Tensor, Tensor | None, Tensor | None]:
        """``call(i, j, out, conf, var)`` over frames ``[i, j)`` with C pointers to rows
        ``i`` of ``out`` ``(n, L)`` float64 and, with ``confidence`` and ``variance``, of
        ``conf`` and ``var`` (else ``NULL``)."""
        out = torch.empty((n, self.ndir), dtype=_F64)
        conf, var = (torch.empty((n, self.ndir), dtype=_F64) if on else None
                     for on in (confidence, variance))  # fmt: skip
        cast, row = self.ffi.cast, 8 * self.ndir

        def at(t: Tensor | None, i: int) -> Any:
            return self.ffi.NULL if t is None else cast("double *", t.data_ptr() + row * i)

        def rows(i: int, j: int) -> int:
            return call(i, j, at(out, i), at(conf, i), at(var, i))

        threads = min(torch.get_num_threads(), n) if n * pixels >= _THREAD_PIXELS else 1
        if threads <= 1:
            codes = [rows(0, n)] if n else []
        else:
            step = -(-n // threads)
            codes = list(_pool(threads).map(lambda i: rows(i, min(n, i + step)), range(0, n, step)))
        if any(codes):
            raise MemoryError(f"torchnav native kernel {type(self).__name__}: out of memory")
        return out, conf, var

    @staticmethod
    def _result(outputs: tuple[Tensor | None, ...], dtype: torch.dtype) -> Any:
        """The outputs that were asked for, in ``dtype``: one tensor alone, else a tuple."""
        got = tuple(t.to(dtype) for t in outputs if t is not None)
        return got if len(got) > 1 else got[0]


def _f64(t: Tensor, dtype: torch.dtype = _F64) -> Tensor:
    """A contiguous CPU copy of ``t`` in ``dtype`` (float64, or bool: a ``uint8_t`` array);
    ``t`` itself where it already is one."""
    if t.dtype is dtype and not t.requires_grad and t.is_contiguous() and not t.is_cuda:
        return t
    return t.detach().to(device="cpu", dtype=dtype).contiguous()


class StereoKernel(_Kernel):
    """The native stereo pipeline (distances only) of one float64 :class:`StereoPlan`."""

    def __init__(self, plan: StereoPlan) -> None:
        cols, d, seg = plan.crop_columns, plan.distance, plan.segmentation
        ndir = cols.column.numel()
        values = {
            "h": plan.x.shape[0], "c": plan.crop.numel(), "fb": float(plan.fb),
            "sx2": float(seg.two_var_x), "sy2": float(seg.two_var_y), "eta": float(seg.eta),
            "floor": _FLOOR, "drop": _DROP, "fill": float(d.bank[-1]), "ndir": ndir,
            "pair": torch.cat([cols.column, cols.column + 1]), "t": cols.weight,
            "cos_b": plan.cos_b.reshape(-1), "dist": _bank(d),
        }  # fmt: skip
        super().__init__(plan, "tn_stereo", values, ndir)

    def __call__(
        self, disparity: Tensor, valid: Tensor, confidence: bool = False, variance: bool = False
    ) -> Any:
        """``(B, H, C)`` cropped disparity and validity -> ``(B, L)`` distances; with
        ``confidence`` and ``variance`` also the confidences and the variances (eqs. R1–R3),
        in that order."""
        d, v = _f64(disparity), _f64(valid, torch.bool)
        cast, fn, s = self.ffi.cast, self.lib.tn_stereo_distances, self.struct.ptr
        per = d[0].numel() if d.shape[0] else 0
        dp, vp = d.data_ptr(), v.data_ptr()

        def call(i: int, j: int, out: Any, conf: Any, var: Any) -> int:
            return fn(s, j - i, cast("double *", dp + 8 * i * per),
                      cast("uint8_t *", vp + i * per), out, conf, var)  # fmt: skip

        outputs = self._run(call, d.shape[0], per, confidence, variance)
        return self._result(outputs, disparity.dtype)


class FlowKernel(_Kernel):
    """The native flow pipeline (distances only) of one float64 :class:`FlowPlan`."""

    def __init__(self, plan: FlowPlan) -> None:
        p = plan
        x, y = p.x, p.y
        h, w = x.shape
        r_ok = p.r_xy > 0
        dp, win, sp, seg = p.depth, p.depth.window, p.speed, p.segmentation
        assert win is not None and p.columns is not None and p.cos_b is not None
        cols = p.columns
        rb = torch.hypot(cols.x.unsqueeze(-1), y[:, 0])  # (L, H)
        ndir = cols.column.numel()
        span = 1e3 * (dp.coords[-1] - dp.coords[0] + 1)
        values = {
            "h": h, "w": w, "f": p.f, "floor": _FLOOR, "drop": _DROP, "x": x, "y": y,
            "c_rot": p.c_rot, "xy": p.xy, "fy": p.f * y, "r_ok": r_ok,
            "r_safe": torch.where(r_ok, p.r_xy, 1.0), "yaw": _bank(p.yaw),
            "v_n": dp.bank.numel(), "v_k": dp.neighbors, "v_tuned": win.tuned,
            "v_coords": win.coords, "v_scale": dp.scale,
            "v_lo": float(dp.coords[0] - span), "v_hi": float(dp.coords[-1] + span),
            "v_g0": float(win.g0), "v_step": win.step, "v_bank0": float(dp.bank[0]),
            "v_bank1": float(dp.bank[-1]), "sx2": float(seg.two_var_x),
            "sy2": float(seg.two_var_y), "eta": float(seg.eta), "speed": _bank(sp.mags),
            "sp_m": sp.positive.numel(), "sp_inverse": sp.inverse, "sp_positive": sp.positive,
            "sp_logabs": sp.log_abs, "y_nonzero": p.y_nonzero, "sign_y": torch.sign(y),
            "lterm": torch.log(y.abs() * torch.hypot(x, y) / (float(p.hcam) * p.f)),
            "ndir": ndir, "j0": cols.column, "t": cols.weight, "cos_b": p.cos_b.reshape(-1),
            "rb_ok": rb > 0, "rb_safe": torch.where(rb > 0, rb, 1.0), "dist": _bank(p.distance),
            "dist_fill": float(p.distance.bank[-1]), "no_ground": int(p.bound is not None),
            "bound": p.bound if p.bound is not None else torch.full((ndir, h), math.inf),
            "calibrate": int(p.calibration_rate is not None),
            "cal_rate": p.calibration_rate or 0.0,
        }  # fmt: skip
        super().__init__(plan, "tn_flow", values, ndir)

    def __call__(
        self, flow: Tensor, valid: Tensor, omega: Tensor | None = None, confidence: bool = False
    ) -> Any:
        """``(B, 2, H, W)`` flow and ``(B, H, W)`` validity -> ``(B, L)`` distances; ``omega``
        ``(B,)``: the yaw rate of eq. 3's analytic flow (eq. 9 by rows), or ``None``; with
        ``confidence``, ``(distances, confidences)``."""
        d, c, _, _ = self.run(flow, valid, omega, confidence)
        return d if c is None else (d, c)

    def run(
        self, flow: Tensor, valid: Tensor, omega: Tensor | None = None, confidence: bool = False,
        known_speed: Tensor | None = None, previous: Tensor | None = None,
        variance: bool = False,
    ) -> tuple[Tensor, Tensor | None, Tensor | None, Tensor | None]:  # fmt: skip
        """:meth:`__call__`'s ``(distances, confidences, variances, height ratios)``, each
        ``None`` where not asked for; a calibrating plan reads ``known_speed`` and
        ``previous`` ``(B,)`` (or ``None``) and gives the ratios ``(B,)``, and the variances
        (eqs. R1, R2, R4, R5) read ``known_speed`` too
        (:meth:`layers.FlowPerception.distances`)."""
        fl, v = _f64(flow), _f64(valid, torch.bool)
        n = v.shape[0]
        om, kn, pr = (None if t is None else _f64(t.reshape(-1)) for t in (omega, known_speed,
                                                                           previous))  # fmt: skip
        calibrate = self.plan.calibration_rate is not None
        ratio = torch.full((n,), math.nan, dtype=_F64) if calibrate else None
        cast, fn, s = self.ffi.cast, self.lib.tn_flow_distances, self.struct.ptr
        per = v[0].numel() if n else 0
        fp, vp = fl.data_ptr(), v.data_ptr()
        null = self.ffi.NULL

        def row(t: Tensor | None, i: int) -> Any:
            return null if t is None else cast("double *", t.data_ptr() + 8 * i)

        def call(i: int, j: int, out: Any, conf: Any, var: Any) -> int:
            return fn(s, j - i, cast("double *", fp + 16 * i * per),
                      cast("uint8_t *", vp + i * per), row(om, i), row(kn, i), row(pr, i), out,
                      conf, var, row(ratio, i))  # fmt: skip

        # eq. 9 over every pixel costs a bank's worth of exponentials per pixel
        pixels = per * (1 if om is not None else 100)
        out, conf, var = self._run(call, n, pixels, confidence, variance)
        return tuple(None if t is None else t.to(flow.dtype) for t in (out, conf, var, ratio))  # type: ignore[return-value]


def kernel(plan: StereoPlan | FlowPlan) -> StereoKernel | FlowKernel:
    """The native kernel of a float64 CPU plan (raises :class:`NativeBuildError` if the
    backend is unavailable)."""
    return StereoKernel(plan) if isinstance(plan, StereoPlan) else FlowKernel(plan)
