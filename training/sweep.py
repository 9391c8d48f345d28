"""Parameter studies: a grid of training runs over dotted configuration keys, run on this
machine's cores or on a Ray cluster (``torchnav sweep``; the spec format and every file
written are described in ``docs/sweeps.md``).

A :class:`Spec` (read by :func:`load_spec`) holds the epochs and seeds of every run, an
optional base configuration (a run's ``config.toml``) and one or more :class:`Grid` over
dotted keys (``scene``, ``sensor``, ``learner``, ``env.turn_deg``, ``dqn.lr``, ...). Each
cell of a grid is one run folder ``OUT/<cell>/`` written by the learner's own ``train``
through :func:`training.runs.run_experiment`, exactly as ``torchnav train`` writes it.
:func:`run_sweep` runs the cells on a backend of :data:`BACKENDS` and writes
:data:`OUTPUTS` (``sweep.toml``, ``sweep.csv``, ``summary.md`` with 95 % Student's t
intervals, ``sweep.png``, ``failures.txt``, ``ray.log``) and each finished cell's HParams
session. Rerunning skips finished cells and resumes interrupted ones; a cell that fails is
reported and the others go on.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import logging
import math
import os
import re
import socket
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from layers.checks import InputError
from torchnav.config import ConfigError, from_dict, set_keys, to_dict
from torchnav.io import atomic_write_bytes, atomic_write_text, check_output_path
from torchnav.scene import SCENES, load_scene
from training import runs
from training.dqn import DQNTrainConfig, train_dqn
from training.qlearning import TrainConfig, train
from training.runs import Experiment, Failure, RunConfig, RunError

__all__ = [
    "BACKENDS",
    "CSV_COLUMNS",
    "LEARNERS",
    "OUTPUTS",
    "RAY_LOG",
    "RAY_TASK_RETRIES",
    "SESSION_SUFFIX",
    "Backend",
    "Cell",
    "Grid",
    "Spec",
    "SweepResult",
    "cell_rows",
    "difference_ci",
    "field_doc",
    "key_unit",
    "load_spec",
    "mean_ci",
    "native_stderr_to",
    "plot_key",
    "run_sweep",
    "sweep_figure",
    "t_quantile",
]

#: The learners a cell may train: ``learner`` -> (its configuration class, its ``train``).
LEARNERS: dict[str, tuple[type[RunConfig], Callable[..., Any]]] = {
    "tabular": (TrainConfig, train),
    "dqn": (DQNTrainConfig, train_dqn),
}
#: Times Ray runs a cell again where its worker process or node died (not where it raised).
RAY_TASK_RETRIES = 3
#: The name ending of the events file of a cell's seed holding the sweep's HParams session.
SESSION_SUFFIX = ".sweep" + runs.HPARAMS_SUFFIX
#: What Ray's own code prints on stderr while a sweep starts or stops it (``--backend ray``).
RAY_LOG = "ray.log"
#: The files a sweep writes in its folder, beside the cells.
OUTPUTS = ("sweep.toml", "sweep.csv", "summary.md", "sweep.png", "failures.txt", RAY_LOG)
#: ``sweep.csv``'s columns after ``cell`` and the cell's keys.
CSV_COLUMNS = (
    "seed",
    "epochs",
    "final_path_cm",
    "late_mean_path_cm",
    "steps",
    "collisions",
    "late_collision_rate",
)
#: Keys of the spec's top level.
SPEC_KEYS = ("epochs", "seeds", "seed", "late_epochs", "x", "folder", "base", "grid")
#: Keys a grid may not vary: a spec's top level sets them for every cell.
TOP_LEVEL_ONLY = ("epochs", "seeds", "seed")


@dataclass(frozen=True)
class Grid:
    """One grid: its cells are all combinations of one value per key of ``keys`` (dotted
    key -> its values, in order). ``folder``: the cells' folder names, a template with
    ``{key}`` for a key's value (``/`` makes subfolders); ``None``: ``key=value,...``."""

    keys: Mapping[str, tuple[Any, ...]]
    folder: str | None = None

    def combinations(self) -> list[dict[str, Any]]:
        """Every cell's ``{key: value}``, the last key varying fastest."""
        names = list(self.keys)
        return [
            dict(zip(names, values, strict=True))
            for values in itertools.product(*self.keys.values())
        ]


@dataclass(frozen=True)
class Cell:
    """One run of a sweep: its folder (relative, ``/``-separated), the grid's keys with
    this cell's values, and the run's whole configuration."""

    folder: str
    keys: Mapping[str, Any]
    config: RunConfig

    @property
    def learner(self) -> str:
        """``tabular`` or ``dqn``."""
        return self.config.learner

    def experiment(self, out: Path) -> Experiment:
        """The cell as a :class:`training.runs.Experiment` in the sweep folder ``out``."""
        return Experiment(LEARNERS[self.learner][1], self.config, out / self.folder)


