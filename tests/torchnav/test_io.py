"""Tests of the atomic writers (``torchnav.io``): only regular files are ever replaced, no
temporary file survives a failure, and errors name the caller's path."""

from __future__ import annotations

import os
import pickle
import stat
from pathlib import Path

import pytest

from torchnav import io as tio
from torchnav.io import OutputError, atomic_write_bytes, atomic_write_many, check_output_path


def _kinds(folder: Path) -> dict[str, str]:
    """Each entry of ``folder`` and what it is (never opens a FIFO or a device)."""
    out = {}
    for p in sorted(folder.iterdir()):
        mode = os.lstat(p).st_mode
        out[p.name] = (
            "link"
            if stat.S_ISLNK(mode)
            else "fifo"
            if stat.S_ISFIFO(mode)
            else "chr"
            if stat.S_ISCHR(mode)
            else "dir"
            if stat.S_ISDIR(mode)
            else p.read_bytes().decode()
        )
    return out


def _no_temporaries(folder: Path) -> None:
    assert not [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_writes_new_and_replaces_regular_file(tmp_path):
    target = tmp_path / "a.txt"
    atomic_write_bytes(target, b"one")
    assert target.read_bytes() == b"one"
    atomic_write_bytes(str(target), b"two")
    assert target.read_bytes() == b"two"
    assert _kinds(tmp_path) == {"a.txt": "two"}


def test_new_file_gets_the_usual_mode(tmp_path):
    """The umask's mode, as ``open(path, "w")`` would give (a temporary file made by
    ``mkstemp`` would be 0600)."""
    plain = tmp_path / "plain"
    plain.write_bytes(b"")
    atomic_write_bytes(tmp_path / "atomic", b"x")
    assert stat.S_IMODE(os.stat(tmp_path / "atomic").st_mode) == stat.S_IMODE(
        os.stat(plain).st_mode
    )


def test_refuses_fifo(tmp_path):
    fifo = tmp_path / "out.npz"
    os.mkfifo(fifo)
    with pytest.raises(OutputError, match="is a FIFO") as info:
        atomic_write_bytes(fifo, b"data")
    assert info.value.path == str(fifo)
    assert _kinds(tmp_path) == {"out.npz": "fifo"}


def test_refuses_folder(tmp_path):
    (tmp_path / "sub").mkdir()
    with pytest.raises(OutputError, match="is a folder"):
        atomic_write_bytes(tmp_path / "sub", b"data")
    assert _kinds(tmp_path) == {"sub": "dir"}


@pytest.mark.skipif(os.geteuid() != 0, reason="os.mknod of a device node needs root")
def test_refuses_device_node(tmp_path):
    node = tmp_path / "null"
    os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    with pytest.raises(OutputError, match="is a character device"):
        atomic_write_bytes(node, b"data")
    assert _kinds(tmp_path) == {"null": "chr"}


def test_refuses_dev_null():
    """The check refuses without writing (so this test is safe to run even as root)."""
    with pytest.raises(OutputError, match="character device"):
        check_output_path("/dev/null")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_refuses_link_to_fifo_and_dangling_link(tmp_path):
    os.mkfifo(tmp_path / "fifo")
    os.symlink(tmp_path / "fifo", tmp_path / "to_fifo")
    os.symlink(tmp_path / "missing", tmp_path / "dangling")
    with pytest.raises(OutputError, match="is a FIFO"):
        atomic_write_bytes(tmp_path / "to_fifo", b"x")
    with pytest.raises(OutputError, match="link to a missing file"):
        atomic_write_bytes(tmp_path / "dangling", b"x")
    assert _kinds(tmp_path) == {"dangling": "link", "fifo": "fifo", "to_fifo": "link"}


def test_link_to_regular_file_is_written_through(tmp_path):
    (tmp_path / "real.txt").write_text("old")
    os.symlink("real.txt", tmp_path / "link.txt")
    atomic_write_bytes(tmp_path / "link.txt", b"new")
    assert _kinds(tmp_path) == {"link.txt": "link", "real.txt": "new"}


def test_error_names_the_path_not_the_temporary(tmp_path):
    target = "/proc/self/f.npz"  # /proc refuses new files
    with pytest.raises(OutputError) as info:
        atomic_write_bytes(target, b"x")
    assert str(info.value).startswith(f"cannot write {target}: ")
    assert ".tmp" not in str(info.value)


@pytest.mark.parametrize("exc", [KeyboardInterrupt, OSError(28, "No space left on device")])
def test_interrupt_before_rename_leaves_no_temporary(tmp_path, monkeypatch, exc):
    """A signal turned into an exception (Ctrl-C) or an error between writing and renaming:
    the target keeps its old content and the temporary file is gone."""
    target = tmp_path / "a.txt"
    target.write_text("old")

    def fail(src, dst):
        assert Path(src).exists()  # the data was written
        raise exc

    monkeypatch.setattr(tio.os, "replace", fail)
    with pytest.raises(KeyboardInterrupt if exc is KeyboardInterrupt else OutputError):
        atomic_write_bytes(target, b"new")
    assert _kinds(tmp_path) == {"a.txt": "old"}


def test_write_error_leaves_no_temporary(tmp_path, monkeypatch):
    """A failing write (a full disk, a file-size limit) removes the temporary file."""
    real_fsync = os.fsync

    def full(fd):
        real_fsync(fd)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(tio.os, "fsync", full)
    with pytest.raises(OutputError, match=r"a\.txt: No space left on device"):
        atomic_write_bytes(tmp_path / "a.txt", b"new")
    assert _kinds(tmp_path) == {}


def test_many_checks_every_target_first(tmp_path):
    """A non-regular second target: the first file is not written either."""
    os.mkfifo(tmp_path / "b.png")
    with pytest.raises(OutputError, match=r"b\.png exists and is a FIFO") as info:
        atomic_write_many([(tmp_path / "a.npz", b"a"), (tmp_path / "b.png", b"b")])
    assert info.value.path == str(tmp_path / "b.png")
    assert _kinds(tmp_path) == {"b.png": "fifo"}


def test_many_failed_write_leaves_all_targets_unchanged(tmp_path, monkeypatch):
    (tmp_path / "a.txt").write_text("old a")
    real_fdopen = os.fdopen
    calls = []

    def fdopen(fd, mode):
        calls.append(fd)
        if len(calls) == 2:
            os.close(fd)
            raise OSError(27, "File too large")
        return real_fdopen(fd, mode)

    monkeypatch.setattr(tio.os, "fdopen", fdopen)
    with pytest.raises(OutputError, match=r"b\.txt: File too large"):
        atomic_write_many([(tmp_path / "a.txt", b"new a"), (tmp_path / "b.txt", b"new b")])
    assert _kinds(tmp_path) == {"a.txt": "old a"}


def test_output_error_survives_pickling():
    """Raised in a worker process, it crosses back whole."""
    err = pickle.loads(pickle.dumps(OutputError("/x/y.csv", "cannot write /x/y.csv: full")))
    assert isinstance(err, OutputError) and err.path == "/x/y.csv"
    assert str(err) == "cannot write /x/y.csv: full"


def test_stale_temporary_of_a_kill_is_removed(tmp_path):
    """What a SIGKILL between writing and renaming leaves (even a FIFO of that name) is
    replaced by the next write of the same target, and no temporary survives it."""
    os.mkfifo(tmp_path / ".a.txt.tmp")
    atomic_write_bytes(tmp_path / "a.txt", b"new")
    assert _kinds(tmp_path) == {"a.txt": "new"}


def test_load_toml_table() -> None:
    from torchnav.io import load_toml_table

    class Bad(ValueError):
        pass

    assert load_toml_table("a = 1\n[b]\nc = 2", "f.toml", ("a", "b"), Bad) == {
        "a": 1,
        "b": {"c": 2},
    }
    with pytest.raises(Bad, match=r"^f.toml: not valid TOML \("):
        load_toml_table("a =", "f.toml", ("a",), Bad)
    with pytest.raises(Bad, match=r"^f.toml: unknown key 'c'; expected only a, b$"):
        load_toml_table("d = 1\nc = 2", "f.toml", ("a", "b"), Bad)
