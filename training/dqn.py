"""A deep Q-network learner from torchrl's own parts, on the same navigation task.

The tabular learner of :mod:`training.qlearning` against a DQN built from torchrl's pieces,
cleanrl style (one readable file, one config dataclass, one loop):

- :class:`torchrl.modules.QValueActor` over a :class:`torchrl.modules.MLP`, preceded by a small
  feature module for the chosen input variant (:data:`DQN_INPUTS`):

  * ``state`` — a one-hot of the 27-state index (:class:`StateOneHot`): exactly the
    information the tabular learner has;
  * ``distances`` — the three sensed wall distances, divided by ``distance_scale_cm`` and
    clipped to ``[0, distance_clip]`` (:class:`ScaledDistances`): what a function
    approximator can exploit beyond the bins;

- :class:`torchrl.modules.EGreedyModule` for exploration. ``epsilon_meaning = "paper"``
  keeps the paper's meaning of epsilon, the probability of the *greedy* action
  (``epsilon = 0.7``, constant, so the module explores with ``1 - 0.7 = 0.3``);
  ``"exploration"`` is the standard annealed exploration probability
  (``epsilon_start -> epsilon_end`` over ``epsilon_anneal_frames`` frames);
- :class:`torchrl.data.ReplayBuffer` over a :class:`torchrl.data.LazyTensorStorage`;
- :class:`torchrl.objectives.DQNLoss` with a target network (``delay_value=True``), a
  one-step TD target with ``gamma``: a collision (``terminated``) does not bootstrap, the
  step limit (``truncated``) does — as the tabular learner; the target network follows by
  :class:`torchrl.objectives.SoftUpdate` (``tau``) or :class:`~torchrl.objectives.HardUpdate`;
- torchrl's :class:`torchrl.collectors.Collector` over
  :class:`torchnav.envs.torchrl_env.TorchRLNavigationEnv` (``num_envs`` robots share the
  network), ``frames_per_batch`` frames per batch, ``utd_ratio`` gradient updates per frame.

:func:`train_dqn` trains seeds one after another (seed ``s`` seeds ``torch`` with
``derive_seed(s, "dqn")`` and robot ``k`` of its environment with ``s + k``, so robot 0 starts
where the tabular learner's robot of seed ``s`` starts) until each seed has ``epochs``
epochs, and writes the run folder of :mod:`training.runs`:

- ``metrics.csv`` — one row per epoch: an epoch is one robot's life from a reset to its
  collision or the step limit, its path length the odometer (the environment's
  ``"path_length"`` key at the step that ends it). With ``num_envs > 1`` the robots' epochs
  are numbered in the order they end (by step, then robot); the batch that completes the
  last epoch is the last one collected;
- ``policy.csv`` — the greedy action per state: for ``state`` the network at the 27 one-hot
  inputs; for ``distances`` the network evaluated at the bins' representative distances (5,
  15 and 40 cm for the bins ``(0,10]``, ``(10,20]``, ``>20``) — a summary of a policy that
  sees more than the bins;
- ``dqn.pt`` — per seed the Q-network's ``state_dict`` and the Q values at the 27
  representative inputs;
- ``tb/seed_<s>/`` — ``charts/path_length_cm``, ``charts/steps``, ``charts/collided``,
  ``charts/epsilon`` (exploration probability at the end of the epoch), ``losses/td_loss``
  (mean DQN loss of the updates since the previous epoch ended), ``charts/frames``;
- ``checkpoint.pt`` — written at collector-batch boundaries every ``checkpoint_every``
  frames, when a seed ends, and at the end of the batch in which SIGINT or SIGTERM came
  (the run then raises :class:`training.runs.Interrupted`).

Resume is exact: a checkpoint is taken between two collector batches, after the batch's
gradient updates, and holds everything the rest of the run depends on — the network, target
network and optimizer (``DQNLoss.state_dict``, ``Adam.state_dict``), the exploration module
(its ``eps`` buffer) and the target updater's counter, the replay buffer's contents and
cursor (``ReplayBuffer.state_dict``), the robots (:meth:`TorchRLNavigationEnv.run_state`:
poses, odometers, random streams, last observation), the collector (its ``state_dict``:
frame and iteration counters, trajectory ids; and its carrier, the tensordict it steps from
next, which ``Collector.state_dict`` does not hold and which is restored into the private
``Collector._carrier``), torch's global random state (the exploration draws of
``EGreedyModule`` and the replay buffer's sampling use it) and the metrics so far. A
resumed run rebuilds the same modules and collector, then loads all of that, so its
``metrics.csv`` equals an uninterrupted run's bit for bit on the same machine and thread
count. Finished seeds keep their whole state too, with the epochs that ended in their last
batch after the last one counted: resuming with a higher ``epochs`` continues every seed
and gives the run that was started with it.

Example:
    >>> import tempfile
    >>> cfg = DQNTrainConfig(epochs=2, dqn=DQNConfig(buffer_size=500, learning_starts=32))
    >>> with tempfile.TemporaryDirectory() as d:
    ...     result = train_dqn(cfg, d, progress=False)
    >>> len(result.metrics), tuple(result.policy.shape)
    (2, (1, 27))
"""