@dataclass(frozen=True)
class Spec:
    """A parameter study (``docs/sweeps.md``): ``epochs`` and ``seeds`` (from ``seed``) of
    every cell, the ``grids`` (the cells are the union of theirs), the ``base``
    configuration (a run's ``config.toml`` as a table; a cell of another learner passes
    over the keys only the base's learner has), ``late_epochs`` (``sweep.csv``'s late
    window), ``x`` (``sweep.png``'s axis, ``None``: :func:`plot_key`'s choice) and ``where``
    (the spec's name in error messages)."""

    epochs: int
    seeds: int
    grids: tuple[Grid, ...]
    seed: int = 0
    base: Mapping[str, Any] = field(default_factory=dict)
    late_epochs: int = 100
    x: str | None = None
    where: str = field(default="spec", compare=False)

    def __post_init__(self) -> None:
        for name in ("epochs", "seeds", "late_epochs"):
            value = getattr(self, name)
            if not (runs.is_int(value) and value >= 1):
                self._error(f"{name}: expected a positive integer, got {value!r}")
        if not (runs.is_int(self.seed) and self.seed >= 0):
            self._error(f"seed: expected a non-negative integer, got {self.seed!r}")
        if not self.grids:
            self._error("grid: empty; give at least one key with a list of values")
        keys = [key for grid in self.grids for key in grid.keys]
        if self.x is not None and self.x not in keys:
            self._error(f"x: {self.x!r} is not a grid key; expected one of {_unique(keys)}")

    def _error(self, message: str) -> None:
        raise ConfigError(f"{self.where}: {message}")

    @classmethod
    def from_toml_text(cls, text: str, where: str = "spec", root: str | Path = ".") -> Spec:
        """Parse a spec's TOML ``text``; relative paths in it (``base``, scene files)
        start from ``root``.

        Raises:
            ConfigError: invalid TOML, an unknown key, missing or invalid ``epochs`` or
                ``seeds``, an unreadable base, an empty grid or value list, a repeated
                value; the message starts with ``where``.
        """
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{where}: not valid TOML: {err}") from None
        unknown = [key for key in data if key not in SPEC_KEYS]
        if unknown:
            raise ConfigError(
                f"{where}: {unknown[0]}: unknown key; expected one of {list(SPEC_KEYS)}"
            )
        for name in ("epochs", "seeds"):
            if name not in data:
                raise ConfigError(f"{where}: {name}: missing; expected a positive integer")
        root = Path(root)
        base = _read_base(data.get("base", {}), where, root)
        default_folder = data.get("folder")
        grids = data.get("grid", [])
        if isinstance(grids, dict):
            grids = [grids]
        if not isinstance(grids, list) or not all(isinstance(g, dict) for g in grids):
            raise ConfigError(f"{where}: grid: expected a table [grid] or tables [[grid]]")
        x = data.get("x")
        if x is not None and not isinstance(x, str):
            raise ConfigError(f"{where}: x: expected a grid key as text, got {x!r}")
        return cls(
            epochs=data["epochs"],
            seeds=data["seeds"],
            seed=data.get("seed", 0),
            base=base,
            grids=tuple(
                _read_grid(g, i, len(grids), default_folder, where, root)
                for i, g in enumerate(grids)
            ),
            late_epochs=data.get("late_epochs", 100),
            x=x,
            where=where,
        )

    def to_dict(self) -> dict[str, Any]:
        """The spec as TOML-friendly data (``sweep.toml``; :meth:`from_toml_text` reads it
        back)."""
        data: dict[str, Any] = {
            "epochs": self.epochs,
            "seeds": self.seeds,
            "seed": self.seed,
            "late_epochs": self.late_epochs,
        }
        if self.x is not None:
            data["x"] = self.x
        data["base"] = dict(self.base)
        grids = []
        for grid in self.grids:
            table: dict[str, Any] = {} if grid.folder is None else {"folder": grid.folder}
            table.update({key: list(values) for key, values in grid.keys.items()})
            grids.append(table)
        data["grid"] = grids
        return data

    def keys(self) -> list[str]:
        """Every grid key, in order of first appearance."""
        return _unique([key for grid in self.grids for key in grid.keys])

    def cells(self) -> list[Cell]:
        """Every cell of every grid, in order, each with its validated configuration.

        Raises:
            ConfigError: a key that the cell's configuration does not have, a value of the
                wrong type or out of range, an unknown learner or scene, a folder template
                naming no key of its grid, two cells in one folder.
        """
        cells: list[Cell] = []
        folders: dict[str, dict[str, Any]] = {}
        for index, grid in enumerate(self.grids):
            name = "grid" if len(self.grids) == 1 else f"grid {index + 1}"
            for keys in grid.combinations():
                config = self._config(keys, name)
                folder = self._folder(grid, keys)
                if folder in folders:
                    self._error(
                        f"grid: the cells {folders[folder]} and {keys} share the folder "
                        f"{folder!r}; give the grid a folder template naming the keys that "
                        "tell them apart"
                    )
                folders[folder] = keys
                cells.append(Cell(folder, keys, config))
        return cells

    def _config(self, keys: Mapping[str, Any], name: str) -> RunConfig:
        data = dict(self.base)
        learner = keys.get("learner", data.pop("learner", "tabular"))
        data.pop("learner", None)
        if learner not in LEARNERS:
            self._error(f"learner: unknown {learner!r}; expected one of {list(LEARNERS)}")
        cls = LEARNERS[learner][0]
        own = {f.name for f in dataclasses.fields(cls)}
        others = {f.name for c, _ in LEARNERS.values() for f in dataclasses.fields(c)} - own
        data = {k: v for k, v in data.items() if k not in others}  # another learner's keys
        data.update({"epochs": self.epochs, "seeds": self.seeds, "seed": self.seed})
        try:
            config = from_dict(cls, data)
        except ConfigError as err:
            self._error(f"base: {_strip_class(err, cls)}")
        values = {key: value for key, value in keys.items() if key != "learner"}
        try:
            return set_keys(config, values)
        except ConfigError as err:
            text = _strip_class(err, cls)
            key = text.partition(":")[0]
            if "." not in key and text.startswith(f"{key}: unknown key"):  # learner is one too
                text = (
                    f"{key}: unknown key; expected one of {sorted([*to_dict(config), 'learner'])}"
                )
            where = name if "learner" not in keys else f"{name} ({learner} cells)"
            self._error(f"{where}: {text}")
        raise AssertionError  # unreachable: _error raises

    def _folder(self, grid: Grid, keys: Mapping[str, Any]) -> str:
        if grid.folder is None:
            name = ",".join(f"{key}={_label(key, value)}" for key, value in keys.items())
        else:

            def value(match: re.Match[str]) -> str:
                key = match.group(1)
                if key not in keys:
                    self._error(
                        f"folder: {{{key}}} is not a key of its grid; expected one of {list(keys)}"
                    )
                return _label(key, keys[key])

            name = re.sub(r"\{([^{}]*)\}", value, grid.folder)
        parts = name.split("/")
        if name.startswith("/") or any(p in ("", ".", "..") for p in parts):
            self._error(f"folder: {name!r} is not a relative folder inside the sweep's")
        if parts[0] in OUTPUTS:
            self._error(f"folder: {name!r} is one of the sweep's own files {list(OUTPUTS)}")
        return name


