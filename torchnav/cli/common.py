"""What the subcommands share: the error, the parser, argument types, outputs and the
options every subcommand declares the same way (``--out``, ``--scene``, ``--seed``,
``--json``, ``--quiet``, ``--threads``, ``--config``/``--set``).

Each option is declared here once; a subcommand states only what is its own (what its
``--out`` holds, what its ``--seed`` seeds).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from layers.checks import InputError

__all__ = [
    "POSE_HELP", "STDOUT", "CliError", "Parser", "add_config", "add_count", "add_json",
    "add_motion", "add_out", "add_out_folder", "add_pose", "add_quiet", "add_scene", "add_seed",
    "add_threads", "argparse_message", "figure_png", "finite", "in_dir", "interrupted",
    "library_message", "make_out_parents", "nonneg_int", "out_dir", "out_file",
    "positive_int", "remove_empty", "scene_arg", "scene_help", "sensing_config",
    "write_outputs"
]  # fmt: skip


class CliError(InputError):
    """A user error: printed as one line, exit status 2."""


#: Arguments such as ``-1e3``, ``-inf`` or ``-nan`` are numbers, not options (argparse's own
#: pattern knows only ``-12`` and ``-1.5``): ``--pose -1e3 0 0`` reaches the number check.
NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.I)


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are :class:`CliError` (one line, exit 2), and that
    reads ``-1e3`` as a number."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message: str) -> NoReturn:  # one line, exit 2 (argparse prints usage)
        raise CliError(argparse_message(message, self.prog))


def argparse_message(message: str, prog: str = "torchnav") -> str:
    """argparse's error ``message`` in the form of every other error, ``OPTION: expected
    WHAT, got VALUE`` (``argument --pose: invalid choice: ...`` -> ``--pose: expected one
    of ..., got ...``).

    >>> argparse_message("argument --sensor: invalid choice: 'x' (choose from 'gt', 'flow')")
    "--sensor: expected one of gt, flow, got 'x'"
    >>> argparse_message("the following arguments are required: --pose, --out")
    '--pose, --out: required'
    """
    if m := re.fullmatch(r"the following arguments are required: (.*)", message):
        return f"{m[1]}: required"
    if m := re.fullmatch(r"unrecognized arguments: (.*)", message):
        return f"{m[1]}: unknown argument (see {prog} --help)"
    option, sep, rest = message.partition(": ")
    if not sep or not option.startswith("argument "):
        return message
    option = option.removeprefix("argument ")
    if m := re.fullmatch(r"invalid choice: (.*) \(choose from (.*)\)", rest):
        choices = ", ".join(c.strip().strip("'") for c in m[2].split(","))
        given = m[1] if m[1].startswith("'") else repr(m[1])
        return f"{option}: expected one of {choices}, got {given}"
    if m := re.fullmatch(r"expected (one|\d+) arguments?", rest):
        count = "a value" if m[1] == "one" else f"{m[1]} values"
        return f"{option}: expected {count}, got fewer"
    return f"{option}: {rest}"


def library_message(err: BaseException) -> str:
    """A library error's message with its ``out:`` prefix (the argument of
    :mod:`training`'s functions) named as the option, ``--out:``."""
    text = " ".join(str(err).splitlines())
    return "--out: " + text[len("out: ") :] if text.startswith("out: ") else text


def finite(text: str) -> float:
    """A finite number (argparse type)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _integer(text: str, minimum: int, what: str) -> int:
    """``text`` as an integer >= ``minimum`` (argparse type); errors say ``what``."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
    return value


def nonneg_int(text: str) -> int:
    """An integer >= 0 (argparse type)."""
    return _integer(text, 0, "a non-negative integer")


def positive_int(text: str) -> int:
    """An integer >= 1 (argparse type)."""
    return _integer(text, 1, "a positive integer")


def in_dir(text: str) -> str:
    """An existing folder to read (argparse type)."""
    if not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} is not a folder")
    return text


def out_dir(text: str) -> str:
    """An output folder (argparse type): a folder if it exists, and its nearest existing
    parent a folder; the missing parents are made when the command starts
    (:func:`make_out_parents`), the folder itself by the command."""
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{p} exists and is not a folder")
    parent = next((q for q in p.parents if q.exists()), None)
    if parent is not None and not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{parent} exists and is not a folder")
    return text


def make_out_parents(args: argparse.Namespace) -> list[Path]:
    """Make the missing parents of the output folders of ``args`` (those declared with
    :func:`add_out_folder`); returns the folders made, outermost first."""
    made: list[Path] = []
    for name in getattr(args, "out_folders", None) or ():
        value = getattr(args, name, None)
        if value is None:
            continue
        for parent in reversed(Path(value).parents):
            if not parent.exists():
                parent.mkdir()
                made.append(parent)
    return made


