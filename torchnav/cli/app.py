"""The command table, the parser built from it, and :func:`main`."""

from __future__ import annotations

import argparse
import io
import os
import signal
import sys
import warnings
from collections.abc import Sequence
from types import ModuleType
from typing import Any

from torchnav.cli import (
    accuracy,
    audit,
    bench,
    estimate,
    figure3,
    learn_perturbed,
    render,
    reproduce,
    robustness,
    sweep,
    train,
)
from torchnav.cli.common import (
    CliError,
    Parser,
    add_threads,
    library_message,
    make_out_parents,
    remove_empty,
)

__all__ = ["COMMANDS", "DEFAULT_THREADS", "build_parser", "main"]

#: The subcommands, in the order ``--help`` lists them. Each module has ``HELP`` (its line
#: in the list), ``DESCRIPTION`` (its ``--help`` paragraph), ``add_arguments(parser)`` and
#: ``run(args) -> int``.
COMMANDS: dict[str, ModuleType] = {
    "estimate": estimate,
    "render": render,
    "figure3": figure3,
    "train": train,
    "reproduce": reproduce,
    "accuracy": accuracy,
    "bench": bench,
    "robustness": robustness,
    "learn-perturbed": learn_perturbed,
    "sweep": sweep,
    "audit": audit,
}

#: Torch threads per subcommand unless ``--threads`` or ``OMP_NUM_THREADS`` says otherwise
#: (``None``: torch's own choice, one thread per core). One thread everywhere: the work is
#: many small operations (the learners' per-step tensors, one 50 x 50 frame at a time) or
#: batches that one thread keeps busy, and on a machine whose cores are busy extra threads
#: wait on each other instead of working.
DEFAULT_THREADS: dict[str, int | None] = dict.fromkeys(COMMANDS, 1)

#: What ``--threads``' help adds for a subcommand.
THREADS_NOTES = {"reproduce": "; each experiment's worker process uses one"}

#: The subcommands that write files: SIGTERM becomes an exception while they run.
ON_SIGTERM = frozenset({"render", "figure3", "accuracy", "robustness"})

#: The top level's ``--help`` paragraph.
DESCRIPTION = (
    "The torchnav command line: the template models of stereo disparity and optic flow "
    "(Raudies et al. 2014) in a ray-traced room, and the learners that navigate it with "
    "them. Each command's own --help says what it does and what its options default to."
)


def build_parser(only: str | None = None) -> Parser:
    """The parser of every subcommand, or (``only``) with the options of that one alone:
    the others' options need imports (:mod:`training`) that ``torchnav estimate`` should
    not wait for."""
    from torchnav import __version__

    p = Parser(prog="torchnav", description=DESCRIPTION)
    p.add_argument("--version", action="version", version=f"torchnav {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for name, module in COMMANDS.items():
        command = sub.add_parser(name, help=module.HELP, description=module.DESCRIPTION)
        if only is None or only == name:
            add_threads(command, DEFAULT_THREADS[name], THREADS_NOTES.get(name, ""))
            module.add_arguments(command)
    return p


def threads(args: argparse.Namespace) -> int | None:
    """The torch threads to use, ``None`` to leave torch's own choice (``OMP_NUM_THREADS``)."""
    if args.threads is not None:
        return int(args.threads)
    if os.environ.get("OMP_NUM_THREADS", "").strip():
        return None
    return DEFAULT_THREADS[args.command]


class Terminated(BaseException):
    """SIGTERM, raised where the process was, so that ``finally`` clauses clean up."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated(signum)


def run(args: argparse.Namespace) -> int:
    """The subcommand's ``run(args)`` with :func:`threads` torch threads (restored
    afterwards)."""
    count = threads(args)
    if count is None:
        return _run_command(args)
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        return _run_command(args)
    finally:
        torch.set_num_threads(previous)


def _run_command(args: argparse.Namespace) -> int:
    """The subcommand's ``run(args)``; those marked ``ON_SIGTERM`` turn SIGTERM into an
    exception while they run, so a kill between writing and renaming leaves no temporary
    file."""
    module = COMMANDS[args.command]
    if args.command not in ON_SIGTERM:
        return _run_making_parents(module, args)
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread: leave signals alone
        return _run_making_parents(module, args)
    try:
        return _run_making_parents(module, args)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_making_parents(module: ModuleType, args: argparse.Namespace) -> int:
    """``module.run(args)`` with the missing parents of its output folders made first, and
    removed again where it fails before writing into them."""
    made = make_out_parents(args)
    status = 1
    try:
        status = int(module.run(args))
        return status
    finally:
        if status != 0:
            remove_empty(made)


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    """Warnings as one line each on stderr, ``torchnav: warning: ...``."""
    print(f"torchnav: warning: {message}", file=sys.stderr)


def _silence_stdout() -> None:
    """Point stdout at the null device, so that flushing it at exit cannot fail again (the
    standard answer to a closed pipe, Python's ``signal`` documentation)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
        pass  # stdout is not a file descriptor (e.g. captured in-process)


def _command_of(argv: Sequence[str]) -> str:
    """The subcommand named in ``argv`` (the top level has no option taking a value, so it
    is the first word that is not an option), ``""`` for none."""
    return next((word for word in argv if not word.startswith("-")), "")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (2 on bad input, 130 on Ctrl-C, 143 on SIGTERM,
    0 where the reader of stdout closed it early).

    Warnings print one line each, ``torchnav: warning: ...`` (a scene's, such as a mesh
    without a floor, once per scene file: :func:`torchnav.scene.load_obj_scene`).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser(_command_of(argv)).parse_args(argv)
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            status = run(args)
        sys.stdout.flush()  # a closed pipe shows here, not at the interpreter's exit
        return status
    except BrokenPipeError:  # e.g. `torchnav estimate ... | head -1`: the reader is done
        _silence_stdout()
        return 0
    except Terminated:
        print("torchnav: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except (CliError, ValueError, TypeError, OSError) as err:  # and library validation errors
        print(f"torchnav: error: {library_message(err)}", file=sys.stderr)
        return 2
    except ImportError as err:  # an optional extra that is not installed names itself
        if getattr(err, "extra", None) is None:
            raise
        print(f"torchnav: error: {library_message(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("torchnav: interrupted", file=sys.stderr)
        return 130
