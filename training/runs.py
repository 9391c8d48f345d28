"""Training runs, for every learner: the run folder and its files, checkpoints, TensorBoard,
interrupts, the worker processes that run experiments side by side, and their summaries.

A run folder holds ``config.toml`` (the learner and the whole configuration), a copy of a
scene file (``scene.toml``/``scene.obj``), ``metrics.csv`` (:data:`METRICS_COLUMNS`, sorted
by seed then epoch), ``policy.csv``, ``checkpoint.pt`` (versioned, rewritten with
``metrics.csv``), ``tb/seed_<s>/``, ``run.json`` (written once finished) and the learner's
result (``q_table.pt`` or ``dqn.pt``). Every file is written whole, then renamed. SIGINT
and SIGTERM make a learner write a checkpoint and raise :class:`Interrupted`
(:class:`StopSignals`); ``resume=True`` continues exactly where it stopped.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import pickle
import queue
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import torch
from torch import Tensor

from layers.checks import InputError, TorchnavError
from torchnav.config import ConfigError, SensingConfig, from_dict, to_dict
from torchnav.envs.navigation import ACTION_NAMES
from torchnav.io import atomic_write_bytes, atomic_write_text
from torchnav.scene import SCENES
from torchnav.sensors import IMAGE_SENSOR_NAMES, SENSOR_NAMES

__all__ = [
    "CHECKPOINT",
    "CHECKPOINT_KIND",
    "CHECKPOINT_VERSION",
    "CONFIG",
    "HPARAMS_SUFFIX",
    "METRICS_COLUMNS",
    "POLICY_COLUMNS",
    "RUN_FILES",
    "Experiment",
    "ExperimentPool",
    "Failure",
    "Interrupted",
    "ProcessPool",
    "RunConfig",
    "RunError",
    "Session",
    "StopSignals",
    "TensorBoard",
    "TrainResult",
    "begin_run",
    "check",
    "check_positive_ints",
    "check_run_folder",
    "config_from_toml_text",
    "config_toml_text",
    "csv_text",
    "experiment_outcome",
    "finished_info",
    "foreign_names",
    "is_int",
    "is_real",
    "late_mean_path_cm",
    "load_checkpoint",
    "load_run_config",
    "open_run",
    "policy_rows",
    "read_metrics",
    "resume_changes",
    "run_experiment",
    "run_experiments",
    "same_run",
    "save_checkpoint",
    "scene_for",
    "sorted_rows",
    "summarize",
    "trained_epochs",
    "write_hparams",
    "write_metrics",
    "write_policy",
]

METRICS_COLUMNS = ("seed", "epoch", "path_length_cm", "steps", "collided")
POLICY_COLUMNS = ("seed", "d1", "d2", "d3", "action")
BIN_LABELS = ("10", "20", "40")
CONFIG = "config.toml"
CHECKPOINT = "checkpoint.pt"
RUN_INFO = "run.json"
#: What a run writes in its folder (besides a scene copy ``scene.*`` and ``*.tmp`` files):
#: a new run goes into an empty folder or one holding only these.
RUN_FILES = frozenset(
    {CONFIG, CHECKPOINT, RUN_INFO, "metrics.csv", "policy.csv", "q_table.pt", "dqn.pt", "tb"}
)
#: Format of ``checkpoint.pt``: 2 wraps the learner's state with the learner and the config;
#: 1 (earlier versions) was the tabular state itself, or the DQN's with ``kind``.
CHECKPOINT_VERSION = 2
CHECKPOINT_KIND = "torchnav-run"
_DQN_V1_KIND = "torchnav-dqn"
#: What a resumed run may change: ``epochs`` to no fewer than any seed has trained
#: (:func:`trained_epochs`), ``checkpoint_every`` freely (it does not change results).
RESUMABLE = {"epochs": "trained", "checkpoint_every": "any"}

C = TypeVar("C", bound="RunConfig")


class RunError(TorchnavError, ValueError):
    """A training run cannot start or continue (bad arguments, nothing to resume, an
    unusable folder, ...)."""


class Interrupted(KeyboardInterrupt):
    """A run or a set of experiments stopped on SIGINT or SIGTERM, resumable.

    Attributes:
        signum: The signal that stopped it.
    """

    def __init__(self, signum: int, message: str) -> None:
        super().__init__(message)
        self.signum = int(signum)


def check(cond: bool, message: str) -> None:
    """Raise :class:`RunError` with ``message`` unless ``cond``."""
    if not cond:
        raise RunError(message)


def is_int(value: Any) -> bool:
    """Whether ``value`` is an integer (not a boolean)."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_real(value: Any) -> bool:
    """Whether ``value`` is a finite real number (not a boolean)."""
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def check_positive_ints(config: Any, names: Iterable[str]) -> None:
    """Raise :class:`RunError` naming the first of ``config``'s ``names`` that is not a
    positive integer."""
    for name in names:
        value = getattr(config, name)
        check(is_int(value) and value >= 1, f"{name}: expected a positive integer, got {value!r}")


