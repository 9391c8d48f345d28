"""Resuming runs with ``torchnav train --resume``: the configuration comes from the run
folder, only allowed options may change, the scene travels with the folder, and folders of
the earlier checkpoint format still resume."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest
import torch

from torchnav.cli import main
from training.dqn import DQNConfig, DQNTrainConfig, train_dqn
from training.qlearning import TrainConfig, train
from training.runs import RunError, load_run_config, read_metrics, trained_epochs

DATA = Path(__file__).parent / "data"
SMALL = DQNConfig(buffer_size=1000, batch_size=32, learning_starts=48, frames_per_batch=16)
ROOM = """walls = [[-30, -15, 30, -15], [30, -15, 30, 15], [30, 15, -30, 15], [-30, 15, -30, -15],
         [0, -15, 0, 0]]
spawn = [-28, -13, 28, 13]
"""


class _Stop(Exception):
    pass


def _stop_at(n: int):
    calls = []

    def stop(_: int) -> None:
        calls.append(_)
        if len(calls) == n:
            raise _Stop

    return stop


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _same_metrics(a: Path, b: Path) -> bool:
    return (a / "metrics.csv").read_bytes() == (b / "metrics.csv").read_bytes()


def test_resume_takes_the_configuration_from_the_folder(tmp_path, capsys):
    flags = ["--sensor", "stereo", "--epochs", "4", "--seeds", "2", "--seed", "3"]
    flags += ["--checkpoint-every", "40", "--quiet"]
    assert main(["train", *flags, "--out", str(tmp_path / "full")]) == 0
    config = load_run_config(tmp_path / "full", (TrainConfig,))
    with pytest.raises(_Stop):
        train(config, tmp_path / "cut", progress=False, on_checkpoint=_stop_at(2))
    code, _, err = _cli(capsys, "train", "--out", str(tmp_path / "cut"), "--resume", "--quiet")
    assert code == 0, err
    assert err == ""  # nothing changed, nothing listed
    assert _same_metrics(tmp_path / "cut", tmp_path / "full")


def test_resume_refuses_another_sensor_naming_the_key(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--epochs", "2", "--quiet", "--out", str(run)]) == 0
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    code, out, err = _cli(capsys, "train", "--out", str(run), "--resume", "--sensor", "stereo")
    assert code == 2 and out == ""
    assert len(err.splitlines()) == 1 and err.startswith("torchnav: error: "), err
    assert "sensor" in err and "'gt'" in err and "'stereo'" in err
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
    code, _, err = _cli(capsys, "train", "--out", str(run), "--resume", "--learner", "dqn")
    assert code == 2 and "'tabular'" in err and "'dqn'" in err and len(err.splitlines()) == 1


def test_resume_with_more_epochs_trains_them(tmp_path, capsys):
    short, long = tmp_path / "short", tmp_path / "long"
    assert main(["train", "--epochs", "3", "--quiet", "--out", str(short)]) == 0
    code, _, err = _cli(capsys, "train", "--out", str(short), "--resume", "--epochs", "7")
    assert code == 0
    assert "epochs 3 -> 7" in err
    assert main(["train", "--epochs", "7", "--quiet", "--out", str(long)]) == 0
    # One seed: continuing is the same as having asked for 7 epochs from the start.
    assert _same_metrics(short, long)
    assert load_run_config(short, (TrainConfig,)).epochs == 7
    # Several seeds: every seed gets its extra epochs.
    many = tmp_path / "many"
    assert main(["train", "--epochs", "2", "--seeds", "3", "--quiet", "--out", str(many)]) == 0
    assert main(["train", "--out", str(many), "--resume", "--epochs", "5", "--quiet"]) == 0
    rows = read_metrics(many / "metrics.csv")
    assert [(r["seed"], r["epoch"]) for r in rows] == [(s, e) for s in range(3) for e in range(5)]
    code, _, err = _cli(capsys, "train", "--out", str(many), "--resume", "--epochs", "4")
    assert code == 2 and "it has trained them all, so it can only be raised" in err


def test_an_interrupted_run_finishes_at_fewer_epochs(tmp_path, capsys):
    """A 3000-epoch run cut early is finished at fewer epochs: the target may drop to no
    fewer than the epochs trained, and the run then equals one asked for that many."""
    cut = tmp_path / "cut"
    with pytest.raises(_Stop):
        train(TrainConfig(epochs=3000, checkpoint_every=60), cut, progress=False,
              on_checkpoint=_stop_at(3))  # fmt: skip
    trained = trained_epochs(cut)
    assert trained is not None and 0 < trained < 3000
    assert trained == max(r["epoch"] for r in read_metrics(cut / "metrics.csv")) + 1
    code, _, err = _cli(capsys, "train", "--out", str(cut), "--resume", "--epochs",
                        str(trained - 1))  # fmt: skip
    assert code == 2
    assert err == (
        f"torchnav: error: --resume: epochs: expected at least {trained} (the epochs the run "
        f"in {cut} has trained of its 3000), got {trained - 1}\n"
    )
    target = trained + 2
    code, _, err = _cli(capsys, "train", "--out", str(cut), "--resume", "--epochs", str(target),
                        "--quiet")  # fmt: skip
    assert code == 0 and f"epochs 3000 -> {target}" in err
    train(TrainConfig(epochs=target), tmp_path / "fresh", progress=False)
    assert _same_metrics(cut, tmp_path / "fresh")
    assert load_run_config(cut, (TrainConfig,)).epochs == target
    code, _, err = _cli(capsys, "train", "--out", str(cut), "--resume", "--epochs", "3")
    assert code == 2 and "it has trained them all, so it can only be raised" in err


def _sessions(seed_dir: Path) -> list[tuple[dict, dict]]:
    """Each HParams session logged in a seed's TensorBoard folder: (hparams, metrics)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import metadata

    sessions = []
    for path in sorted(seed_dir.glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(path))
        acc.Reload()
        try:
            content = acc.PluginTagToContent("hparams")
        except KeyError:  # a file of scalars and images only
            continue
        if metadata.SESSION_START_INFO_TAG in content:
            start = metadata.parse_session_start_info_plugin_data(
                content[metadata.SESSION_START_INFO_TAG]
            )
            hparams = {k: v.WhichOneof("kind") and getattr(v, v.WhichOneof("kind"))
                       for k, v in start.hparams.items()}  # fmt: skip
            metrics = {t: acc.Scalars(t)[-1].value for t in acc.Tags()["scalars"]
                       if t.startswith("hparam/")}  # fmt: skip
            sessions.append((hparams, metrics))
    return sessions


