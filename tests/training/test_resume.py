"""Resuming runs: folders of the earlier checkpoint format still resume."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from training.dqn import DQNTrainConfig, train_dqn
from training.qlearning import TrainConfig, train
from training.runs import RunError, read_config

DATA = Path(__file__).parent / "data"


def _same_metrics(a: Path, b: Path) -> bool:
    return (a / "metrics.csv").read_bytes() == (b / "metrics.csv").read_bytes()


@pytest.mark.parametrize("learner", ["tabular", "dqn"])
def test_folders_of_the_earlier_format_resume(tmp_path, learner):
    """The run resumes to the metrics of an uninterrupted run of its configuration, or, if
    the configuration no longer fits, fails with one line that says what to do."""
    run = tmp_path / "old"
    shutil.copytree(DATA / "format1" / learner, run)
    try:
        config = read_config(run, (TrainConfig, DQNTrainConfig))
    except RunError as err:
        assert "\n" not in str(err) and "start a new run" in str(err)
        return
    assert config.learner == learner
    fit = train_dqn if isinstance(config, DQNTrainConfig) else train
    fit(config, run, resume=True, progress=False)  # type: ignore[arg-type]
    fit(config, tmp_path / "fresh", progress=False)  # type: ignore[arg-type]
    assert _same_metrics(run, tmp_path / "fresh")