@dataclass(frozen=True)
class RunConfig(SensingConfig):
    """What every training run has: the task and its sensor, the seeds, the checkpoints,
    and the sensing sections it extends (:class:`torchnav.config.SensingConfig`). Each
    learner's configuration extends it and names itself in :attr:`learner`."""

    learner: ClassVar[str] = ""
    """The learner's name in ``config.toml`` (``tabular``, ``dqn``)."""

    scene: str = "simple"
    """Fixed scene name (``simple``, ``complex``, ``fig3``) or a scene file path."""
    sensor: str = "gt"
    """Where the distances come from (:data:`torchnav.sensors.SENSOR_NAMES`): ``gt``,
    ``stereo``, ``flow``, ``fused``, ``stereo-image``, ``flow-image`` or ``fused-image``."""
    epochs: int = 500
    """Epochs per seed (the paper: 500)."""
    seeds: int = 1
    """Number of seeds ``seed, seed + 1, ...``: the tabular learner trains them together in
    one batched environment, DQN one after another."""
    seed: int = 0
    """First seed."""
    checkpoint_every: int = 5000
    """Environment steps between checkpoints (DQN: at the next collector batch's end)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive_ints(self, ("epochs", "seeds", "checkpoint_every"))
        check(
            not (self.perturb.active and self.sensor in IMAGE_SENSOR_NAMES),
            f"perturb: the image sensor {self.sensor!r} takes no perturbation",
        )
        check(
            is_int(self.seed) and self.seed >= 0,
            f"seed: expected a non-negative integer, got {self.seed!r}",
        )
        check(
            self.sensor in SENSOR_NAMES,
            f"sensor: unknown name {self.sensor!r}; expected one of {list(SENSOR_NAMES)}",
        )

    @property
    def seed_list(self) -> list[int]:
        """The seeds ``seed, ..., seed + seeds - 1``."""
        return list(range(self.seed, self.seed + self.seeds))


@dataclass
class TrainResult:
    """What a learner's ``train`` returns: ``metrics`` (``metrics.csv``'s rows, sorted),
    ``q`` ``(K, 27, 3)`` Q values (DQN: at the 27 representative inputs), ``policy``
    ``(K, 27)`` greedy actions, ``wall_time`` (s, summed over resumed segments) and
    ``env_steps`` per seed."""

    metrics: list[dict[str, Any]]
    q: Tensor
    policy: Tensor
    wall_time: float
    env_steps: list[int]


def config_toml_text(config: RunConfig) -> str:
    """The ``config.toml`` text of a run: its learner, then the configuration.

    Example:
        >>> from training.qlearning import TrainConfig
        >>> config_toml_text(TrainConfig(epochs=3)).splitlines()[:3]
        ['learner = "tabular"', 'scene = "simple"', 'sensor = "gt"']
    """
    import tomli_w

    return tomli_w.dumps({"learner": config.learner, **to_dict(config)})


def config_from_toml_text(text: str, classes: Sequence[type[C]], where: str = CONFIG) -> C:
    """Parse a run's ``config.toml`` into whichever of ``classes`` its learner names (none
    named: ``tabular``, as earlier versions wrote).

    Raises:
        RunError: invalid TOML, unknown or invalid keys, or a learner none of ``classes``
            is (the message names ``where``, the learner found and the ones expected).
    """
    import tomllib

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise RunError(f"{where}: {err}") from None
    learner = data.pop("learner", "tabular")
    matching = [cls for cls in classes if cls.learner == learner]
    if not matching:
        expected = " or ".join(repr(cls.learner) for cls in classes)
        raise RunError(f"{where}: holds a {learner!r} run; expected a {expected} run")
    try:
        return from_dict(matching[0], data)
    except (ConfigError, ValueError) as err:
        raise RunError(
            f"{where}: {err} (the run's configuration does not fit this torchnav; edit the "
            "keys named to the current ones, or start a new run)"
        ) from None


def load_run_config(out: str | Path, classes: Sequence[type[C]]) -> C:
    """The configuration of the run in ``out``: its ``config.toml``, or, where that is
    missing, the copy inside its checkpoint.

    Raises:
        RunError: no run in ``out``, or what :func:`config_from_toml_text` and
            :func:`load_checkpoint` raise.
    """
    out = Path(out)
    if (out / CONFIG).is_file():
        return config_from_toml_text((out / CONFIG).read_text(), classes, str(out / CONFIG))
    if (out / CHECKPOINT).is_file():
        payload = _read_checkpoint(out / CHECKPOINT)
        text = payload["config"]
        if not isinstance(text, str):
            raise RunError(
                f"checkpoint: {out / CHECKPOINT} is incomplete (no 'config'); it cannot be resumed"
            )
        return config_from_toml_text(text, classes, f"{out / CHECKPOINT} (its config)")
    raise RunError(f"--resume: no checkpoint in {out}; nothing to resume")


def same_run(a: RunConfig, b: RunConfig) -> bool:
    """Whether two configurations give the same results (checkpoint spacing aside)."""
    return type(a) is type(b) and dataclasses.replace(a, checkpoint_every=b.checkpoint_every) == b


def _flat(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def resume_changes(
    previous: RunConfig, config: RunConfig, out: str | Path
) -> list[tuple[str, Any, Any]]:
    """``(dotted key, run's value, new value)`` for each change that resuming the run
    ``previous`` (in ``out``) with ``config`` makes; only :data:`RESUMABLE` keys may change.

    Raises:
        RunError: another learner, a change of any other key, or fewer epochs than trained
            (a run without a checkpoint counts as having trained all of them).
    """
    if type(previous) is not type(config):
        raise RunError(
            f"--resume: {out} holds a {previous.learner!r} run, not a {config.learner!r} run"
        )
    old, new = _flat(to_dict(previous)), _flat(to_dict(config))
    changes = [(key, old[key], new[key]) for key in old if old[key] != new[key]]
    for key, was, now in changes:
        rule = RESUMABLE.get(key)
        if rule is None:
            raise RunError(
                f"--resume: {key}: the run in {out} has {was!r}, given {now!r}; a resumed run "
                f"keeps its configuration (only {' and '.join(RESUMABLE)} may change)"
            )
        if rule == "trained" and now < was:
            trained = trained_epochs(out)
            trained = was if trained is None else min(trained, was)
            if trained >= was:
                raise RunError(
                    f"--resume: {key}: the run in {out} has {was!r}, given {now!r}; it has "
                    "trained them all, so it can only be raised"
                )
            if now < trained:
                raise RunError(
                    f"--resume: {key}: expected at least {trained} (the epochs the run in "
                    f"{out} has trained of its {was}), got {now!r}"
                )
    return changes


def trained_epochs(out: str | Path) -> int | None:
    """The most epochs any seed of the run in ``out`` has trained, as its checkpoint (or,
    for an earlier version, ``metrics.csv``) records it; ``None`` without a checkpoint.
    Raises :class:`RunError` for an unusable checkpoint."""
    out = Path(out)
    if not (out / CHECKPOINT).is_file():
        return None
    trained = _read_checkpoint(out / CHECKPOINT)["epochs_trained"]
    if isinstance(trained, int):
        return trained
    rows = read_metrics(out / "metrics.csv") if (out / "metrics.csv").is_file() else []
    return _epochs_trained(rows)


def _epochs_trained(rows: Iterable[Mapping[str, Any]]) -> int:
    """The most rows (epochs) of any one seed."""
    counts: dict[Any, int] = {}
    for row in rows:
        counts[row["seed"]] = counts.get(row["seed"], 0) + 1
    return max(counts.values(), default=0)


def _scene_copy(out: Path, scene: str) -> Path | None:
    if scene in SCENES:
        return None
    return out / f"scene{Path(scene).suffix.lower()}"


def scene_for(out: str | Path, config: RunConfig, resume: bool) -> str:
    """The scene to build the run's environment from: for a resumed run whose scene is a
    file, the copy in ``out`` (where there is one); otherwise ``config.scene``."""
    copy = _scene_copy(Path(out), config.scene)
    if resume and copy is not None and copy.is_file():
        return str(copy)
    return config.scene


def check_run_folder(out: str | Path, resume: bool) -> tuple[Path, Path]:
    """Check that ``out`` can take a new run, or (``resume``) holds one to continue;
    returns the paths of its checkpoint and its ``config.toml``.

    Raises:
        RunError: a missing parent, ``out`` a file, ``resume`` without a checkpoint, or a
            new run into a folder holding a run or anything :func:`foreign_names` lists.
    """
    out = Path(out)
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
    foreign = [] if resume else foreign_names(out)
    if foreign:
        shown = ", ".join(repr(name) for name in foreign[:3]) + (", ..." if foreign[3:] else "")
        raise RunError(
            f"out: expected an empty folder or a torchnav run, got {out} holding {shown}"
        )
    return ckpt_path, out / CONFIG


def foreign_names(out: str | Path) -> list[str]:
    """The names in the folder ``out`` that no run writes (:data:`RUN_FILES`, a scene copy
    ``scene.*``, ``*.tmp``), sorted; empty where ``out`` is missing."""
    out = Path(out)
    if not out.is_dir():
        return []
    return sorted(
        p.name
        for p in out.iterdir()
        if p.name not in RUN_FILES and not p.name.startswith("scene.") and p.suffix != ".tmp"
    )


def open_run(
    config: RunConfig,
    out: str | Path,
    resume: bool,
    required: Sequence[str],
    upgrade: Callable[[int, dict[str, Any]], dict[str, Any]] | None = None,
) -> dict[str, Any] | None:
    """Check ``out`` for a new run of ``config`` (returns ``None``), or (``resume``) return
    the state of the run to resume: :func:`check_run_folder`, :func:`resume_changes`, then
    :func:`load_checkpoint` with ``required`` and ``upgrade``, whose errors it raises."""
    ckpt_path, _ = check_run_folder(out, resume)
    if not resume:
        return None
    resume_changes(load_run_config(out, (type(config),)), config, out)
    return load_checkpoint(ckpt_path, config.learner, required, upgrade)


def begin_run(out: str | Path, config: RunConfig, resume: bool) -> None:
    """Create ``out`` and write its ``config.toml`` and, for a scene file, the scene's copy
    (a resumed run keeps the copy it has; a missing file is left to the environment to
    report). Learners call it once their setup succeeded."""
    out = Path(out)
    out.mkdir(exist_ok=True)
    copy = _scene_copy(out, config.scene)
    source = Path(config.scene)
    if copy is not None and not (resume and copy.is_file()) and source.is_file():
        atomic_write_bytes(copy, source.read_bytes())
    atomic_write_text(out / CONFIG, config_toml_text(config))


def save_checkpoint(
    out: str | Path, config: RunConfig, state: dict[str, Any], rows: list[dict[str, Any]]
) -> None:
    """Write ``checkpoint.pt`` (the learner's ``state``, with the learner and the
    configuration and the most epochs a seed has trained, :func:`trained_epochs`) and
    ``metrics.csv`` (``rows`` so far), each whole, then renamed."""
    out = Path(out)
    payload = {
        "kind": CHECKPOINT_KIND,
        "version": CHECKPOINT_VERSION,
        "learner": config.learner,
        "config": config_toml_text(config),
        "epochs_trained": _epochs_trained(rows),
        "state": state,
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    atomic_write_bytes(out / CHECKPOINT, buf.getvalue())
    write_metrics(out, rows)


def _read_checkpoint(path: Path) -> dict[str, Any]:
    """``{"learner", "version", "config", "epochs_trained", "state"}`` of any checkpoint
    version (``epochs_trained`` is ``None`` where it does not record it)."""
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises many kinds for a truncated or foreign file
        raise RunError(
            f"checkpoint: {path} is truncated or corrupt ({type(err).__name__})"
        ) from None
    if not isinstance(payload, dict):
        payload = {}
    kind, version = payload.get("kind"), payload.get("version")
    if kind == CHECKPOINT_KIND and version == CHECKPOINT_VERSION:
        return {
            "learner": payload.get("learner"),
            "version": version,
            "config": payload.get("config"),
            "epochs_trained": payload.get("epochs_trained"),
            "state": payload.get("state"),
        }
    if kind == CHECKPOINT_KIND:
        raise RunError(
            f"checkpoint: {path} has format {version!r}; this torchnav reads formats 1 to "
            f"{CHECKPOINT_VERSION} (use the torchnav that wrote it)"
        )
    if version == 1 and kind in (None, _DQN_V1_KIND):
        learner = "dqn" if kind == _DQN_V1_KIND else "tabular"
        return {
            "learner": learner,
            "version": 1,
            "config": payload.get("config"),
            "epochs_trained": None,
            "state": payload,
        }
    raise RunError(f"checkpoint: {path} is not a torchnav checkpoint (formats 1 to 2)")


def load_checkpoint(
    path: str | Path,
    learner: str,
    required: Sequence[str],
    upgrade: Callable[[int, dict[str, Any]], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The ``learner``'s state saved by :func:`save_checkpoint` (or an earlier version,
    passed through ``upgrade(format, state)``), holding every key of ``required``.

    Raises:
        RunError: a truncated or corrupt file, not a torchnav checkpoint, an unknown
            format, another learner's, incomplete.
    """
    path = Path(path)
    payload = _read_checkpoint(path)
    if payload["learner"] != learner:
        raise RunError(
            f"checkpoint: {path} holds a {payload['learner']!r} run, not a {learner!r} run"
        )
    state = payload["state"]
    missing: object = "state"
    if isinstance(state, dict):
        try:
            if payload["version"] != CHECKPOINT_VERSION and upgrade is not None:
                state = upgrade(payload["version"], state)
            missing = next((key for key in required if key not in state), None)
        except KeyError as err:
            missing = err.args[0]
    if missing is not None:
        raise RunError(f"checkpoint: {path} is incomplete (no {missing!r}); it cannot be resumed")
    return state


def csv_text(columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> str:
    """CSV text with a header of ``columns``, one line per row, ``\\n`` line ends."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def sorted_rows(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """``metrics.csv`` rows sorted by seed, then epoch."""
    return sorted(rows, key=lambda r: (r["seed"], r["epoch"]))


def write_metrics(out: str | Path, rows: Iterable[dict[str, Any]]) -> None:
    """Write ``out/metrics.csv`` from rows with :data:`METRICS_COLUMNS`, sorted."""
    atomic_write_text(Path(out) / "metrics.csv", csv_text(METRICS_COLUMNS, sorted_rows(rows)))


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


def policy_rows(seeds: Sequence[int], policy: Tensor) -> list[dict[str, Any]]:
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


def write_policy(out: str | Path, seeds: Sequence[int], policy: Tensor) -> None:
    """Write ``out/policy.csv`` from a ``(K, 27)`` greedy policy."""
    atomic_write_text(
        Path(out) / "policy.csv", csv_text(POLICY_COLUMNS, policy_rows(seeds, policy))
    )


class TensorBoard:
    """TensorBoard event files of the run in ``out``, one folder per seed
    (``tb/seed_<s>``), x axis the epoch, tags ``charts/...`` and ``losses/...``; ``purge``:
    per seed, the first epoch to drop from earlier event files (logged after the last
    checkpoint)."""

    NAMESPACES = ("charts/", "losses/")

    def __init__(
        self, out: str | Path, seeds: Sequence[int], purge: Mapping[int, int] | None = None
    ) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self._writers = {
            s: SummaryWriter(str(Path(out) / "tb" / f"seed_{s}"), purge_step=(purge or {}).get(s))
            for s in seeds
        }

    def epoch(self, seed: int, row: Mapping[str, Any], scalars: Mapping[str, float | None]) -> None:
        """Log an epoch's ``metrics.csv`` row (``charts/path_length_cm``, ``charts/steps``,
        ``charts/collided``) and the learner's ``scalars`` (``None`` values are skipped).

        Raises:
            InputError: a tag outside :attr:`NAMESPACES` (a ``ValueError``).
        """
        w, e = self._writers[seed], int(row["epoch"])
        for name in ("path_length_cm", "steps", "collided"):
            w.add_scalar(f"charts/{name}", row[name], e)
        for tag, value in scalars.items():
            if not tag.startswith(self.NAMESPACES):
                raise InputError(f"tag: expected one of {self.NAMESPACES} first, got {tag!r}")
            if value is not None:
                w.add_scalar(tag, value, e)

    def image(self, seed: int, tag: str, epoch: int, image: Tensor) -> None:
        """Log a ``(C, H, W)`` image with values in ``[0, 1]``."""
        self._writers[seed].add_image(tag, image, epoch)

    def hparams(self, seed: int, hparams: dict[str, Any], rows: Sequence[Mapping]) -> None:
        """Log the seed's hyperparameters against ``hparam/mean_path_last100_cm``, the mean
        path length of its last 100 ``rows``, replacing what an earlier part of the run
        logged (:func:`write_hparams`: one final value per seed)."""
        tail = [r["path_length_cm"] for r in rows[-100:]]
        metrics = {"hparam/mean_path_last100_cm": sum(tail) / max(len(tail), 1)}
        write_hparams(self._writers[seed].log_dir, hparams, metrics)

    def flush(self) -> None:
        """Write the events so far to disk."""
        for w in self._writers.values():
            w.flush()

    def close(self) -> None:
        """Flush and close the event files."""
        for w in self._writers.values():
            w.close()


#: The name ending of the events file that holds a seed's hyperparameters and final metrics.
HPARAMS_SUFFIX = ".hparams"
_HPARAMS_TAGS = ("_hparams_/", "hparam/")


def write_hparams(
    folder: str | Path,
    hparams: Mapping[str, Any],
    metrics: Mapping[str, float],
    domains: Mapping[str, Sequence[Any]] | None = None,
    suffix: str = HPARAMS_SUFFIX,
) -> None:
    """Write one TensorBoard HParams session into ``folder`` (created): ``hparams``
    (numbers, strings, booleans; ``domains``: every value each takes in the experiment)
    against ``metrics`` (tags ``hparam/...``), in an events file ``*<suffix>``; then remove
    the events files there that held only an earlier session, so that one value is final.

    Raises:
        InputError: a metric tag that does not start with ``hparam/``.
    """
    from torch.utils.tensorboard import SummaryWriter
    from torch.utils.tensorboard.summary import hparams as hparams_summaries

    bad = [tag for tag in metrics if not tag.startswith("hparam/")]
    if bad:
        raise InputError(f"metrics: expected tags starting with 'hparam/', got {bad[0]!r}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    earlier = [p for p in folder.glob("events.out.tfevents.*") if _only_hparams(p)]
    summaries = hparams_summaries(
        dict(hparams), dict(metrics), {k: list(v) for k, v in (domains or {}).items()}
    )
    with SummaryWriter(str(folder), filename_suffix=suffix) as writer:
        for summary in summaries:
            writer.file_writer.add_summary(summary)
        for tag, value in metrics.items():
            writer.add_scalar(tag, value)
    for path in earlier:
        path.unlink()


def _only_hparams(path: Path) -> bool:
    """Whether the events file ``path`` holds an HParams session and nothing else."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    tags = [v.tag for event in EventFileLoader(str(path)).Load() for v in event.summary.value]
    return bool(tags) and all(tag.startswith(_HPARAMS_TAGS) for tag in tags)


class StopSignals:
    """While active (``with``), SIGINT and SIGTERM set :attr:`signum` (the first one)
    instead of interrupting; a loop checks it at its safe points, writes a checkpoint and
    raises :meth:`interrupted`. Inert outside the main thread; restores the handlers on exit.

    Example:
        >>> import os, signal
        >>> with StopSignals() as stop:
        ...     os.kill(os.getpid(), signal.SIGTERM)
        ...     stop.signum == signal.SIGTERM
        True
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is None:
            self.signum = signum

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        self._previous.clear()

    def interrupted(self, what: str) -> Interrupted:
        """The exception to raise once the state is saved (``what`` was interrupted)."""
        signum = self.signum if self.signum is not None else signal.SIGINT
        return Interrupted(signum, f"{what}: interrupted by {signal.Signals(signum).name}")


@dataclass(frozen=True)
class Experiment:
    """One training run for :func:`run_experiments`: the learner's module-level
    ``train(config, folder, resume=, progress=, on_epoch=)``, the run's configuration, its
    folder and the HParams :class:`Session` to write once trained (if any)."""

    train: Callable[..., TrainResult]
    config: RunConfig
    folder: Path
    session: Session | None = None


@dataclass(frozen=True)
class Session:
    """The HParams session that :func:`run_experiment` writes into each seed's
    ``tb/seed_<s>`` before ``run.json`` (:func:`write_hparams`): ``hparams`` (``seed`` added
    per seed) and their ``domains`` against ``hparam/late_mean_path_cm``, the seed's
    :func:`late_mean_path_cm` over ``late_epochs``."""

    hparams: Mapping[str, Any]
    domains: Mapping[str, Sequence[Any]]
    late_epochs: int
    suffix: str = HPARAMS_SUFFIX


def late_mean_path_cm(rows: Sequence[Mapping[str, Any]], late_epochs: int) -> float:
    """The mean path length (cm) of one seed's last ``late_epochs`` epochs (all, if fewer),
    ``rows`` its ``metrics.csv`` rows in epoch order; rounded to 6 decimals."""
    late = rows[-min(late_epochs, len(rows)) :]
    return round(sum(r["path_length_cm"] for r in late) / len(late), 6)


def finished_info(experiment: Experiment) -> dict[str, Any] | None:
    """``run.json``'s content where the experiment's folder holds its finished run (the same
    configuration, checkpoint spacing aside), else ``None``."""
    folder = Path(experiment.folder)
    info_path = folder / RUN_INFO
    if not (info_path.is_file() and (folder / CONFIG).is_file()):
        return None
    try:
        same = same_run(load_run_config(folder, (type(experiment.config),)), experiment.config)
    except RunError:
        return None
    return dict(json.loads(info_path.read_text())) if same else None


def run_experiment(
    experiment: Experiment, on_epoch: Callable[[int], None] | None = None
) -> dict[str, Any]:
    """Run one experiment: reuse its finished run, resume an interrupted one, else train
    it (then write its :class:`Session`). Returns ``run.json``'s content (``wall_time_s``,
    ``env_steps`` per seed); raises what the learner's ``train`` raises."""
    config, folder = experiment.config, Path(experiment.folder)
    info = finished_info(experiment)
    if info is not None:
        if on_epoch is not None:
            on_epoch(config.epochs * config.seeds)
        return info
    resume = (folder / CHECKPOINT).exists()
    result = experiment.train(config, folder, resume=resume, progress=False, on_epoch=on_epoch)
    session = experiment.session
    if session is not None:
        for seed in config.seed_list:
            rows = sorted(
                (r for r in result.metrics if r["seed"] == seed), key=lambda r: r["epoch"]
            )
            metrics = {"hparam/late_mean_path_cm": late_mean_path_cm(rows, session.late_epochs)}
            hparams = {**session.hparams, "seed": float(seed)}
            write_hparams(folder / "tb" / f"seed_{seed}", hparams, metrics, session.domains,
                          session.suffix)  # fmt: skip
    info = {"wall_time_s": result.wall_time, "env_steps": result.env_steps}
    atomic_write_text(folder / RUN_INFO, json.dumps(info))
    return info


