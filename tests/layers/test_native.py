"""How the native backend is built and loaded (layers.native).

- It builds here (a C compiler is on every machine this project runs on) and is cached.
- Only private files are loaded: a library planted in the cache by another user, or one
  that others can write, is refused and rebuilt; a cache folder that is not the user's own
  is not used.
- Without libmvec (or with the vector build switched off) the plain build gives the same
  distances to rounding; a compiler that fails leaves the backend unavailable (``auto``
  then runs ``torch``), with the reason in :func:`layers.native.status`.
- The C structure is filled by field name from the header: a missing or unknown field is
  an error.
"""

from __future__ import annotations

import math
import os
import pickle
import shutil
import stat
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from layers import FlowPerception, StereoPerception, native
from layers.native import CStruct, NativeBuildError

HAVE_CC = shutil.which(os.environ.get("CC", "cc")) is not None
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")
DATA = Path(__file__).parent / "data" / "fig3_reference.npz"


@pytest.fixture
def forgetful() -> Iterator[None]:
    """Nothing loaded before the test, and what it loaded forgotten after it."""
    native.forget_libraries()
    yield
    native.forget_libraries()


@pytest.fixture
def fresh(forgetful: None, monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """A module state that has not tried to build yet, with its own cache folder."""
    monkeypatch.setenv("TORCHNAV_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _fig3() -> tuple[StereoPerception, FlowPerception, dict[str, torch.Tensor]]:
    a = {k: torch.from_numpy(np.array(v)) for k, v in np.load(DATA).items()}
    f = 0.5 / math.tan(math.radians(70.0))
    return StereoPerception(a["x"], a["y"], f), FlowPerception(a["x"], a["y"], f), a


def _distances(backend: str) -> tuple[torch.Tensor, torch.Tensor]:
    stereo, flow, a = _fig3()
    valid = a["valid"][None].expand(3, 50, 50)
    disp = a["disparity"][None] * torch.tensor([1.0, 0.8, 1.3], dtype=torch.float64).view(3, 1, 1)
    # yaw rates 30, 18, 60 deg/frame: on bank entries, not halfway (a tie rounding breaks)
    fl = a["flow"][None] * torch.tensor([1.0, 0.6, 2.0], dtype=torch.float64).view(3, 1, 1, 1)
    return stereo.distances(disp, valid, backend=backend), flow.distances(
        fl, valid, backend=backend
    )


@needs_cc
def test_builds_caches_and_loads_only_private_files(fresh: Path) -> None:
    assert native.status() == {"native": True, "vector": True, "reason": ""}
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o700  # the cache folder is made private
    (lib,) = fresh.glob("layers-native-*.so")
    assert stat.S_IMODE(lib.stat().st_mode) & 0o022 == 0
    stamp = lib.stat().st_mtime_ns
    native.forget_libraries()  # a second process reuses the cached build
    assert native.available() and lib.stat().st_mtime_ns == stamp


@needs_cc
def test_a_library_others_can_write_is_refused_and_rebuilt(fresh: Path) -> None:
    assert native.available()
    (lib,) = fresh.glob("layers-native-*.so")
    lib.unlink()  # (never rewrite a loaded library in place)
    lib.write_bytes(b"not a library: loading this would fail")
    lib.chmod(0o777)  # writable by everyone: anybody could have planted it
    native.forget_libraries()
    with pytest.warns(RuntimeWarning, match="not a private file of this user"):
        assert native.available()
    assert stat.S_IMODE(lib.stat().st_mode) & 0o022 == 0 and lib.stat().st_size > 1000
    want = _distances("torch")
    for got, ref in zip(_distances("native"), want, strict=True):
        torch.testing.assert_close(got, ref, rtol=1e-9, atol=1e-12)


@needs_cc
@pytest.mark.skipif(not hasattr(os, "getuid") or os.getuid() != 0, reason="needs root to chown")
def test_a_library_planted_by_another_user_is_never_loaded(fresh: Path) -> None:
    """A library of another owner under the expected name: refused, rebuilt as our own."""
    assert native.available()
    (lib,) = fresh.glob("layers-native-*.so")
    planted = fresh.parent / "planted.c"
    planted.write_text(
        "#include <stdlib.h>\n__attribute__((constructor)) static void boom(void) { exit(99); }\n"
    )
    lib.unlink()
    os.system(f"cc -shared -fPIC -o {lib} {planted}")
    os.chown(lib, 65534, 65534)  # owned by 'nobody'
    lib.chmod(0o755)
    native.forget_libraries()
    with pytest.warns(RuntimeWarning, match="not a private file"):
        assert native.available()  # a load of the planted file would have exited the process
    assert lib.stat().st_uid == os.getuid()


@needs_cc
def test_a_cache_folder_of_others_is_not_used(
    forgetful: None, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)  # e.g. a folder under /tmp that every user can write
    monkeypatch.setenv("TORCHNAV_CACHE", str(shared))
    assert native.cache_dir() is None
    assert native.available()  # built into a private folder of this process instead
    assert list(shared.iterdir()) == []
    monkeypatch.delenv("TORCHNAV_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert native.cache_dir() == tmp_path / "xdg" / "torchnav"
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))  # the cache cannot be created
    assert native.cache_dir() is None


@needs_cc
def test_plain_build_gives_the_same_distances(fresh: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Without libmvec's vector exp/log (forced here) the scalar build agrees to rounding."""
    vector = _distances("native")
    monkeypatch.setenv("TORCHNAV_NATIVE_VECTOR", "0")
    native.forget_libraries()
    assert native.status() == {"native": True, "vector": False, "reason": ""}
    for got, want in zip(_distances("native"), vector, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-12, atol=0)


def test_disabled_or_failed_builds_leave_the_torch_backend(
    fresh: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("TORCHNAV_NATIVE", "0")
    assert native.status() == {"native": False, "vector": False,
                               "reason": "disabled by TORCHNAV_NATIVE=0"}  # fmt: skip
    with pytest.raises(ValueError, match=r"backend: 'native' is not available \(disabled"):
        _distances("native")
    assert not fresh.exists()  # nothing was built
    monkeypatch.delenv("TORCHNAV_NATIVE")
    fake = fresh.parent / "fakecc"
    fake.write_text("#!/bin/sh\necho 'fakecc: cannot compile' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CC", str(fake))
    st = native.status()
    assert not st["native"] and "cannot compile" in st["reason"]
    assert list(fresh.glob("*.so")) == []  # no half-written library left
    auto = _distances("auto")  # auto runs the torch backend
    for got, want in zip(auto, _distances("torch"), strict=True):
        assert torch.equal(got, want)
    monkeypatch.setenv("CC", str(fresh.parent / "missing-cc"))
    native.forget_libraries()
    assert "no C compiler" in native.status()["reason"]


@needs_cc
def test_structure_fields_are_filled_by_name() -> None:
    ffi, _ = native.library()
    fields = [name for name, _ in ffi.typeof("tn_bank").fields]
    values = {"n": 3, "k": 1, "bank": np.zeros(3), "step": 1.0, "scale": 0.5, "q": 0.1}
    s = CStruct(ffi, "tn_bank", values)
    assert s.ptr.n == 3 and s.ptr.scale == 0.5 and fields == list(values)
    with pytest.raises(NativeBuildError, match=r"fields \['q'\] not given"):
        CStruct(ffi, "tn_bank", {k: v for k, v in values.items() if k != "q"})
    with pytest.raises(NativeBuildError, match=r"\['extra'\] not in the header"):
        CStruct(ffi, "tn_bank", {**values, "extra": 1})


@needs_cc
def test_kernels_pickle_and_split_batches_over_threads() -> None:
    _, flow, a = _fig3()
    valid = a["valid"][None].expand(64, 50, 50)
    fl = a["flow"][None].expand(64, 2, 50, 50)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        batch = flow.distances(fl, valid, backend="native")
    finally:
        torch.set_num_threads(before)
    one = flow.distances(fl[:1], valid[:1], backend="native")
    assert torch.equal(batch, one.expand(64, 3))
    twin = pickle.loads(pickle.dumps(flow))
    assert torch.equal(twin.distances(fl[:2], valid[:2], backend="native"), batch[:2])