def test_a_resumed_run_logs_one_hparams_session_per_seed(tmp_path):
    """The hparams of a run resumed twice: one session per seed, its metric over the
    whole run's last epochs."""
    run = tmp_path / "run"
    train(TrainConfig(epochs=3, seeds=2), run, progress=False)
    train(TrainConfig(epochs=5, seeds=2), run, resume=True, progress=False)
    train(TrainConfig(epochs=7, seeds=2), run, resume=True, progress=False)
    rows = read_metrics(run / "metrics.csv")
    for seed in (0, 1):
        ((hparams, metrics),) = _sessions(run / "tb" / f"seed_{seed}")
        assert hparams["seed"] == seed and hparams["sensor"] == "gt"
        paths = [r["path_length_cm"] for r in rows if r["seed"] == seed]
        assert metrics == {"hparam/mean_path_last100_cm": pytest.approx(sum(paths) / 7)}


def test_a_new_run_refuses_a_folder_holding_other_files(tmp_path, capsys):
    """Only an empty folder, or one holding what a run writes, takes a new run; the error
    names what is there and nothing is written."""
    out = tmp_path / "mine"
    out.mkdir()
    for name in ("x.txt", "notes", "a.csv", "b.png"):
        (out / name).write_text("mine")
    code, _, err = _cli(capsys, "train", "--epochs", "2", "--out", str(out))
    assert code == 2
    assert err == (
        "torchnav: error: --out: expected an empty folder or a torchnav run, got "
        f"{out} holding 'a.csv', 'b.png', 'notes', ...\n"
    )
    assert sorted(p.name for p in out.iterdir()) == ["a.csv", "b.png", "notes", "x.txt"]
    (tmp_path / "empty").mkdir()
    assert main(["train", "--epochs", "2", "--quiet", "--out", str(tmp_path / "empty")]) == 0
    # What a run that stopped before its first checkpoint left takes a new run.
    left = tmp_path / "left"
    shutil.copytree(tmp_path / "empty", left)
    for name in ("checkpoint.pt", "metrics.csv", "policy.csv", "q_table.pt"):
        (left / name).unlink()
    assert main(["train", "--epochs", "2", "--quiet", "--out", str(left)]) == 0
    assert _same_metrics(left, tmp_path / "empty")