@dataclass(frozen=True)
class Failure:
    """An experiment that raised: the error (a :class:`RuntimeError` of its ``repr`` where
    it does not pickle) and the traceback's text where it ran."""

    error: BaseException
    traceback: str

    @property
    def message(self) -> str:
        """One line: the error's type (unless a :class:`RunError`) and text."""
        text = str(self.error).splitlines()[0] if str(self.error) else ""
        if isinstance(self.error, RunError):
            return text
        return f"{type(self.error).__name__}: {text}" if text else type(self.error).__name__


def experiment_outcome(
    key: str, experiment: Experiment, on_epoch: Callable[[int], None] | None = None
) -> tuple:
    """:func:`run_experiment` as a message for :class:`ExperimentPool`, in the process
    that runs it (one torch thread): ``("done", key, info)``, ``("interrupted", key,
    signum)`` or ``("failed", key, Failure)``."""
    torch.set_num_threads(1)
    try:
        info = run_experiment(experiment, on_epoch)
    except Interrupted as err:
        return ("interrupted", key, err.signum)
    except BaseException as err:
        text = traceback.format_exc()
        try:
            pickle.dumps(err)
        except Exception:
            err = RuntimeError(repr(err))
        return ("failed", key, Failure(err, text))
    return ("done", key, info)


