"""The tabular Q-learner of the paper's Table 5, batched over independent runs, and its
training loop.

``K`` runs (one per seed) each own a ``27 x 3`` Q table and a random stream; one call of
:meth:`TabularQLearner.act` / :meth:`~TabularQLearner.update` serves all of them, and run
``k`` gives the same result alone or among others. Epsilon keeps the paper's meaning: the
probability of the *greedy* action (ties broken at random).

:func:`train` runs the seeds of a :class:`TrainConfig` in one batched environment and writes
the run folder of :mod:`training.runs` and ``q_table.pt`` (the ``(K, 27, 3)`` tables and the
seeds); its checkpoint holds the whole state, so ``resume=True`` ends with exactly the
metrics of an uninterrupted run.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from layers.checks import ConfigError, InputError
from torchnav.envs.navigation import ACTION_NAMES, NavigationEnv
from torchnav.io import atomic_write_bytes
from torchnav.rng import UniformStreams
from training import runs
from training.runs import RunConfig, RunError, TrainResult

__all__ = [
    "LearnerConfigError",
    "QLearningConfig",
    "TabularQLearner",
    "TrainConfig",
    "check_in_range",
    "hyperparameter_checks",
    "train",
]


class LearnerConfigError(ConfigError, RunError):
    """A learner's hyperparameter is invalid.

    A :class:`~layers.checks.ConfigError` (hence a :class:`ValueError`) and a
    :class:`~training.runs.RunError`, as every other invalid part of a run's configuration.
    """


@contextlib.contextmanager
def hyperparameter_checks() -> Iterator[None]:
    """Raise the :class:`~layers.checks.InputError` of a check inside the block (the
    :mod:`layers.checks` functions, :func:`check_in_range`) as :class:`LearnerConfigError`.

    Example:
        >>> from layers.checks import check_positive
        >>> with hyperparameter_checks():
        ...     check_positive("lr", -1.0)
        Traceback (most recent call last):
        ...
        training.qlearning.LearnerConfigError: lr: expected a finite positive number, got -1.0
    """
    try:
        yield
    except InputError as err:
        raise LearnerConfigError(str(err)) from None


def check_in_range(name: str, value: object, low: float, high: float) -> float:
    """``value`` as a float after checking that it is a real number in ``[low, high]``.

    Raises:
        InputError: a bool, a non-number, NaN, or a number outside ``[low, high]``.

    Example:
        >>> check_in_range("gamma", 1.5, 0.0, 1.0)
        Traceback (most recent call last):
        ...
        layers.checks.InputError: gamma: expected a number in [0.0, 1.0], got 1.5
    """
    if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
        raise InputError(f"{name}: expected a number in [{low}, {high}], got {value!r}")
    return float(value)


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
        with hyperparameter_checks():
            for name in ("alpha", "gamma", "epsilon"):
                check_in_range(name, getattr(self, name), 0.0, 1.0)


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
        self._rows = np.arange(len(self.seeds))

    @property
    def num_runs(self) -> int:
        """Number of independent runs ``K``."""
        return len(self.seeds)

    def act(self, states: Tensor) -> Tensor:
        """Epsilon-greedy actions, one per run. Consumes two numbers of each run's stream.

        Shape:
            states ``(K,)`` long -> ``(K,)`` long.
        """
        u = self.streams.draw(2).numpy()  # [K,2]: explore-or-exploit, which action
        values = self.q.numpy()[self._rows, states.numpy()]  # [K,A]
        best = values == values.max(axis=1, keepdims=True)  # [K,A] ties
        count = best.sum(axis=1)
        # The floor(u * count)-th maximal action, ties broken uniformly at random.
        last = self.num_actions - 1
        pick = np.minimum((u[:, 1] * count).astype(np.int64), last)
        rank = best.cumsum(axis=1) - 1
        greedy = np.argmax(best & (rank == pick[:, None]), axis=1)
        random_action = np.minimum((u[:, 1] * self.num_actions).astype(np.int64), last)
        return torch.from_numpy(np.where(u[:, 0] < self.config.epsilon, greedy, random_action))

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
        q = self.q.numpy()  # the table itself: the update writes through
        s, a = states.numpy(), actions.numpy()
        q_sa = q[self._rows, s, a]
        bootstrap = q[self._rows, next_states.numpy()].max(axis=1)
        if not cfg.bootstrap_terminal:
            bootstrap = np.where(terminated.numpy(), 0.0, bootstrap)
        td = rewards.numpy().astype(np.float64) + cfg.gamma * bootstrap - q_sa
        if active is not None:
            td = np.where(active.numpy(), td, 0.0)
        q[self._rows, s, a] = q_sa + cfg.alpha * td
        return torch.from_numpy(td)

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
            raise InputError(f"state: expected seeds {self.seeds}, got {list(state['seeds'])}")
        if state["q"].shape != self.q.shape:
            raise InputError(
                f"state: expected q {tuple(self.q.shape)}, got {tuple(state['q'].shape)}"
            )
        self.q = state["q"].clone()
        self.streams.load_state_dict(state["streams"])


@dataclass(frozen=True)
class TrainConfig(RunConfig):
    """One run of the tabular learner: ``seeds`` runs with seeds ``seed, seed+1, ...``
    trained together (cleanrl style)."""

    learner: ClassVar[str] = "tabular"

    q_image_every: int = 50
    """Epochs between Q-table images in TensorBoard."""
    learning: QLearningConfig = field(default_factory=QLearningConfig)
    """Q-learning hyperparameters (Table 5)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        runs.check_positive_ints(self, ("q_image_every",))


