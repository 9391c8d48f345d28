"""The DQN's hyperparameters and its Q-network (the model half of :mod:`training.dqn`).

:class:`DQNConfig` holds one field per knob of the learner (cleanrl style),
:class:`DQNTrainConfig` one DQN training run; :func:`make_q_network` builds the network
for the input variant (:data:`DQN_INPUTS`), :func:`representative_inputs` the 27 inputs
that stand for the 27 states in ``policy.csv``. :mod:`training.dqn` re-exports all of it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import torch
from torch import Tensor, nn

from layers.checks import InputError, check_choice, check_int, check_positive
from torchnav.envs.navigation import NUM_ACTIONS, NUM_STATES
from training.qlearning import check_in_range, hyperparameter_checks
from training.runs import RunConfig

__all__ = [
    "BIN_REPRESENTATIVES_CM",
    "DQN_INPUTS",
    "EPSILON_MEANINGS",
    "DQNConfig",
    "DQNTrainConfig",
    "ScaledDistances",
    "StateOneHot",
    "make_q_network",
    "representative_inputs",
]

#: The input variants: the one-hot state index, or the three scaled distances.
DQN_INPUTS: tuple[str, ...] = ("state", "distances")
#: ``paper``: epsilon is the probability of the greedy action; ``exploration``: the usual
#: annealed probability of a random action.
EPSILON_MEANINGS: tuple[str, ...] = ("paper", "exploration")
#: Representative distance (cm) of each bin ``(0,10]``, ``(10,20]``, ``>20`` for ``policy.csv``.
BIN_REPRESENTATIVES_CM: tuple[float, float, float] = (5.0, 15.0, 40.0)


@dataclass(frozen=True)
class DQNConfig:
    """Hyperparameters of the DQN learner (cleanrl style: one field per knob)."""

    input: str = "state"
    """Input variant: ``state`` (one-hot of the 27-state index, the tabular learner's
    information) or ``distances`` (the three sensed distances, scaled and clipped)."""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """Widths of the MLP's hidden layers (ReLU)."""
    lr: float = 1e-3
    """Adam learning rate."""
    gamma: float = 0.98
    """Discount factor (Table 5)."""
    loss_function: str = "smooth_l1"
    """TD loss: ``l2`` or ``smooth_l1`` (Huber); rewards of -100 make Huber the calmer one."""
    double_dqn: bool = False
    """Double DQN targets (the online network picks the next action)."""
    reward_scale: float = 0.01
    """Rewards are multiplied by this in the loss only (-100 -> -1); the policy is unchanged."""
    buffer_size: int = 100_000
    """Replay buffer capacity (transitions)."""
    batch_size: int = 512
    """Transitions per gradient update. An update costs nearly the same at 128 and at 512
    transitions (its cost is torchrl's per-call overhead); with ``utd_ratio`` it sets the
    replayed transitions per frame, 512 x 0.0625 = 32."""
    learning_starts: int = 1_000
    """Frames collected before the first gradient update."""
    frames_per_batch: int = 16
    """Frames per collector batch, over all robots (a multiple of ``num_envs``)."""
    utd_ratio: float = 0.0625
    """Gradient updates per collected frame (``round(utd_ratio * frames_per_batch)`` per
    batch, at least one): one update per 16 frames."""
    target_update: str = "soft"
    """Target network updates: ``soft`` (:class:`SoftUpdate`, ``tau``) or ``hard``
    (:class:`HardUpdate`, every ``hard_update_period`` gradient updates)."""
    tau: float = 0.02
    """Soft update rate: ``target += tau * (online - target)`` after each gradient update
    (at one update per 16 frames, 0.02 makes the target follow per frame about as fast as
    0.005 at four updates)."""
    hard_update_period: int = 500
    """Gradient updates between two copies of the online network into the target."""
    grad_clip: float = 10.0
    """Clip the gradients' global norm to this (``0`` disables)."""
    epsilon_meaning: str = "paper"
    """``paper``: ``epsilon`` is the probability of the greedy action (the paper's meaning;
    the exploration module explores with ``1 - epsilon``, constant). ``exploration``: the
    standard annealed probability of a random action, ``epsilon_start -> epsilon_end``."""
    epsilon: float = 0.7
    """Probability of the greedy action (``epsilon_meaning = "paper"``; the paper: 0.7)."""
    epsilon_start: float = 1.0
    """Initial exploration probability (``epsilon_meaning = "exploration"``)."""
    epsilon_end: float = 0.05
    """Final exploration probability (``epsilon_meaning = "exploration"``)."""
    epsilon_anneal_frames: int = 10_000
    """Frames over which the exploration probability anneals linearly
    (``epsilon_meaning = "exploration"``). Short, because the budget counts epochs and a
    nearly random robot's epochs are short: 10 000 frames are the first ~100 epochs."""
    distance_scale_cm: float = 40.0
    """``distances`` input: distances are divided by this (40 cm: the top of the bins' scale)."""
    distance_clip: float = 2.0
    """``distances`` input: scaled distances are clipped to ``[0, distance_clip]`` (missing
    or infinite estimates count as far, as for the bins)."""
    num_envs: int = 16
    """Robots sharing the network: one TorchRL environment with batch size ``num_envs``,
    stepped together by the collector, each step adding ``num_envs`` transitions to the
    replay buffer. Each robot's life is one epoch of the run (the budget ``epochs`` counts
    the robots' epochs together, as it counts one robot's with ``num_envs = 1``). 16 was
    the fastest measured (``docs/benchmarks.md``): the per-step overhead of the collector
    is shared by 16 frames."""

    def __post_init__(self) -> None:
        with hyperparameter_checks():
            check_choice("input", self.input, DQN_INPUTS)
            check_choice("loss_function", self.loss_function, ("l2", "smooth_l1"))
            check_choice("target_update", self.target_update, ("soft", "hard"))
            check_choice("epsilon_meaning", self.epsilon_meaning, EPSILON_MEANINGS)
            if not isinstance(self.double_dqn, bool):
                raise InputError(f"double_dqn: expected a boolean, got {self.double_dqn!r}")
            if not isinstance(self.hidden_sizes, tuple) or not self.hidden_sizes:
                raise InputError(
                    f"hidden_sizes: expected positive integers, got {self.hidden_sizes!r}"
                )
            for k, size in enumerate(self.hidden_sizes):
                check_int(f"hidden_sizes[{k}]", size, minimum=1)
            for name in (
                "buffer_size",
                "batch_size",
                "frames_per_batch",
                "hard_update_period",
                "epsilon_anneal_frames",
                "num_envs",
            ):
                check_int(name, getattr(self, name), minimum=1)
            check_int("learning_starts", self.learning_starts)
            for name in ("gamma", "epsilon", "epsilon_start", "epsilon_end"):
                check_in_range(name, getattr(self, name), 0.0, 1.0)
            for name in ("lr", "reward_scale", "utd_ratio", "distance_scale_cm", "distance_clip"):
                check_positive(name, getattr(self, name))
            check_positive("tau", self.tau)
            check_in_range("tau", self.tau, 0.0, 1.0)
            check_positive("grad_clip", self.grad_clip, allow_zero=True)
            if self.frames_per_batch % self.num_envs:
                raise InputError(
                    f"frames_per_batch: expected a multiple of num_envs ({self.num_envs}), "
                    f"got {self.frames_per_batch}"
                )

    @property
    def updates_per_batch(self) -> int:
        """Gradient updates after each collector batch."""
        return max(1, round(self.utd_ratio * self.frames_per_batch))

    @property
    def exploration_start(self) -> float:
        """Probability of a random action at the start (what the exploration module holds)."""
        if self.epsilon_meaning == "paper":
            return 1.0 - self.epsilon
        return self.epsilon_start

    @property
    def exploration_end(self) -> float:
        """Probability of a random action after annealing."""
        if self.epsilon_meaning == "paper":
            return 1.0 - self.epsilon
        return self.epsilon_end


