"""The ``torchnav`` command line: one module per subcommand (:data:`COMMANDS`), each with
``add_arguments(parser)`` and ``run(args) -> int``; the options several share are declared
once in :mod:`torchnav.cli.common`. ``torchnav --help`` lists the subcommands.

Bad input prints one line on stderr and exits with status 2; outputs go through
:mod:`torchnav.io` (nothing half-written is left behind, an existing path that is not a
regular file is refused before any work). The training commands import :mod:`training`
inside their functions, the one place where ``layers <- torchnav <- training`` is reached
upward, which keeps ``torchnav estimate`` quick to start.
"""

from torchnav.cli.app import COMMANDS, DEFAULT_THREADS, build_parser, main
from torchnav.cli.common import CliError

__all__ = ["COMMANDS", "DEFAULT_THREADS", "CliError", "build_parser", "main"]