def _strip_class(err: ConfigError, cls: type) -> str:
    """A configuration error's text without the class name that :func:`from_dict` puts
    before a top-level field's."""
    text = str(err)
    prefix = f"{cls.__name__}: "
    return text[len(prefix) :] if text.startswith(prefix) else text


def _unique(items: Sequence[str]) -> list[str]:
    return list(dict.fromkeys(items))


def _read_base(base: Any, where: str, root: Path) -> dict[str, Any]:
    """The base table: given inline, or the path of a run's ``config.toml``."""
    if isinstance(base, str):
        path = root / base
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as err:
            reason = getattr(err, "strerror", None) or "not a UTF-8 text file"
            raise ConfigError(f"{where}: base: cannot read {base}: {reason}") from None
        try:
            base = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{where}: base: {base} is not valid TOML: {err}") from None
    if not isinstance(base, dict):
        raise ConfigError(
            f"{where}: base: expected a table [base] or the path of a run's config.toml, "
            f"got {base!r}"
        )
    base = dict(base)
    if isinstance(base.get("scene"), str):
        base["scene"] = _scene(base["scene"], f"{where}: base: scene", root)
    return base


def _flatten(table: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """``{"env": {"turn_deg": [...]}}`` (TOML's ``env.turn_deg = [...]``) as dotted keys."""
    for key, value in table.items():
        if isinstance(value, dict):
            yield from _flatten(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def _read_grid(
    table: dict[str, Any], index: int, count: int, default_folder: Any, where: str, root: Path
) -> Grid:
    name = "grid" if count == 1 else f"grid {index + 1}"
    folder = table.get("folder", default_folder)
    if folder is not None and not isinstance(folder, str):
        raise ConfigError(f"{where}: {name}: folder: expected a template as text, got {folder!r}")
    keys: dict[str, tuple[Any, ...]] = {}
    for key, values in _flatten({k: v for k, v in table.items() if k != "folder"}):
        if key in TOP_LEVEL_ONLY:
            raise ConfigError(
                f"{where}: {name}: {key}: set it at the spec's top level, not in a grid"
            )
        if not isinstance(values, list):
            raise ConfigError(f"{where}: {name}: {key}: expected a list of values, got {values!r}")
        if not values:
            raise ConfigError(f"{where}: {name}: {key}: empty list; give at least one value")
        if key == "scene":
            values = [_scene(v, f"{where}: {name}: scene", root) for v in values]
        for i, value in enumerate(values):
            if value in values[:i]:
                raise ConfigError(f"{where}: {name}: {key}: the value {value!r} is given twice")
        keys[key] = tuple(values)
    if not keys:
        raise ConfigError(f"{where}: {name}: empty; give at least one key with a list of values")
    return Grid(keys, folder)


def _scene(value: Any, where: str, root: Path) -> Any:
    """A scene name as it is; a scene file's path from ``root``, absolute, checked to load."""
    if not isinstance(value, str) or value in SCENES:
        return value  # a wrong type or an unknown name is reported with the configuration
    if Path(value).suffix.lower() not in (".toml", ".obj"):
        raise ConfigError(
            f"{where}: unknown name {value!r}; expected one of {sorted(SCENES)} or a scene "
            "file PATH.toml or PATH.obj"
        )
    path = (root / value).resolve()
    try:
        load_scene(str(path))
    except (OSError, ValueError) as err:
        raise ConfigError(f"{where}: {err}") from None
    return str(path)


def _label(key: str, value: Any) -> str:
    """A value as a folder-name part."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, list | tuple):
        return "-".join(_label(key, v) for v in value)
    elif isinstance(value, str) and key == "scene" and value not in SCENES:
        text = Path(value).stem
    else:
        text = str(value)
    return re.sub(r"[^A-Za-z0-9._+-]", "_", text)


def load_spec(path: str | Path) -> Spec:
    """Read a spec file (relative paths in it start from its folder).

    Raises:
        ConfigError: an unreadable file, or what :meth:`Spec.from_toml_text` and
            :meth:`Spec.cells` raise; the message starts with ``path``.

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as d:
        ...     _ = Path(d, "s.toml").write_text('epochs = 4\\nseeds = 2\\n[grid]\\n'
        ...                                      'sensor = ["gt", "stereo"]\\n')
        ...     spec = load_spec(Path(d, "s.toml"))
        >>> [cell.folder for cell in spec.cells()]
        ['sensor=gt', 'sensor=stereo']
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the spec: {err.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: the spec is not a UTF-8 text file") from None
    spec = Spec.from_toml_text(text, str(path), path.parent)
    spec.cells()  # every cell's configuration is valid
    return spec


def _t_two_sided(t: float, df: int) -> float:
    """``P(|T| < t)`` for Student's t with ``df`` (integer) degrees of freedom: the closed
    forms of Abramowitz & Stegun 26.7.3 (odd ``df``) and 26.7.4 (even)."""
    theta = math.atan(t / math.sqrt(df))
    c2, s = math.cos(theta) ** 2, math.sin(theta)
    term = total = 1.0
    if df % 2 == 0:
        for k in range(1, df // 2):
            term *= (2 * k - 1) / (2 * k) * c2
            total += term
        return s * total
    if df == 1:
        return 2.0 * theta / math.pi
    for k in range(1, (df - 1) // 2):
        term *= (2 * k) / (2 * k + 1) * c2
        total += term
    return 2.0 / math.pi * (theta + s * math.cos(theta) * total)


def t_quantile(p: float, df: int) -> float:
    """The ``p`` quantile of Student's t with ``df`` degrees of freedom, ``0.5 <= p < 1``
    (bisection on the closed-form distribution function, to 1e-12).

    Example:
        >>> round(t_quantile(0.975, 1), 3), round(t_quantile(0.975, 10), 3)
        (12.706, 2.228)
    """
    if not (runs.is_int(df) and df >= 1):
        raise InputError(f"df: expected a positive integer, got {df!r}")
    if not 0.5 <= p < 1.0:
        raise InputError(f"p: expected a probability in [0.5, 1), got {p!r}")
    target = 2.0 * p - 1.0
    lo, hi = 0.0, 1.0
    while _t_two_sided(hi, df) < target:
        lo, hi = hi, 2.0 * hi
    while hi - lo > 1e-12 * max(1.0, hi):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _t_two_sided(mid, df) < target else (lo, mid)
    return 0.5 * (lo + hi)


def mean_ci(values: Sequence[float]) -> tuple[float, float | None]:
    """The mean and the 95 % confidence interval's half width (Student's t over the values'
    sample standard deviation; ``None`` for one value).

    Example:
        >>> mean, half = mean_ci([1.0, 2.0, 3.0])  # t(0.975, 2) = 4.303, sd 1, n 3
        >>> mean, round(half, 3)
        (2.0, 2.484)
    """
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, None
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return mean, t_quantile(0.975, n - 1) * sd / math.sqrt(n)


def difference_ci(a: Sequence[float], b: Sequence[float]) -> tuple[float, float | None]:
    """``mean(a) - mean(b)`` and the half width of its 95 % interval: Welch's standard error
    with ``min(len(a), len(b)) - 1`` degrees of freedom (the conservative choice); ``None``
    where either has one value.

    Example:
        >>> diff, half = difference_ci([1.0, 2.0, 3.0], [0.0, 0.0, 0.0])  # se = 1 / sqrt(3)
        >>> diff, round(half, 3)
        (2.0, 2.484)
    """
    diff = mean_ci(a)[0] - mean_ci(b)[0]
    n = min(len(a), len(b))
    if n < 2:
        return diff, None

    def var(v: Sequence[float]) -> float:
        m = sum(v) / len(v)
        return sum((x - m) ** 2 for x in v) / (len(v) - 1)

    se = math.sqrt(var(a) / len(a) + var(b) / len(b))
    return diff, t_quantile(0.975, n - 1) * se


def cell_rows(metrics: Sequence[Mapping[str, Any]], late_epochs: int) -> list[dict[str, Any]]:
    """``sweep.csv``'s values (:data:`CSV_COLUMNS`) of one cell, one row per seed, from its
    ``metrics.csv`` rows.

    ``final_path_cm`` is the last epoch's path length, ``late_mean_path_cm`` the mean over
    the last ``late_epochs`` epochs (all if fewer), ``steps`` the environment steps of all
    epochs, ``collisions`` the epochs that ended in a collision, ``late_collision_rate``
    their share in the late window.
    """
    out = []
    for seed in sorted({int(r["seed"]) for r in metrics}):
        rows = sorted((r for r in metrics if int(r["seed"]) == seed), key=lambda r: r["epoch"])
        late = rows[-min(late_epochs, len(rows)) :]
        out.append(
            {
                "seed": seed,
                "epochs": len(rows),
                "final_path_cm": rows[-1]["path_length_cm"],
                "late_mean_path_cm": runs.late_mean_path_cm(rows, late_epochs),
                "steps": sum(r["steps"] for r in rows),
                "collisions": sum(r["collided"] for r in rows),
                "late_collision_rate": round(sum(r["collided"] for r in late) / len(late), 6),
            }
        )
    return out


def _value(config: RunConfig, key: str) -> Any:
    """A dotted key's value in a configuration (``None`` where it has no such key)."""
    if key == "learner":
        return config.learner
    value: Any = to_dict(config)
    for part in key.split("."):
        if not isinstance(value, dict) or part not in value:
            return None
        value = value[part]
    return value


def _text(value: Any) -> str:
    """A value in ``sweep.csv`` and ``summary.md``."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return json.dumps(list(value))
    return str(value)


def plot_key(spec: Spec, cells: Sequence[Cell]) -> str:
    """``sweep.png``'s x axis: the spec's ``x`` if it gives one; else the last grid key
    (in the spec's order) whose values differ between the cells and are all numbers; else
    the last key whose values differ; else the last key."""
    if spec.x is not None:
        return spec.x
    varying, _ = _varying(spec, cells)
    numeric = [k for k in varying if all(runs.is_real(_value(c.config, k)) for c in cells)]
    return (numeric or varying or spec.keys())[-1]


def _varying(spec: Spec, cells: Sequence[Cell]) -> tuple[list[str], list[str]]:
    """The grid keys whose values differ between the cells, and those that do not."""
    keys = spec.keys()
    varying = [k for k in keys if len({_text(_value(c.config, k)) for c in cells}) > 1]
    return varying, [k for k in keys if k not in varying]


@dataclass(frozen=True)
class Backend:
    """A way to run a sweep's cells: its ``--backend`` name, a description, and
    ``open(workers, address, log)``, a context manager yielding the
    :class:`training.runs.ExperimentPool` class and the cells that may run at once
    (``None``: all); ``log`` takes what the backend's own code prints on stderr."""

    name: str
    description: str
    open: Callable[[int | None, str | None, Path], contextlib.AbstractContextManager[Any]]


@contextlib.contextmanager
def _local(workers: int | None, address: str | None, log: Path) -> Iterator[tuple[Any, int | None]]:
    if address is not None:
        raise RunError("--ray-address: only with --backend ray")
    yield runs.ProcessPool, workers or os.cpu_count() or 1


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RunError(
            "--backend ray: Ray is not installed; install the extra: pip install 'torchnav[ray]'"
        ) from None
    return ray


def _probe(address: str) -> None:
    """Fail in one line, quickly, where ``address`` (``HOST:PORT`` or ``ray://HOST:PORT``)
    does not answer; ``auto`` is left to Ray."""
    if address == "auto":
        return
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise RunError(
            f"--ray-address: expected HOST:PORT, ray://HOST:PORT or auto, got {address!r}"
        )
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5.0).close()
    except OSError as err:
        reason = err.strerror or type(err).__name__
        raise RunError(f"--ray-address: cannot reach {address} ({reason})") from None


@contextlib.contextmanager
def native_stderr_to(log: Path) -> Iterator[None]:
    """Append what is written on file descriptor 2 while inside (C, C++ and Python) to
    ``log`` instead of the terminal: nothing where nothing came; where the block raised,
    only if ``log``'s folder exists; otherwise its folder is made."""
    sys.stderr.flush()
    saved = os.dup(2)
    raised = True
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            yield
            raised = False
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            text = captured.read()
            if text and not (raised and not log.parent.is_dir()):
                log.parent.mkdir(exist_ok=True)
                with log.open("ab") as file:
                    file.write(text)


@contextlib.contextmanager
def _ray(workers: int | None, address: str | None, log: Path) -> Iterator[tuple[Any, int | None]]:
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        options: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "logging_level": logging.ERROR,
        }
        if address is None:
            options["num_cpus"] = workers or os.cpu_count() or 1
        else:
            _probe(address)
            options["address"] = address
        try:
            with native_stderr_to(log):  # e.g. a first start's "Generated new ... token"
                ray.init(**options)
        except Exception as err:  # Ray raises many kinds (ConnectionError, RuntimeError, ...)
            where = f"cannot connect to {address}" if address else "cannot start a local Ray"
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise RunError(f"--backend ray: {where}: {first}") from None
    try:
        yield (lambda *args: _RayPool(*args, ray=ray)), workers
    finally:
        if started:
            with native_stderr_to(log):
                ray.shutdown()


#: The backends by name (``--backend``).
BACKENDS: dict[str, Backend] = {
    "local": Backend("local", "worker processes on this machine, one per cell", _local),
    "ray": Backend(
        "ray", "one Ray task per cell (one CPU each), on a local Ray or a cluster", _ray
    ),
}


def get_backend(name: str) -> Backend:
    """The backend ``name``.

    Raises:
        RunError: an unknown name (the message lists :data:`BACKENDS`).
    """
    if name not in BACKENDS:
        raise RunError(f"--backend: unknown {name!r}; expected one of {list(BACKENDS)}")
    return BACKENDS[name]


def _read_folder(folder: Path) -> dict[str, bytes]:
    """Every regular file below ``folder`` by ``/``-separated relative path."""
    if not folder.is_dir():
        return {}
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.name.endswith(".tmp")
    }


def _write_folder(folder: Path, files: Mapping[str, bytes]) -> None:
    """Write ``files`` (:func:`_read_folder`'s) below ``folder``, ``run.json`` last: a folder
    holding it holds the whole finished run, even where the writing was cut short."""
    for rel in sorted(files, key=lambda rel: rel == runs.RUN_INFO):
        data = files[rel]
        path = folder / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, data)


def _ray_cell(key: str, experiment: Experiment, files: Mapping[str, bytes]) -> tuple:
    """A Ray task's body: the cell's folder (``files``, for a resumed cell) laid out in a
    temporary folder of the node, the cell run there, and the outcome with the folder's
    files for the driver to write."""
    with tempfile.TemporaryDirectory(prefix="torchnav-cell-") as tmp:
        folder = Path(tmp) / "cell"
        if files:
            _write_folder(folder, files)
        outcome = runs.experiment_outcome(key, dataclasses.replace(experiment, folder=folder))
        return outcome, (_read_folder(folder) if outcome[0] == "done" else {})


class _RayPool(runs.ExperimentPool):
    """One Ray task per cell (one CPU); a finished task's files are written into the cell's
    folder on the driver, so the nodes need no shared folder. Stopping cancels the running
    tasks (they start again next time, from the state the driver holds)."""

    def __init__(self, *args: Any, ray: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.ray = ray
        self.task = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES)(_ray_cell)

    def start(self, key: str) -> Any:
        experiment = self.experiments[key]
        return self.task.remote(key, experiment, _read_folder(Path(experiment.folder)))

    def _finish(self, key: str, ref: Any) -> None:
        del self.running[key]
        try:
            outcome, files = self.ray.get(ref)
        except Exception as err:  # the task died (a crashed worker, a lost node, ...)
            text = str(err).strip().splitlines()
            error = RunError(
                f"its Ray task failed: {type(err).__name__}" + (f": {text[-1]}" if text else "")
            )
            outcome, files = ("failed", key, Failure(error, str(err))), {}
        if outcome[0] == "done":
            _write_folder(Path(self.experiments[key].folder), files)
        self.handle(outcome)

    def receive(self, timeout: float) -> None:
        if not self.running:
            time.sleep(min(timeout, 0.05))
            return
        keys = {ref: key for key, ref in self.running.items()}
        ready, _ = self.ray.wait(list(keys), num_returns=len(keys), timeout=timeout)
        for ref in ready:
            self._finish(keys[ref], ref)

    def stop(self) -> None:
        self.waiting.clear()
        if self.running:  # keep what has finished meanwhile
            keys = {ref: key for key, ref in self.running.items()}
            ready, _ = self.ray.wait(list(keys), num_returns=len(keys), timeout=0)
            for ref in ready:
                self._finish(keys[ref], ref)
        for ref in self.running.values():
            self.ray.cancel(ref, force=True)
        self.running.clear()


@dataclass
class SweepResult:
    """What :func:`run_sweep` did: the cells run, per finished cell's folder its
    ``run.json`` (``infos``), per failed one what it raised, ``sweep.csv``'s rows, the
    backend, the most cells run at once and the seconds it took."""

    out: Path
    cells: list[Cell]
    infos: dict[str, dict[str, Any]]
    failures: dict[str, Failure]
    rows: list[dict[str, Any]]
    backend: str
    workers: int
    wall_time_s: float

    def failure_message(self) -> str:
        """One line naming each failed cell's folder and error (empty if none failed)."""
        if not self.failures:
            return ""
        items = "; ".join(f"{self.out / k} ({f.message})" for k, f in self.failures.items())
        return (
            f"{len(self.failures)} of {len(self.cells)} cells failed (tracebacks in "
            f"{self.out / 'failures.txt'}): {items}"
        )


def _record_text(spec: Spec) -> str:
    return tomli_w.dumps(spec.to_dict())


def _check_out(out: Path, spec: Spec, cells: Sequence[Cell], reports: bool) -> None:
    """Refuse an unusable sweep folder, or one that holds another spec's sweep or a cell
    folder of another run, before anything is written."""
    if not out.parent.is_dir():
        raise RunError(f"out: folder {out.parent} does not exist")
    if out.exists() and not out.is_dir():
        raise RunError(f"out: {out} exists and is not a folder")
    names = OUTPUTS if reports else (OUTPUTS[0], RAY_LOG)
    for name in names:
        try:
            check_output_path(out / name)
        except OSError as err:
            raise RunError(f"out: {err}") from None
    record = out / OUTPUTS[0]
    if record.is_file():
        try:
            held = tomllib.loads(record.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError):
            raise RunError(f"out: {record} is not a sweep record; choose another --out") from None
        given = tomllib.loads(_record_text(spec))
        if held != given:
            key = next(k for k in dict.fromkeys([*held, *given]) if held.get(k) != given.get(k))
            raise RunError(
                f"out: {out} holds a sweep of another spec ({key}: {_short(held.get(key))} "
                f"there, {_short(given.get(key))} here); choose another --out"
            )
    for cell in cells:
        folder = out / cell.folder
        if folder.exists() and not folder.is_dir():
            raise RunError(f"out: {folder} exists and is not a folder")
        if not (folder / runs.CONFIG).is_file():
            continue
        try:
            same = runs.same_run(runs.load_run_config(folder, (type(cell.config),)), cell.config)
        except RunError:
            same = False
        if not same:
            raise RunError(
                f"out: {folder} holds a run with another configuration; choose another --out"
            )


def _short(value: Any, limit: int = 60) -> str:
    text = "none" if value is None else json.dumps(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _cost(cell: Cell) -> tuple[int, float, int]:
    """Sort key starting the costliest cells first, so that the workers finish together
    (rough ms per step of each sensor; only their order matters)."""
    step_ms = {
        "fused-image": 60.0,
        "stereo-image": 30.0,
        "flow-image": 30.0,
        "fused": 2.0,
        "flow": 1.4,
        "stereo": 0.6,
        "gt": 0.43,
    }
    config = cell.config
    return (
        0 if config.learner == "dqn" else 1,
        -step_ms.get(config.sensor, 1.0) * config.epochs * config.seeds,
        0 if config.scene == "simple" else 1,
    )


def run_sweep(
    spec: Spec,
    out: str | Path,
    *,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    only: Sequence[str] | None = None,
    reports: bool = True,
    desc: str = "sweep",
) -> SweepResult:
    """Run a sweep's cells and write its results into ``out`` (created; its parent must
    exist).

    Args:
        spec: The sweep.
        out: Its folder.
        backend: A name in :data:`BACKENDS`.
        workers: Cells run at once, at most (default: the CPU count; ``ray``, the cluster's).
        address: ``ray``: a running cluster's ``HOST:PORT``, ``ray://HOST:PORT`` or
            ``auto``; default a local Ray started for the sweep.
        progress: Show a progress bar (labelled ``desc``).
        only: Run only the cells in these folders (relative to ``out``).
        reports: Write the reports besides ``sweep.toml``.
        desc: The bar's label.

    Returns:
        :class:`SweepResult`; failed cells are in its ``failures`` (the others ran).

    Raises:
        ConfigError: an invalid spec.
        RunError: an unknown backend, a missing extra, an unreachable address, an unusable
            ``out``, a folder holding another spec's sweep or another run in a cell's
            folder, or ``only`` naming no cell; nothing is written then.
        training.runs.Interrupted: SIGINT or SIGTERM; finished cells are kept, the others
            resume from their checkpoints when called again.
    """
    chosen = get_backend(backend)
    out = Path(out)
    cells = spec.cells()
    if only is not None:
        by_folder = {cell.folder: cell for cell in cells}
        missing = [name for name in only if name not in by_folder]
        if missing:
            raise RunError(f"only: {missing[0]!r} is not a cell of the spec")
        cells = [by_folder[name] for name in dict.fromkeys(only)]
    _check_out(out, spec, cells, reports)
    start = time.perf_counter()
    with chosen.open(workers, address, out / RAY_LOG) as (pool, jobs):
        out.mkdir(exist_ok=True)
        atomic_write_text(out / OUTPUTS[0], _record_text(spec))
        experiments = {}
        sessions = _sessions(spec, cells)
        for cell in sorted(cells, key=_cost):
            (out / cell.folder).parent.mkdir(parents=True, exist_ok=True)
            experiments[cell.folder] = dataclasses.replace(
                cell.experiment(out), session=sessions[cell.folder]
            )
        if jobs is None:
            jobs = len(experiments)
        jobs = max(1, min(jobs, len(experiments)))
        failures: dict[str, Failure] = {}
        infos = runs.run_experiments(
            experiments, jobs, progress, desc, pool=pool, failures=failures, unit="cells"
        )
    result = SweepResult(
        out=out,
        cells=cells,
        infos={c.folder: infos[c.folder] for c in cells if c.folder in infos},
        failures={c.folder: failures[c.folder] for c in cells if c.folder in failures},
        rows=[],
        backend=chosen.name,
        workers=jobs,
        wall_time_s=time.perf_counter() - start,
    )
    result.rows = _sweep_rows(spec, result)
    if reports:
        _write_reports(spec, result)
    return result


def _sweep_rows(spec: Spec, result: SweepResult) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    keys = spec.keys()
    for cell in result.cells:
        if cell.folder not in result.infos:
            continue
        metrics = runs.read_metrics(result.out / cell.folder / "metrics.csv")
        head = {"cell": cell.folder, **{k: _text(_value(cell.config, k)) for k in keys}}
        rows.extend({**head, **row} for row in cell_rows(metrics, spec.late_epochs))
    return rows


def _hparam(value: Any) -> float | str | bool | None:
    """A key's value as a TensorBoard hyperparameter (numbers as floats, lists as text)."""
    if value is None or isinstance(value, bool | str):
        return value
    return float(value) if runs.is_real(value) else _text(value)


def _sessions(spec: Spec, cells: Sequence[Cell]) -> dict[str, runs.Session]:
    """Per cell's folder, its :class:`training.runs.Session`: the cell, its keys' values and
    the seed against ``hparam/late_mean_path_cm``, each key's domain its values over all of
    the spec's cells, so that the sweep's folder is one HParams view."""
    every = spec.cells()
    values: dict[str, list[Any]] = {"cell": [c.folder for c in every]}
    values.update({k: [_hparam(_value(c.config, k)) for c in every] for k in spec.keys()})
    values["seed"] = [float(s) for c in every for s in c.config.seed_list]
    sessions = {}
    for cell in cells:
        hparams: dict[str, Any] = {"cell": cell.folder}
        hparams.update({k: _hparam(_value(cell.config, k)) for k in spec.keys()})
        given = {k: v for k, v in hparams.items() if v is not None}
        domains = {
            k: tuple(sorted({v for v in values[k] if type(v) is type(value)}))
            for k, value in [*given.items(), ("seed", 0.0)]
        }
        sessions[cell.folder] = runs.Session(given, domains, spec.late_epochs, SESSION_SUFFIX)
    return sessions


def _cell_stats(result: SweepResult) -> dict[str, dict[str, tuple[float, float | None]]]:
    """Per finished cell: ``late``/``final`` path (m) and ``collisions`` per seed, each as
    (mean, 95 % half width)."""
    stats = {}
    for cell in result.cells:
        rows = [r for r in result.rows if r["cell"] == cell.folder]
        if rows:
            stats[cell.folder] = {
                "late": mean_ci([r["late_mean_path_cm"] / 100 for r in rows]),
                "final": mean_ci([r["final_path_cm"] / 100 for r in rows]),
                "collisions": mean_ci([float(r["collisions"]) for r in rows]),
            }
    return stats


def _summary_text(spec: Spec, result: SweepResult) -> str:
    stats = _cell_stats(result)
    varying, fixed = _varying(spec, result.cells)
    first = result.cells[0].config

    def ci(value: tuple[float, float | None], digits: int = 2) -> str:
        mean, half = value
        if half is None:
            return f"{mean:.{digits}f} | n/a"
        return f"{mean:.{digits}f} | [{mean - half:.{digits}f}, {mean + half:.{digits}f}]"

    lines = [
        f"# Sweep: {len(result.cells)} cells x {spec.seeds} seeds x {spec.epochs} epochs",
        "",
    ]
    if fixed:
        lines += ["Fixed: " + ", ".join(f"{k} = {_text(_value(first, k))}" for k in fixed), ""]
    late = min(spec.late_epochs, spec.epochs)
    lines += [
        f"Path lengths in m: the late mean is each seed's mean over its last {late} epochs, "
        "the final one its last epoch's; collisions are the epochs per seed that ended in "
        "one. Each is the mean over the seeds with its 95 % confidence interval, "
        "Student's t: mean +- t(0.975, n - 1) s / sqrt(n), s the seeds' sample standard "
        "deviation, n the seeds (n/a with one seed).",
        "",
    ]
    head = [
        "cell",
        *varying,
        "late mean path (m)",
        "95 % CI",
        "final path (m)",
        "95 % CI",
        "collisions",
        "95 % CI",
    ]
    lines += ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for cell in result.cells:
        keys = [_text(_value(cell.config, k)) for k in varying]
        if cell.folder in stats:
            s = stats[cell.folder]
            values = [ci(s["late"]), ci(s["final"]), ci(s["collisions"], 1)]
        else:
            state = "failed" if cell.folder in result.failures else "not run"
            values = [f"{state} | "] * 3
        lines.append("| " + " | ".join([cell.folder, *keys, *values]) + " |")
    return "\n".join(lines) + "\n"


#: Unit words of the configuration's field documentation, as ``sweep.png`` writes them.
_UNITS = {"cm": "cm", "mm": "mm", "m": "m", "deg": "deg", "degrees": "deg", "rad": "rad",
          "radians": "rad", "px": "px", "pixels": "px", "seconds": "s"}  # fmt: skip
_UNIT_RE = re.compile(r"(?:\bin |, |\()(" + "|".join(_UNITS) + r")\b")


def field_doc(config: Any, key: str) -> str:
    """The documentation of a dotted key's field (the string after the field in its
    dataclass, as in :class:`torchnav.config.EnvConfig`); empty where there is none."""
    import ast
    import inspect

    *path, name = key.split(".")
    owner = config
    for part in path:
        owner = getattr(owner, part, None)
    if not dataclasses.is_dataclass(owner):
        return ""
    for cls in type(owner).__mro__:
        try:
            tree = ast.parse(inspect.getsource(cls))
        except (OSError, TypeError, SyntaxError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for field_node, doc in itertools.pairwise(body):
            if (
                isinstance(field_node, ast.AnnAssign)
                and isinstance(field_node.target, ast.Name)
                and field_node.target.id == name
                and isinstance(doc, ast.Expr)
                and isinstance(doc.value, ast.Constant)
                and isinstance(doc.value.value, str)
            ):
                return inspect.cleandoc(doc.value.value)
    return ""


def key_unit(config: Any, key: str) -> str:
    """A dotted key's unit: from the field's name (``turn_deg``: deg, ``step_cm``: cm),
    else the first unit its documentation names ("in degrees", ", cm", "(px)"); empty
    where neither names one."""
    suffix = key.rsplit(".", 1)[-1].rsplit("_", 1)[-1]
    if "_" in key.rsplit(".", 1)[-1] and suffix in _UNITS:
        return _UNITS[suffix]
    found = _UNIT_RE.search(field_doc(config, key))
    return _UNITS[found.group(1)] if found else ""


def sweep_figure(spec: Spec, result: SweepResult) -> Any:
    """``sweep.png``'s figure (``docs/sweeps.md``): the late-epoch mean path length against
    :func:`plot_key`, one series per combination of the other varying keys, with 95 %
    t-intervals clipped at 0 m; the axis names the key's unit (:func:`key_unit`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stats = _cell_stats(result)
    done = [c for c in result.cells if c.folder in stats]
    x_key = plot_key(spec, result.cells)
    varying, fixed = _varying(spec, result.cells)
    others = [k for k in varying if k != x_key]
    numeric = all(runs.is_real(_value(c.config, x_key)) for c in result.cells)
    labels = _unique([_text(_value(c.config, x_key)) for c in result.cells])
    series: dict[tuple[str, ...], list[tuple[float, float, float | None]]] = {}
    for cell in done:
        group = tuple(f"{k}={_text(_value(cell.config, k))}" for k in others)
        x = _value(cell.config, x_key)
        x = float(x) if numeric else labels.index(_text(x))
        series.setdefault(group, []).append((x, *stats[cell.folder]["late"]))
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    width = 0.0 if numeric else min(0.6 / max(len(series), 1), 0.2)
    intervals = False
    for i, (group, points) in enumerate(series.items()):
        points.sort()
        xs = [x + (i - (len(series) - 1) / 2) * width for x, _, _ in points]
        ys = [mean for _, mean, _ in points]
        halves = [0.0 if half is None else half for _, _, half in points]
        intervals |= any(half is not None for _, _, half in points)
        below = [min(half, mean) for half, mean in zip(halves, ys, strict=True)]  # >= 0 m
        style = "-" if numeric else "none"
        label = ", ".join(group) or None
        ax.errorbar(xs, ys, yerr=[below, halves], marker="o", capsize=3, ls=style, label=label)
    if not numeric:
        ax.set_xticks(range(len(labels)), labels)
        ax.set_xlim(-0.5, len(labels) - 0.5)
    unit = key_unit(result.cells[0].config, x_key)
    ax.set_xlabel(f"{x_key} ({unit})" if unit else x_key)
    late = min(spec.late_epochs, spec.epochs)
    ax.set_ylabel(f"path length (m), mean of the last {late} epochs")
    ax.set_ylim(bottom=0.0)
    title = f"{spec.seeds} seeds, mean" + (" and 95 % CI (t)" if intervals else "")
    if fixed:
        first = result.cells[0].config
        title += "; " + ", ".join(f"{k} = {_text(_value(first, k))}" for k in fixed)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    if others:
        ax.legend(fontsize=7, ncol=1 if len(series) <= 8 else 2)
    fig.tight_layout()
    return fig


def _figure_png(spec: Spec, result: SweepResult) -> bytes:
    import matplotlib.pyplot as plt

    from torchnav.plotting import png_bytes

    fig = sweep_figure(spec, result)
    data = png_bytes(fig)
    plt.close(fig)
    return data


def _write_reports(spec: Spec, result: SweepResult) -> None:
    out = result.out
    columns = ["cell", *spec.keys(), *CSV_COLUMNS]
    atomic_write_text(out / "sweep.csv", runs.csv_text(columns, result.rows))
    atomic_write_text(out / "summary.md", _summary_text(spec, result))
    if result.rows:
        atomic_write_bytes(out / "sweep.png", _figure_png(spec, result))
    failures = out / "failures.txt"
    if result.failures:
        text = "".join(
            f"{out / key}: {f.message}\n{f.traceback}\n" for key, f in result.failures.items()
        )
        atomic_write_text(failures, text)
    elif failures.is_file():
        failures.unlink()
