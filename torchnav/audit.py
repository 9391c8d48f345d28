"""How often a sensor puts a near wall in the right distance bin, along random-action runs;
and how the calibrated stereo sensor's pitch estimate follows a pitch that changes.

Collision avoidance is decided within the first distance bin (a wall within 10 cm). The
audit drives :class:`torchnav.envs.NavigationEnv` robots with random actions (forward with
probability ``p_forward``, else a turn to either side), and compares, after every step,
the bin of each sensed distance with the bin of the true one.

Example:
    >>> out = near_wall_audit("simple", "gt", steps=50, num_envs=4)
    >>> out["far"], out["false_near"]  # ground truth is always in the right bin
    (0.0, 0.0)
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from typing import Any

import torch

from layers.checks import InputError, check_int
from layers.params import StereoParams
from torchnav.camera import Camera
from torchnav.envs.navigation import NavigationEnv
from torchnav.perturb import PerturbConfig
from torchnav.scene import Scene, load_scene
from torchnav.sensors import SensorMemory, StereoSensor

__all__ = ["BUCKETS_CM", "DRIFT_AND_STEP_DEG", "near_wall_audit", "pitch_trace"]

#: The true-distance buckets of :func:`near_wall_audit`'s ``far_by_distance`` (cm).
BUCKETS_CM: tuple[float, ...] = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0)


def near_wall_audit(
    scene: Any,
    sensor: str,
    *,
    steps: int = 1500,
    num_envs: int = 32,
    seed: int = 0,
    p_forward: float = 0.7,
    **env_kwargs: Any,
) -> dict[str, Any]:
    """Distance-bin accuracy of ``sensor`` where a wall is within 10 cm.

    Args:
        scene: A scene, a fixed scene's name or a scene file path.
        sensor: A sensor name of :data:`torchnav.sensors.SENSOR_NAMES`.
        steps, num_envs: Batched steps of the run, and robots.
        seed: Seed of the robots (start poses) and of the actions.
        p_forward: Probability of the forward action; a turn (either side) otherwise.
        **env_kwargs: Passed to :class:`torchnav.envs.NavigationEnv` (``config``,
            ``flow``, ``backend``, ...).

    Returns:
        ``near_samples`` (directions with a true range within 10 cm, over all steps),
        ``near_bin`` and ``far`` (the share of them whose sensed range is in the first bin,
        and beyond 20 cm), ``far_by_distance`` (``"(lo, hi]"`` -> the "far" share by true
        range, :data:`BUCKETS_CM`), ``all_far_frames`` (the share of frames with a near
        wall where every direction reads beyond 20 cm) and ``false_near`` (the share of
        directions beyond 20 cm that read within 10 cm).

    Raises:
        InputError: a bad ``steps``, ``num_envs`` or ``p_forward``.
    """
    check_int("steps", steps, minimum=1)
    check_int("num_envs", num_envs, minimum=1)
    if not 0.0 <= float(p_forward) <= 1.0:
        raise InputError(f"p_forward: expected a probability in [0, 1], got {p_forward!r}")
    env = NavigationEnv(scene, sensor, num_envs=num_envs, seed=seed, **env_kwargs)
    env.reset()
    edges = torch.tensor(env.config.bin_edges[:2], dtype=torch.float64)
    gen = torch.Generator().manual_seed(seed + 1000)
    true_parts, sensed_parts = [], []
    for _ in range(steps):
        obs = env.step(_random_actions(gen, num_envs, p_forward)).observation
        true_parts.append(obs.true_distances)
        sensed_parts.append(obs.distances)
    truth, sensed = torch.cat(true_parts), torch.cat(sensed_parts)
    bins = torch.bucketize(sensed, edges)
    near = truth <= edges[0]
    far = bins == 2

    def share(mask: torch.Tensor, of: torch.Tensor) -> float:
        return float((mask & of).sum()) / max(int(of.sum()), 1)

    by_distance = {}
    for lo, hi in itertools.pairwise(BUCKETS_CM):
        by_distance[f"({lo:g}, {hi:g}]"] = share(far, (truth > lo) & (truth <= hi))
    frames = near.any(dim=1)
    return {
        "near_samples": int(near.sum()),
        "near_bin": share(bins == 0, near),
        "far": share(far, near),
        "far_by_distance": by_distance,
        "all_far_frames": share(far.all(dim=1), frames),
        "false_near": share(bins == 0, truth > edges[1]),
    }


#: :func:`pitch_trace`'s default schedule, deg per frame: level for 20 frames, a drift to 6
#: deg over 120, 6 deg for 40, a step to -4 deg for 80 (``torchnav audit --pitch-trace``).
DRIFT_AND_STEP_DEG: tuple[float, ...] = (
    (0.0,) * 20 + tuple(6.0 * k / 120 for k in range(1, 121)) + (6.0,) * 40 + (-4.0,) * 80
)


def _random_actions(gen: torch.Generator, n: int, p_forward: float) -> torch.Tensor:
    """One step's actions of ``n`` robots: forward with probability ``p_forward``, else a
    turn to either side."""
    forward = torch.rand(n, generator=gen) < p_forward
    turn = torch.randint(1, 3, (n,), generator=gen)
    return torch.where(forward, 0, turn)


def pitch_trace(
    scene: Scene | str = "simple",
    pitch_deg: Sequence[float] = DRIFT_AND_STEP_DEG,
    *,
    seed: int = 0,
    p_forward: float = 0.7,
    camera: Camera | None = None,
    stereo: StereoParams | None = None,
    **env_kwargs: Any,
) -> dict[str, list[float]]:
    """The calibrated stereo sensor's pitch estimate along one robot's random-action run
    whose true pitch at frame ``t`` is ``pitch_deg[t]`` (a drift, a step: the estimate the
    robot keeps in its :class:`torchnav.sensors.SensorMemory`, ``docs/model.md`` §3.11).

    The robot drives by ground truth (:class:`torchnav.envs.NavigationEnv`, restarting after
    a collision, when its memory is forgotten); at each frame the calibrated sensor of that
    frame's pitch reads its pose.

    Args:
        scene: The scene (a name, a file or a :class:`Scene`).
        pitch_deg: The true pitch per frame, deg (down positive).
        seed, p_forward: The robot's start and actions, as :func:`near_wall_audit`'s.
        camera: The camera (default :class:`Camera`).
        stereo: The stereo parameters (default :class:`StereoParams`), calibrated
            (``calibration = "ground-plane"``) whatever they say.
        **env_kwargs: Passed to the environment (``config``).

    Returns:
        ``truth`` and ``estimate`` (deg per frame; NaN where the robot has no estimate yet),
        and ``restart`` (1.0 at frames after which the robot restarted, else 0.0).

    Raises:
        InputError: an empty ``pitch_deg`` or a bad ``p_forward``.

    Example:
        >>> out = pitch_trace("simple", [0.0, 2.0, 2.0, 5.0])
        >>> [round(v, 6) for v in out["estimate"]]
        [0.0, 2.0, 2.0, 5.0]
    """
    truth = [float(p) for p in pitch_deg]
    if not truth:
        raise InputError("pitch_deg: expected at least one frame, got none")
    if not 0.0 <= float(p_forward) <= 1.0:
        raise InputError(f"p_forward: expected a probability in [0, 1], got {p_forward!r}")
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    camera = camera or Camera()
    params = dataclasses.replace(stereo or StereoParams(), calibration="ground-plane")
    env = NavigationEnv(sc, "gt", num_envs=1, seed=seed, camera=camera, **env_kwargs)
    env.reset()
    memory = SensorMemory(1)
    sensors: dict[float, StereoSensor] = {}
    estimate, restart = [], []
    gen = torch.Generator().manual_seed(seed + 1000)
    for pitch in truth:
        if pitch not in sensors:
            sensors[pitch] = StereoSensor(sc, camera, env.config.directions_deg, params,
                                          perturb=PerturbConfig(pitch_deg=pitch))  # fmt: skip
        sensors[pitch](env.poses, memory=memory)
        estimate.append(math.degrees(float(memory.get("pitch")[0])))
        done = bool(env.step(_random_actions(gen, 1, p_forward)).terminated[0])
        restart.append(float(done))
        if done:
            memory.forget([0])
    return {"truth": truth, "estimate": estimate, "restart": restart}


def pitch_trace_figure(trace: dict[str, list[float]], title: str = "") -> Any:
    """The estimate of :func:`pitch_trace` against the truth, and its error, per frame."""
    import matplotlib.pyplot as plt

    t = list(range(len(trace["truth"])))
    err = [e - p for e, p in zip(trace["estimate"], trace["truth"], strict=True)]
    fig, (top, low) = plt.subplots(2, 1, figsize=(7.0, 4.6), sharex=True,
                                   gridspec_kw={"height_ratios": [2, 1]})  # fmt: skip
    top.plot(t, trace["truth"], "k-", lw=1.5, label="true pitch")
    top.plot(t, trace["estimate"], "o", color="tab:blue", ms=2.5, label="estimate")
    for k, r in enumerate(trace["restart"]):
        if r:
            top.axvline(k + 0.5, color="0.7", lw=0.8, ls=":")
    top.set_ylabel("pitch (deg, down +)")
    top.legend(loc="upper left", fontsize=8)
    top.grid(alpha=0.3)
    low.plot(t, err, "-", color="tab:red", lw=1)
    low.set_ylabel("error (deg)")
    low.set_xlabel("frame")
    low.grid(alpha=0.3)
    top.set_title(title or "Calibrated stereo: the pitch estimate against the truth")
    fig.tight_layout()
    return fig