def remove_empty(folders: Sequence[Path]) -> None:
    """Remove each of ``folders`` that is still empty, innermost first (a failed command
    leaves no folder it made behind)."""
    for folder in reversed(folders):
        try:
            folder.rmdir()
        except OSError:
            pass  # not empty, or gone


#: The output options that accept ``-`` for standard output.
STDOUT = "-"


def out_file(path: str, option: str, *, stdout: bool = False) -> Path | None:
    """``path`` checked as a new or replaceable regular file; ``None`` for ``-`` (stdout).

    Raises:
        CliError: a missing folder, a folder, or anything that exists and is not a regular
            file (a device node, FIFO, socket or a link to one): those are never replaced.
    """
    from torchnav.io import OutputError, check_output_path

    if stdout and path == STDOUT:
        return None
    p = Path(path)
    if not p.parent.exists() or not p.parent.is_dir():
        raise CliError(f"{option}: folder {p.parent} does not exist")
    if p.is_dir():
        raise CliError(f"{option}: {p} is a folder, expected a file name")
    try:
        check_output_path(p)
    except OutputError as err:
        hint = f" (give {STDOUT} for standard output)" if stdout else ""
        raise CliError(f"{option}: {err}{hint}") from None
    return p


def write_outputs(items: Sequence[tuple[str, Path | None, bytes]]) -> None:
    """Write ``(option, path, data)`` all or none (``path`` ``None``: to stdout, last).

    Raises:
        CliError: a file that cannot be written; the message names the option and the
            user's path (:class:`torchnav.io.OutputError`).
    """
    from torchnav.io import OutputError, atomic_write_many

    files = [(path, data) for _, path, data in items if path is not None]
    options = {str(path): option for option, path, _ in items if path is not None}
    try:
        atomic_write_many(files)
    except OutputError as err:
        raise CliError(f"{options.get(err.path, 'output')}: {err}") from None
    for _, path, data in items:
        if path is None:
            sys.stdout.flush()
            sys.stdout.buffer.write(data)
            sys.stdout.buffer.flush()


def figure_png(fig: Any) -> bytes:
    """A matplotlib figure as PNG bytes (:func:`torchnav.plotting.png_bytes`), then closed."""
    import matplotlib.pyplot as plt

    from torchnav.plotting import png_bytes

    data = png_bytes(fig)
    plt.close(fig)
    return data


def scene_help() -> str:
    """``--scene``'s help: the scenes by name (:data:`torchnav.scene.SCENES`) and the
    scene files."""
    from torchnav.scene import SCENES

    return f"one of {', '.join(SCENES)}, or a scene file PATH.toml or PATH.obj"


#: ``--pose``'s help.
POSE_HELP = "position x, z in cm and heading in deg from +z toward +x (|heading| <= 1e9 deg)"


def add_pose(
    parser: argparse.ArgumentParser, help: str, option: str = "--pose", required: bool = False
) -> None:
    """A pose option, ``X Z HEADING_DEG`` (cm, cm, deg)."""
    parser.add_argument(
        option, nargs=3, type=finite, required=required, metavar=("X", "Z", "HEADING_DEG"),
        help=help,
    )  # fmt: skip


def add_motion(parser: argparse.ArgumentParser, help: str, option: str = "--motion") -> None:
    """A motion option, ``V OMEGA_DEG`` (cm and deg per frame)."""
    parser.add_argument(option, nargs=2, type=finite, metavar=("V", "OMEGA_DEG"), help=help)


def add_threads(parser: argparse.ArgumentParser, default: int | None, extra: str = "") -> None:
    """``--threads N``: torch threads (``default``; ``None``: torch's own choice)."""
    if default is None:
        text = "torch threads (default: OMP_NUM_THREADS if set, else torch's own, one per core)"
    else:
        text = f"torch threads (default {default}; OMP_NUM_THREADS instead if set{extra})"
    parser.add_argument("--threads", type=positive_int, default=None, metavar="N", help=text)


def add_out(
    parser: argparse.ArgumentParser,
    holds: str,
    *,
    folder: bool = True,
    required: bool = True,
    metavar: str | None = None,
) -> None:
    """``--out``: a folder (``folder``: :func:`add_out_folder`) or a file holding
    ``holds``; the help says what it holds."""
    if folder:
        add_out_folder(parser, "--out", holds, required=required, metavar=metavar or "DIR")
    else:
        parser.add_argument("--out", metavar=metavar or "FILE", help=holds)


#: The rule of every output folder, in its help.
OUT_FOLDER_RULE = "created if missing, with its parents"


