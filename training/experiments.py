"""Training runs and the paper's experiments: metrics, TensorBoard, checkpoints, resume.

:func:`train` runs ``K`` seeds of the tabular learner in one batched environment and writes,
under its output folder:

- ``metrics.csv`` — one row per seed and epoch: ``seed,epoch,path_length_cm,steps,collided``;
- ``policy.csv`` — the greedy policy: ``seed,d1,d2,d3,action`` (bins labelled 10, 20, 40);
- ``q_table.pt`` — the Q tables ``(K, 27, 3)`` and the seeds;
- ``config.toml`` — the full resolved :class:`TrainConfig`;
- ``tb/seed_<s>/`` — TensorBoard events (``charts/path_length_cm``, ``charts/steps``,
  ``charts/collided``, ``charts/sensor_error_cm``, ``losses/td_error``, the Q table as an
  image, the hyperparameters);
- ``checkpoint.pt`` — the whole state (environment, learner, random streams, metrics so far),
  written atomically every ``checkpoint_every`` steps, so that a run killed at any moment
  continues with ``resume=True`` and ends with exactly the metrics of an uninterrupted run.

Every file is written whole to a temporary name and then renamed, so a kill never leaves a
half-written file behind.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from torchnav.camera import Camera
from torchnav.config import ConfigError, EnvConfig, FlowConfig, StereoConfig, from_dict, to_dict
from torchnav.envs.navigation import ACTION_NAMES, NavigationEnv
from torchnav.io import atomic_write_bytes, atomic_write_text
from torchnav.sensors import SENSOR_NAMES
from training.qlearning import QLearningConfig, TabularQLearner

__all__ = [
    "METRICS_COLUMNS",
    "POLICY_COLUMNS",
    "RunConfig",
    "RunError",
    "TrainConfig",
    "TrainResult",
    "check_run_folder",
    "read_metrics",
    "train",
]

METRICS_COLUMNS = ("seed", "epoch", "path_length_cm", "steps", "collided")
POLICY_COLUMNS = ("seed", "d1", "d2", "d3", "action")
BIN_LABELS = ("10", "20", "40")
CHECKPOINT = "checkpoint.pt"
CHECKPOINT_VERSION = 1


class RunError(ValueError):
    """A training run cannot start or continue (bad arguments, nothing to resume, ...)."""


@dataclass(frozen=True)
class RunConfig:
    """What every training run has: the task and its sensor, the seeds, the checkpoints and
    the parameters of the simulator and template models.

    :class:`TrainConfig` (the tabular learner) and :class:`training.dqn.DQNTrainConfig`
    extend it with their learner's settings.
    """

    scene: str = "simple"
    """Fixed scene name (``simple``, ``complex``, ``fig3``) or a scene file path."""
    sensor: str = "gt"
    """Where the distances come from: ``gt``, ``stereo`` or ``flow``."""
    epochs: int = 500
    """Epochs per seed (the paper: 500)."""
    seeds: int = 1
    """Number of seeds ``seed, seed + 1, ...``: the tabular learner trains them together in
    one batched environment, DQN one after another."""
    seed: int = 0
    """First seed."""
    checkpoint_every: int = 5000
    """Environment steps between checkpoints (DQN: at the next collector batch's end)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The task (actions, rewards, step limit, bins)."""
    camera: Camera = field(default_factory=Camera)
    """The camera (Table 1)."""
    stereo: StereoConfig = field(default_factory=StereoConfig)
    """Stereo template models."""
    flow: FlowConfig = field(default_factory=FlowConfig)
    """Flow template models."""

    def __post_init__(self) -> None:
        _check_positive_ints(self, ("epochs", "seeds", "checkpoint_every"))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise RunError(f"seed: expected a non-negative integer, got {self.seed!r}")
        if self.sensor not in SENSOR_NAMES:
            raise RunError(
                f"sensor: unknown name {self.sensor!r}; expected one of {list(SENSOR_NAMES)}"
            )

    @property
    def seed_list(self) -> list[int]:
        """The seeds ``seed, ..., seed + seeds - 1``."""
        return list(range(self.seed, self.seed + self.seeds))


def _check_positive_ints(config: Any, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(config, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise RunError(f"{name}: expected a positive integer, got {value!r}")


@dataclass(frozen=True)
class TrainConfig(RunConfig):
    """One run of the tabular learner: ``seeds`` runs with seeds ``seed, seed+1, ...``
    trained together (cleanrl style)."""

    q_image_every: int = 50
    """Epochs between Q-table images in TensorBoard."""
    learning: QLearningConfig = field(default_factory=QLearningConfig)
    """Q-learning hyperparameters (Table 5)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_positive_ints(self, ("q_image_every",))


@dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes:
        metrics: Rows of ``metrics.csv`` as dictionaries, sorted by seed then epoch.
        q: ``(K, 27, 3)`` Q tables.
        policy: ``(K, 27)`` greedy actions.
        wall_time: Seconds spent training (summed over resumed segments).
        env_steps: Environment steps per seed (summed over epochs).
    """

    metrics: list[dict[str, Any]]
    q: Tensor
    policy: Tensor
    wall_time: float
    env_steps: list[int]


# ---------------------------------------------------------------------------- files
def _csv_text(columns: tuple[str, ...], rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _sorted_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return sorted(rows, key=lambda r: (r["seed"], r["epoch"]))


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """Read a ``metrics.csv`` into typed rows."""
    with open(path, newline="") as fh:
        return [
            {
                "seed": int(r["seed"]),
                "epoch": int(r["epoch"]),
                "path_length_cm": float(r["path_length_cm"]),
                "steps": int(r["steps"]),
                "collided": int(r["collided"]),
            }
            for r in csv.DictReader(fh)
        ]


def policy_rows(seeds: list[int], policy: Tensor) -> list[dict[str, Any]]:
    """Rows of ``policy.csv`` from a ``(K, 27)`` greedy policy."""
    rows = []
    for k, seed in enumerate(seeds):
        for s in range(27):
            b1, b2, b3 = s // 9, (s // 3) % 3, s % 3
            rows.append(
                {
                    "seed": seed,
                    "d1": BIN_LABELS[b1],
                    "d2": BIN_LABELS[b2],
                    "d3": BIN_LABELS[b3],
                    "action": ACTION_NAMES[int(policy[k, s])],
                }
            )
    return rows


def same_run(a: TrainConfig, b: TrainConfig) -> bool:
    """Whether two configurations give the same results (checkpoint spacing aside)."""
    return dataclasses.replace(a, checkpoint_every=b.checkpoint_every) == b


def config_from_toml_text(text: str) -> TrainConfig:
    """Parse the ``config.toml`` of a run."""
    import tomllib

    try:
        return from_dict(TrainConfig, tomllib.loads(text))
    except (tomllib.TOMLDecodeError, ConfigError, ValueError) as err:
        raise RunError(f"config.toml: {err}") from None


def config_toml_text(config: TrainConfig) -> str:
    """The ``config.toml`` text of a run."""
    import tomli_w

    return tomli_w.dumps(to_dict(config))


# ---------------------------------------------------------------------------- run
class _Logger:
    """TensorBoard writers, one per seed (``tb/seed_<s>``)."""

    def __init__(self, out: Path, seeds: list[int], purge: dict[int, int] | None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.writers = {
            s: SummaryWriter(
                str(out / "tb" / f"seed_{s}"),
                purge_step=(purge or {}).get(s),
            )
            for s in seeds
        }

    def epoch(self, seed: int, epoch: int, row: dict[str, Any], error: float, td: float) -> None:
        w = self.writers[seed]
        w.add_scalar("charts/path_length_cm", row["path_length_cm"], epoch)
        w.add_scalar("charts/steps", row["steps"], epoch)
        w.add_scalar("charts/collided", row["collided"], epoch)
        w.add_scalar("charts/sensor_error_cm", error, epoch)
        w.add_scalar("losses/td_error", td, epoch)

    def q_image(self, seed: int, epoch: int, q: Tensor) -> None:
        lo, hi = float(q.min()), float(q.max())
        img = (q - lo) / (hi - lo) if hi > lo else torch.zeros_like(q)
        self.writers[seed].add_image("charts/q_table", img.float().T[None], epoch)

    def hparams(self, config: TrainConfig, seed: int, summary: dict[str, float]) -> None:
        hp = {
            "scene": config.scene,
            "sensor": config.sensor,
            "alpha": config.learning.alpha,
            "gamma": config.learning.gamma,
            "epsilon": config.learning.epsilon,
            "step_cm": config.env.step_cm,
            "seed": seed,
        }
        self.writers[seed].add_hparams(hp, summary, run_name=".")

    def close(self) -> None:
        for w in self.writers.values():
            w.close()


def check_run_folder(out: Path, resume: bool) -> tuple[Path, Path]:
    """Check that ``out`` can take a new run, or (``resume``) holds one to continue.

    Returns:
        The paths of its checkpoint and its ``config.toml``.

    Raises:
        RunError: the parent folder is missing, ``out`` is a file, ``resume`` without a
            checkpoint, or a new run into a folder that already holds one.
    """
    if not out.parent.exists():
        raise RunError(f"out: folder {out.parent} does not exist")
    if out.exists() and not out.is_dir():
        raise RunError(f"out: {out} exists and is not a folder")
    ckpt_path = out / CHECKPOINT
    if resume and not ckpt_path.exists():
        raise RunError(f"--resume: no checkpoint in {out}; nothing to resume")
    if not resume and (ckpt_path.exists() or (out / "metrics.csv").exists()):
        raise RunError(
            f"out: {out} already holds a run; pass --resume to continue it or choose another folder"
        )
    return ckpt_path, out / "config.toml"


def train(
    config: TrainConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    on_checkpoint: Callable[[int], None] | None = None,
    on_epoch: Callable[[int], None] | None = None,
) -> TrainResult:
    """Train ``config.seeds`` seeds of the tabular Q-learner; write the run's files to ``out``.

    Args:
        config: The run.
        out: Output folder; created if its parent exists.
        resume: Continue the run in ``out`` from its checkpoint (its ``config.toml`` must
            equal ``config``). Without it, ``out`` must not already hold a run.
        progress: Show a progress bar (epochs over all seeds).
        on_checkpoint: Called with the global step after each checkpoint (tests use it).
        on_epoch: Called with the number of epochs that finished at a step.

    Raises:
        RunError: ``out`` unusable, nothing to resume, a corrupt checkpoint, or a config
            that differs from the run being resumed.
    """
    from tqdm.auto import tqdm

    out = Path(out)
    ckpt_path, cfg_path = check_run_folder(out, resume)
    if resume:
        if cfg_path.exists() and not same_run(config_from_toml_text(cfg_path.read_text()), config):
            raise RunError(f"--resume: the configuration differs from the run in {out}")
        state = _load_checkpoint(ckpt_path)
    else:
        state = None
    seeds = config.seed_list
    k_runs = len(seeds)
    env = NavigationEnv(
        config.scene,
        config.sensor,
        seeds=seeds,
        camera=config.camera,
        config=config.env,
        stereo=config.stereo,
        flow=config.flow,
    )
    agent = TabularQLearner(seeds, config.learning)

    # ---- one explicit seeding / state block -----------------------------------------
    if state is None:
        observation = env.reset()
        obs_state = observation.state
        rows: list[dict[str, Any]] = []
        epochs_done = torch.zeros(k_runs, dtype=torch.long)
        err_sum = torch.zeros(k_runs, dtype=torch.float64)
        td_sum = torch.zeros(k_runs, dtype=torch.float64)
        total_steps = torch.zeros(k_runs, dtype=torch.long)
        global_step = 0
        elapsed = 0.0
    else:
        env.load_state_dict(state["env"])
        agent.load_state_dict(state["agent"])
        obs_state = state["obs_state"]
        rows = state["rows"]
        epochs_done = state["epochs_done"]
        err_sum = state["err_sum"]
        td_sum = state["td_sum"]
        total_steps = state["total_steps"]
        global_step = int(state["global_step"])
        elapsed = float(state["elapsed"])

    # Touch the folder only now: a run whose setup fails leaves it as it was.
    out.mkdir(exist_ok=True)
    atomic_write_text(cfg_path, config_toml_text(config))

    logger = _Logger(out, seeds, {s: int(epochs_done[k]) for k, s in enumerate(seeds)})
    start = time.perf_counter()
    target = config.epochs
    bar = tqdm(
        total=k_runs * target,
        initial=int(epochs_done.clamp(max=target).sum()),
        desc=f"{config.scene}/{config.sensor}",
        unit="epoch",
        disable=not progress,
        leave=False,
    )

    def checkpoint() -> None:
        payload = {
            "version": CHECKPOINT_VERSION,
            "config": config_toml_text(config),
            "env": env.state_dict(),
            "agent": agent.state_dict(),
            "obs_state": obs_state,
            "rows": rows,
            "epochs_done": epochs_done,
            "err_sum": err_sum,
            "td_sum": td_sum,
            "total_steps": total_steps,
            "global_step": global_step,
            "elapsed": elapsed + time.perf_counter() - start,
        }
        buf = io.BytesIO()
        torch.save(payload, buf)
        atomic_write_bytes(ckpt_path, buf.getvalue())
        atomic_write_text(out / "metrics.csv", _csv_text(METRICS_COLUMNS, _sorted_rows(rows)))
        for w in logger.writers.values():
            w.flush()
        if on_checkpoint is not None:
            on_checkpoint(global_step)

    try:
        while bool((epochs_done < target).any()):
            active = epochs_done < target
            actions = agent.act(obs_state)
            result = env.step(actions)
            td = agent.update(
                obs_state, actions, result.reward, result.final_state, result.terminated, active
            )
            obs = result.observation
            global_step += 1
            total_steps += active.long()
            # Error of the sensed distances against ground truth (the state the learner sees).
            err_sum += torch.where(
                active, (obs.distances - obs.true_distances).abs().mean(dim=1), 0.0
            )
            td_sum += td.abs()
            done = (result.terminated | result.truncated) & active
            if bool(done.any()):
                for k in torch.nonzero(done).flatten().tolist():
                    n = int(result.steps[k])
                    row = {
                        "seed": seeds[k],
                        "epoch": int(epochs_done[k]),
                        "path_length_cm": round(float(result.path_length[k]), 6),
                        "steps": n,
                        "collided": int(result.terminated[k]),
                    }
                    rows.append(row)
                    logger.epoch(
                        seeds[k], row["epoch"], row, float(err_sum[k]) / n, float(td_sum[k]) / n
                    )
                    if row["epoch"] % config.q_image_every == 0:
                        logger.q_image(seeds[k], row["epoch"], agent.q[k])
                    err_sum[k] = 0.0
                    td_sum[k] = 0.0
                epochs_done += done.long()
                bar.update(int(done.sum()))
                if on_epoch is not None:
                    on_epoch(int(done.sum()))
            obs_state = obs.state
            if global_step % config.checkpoint_every == 0:
                checkpoint()
        checkpoint()
    finally:
        bar.close()

    rows = _sorted_rows(rows)
    policy = agent.greedy_policy()
    atomic_write_text(out / "policy.csv", _csv_text(POLICY_COLUMNS, policy_rows(seeds, policy)))
    buf = io.BytesIO()
    torch.save({"seeds": seeds, "q": agent.q.clone(), "actions": list(ACTION_NAMES)}, buf)
    atomic_write_bytes(out / "q_table.pt", buf.getvalue())
    for s in seeds:
        mine = [r["path_length_cm"] for r in rows if r["seed"] == s]
        tail = mine[-100:]
        logger.hparams(config, s, {"hparam/mean_path_last100_cm": sum(tail) / max(len(tail), 1)})
    logger.close()
    return TrainResult(
        metrics=rows,
        q=agent.q.clone(),
        policy=policy,
        wall_time=elapsed + time.perf_counter() - start,
        env_steps=[int(t) for t in total_steps],
    )


#: What a checkpoint must hold to be resumed.
_CHECKPOINT_KEYS = (
    "env",
    "agent",
    "obs_state",
    "rows",
    "epochs_done",
    "err_sum",
    "td_sum",
    "total_steps",
    "global_step",
    "elapsed",
)


def _load_checkpoint(path: Path) -> dict[str, Any]:
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises many kinds for a truncated or foreign file
        raise RunError(
            f"checkpoint: {path} is truncated or corrupt ({type(err).__name__})"
        ) from None
    if not isinstance(state, dict) or state.get("version") != CHECKPOINT_VERSION:
        raise RunError(
            f"checkpoint: {path} is not a torchnav checkpoint of version {CHECKPOINT_VERSION}"
        )
    missing = [key for key in _CHECKPOINT_KEYS if key not in state]
    if missing:
        raise RunError(
            f"checkpoint: {path} is incomplete (no {missing[0]!r}); it cannot be resumed"
        )
    return state
