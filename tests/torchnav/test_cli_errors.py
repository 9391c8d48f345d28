"""The form of the command line's errors: one line, ``OPTION or dotted.key: expected WHAT,
got VALUE``, whichever layer found the problem (argparse, the configuration, a run)."""

from __future__ import annotations

import re

import pytest

from torchnav.cli import main
from torchnav.cli.common import argparse_message

#: One line: the option or the dotted key first, then what was expected and what was given.
FORM = re.compile(r"^torchnav: error: (--[a-z-]+|[a-z_]+(\.[a-z_]+)*): expected .+, got .+$")


def _error(capsys, *argv: str) -> str:
    assert main(list(argv)) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    return lines[0]


@pytest.mark.parametrize(
    ("argv", "expect"),
    [
        (
            ("--set", "env.bin_edges=5"),
            "torchnav: error: env.bin_edges: expected a list like [10.0, 20.0, 40.0], got 5",
        ),
        (
            ("--set", "env.directions_deg=[1]"),
            "torchnav: error: env.directions_deg: expected 3 directions, got (1,)",
        ),
        (("--set", "camera.width=2"), "torchnav: error: camera.width: expected an integer >= 3"),
        (("--pose", "1", "nan", "0"), "torchnav: error: --pose: expected a finite number, got"),
        (("--sensor", "lidar"), "torchnav: error: --sensor: expected one of gt, stereo, flow,"),
        (("--motion", "1"), "torchnav: error: --motion: expected 2 values, got fewer"),
    ],
)
def test_estimate_errors_have_one_form(capsys, argv, expect):
    line = _error(capsys, "estimate", "--scene", "fig3", *argv)
    assert line.startswith(expect), line
    assert FORM.match(line), line


def test_a_nested_check_names_the_dotted_key(capsys, tmp_path):
    """A field's own check (``alpha: ...``) reaches the user as ``learning.alpha: ...``."""
    line = _error(capsys, "train", "--out", str(tmp_path / "r"), "--set", "learning.alpha=5")
    assert line == "torchnav: error: learning.alpha: expected a number in [0.0, 1.0], got 5.0"


def test_a_config_file_error_names_the_file(capsys, tmp_path):
    config = tmp_path / "c.toml"
    config.write_text("[learning]\nalpha = 5\n")
    line = _error(capsys, "train", "--out", str(tmp_path / "r"), "--config", str(config))
    assert line.startswith("torchnav: error: learning.alpha: expected a number in [0.0, 1.0]")
    assert line.endswith(f"(in --config {config})")
    config.write_text("[perturb]\ndropout = 2\n")
    line = _error(capsys, "estimate", "--scene", "fig3", "--config", str(config))
    assert line == (
        "torchnav: error: perturb.dropout: expected a value in [0, 1), got 2 "
        f"(in --config {config})"
    )


def test_a_library_error_names_the_option(capsys, tmp_path):
    """``training``'s ``out: ...`` reaches the user as ``--out: ...``."""
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "metrics.csv").write_text("x\n")
    line = _error(capsys, "train", "--epochs", "1", "--out", str(tmp_path / "r"))
    assert line.startswith(f"torchnav: error: --out: {tmp_path / 'r'} already holds a run")


@pytest.mark.parametrize(
    ("message", "expect"),
    [
        ("argument --out: x exists", "--out: x exists"),
        ("argument --sensor: invalid choice: 'x' (choose from a, b)", "--sensor: expected one "
         "of a, b, got 'x'"),
        ("argument --pose: expected 3 arguments", "--pose: expected 3 values, got fewer"),
        ("argument --out: expected one argument", "--out: expected a value, got fewer"),
        ("the following arguments are required: --out", "--out: required"),
        ("unrecognized arguments: --frob", "--frob: unknown argument (see torchnav --help)"),
        ("something else", "something else"),
    ],
)  # fmt: skip
def test_argparse_messages_in_the_one_form(message, expect):
    assert argparse_message(message) == expect
