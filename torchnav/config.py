"""Configuration dataclasses with the paper's defaults, and their TOML round trip.

One dataclass per concern: the camera (:class:`torchnav.camera.Camera`), the stereo and
flow template models (:class:`StereoConfig`, :class:`FlowConfig`), the environment
(:class:`EnvConfig`). Learning has its own dataclass beside the learner
(``training.qlearning.QLearningConfig``). :func:`to_dict` / :func:`from_dict` convert any
of them (nested too) to plain dictionaries, :func:`save_toml` / :func:`load_toml` to files.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

from torchnav.io import atomic_write_text

__all__ = [
    "ConfigError",
    "EnvConfig",
    "FlowConfig",
    "StereoConfig",
    "from_dict",
    "load_toml",
    "save_toml",
    "to_dict",
]

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or file is invalid."""


def _positive(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{name}: expected a finite number, got {value!r}")
    if value <= 0:
        raise ConfigError(f"{name}: expected a positive number, got {value!r}")


def _bank(name: str, bank: tuple) -> None:
    if len(bank) != 3:
        raise ConfigError(f"{name}: expected (low, high, count), got {bank!r}")
    lo, hi, n = bank
    if not (isinstance(n, int) and n >= 2) or not lo < hi:
        raise ConfigError(f"{name}: expected low < high and an integer count >= 2, got {bank!r}")


@dataclasses.dataclass(frozen=True)
class StereoConfig:
    """Stereo template models (eqs. 1, 4–8; Table 1)."""

    baseline: float = 10.0
    """Stereo baseline ``b`` in cm (eq. 1)."""
    sigma_x: float = 0.01
    """Width of the horizontal-gradient tuning (ground), eq. 5."""
    sigma_y: float = 0.1
    """Width of the vertical-gradient tuning (wall), eq. 6."""
    eta: float = 0.4
    """Segmentation threshold, eq. 7."""
    sigma_distance: float = 0.1
    """Width of the log-distance tuning, eq. 8 (natural-log units)."""
    distance_bank: tuple[float, float, int] = (1.0, 100.0, 99)
    """Log-spaced distance bank ``(low cm, high cm, count)``."""
    neighbours: int = 1
    """Read-out width: bank values on each side of the argmax in the weighted mean."""

    def __post_init__(self) -> None:
        for name in ("baseline", "sigma_x", "sigma_y", "eta", "sigma_distance"):
            _positive(name, getattr(self, name))
        _bank("distance_bank", self.distance_bank)
        if self.neighbours < 0:
            raise ConfigError(f"neighbours: expected >= 0, got {self.neighbours}")


@dataclasses.dataclass(frozen=True)
class FlowConfig:
    """Optic-flow template models (eqs. 2–3, 9–12; Table 1)."""

    offset: float = 10.0
    """Camera offset ``a`` from the rotation axis in cm (eq. 3)."""
    sigma_x: float = 0.01
    """Width of the horizontal-gradient tuning of the ``|V|`` map (ground)."""
    sigma_y: float = 0.1
    """Width of the vertical-gradient tuning of the ``|V|`` map (wall)."""
    eta: float = 0.4
    """Segmentation threshold (Table 1 gives it for disparity only; ours for flow too)."""
    sigma_yaw_deg: float = 0.573
    """Width of the yaw-rate tuning, deg/frame (0.01 rad), eq. 9."""
    yaw_bank_deg: tuple[float, float, int] = (-100.0, 100.0, 101)
    """Linear yaw-rate bank ``(low, high, count)`` in deg/frame."""
    sigma_reciprocal_depth: float = 1.0
    """Width of the ``|V|`` tuning in natural-log units, eq. 10."""
    reciprocal_depth_bank: tuple[float, float, int] = (1e-5, 1e2, 245)
    """Log-spaced ``|V|`` bank ``(low, high, count)`` in 1/frame."""
    sigma_speed: float = 0.1
    """Width of the log-speed tuning of eq. 11."""
    speed_bank: tuple[float, float, int] = (1e-2, 1e2, 90)
    """Magnitudes of the signed speed bank: ``-logspace`` reversed then ``+logspace``."""
    sigma_distance: float = 0.8325546111576977
    """Width of the flow distance tuning, ``sqrt(log 2)``, eq. 12."""
    distance_bank: tuple[float, float, int] = (1.0, 100.0, 99)
    """Log-spaced distance bank ``(low cm, high cm, count)``."""
    neighbours: int = 1
    """Read-out width: bank values on each side of the argmax in the weighted mean."""

    def __post_init__(self) -> None:
        for name in (
            "offset",
            "sigma_x",
            "sigma_y",
            "eta",
            "sigma_yaw_deg",
            "sigma_reciprocal_depth",
            "sigma_speed",
            "sigma_distance",
        ):
            _positive(name, getattr(self, name))
        for name in ("yaw_bank_deg", "reciprocal_depth_bank", "speed_bank", "distance_bank"):
            _bank(name, getattr(self, name))
        if self.neighbours < 0:
            raise ConfigError(f"neighbours: expected >= 0, got {self.neighbours}")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The navigation task of ``PAPER.md`` §4."""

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
    directions_deg: tuple[float, float, float] = (60.0, 0.0, -60.0)
    """Visual directions ``beta``, positive to the camera's right (``d1, d2, d3``)."""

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


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Build dataclass ``cls`` from :func:`to_dict`'s output; unknown keys are errors.

    >>> from_dict(EnvConfig, to_dict(EnvConfig(step_cm=10.0))).step_cm
    10.0
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{cls.__name__}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"{cls.__name__}: unknown keys {unknown}; expected some of {sorted(names)}"
        )
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        hint = hints[name]
        origin = typing.get_origin(hint)
        if dataclasses.is_dataclass(hint):
            kwargs[name] = from_dict(hint, value)  # type: ignore[arg-type]
        elif origin is tuple and isinstance(value, list):
            kwargs[name] = tuple(value)
        elif origin in (typing.Union, types.UnionType) and isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise ConfigError(f"{cls.__name__}: {err}") from None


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
