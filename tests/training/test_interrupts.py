"""SIGINT and SIGTERM: ``torchnav train`` checkpoints and resumes losing nothing;
``torchnav reproduce`` and ``torchnav sweep`` (both backends) stop their workers, keep what
finished and resume the rest.

Real processes get real signals. Every wait is bounded (``DEADLINE_S``), none is asserted.
"""

from __future__ import annotations

import csv
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchnav.cli import main
from training.qlearning import TrainConfig, train
from training.runs import CHECKPOINT, Experiment, load_checkpoint, read_metrics, run_experiment
from training.sweep import load_spec

DEADLINE_S = 180.0
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


@pytest.fixture(autouse=True)
def _one_thread():
    """The runs in this process use one torch thread, as those it starts."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _wait(condition, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not condition():
        assert proc.poll() is None, f"the process ended before {what}: {proc.communicate()}"
        assert time.monotonic() < deadline, f"no {what} within {DEADLINE_S} s"
        time.sleep(0.02)


def _cli(*argv: str, **kwargs) -> subprocess.Popen:
    """``torchnav ARGV`` at a lower priority than the test, which thus sees its progress in
    time to signal it while it trains."""
    cmd = ["nice", "-n", "5", sys.executable, "-m", "torchnav.cli", *argv]
    return subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kwargs)


@pytest.mark.slow
@pytest.mark.parametrize(
    "learner,sensor,epochs,signum",
    [("tabular", "gt", 30, signal.SIGINT), ("dqn", "stereo", 12, signal.SIGTERM)],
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


@pytest.mark.slow
def test_reproduce_stops_its_workers_on_ctrl_c(tmp_path):
    """Ctrl-C reaches the whole process group, as in a terminal."""
    psutil = pytest.importorskip("psutil")
    out, epochs = tmp_path / "res", 30
    out.mkdir()
    # A finished experiment, as a worker leaves it: the run reuses it and must keep it.
    finished = out / "complex_gt"
    run_experiment(Experiment(train, TrainConfig("complex", "gt", epochs, seeds=1), finished))
    kept = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in finished.rglob("*") if p.is_file()}
    argv = ["reproduce", "--out", str(out), f"--epochs={epochs}", "--seeds=1", "--quiet"]
    proc = _cli(*argv, start_new_session=True)

    def training() -> list[Path]:
        return [d for d in out.iterdir() if (d / "tb").exists() and not (d / "run.json").exists()]

    _wait(lambda: len(training()) >= 2, proc, "two experiments training")
    children = psutil.Process(proc.pid).children(recursive=True)
    workers = [c.pid for c in children if "spawn_main" in " ".join(c.cmdline())]
    assert len(workers) >= 2
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=DEADLINE_S)
    assert proc.returncode == 130, err
    text = err.decode()
    assert "Traceback" not in text, text
    lines = text.splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("torchnav: interrupted by SIGINT")
    assert lines[0].endswith("resume with torchnav " + " ".join(argv))
    alive = [pid for pid in workers if psutil.pid_exists(pid)]
    assert [p for p in alive if psutil.Process(p).status() != psutil.STATUS_ZOMBIE] == []
    assert {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in kept} == kept
    interrupted = [d for d in out.iterdir() if d.is_dir() and not (d / "run.json").exists()]
    checkpointed = [d for d in interrupted if (d / CHECKPOINT).exists()]
    assert checkpointed, [d.name for d in interrupted]
    for folder in checkpointed:
        state = load_checkpoint(folder / CHECKPOINT, "tabular", ("rows",))
        assert len(state["rows"]) < epochs
        assert read_metrics(folder / "metrics.csv") == sorted(
            state["rows"], key=lambda r: (r["seed"], r["epoch"])
        )
    # An interrupted experiment continues from its checkpoint to the uninterrupted result.
    folder = min(checkpointed, key=lambda d: epochs - len(read_metrics(d / "metrics.csv")))
    scene, sensor = folder.name.split("_")
    config = TrainConfig(scene, sensor, epochs, seeds=1)
    run_experiment(Experiment(train, config, folder))
    train(config, tmp_path / "fresh", progress=False)
    assert (folder / "metrics.csv").read_bytes() == (
        tmp_path / "fresh" / "metrics.csv"
    ).read_bytes()


@pytest.mark.slow
def test_reproduce_with_a_killed_worker_leaves_nothing_to_clean_up(tmp_path):
    """A worker killed outright (SIGKILL: no handler, no exit code of its own) holds no
    named semaphore, so the resource tracker has nothing to report at the run's end."""
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "res"
    proc = _cli("reproduce", "--out", str(out), "--epochs=30", "--seeds=1", "--quiet",
                start_new_session=True)  # fmt: skip

    def training() -> list[Path]:
        rows = [d / "metrics.csv" for d in out.iterdir()] if out.exists() else []
        return [m for m in rows if m.exists() and len(read_metrics(m)) >= 1]

    _wait(lambda: len(training()) >= 2, proc, "two experiments past their first epoch")
    children = psutil.Process(proc.pid).children(recursive=True)
    workers = [c for c in children if "spawn_main" in " ".join(c.cmdline())]
    assert workers
    workers[0].kill()
    workers[0].wait(DEADLINE_S)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=DEADLINE_S)
    assert proc.returncode == 130, err
    assert "leaked" not in err.decode() and "Traceback" not in err.decode(), err.decode()


