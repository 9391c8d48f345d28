"""Tabular training runs: outputs, determinism, batch independence, checkpoints, resume."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchnav.cli import main
from training.qlearning import TrainConfig, train
from training.runs import METRICS_COLUMNS, POLICY_COLUMNS, RunError, load_run_config, read_metrics

TINY = {"scene": "simple", "sensor": "gt", "epochs": 6}


def _rows(path: Path) -> list[dict]:
    return read_metrics(path / "metrics.csv")


def test_train_smoke_outputs(tmp_path):
    cfg = TrainConfig(**TINY, seeds=2, seed=3)
    result = train(cfg, tmp_path / "run", progress=False)
    out = tmp_path / "run"
    with open(out / "metrics.csv") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames or ()) == METRICS_COLUMNS
        rows = list(reader)
    assert len(rows) == 12
    assert sorted({int(r["seed"]) for r in rows}) == [3, 4]
    assert sorted(int(r["epoch"]) for r in rows if r["seed"] == "3") == list(range(6))
    for r in rows:  # the odometer counts whole 2 cm steps, never more than the steps taken
        assert float(r["path_length_cm"]) <= 2 * int(r["steps"]) + 1e-9
        assert float(r["path_length_cm"]) / 2 == pytest.approx(
            round(float(r["path_length_cm"]) / 2)
        )
        assert r["collided"] in ("0", "1")
    with open(out / "policy.csv") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames or ()) == POLICY_COLUMNS
        policy = list(reader)
    assert len(policy) == 54
    assert {p["action"] for p in policy} <= {"forward", "cw", "ccw"}
    assert {p["d1"] for p in policy} == {"10", "20", "40"}
    q = torch.load(out / "q_table.pt", weights_only=False)
    assert q["q"].shape == (2, 27, 3) and q["seeds"] == [3, 4]
    assert torch.equal(q["q"], result.q)
    assert load_run_config(out, (TrainConfig,)) == cfg
    events = list((out / "tb").rglob("events.out.tfevents.*"))
    assert {p.parent.name for p in events} >= {"seed_3", "seed_4"}
    assert sum(result.env_steps) == sum(int(r["steps"]) for r in rows)


def test_tensorboard_tags(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    train(TrainConfig(**TINY, seeds=1), tmp_path / "run", progress=False)
    acc = EventAccumulator(str(tmp_path / "run" / "tb" / "seed_0"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"charts/path_length_cm", "charts/steps", "charts/collided"} <= tags
    assert {"charts/sensor_error_cm", "losses/td_error"} <= tags
    assert "charts/q_table" in acc.Tags()["images"]
    values = [e.value for e in acc.Scalars("charts/path_length_cm")]
    rows = _rows(tmp_path / "run")
    assert values == pytest.approx([r["path_length_cm"] for r in rows])


def test_q_table_image_of_the_final_table(tmp_path):
    """A run shorter than ``q_image_every`` epochs still shows its learnt table: the last
    ``charts/q_table`` image is the final Q table's, at the run's epoch count."""
    import io

    from PIL import Image
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = TrainConfig(**TINY, seeds=1)
    result = train(cfg, tmp_path / "run", progress=False)
    acc = EventAccumulator(str(tmp_path / "run" / "tb" / "seed_0"))
    acc.Reload()
    images = acc.Images("charts/q_table")
    assert images[-1].step == cfg.epochs and cfg.epochs < cfg.q_image_every
    pixels = torch.tensor(list(Image.open(io.BytesIO(images[-1].encoded_image_string)).getdata()))
    assert bool(result.q.abs().sum() > 0) and bool(pixels.float().std() > 0)


def test_same_seed_identical_metrics(tmp_path):
    cfg = TrainConfig(**TINY, seeds=1, seed=11)
    train(cfg, tmp_path / "a", progress=False)
    train(cfg, tmp_path / "b", progress=False)
    assert (tmp_path / "a" / "metrics.csv").read_bytes() == (
        tmp_path / "b" / "metrics.csv"
    ).read_bytes()
    other = TrainConfig(**TINY, seeds=1, seed=12)
    train(other, tmp_path / "c", progress=False)
    assert (tmp_path / "a" / "metrics.csv").read_bytes() != (
        tmp_path / "c" / "metrics.csv"
    ).read_bytes()


@pytest.mark.parametrize("sensor", ["gt", "stereo"])
def test_seed_alone_equals_among_others(tmp_path, sensor):
    epochs = 6 if sensor == "gt" else 3
    many = train(
        TrainConfig("simple", sensor, epochs, seeds=3, seed=5), tmp_path / "m", progress=False
    )
    alone = train(
        TrainConfig("simple", sensor, epochs, seeds=1, seed=6), tmp_path / "s", progress=False
    )
    assert [r for r in many.metrics if r["seed"] == 6] == alone.metrics
    assert torch.equal(many.q[1], alone.q[0])


class _Crash(Exception):
    pass


def test_resume_after_crash_equals_uninterrupted(tmp_path):
    cfg = TrainConfig(**{**TINY, "epochs": 12}, seeds=2, checkpoint_every=150)
    full = train(cfg, tmp_path / "full", progress=False)

    def crash(step: int) -> None:
        if step >= 300:
            raise _Crash

    with pytest.raises(_Crash):
        train(cfg, tmp_path / "cut", progress=False, on_checkpoint=crash)
    partial = _rows(tmp_path / "cut")
    assert 0 < len(partial) < len(full.metrics)
    resumed = train(cfg, tmp_path / "cut", resume=True, progress=False)
    assert resumed.metrics == full.metrics
    assert (tmp_path / "cut" / "metrics.csv").read_bytes() == (
        tmp_path / "full" / "metrics.csv"
    ).read_bytes()
    assert torch.equal(resumed.q, full.q)


def test_kill9_then_resume_equals_uninterrupted(tmp_path):
    """SIGKILL a real ``torchnav train`` process mid-run, ``--resume`` it, compare."""
    args = ["train", "--scene", "simple", "--sensor", "gt", "--epochs", "14", "--seeds", "2"]
    args += ["--checkpoint-every", "100", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "full")]) == 0
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torchnav.cli", *args, "--out", str(tmp_path / "cut")]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckpt = tmp_path / "cut" / "checkpoint.pt"
    deadline = time.time() + 120
    first = None
    while time.time() < deadline and proc.poll() is None:
        if ckpt.exists():
            stamp = ckpt.stat().st_mtime_ns
            first = first or stamp
            if stamp != first:  # at least the second checkpoint is on disk: kill now
                break
        time.sleep(0.01)
    assert proc.poll() is None, "the run finished before it could be killed; raise --epochs"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_rows = _rows(tmp_path / "cut")
    assert len(killed_rows) < 28
    assert main([*args, "--out", str(tmp_path / "cut"), "--resume"]) == 0
    assert not list((tmp_path / "cut").glob(".*.tmp"))  # a temp file left by the kill is gone
    assert (tmp_path / "cut" / "metrics.csv").read_bytes() == (
        tmp_path / "full" / "metrics.csv"
    ).read_bytes()


def test_run_errors(tmp_path):
    cfg = TrainConfig(**TINY)
    with pytest.raises(RunError, match="nothing to resume"):
        train(cfg, tmp_path / "none", resume=True, progress=False)
    assert not (tmp_path / "none").exists()
    with pytest.raises(RunError, match="does not exist"):
        train(cfg, tmp_path / "no" / "such", progress=False)
    train(TrainConfig(**{**TINY, "epochs": 2}), tmp_path / "run", progress=False)
    with pytest.raises(RunError, match="already holds a run"):
        train(cfg, tmp_path / "run", progress=False)
    with pytest.raises(RunError, match=r"sensor: the run in .* has 'gt', given 'stereo'"):
        train(
            TrainConfig(**{**TINY, "sensor": "stereo"}),
            tmp_path / "run",
            resume=True,
            progress=False,
        )
    (tmp_path / "run" / "checkpoint.pt").write_bytes(b"\x80\x02 truncated")
    with pytest.raises(RunError, match="truncated or corrupt"):
        train(TrainConfig(**{**TINY, "epochs": 2}), tmp_path / "run", resume=True, progress=False)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"epochs": 0}, "epochs"),
        ({"seeds": 0}, "seeds"),
        ({"seed": -1}, "seed"),
        ({"sensor": "lidar"}, "sensor"),
    ],
)
def test_config_exceptions(kwargs, match):
    with pytest.raises(RunError, match=match):
        TrainConfig(**kwargs)