from __future__ import annotations

import contextlib
import io
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from layers.checks import InputError, check_choice, check_int, check_positive
from torchnav.envs.navigation import ACTION_NAMES, NUM_ACTIONS, NUM_STATES
from torchnav.io import atomic_write_bytes
from torchnav.rng import derive_seed
from torchnav.scene import load_scene
from training import runs
from training.qlearning import check_in_range, hyperparameter_checks
from training.runs import RunConfig, TrainResult

__all__ = [
    "DQN_INPUTS",
    "EPSILON_MEANINGS",
    "DQNConfig",
    "DQNTrainConfig",
    "ScaledDistances",
    "StateOneHot",
    "dqn_comparison_figure",
    "make_q_network",
    "representative_inputs",
    "train_dqn",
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


# ---------------------------------------------------------------------------- network
class StateOneHot(nn.Module):
    """The state index ``(...,)`` in ``0..26`` as a one-hot float vector ``(..., 27)``."""

    def forward(self, state: Tensor) -> Tensor:
        return nn.functional.one_hot(state.long(), NUM_STATES).to(torch.float32)


class ScaledDistances(nn.Module):
    """Distances ``(..., 3)`` in cm divided by ``scale_cm`` and clipped to ``[0, clip]``.

    A missing (NaN) or infinite estimate counts as far (``clip``).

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
    """The 27 network inputs that stand for the 27 states (``policy.csv``).

    ``state``: the indices ``0..26``; ``distances``: ``(N, 3)`` bin representatives
    (:data:`BIN_REPRESENTATIVES_CM`) in the state order ``9 b1 + 3 b2 + b3``.

    >>> representative_inputs(DQNConfig(input="distances"))[[0, 5, 26]].tolist()
    [[5.0, 5.0, 5.0], [5.0, 15.0, 40.0], [40.0, 40.0, 40.0]]
    """
    states = torch.arange(NUM_STATES)
    if config.input == "state":
        return states
    reps = torch.tensor(BIN_REPRESENTATIVES_CM, dtype=torch.float32)
    bins = torch.stack([states // 9, (states // 3) % 3, states % 3], dim=1)
    return reps[bins]


# ---------------------------------------------------------------------------- learner
class _Learner:
    """Everything of one seed's DQN: environment, modules, buffer, collector."""

    def __init__(self, config: DQNTrainConfig, seed: int, scene: str | None = None) -> None:
        from tensordict.nn import TensorDictSequential
        from torchrl.collectors import Collector
        from torchrl.data import LazyTensorStorage, ReplayBuffer
        from torchrl.envs import ExplorationType
        from torchrl.modules import EGreedyModule, QValueActor
        from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate, ValueEstimators

        from torchnav.envs.torchrl_env import TorchRLNavigationEnv

        cfg = config.dqn
        self.cfg = cfg
        self.key = "state" if cfg.input == "state" else "distances"
        torch.manual_seed(derive_seed(seed, "dqn"))  # network init, exploration, sampling
        self.env = TorchRLNavigationEnv(
            scene or config.scene,
            config.sensor,
            num_envs=cfg.num_envs,
            seed=seed,
            camera=config.camera,
            config=config.env,
            stereo=config.stereo,
            flow=config.flow,
            perturb=config.perturb,
            images=config.images,
        )
        spec = self.env.action_spec_unbatched
        self.network = make_q_network(cfg)  # the actor's (and the loss's online) parameters
        self.actor = QValueActor(self.network, in_keys=[self.key], spec=spec)
        self.explore = EGreedyModule(
            spec,
            eps_init=cfg.exploration_start,
            eps_end=cfg.exploration_end,
            annealing_num_steps=cfg.epsilon_anneal_frames,
        )
        self.policy = TensorDictSequential(self.actor, self.explore)
        self.loss = DQNLoss(
            self.actor,
            loss_function=cfg.loss_function,
            delay_value=True,
            double_dqn=cfg.double_dqn,
            action_space=spec,
        )
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
        self.updater: SoftUpdate | HardUpdate
        if cfg.target_update == "soft":
            self.updater = SoftUpdate(self.loss, tau=cfg.tau)
        else:
            self.updater = HardUpdate(
                self.loss, value_network_update_interval=cfg.hard_update_period
            )
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=cfg.lr)
        self.buffer = ReplayBuffer(
            storage=LazyTensorStorage(cfg.buffer_size), batch_size=cfg.batch_size
        )
        self.collector = Collector(
            self.env,
            self.policy,
            frames_per_batch=cfg.frames_per_batch,
            total_frames=-1,
            exploration_type=ExplorationType.RANDOM,
            auto_register_policy_transforms=False,  # the MLP policy needs no env transform
        )
        self.stored_keys = [
            self.key,
            "action",
            ("next", self.key),
            ("next", "reward"),
            ("next", "done"),
            ("next", "terminated"),
        ]

    @property
    def epsilon(self) -> float:
        """Current probability of a random action."""
        return float(self.explore.eps)

    def store(self, batch: Any) -> None:
        """Add a collector batch ``[N, T]`` to the replay buffer (only the keys the loss uses)."""
        self.buffer.extend(batch.select(*self.stored_keys).reshape(-1))

    def update(self) -> float:
        """One gradient step on a replay sample; returns the loss."""
        sample = self.buffer.sample()
        sample.set(("next", "reward"), sample.get(("next", "reward")) * self.cfg.reward_scale)
        loss = self.loss(sample)["loss"]
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.loss.parameters(), self.cfg.grad_clip)
        self.optim.step()
        self.updater.step()
        return float(loss.detach())

    @torch.no_grad()
    def q_representative(self) -> Tensor:
        """Q values ``(27, 3)`` at :func:`representative_inputs`."""
        return self.network(representative_inputs(self.cfg))

    def state_dict(self) -> dict[str, Any]:
        """The seed's whole state at a collector-batch boundary (see the module docstring)."""
        return {
            "loss": self.loss.state_dict(),
            "optim": self.optim.state_dict(),
            "explore": self.explore.state_dict(),
            "updater_counter": getattr(self.updater, "counter", None),
            "buffer": self.buffer.state_dict(),
            "env": self.env.run_state(),
            "collector": self.collector.state_dict(),
            "carrier": self.collector._carrier.clone(),
            "torch_rng": torch.get_rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` into freshly built modules."""
        self.loss.load_state_dict(state["loss"])
        self.optim.load_state_dict(state["optim"])
        self.explore.load_state_dict(state["explore"])
        if state["updater_counter"] is not None:
            self.updater.counter = state["updater_counter"]
        self.buffer.load_state_dict(state["buffer"])
        self.env.load_run_state(state["env"])
        self.collector.load_state_dict(state["collector"])
        self.collector._carrier = state["carrier"].clone()
        torch.set_rng_state(state["torch_rng"])

    def close(self) -> None:
        self.collector.shutdown()


# ---------------------------------------------------------------------------- training
def _new_progress() -> dict[str, Any]:
    """A seed's progress: its rows, counters, loss since the last epoch, the epochs that
    ended after its target in its last batch (``overflow``: row and scalars each)."""
    return {
        "rows": [],
        "epochs": 0,
        "frames": 0,
        "batches": 0,
        "loss_sum": 0.0,
        "loss_count": 0,
        "elapsed": 0.0,
        "overflow": [],
    }


def train_dqn(
    config: DQNTrainConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    on_checkpoint: Callable[[int], None] | None = None,
    on_epoch: Callable[[int], None] | None = None,
) -> TrainResult:
    """Train ``config.seeds`` DQN seeds one after another; write the run's files to ``out``.

    Sets torch's global random state (restored on return) — the exploration module and the
    replay buffer draw from it. SIGINT and SIGTERM stop the run at the end of the current
    collector batch: it writes its checkpoint and raises :class:`training.runs.Interrupted`.
    torchrl's log lines below WARNING are dropped while it trains (the rest goes through
    the progress bar).

    Args:
        config: The run.
        out: Output folder; created if its parent exists.
        resume: Continue the run in ``out`` from its checkpoint. ``config`` must equal the
            run's configuration but for ``checkpoint_every`` and a raised ``epochs``, up to
            which every seed then trains. Without it, ``out`` must not already hold a run.
        progress: Show a progress bar (epochs over all seeds).
        on_checkpoint: Called with the seed's frame count after each checkpoint (tests use
            it to interrupt a run).
        on_epoch: Called with the number of epochs that ended in a collector batch.

    Returns:
        :class:`training.runs.TrainResult`: ``q`` holds the Q values ``(K, 27, 3)`` at the
        representative inputs, ``policy`` their greedy actions, ``env_steps`` the frames
        collected per seed (all robots, including the unfinished epochs of the last batch).

    Raises:
        RunError: ``out`` unusable, nothing to resume, a corrupt checkpoint, or a config
            that differs from the run being resumed.
        Interrupted: SIGINT or SIGTERM (the checkpoint is written).
    """
    out = Path(out)
    with runs.StopSignals() as stop, _torchrl_warnings_only():
        state = runs.open_run(config, out, resume, ("seeds",), _upgrade_state)
        entries = {e["seed"]: e for e in state["seeds"]} if state else {}
        for seed, entry in entries.items():  # before the folder is touched
            runs.check(
                entry["learner"] is not None or entry["progress"]["epochs"] >= config.epochs,
                f"--resume: epochs: seed {seed} of the run in {out} finished in a checkpoint "
                "of format 1, which kept no learner state; it cannot train further (start a "
                "new run)",
            )
        scene = runs.scene_for(out, config, resume)
        load_scene(scene)  # a scene that does not load fails here, the folder untouched
        runs.begin_run(out, config, resume)
        rng_before = torch.get_rng_state()
        try:
            _train_seeds(config, out, scene, entries, stop, progress, on_checkpoint, on_epoch)
        finally:
            torch.set_rng_state(rng_before)

    seeds = config.seed_list
    done = [entries[s] for s in seeds]
    rows = runs.sorted_rows([r for e in done for r in e["progress"]["rows"]])
    q = torch.stack([e["q"] for e in done])
    policy = q.argmax(dim=2)
    runs.write_metrics(out, rows)
    runs.write_policy(out, seeds, policy)
    buf = io.BytesIO()
    torch.save(
        {
            "seeds": seeds,
            "input": config.dqn.input,
            "hidden_sizes": list(config.dqn.hidden_sizes),
            "state_dicts": [e["network"] for e in done],
            "q_representative": q,
            "representative_inputs": representative_inputs(config.dqn),
            "actions": list(ACTION_NAMES),
        },
        buf,
    )
    atomic_write_bytes(out / "dqn.pt", buf.getvalue())
    return TrainResult(
        metrics=rows,
        q=q,
        policy=policy,
        wall_time=sum(e["progress"]["elapsed"] for e in done),
        env_steps=[int(e["progress"]["frames"]) for e in done],
    )


def _train_seeds(
    config: DQNTrainConfig,
    out: Path,
    scene: str,
    entries: dict[int, dict[str, Any]],
    stop: runs.StopSignals,
    progress: bool,
    on_checkpoint: Callable[[int], None] | None,
    on_epoch: Callable[[int], None] | None,
) -> None:
    """Train every seed of ``entries`` (``seed -> {seed, progress, learner, finished, q,
    network}``, updated in place) that has fewer than ``config.epochs`` epochs."""
    from tqdm.auto import tqdm

    seeds, target = config.seed_list, config.epochs
    bar = tqdm(
        total=len(seeds) * target,
        initial=sum(min(e["progress"]["epochs"], target) for e in entries.values()),
        desc=f"dqn {config.scene}/{config.sensor}/{config.dqn.input}",
        unit="epoch",
        disable=not progress,
        leave=False,
    )

    def count(finished: int) -> None:
        bar.update(finished)
        if finished and on_epoch is not None:
            on_epoch(finished)

    def checkpoint(entry: dict[str, Any]) -> None:
        entries[entry["seed"]] = entry
        state = {"seeds": [entries[s] for s in seeds if s in entries]}
        rows = [r for s in seeds if s in entries for r in entries[s]["progress"]["rows"]]
        runs.save_checkpoint(out, config, state, rows)
        if on_checkpoint is not None:
            on_checkpoint(int(entry["progress"]["frames"]))

    try:
        for seed in seeds:
            entry = entries.get(seed)
            if entry is None or entry["progress"]["epochs"] < target:
                _train_seed(config, out, scene, seed, entry, stop, count, checkpoint)
            if stop.signum is not None:
                raise stop.interrupted(f"training {out}")
    finally:
        bar.close()


def _train_seed(
    config: DQNTrainConfig,
    out: Path,
    scene: str,
    seed: int,
    entry: dict[str, Any] | None,
    stop: runs.StopSignals,
    count: Callable[[int], None],
    checkpoint: Callable[[dict[str, Any]], None],
) -> None:
    """Train one seed from ``entry`` (``None``: from the start) to ``config.epochs`` epochs,
    handing each checkpoint's entry to ``checkpoint``."""
    cfg, target = config.dqn, config.epochs
    learner = _Learner(config, seed, scene)
    if entry is None:
        prog = _new_progress()
    else:
        learner.load_state_dict(entry["learner"])
        prog = entry["progress"]
    # Purge what a killed run logged after its last checkpoint (nothing if fresh).
    tb = runs.TensorBoard(out, [seed], {seed: prog["epochs"]})
    start, elapsed = time.perf_counter(), prog["elapsed"]

    def save(finished: bool) -> None:
        entry = {
            "seed": seed,
            "progress": dict(prog, elapsed=elapsed + time.perf_counter() - start),
            "learner": learner.state_dict(),
            "finished": finished,
        }
        if finished:
            entry["q"] = learner.q_representative().to(torch.float64)
            entry["network"] = {k: v.clone() for k, v in learner.network.state_dict().items()}
        checkpoint(entry)
        tb.flush()

    try:
        count(_take_overflow(prog, seed, target, tb))
        last_ckpt = prog["frames"] // config.checkpoint_every
        if prog["epochs"] < target:
            for batch in learner.collector:
                count(_record_epochs(batch, prog, seed, target, learner, tb))
                prog["frames"] += batch.numel()
                prog["batches"] += 1
                learner.store(batch)
                if cfg.epsilon_meaning == "exploration":
                    learner.explore.step(batch.numel())
                if prog["frames"] >= cfg.learning_starts:
                    for _ in range(cfg.updates_per_batch):
                        prog["loss_sum"] += learner.update()
                        prog["loss_count"] += 1
                if prog["epochs"] >= target:
                    break
                if stop.signum is not None:
                    save(finished=False)
                    raise stop.interrupted(f"training {out}")
                if prog["frames"] // config.checkpoint_every > last_ckpt:
                    last_ckpt = prog["frames"] // config.checkpoint_every
                    save(finished=False)
        tb.hparams(seed, _hparams(config, seed), prog["rows"])
        save(finished=True)
    finally:
        tb.close()
        learner.close()


def _record_epochs(
    batch: Any,
    prog: dict[str, Any],
    seed: int,
    target: int,
    learner: _Learner,
    tb: runs.TensorBoard,
) -> int:
    """Append a ``metrics.csv`` row per epoch that ended in ``batch`` ``[N, T]``, in step
    then robot order, up to ``target`` epochs (those after go to ``prog["overflow"]``);
    returns how many were appended."""
    nxt = batch.get("next")
    ended = nxt.get("done").reshape(batch.shape).T  # [T, N]
    if not bool(ended.any()):
        return 0
    path = nxt.get("path_length").reshape(batch.shape).T
    steps = nxt.get("steps").reshape(batch.shape).T
    collided = nxt.get("terminated").reshape(batch.shape).T
    count = 0
    for t, k in torch.nonzero(ended).tolist():
        row = {
            "seed": seed,
            "epoch": prog["epochs"] + len(prog["overflow"]),
            "path_length_cm": round(float(path[t, k]), 6),
            "steps": int(steps[t, k]),
            "collided": int(collided[t, k]),
        }
        td = prog["loss_sum"] / prog["loss_count"] if prog["loss_count"] else None
        prog["loss_sum"], prog["loss_count"] = 0.0, 0
        scalars = {
            "charts/epsilon": learner.epsilon,
            "losses/td_loss": td,
            "charts/frames": prog["frames"] + (t + 1) * batch.shape[0],
        }
        if prog["epochs"] < target:
            prog["rows"].append(row)
            tb.epoch(seed, row, scalars)
            prog["epochs"] += 1
            count += 1
        else:
            prog["overflow"].append((row, scalars))
    return count


def _take_overflow(prog: dict[str, Any], seed: int, target: int, tb: runs.TensorBoard) -> int:
    """Count the epochs of a seed's last batch that ended after its former target, up to
    ``target``; returns how many."""
    count = 0
    while prog["overflow"] and prog["epochs"] < target:
        row, scalars = prog["overflow"].pop(0)
        prog["rows"].append(row)
        tb.epoch(seed, row, scalars)
        prog["epochs"] += 1
        count += 1
    return count


def _hparams(config: DQNTrainConfig, seed: int) -> dict[str, Any]:
    c = config.dqn
    return {
        "learner": "dqn",
        "scene": config.scene,
        "sensor": config.sensor,
        "input": c.input,
        "lr": c.lr,
        "gamma": c.gamma,
        "epsilon_meaning": c.epsilon_meaning,
        "batch_size": c.batch_size,
        "utd_ratio": c.utd_ratio,
        "num_envs": c.num_envs,
        "seed": seed,
    }


def _upgrade_state(version: int, state: dict[str, Any]) -> dict[str, Any]:
    """A DQN checkpoint state of format 1 (``done`` and ``current``) in the current layout.
    Format 1 kept no learner state for finished seeds."""
    seeds = []
    for d in state["done"]:
        progress = {
            **_new_progress(),
            "rows": d["rows"],
            "epochs": len(d["rows"]),
            "frames": d["frames"],
            "elapsed": d["elapsed"],
        }
        seeds.append(
            {
                "seed": d["seed"],
                "progress": progress,
                "learner": None,
                "finished": True,
                "q": d["q"],
                "network": d["network"],
            }
        )
    current = state["current"]
    if current is not None:
        seeds.append(
            {
                "seed": current["seed"],
                "progress": {**_new_progress(), **current["progress"]},
                "learner": current["learner"],
                "finished": False,
            }
        )
    return {"seeds": seeds}


@contextlib.contextmanager
def _torchrl_warnings_only() -> Iterator[None]:
    """Drop torchrl's log lines below WARNING (it reports, say, each replay buffer's first
    write at INFO, which would break the progress bar) and write the others through tqdm."""
    import torchrl  # noqa: F401  (it sets up its logger when first imported)
    from tqdm.contrib.logging import logging_redirect_tqdm

    logger = logging.getLogger("torchrl")
    level = logger.level
    logger.setLevel(max(level, logging.WARNING))
    try:
        with logging_redirect_tqdm(loggers=[logger]):
            yield
    finally:
        logger.setLevel(level)


# ---------------------------------------------------------------------------- figure
def dqn_comparison_figure(
    tabular: dict[tuple[str, str], list[dict[str, Any]]],
    dqn: dict[tuple[str, str], list[dict[str, Any]]],
    window: int = 10,
) -> Any:
    """Tabular vs DQN path length per epoch, one panel per sensor (mean over seeds,
    smoothed over ``window`` epochs, and the min–max spread)."""
    import numpy as np

    from training.plots import SENSOR_TITLES, path_curves, plt, smooth

    keys = list(dqn)
    fig, axes = plt.subplots(1, len(keys), figsize=(4.4 * len(keys), 3.4), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        for label, color, rows in (
            ("tabular", "C0", tabular.get(key)),
            ("DQN (state)", "C1", dqn[key]),
        ):
            if not rows:
                continue
            seeds, curves = path_curves(rows)
            sm = smooth(curves, window)
            t = np.arange(curves.shape[1])
            ax.fill_between(t, sm.min(axis=0), sm.max(axis=0), alpha=0.2, color=color)
            ax.plot(t, sm.mean(axis=0), lw=1.5, color=color, label=f"{label}, {len(seeds)} seeds")
        ax.set_title(f"{key[0]}, {SENSOR_TITLES.get(key[1], key[1])}")
        ax.set_xlabel("epoch")
        ax.set_ylabel(f"path length (m), {window}-epoch mean")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig
