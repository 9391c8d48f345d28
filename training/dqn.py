"""A deep Q-network learner from torchrl's own parts, on the same navigation task
(``docs/dqn.md`` describes the model, the run folder and exact resume).

cleanrl style: one config dataclass, :mod:`training.dqn_model` with the network, one loop.
A :class:`torchrl.modules.QValueActor` over an MLP behind the feature module of the input
variant (:data:`DQN_INPUTS`: ``state``, a one-hot of the 27 states; ``distances``, the
scaled and clipped wall distances), :class:`torchrl.modules.EGreedyModule` exploration
(``epsilon_meaning = "paper"``: the probability of the *greedy* action; ``"exploration"``:
the standard annealed one), a replay buffer, :class:`torchrl.objectives.DQNLoss` with a
target network (a collision does not bootstrap, the step limit does) and torchrl's
collector over :class:`torchnav.envs.torchrl_env.TorchRLNavigationEnv`.

:func:`train_dqn` trains seeds one after another (seed ``s`` seeds ``torch`` with
``derive_seed(s, "dqn")`` and robot ``k`` with ``s + k``) and writes the run folder of
:mod:`training.runs`. A checkpoint, taken between two collector batches, holds everything
the rest of the run depends on (:meth:`DQNLearner.state_dict`), so a resumed run's
``metrics.csv`` equals an uninterrupted run's bit for bit on the same machine and threads.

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
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from torchnav.envs.navigation import ACTION_NAMES
from torchnav.io import atomic_write_bytes
from torchnav.rng import derive_seed
from torchnav.scene import load_scene
from training import runs
from training.dqn_model import (
    BIN_REPRESENTATIVES_CM,
    DQN_INPUTS,
    EPSILON_MEANINGS,
    DQNConfig,
    DQNTrainConfig,
    ScaledDistances,
    StateOneHot,
    make_q_network,
    representative_inputs,
)
from training.runs import TrainResult

__all__ = [
    "BIN_REPRESENTATIVES_CM",
    "DQN_INPUTS",
    "EPSILON_MEANINGS",
    "DQNConfig",
    "DQNLearner",
    "DQNTrainConfig",
    "ScaledDistances",
    "StateOneHot",
    "dqn_comparison_figure",
    "make_q_network",
    "representative_inputs",
    "train_dqn",
]


class DQNLearner:
    """Everything of one seed's DQN: environment, modules, buffer, collector. Seeds torch's
    global random state with ``derive_seed(seed, "dqn")``; ``scene`` overrides
    ``config.scene`` (a resumed run's scene copy)."""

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
            sensing=config.sensing,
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


def _new_progress() -> dict[str, Any]:
    """A seed's progress: its rows, counters, loss since the last epoch, the epochs that
    ended after its target in its last batch (``overflow``: row and scalars each)."""
    counts = {"epochs": 0, "frames": 0, "batches": 0, "loss_sum": 0.0, "loss_count": 0}
    return {"rows": [], **counts, "elapsed": 0.0, "overflow": []}


def train_dqn(
    config: DQNTrainConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    on_checkpoint: Callable[[int], None] | None = None,
    on_epoch: Callable[[int], None] | None = None,
) -> TrainResult:
    """Train ``config.seeds`` DQN seeds one after another; write the run's files to ``out``
    (created if its parent exists), as :func:`training.qlearning.train` does.

    Sets torch's global random state (restored on return). SIGINT and SIGTERM stop the run
    at the end of the current collector batch: it writes its checkpoint and raises
    :class:`training.runs.Interrupted`. torchrl's log lines below WARNING are dropped.

    Args:
        config: The run.
        out: Output folder.
        resume: Continue the run in ``out``; ``config`` may change only
            :data:`training.runs.RESUMABLE` keys.
        progress: Show a progress bar (epochs over all seeds).
        on_checkpoint: Called with the seed's frame count after each checkpoint.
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
    learner = DQNLearner(config, seed, scene)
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
    learner: DQNLearner,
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


#: The hyperparameters each seed's TensorBoard run records, beside scene, sensor and seed.
_HPARAMS = ("input", "lr", "gamma", "epsilon_meaning", "batch_size", "utd_ratio", "num_envs")


def _hparams(config: DQNTrainConfig, seed: int) -> dict[str, Any]:
    given = {name: getattr(config.dqn, name) for name in _HPARAMS}
    return {"learner": "dqn", "scene": config.scene, "sensor": config.sensor, **given, "seed": seed}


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
