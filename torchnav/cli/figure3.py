"""``torchnav figure3``: the paper's Fig. 3 panels."""

from __future__ import annotations

import argparse
from pathlib import Path

from torchnav.cli.common import CliError, add_out

HELP = "the paper's Fig. 3 panels as PNG"
DESCRIPTION = (
    "Draw the paper's Fig. 3 at its pose in the Fig. 3 room: the depth, disparity and flow "
    "maps, the template responses and the distances read from them, one PNG per panel and "
    "all panels in figure3.png."
)


def add_arguments(f: argparse.ArgumentParser) -> None:
    add_out(f, "folder for fig3_*.png and figure3.png")


def run(args: argparse.Namespace) -> int:
    """Write the panels and print their paths; 0."""
    from torchnav.io import OutputError
    from torchnav.plotting import figure3

    out = Path(args.out)
    created = not out.exists()
    out.mkdir(exist_ok=True)
    try:
        paths = figure3(out)
    except OutputError as err:
        raise CliError(f"--out: {err}") from None
    finally:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # a failed run leaves no empty folder behind
    for path in paths:
        print(path)
    return 0