@dataclass(frozen=True)
class DQNTrainConfig(RunConfig):
    """One DQN training run: ``seeds`` seeds ``seed, seed+1, ...`` trained one after another."""

    learner: ClassVar[str] = "dqn"

    dqn: DQNConfig = field(default_factory=DQNConfig)
    """The learner's hyperparameters."""


class StateOneHot(nn.Module):
    """The state index ``(...,)`` in ``0..26`` as a one-hot float vector ``(..., 27)``."""

    def forward(self, state: Tensor) -> Tensor:
        return nn.functional.one_hot(state.long(), NUM_STATES).to(torch.float32)


class ScaledDistances(nn.Module):
    """Distances ``(..., 3)`` in cm divided by ``scale_cm`` and clipped to ``[0, clip]``; a
    missing (NaN) or infinite estimate counts as far (``clip``).

    >>> ScaledDistances(40.0, 2.0)(torch.tensor([20.0, 200.0, float("nan")])).tolist()
    [0.5, 2.0, 2.0]
    """

    def __init__(self, scale_cm: float, clip: float) -> None:
        super().__init__()
        self.scale_cm = float(scale_cm)
        self.clip = float(clip)

    def forward(self, distances: Tensor) -> Tensor:
        x = distances.to(torch.float32) / self.scale_cm
        x = torch.nan_to_num(x, nan=self.clip, posinf=self.clip, neginf=0.0)
        return x.clamp(0.0, self.clip)


def make_q_network(config: DQNConfig) -> nn.Module:
    """Feature module of the input variant followed by an MLP with one output per action."""
    from torchrl.modules import MLP

    if config.input == "state":
        features: nn.Module = StateOneHot()
        width = NUM_STATES
    else:
        features = ScaledDistances(config.distance_scale_cm, config.distance_clip)
        width = 3
    mlp = MLP(
        in_features=width,
        out_features=NUM_ACTIONS,
        num_cells=list(config.hidden_sizes),
        activation_class=nn.ReLU,
    )
    return nn.Sequential(features, mlp)


def representative_inputs(config: DQNConfig) -> Tensor:
    """The 27 network inputs that stand for the 27 states (``policy.csv``): ``state``, the
    indices; ``distances``, ``(27, 3)`` :data:`BIN_REPRESENTATIVES_CM` in state order.

    >>> representative_inputs(DQNConfig(input="distances"))[[0, 5, 26]].tolist()
    [[5.0, 5.0, 5.0], [5.0, 15.0, 40.0], [40.0, 40.0, 40.0]]
    """
    states = torch.arange(NUM_STATES)
    if config.input == "state":
        return states
    reps = torch.tensor(BIN_REPRESENTATIVES_CM, dtype=torch.float32)
    bins = torch.stack([states // 9, (states // 3) % 3, states % 3], dim=1)
    return reps[bins]