class ExperimentPool:
    """What :func:`run_experiments` drives: ``experiments`` (by name) started at most
    ``jobs`` at a time, in order. A subclass defines :meth:`start`, :meth:`receive` (passing
    each message to :meth:`handle`, which calls ``on_message``) and :meth:`stop`. Messages:
    ``("epochs", key, n)``, ``("done", key, info)``, ``("interrupted", key, signum)``,
    ``("failed", key, Failure)``."""

    def __init__(
        self,
        experiments: Mapping[str, Experiment],
        jobs: int,
        on_message: Callable[[tuple], None] | None = None,
    ) -> None:
        self.experiments = experiments
        self.waiting = list(experiments)
        self.jobs = max(1, int(jobs))
        self.on_message = on_message
        self.running: dict[str, Any] = {}
        self.infos: dict[str, dict[str, Any]] = {}
        self.failures: dict[str, Failure] = {}
        self.interrupted: int | None = None
        self.ended: set[str] = set()

    def start(self, key: str) -> Any:
        """Start experiment ``key``; returns its handle (kept in :attr:`running`)."""
        raise NotImplementedError

    def receive(self, timeout: float) -> None:
        """Handle the messages that come within ``timeout`` seconds; drop the experiments
        that ended from :attr:`running`."""
        raise NotImplementedError

    def stop(self) -> None:
        """Stop every running experiment (resumable where the backend allows) and start no
        more."""
        raise NotImplementedError

    def start_more(self) -> None:
        """Start waiting experiments while fewer than ``jobs`` run."""
        while self.waiting and len(self.running) < self.jobs:
            key = self.waiting.pop(0)
            self.running[key] = self.start(key)

    def handle(self, message: tuple) -> None:
        """Record a message's outcome and pass it on to ``on_message``."""
        kind, key = message[0], message[1]
        if kind != "epochs":
            self.ended.add(key)
        if kind == "done":
            self.infos[key] = message[2]
        elif kind == "interrupted":
            self.interrupted = self.interrupted or message[2]
        elif kind == "failed":
            self.failures[key] = message[2]
        if self.on_message is not None:
            self.on_message(message)


