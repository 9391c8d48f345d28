"""Atomic file writes: written whole to a temporary name beside the target, then renamed.

Every file torchnav writes (CLI outputs, configurations, metrics, checkpoints) goes through
:func:`atomic_write_bytes` (or :func:`atomic_write_many` for several files at once), so a
kill at any moment leaves either the old file or the new one, never half of one.

Contracts:
    * Only a regular file is ever replaced. A target that exists and is something else (a
      folder, FIFO, device node, socket, or a symbolic link to one of those) is refused with
      :class:`OutputError` before anything is written. A symbolic link to a regular file is
      written through: the file it points to is replaced, the link is kept.
    * No temporary file survives a failure: the temporary file is removed in a ``finally``
      clause, whatever the exception (a full disk, a file-size limit, ``KeyboardInterrupt``,
      or a signal that a handler turns into an exception).
    * Errors name the caller's path, never the temporary name.
    * The temporary name is ``.NAME.tmp`` beside the target: one writer per target at a
      time. A ``SIGKILL`` (which no handler can catch) between writing and renaming leaves
      it behind; the next write of the same target removes it.
"""

from __future__ import annotations

import os
import stat
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from layers.checks import TorchnavError

__all__ = [
    "OutputError", "atomic_write_bytes", "atomic_write_many", "atomic_write_text",
    "check_output_path", "load_toml_table"
]  # fmt: skip

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


class OutputError(TorchnavError, OSError):
    """An output file cannot be written; ``path`` is the path as the caller gave it.

    Also an :class:`OSError`, so ``except OSError`` keeps catching it.
    """

    def __init__(self, path: str | Path, message: str) -> None:
        super().__init__(message)
        self.path = str(path)

    def __str__(self) -> str:
        return str(self.args[0])

    def __reduce__(self) -> tuple[type[OutputError], tuple[str, str]]:  # across processes
        return (type(self), (self.path, str(self.args[0])))


def _kind(mode: int) -> str:
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def check_output_path(path: str | Path) -> Path:
    """The file to replace when writing ``path``; raise if that would replace a non-file.

    Args:
        path: The output path as given by the caller.

    Returns:
        ``path`` itself, or, where ``path`` is a symbolic link to a regular file, the file
        it resolves to (so the link survives the write).

    Raises:
        OutputError: if ``path`` exists and is not a regular file (a folder, FIFO, device
            node, socket, or a link to one), or is a link that cannot be resolved.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        if p.is_symlink():  # a dangling link: writing would replace the link itself
            raise OutputError(path, f"{path} is a symbolic link to a missing file") from None
        return p
    except OSError as err:
        raise OutputError(path, f"cannot write {path}: {err.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise OutputError(
            path, f"{path} exists and is {_kind(st.st_mode)}, expected a regular file name"
        )
    if p.is_symlink():
        try:
            return Path(os.path.realpath(p, strict=True))
        except OSError as err:
            raise OutputError(path, f"cannot resolve the link {path}: {err.strerror}") from None
    return p


def _temporary(path: str | Path, target: Path) -> tuple[int, Path]:
    """The temporary file ``.NAME.tmp`` beside ``target``, new (mode 0666 minus the umask;
    one a ``SIGKILL`` left behind is removed first)."""
    tmp = target.with_name(f".{target.name}.tmp")
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    try:
        if os.path.lexists(tmp):
            os.unlink(tmp)
        return os.open(tmp, flags, 0o666), tmp
    except OSError as err:
        raise OutputError(path, f"cannot write {path}: {err.strerror}") from None


def _unlink_quietly(tmp: Path) -> None:
    try:
        os.unlink(tmp)
    except OSError:
        pass


def atomic_write_many(items: Sequence[tuple[str | Path, bytes]]) -> None:
    """Write several files, all or none where it can be helped.

    Every target is checked first (:func:`check_output_path`), then every file is written
    to its temporary name and synced, and only then are they renamed over their targets in
    order. A failure before the renames leaves every target as it was; the temporary
    files are removed whatever happens.

    Args:
        items: ``(path, data)`` pairs.

    Raises:
        OutputError: naming the caller's path of the file that could not be written (its
            ``path`` attribute), e.g. for a non-regular target, a missing or read-only
            folder, a full disk or a file-size limit.
    """
    targets = [(path, check_output_path(path), data) for path, data in items]
    temps: list[Path] = []
    try:
        staged: list[tuple[str | Path, Path, Path]] = []
        for path, target, data in targets:
            fd, tmp = _temporary(path, target)
            temps.append(tmp)
            try:
                with os.fdopen(fd, "wb") as fh:
                    fh.write(data)
                    fh.flush()
                    os.fsync(fh.fileno())
            except OSError as err:
                raise OutputError(path, f"cannot write {path}: {err.strerror or err}") from None
            staged.append((path, target, tmp))
        for path, target, tmp in staged:
            check_output_path(path)  # it may have changed while the data was written
            try:
                os.replace(tmp, target)
            except OSError as err:
                raise OutputError(path, f"cannot write {path}: {err.strerror or err}") from None
    finally:
        for tmp in temps:
            if os.path.lexists(tmp):
                _unlink_quietly(tmp)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, :func:`os.replace`).

    Raises:
        OutputError: if ``path`` exists and is not a regular file, or cannot be written;
            the message names ``path``.
    """
    atomic_write_many([(path, data)])


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode())


def load_toml_table(
    text: str, source: object, keys: Sequence[str], error: type[Exception]
) -> dict[str, Any]:
    """``text`` parsed as TOML whose top-level keys are among ``keys``.

    Raises:
        error: ``SOURCE: not valid TOML (...)``, or ``SOURCE: unknown key 'k'; expected only
            ...`` naming the first unknown key in sorted order.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: not valid TOML ({exc})") from None
    unknown = sorted(set(data) - set(keys))
    if unknown:
        raise error(f"{source}: unknown key {unknown[0]!r}; expected only {', '.join(keys)}")
    return data
