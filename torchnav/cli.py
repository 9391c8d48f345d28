"""The ``torchnav`` command line (filled in by the simulator issue)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print("torchnav: no subcommands yet", file=sys.stderr)
    return 2
