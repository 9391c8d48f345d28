"""The command line's help: a description paragraph for every subcommand, no raw
docstring markup, and help texts printed as meant."""

from __future__ import annotations

import pytest

from torchnav.cli import COMMANDS, main


def _help(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit) as stop:
        main([*argv, "--help"])
    assert stop.value.code == 0
    return " ".join(capsys.readouterr().out.split())


def test_the_top_level_help_reads_as_text(capsys):
    text = _help(capsys)
    assert "The torchnav command line:" in text
    assert "``" not in text


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_subcommand_has_a_description_paragraph(capsys, command):
    text = _help(capsys, command)
    description = " ".join(COMMANDS[command].DESCRIPTION.split())
    assert len(description) > 80 and description.endswith(".")
    assert description.replace("%%", "%") in text
    assert "``" not in text and "%%" not in text


def test_sweep_help_prints_a_percent_sign(capsys):
    assert "mean and 95 % t-interval over seeds" in _help(capsys, "sweep")


def test_a_sweep_grid_key_error_lists_learner(capsys, tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text("epochs = 1\nseeds = 1\n[grid]\nlearnr = ['dqn']\n")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "sw")]) == 2
    err = capsys.readouterr().err
    assert "learnr: unknown key; expected one of [" in err
    assert "'learner'" in err and "'sensor'" in err
