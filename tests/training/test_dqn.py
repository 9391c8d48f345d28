"""The torchrl DQN learner (training.dqn): outputs, determinism, exact resume, CLI."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import pytest
import torch

from torchnav.cli import main
from training.dqn import DQNConfig, DQNLearner, DQNTrainConfig, train_dqn
from training.qlearning import TrainConfig, train
from training.reproduce import reproduce
from training.runs import METRICS_COLUMNS, POLICY_COLUMNS, RunError, load_run_config, read_metrics

#: A tiny budget that still runs gradient updates and several checkpoints.
SMALL = DQNConfig(
    buffer_size=1000, batch_size=32, learning_starts=48, frames_per_batch=16, num_envs=1
)


def _tiny(epochs: int = 4, **dqn: object) -> DQNTrainConfig:
    cfg = dataclasses.replace(SMALL, **dqn)
    return DQNTrainConfig(scene="simple", sensor="gt", epochs=epochs, checkpoint_every=32, dqn=cfg)


class _Stop(Exception):
    pass


def _tags(folder: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags: set[str] = set()
    for f in folder.glob("events.out.tfevents.*"):
        acc = EventAccumulator(str(f))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    return tags


def test_cli_train_dqn_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "--learner", "dqn", "--scene", "simple", "--sensor", "gt"]
    argv += ["--epochs", "3", "--seed", "2", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    assert "trained DQN (state)" in capsys.readouterr().out
    with open(out / "metrics.csv") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames or ()) == METRICS_COLUMNS
        rows = list(reader)
    assert [(r["seed"], r["epoch"]) for r in rows] == [("2", "0"), ("2", "1"), ("2", "2")]
    for r in rows:  # whole 2 cm forward steps, never more than the steps taken
        assert float(r["path_length_cm"]) % 2 == 0
        assert float(r["path_length_cm"]) <= 2 * int(r["steps"])
        assert r["collided"] in ("0", "1")
    with open(out / "policy.csv") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames or ()) == POLICY_COLUMNS
        policy = list(reader)
    assert len(policy) == 27 and {p["action"] for p in policy} <= {"forward", "cw", "ccw"}
    saved = torch.load(out / "dqn.pt", weights_only=False)
    assert saved["seeds"] == [2] and saved["q_representative"].shape == (1, 27, 3)
    cfg = load_run_config(out, (DQNTrainConfig,))
    assert cfg.learner == "dqn" and cfg.dqn.input == "state" and cfg.seed == 2
    assert (out / "checkpoint.pt").exists()
    events = list((out / "tb" / "seed_2").glob("events.out.tfevents.*"))
    assert events
    assert {"charts/path_length_cm", "charts/steps", "charts/collided", "charts/epsilon"} <= _tags(
        out / "tb" / "seed_2"
    )
    # --resume of a finished run rewrites the same outputs
    before = (out / "metrics.csv").read_text()
    assert main([*argv, "--resume"]) == 0
    assert (out / "metrics.csv").read_text() == before


def test_cli_train_dqn_distances_annealed(tmp_path):
    out = tmp_path / "run"
    argv = ["train", "--learner", "dqn", "--dqn-input", "distances", "--dqn-epsilon"]
    argv += ["exploration", "--epochs", "2", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    cfg = load_run_config(out, (DQNTrainConfig,))
    assert (cfg.dqn.input, cfg.dqn.epsilon_meaning) == ("distances", "exploration")
    assert len(read_metrics(out / "metrics.csv")) == 2
    with open(out / "policy.csv") as fh:  # the network at the bins' representative distances
        assert len(list(csv.DictReader(fh))) == 27


def _trained_twice(cfg: DQNTrainConfig, tmp_path: Path):
    """Train ``cfg`` into ``a`` and ``b``; both give the same files and result."""
    a = train_dqn(cfg, tmp_path / "a", progress=False)
    b = train_dqn(cfg, tmp_path / "b", progress=False)
    assert (tmp_path / "a" / "metrics.csv").read_bytes() == (
        tmp_path / "b" / "metrics.csv"
    ).read_bytes()
    assert torch.equal(a.q, b.q) and a.env_steps == b.env_steps
    return a


def test_same_seed_identical_and_td_loss_logged(tmp_path):
    cfg = _tiny()
    a = _trained_twice(cfg, tmp_path)
    assert a.env_steps[0] >= sum(r["steps"] for r in a.metrics)
    assert "losses/td_loss" in _tags(tmp_path / "a" / "tb" / "seed_0")
    other = train_dqn(dataclasses.replace(cfg, seed=1), tmp_path / "c", progress=False)
    assert [r["path_length_cm"] for r in other.metrics] != [r["path_length_cm"] for r in a.metrics]


def test_batched_robots_reproducible_and_counted_per_epoch(tmp_path):
    cfg = _tiny(epochs=6, num_envs=4)
    a = _trained_twice(cfg, tmp_path)
    # one row per robot's epoch, numbered in the order they end; 4 frames a step
    assert [r["epoch"] for r in a.metrics] == list(range(6))
    assert a.env_steps[0] % 16 == 0 and a.env_steps[0] >= sum(r["steps"] for r in a.metrics)
    for r in a.metrics:  # each a whole life: a collision or the step limit
        assert r["collided"] == 1 or r["steps"] == cfg.env.max_steps
        assert r["path_length_cm"] <= 2 * r["steps"]
    one = train_dqn(dataclasses.replace(cfg, dqn=SMALL), tmp_path / "one", progress=False)
    assert [r["epoch"] for r in one.metrics] == list(range(6))
    assert one.metrics != a.metrics


@pytest.mark.parametrize(
    "dqn",
    [
        {},
        {
            "input": "distances",
            "target_update": "hard",
            "hard_update_period": 3,
            "epsilon_meaning": "exploration",
            "epsilon_anneal_frames": 100,
            "epsilon_end": 0.9,  # greedy turning in place never collides: keep epochs short
            "num_envs": 2,
        },
    ],
    ids=["state-soft-paper", "distances-hard-annealed-2robots"],
)
def test_resume_after_interruption_is_exact(tmp_path, dqn):
    cfg = dataclasses.replace(_tiny(epochs=5, **dqn), seeds=2)
    full = train_dqn(cfg, tmp_path / "full", progress=False)
    calls = []

    def stop(frames: int) -> None:
        calls.append(frames)
        if len(calls) == 3:  # the third checkpoint, in the first seed, after updates began
            raise _Stop

    with pytest.raises(_Stop):
        train_dqn(cfg, tmp_path / "cut", progress=False, on_checkpoint=stop)
    partial = read_metrics(tmp_path / "cut" / "metrics.csv")
    assert 0 < len(partial) < len(full.metrics)
    resumed = train_dqn(cfg, tmp_path / "cut", resume=True, progress=False)
    assert (tmp_path / "cut" / "metrics.csv").read_bytes() == (
        tmp_path / "full" / "metrics.csv"
    ).read_bytes()
    assert torch.equal(resumed.q, full.q) and resumed.env_steps == full.env_steps
    a = torch.load(tmp_path / "full" / "dqn.pt", weights_only=False)["state_dicts"]
    b = torch.load(tmp_path / "cut" / "dqn.pt", weights_only=False)["state_dicts"]
    assert all(torch.equal(a[k][n], b[k][n]) for k in range(2) for n in a[k])
    with open(tmp_path / "cut" / "policy.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 54


def test_torchrl_env_reports_the_odometer():
    from torchnav.envs.torchrl_env import TorchRLNavigationEnv

    env = TorchRLNavigationEnv("simple", "gt", num_envs=2, seed=0)
    td = env.reset()
    assert td["path_length"].tolist() == [[0.0], [0.0]] and td["steps"].tolist() == [[0], [0]]
    ended = 0
    for _ in range(60):  # robot 0 always forward: its epochs end at a wall
        td["action"] = torch.tensor([0, 1])
        out, td = env.step_and_maybe_reset(td)
        if bool(out["next", "done"][0]):
            n = int(out["next", "steps"][0])
            assert float(out["next", "path_length"][0]) == 2.0 * (n - 1)  # collision excluded
            assert float(td["path_length"][0]) == 0.0 and int(td["steps"][0]) == 0
            ended += 1
        assert float(out["next", "path_length"][1]) == 0.0  # robot 1 only turns
    assert ended >= 1


def test_epsilon_meanings_and_inputs():
    paper = DQNLearner(_tiny(), 0)
    assert paper.epsilon == pytest.approx(0.3)  # the paper's 0.7 is the greedy probability
    assert paper.q_representative().shape == (27, 3)
    cfg = _tiny(epsilon_meaning="exploration", epsilon_anneal_frames=10, input="distances")
    annealed = DQNLearner(cfg, 0)
    assert annealed.epsilon == pytest.approx(1.0) and annealed.key == "distances"
    annealed.explore.step(20)
    assert annealed.epsilon == pytest.approx(0.05)
    for learner in (paper, annealed):
        learner.close()


def test_errors(tmp_path, capsys):
    with pytest.raises(RunError, match="input"):
        DQNConfig(input="pixels")
    with pytest.raises(RunError, match="frames_per_batch"):
        DQNConfig(frames_per_batch=15, num_envs=2)
    with pytest.raises(RunError, match="epsilon"):
        DQNConfig(epsilon=1.5)
    with pytest.raises(RunError, match="nothing to resume"):
        train_dqn(_tiny(), tmp_path / "none", resume=True, progress=False)
    train_dqn(_tiny(epochs=1), tmp_path / "run", progress=False)
    with pytest.raises(RunError, match="already holds a run"):
        train_dqn(_tiny(epochs=1), tmp_path / "run", progress=False)
    with pytest.raises(RunError, match=r"dqn.lr: the run in .* has 0.001, given 0.01"):
        train_dqn(_tiny(epochs=1, lr=0.01), tmp_path / "run", resume=True, progress=False)
    train(TrainConfig(epochs=1), tmp_path / "tab", progress=False)
    with pytest.raises(RunError, match="holds a 'tabular' run; expected a 'dqn' run"):
        train_dqn(_tiny(epochs=1), tmp_path / "tab", resume=True, progress=False)

    base = ["train", "--scene", "simple", "--epochs", "1", "--out", str(tmp_path / "x")]
    for argv in (
        [*base, "--dqn-input", "distances"],  # options of the DQN only
        [*base, "--dqn-epsilon", "paper"],
        [*base, "--learner", "sarsa"],
        [*base, "--learner", "dqn", "--dqn-input", "pixels"],
        [*base, "--learner", "dqn", "--resume"],
    ):
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("torchnav: error:") and err.count("\n") == 1, err
    assert not (tmp_path / "x").exists()


def test_reproduce_with_dqn(tmp_path):
    out = tmp_path / "repro"
    summary = reproduce(
        out,
        epochs=2,
        seeds=1,
        progress=False,
        jobs=2,
        experiments=(("simple", "gt"),),
        with_dqn=True,
        dqn_sensors=("gt",),
    )
    assert (out / "dqn_comparison.png").stat().st_size > 1000
    item = summary["dqn"]["experiments"]["simple/gt"]
    assert {"mean_path_last100_cm", "wall_time_s", "env_steps"} <= set(item)
    assert len(read_metrics(out / "dqn_simple_gt" / "metrics.csv")) == 2
    # The same DQN run trained alone gives the same metrics as in the worker process.
    alone = DQNTrainConfig(scene="simple", sensor="gt", epochs=2, seeds=1)
    train_dqn(alone, tmp_path / "alone", progress=False)
    assert (out / "dqn_simple_gt" / "metrics.csv").read_bytes() == (
        tmp_path / "alone" / "metrics.csv"
    ).read_bytes()


def test_torchrl_info_lines_stay_off_the_progress_bar(tmp_path):
    """torchrl logs, say, the replay buffer's first write at INFO through its own handler,
    which would break the progress bar: while training only WARNING and above get out."""
    import logging

    import torchrl  # noqa: F401  (sets up its logger)

    logger = logging.getLogger("torchrl")
    level = logger.level
    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append  # type: ignore[method-assign]
    logger.addHandler(handler)
    try:
        train_dqn(_tiny(epochs=2), tmp_path / "run", progress=False)
    finally:
        logger.removeHandler(handler)
    assert [r.getMessage() for r in records if r.levelno < logging.WARNING] == []
    assert logger.level == level