def test_dqn_resume_with_more_epochs_equals_a_longer_run(tmp_path):
    # Four robots and 32 frames per batch: the batch that ends a seed's third epoch ends
    # more epochs, which the longer run counts.
    robots = dataclasses.replace(SMALL, num_envs=4, frames_per_batch=32)
    config = DQNTrainConfig(epochs=3, seeds=2, checkpoint_every=32, dqn=robots)
    longer = dataclasses.replace(config, epochs=6)
    train_dqn(config, tmp_path / "short", progress=False)
    train_dqn(longer, tmp_path / "short", resume=True, progress=False)
    train_dqn(longer, tmp_path / "long", progress=False)
    assert len(read_metrics(tmp_path / "short" / "metrics.csv")) == 12
    assert _same_metrics(tmp_path / "short", tmp_path / "long")
    a = torch.load(tmp_path / "short" / "dqn.pt", weights_only=False)["state_dicts"]
    b = torch.load(tmp_path / "long" / "dqn.pt", weights_only=False)["state_dicts"]
    assert all(torch.equal(a[k][n], b[k][n]) for k in range(2) for n in a[k])


def test_scene_file_travels_with_the_run(tmp_path, monkeypatch, capsys):
    """A run from ``--scene room.toml`` resumes from another folder, with the file gone."""
    here, elsewhere = tmp_path / "here", tmp_path / "elsewhere"
    here.mkdir()
    elsewhere.mkdir()
    (here / "room.toml").write_text(ROOM)
    monkeypatch.chdir(here)
    config = TrainConfig(scene="room.toml", epochs=5, seeds=2, checkpoint_every=50)
    train(config, here / "full", progress=False)
    with pytest.raises(_Stop):
        train(config, here / "cut", progress=False, on_checkpoint=_stop_at(2))
    (here / "room.toml").unlink()
    monkeypatch.chdir(elsewhere)
    code, _, err = _cli(capsys, "train", "--out", str(here / "cut"), "--resume", "--quiet")
    assert code == 0, err
    assert _same_metrics(here / "cut", here / "full")
    assert (here / "cut" / "scene.toml").read_text() == ROOM