def _worker(key: str, experiment: Experiment, messages: Any) -> None:
    """A worker process's body: progress and the outcome as messages.

    tqdm's lock is a thread lock here: its default, a multiprocessing lock, is a named
    semaphore that the resource tracker would report as leaked if the worker were killed.
    A worker draws no bar (its progress goes to the parent as messages), so no other process
    shares the lock."""
    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())
    messages.put(experiment_outcome(key, experiment, lambda n: messages.put(("epochs", key, n))))


#: Seconds the workers get to write their checkpoints and exit once asked to stop.
STOP_GRACE_S = 30.0


class ProcessPool(ExperimentPool):
    """Worker processes, spawned, one per running experiment: SIGTERM (:meth:`stop`) makes
    each write its checkpoint and exit."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.ctx = get_context("spawn")
        self.messages = self.ctx.Queue()

    def start(self, key: str) -> Any:
        process = self.ctx.Process(
            target=_worker,
            args=(key, self.experiments[key], self.messages),
            name=f"torchnav-{key}",
            daemon=True,
        )
        # SIGINT ignored (inherited): a group-wide Ctrl-C reaches the worker's StopSignals.
        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            process.start()
        finally:
            if main:
                signal.signal(signal.SIGINT, previous)
        return process

    def receive(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                message = self.messages.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                break
            self.handle(message)
        for key, process in list(self.running.items()):
            if process.is_alive():
                continue
            process.join()
            # An exited worker's messages are all in the pipe: read what is left.
            while key not in self.ended:
                try:
                    self.handle(self.messages.get(timeout=0.05))
                except queue.Empty:
                    break
            del self.running[key]
            if key not in self.ended and self.interrupted is None:
                error = RunError(
                    f"{key}: its worker process ended without a result (exit code "
                    f"{process.exitcode})"
                )
                self.handle(("failed", key, Failure(error, "")))

    def stop(self) -> None:
        """Ask every running worker to stop (SIGTERM: each writes its checkpoint), wait for
        them (at most :data:`STOP_GRACE_S`), then kill what is left."""
        self.waiting.clear()
        for process in self.running.values():
            process.terminate()
        deadline = time.monotonic() + STOP_GRACE_S
        while self.running and time.monotonic() < deadline:
            self.receive(0.05)
        for process in self.running.values():
            process.kill()
            process.join()
        self.running.clear()


class _Progress:
    """:func:`run_experiments`' bar: experiments done (epochs as fractions), time left."""

    FORMAT = "{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}{postfix}]"

    def __init__(
        self, experiments: Mapping[str, Experiment], done: int, desc: str, unit: str, show: bool
    ) -> None:
        from tqdm.auto import tqdm

        self.epochs = {k: e.config.epochs * e.config.seeds for k, e in experiments.items()}
        self.part = dict.fromkeys(experiments, 0.0)
        self.total, self.done, self.failed, self.unit = len(experiments), done, 0, unit
        self.bar = tqdm(
            total=self.total,
            initial=done,
            desc=desc,
            bar_format=self.FORMAT,
            postfix=self._text(),
            disable=not show,
        )

    def _text(self) -> str:
        text = f"{self.done}/{self.total} {self.unit} done"
        return text + (f", {self.failed} failed" if self.failed else "")

    def message(self, message: tuple) -> None:
        kind, key = message[0], message[1]
        if kind == "epochs":
            step = min(message[2] / self.epochs[key], 0.99 - self.part[key])
            if step > 0:
                self.part[key] += step
                self.bar.update(step)
        elif kind in ("done", "failed"):
            self.bar.update(1.0 - self.part[key])
            self.part[key] = 1.0
            self.done += kind == "done"
            self.failed += kind == "failed"
            self.bar.set_postfix_str(self._text())

    def close(self) -> None:
        self.bar.close()


