"""The former name of :mod:`training.baselines`: its names resolve to that module's."""

from __future__ import annotations

from typing import Any

from training import baselines

__all__ = baselines.__all__


def __getattr__(name: str) -> Any:
    return getattr(baselines, name)