_LOOP_KEYS = ("obs_state", "rows", "epochs_done", "err_sum", "td_sum", "total_steps")
#: What the learner's checkpoint state holds.
_STATE_KEYS = ("env", "agent", *_LOOP_KEYS, "global_step", "elapsed")


@dataclass
class _Loop:
    """The training loop's own state (a checkpoint holds it under :data:`_STATE_KEYS`): per
    run ``(K,)`` the observed state, epochs done, the current epoch's summed sensor error
    (cm) and ``|TD error|``, and steps trained; the ``metrics.csv`` rows so far, the batched
    environment's steps, and the seconds trained before this segment."""

    obs_state: Tensor
    rows: list[dict[str, Any]]
    epochs_done: Tensor
    err_sum: Tensor
    td_sum: Tensor
    total_steps: Tensor
    global_step: int = 0
    elapsed: float = 0.0

    @classmethod
    def begin(
        cls, env: NavigationEnv, agent: TabularQLearner, state: dict[str, Any] | None
    ) -> _Loop:
        """A fresh run (``state is None``: resets ``env``), or the checkpointed ``state``
        restored into ``env``, ``agent`` and the loop."""
        if state is None:
            k_runs = agent.num_runs
            zeros = torch.zeros(k_runs, dtype=torch.float64)
            return cls(
                obs_state=env.reset().state,
                rows=[],
                epochs_done=torch.zeros(k_runs, dtype=torch.long),
                err_sum=zeros,
                td_sum=zeros.clone(),
                total_steps=torch.zeros(k_runs, dtype=torch.long),
            )
        env.load_state_dict(state["env"])
        agent.load_state_dict(state["agent"])
        return cls(
            **{k: state[k] for k in _LOOP_KEYS},
            global_step=int(state["global_step"]),
            elapsed=float(state["elapsed"]),
        )

    def state_dict(
        self, env: NavigationEnv, agent: TabularQLearner, elapsed: float
    ) -> dict[str, Any]:
        """The checkpoint state, ``elapsed`` seconds trained in all."""
        loop = {k: getattr(self, k) for k in _STATE_KEYS[2:-1]}
        return {"env": env.state_dict(), "agent": agent.state_dict(), **loop, "elapsed": elapsed}


def train(
    config: TrainConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    on_checkpoint: Callable[[int], None] | None = None,
    on_epoch: Callable[[int], None] | None = None,
) -> TrainResult:
    """Train ``config.seeds`` seeds of the tabular Q-learner; write the run's files to ``out``
    (created if its parent exists). SIGINT and SIGTERM stop the run after the current step:
    it writes its checkpoint and raises :class:`training.runs.Interrupted`.

    Args:
        config: The run.
        out: Output folder.
        resume: Continue the run in ``out``; ``config`` may change only
            :data:`training.runs.RESUMABLE` keys. (A seed that reached the former ``epochs``
            first waited with its table unchanged, so with several seeds the continued run
            differs from one started with the higher ``epochs``.)
        progress: Show a progress bar (epochs over all seeds).
        on_checkpoint: Called with the global step after each checkpoint.
        on_epoch: Called with the number of epochs that finished at a step.

    Raises:
        RunError: ``out`` unusable, nothing to resume, a corrupt checkpoint, or a config
            that differs from the run being resumed.
    """
    from tqdm.auto import tqdm

    out = Path(out)
    with runs.StopSignals() as stop:
        state = runs.open_run(config, out, resume, _STATE_KEYS)
        seeds = config.seed_list
        env = NavigationEnv(
            runs.scene_for(out, config, resume),
            config.sensor,
            seeds=seeds,
            sensing=config.sensing,
        )
        agent = TabularQLearner(seeds, config.learning)
        loop = _Loop.begin(env, agent, state)

        # Touch the folder only now: a run whose setup fails leaves it as it was.
        runs.begin_run(out, config, resume)
        done = {s: int(loop.epochs_done[k]) for k, s in enumerate(seeds)}
        tb = runs.TensorBoard(out, seeds, done)
        start = time.perf_counter()
        bar = tqdm(
            total=len(seeds) * config.epochs,
            initial=int(loop.epochs_done.clamp(max=config.epochs).sum()),
            desc=f"{config.scene}/{config.sensor}",
            unit="epoch",
            disable=not progress,
            leave=False,
        )

        def checkpoint() -> None:
            elapsed = loop.elapsed + time.perf_counter() - start
            runs.save_checkpoint(out, config, loop.state_dict(env, agent, elapsed), loop.rows)
            tb.flush()
            if on_checkpoint is not None:
                on_checkpoint(loop.global_step)

        try:
            while bool((loop.epochs_done < config.epochs).any()):
                if stop.signum is not None:
                    checkpoint()
                    raise stop.interrupted(f"training {out}")
                finished = _step(config, env, agent, loop, tb)
                if finished:
                    bar.update(finished)
                    if on_epoch is not None:
                        on_epoch(finished)
                if loop.global_step % config.checkpoint_every == 0:
                    checkpoint()
            checkpoint()
        except BaseException:
            tb.close()
            raise
        finally:
            bar.close()
    return _finish(config, out, agent, loop, tb, loop.elapsed + time.perf_counter() - start)


