"""Gymnasium adapter: one robot, registered as ``torchnav/Navigation-v0`` (extra ``gym``).

Observation: a dict with ``"distances"`` (``Box(0, max_range, (3,), float32)``, cm, order
``beta = (+60, 0, -60)``) and ``"state"`` (``Discrete(27)``). Action: ``Discrete(3)`` —
forward, clockwise, counter-clockwise. ``terminated`` on collision, ``truncated`` at the
step limit of :class:`~torchnav.config.EnvConfig` (10 000 steps), so no ``TimeLimit``
wrapper is added. ``reset(seed=s)`` seeds the robot's own random stream; a reset without
a seed continues it.

>>> import gymnasium as gym
>>> env = gym.make("torchnav/Navigation-v0", scene="simple", sensor="gt")
>>> obs, info = env.reset(seed=0)
>>> sorted(obs), int(env.action_space.n)
(['distances', 'state'], 3)
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from layers.checks import InputError
from torchnav.envs.navigation import NUM_ACTIONS, NUM_STATES, NavigationEnv, Observation

__all__ = ["GymNavigationEnv"]


class GymNavigationEnv(gym.Env):
    """The navigation task for one robot, as a Gymnasium environment.

    Args:
        scene: Scene name, path or :class:`~torchnav.scene.Scene`.
        sensor: ``"gt"``, ``"stereo"``, ``"flow"`` or ``"fused"``.
        **kwargs: Passed to :class:`NavigationEnv`: ``sensing`` (a
            :class:`torchnav.config.SensingConfig`), ``backend``, or a section of it by name
            (``camera``, ``env``, ``stereo``, ``flow``, ``perturb``, ``images``).
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, scene: Any = "simple", sensor: str = "gt", **kwargs: Any) -> None:
        self.nav = NavigationEnv(scene, sensor, num_envs=1, seed=0, auto_reset=False, **kwargs)
        self.observation_space = spaces.Dict(
            {
                "distances": spaces.Box(
                    0.0, self.nav.camera.max_range, shape=(3,), dtype=np.float32
                ),
                "state": spaces.Discrete(NUM_STATES),
            }
        )
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self._started = False

    @staticmethod
    def _obs(obs: Observation) -> dict[str, Any]:
        return {
            "distances": obs.distances[0].numpy().astype(np.float32),
            "state": int(obs.state[0]),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None or not self._started:
            robot_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31))
            obs = self.nav.reset(seed=robot_seed)
            self._started = True
        else:
            obs = self.nav.reset_where(torch.ones(1, dtype=torch.bool))
        return self._obs(obs), {"true_distances": obs.true_distances[0].numpy()}

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise InputError(f"action: expected an integer in 0..{NUM_ACTIONS - 1}, got {action!r}")
        result = self.nav.step(torch.tensor([int(action)]))
        info = {
            "true_distances": result.observation.true_distances[0].numpy(),
            "path_length_cm": float(result.path_length[0]),
        }
        return (
            self._obs(result.observation),
            float(result.reward[0]),
            bool(result.terminated[0]),
            bool(result.truncated[0]),
            info,
        )
