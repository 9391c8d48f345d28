"""Configuration: the template models' parameter objects, the task, and their TOML round trip.

The stereo and flow template models are configured by ``layers``' own parameter objects,
:class:`layers.StereoParams` and :class:`layers.FlowParams` (declared there once, with
units and Table 1's defaults; ``StereoConfig`` and ``FlowConfig`` are the same classes under
their former names); the camera by :class:`torchnav.camera.Camera`; the navigation task by
:class:`EnvConfig`. Learning has its own dataclass beside the learner
(``training.qlearning.QLearningConfig``). :func:`to_dict` / :func:`from_dict` convert any
of them (nested too) to plain dictionaries, :func:`save_toml` / :func:`load_toml` to files.
A bad value is a :class:`ConfigError` naming its dotted key, e.g.
``flow.segmentation.eta: expected a finite positive number, got -1``.

``config.toml`` files of earlier versions, whose ``[stereo]``/``[flow]`` sections held
``sigma_x``/``sigma_y``/``eta`` at the top, ``neighbours`` and banks as ``[low, high,
count]`` lists (the speed bank's count per sign), load unchanged: :func:`from_dict` converts
them (:func:`upgrade_params`).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

from layers.checks import ConfigError
from layers.params import FlowParams, StereoParams
from torchnav.camera import Camera
from torchnav.images import ImageParams
from torchnav.io import atomic_write_text
from torchnav.perturb import PerturbConfig
from torchnav.rig import DIRECTIONS_DEG

__all__ = [
    "RUN_ONLY_KEYS", "ConfigError", "EnvConfig", "FlowConfig", "PerturbConfig", "SensingConfig",
    "StereoConfig", "apply_overrides", "from_dict", "load_toml", "read_config", "save_toml",
    "set_keys", "to_dict", "upgrade_params"
]  # fmt: skip

T = TypeVar("T")

#: The former names of the template models' parameter objects.
StereoConfig = StereoParams
FlowConfig = FlowParams


def _positive(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{name}: expected a finite number, got {value!r}")
    if value <= 0:
        raise ConfigError(f"{name}: expected a positive number, got {value!r}")


#: Spacing of each bank field of the parameter objects (for :func:`upgrade_params`).
_BANK_SPACING = {
    "distance_bank": "log",
    "yaw_bank_deg": "linear",
    "reciprocal_depth_bank": "log",
    "speed_bank": "signed_log",
}


def upgrade_params(cls: type, data: dict[str, Any]) -> dict[str, Any]:
    """A ``[stereo]`` or ``[flow]`` table of an earlier ``config.toml`` in today's form.

    Moves ``sigma_x``/``sigma_y``/``eta`` into ``segmentation``, renames ``neighbours`` to
    ``neighbors`` and turns ``[low, high, count]`` bank lists into :class:`layers.Bank`
    tables (``speed_bank``'s count was per sign: it is doubled). Today's tables pass
    unchanged.

    Example:
        >>> new = upgrade_params(StereoParams, {"eta": 0.5, "distance_bank": [1.0, 100.0, 99]})
        >>> new["segmentation"], new["distance_bank"]["spacing"]
        ({'eta': 0.5}, 'log')
    """
    if cls not in (StereoParams, FlowParams):
        return data
    out = dict(data)
    seg = {k: out.pop(k) for k in ("sigma_x", "sigma_y", "eta") if k in out}
    if "neighbours" in out:
        out["neighbors"] = out.pop("neighbours")
    for name, spacing in _BANK_SPACING.items():
        value = out.get(name)
        if isinstance(value, list) and len(value) == 3:
            low, high, count = value
            if spacing == "signed_log" and isinstance(count, int):
                count *= 2
            out[name] = {"low": low, "high": high, "count": count, "spacing": spacing}
    if seg:
        out["segmentation"] = {**seg, **out.get("segmentation", {})}
    return out


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The navigation task of ``docs/model.md`` §5."""

    step_cm: float = 2.0
    """Length of the forward action in cm (the Discussion's 2 cm/frame)."""
    turn_deg: float = 30.0
    """Magnitude of the clockwise / counter-clockwise actions in degrees."""
    mounted_camera: bool = False
    """If true a turn swings the nodal point on an arm of ``FlowConfig.offset`` cm (eq. 3
    exact); by default a turn leaves the nodal point in place."""
    clearance: float = 2.0
    """Minimum distance of a start pose from every wall, cm."""
    max_steps: int = 10_000
    """Steps per epoch before truncation."""
    collision_reward: float = -100.0
    """Reward of a step that touches or crosses a wall."""
    turn_reward: float = -5.0
    """Reward of a rotation (added to the collision reward if both happen)."""
    bin_edges: tuple[float, float, float] = (10.0, 20.0, 40.0)
    """Upper edges of the distance bins ``(0, 10]``, ``(10, 20]``, ``(20, 40]`` (and beyond)."""
    directions_deg: tuple[float, float, float] = DIRECTIONS_DEG
    """Visual directions ``beta``, positive to the camera's right (``d1, d2, d3``; the
    paper's ``(60, 0, -60)``, :data:`torchnav.rig.DIRECTIONS_DEG`)."""

    def __post_init__(self) -> None:
        _positive("step_cm", self.step_cm)
        _positive("turn_deg", self.turn_deg)
        if self.clearance < 0:
            raise ConfigError(f"clearance: expected >= 0 cm, got {self.clearance}")
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int):
            raise ConfigError(f"max_steps: expected a positive integer, got {self.max_steps!r}")
        if self.max_steps < 1:
            raise ConfigError(f"max_steps: expected a positive integer, got {self.max_steps}")
        if len(self.bin_edges) != 3 or list(self.bin_edges) != sorted(self.bin_edges):
            raise ConfigError(f"bin_edges: expected 3 increasing edges, got {self.bin_edges}")
        if len(self.directions_deg) != 3:
            raise ConfigError(f"directions_deg: expected 3 directions, got {self.directions_deg}")