def _step(
    config: TrainConfig,
    env: NavigationEnv,
    agent: TabularQLearner,
    loop: _Loop,
    tb: runs.TensorBoard,
) -> int:
    """One step of every run that has not finished its epochs (act, step, update, record);
    returns how many epochs ended."""
    active = loop.epochs_done < config.epochs
    actions = agent.act(loop.obs_state)
    result = env.step(actions)
    td = agent.update(
        loop.obs_state, actions, result.reward, result.final_state, result.terminated, active
    )
    obs = result.observation
    loop.global_step += 1
    loop.total_steps += active.long()
    # Error of the sensed distances against ground truth (the state the learner sees).
    loop.err_sum += torch.where(active, (obs.distances - obs.true_distances).abs().mean(dim=1), 0.0)
    loop.td_sum += td.abs()
    done = (result.terminated | result.truncated) & active
    finished = 0
    if bool(done.any()):
        seeds = config.seed_list
        for k in torch.nonzero(done).flatten().tolist():
            n = int(result.steps[k])
            row = {
                "seed": seeds[k],
                "epoch": int(loop.epochs_done[k]),
                "path_length_cm": round(float(result.path_length[k]), 6),
                "steps": n,
                "collided": int(result.terminated[k]),
            }
            loop.rows.append(row)
            scalars = {
                "charts/sensor_error_cm": float(loop.err_sum[k]) / n,
                "losses/td_error": float(loop.td_sum[k]) / n,
            }
            tb.epoch(seeds[k], row, scalars)
            if row["epoch"] % config.q_image_every == 0:
                tb.image(seeds[k], "charts/q_table", row["epoch"], _image(agent.q[k]))
            loop.err_sum[k] = 0.0
            loop.td_sum[k] = 0.0
        loop.epochs_done += done.long()
        finished = int(done.sum())
    loop.obs_state = obs.state
    return finished


def _finish(
    config: TrainConfig,
    out: Path,
    agent: TabularQLearner,
    loop: _Loop,
    tb: runs.TensorBoard,
    wall_time: float,
) -> TrainResult:
    """Write the finished run's policy, Q tables and hyperparameters; its result."""
    seeds = config.seed_list
    rows = runs.sorted_rows(loop.rows)
    policy = agent.greedy_policy()
    runs.write_policy(out, seeds, policy)
    _save_q_tables(out, seeds, agent.q)
    for k, s in enumerate(seeds):  # the final table too, whatever q_image_every is
        tb.image(s, "charts/q_table", int(loop.epochs_done[k]), _image(agent.q[k]))
    for s in seeds:
        hparams = {
            "scene": config.scene,
            "sensor": config.sensor,
            "alpha": config.learning.alpha,
            "gamma": config.learning.gamma,
            "epsilon": config.learning.epsilon,
            "step_cm": config.env.step_cm,
            "seed": s,
        }
        tb.hparams(s, hparams, [r for r in rows if r["seed"] == s])
    tb.close()
    return TrainResult(
        metrics=rows,
        q=agent.q.clone(),
        policy=policy,
        wall_time=wall_time,
        env_steps=[int(t) for t in loop.total_steps],
    )


def _image(q: Tensor) -> Tensor:
    """A ``(27, 3)`` Q table as a ``(1, 3, 27)`` image scaled to ``[0, 1]``."""
    lo, hi = float(q.min()), float(q.max())
    img = (q - lo) / (hi - lo) if hi > lo else torch.zeros_like(q)
    return img.float().T[None]


def _save_q_tables(out: Path, seeds: list[int], q: Tensor) -> None:
    import io

    buf = io.BytesIO()
    torch.save({"seeds": seeds, "q": q.clone(), "actions": list(ACTION_NAMES)}, buf)
    atomic_write_bytes(out / "q_table.pt", buf.getvalue())
