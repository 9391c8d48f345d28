"""The tabular learner's training run and the run folder's files, under their older names.

:func:`train` and :class:`TrainConfig` live in :mod:`training.qlearning` with the learner,
the rest in :mod:`training.runs`; this module keeps ``from training.experiments import ...``
working for them.
"""

from __future__ import annotations

from training.qlearning import TrainConfig, train
from training.runs import (
    METRICS_COLUMNS,
    POLICY_COLUMNS,
    RunConfig,
    RunError,
    TrainResult,
    check_run_folder,
    read_metrics,
)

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
