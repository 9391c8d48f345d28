"""The run folder of training.runs: config.toml, checkpoints, resume rules, TensorBoard,
stop signals."""

from __future__ import annotations

import io
import os
import signal

import pytest
import tomli_w
import torch

from layers.checks import TorchnavError
from torchnav.config import to_dict
from training.dqn import DQNConfig, DQNTrainConfig
from training.qlearning import TrainConfig
from training.runs import (
    CHECKPOINT,
    CONFIG,
    RunError,
    StopSignals,
    TensorBoard,
    check_run_folder,
    config_from_toml_text,
    config_toml_text,
    foreign_names,
    load_checkpoint,
    load_run_config,
    resume_changes,
    save_checkpoint,
    trained_epochs,
)

BOTH = (TrainConfig, DQNTrainConfig)


@pytest.mark.parametrize(
    "config",
    [
        TrainConfig(scene="complex", sensor="stereo", epochs=7, seeds=3, seed=2),
        DQNTrainConfig(sensor="flow", epochs=4, dqn=DQNConfig(input="distances", lr=3e-4)),
    ],
    ids=["tabular", "dqn"],
)
def test_config_round_trip_records_the_learner(config):
    text = config_toml_text(config)
    import tomllib

    assert tomllib.loads(text)["learner"] == config.learner
    assert config_from_toml_text(text, BOTH) == config
    with pytest.raises(RunError, match=f"holds a '{config.learner}' run"):
        config_from_toml_text(text, tuple(c for c in BOTH if c is not type(config)))


def test_config_toml_of_earlier_versions():
    """Tabular runs recorded no learner; DQN runs recorded it among the fields."""
    tabular = TrainConfig(epochs=9, seed=4)
    assert config_from_toml_text(tomli_w.dumps(to_dict(tabular)), BOTH) == tabular
    dqn = DQNTrainConfig(epochs=2, dqn=DQNConfig(input="distances"))
    old = tomli_w.dumps({**to_dict(dqn), "learner": "dqn"})
    assert config_from_toml_text(old, BOTH) == dqn


def test_config_toml_errors_name_the_file_and_the_key():
    with pytest.raises(RunError, match=r"here\.toml: Invalid value"):
        config_from_toml_text("epochs = [", BOTH, "here.toml")
    text = config_toml_text(TrainConfig()).replace("epochs =", "epochz =")
    with pytest.raises(RunError, match=r"epochz.*start a new run"):
        config_from_toml_text(text, BOTH)
    with pytest.raises(RunError, match="holds a 'sarsa' run; expected a 'tabular' or 'dqn' run"):
        config_from_toml_text('learner = "sarsa"\n', BOTH)


def test_read_config_falls_back_to_the_checkpoint(tmp_path):
    config = TrainConfig(epochs=3, sensor="flow")
    save_checkpoint(tmp_path, config, {"x": 1}, [])
    assert not (tmp_path / CONFIG).exists()
    assert load_run_config(tmp_path, BOTH) == config
    with pytest.raises(RunError, match="nothing to resume"):
        load_run_config(tmp_path / "none", BOTH)


def test_resume_changes():
    run = DQNTrainConfig(epochs=5, checkpoint_every=100)
    more = DQNTrainConfig(epochs=8, checkpoint_every=7)
    assert resume_changes(run, more, "R") == [("epochs", 5, 8), ("checkpoint_every", 100, 7)]
    assert resume_changes(run, run, "R") == []
    with pytest.raises(
        RunError, match="epochs: the run in R has 5, given 4; it has trained them all, so it "
    ):
        resume_changes(run, DQNTrainConfig(epochs=4, checkpoint_every=100), "R")
    other = DQNTrainConfig(epochs=5, checkpoint_every=100, dqn=DQNConfig(input="distances"))
    with pytest.raises(RunError, match=r"dqn\.input: the run in R has 'state', given 'distances'"):
        resume_changes(run, other, "R")
    with pytest.raises(RunError, match="holds a 'dqn' run, not a 'tabular' run"):
        resume_changes(run, TrainConfig(epochs=5), "R")


def test_resume_changes_lower_the_target_to_no_fewer_than_trained(tmp_path):
    run = TrainConfig(epochs=10)
    rows = [{"seed": s, "epoch": e, "path_length_cm": 1.0, "steps": 2, "collided": 0}
            for s, n in ((0, 3), (1, 4)) for e in range(n)]  # fmt: skip
    save_checkpoint(tmp_path, run, {}, rows)
    assert trained_epochs(tmp_path) == 4
    assert resume_changes(run, TrainConfig(epochs=4), tmp_path) == [("epochs", 10, 4)]
    with pytest.raises(RunError, match=r"epochs: expected at least 4 \(the epochs the run in "):
        resume_changes(run, TrainConfig(epochs=3), tmp_path)
    # A checkpoint that does not record it: the count comes from metrics.csv.
    payload = torch.load(tmp_path / CHECKPOINT, weights_only=False)
    del payload["epochs_trained"]
    (tmp_path / CHECKPOINT).write_bytes(_payload(payload))
    assert trained_epochs(tmp_path) == 4
    assert trained_epochs(tmp_path / "none") is None