def to_dict(config: Any) -> dict[str, Any]:
    """A (nested) dataclass as a plain dictionary of TOML-friendly values (tuples as lists)."""

    def convert(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: convert(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple | list):
            return [convert(v) for v in value]
        return value

    out = convert(config)
    assert isinstance(out, dict)
    return out


def from_dict(cls: type[T], data: dict[str, Any], key: str = "") -> T:
    """Build dataclass ``cls`` from :func:`to_dict`'s output; unknown keys are errors.

    Args:
        cls: The dataclass.
        data: Its fields, nested dataclasses as tables.
        key: The dotted key of ``data`` in the whole configuration (for error messages).

    Raises:
        ConfigError: a key ``cls`` does not have, a value of the wrong type, or one its
            validation refuses; the message starts with the offending dotted key.

    >>> from_dict(EnvConfig, to_dict(EnvConfig(step_cm=10.0))).step_cm
    10.0
    >>> from_dict(FlowParams, {"segmentation": {"eta": -1}}, "flow")
    Traceback (most recent call last):
    ...
    layers.checks.ConfigError: flow.segmentation.eta: expected a finite positive number, got -1
    """
    where = f"{key}." if key else ""
    if not isinstance(data, dict):
        raise ConfigError(f"{key or cls.__name__}: expected a table, got {type(data).__name__}")
    data = upgrade_params(cls, data)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(f"{where}{unknown[0]}: unknown key; expected one of {names}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        hint = hints[name]
        origin = typing.get_origin(hint)
        if dataclasses.is_dataclass(hint):
            kwargs[name] = from_dict(hint, value, f"{where}{name}")  # type: ignore[arg-type]
        elif origin is tuple and isinstance(value, list):
            kwargs[name] = tuple(value)
        elif origin in (typing.Union, types.UnionType) and isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError as err:
        text = str(err)
        raise ConfigError(f"{where}{text}" if key else text) from None
    except (TypeError, ValueError) as err:
        text = str(err)
        if key and text.partition(":")[0] in names:  # "alpha: ..." of "learning"
            raise ConfigError(f"{key}.{text}") from None
        raise ConfigError(f"{key or cls.__name__}: {text}") from None


def save_toml(config: Any, path: str | Path) -> None:
    """Write a dataclass configuration to a TOML file (written whole, then renamed)."""
    atomic_write_text(path, tomli_w.dumps(to_dict(config)))


def load_toml(cls: type[T], path: str | Path) -> T:
    """Read a dataclass configuration written by :func:`save_toml`."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as err:
        raise ConfigError(f"config: cannot read {path}: {err.strerror}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config: {path} is not valid TOML: {err}") from None
    return from_dict(cls, data)


def _parse_value(key: str, text: str) -> Any:
    """A ``--set`` value: a TOML value (``20``, ``0.5``, ``true``, ``"x"``, ``[1, 2]``), or
    the text itself where it is not one (``simple``, ``runs/a.toml``)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


#: How a ``--set`` error names the type a key expects.
_KINDS = {float: "a number", int: "an integer", bool: "true or false", str: "text", list: "a list"}


def apply_overrides(config: T, assignments: Sequence[str]) -> T:
    """``config`` with dotted-key assignments ``KEY=VALUE`` applied (``--set``).

    Args:
        config: A (nested) dataclass configuration.
        assignments: ``"env.turn_deg=20"``, ``"flow.segmentation.eta=0.5"``, ...; values
            are TOML values, or plain text for strings.

    Returns:
        A new configuration of ``config``'s class, validated as a whole.

    Raises:
        ConfigError: a malformed assignment, or what :func:`set_keys` raises.

    Example:
        >>> apply_overrides(EnvConfig(), ["turn_deg=20", "mounted_camera=true"]).turn_deg
        20.0
        >>> apply_overrides(EnvConfig(), ["turn=20"])
        Traceback (most recent call last):
        ...
        layers.checks.ConfigError: turn: unknown key; expected one of [...]
    """
    values: list[tuple[str, Any, str]] = []
    for item in assignments:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or any(not part for part in key.split(".")):
            raise ConfigError(f"--set: expected KEY=VALUE with a dotted KEY, got {item!r}")
        values.append((key, _parse_value(key, text.strip()), text.strip()))
    return _assign(config, values)


def set_keys(config: T, values: Mapping[str, Any]) -> T:
    """``config`` with dotted keys set to typed values (a sweep's grid cell).

    Args:
        config: A (nested) dataclass configuration.
        values: ``{"env.turn_deg": 20.0, "sensor": "stereo", ...}``; an integer is taken for
            a number field, a list for a tuple field.

    Returns:
        A new configuration of ``config``'s class, validated as a whole.

    Raises:
        ConfigError: an unknown key (the message lists the valid ones at that level), a table
            given a value (or the reverse), a value of the wrong type, or one its field
            refuses; the message starts with the dotted key.

    Example:
        >>> set_keys(EnvConfig(), {"turn_deg": 20, "bin_edges": [5, 10, 40]}).bin_edges
        (5, 10, 40)
        >>> set_keys(EnvConfig(), {"turn_deg": "20"})
        Traceback (most recent call last):
        ...
        layers.checks.ConfigError: turn_deg: expected a number like 30.0, got "20"
    """
    return _assign(config, [(key, value, _toml_value(value)) for key, value in values.items()])


def _toml_value(value: Any) -> str:
    """``value`` as written in TOML, on one line (for error messages)."""
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    try:
        return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()
    except TypeError:
        return repr(value)


def _assign(config: T, values: Sequence[tuple[str, Any, str]]) -> T:
    """``config`` with each ``(dotted key, value, value as given)`` set, then validated."""
    data = to_dict(config)
    for key, value, given in values:
        *path, last = key.split(".")
        table = data
        for depth, part in enumerate(path):
            here = ".".join(path[: depth + 1])
            if part not in table:
                raise ConfigError(f"{here}: unknown key; expected one of {sorted(table)}")
            if not isinstance(table[part], dict):
                raise ConfigError(f"{here}: is a value, not a table; cannot set {key}")
            table = table[part]
        if last not in table:
            raise ConfigError(f"{key}: unknown key; expected one of {sorted(table)}")
        if isinstance(table[last], dict):
            raise ConfigError(f"{key}: is a table; set one of its keys {sorted(table[last])}")
        old = table[last]
        if isinstance(old, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        kind = type(old)
        wrong_kind = old is not None and not isinstance(value, kind)
        if wrong_kind or isinstance(value, bool) != (kind is bool):
            what = _KINDS.get(kind, kind.__name__)
            raise ConfigError(f"{key}: expected {what} like {_toml_value(old)}, got {given}")
        table[last] = value
    return from_dict(type(config), data)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SensingConfig:
    """The sections of a configuration that sensing reads: the task, the camera, the two
    template models, the perturbations and the image sensors' parameters.

    The environment takes it; a training run's configuration (``training.runs.RunConfig``)
    extends it with its learning (:data:`RUN_ONLY_KEYS`). Its sections are keyword-only,
    so an extending configuration keeps its own fields first.

    Raises:
        ConfigError: ``perturb.height_error_cm`` that puts the camera at or below the floor.
    """

    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    """The task (actions, rewards, step limit, bins, visual directions)."""
    camera: Camera = dataclasses.field(default_factory=Camera)
    """The camera (Table 1)."""
    stereo: StereoParams = dataclasses.field(default_factory=StereoParams)
    """Stereo template models."""
    flow: FlowParams = dataclasses.field(default_factory=FlowParams)
    """Flow template models."""
    perturb: PerturbConfig = dataclasses.field(default_factory=PerturbConfig)
    """Perturbations between the simulator and the templates (none by default)."""
    images: ImageParams = dataclasses.field(default_factory=ImageParams)
    """How the image sensors render and measure (``stereo-image``, ``flow-image``,
    ``fused-image`` only)."""

    def __post_init__(self) -> None:
        self.perturb.check_camera(self.camera)

    @property
    def sensing(self) -> SensingConfig:
        """These sections alone, as a :class:`SensingConfig` (itself for one; a run's
        configuration drops its learning)."""
        if type(self) is SensingConfig:
            return self
        return SensingConfig(**{f.name: getattr(self, f.name) for f in _SENSING_FIELDS})


_SENSING_FIELDS = dataclasses.fields(SensingConfig)


#: Top-level keys of a training run's ``config.toml`` that belong to the run, not to
#: sensing: a file given to ``estimate`` or ``render`` may hold them, and they are ignored.
RUN_ONLY_KEYS: tuple[str, ...] = (
    "scene", "sensor", "epochs", "seeds", "seed", "checkpoint_every", "q_image_every",
    "learner", "learning", "dqn",
)  # fmt: skip


def read_config(
    cls: type[T],
    path: str | Path | None = None,
    assignments: Sequence[str] = (),
    *,
    ignore: Sequence[str] = (),
) -> T:
    """A configuration of ``cls`` from a TOML file (``--config``) and ``--set`` assignments.

    Args:
        cls: The configuration's dataclass (:class:`SensingConfig`, a run's configuration).
        path: A file in the format of a run's ``config.toml`` (:func:`to_dict` of ``cls``;
            keys it does not give keep their defaults), or ``None`` for the defaults.
        assignments: ``KEY=VALUE`` items with dotted keys (:func:`apply_overrides`), applied
            after the file, in order.
        ignore: Top-level keys the file may hold that ``cls`` does not use, passed over
            (:data:`RUN_ONLY_KEYS` for :class:`SensingConfig`).

    Returns:
        The configuration, validated as a whole.

    Raises:
        ConfigError: an unreadable or invalid file (the message names ``--config`` and the
            path), an unknown key, a value of the wrong type or out of range (the message
            starts with the dotted key and says what was expected).

    Example:
        >>> cfg = read_config(SensingConfig, None, ["perturb.flow_sigma_px=0.2"])
        >>> cfg.perturb.flow_sigma_px, cfg.camera.width
        (0.2, 50)
        >>> read_config(SensingConfig, None, ["perturb.dropout=2"])
        Traceback (most recent call last):
        ...
        layers.checks.ConfigError: perturb.dropout: expected a value in [0, 1), got 2.0
    """
    data: dict[str, Any] = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text())
        except OSError as err:
            raise ConfigError(f"--config: cannot read {path}: {err.strerror}") from None
        except UnicodeDecodeError:
            raise ConfigError(f"--config: {path} is not a UTF-8 text file") from None
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"--config: {path} is not valid TOML: {err}") from None
        for key in ignore:
            data.pop(key, None)
    try:
        config = from_dict(cls, data)
    except ConfigError as err:
        if path is None:
            raise
        raise ConfigError(f"{err} (in --config {path})") from None
    return apply_overrides(config, assignments) if assignments else config