def test_a_missing_scene_leaves_the_folder_as_it_was(tmp_path, monkeypatch, capsys):
    """With neither the copy nor the file left, resuming fails in one line, changing nothing."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "room.toml").write_text(ROOM)
    run = tmp_path / "run"
    argv = ["train", "--learner", "dqn", "--scene", "room.toml", "--epochs", "1", "--quiet"]
    assert main([*argv, "--out", str(run)]) == 0
    (tmp_path / "room.toml").unlink()
    (run / "scene.toml").unlink()
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    code, _, err = _cli(capsys, "train", "--out", str(run), "--resume", "--epochs", "2")
    assert code == 2 and err.splitlines()[-1].startswith("torchnav: error: "), err
    assert "room.toml" in err.splitlines()[-1]
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize("learner", ["tabular", "dqn"])
def test_folders_of_the_earlier_format_resume(tmp_path, learner):
    """The run resumes to the metrics of an uninterrupted run of its configuration, or, if
    the configuration no longer fits, fails with one line that says what to do."""
    run = tmp_path / "old"
    shutil.copytree(DATA / "format1" / learner, run)
    try:
        config = load_run_config(run, (TrainConfig, DQNTrainConfig))
    except RunError as err:
        assert "\n" not in str(err) and "start a new run" in str(err)
        return
    assert config.learner == learner
    if isinstance(config, DQNTrainConfig):  # its seed 0 finished, with no learner state kept
        before = {p: p.read_bytes() for p in run.iterdir()}
        with pytest.raises(RunError, match=r"seed 0 .* format 1.* cannot train further"):
            train_dqn(dataclasses.replace(config, epochs=5), run, resume=True, progress=False)
        assert {p: p.read_bytes() for p in run.iterdir()} == before
    fit = train_dqn if isinstance(config, DQNTrainConfig) else train
    fit(config, run, resume=True, progress=False)  # type: ignore[arg-type]
    fit(config, tmp_path / "fresh", progress=False)  # type: ignore[arg-type]
    assert _same_metrics(run, tmp_path / "fresh")


def test_train_config_file_then_options_then_set(tmp_path, capsys):
    """``train --config FILE``: the file's keys, then the options named, then each ``--set``
    in order; the run's config.toml records the result, and the file's learner is taken."""
    base = tmp_path / "base.toml"
    base.write_text(
        'epochs = 9\nsensor = "stereo"\n[env]\nturn_deg = 25.0\n[perturb]\ndropout = 0.4\n'
    )
    run = tmp_path / "run"
    code, _, err = _cli(capsys, "train", "--config", str(base), "--epochs", "2", "--quiet",
                        "--set", "env.turn_deg=20", "--set", "perturb.flow_sigma_px=0.3",
                        "--out", str(run))  # fmt: skip
    assert code == 0, err
    config = load_run_config(run, (TrainConfig,))
    assert (config.epochs, config.sensor, config.env.turn_deg) == (2, "stereo", 20.0)
    assert (config.perturb.dropout, config.perturb.flow_sigma_px) == (0.4, 0.3)
    # the perturbation reaches the sensor: another run without it differs
    plain = tmp_path / "plain"
    code, _, err = _cli(capsys, "train", "--config", str(base), "--epochs", "2", "--quiet",
                        "--set", "env.turn_deg=20", "--set", "perturb.dropout=0",
                        "--out", str(plain))  # fmt: skip
    assert code == 0, err
    assert not _same_metrics(run, plain)
    dqn = tmp_path / "dqn.toml"
    dqn.write_text('learner = "dqn"\nepochs = 1\n[dqn]\ninput = "distances"\n')
    code, _, err = _cli(capsys, "train", "--config", str(dqn), "--out", str(tmp_path / "d"),
                        "--quiet", "--set", "dqn.buffer_size=1000",
                        "--set", "dqn.learning_starts=48")  # fmt: skip
    assert code == 0, err
    got = load_run_config(tmp_path / "d", (DQNTrainConfig,))
    assert (got.dqn.input, got.dqn.buffer_size) == ("distances", 1000)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (("--set", "env.bogus=1"), "env.bogus: unknown key"),
        (("--set", "env.turn_deg=left"), "env.turn_deg: expected"),
        (("--set", "perturb.dropout=2"), "perturb.dropout: expected a value in [0, 1)"),
        (("--set", "perturb.dropout=0.1", "--sensor", "stereo-image"), "perturb:"),
        (("--config", "missing.toml"), "--config: cannot read"),
    ],
)
def test_train_config_errors_are_one_line_and_write_nothing(tmp_path, capsys, argv, needle):
    monkey = tmp_path / "run"
    code, out, err = _cli(capsys, "train", "--quiet", "--out", str(monkey), *argv)
    assert code == 2 and out == ""
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not monkey.exists()


def test_resume_takes_set_only_for_what_may_change(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--epochs", "2", "--quiet", "--out", str(run)]) == 0
    code, _, err = _cli(capsys, "train", "--out", str(run), "--resume", "--set", "epochs=3",
                        "--quiet")  # fmt: skip
    assert code == 0 and "epochs 2 -> 3" in err
    code, _, err = _cli(capsys, "train", "--out", str(run), "--resume", "--set",
                        "env.turn_deg=20")  # fmt: skip
    assert code == 2 and "env.turn_deg" in err and len(err.splitlines()) == 1
    code, _, err = _cli(capsys, "train", "--out", str(run), "--resume", "--config", "x.toml")
    assert code == 2 and "--config: not with --resume" in err
