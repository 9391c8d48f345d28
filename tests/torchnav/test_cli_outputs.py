"""The rule of every output folder of the ``torchnav`` command line: made if missing, with
its parents; a failed command removes the parents it made; every such option says so."""

from __future__ import annotations

import argparse

import pytest

from torchnav.cli import build_parser, main
from torchnav.cli.common import OUT_FOLDER_RULE, out_dir


def test_train_into_a_fresh_folder_makes_the_parents(capsys, tmp_path, monkeypatch):
    """The README's example in a fresh folder: ``--out runs/stereo`` where ``runs`` does
    not exist."""
    monkeypatch.chdir(tmp_path)
    argv = ["train", "--scene", "simple", "--sensor", "stereo", "--epochs", "1", "--quiet"]
    code = main([*argv, "--out", "runs/stereo"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert (tmp_path / "runs" / "stereo" / "metrics.csv").is_file()
    assert (tmp_path / "runs" / "stereo" / "config.toml").is_file()


def test_a_failed_command_removes_the_parents_it_made(capsys, tmp_path):
    code = main(["train", "--scene", "nowhere", "--epochs", "1", "--out", f"{tmp_path}/a/b/run"])
    assert code == 2
    assert "--scene" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_the_parents_that_existed_stay(capsys, tmp_path):
    (tmp_path / "a").mkdir()
    code = main(["train", "--scene", "nowhere", "--epochs", "1", "--out", f"{tmp_path}/a/b/run"])
    assert code == 2
    capsys.readouterr()
    assert [p.name for p in tmp_path.iterdir()] == ["a"] and not any((tmp_path / "a").iterdir())


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def test_every_output_folder_option_states_the_rule():
    folders = []
    for command, parser in _subparsers().items():
        for action in parser._actions:
            if action.type is out_dir:
                folders.append(f"{command} {action.option_strings[0]}")
                assert OUT_FOLDER_RULE in (action.help or ""), (command, action.help)
                assert action.dest in parser.get_default("out_folders"), command
    expected = {"figure3", "train", "reproduce", "robustness", "learn-perturbed", "sweep"}
    assert {f"{c} --out" for c in expected} | {"render --images"} == set(folders)


@pytest.mark.parametrize("command", ["figure3", "robustness", "learn-perturbed", "reproduce"])
def test_output_folder_under_a_file_is_refused(capsys, tmp_path, command):
    (tmp_path / "f").write_text("keep")
    code = main([command, "--out", f"{tmp_path}/f/out"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1
    assert f"{tmp_path}/f exists and is not a folder" in err
    assert (tmp_path / "f").read_text() == "keep"
