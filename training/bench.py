"""``torchnav bench``: frames per second of rendering and perception, environment steps/s.

:func:`run_bench` measures, in one run and on this machine (``docs/benchmarks.md`` explains
each entry and keeps the measured tables): ``render``/``render_mesh`` (frames/s of
:func:`torchnav.render.render_depth`), ``perception`` (per backend of
:mod:`layers.backends` and batch), ``baseline`` and ``ratio`` (the numpy baselines of
:mod:`training.baselines`), ``exp_bound``, ``env`` (robot steps/s per sensor and backend),
``image_sensors``, ``learners``, ``trimesh``, ``load``/``early_load`` (whether the machine
was busy; ``trusted``), ``threads``, ``native`` and ``machine``. ``full=True`` adds larger
resolutions and batches (run in chunks of at most 2^21 pixels), the peak resident memory,
``bench_scaling.png`` and ``bounded`` (poses to estimates in bounded memory, in a fresh
process). Timings are medians of repeats; nothing here is a pass/fail test.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import platform
import resource
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import torch

from layers import FlowParams, FlowPerception, StereoParams, StereoPerception
from layers import native as layers_native
from torchnav.camera import Camera
from torchnav.caster import native_status as render_native_status
from torchnav.io import atomic_write_bytes
from torchnav.kinematics import sample_free_poses
from torchnav.render import prepare_mesh, ray_triangle_intersect, render_depth
from torchnav.rig import DIRECTIONS_DEG
from torchnav.scene import get_scene
from torchnav.sensors import ANALYTIC_SENSOR_NAMES, FlowSensor, StereoSensor, chunk_frames
from torchnav.sensors import CHUNK_PIXELS as ESTIMATE_CHUNK_PIXELS
from torchnav.signals import curvilinear_flow, disparity

__all__ = ["measure_bounded", "run_bench", "tune_allocator"]

#: Pixels per call above which a batch is processed in chunks of frames.
CHUNK_PIXELS = 1 << 21


def _log(progress: bool, text: str) -> None:
    if progress:
        print(text, file=sys.stderr, flush=True)


#: The ratio ``max / min`` of every measurement's repeats (:func:`_median_time`), for
#: :func:`_load_report`.
_SPREADS: list[float] = []


def _median_time(fn: Callable[[], Any], min_time: float, max_repeats: int = 7) -> float:
    """Median seconds of ``fn()`` over at least 3 repeats or ``min_time`` (after a warm-up)."""
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    if first > 5 * max(min_time, 0.2):  # a slow call: one more, timed
        t0 = time.perf_counter()
        fn()
        second = time.perf_counter() - t0
        _SPREADS.append(max(first, second) / max(min(first, second), 1e-12))
        return min(first, second)
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < 3 or (time.perf_counter() - start < min_time and len(times) < max_repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    _SPREADS.append(max(times) / max(min(times), 1e-12))
    return float(np.median(times))


#: A machine whose 1-minute load average is above this many busy cores before the run is
#: busy with other work; so are repeats whose median spread (max / min) exceeds
#: :data:`SPREAD_LIMIT`.
LOAD_LIMIT = 0.5
SPREAD_LIMIT = 1.25


def _loadavg() -> float | None:
    try:
        return os.getloadavg()[0]
    except (OSError, AttributeError):
        return None


def _running_others() -> int | None:
    """Processes running on a CPU now besides this one (``/proc/loadavg``), ``None`` where
    the system does not say."""
    try:
        running = int(Path("/proc/loadavg").read_text().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return None
    return max(running - 1, 0)


def early_load() -> dict[str, Any]:
    """Whether the machine is busy before the first measurement (the 1-minute load average
    above :data:`LOAD_LIMIT`, or other processes running now): ``load_before``,
    ``running_others`` (``None`` where unknown), ``busy`` and ``reason``."""
    before, others = _loadavg(), _running_others()
    reasons = []
    if before is not None and before > LOAD_LIMIT:
        reasons.append(f"load average {before:.2f} before the run (limit {LOAD_LIMIT})")
    if others:
        reasons.append(f"{others} other process{'es' * (others > 1)} running")
    return {"load_before": before, "running_others": others, "busy": bool(reasons),
            "reason": "; ".join(reasons)}  # fmt: skip


def _load_report(before: float | None) -> dict[str, Any]:
    """Whether the machine was busy with other work during the run (module docstring)."""
    spread = float(np.median(_SPREADS)) if _SPREADS else 1.0
    busy = before is not None and before > LOAD_LIMIT
    noisy = spread > SPREAD_LIMIT
    reasons = []
    if busy:
        reasons.append(f"load average {before:.2f} before the run (limit {LOAD_LIMIT})")
    if noisy:
        reasons.append(f"repeats disagree by {100 * (spread - 1):.0f} % (limit "
                       f"{100 * (SPREAD_LIMIT - 1):.0f} %)")  # fmt: skip
    return {
        "load_before": before,
        "load_after": _loadavg(),
        "median_repeat_spread": spread,
        "trusted": not (busy or noisy),
        "reason": "; ".join(reasons),
    }


def _motions(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The three learning motions in turn: forward 2 cm, cw and ccw 30 deg."""
    a = torch.arange(n) % 3
    v = torch.where(a == 0, 2.0, 0.0).to(torch.float64)
    turn = math.radians(30.0)
    w = torch.where(a == 1, turn, torch.where(a == 2, -turn, 0.0)).to(torch.float64)
    return v, w


