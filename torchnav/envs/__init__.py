"""Environments: the batched :class:`NavigationEnv`, and its TorchRL and Gymnasium adapters.

``TorchRLNavigationEnv`` needs the ``rl`` extra (torchrl); ``GymNavigationEnv`` the ``gym``
extra (gymnasium), which also registers ``torchnav/Navigation-v0``. Both load lazily.
"""

from __future__ import annotations

from typing import Any

from torchnav.envs.navigation import (
    ACTION_NAMES,
    NUM_ACTIONS,
    NUM_STATES,
    NavigationEnv,
    Observation,
    StepResult,
    distance_bins,
    state_index,
)

__all__ = [
    "ACTION_NAMES", "NUM_ACTIONS", "NUM_STATES", "GymNavigationEnv", "NavigationEnv", "Observation",
    "StepResult", "TorchRLNavigationEnv", "distance_bins", "state_index"
]  # fmt: skip


def __getattr__(name: str) -> Any:
    if name == "TorchRLNavigationEnv":
        from torchnav.envs.torchrl_env import TorchRLNavigationEnv

        return TorchRLNavigationEnv
    if name == "GymNavigationEnv":
        from torchnav.envs.gym_env import GymNavigationEnv

        return GymNavigationEnv
    raise AttributeError(f"module 'torchnav.envs' has no attribute {name!r}")


def _register_gymnasium() -> None:
    try:
        import gymnasium
    except ImportError:  # the optional extra is not installed
        return
    if "torchnav/Navigation-v0" not in gymnasium.registry:
        gymnasium.register(
            id="torchnav/Navigation-v0",
            entry_point="torchnav.envs.gym_env:GymNavigationEnv",
            disable_env_checker=False,
        )


_register_gymnasium()
