"""TorchRL adapter of :class:`~torchnav.envs.navigation.NavigationEnv` (extra ``rl``).

:class:`TorchRLNavigationEnv` is an :class:`torchrl.envs.EnvBase` with ``batch_size=[N]``:
``N`` robots step together; finished robots are reset by TorchRL's partial resets
(the ``"_reset"`` mask), as its collectors do. Keys:

- ``"distances"`` ``(N, 3)`` float32 — sensed wall distances (cm), ``beta = (+60, 0, -60)``;
- ``"state"`` ``(N,)`` int64 in ``0..26`` — the paper's state index;
- ``"path_length"`` ``(N, 1)`` float32 — the epoch's odometer so far (cm; 0 right after a
  reset; at a step that ends the epoch, the finished epoch's total, as
  :attr:`~torchnav.envs.navigation.StepResult.path_length`);
- ``"steps"`` ``(N, 1)`` int64 — steps taken in the epoch so far (its total when it ends);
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
    EnvStateError,
    NavigationEnv,
    Observation,
)

__all__ = ["TorchRLNavigationEnv"]


class TorchRLNavigationEnv(EnvBase):
    """The navigation task as a batched TorchRL environment.

    Args:
        scene: Scene name, path or :class:`~torchnav.scene.Scene`.
        sensor: ``"gt"``, ``"stereo"``, ``"flow"`` or ``"fused"``.
        num_envs: Number of robots ``N`` (the batch size).
        seed: Seed of robot 0 (robot ``k`` uses ``seed + k``).
        device: Device of the returned tensors (the simulation runs on the CPU).
        **kwargs: Passed to :class:`NavigationEnv`: ``sensing`` (a
            :class:`torchnav.config.SensingConfig`), ``backend``, or a section of it by name
            (``camera``, ``env``, ``stereo``, ``flow``, ``perturb``, ``images``).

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
            path_length=Unbounded(shape=(n, 1), dtype=torch.float32, device=self.device),
            steps=Unbounded(shape=(n, 1), dtype=torch.int64, device=self.device),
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
        self._path_length = torch.zeros(n, dtype=torch.float64)
        self._steps = torch.zeros(n, dtype=torch.long)

    def _observation_td(self, obs: Observation) -> TensorDict:
        return TensorDict(
            {
                "distances": obs.distances.to(torch.float32),
                "state": obs.state.to(torch.int64),
                "path_length": self._path_length.to(torch.float32).unsqueeze(-1),
                "steps": self._steps.unsqueeze(-1).clone(),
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
            self._path_length = torch.zeros(self.nav.num_envs, dtype=torch.float64)
            self._steps = torch.zeros(self.nav.num_envs, dtype=torch.long)
        else:  # later resets continue each robot's own random stream
            if mask is None:
                mask = torch.ones(self.nav.num_envs, dtype=torch.bool)
            fresh = self.nav.reset_where(mask)
            self._obs = self._obs.with_rows(mask, fresh)
            self._path_length = torch.where(mask, 0.0, self._path_length)
            self._steps = torch.where(mask, 0, self._steps)
        return self._observation_td(self._obs)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get("action").reshape(-1).cpu().long()
        result = self.nav.step(actions)
        self._obs = result.observation
        self._path_length = result.path_length.clone()
        self._steps = result.steps.clone()
        out = self._observation_td(result.observation)
        out.set("reward", result.reward.to(torch.float32).unsqueeze(-1).to(self.device))
        terminated = result.terminated.unsqueeze(-1).to(self.device)
        truncated = result.truncated.unsqueeze(-1).to(self.device)
        out.set("terminated", terminated)
        out.set("truncated", truncated)
        out.set("done", terminated | truncated)
        return out

    def run_state(self) -> dict[str, Any]:
        """Where the robots are and what they last sensed, for exact checkpoints.

        Holds :meth:`NavigationEnv.state_dict` (poses, odometers, random streams) and the
        last observation (which :meth:`NavigationEnv.observe` cannot recompute for the flow
        sensor: it depends on the last action). Restore with :meth:`load_run_state`.
        """
        if self._obs is None:
            raise EnvStateError("TorchRLNavigationEnv: call reset() before run_state()")
        return {
            "nav": self.nav.state_dict(),
            "obs": tuple(o.clone() for o in self._obs),
            "path_length": self._path_length.clone(),
            "steps": self._steps.clone(),
            "seed": self._seed,
        }

    def load_run_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`run_state` returned."""
        self.nav.load_state_dict(state["nav"])
        self._obs = Observation(*(o.clone() for o in state["obs"]))
        self._path_length = state["path_length"].clone()
        self._steps = state["steps"].clone()
        self._seed = int(state["seed"])

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._seed = int(seed)
            self._obs = None
