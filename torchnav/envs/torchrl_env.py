"""TorchRL adapter of :class:`~torchnav.envs.navigation.NavigationEnv` (extra ``rl``).

:class:`TorchRLNavigationEnv` is an :class:`torchrl.envs.EnvBase` with ``batch_size=[N]``:
``N`` robots step together; finished robots are reset by TorchRL's partial resets
(the ``"_reset"`` mask), as its collectors do. Keys:

- ``"distances"`` ``(N, 3)`` float32 — sensed wall distances (cm), ``beta = (+60, 0, -60)``;
- ``"state"`` ``(N,)`` int64 in ``0..26`` — the paper's state index;
- ``"action"`` ``(N,)`` int64 in ``0..2`` — forward, clockwise, counter-clockwise;
- ``"reward"``, ``"done"``, ``"terminated"``, ``"truncated"`` ``(N, 1)``.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchnav.envs.navigation import (
    NUM_ACTIONS,
    NUM_STATES,
    NavigationEnv,
    Observation,
    _replace_rows,
)

__all__ = ["TorchRLNavigationEnv"]


class TorchRLNavigationEnv(EnvBase):
    """The navigation task as a batched TorchRL environment.

    Args:
        scene: Scene name, path or :class:`~torchnav.scene.Scene`.
        sensor: ``"gt"``, ``"stereo"`` or ``"flow"``.
        num_envs: Number of robots ``N`` (the batch size).
        seed: Seed of robot 0 (robot ``k`` uses ``seed + k``).
        device: Device of the returned tensors (the simulation runs on the CPU).
        **kwargs: Passed to :class:`NavigationEnv` (``camera``, ``config``, ``stereo``, ``flow``).

    Example:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = TorchRLNavigationEnv("simple", "gt", num_envs=2)
        >>> check_env_specs(env)
        >>> env.rollout(3)["next", "state"].shape
        torch.Size([2, 3])
    """

    def __init__(
        self,
        scene: Any = "simple",
        sensor: str = "gt",
        num_envs: int = 1,
        seed: int = 0,
        device: str | torch.device = "cpu",
        **kwargs: Any,
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.nav = NavigationEnv(scene, sensor, num_envs, seed, auto_reset=False, **kwargs)
        n = num_envs
        self.observation_spec = Composite(
            distances=Unbounded(shape=(n, 3), dtype=torch.float32, device=self.device),
            state=Categorical(NUM_STATES, shape=(n,), dtype=torch.int64, device=self.device),
            shape=(n,),
            device=self.device,
        )
        self.action_spec = Categorical(
            NUM_ACTIONS, shape=(n,), dtype=torch.int64, device=self.device
        )
        self.reward_spec = Unbounded(shape=(n, 1), dtype=torch.float32, device=self.device)
        self.done_spec = Composite(
            done=Categorical(2, shape=(n, 1), dtype=torch.bool, device=self.device),
            terminated=Categorical(2, shape=(n, 1), dtype=torch.bool, device=self.device),
            truncated=Categorical(2, shape=(n, 1), dtype=torch.bool, device=self.device),
            shape=(n,),
            device=self.device,
        )
        self._seed = seed
        self._obs: Observation | None = None

    def _observation_td(self, obs: Observation) -> TensorDict:
        return TensorDict(
            {
                "distances": obs.distances.to(torch.float32),
                "state": obs.state.to(torch.int64),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1).cpu()
        if self._obs is None:  # first reset, or after set_seed: seed every robot's stream
            self._obs = self.nav.reset(seed=self._seed)
        else:  # later resets continue each robot's own random stream
            if mask is None:
                mask = torch.ones(self.nav.num_envs, dtype=torch.bool)
            fresh = self.nav.reset_where(mask)
            self._obs = Observation(
                *(_replace_rows(o, mask, f) for o, f in zip(self._obs, fresh, strict=True))
            )
        return self._observation_td(self._obs)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get("action").reshape(-1).cpu().long()
        result = self.nav.step(actions)
        self._obs = result.observation
        out = self._observation_td(result.observation)
        out.set("reward", result.reward.to(torch.float32).unsqueeze(-1).to(self.device))
        terminated = result.terminated.unsqueeze(-1).to(self.device)
        truncated = result.truncated.unsqueeze(-1).to(self.device)
        out.set("terminated", terminated)
        out.set("truncated", truncated)
        out.set("done", terminated | truncated)
        return out

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._seed = int(seed)
            self._obs = None
