"""The tabular Q-learner of the paper's Table 5, batched over independent runs.

``K`` runs (one per seed) each own a ``27 x 3`` Q table and a random stream; one call of
:meth:`TabularQLearner.act` / :meth:`~TabularQLearner.update` serves all of them, so ``K``
seeds train in one pass and run ``k`` gives the same result alone or among others.

Epsilon keeps the paper's meaning: with probability ``epsilon = 0.7`` the robot takes the
*greedy* action (ties broken at random), otherwise a uniformly random one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from torchnav.rng import UniformStreams

__all__ = ["QLearningConfig", "TabularQLearner"]


@dataclass(frozen=True)
class QLearningConfig:
    """Hyperparameters of Table 5."""

    alpha: float = 0.05
    """Learning rate."""
    gamma: float = 0.98
    """Discount factor."""
    epsilon: float = 0.7
    """Probability of taking the greedy action (the paper's meaning of epsilon)."""
    bootstrap_terminal: bool = False
    """Bootstrap from the state after a collision (Table 5 does; the standard choice, ours,
    does not). Truncation at the step limit always bootstraps."""
    initial_q: float = 0.0
    """Initial value of every Q-table entry."""

    def __post_init__(self) -> None:
        for name, lo, hi in (("alpha", 0.0, 1.0), ("gamma", 0.0, 1.0), ("epsilon", 0.0, 1.0)):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not lo <= value <= hi
            ):
                raise ValueError(f"{name}: expected a number in [{lo}, {hi}], got {value!r}")


class TabularQLearner:
    """``K`` independent tabular Q-learners (Table 5).

    Args:
        seeds: One seed per run; run ``k`` draws its exploration from its own stream.
        config: Hyperparameters.
        num_states: Number of states (27).
        num_actions: Number of actions (3).

    Example:
        >>> agent = TabularQLearner([0, 1])
        >>> a = agent.act(torch.tensor([4, 4]))
        >>> td = agent.update(torch.tensor([4, 4]), a, torch.tensor([-5.0, 0.0]),
        ...                   torch.tensor([5, 5]), torch.tensor([False, True]))
        >>> tuple(agent.q.shape)
        (2, 27, 3)
    """

    def __init__(
        self,
        seeds: Sequence[int],
        config: QLearningConfig | None = None,
        num_states: int = 27,
        num_actions: int = 3,
    ) -> None:
        self.config = config or QLearningConfig()
        self.seeds = [int(s) for s in seeds]
        self.num_states = num_states
        self.num_actions = num_actions
        self.q = torch.full(
            (len(self.seeds), num_states, num_actions), self.config.initial_q, dtype=torch.float64
        )
        self.streams = UniformStreams(self.seeds, "agent")
        self._rows = torch.arange(len(self.seeds))

    @property
    def num_runs(self) -> int:
        """Number of independent runs ``K``."""
        return len(self.seeds)

    def act(self, states: Tensor) -> Tensor:
        """Epsilon-greedy actions, one per run. Consumes two numbers of each run's stream.

        Shape:
            states ``(K,)`` long -> ``(K,)`` long.
        """
        u = self.streams.draw(2)  # [K,2]: explore-or-exploit, which action
        values = self.q[self._rows, states]  # [K,A]
        best = values == values.max(dim=1, keepdim=True).values  # [K,A] ties
        count = best.sum(dim=1)
        # The floor(u * count)-th maximal action, ties broken uniformly at random.
        pick = (u[:, 1] * count).long().clamp(max=self.num_actions - 1)
        rank = best.cumsum(dim=1) - 1
        greedy = torch.argmax((best & (rank == pick[:, None])).to(torch.int8), dim=1)
        random_action = (u[:, 1] * self.num_actions).long().clamp(max=self.num_actions - 1)
        return torch.where(u[:, 0] < self.config.epsilon, greedy, random_action)

    def update(
        self,
        states: Tensor,
        actions: Tensor,
        rewards: Tensor,
        next_states: Tensor,
        terminated: Tensor,
        active: Tensor | None = None,
    ) -> Tensor:
        """One Q-learning update per run (Table 5); returns the TD errors ``(K,)``.

        ``Q[s, a] += alpha * (r + gamma * max_a' Q[s', a'] - Q[s, a])``, without the
        bootstrap term where ``terminated`` (unless ``config.bootstrap_terminal``). Runs
        with ``active == False`` are left unchanged.
        """
        cfg = self.config
        q_sa = self.q[self._rows, states, actions]
        bootstrap = self.q[self._rows, next_states].max(dim=1).values
        if not cfg.bootstrap_terminal:
            bootstrap = torch.where(terminated, 0.0, bootstrap)
        td = rewards.to(torch.float64) + cfg.gamma * bootstrap - q_sa
        if active is not None:
            td = torch.where(active, td, 0.0)
        self.q[self._rows, states, actions] = q_sa + cfg.alpha * td
        return td

    def greedy_policy(self) -> Tensor:
        """Greedy action per run and state, ties to the lowest index. Returns ``(K, 27)``."""
        return self.q.argmax(dim=2)

    def state_dict(self) -> dict[str, Any]:
        """Q tables and random streams, for checkpoints."""
        return {
            "seeds": list(self.seeds),
            "q": self.q.clone(),
            "streams": self.streams.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""
        if list(state["seeds"]) != self.seeds:
            raise ValueError(f"state: expected seeds {self.seeds}, got {list(state['seeds'])}")
        if state["q"].shape != self.q.shape:
            raise ValueError(
                f"state: expected q {tuple(self.q.shape)}, got {tuple(state['q'].shape)}"
            )
        self.q = state["q"].clone()
        self.streams.load_state_dict(state["streams"])
