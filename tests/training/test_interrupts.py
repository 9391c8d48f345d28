"""SIGINT and SIGTERM: ``torchnav train`` checkpoints and resumes losing nothing.

Real processes get real signals. Every wait is bounded (``DEADLINE_S``), none is asserted.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time

import pytest

from torchnav.cli import main
from training.runs import read_metrics

DEADLINE_S = 180.0
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def _wait(condition, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not condition():
        assert proc.poll() is None, f"the process ended before {what}: {proc.communicate()}"
        assert time.monotonic() < deadline, f"no {what} within {DEADLINE_S} s"
        time.sleep(0.02)


def _cli(*argv: str, **kwargs) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "torchnav.cli", *argv]
    return subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kwargs)


@pytest.mark.slow
@pytest.mark.parametrize(
    "learner,sensor,epochs,signum",
    [("tabular", "gt", 20, signal.SIGINT), ("dqn", "stereo", 12, signal.SIGTERM)],
    ids=["tabular-SIGINT", "dqn-SIGTERM"],
)
def test_train_checkpoints_on_a_signal(tmp_path, learner, sensor, epochs, signum):
    """No periodic checkpoint comes before the signal: what resumes is the one it wrote."""
    args = ["train", "--learner", learner, "--sensor", sensor, "--seeds", "2", "--quiet"]
    args += ["--epochs", str(epochs), "--checkpoint-every", "10000000"]
    assert main([*args, "--out", str(tmp_path / "full")]) == 0
    cut = tmp_path / "cut"
    proc = _cli(*args, "--out", str(cut))
    _wait(lambda: (cut / "tb" / "seed_0").exists(), proc, "training started")
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=DEADLINE_S)
    assert proc.returncode == 128 + signum, err
    lines = err.decode().splitlines()
    assert len(lines) == 1, lines
    assert f"interrupted by {signal.Signals(signum).name}" in lines[0]
    full_rows = read_metrics(tmp_path / "full" / "metrics.csv")
    assert len(read_metrics(cut / "metrics.csv")) < len(full_rows)
    command = shlex.split(lines[0].split("resume with ", 1)[1])
    assert command[:2] == ["torchnav", "train"] and "--resume" in command
    assert main(command[1:]) == 0  # the command it printed
    assert (cut / "metrics.csv").read_bytes() == (tmp_path / "full" / "metrics.csv").read_bytes()