def run_experiments(
    experiments: Mapping[str, Experiment],
    jobs: int,
    progress: bool = True,
    desc: str = "runs",
    *,
    pool: Callable[..., ExperimentPool] = ProcessPool,
    failures: dict[str, Failure] | None = None,
    unit: str = "runs",
) -> dict[str, dict[str, Any]]:
    """Run experiments (by name), at most ``jobs`` at a time, in order, each through
    :func:`run_experiment`, in ``pool(todo, jobs, on_message)`` (default: spawned worker
    processes, one torch thread each), with a progress bar labelled ``desc``/``unit``.

    Finished runs are not started again, so calling again continues where it stopped.
    ``failures``, where given, collects failed experiments by name and the others go on;
    otherwise the first failure stops the others and is raised (with the worker's traceback
    as a note where it is not a :class:`RunError`). Returns :func:`run_experiment`'s result
    per finished experiment; raises :class:`Interrupted` after SIGINT or SIGTERM, once the
    running experiments have written their checkpoints.
    """
    infos: dict[str, dict[str, Any]] = {}
    todo: dict[str, Experiment] = {}
    for key, experiment in experiments.items():
        info = finished_info(experiment)
        if info is None:
            todo[key] = experiment
        else:
            infos[key] = info
    bar = _Progress(experiments, len(infos), desc, unit, progress)
    keep_going = failures is not None
    with StopSignals() as signals:
        runner = pool(todo, max(1, jobs), bar.message)
        try:
            while runner.waiting or runner.running:
                if signals.signum is not None or runner.interrupted is not None:
                    break
                if runner.failures and not keep_going:
                    break
                runner.start_more()
                runner.receive(0.2)
        finally:
            runner.stop()
            bar.close()
    infos.update(runner.infos)
    if failures is not None:
        failures.update(runner.failures)
    if signals.signum is not None or runner.interrupted is not None:
        signum = signals.signum or runner.interrupted or signal.SIGINT
        raise Interrupted(signum, f"{desc}: interrupted by {signal.Signals(signum).name}")
    if runner.failures and not keep_going:
        key, failure = next(iter(runner.failures.items()))
        err = failure.error
        if not isinstance(err, RunError) and failure.traceback:
            err.add_note(f"in the worker of {key}:\n{failure.traceback}")
        raise err
    return {key: infos[key] for key in experiments if key in infos}


