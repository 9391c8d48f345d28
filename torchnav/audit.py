"""How often a sensor puts a near wall in the right distance bin, along random-action runs.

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

import itertools
from typing import Any

import torch

from layers.checks import InputError, check_int
from torchnav.envs.navigation import NavigationEnv

__all__ = ["BUCKETS_CM", "near_wall_audit"]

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
        forward = torch.rand(num_envs, generator=gen) < p_forward
        turn = torch.randint(1, 3, (num_envs,), generator=gen)
        obs = env.step(torch.where(forward, 0, turn)).observation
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