# ---------------------------------------------------------------------------- sweeps
def _sweep_spec(tmp_path: Path) -> Path:
    spec = tmp_path / "spec.toml"
    spec.write_text('epochs = 25\nseeds = 1\n[grid]\n"env.turn_deg" = [20.0, 25.0, 30.0]\n')
    return spec


def _files_of(folders: list[Path]) -> dict[Path, tuple[bytes, int]]:
    return {p: (p.read_bytes(), p.stat().st_mtime_ns) for d in folders for p in d.rglob("*")
            if p.is_file()}  # fmt: skip


def _terminated(proc: subprocess.Popen) -> str:
    """SIGTERM to ``proc``; its one line on stderr once it has exited with 128 + SIGTERM."""
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=DEADLINE_S)
    assert proc.returncode == 128 + signal.SIGTERM, err
    lines = err.decode().splitlines()
    assert len(lines) == 1 and "interrupted by SIGTERM" in lines[0], lines
    return lines[0]


@pytest.mark.slow
def test_killed_sweep_driver_loses_no_finished_cell(tmp_path):
    """SIGTERM to the driver of a local sweep: the finished cell stays as it was, the
    running one checkpoints, and the command it prints finishes the sweep."""
    spec, out = _sweep_spec(tmp_path), tmp_path / "sw"
    proc = _cli("sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet")

    def finished() -> list[Path]:
        return [d for d in out.glob("env.*") if (d / "run.json").exists()]

    def training() -> list[Path]:
        return [d for d in out.glob("env.*") if (d / "tb").exists() and d not in finished()]

    _wait(lambda: finished() and training(), proc, "one cell finished and one training")
    done = finished()
    kept = _files_of(done)
    line = _terminated(proc)
    (cut,) = [d for d in out.glob("env.*") if (d / CHECKPOINT).exists() and d not in done]
    assert len(read_metrics(cut / "metrics.csv")) < 25
    command = shlex.split(line.split("resume with ", 1)[1])
    assert command[:3] == ["torchnav", "sweep", str(spec)] and "--workers=1" in command
    assert main(command[1:]) == 0
    assert _files_of(done) == kept
    assert len(list(csv.DictReader((out / "sweep.csv").open()))) == 3
    config = next(c.config for c in load_spec(spec).cells() if out / c.folder == cut)
    train(config, tmp_path / "fresh", progress=False)
    assert (cut / "metrics.csv").read_bytes() == (tmp_path / "fresh" / "metrics.csv").read_bytes()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_killed_ray_sweep_driver_loses_no_finished_cell(tmp_path):
    """SIGTERM to the driver of a Ray sweep (a local Ray of one CPU): the cell the driver
    had collected stays; its Ray is shut down; a local rerun finishes the rest."""
    pytest.importorskip("ray")
    psutil = pytest.importorskip("psutil")
    spec, out = _sweep_spec(tmp_path), tmp_path / "sw"
    proc = _cli("sweep", str(spec), "--out", str(out), "--backend", "ray", "--workers", "1",
                "--quiet")  # fmt: skip
    _wait(lambda: any(out.glob("env.*/run.json")), proc, "a finished cell")
    children = [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
    done = [d for d in out.glob("env.*") if (d / "run.json").exists()]
    kept = _files_of(done)
    assert "the others start again" in _terminated(proc)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(psutil.pid_exists(p) for p in children):
        time.sleep(0.2)
    alive = [p for p in children if psutil.pid_exists(p)]
    assert [p for p in alive if psutil.Process(p).status() != psutil.STATUS_ZOMBIE] == []
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 0
    assert _files_of(done) == kept
    assert len(list(csv.DictReader((out / "sweep.csv").open()))) == 3