def _chunks(n: int, pixels: int) -> list[slice]:
    step = max(1, CHUNK_PIXELS // pixels)
    return [slice(i, min(n, i + step)) for i in range(0, n, step)]


def _frames(scene_name: str, camera: Camera, batch: int, seed: int = 0) -> dict[str, Any]:
    scene = get_scene(scene_name)
    poses = sample_free_poses(scene, batch, seed)
    x, y = camera.grid(torch.float64)
    depth, valid = render_depth(scene, poses, camera)
    v, w = _motions(batch)
    return {
        "scene": scene,
        "poses": poses,
        "depth": depth,
        "valid": valid,
        "disparity": disparity(depth, valid, camera.focal_length, StereoParams().baseline),
        "flow": curvilinear_flow(depth, valid, x, y, camera.focal_length, v, w),
        "x": x,
        "y": y,
    }


def _perception_backends() -> tuple[str, ...]:
    return ("reference", "torch", "native") if layers_native.available() else ("reference", "torch")


def _pipeline_rates(
    camera: Camera, batches: Sequence[int], scene_name: str, min_time: float, progress: bool
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Frames/s of render (default and mesh path), and of stereo and flow per backend, at
    each batch size."""
    h, w = camera.shape
    x, y = camera.grid(torch.float64)
    sm = StereoPerception(x, y, camera.focal_length, directions_deg=DIRECTIONS_DEG)
    fm = FlowPerception(x, y, camera.focal_length, hcam=camera.mount_height,
                        directions_deg=DIRECTIONS_DEG)  # fmt: skip
    backends = _perception_backends()
    out: dict[str, Any] = {
        "render": {}, "render_mesh": {},
        "stereo": {b: {} for b in backends}, "flow": {b: {} for b in backends},
    }  # fmt: skip
    biggest: dict[str, Any] = {}
    for b in batches:
        data = _frames(scene_name, camera, b)
        parts = _chunks(b, h * w)
        scene, poses = data["scene"], data["poses"]

        def render(method: str, scene=scene, poses=poses, parts=parts) -> None:
            for s in parts:
                render_depth(scene, poses[s], camera, method=method)

        def stereo(backend: str, data=data, parts=parts) -> None:
            for s in parts:
                sm.distances(data["disparity"][s], data["valid"][s], backend=backend)

        def flow(backend: str, data=data, parts=parts) -> None:
            for s in parts:
                fm.distances(data["flow"][s], data["valid"][s], backend=backend)

        out["render"][str(b)] = b / _median_time(lambda: render("auto"), min_time)
        out["render_mesh"][str(b)] = b / _median_time(lambda: render("mesh"), min_time)
        for backend in backends:
            for key, fn in (("stereo", stereo), ("flow", flow)):
                run: Callable[[], None] = functools.partial(fn, backend)
                out[key][backend][str(b)] = b / _median_time(run, min_time)
        _log(
            progress,
            f"  {h}x{w} batch {b}: render {out['render'][str(b)]:.0f}, "
            + ", ".join(
                f"{k} {kb} {out[k][kb][str(b)]:.0f}" for k in ("stereo", "flow") for kb in backends
            )
            + " frames/s",
        )
        biggest = data
    return out, biggest


def _baseline_rates(
    camera: Camera, data: dict[str, Any], frames: int, min_time: float
) -> dict[str, dict[str, float]]:
    """Frames/s of the one-frame-at-a-time numpy baselines (:mod:`training.baselines`)."""
    from training.baselines import (
        BaselineFlow,
        BaselineStereo,
        VectorizedFlow,
        VectorizedStereo,
        render_frame,
    )

    x = data["x"].numpy()
    y = data["y"].numpy()
    f = camera.focal_length
    n = min(frames, data["poses"].shape[0])
    tri = data["scene"].triangles.numpy()
    poses = data["poses"][:n].numpy()
    disp = data["disparity"][:n].numpy()
    flow = data["flow"][:n].numpy()
    valid = data["valid"][:n].numpy()
    sp, fp = StereoParams(), FlowParams()
    kinds = {
        "loop": (BaselineStereo(x, f, sp, DIRECTIONS_DEG),
                 BaselineFlow(x, y, f, camera.mount_height, fp, DIRECTIONS_DEG)),
        "vectorized": (VectorizedStereo(x, f, sp, DIRECTIONS_DEG),
                       VectorizedFlow(x, y, f, camera.mount_height, fp, DIRECTIONS_DEG)),
    }  # fmt: skip

    def render() -> None:
        for k in range(n):
            render_frame(tri, poses[k], x, y, f, camera.mount_height, camera.max_range)

    out: dict[str, dict[str, float]] = {}
    for kind, (bs, bf) in kinds.items():

        def stereo(bs=bs) -> None:
            for k in range(n):
                bs(disp[k], valid[k])

        def flow_fn(bf=bf) -> None:
            for k in range(n):
                bf(flow[k], valid[k])

        out[kind] = {
            key: n / _median_time(fn, min_time, max_repeats=3)
            for key, fn in (("stereo", stereo), ("flow", flow_fn))
        }
    out["loop"]["render"] = n / _median_time(render, min_time, max_repeats=3)
    return out


def _exp_bound(camera: Camera, data: dict[str, Any]) -> dict[str, Any]:
    """Frames/s the exponentials of the full banks allow (see the module docstring)."""
    big = torch.rand(1 << 22, dtype=torch.float64) - 0.5
    rate = big.numel() / _median_time(lambda: torch.exp(big), 0.2)
    h, w = camera.shape
    fc, sc = FlowParams(), StereoParams()
    x, y = camera.grid(torch.float64)
    fm = FlowPerception(x, y, camera.focal_length, fc, hcam=camera.mount_height)
    n = min(16, data["flow"].shape[0])
    res = fm(data["flow"][:n], data["valid"][:n])
    ground = float(res.ground.reshape(n, -1).sum(-1).double().mean())
    seg = 2 * (h - 2) * (w - 2)
    ndir = len(DIRECTIONS_DEG)
    stereo_exps = seg + ndir * h * sc.distance_bank.count
    flow_exps = (
        seg
        + h * w * fc.yaw_bank_deg.count
        + h * w * fc.reciprocal_depth_bank.count
        + ground * fc.speed_bank.count
        + ndir * h * fc.distance_bank.count
    )
    return {
        "exp_per_s": rate,
        "exps_per_frame": {"stereo": stereo_exps, "flow": flow_exps},
        "mean_ground_pixels": ground,
        "stereo": rate / stereo_exps,
        "flow": rate / flow_exps,
    }


def _seconds_per_step(env: Any, count: int, min_time: float) -> float:
    """Median seconds per batched step of ``env`` (reset first) over ``count`` seeded random
    actions per robot (:func:`_median_time`, at most 3 repeats)."""
    env.reset()
    acts = torch.randint(0, 3, (count, env.num_envs), generator=torch.Generator().manual_seed(0))

    def run() -> None:
        for a in acts:
            env.step(a)

    return _median_time(run, min_time, max_repeats=3) / count


def _env_rates(
    scene_name: str,
    sizes: Sequence[int],
    steps: int,
    min_time: float,
    progress: bool,
    backend: str,
) -> dict[str, dict[str, float]]:
    """Robot steps/s of the environment per sensor and number of robots on ``backend``."""
    from torchnav.envs.navigation import NavigationEnv

    out: dict[str, dict[str, float]] = {}
    for sensor in ANALYTIC_SENSOR_NAMES:  # the image sensors: _image_sensor_costs
        out[sensor] = {}
        for n in sizes:
            env = NavigationEnv(scene_name, sensor, num_envs=n, seed=0, backend=backend)
            count = max(1, steps if n == 1 else max(1, steps // 8))
            out[sensor][str(n)] = n / _seconds_per_step(env, count, min_time)
        _log_sizes(progress, f"{sensor} ({backend})", out[sensor], 0, "robot steps/s")
    return out


def _log_sizes(progress: bool, label: str, rates: dict[str, float], digits: int, unit: str) -> None:
    """Log one environment's figure per number of robots ``N``."""
    figures = ", ".join(f"N={k} {v:.{digits}f}" for k, v in rates.items())
    _log(progress, f"  env {label}: {figures} {unit}")


def _image_sensor_costs(
    scene_name: str, sizes: Sequence[int], steps: int, min_time: float, progress: bool
) -> dict[str, Any]:
    """Milliseconds per robot step of the environment with each image sensor (random
    actions, ``N`` robots a step; :mod:`torchnav.images`), or why they were not measured."""
    from torchnav.envs.navigation import NavigationEnv
    from torchnav.images import ExtraMissingError
    from torchnav.sensors import IMAGE_SENSOR_NAMES

    out: dict[str, Any] = {}
    for sensor in IMAGE_SENSOR_NAMES:
        out[sensor] = {}
        for n in sizes:
            try:
                env = NavigationEnv(scene_name, sensor, num_envs=n, seed=0)
            except ExtraMissingError as err:
                return {"skipped": str(err)}
            out[sensor][str(n)] = 1000.0 * _seconds_per_step(env, steps, min_time) / n
        _log_sizes(progress, sensor, out[sensor], 1, "ms per robot step")
    return out


def _perturbed_costs(
    scene_name: str, sizes: Sequence[int], steps: int, min_time: float, progress: bool
) -> dict[str, Any]:
    """Milliseconds per robot step of the stereo, flow and fused sensors on the native
    backend where it builds, unperturbed (``none``) and at each perturbation's moderate level
    (:data:`training.perturbed.MODERATE`), per number of robots; and ``ratio``: each over
    the unperturbed step of the same sensor and ``N``."""
    from torchnav.envs.navigation import NavigationEnv
    from torchnav.perturb import PerturbConfig
    from training.perturbed import MODERATE, SENSORS

    conditions = {"none": PerturbConfig()}
    for key, level in MODERATE.items():
        one: dict[str, Any] = {key: level}
        conditions[key] = dataclasses.replace(PerturbConfig(), **one)
    costs: dict[str, dict[str, dict[str, float]]] = {}
    ratio: dict[str, dict[str, dict[str, float]]] = {}
    for sensor in SENSORS:
        costs[sensor], ratio[sensor] = {}, {}
        for name, perturb in conditions.items():
            costs[sensor][name] = {}
            for n in sizes:
                env = NavigationEnv(scene_name, sensor, num_envs=n, seed=0, perturb=perturb)
                count = max(1, steps if n == 1 else steps // 8)
                costs[sensor][name][str(n)] = 1000.0 * _seconds_per_step(env, count, min_time) / n
            if name != "none":
                ratio[sensor][name] = {n: v / costs[sensor]["none"][n]
                                       for n, v in costs[sensor][name].items()}  # fmt: skip
        _log_sizes(progress, f"{sensor} unperturbed", costs[sensor]["none"], 3, "ms per robot step")
    return {"ms": costs, "ratio": ratio}


def _learner_rates(
    scene_name: str, epochs: int, dqn_robots: Sequence[int] | None, progress: bool
) -> dict[str, Any]:
    """Environment steps/s (wall and CPU) of the tabular learner (4 seeds) and the DQN per
    number of robots (``learning_starts = batch_size``), ``gt`` sensor, after an untimed
    one-epoch run of each; ``dqn`` is ``{"skipped": why}`` without torchrl."""
    import tempfile

    from training.qlearning import TrainConfig, train

    def rate(fn: Callable[[Path], Any]) -> dict[str, float]:
        with tempfile.TemporaryDirectory() as d:
            wall, cpu = time.perf_counter(), time.process_time()
            result = fn(Path(d) / "run")
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        steps = sum(result.env_steps)
        return {
            "steps": steps,
            "wall_s": wall,
            "cpu_s": cpu,
            "steps_per_s": steps / wall,
            "steps_per_cpu_s": steps / cpu,
        }

    tab = TrainConfig(scene=scene_name, sensor="gt", epochs=epochs, seeds=4)
    rate(functools.partial(train, dataclasses.replace(tab, epochs=1), progress=False))  # imports
    out: dict[str, Any] = {"epochs": epochs, "sensor": "gt"}
    out["tabular"] = rate(functools.partial(train, tab, progress=False))
    _log(progress, f"  tabular, 4 seeds: {out['tabular']['steps_per_s']:.0f} steps/s")
    try:
        from training.dqn import DQNConfig, DQNTrainConfig, train_dqn

        base = DQNConfig()
        warm = DQNTrainConfig(scene=scene_name, sensor="gt", epochs=1, dqn=base)
        rate(functools.partial(train_dqn, warm, progress=False))  # torchrl's first calls
        dqn: dict[str, Any] = {}
        for n in (1, base.num_envs) if dqn_robots is None else dqn_robots:
            cfg = dataclasses.replace(
                base,
                num_envs=n,
                frames_per_batch=max(base.frames_per_batch, n),
                learning_starts=base.batch_size,
            )
            run = DQNTrainConfig(scene=scene_name, sensor="gt", epochs=epochs, dqn=cfg)
            dqn[str(n)] = rate(functools.partial(train_dqn, run, progress=False))
            _log(progress, f"  DQN, N={n}: {dqn[str(n)]['steps_per_s']:.0f} steps/s")
    except ImportError as err:
        dqn = {"skipped": f"torchrl is not installed (the extra 'rl'): {err}"}
    out["dqn"] = dqn
    return out


def _trimesh_rates(
    camera: Camera, data: dict[str, Any], frames: int, min_time: float
) -> dict[str, Any]:
    """Rays/s of trimesh's intersectors and of ours on the same pixel rays."""
    from torchnav.camera import camera_to_world

    scene = data["scene"]
    n = min(frames, data["poses"].shape[0])
    poses = data["poses"][:n]
    d = camera.ray_directions().reshape(-1, 3)
    d = d / d.norm(dim=1, keepdim=True)
    pts = camera_to_world(d.expand(n, -1, -1), poses, camera.mount_height)
    eye = camera_to_world(torch.zeros(n, 1, 3, dtype=torch.float64), poses, camera.mount_height)
    dirs = (pts - eye).reshape(-1, 3).contiguous()
    origins = eye.expand(-1, d.shape[0], -1).reshape(-1, 3).contiguous()
    rays = origins.shape[0]
    out: dict[str, Any] = {"rays": rays}
    tri = scene.triangles
    prepare_mesh(tri)
    out["ours_mesh"] = rays / _median_time(
        lambda: ray_triangle_intersect(origins, dirs, tri, camera.max_range), min_time
    )
    out["ours_walls"] = (
        n
        * camera.width
        * camera.height
        / _median_time(lambda: render_depth(scene, poses, camera, method="walls"), min_time)
    )
    try:
        import trimesh
        from trimesh.ray.ray_triangle import RayMeshIntersector
    except ImportError:
        out["trimesh"] = None
        return out
    mesh = trimesh.Trimesh(
        vertices=tri.reshape(-1, 3).numpy(),
        faces=np.arange(3 * tri.shape[0]).reshape(-1, 3),
        process=False,
    )
    o_np, d_np = origins.numpy(), dirs.numpy()

    def run(intersector) -> None:
        intersector.intersects_id(o_np, d_np, multiple_hits=False, return_locations=True)

    tri_rt = RayMeshIntersector(mesh)
    out["trimesh"] = rays / _median_time(lambda: run(tri_rt), min_time, max_repeats=3)
    out["ratio_mesh_vs_trimesh"] = out["ours_mesh"] / out["trimesh"]
    out["ratio_walls_vs_trimesh"] = out["ours_walls"] / out["trimesh"]
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector as EmbreeIntersector

        emb = EmbreeIntersector(mesh)
        out["trimesh_embree"] = rays / _median_time(lambda: run(emb), min_time, max_repeats=3)
        out["ratio_mesh_vs_embree"] = out["ours_mesh"] / out["trimesh_embree"]
        out["ratio_walls_vs_embree"] = out["ours_walls"] / out["trimesh_embree"]
    except Exception as err:  # embreex missing or failing: say so
        out["trimesh_embree"] = None
        out["embree_error"] = f"{type(err).__name__}: {err}"
    return out


def tune_allocator() -> str:
    """Raise glibc's ``M_MMAP_THRESHOLD`` and ``M_TRIM_THRESHOLD`` in this process, so that
    batch-sized temporaries stay in the heap instead of being page-faulted in anew each
    time. Returns what was done."""
    if not sys.platform.startswith("linux"):
        return "default"
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        ok = libc.mallopt(m_mmap_threshold, 1 << 30) and libc.mallopt(
            m_trim_threshold, (1 << 31) - 1
        )
    except (OSError, AttributeError):
        return "default"
    return "glibc mmap/trim thresholds raised" if ok else "default"


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _machine() -> dict[str, Any]:
    return {
        "processor": _cpu_model(),
        "machine": platform.machine(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "capability": torch.backends.cpu.get_cpu_capability(),
    }


def _peak_rss_mb() -> float:
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / 1024.0 if sys.platform != "darwin" else kb / 2**20


def _own_rss_mb(field: str = "VmHWM") -> float:
    """This process's own peak (``VmHWM``, unlike ``ru_maxrss`` not inherited from the
    parent) or current (``VmRSS``) resident memory in MB; ``ru_maxrss`` without ``/proc``."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return _peak_rss_mb()


def _bounded_worker(
    scene_name: str, batch: int, side: int, chunk_pixels: int, threads: int, tune: bool
) -> dict[str, Any]:
    """Render + stereo and render + flow of ``batch`` poses in chunks (a fresh process)."""
    torch.set_num_threads(threads)
    allocator = tune_allocator() if tune else "default"
    scene = get_scene(scene_name)
    camera = Camera(width=side, height=side)
    poses = sample_free_poses(scene, batch, 0)
    v, w = _motions(batch)
    stereo = StereoSensor(scene, camera, DIRECTIONS_DEG)
    flow = FlowSensor(scene, camera, DIRECTIONS_DEG)
    baseline = _own_rss_mb("VmRSS")
    with torch.inference_mode():
        t0 = time.perf_counter()
        s_est = stereo.estimate(poses, chunk_pixels=chunk_pixels)
        t_stereo = time.perf_counter() - t0
        stereo_peak = _own_rss_mb()
        t0 = time.perf_counter()
        f_est = flow.estimate(poses, v, w, chunk_pixels=chunk_pixels)
        t_flow = time.perf_counter() - t0
    return {
        "batch": batch,
        "resolution": side,
        "scene": scene_name,
        "chunk_pixels": chunk_pixels,
        "chunk_frames": chunk_frames(camera, chunk_pixels),
        "stereo_fps": batch / t_stereo,
        "flow_fps": batch / t_flow,
        "stereo_s": t_stereo,
        "flow_s": t_flow,
        "peak_rss_mb": _own_rss_mb(),
        "stereo_peak_rss_mb": stereo_peak,
        "baseline_rss_mb": baseline,
        "finite": bool(
            torch.isfinite(s_est.distances).all() and torch.isfinite(f_est.distances).all()
        ),
        "threads": torch.get_num_threads(),
        "allocator": allocator,
    }


def measure_bounded(
    scene_name: str, batch: int, side: int, chunk_pixels: int, tune: bool
) -> dict[str, Any]:
    """:func:`_bounded_worker` in a fresh spawned process, so its peak RSS is its own."""
    chunk_frames(Camera(width=side, height=side), chunk_pixels)  # a bad budget fails here
    args = (scene_name, batch, side, chunk_pixels, torch.get_num_threads(), tune)
    with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
        return pool.submit(_bounded_worker, *args).result()


def _best(table: dict[str, dict[str, float]]) -> dict[str, float]:
    """The fastest backend's rate per batch of a ``{backend: {batch: rate}}`` table."""
    batches = next(iter(table.values())).keys()
    return {b: max(rates[b] for rates in table.values()) for b in batches}


def _plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchnav.plotting import png_bytes

    res = result["resolutions"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), sharey=False)
    for ax, key in zip(axes, ("render", "stereo", "flow"), strict=True):
        for side, table in res.items():
            rates = table[key] if key == "render" else _best(table[key])
            bs = sorted(int(b) for b in rates)
            ax.plot(bs, [rates[str(b)] for b in bs], "o-", label=f"{side}")
        if key != "render":
            base = result["baseline"]["vectorized"][key]
            ax.axhline(base, color="grey", ls="--", label="numpy, vectorized, 1 frame (50x50)")
        if key in result["exp_bound"]:
            ax.axhline(result["exp_bound"][key], color="red", ls=":", label="naive exp bound 50x50")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("batch (frames)")
        ax.set_title(key if key == "render" else f"{key} distances (fastest backend)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("frames / s")
    axes[-1].legend(fontsize=7)
    machine = _machine()
    fig.suptitle(
        f"torchnav bench — {machine['processor']}, {machine['cpu_count']} CPUs, "
        f"{torch.get_num_threads()} torch threads"
    )
    fig.tight_layout()
    atomic_write_bytes(path, png_bytes(fig))
    plt.close(fig)


def _ratios(result: dict[str, Any], top: str, camera: Camera, data: dict[str, Any]) -> None:
    """``ratio`` (batch ``top`` over the vectorized numpy baseline) and ``exp_bound`` into
    ``result``."""
    vec = result["baseline"]["vectorized"]
    result["ratio"] = {
        "batch": int(top),
        "over": "numpy, vectorized, one frame at a time",
        "render_over_loop": result["render"][top] / result["baseline"]["loop"]["render"],
        **{k: {b: r[top] / vec[k] for b, r in result[k].items()} for k in ("stereo", "flow")},
    }
    result["exp_bound"] = _exp_bound(camera, data)
    for k in ("stereo", "flow"):
        result["exp_bound"][f"{k}_over_bound"] = _best(result[k])[top] / result["exp_bound"][k]


def _full_rates(
    result: dict[str, Any],
    main: dict[str, Any],
    camera: Camera,
    batches: Sequence[int],
    scene: str,
    min_time: float,
    progress: bool,
    out: str | Path | None,
    full_resolutions: Sequence[int],
    full_batches: Sequence[int],
    bounded_batch: int,
    bounded_resolution: int,
    bounded_chunk_pixels: int | None,
    allocator: str,
) -> None:
    """``run_bench(full=True)``'s part, into ``result`` (``main``: the main table, extended
    with the large batches): the larger resolutions, the large batches, peak memory, the
    bounded-memory run and the plot."""
    resolution = camera.width
    resolutions: dict[str, Any] = {f"{resolution}x{resolution}": main}
    big_batches = (*tuple(batches), *tuple(full_batches))
    for side in full_resolutions:
        _log(progress, f"  {side}x{side} ...")
        cam = Camera(width=side, height=side)
        with torch.inference_mode():
            table, _ = _pipeline_rates(cam, batches, scene, min_time, progress)
        resolutions[f"{side}x{side}"] = table
    _log(progress, f"  {resolution}x{resolution}, batches {list(full_batches)} ...")
    with torch.inference_mode():
        extra, _ = _pipeline_rates(camera, full_batches, scene, min_time, progress)
    for key in ("render", "render_mesh"):
        main[key].update(extra[key])
    for key in ("stereo", "flow"):
        for backend, rates in extra[key].items():
            main[key][backend].update(rates)
    result["resolutions"] = resolutions
    result["batches_full"] = list(big_batches)
    result["peak_rss_mb"] = _peak_rss_mb()
    side = bounded_resolution
    budget = ESTIMATE_CHUNK_PIXELS if bounded_chunk_pixels is None else bounded_chunk_pixels
    _log(
        progress,
        f"  bounded memory: {bounded_batch} poses at {side}x{side}, chunks of "
        f"{budget} pixels, in a fresh process ...",
    )
    bounded = measure_bounded(scene, bounded_batch, side, budget, allocator != "default")
    _log(
        progress,
        f"  bounded: stereo {bounded['stereo_fps']:.1f}, flow {bounded['flow_fps']:.1f} "
        f"frames/s; peak RSS {bounded['peak_rss_mb']:.0f} MB "
        f"(after setup {bounded['baseline_rss_mb']:.0f} MB)",
    )
    result["bounded"] = bounded
    path = Path(out) if out is not None else Path("bench_scaling.png")
    _plot(result, path)
    result["plot"] = str(path)


def run_bench(
    full: bool = False,
    progress: bool = True,
    *,
    scene: str = "complex",
    resolution: int = 50,
    batches: Sequence[int] = (1, 16, 256),
    env_sizes: Sequence[int] = (1, 64),
    env_steps: int = 64,
    baseline_frames: int = 8,
    trimesh_frames: int = 16,
    min_time: float = 0.5,
    out: str | Path | None = None,
    full_resolutions: Sequence[int] = (100, 200),
    full_batches: Sequence[int] = (1024, 4096),
    bounded_batch: int = 4096,
    bounded_resolution: int = 200,
    bounded_chunk_pixels: int | None = None,
    image_sizes: Sequence[int] = (1, 4),
    image_steps: int = 8,
    learner_epochs: int = 40,
    dqn_robots: Sequence[int] | None = None,
    on_table: Callable[[str, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run the benchmark and return its results as a JSON-ready dictionary.

    Args:
        full: Add resolutions 100 and 200, batches 1024 and 4096, peak memory and the plot.
        progress: Print what is being measured on stderr.
        scene: The fixed scene rendered and navigated.
        resolution: Image side of the main table (50, the paper's).
        batches: Batch sizes of the main table.
        env_sizes: Numbers of robots of the environment rates.
        env_steps: Batched steps per environment measurement with one robot (an eighth
            with more).
        baseline_frames: Frames the one-frame-at-a-time baselines process per repeat.
        trimesh_frames: Frames whose pixel rays the trimesh comparison casts.
        min_time: Seconds each measurement repeats for (at least 3 repeats).
        out: The scaling plot's path with ``full`` (default ``bench_scaling.png`` here).
        full_resolutions, full_batches: The extra image sides and batch sizes of ``full``.
        bounded_batch, bounded_resolution, bounded_chunk_pixels: Poses, image side and
            pixels per chunk (``None``: :data:`torchnav.sensors.CHUNK_PIXELS`) of ``full``'s
            bounded-memory measurement.
        image_sizes, image_steps: Robots and batched steps of the image sensors' costs.
        learner_epochs: Epochs per seed of the learners' measurement.
        dqn_robots: Numbers of robots of the DQN's measurement (``None``: 1 and the
            default ``DQNConfig.num_envs``).
        on_table: Called with ``(name, result so far)`` as soon as each part is measured:
            ``"start"`` (before any measurement, with ``early_load``: :func:`early_load`),
            ``"perception"``, ``"env"``, ``"perturbed"``, ``"image_sensors"``,
            ``"learners"``, ``"done"``.

    Returns:
        ``render``, ``render_mesh`` (batch -> frames/s), ``stereo`` and ``flow`` (backend ->
        batch -> frames/s), ``baseline`` (``loop`` and ``vectorized`` -> frames/s),
        ``ratio``, ``exp_bound``, ``env`` (backend -> sensor -> robots -> robot steps/s),
        ``perturbed`` (``ms``: sensor -> ``none`` or perturbation -> robots -> ms per
        robot step at the moderate level; ``ratio``: each over ``none``),
        ``image_sensors`` (sensor -> robots -> ms per robot step, or ``skipped``),
        ``learners`` (``tabular`` and ``dqn`` -> robots -> steps and steps/s),
        ``trimesh``, ``load``, ``native``, ``threads``, ``machine``, ``settings`` and, with
        ``full``, ``resolutions``, ``peak_rss_mb``, ``plot`` and ``bounded``.
    """
    t_start = time.perf_counter()
    early = early_load()
    load_before = early["load_before"]
    _SPREADS.clear()
    allocator = tune_allocator()
    threads = torch.get_num_threads()
    camera = Camera(width=resolution, height=resolution)
    report = on_table or (lambda name, result: None)
    result: dict[str, Any] = {"early_load": early, "threads": threads, "machine": _machine()}
    report("start", result)
    _log(progress, f"torchnav bench: {threads} torch threads, scene {scene!r}")
    with torch.inference_mode():
        main, data = _pipeline_rates(camera, batches, scene, min_time, progress)
    result.update(main)
    _log(progress, "  baselines (numpy, one frame at a time) ...")
    result["baseline"] = _baseline_rates(camera, data, baseline_frames, min_time)
    _ratios(result, str(max(batches)), camera, data)
    report("perception", result)
    _log(progress, "  environment ...")
    result["native"] = {"layers": layers_native.status(), "render": render_native_status()}
    env_backends = ("native", "torch") if layers_native.available() else ("torch",)
    result["env"] = {
        b: _env_rates(scene, env_sizes, env_steps, min_time, progress, b) for b in env_backends
    }
    report("env", result)
    _log(progress, "  perturbed sensors ...")
    result["perturbed"] = _perturbed_costs(scene, env_sizes, env_steps, min_time, progress)
    report("perturbed", result)
    _log(progress, "  image sensors ...")
    result["image_sensors"] = _image_sensor_costs(
        scene, image_sizes, image_steps, min_time, progress
    )
    report("image_sensors", result)
    _log(progress, "  learners ...")
    result["learners"] = _learner_rates(scene, learner_epochs, dqn_robots, progress)
    report("learners", result)
    _log(progress, "  trimesh comparison ...")
    result["trimesh"] = _trimesh_rates(camera, data, trimesh_frames, min_time)
    if full:
        _full_rates(result, main, camera, batches, scene, min_time, progress, out,
                    full_resolutions, full_batches, bounded_batch, bounded_resolution,
                    bounded_chunk_pixels, allocator)  # fmt: skip
    result["load"] = _load_report(load_before)
    result["settings"] = {"scene": scene, "resolution": resolution, "batches": list(batches),
                          "env_sizes": list(env_sizes), "dtype": "float64", "allocator": allocator,
                          "env_rate": "robot steps per second (a batched step of N robots "
                          "counts N)", "wall_time_s": time.perf_counter() - t_start}  # fmt: skip
    report("done", result)
    return result