def add_out_folder(
    parser: argparse.ArgumentParser,
    option: str,
    holds: str,
    *,
    required: bool = True,
    metavar: str = "DIR",
) -> None:
    """An output folder option: checked by :func:`out_dir`, made with its parents
    (:func:`make_out_parents`; the help says so, and whether it is required)."""
    action = parser.add_argument(
        option,
        required=required,
        type=out_dir,
        metavar=metavar,
        help=f"{holds}; {OUT_FOLDER_RULE}{' (required)' if required else ''}",
    )
    folders = parser.get_default("out_folders") or ()
    parser.set_defaults(out_folders=(*folders, action.dest))


def add_scene(
    parser: argparse.ArgumentParser,
    default: str | None = "simple",
    *,
    required: bool = False,
    note: str = "",
    repeat: bool = False,
) -> None:
    """``--scene``: a fixed scene or a scene file (:func:`scene_arg` reads it)."""
    if repeat:
        parser.add_argument(
            "--scene",
            action="append",
            metavar="SCENE",
            help=f"a scene ({scene_help()}), repeatable ({note})",
        )
        return
    if required:
        tail = "(required)"
    elif default is None:
        tail = f"({note})"
    else:
        tail = f"(default {default})"
    parser.add_argument(
        "--scene", default=None if required else default, required=required,
        help=f"the scene: {scene_help()} {tail}",
    )  # fmt: skip


def add_seed(
    parser: argparse.ArgumentParser, what: str, default: int | None = 0, shown: object = None
) -> None:
    """``--seed N``: the seed of ``what``; its help names ``default`` (or ``shown``)."""
    parser.add_argument(
        "--seed",
        type=nonneg_int,
        default=default,
        help=f"{what} (default {default if shown is None else shown})",
    )


def add_count(
    parser: argparse.ArgumentParser, option: str, default: int | None, what: str,
    shown: str | None = None,
) -> None:  # fmt: skip
    """A positive count option; its help is ``what (default DEFAULT)``, or ``what (shown)``."""
    text = f"default {default}" if shown is None else shown
    parser.add_argument(option, type=positive_int, default=default, help=f"{what} ({text})")


def add_json(parser: argparse.ArgumentParser, what: str, otherwise: str) -> None:
    """``--json``: ``what`` as JSON on stdout instead of ``otherwise``."""
    parser.add_argument("--json", action="store_true", help=f"{what} (default: {otherwise})")


def add_png(parser: argparse.ArgumentParser, option: str, what: str) -> None:
    """An optional PNG file ``option`` (``FILE.png``) for the figure ``what`` (no default)."""
    parser.add_argument(option, metavar="FILE.png", help=f"{what} (default: none)")


def add_quiet(parser: argparse.ArgumentParser) -> None:
    """``--quiet``: no progress bar."""
    parser.add_argument(
        "--quiet", action="store_true", help="no progress bar (default: a bar on stderr)"
    )


def add_config(
    parser: argparse.ArgumentParser,
    config_help: str = "the camera, stereo, flow, env and perturb sections of a run's "
    "config.toml (a training run's other keys are ignored; default: Table 1's values)",
    set_help: str = "override one dotted key after --config, e.g. "
    "perturb.flow_sigma_px=0.2 or camera.width=100; repeatable (default: none)",
) -> None:
    """``--config FILE.toml`` and ``--set KEY=VALUE`` (repeatable)."""
    parser.add_argument("--config", metavar="FILE.toml", help=config_help)
    parser.add_argument("--set", action="append", metavar="KEY=VALUE", help=set_help)


def scene_arg(spec: str, option: str = "--scene") -> Any:
    """The scene ``spec`` names (:func:`torchnav.scene.load_scene`).

    Raises:
        CliError: an unknown name or a bad scene file; the message starts with ``option``.
    """
    from torchnav.scene import SceneError, load_scene

    try:
        return load_scene(spec)
    except SceneError as err:
        message = str(err)
        message = message[len("scene: ") :] if message.startswith("scene: ") else message
        raise CliError(f"{option}: {message}") from None


def sensing_config(args: argparse.Namespace) -> Any:
    """The :class:`torchnav.config.SensingConfig` of ``--config`` and ``--set``.

    Raises:
        CliError: a bad file or key (one line naming the key).
    """
    from torchnav.config import RUN_ONLY_KEYS, ConfigError, SensingConfig, read_config

    try:
        return read_config(SensingConfig, args.config, args.set or (), ignore=RUN_ONLY_KEYS)
    except ConfigError as err:
        raise CliError(str(err)) from None


def interrupted(stop: Any, saved: str, command: list[str]) -> int:
    """One line on stderr saying how to resume; the exit status 128 + the signal's number."""
    import shlex
    import signal

    name = signal.Signals(stop.signum).name
    print(
        f"torchnav: interrupted by {name}; {saved}: resume with {shlex.join(command)}",
        file=sys.stderr,
    )
    return 128 + int(stop.signum)