def test_run_error_is_a_torchnav_error_and_a_value_error():
    assert issubclass(RunError, TorchnavError) and issubclass(RunError, ValueError)


def test_check_run_folder_takes_an_empty_folder_or_a_runs_files(tmp_path):
    (tmp_path / "tb").mkdir()
    for name in (CONFIG, "scene.toml", "metrics.csv.tmp"):
        (tmp_path / name).write_text("")
    assert foreign_names(tmp_path) == []
    check_run_folder(tmp_path, resume=False)
    (tmp_path / "x.txt").write_text("")
    assert foreign_names(tmp_path) == ["x.txt"]
    with pytest.raises(RunError) as err:
        check_run_folder(tmp_path, resume=False)
    assert str(err.value) == (
        f"out: expected an empty folder or a torchnav run, got {tmp_path} holding 'x.txt'"
    )
    (tmp_path / CHECKPOINT).write_bytes(b"")
    check_run_folder(tmp_path, resume=True)  # a run being resumed may hold more


def _payload(obj: object) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


@pytest.mark.parametrize(
    "content,match",
    [
        (b"\x80\x02 truncated", "truncated or corrupt"),
        (_payload([1, 2, 3]), "not a torchnav checkpoint"),
        (_payload({"kind": "torchnav-run", "version": 99, "state": {}}), "format 99"),
        (_payload({"version": 1}), "incomplete \\(no 'a'\\)"),
        (_payload({"kind": "torchnav-dqn", "version": 1}), "holds a 'dqn' run"),
    ],
    ids=["truncated", "foreign", "newer", "incomplete", "other-learner"],
)
def test_checkpoint_errors(tmp_path, content, match):
    path = tmp_path / CHECKPOINT
    path.write_bytes(content)
    with pytest.raises(RunError, match=match) as err:
        load_checkpoint(path, "tabular", ("a",))
    assert "\n" not in str(err.value)


def test_checkpoint_round_trip_and_upgrade(tmp_path):
    config = TrainConfig(epochs=2)
    rows = [{"seed": 1, "epoch": 0, "path_length_cm": 2.0, "steps": 3, "collided": 1}]
    rows.insert(0, {"seed": 1, "epoch": 1, "path_length_cm": 4.0, "steps": 5, "collided": 0})
    save_checkpoint(tmp_path, config, {"a": torch.arange(3)}, rows)
    assert torch.equal(
        load_checkpoint(tmp_path / CHECKPOINT, "tabular", ("a",))["a"], torch.arange(3)
    )
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines[1].startswith("1,0,") and lines[2].startswith("1,1,")  # sorted by epoch
    with pytest.raises(RunError, match="holds a 'tabular' run, not a 'dqn' run"):
        load_checkpoint(tmp_path / CHECKPOINT, "dqn", ())
    (tmp_path / CHECKPOINT).write_bytes(_payload({"version": 1, "old": 5}))

    def upgrade(version: int, state: dict) -> dict:
        return {"a": state["old"] + version}

    assert load_checkpoint(tmp_path / CHECKPOINT, "tabular", ("a",), upgrade) == {"a": 6}
    with pytest.raises(RunError, match="incomplete \\(no 'old'\\)"):
        (tmp_path / CHECKPOINT).write_bytes(_payload({"version": 1}))
        load_checkpoint(tmp_path / CHECKPOINT, "tabular", ("a",), upgrade)


def test_tensorboard_tags_are_namespaced(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tb = TensorBoard(tmp_path, [3])
    row = {"epoch": 0, "path_length_cm": 12.0, "steps": 7, "collided": 1}
    tb.epoch(3, row, {"losses/td": 0.5, "charts/skipped": None})
    with pytest.raises(ValueError, match="tag: expected one of"):
        tb.epoch(3, row, {"td": 0.5})
    tb.close()
    acc = EventAccumulator(str(tmp_path / "tb" / "seed_3"))
    acc.Reload()
    assert set(acc.Tags()["scalars"]) == {
        "charts/path_length_cm",
        "charts/steps",
        "charts/collided",
        "losses/td",
    }


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_stop_signals_record_the_first_signal_and_restore_the_handlers(signum):
    before = {s: signal.getsignal(s) for s in StopSignals.SIGNALS}
    with StopSignals() as stop:
        assert stop.signum is None
        os.kill(os.getpid(), signum)
        os.kill(os.getpid(), signal.SIGTERM if signum == signal.SIGINT else signal.SIGINT)
        assert stop.signum == signum
        err = stop.interrupted("here")
    assert {s: signal.getsignal(s) for s in StopSignals.SIGNALS} == before
    assert isinstance(err, KeyboardInterrupt) and err.signum == signum


def test_run_config_extends_the_sensing_configuration():
    """A run's configuration is a SensingConfig and more; ``sensing`` drops the rest."""
    from torchnav.config import EnvConfig, SensingConfig
    from training.qlearning import TrainConfig

    cfg = TrainConfig(epochs=3, env=EnvConfig(turn_deg=20.0))
    assert isinstance(cfg, SensingConfig)
    assert cfg.sensing == SensingConfig(env=EnvConfig(turn_deg=20.0))
    assert type(cfg.sensing) is SensingConfig