def summarize(rows: list[dict[str, Any]], epochs: int) -> dict[str, Any]:
    """Summary of ``metrics.csv`` rows over the seeds: ``mean_path_last100_cm``,
    ``first_epoch_mean20_5m`` (the first epoch whose 20-epoch mean of the seed-averaged
    curve reaches 5 m, or ``None``) and ``collision_rate_last100``.

    Example:
        >>> rows = [{"seed": 0, "epoch": e, "path_length_cm": 600.0, "collided": 1}
        ...         for e in range(30)]
        >>> summarize(rows, 30)["first_epoch_mean20_5m"]
        19
    """
    seeds = sorted({r["seed"] for r in rows})
    curve = torch.zeros(epochs, dtype=torch.float64)
    for r in rows:
        curve[r["epoch"]] += r["path_length_cm"] / len(seeds)
    last = curve[-min(100, epochs) :]
    first = None
    for t in range(19, epochs):
        if float(curve[t - 19 : t + 1].mean()) >= 500.0:
            first = t
            break
    return {
        "mean_path_last100_cm": float(last.mean()),
        "first_epoch_mean20_5m": first,
        "collision_rate_last100": sum(
            r["collided"] for r in rows if r["epoch"] >= epochs - min(100, epochs)
        )
        / (len(seeds) * min(100, epochs)),
    }
