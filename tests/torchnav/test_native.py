"""The native sensor kernels (:mod:`torchnav.native`) against the torch fast paths.

- Smoke: the kernels build here (a C compiler is on every machine this project runs on).
- Known values: every distance equals the torch fast path's to 1e-12 relative on the fixed
  and random wall scenes, learning and arbitrary motions, other read-out widths.
- Batched equals single: a frame's distances do not depend on its batch, bit for bit.
- The environment: states, poses and rewards of a run are the same on either path.
- Exceptions and fallbacks: ``TORCHNAV_NATIVE=0``, a compiler that fails (warned once, the
  torch path used), mesh scenes (the torch path).
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest
import torch

from torchnav import native
from torchnav.camera import Camera
from torchnav.config import FlowConfig, StereoConfig
from torchnav.envs.navigation import NavigationEnv
from torchnav.kinematics import sample_free_poses
from torchnav.render import wall_geometry
from torchnav.scene import Scene, get_scene
from torchnav.sensors import FlowSensor, GroundTruthSensor, StereoSensor

sys.path.insert(0, str(Path(__file__).parent))
from test_fastpaths import _motions, _scenes

F64 = torch.float64
DIRS = (60.0, 0.0, -60.0)
HAVE_CC = shutil.which(os.environ.get("CC", "cc")) is not None


@pytest.fixture
def fresh(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    """A module state that has not tried to build yet, with its own cache folder."""
    monkeypatch.setattr(native, "_lib", None)
    monkeypatch.setattr(native, "_tried", False)
    monkeypatch.setattr(native, "_reason", "")
    monkeypatch.setenv("TORCHNAV_CACHE", str(tmp_path / "cache"))
    return tmp_path


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")
def test_native_smoke_builds_and_caches(fresh: Path) -> None:
    assert native.status() == {"native": True, "vector": True, "reason": ""}
    built = list((fresh / "cache").glob("_native-*.so"))
    assert len(built) == 1
    stamp = built[0].stat().st_mtime_ns
    native._tried = False  # a second process: reuses the cached build
    native._lib = None
    assert native.status()["native"]
    assert built[0].stat().st_mtime_ns == stamp


def _pair(scene: Scene, cam: Camera, stereo: StereoConfig, flow: FlowConfig):
    s = StereoSensor(scene, cam, DIRS, stereo)
    f = FlowSensor(scene, cam, DIRS, flow)
    one = torch.zeros(1, 3, dtype=F64)
    s.sense(one)
    f.sense(one, torch.zeros(1, dtype=F64), torch.zeros(1, dtype=F64))
    assert s._native is not None and f._native is not None
    return s, f


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")
@pytest.mark.parametrize("arbitrary", [False, True])
def test_native_known_values_equal_torch_fast_paths(tmp_path: Path, arbitrary: bool) -> None:
    gen = torch.Generator().manual_seed(23)
    for scene in _scenes(tmp_path):
        geom = wall_geometry(scene)
        assert geom is not None
        cam = Camera(mount_height=min(10.0, geom.height))
        poses = sample_free_poses(scene, 40, 5, inside=False)
        v, w = _motions(40, gen, arbitrary)
        s, f = _pair(scene, cam, StereoConfig(), FlowConfig())
        torch.testing.assert_close(s._native(poses), s._fast(poses), rtol=1e-12, atol=0)
        torch.testing.assert_close(f._native(poses, v, w), f._fast(poses, v, w), rtol=1e-12, atol=0)


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")
@pytest.mark.parametrize(
    "above",
    [
        False,
        pytest.param(
            True,  # a camera above the walls: ground truth still measures them
            marks=pytest.mark.xfail(
                strict=True,
                reason="tn_ground_truth (_native.c) still reads max_range for a camera above "
                "the walls; the torch path measures the walls (ground_truth_distances)",
            ),
        ),
    ],
)
def test_native_ground_truth_equals_torch_path(tmp_path: Path, above: bool) -> None:
    checked = 0
    for scene in _scenes(tmp_path):
        wall_height = wall_geometry(scene).height
        for height in (5.0, 10.0, 150.0):
            if (height > wall_height) != above:
                continue
            checked += 1
            gt = GroundTruthSensor(scene, Camera(mount_height=height), (75.0, 0.0, -33.0))
            poses = sample_free_poses(scene, 30, 3, inside=False)
            out = gt.sense(poses)
            assert gt._native
            ref = gt.caster.ground_truth(poses, gt._beta)
            torch.testing.assert_close(out, ref, rtol=1e-12, atol=0)
            torch.testing.assert_close(out, gt(poses), rtol=1e-9, atol=1e-9)
    assert checked


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")
def test_native_other_read_out_widths_and_offset() -> None:
    scene = get_scene("complex")
    poses = sample_free_poses(scene, 30, 9)
    v, w = _motions(30, torch.Generator().manual_seed(4), True)
    for k in (0, 2):
        s, f = _pair(
            scene, Camera(), StereoConfig(neighbours=k), FlowConfig(neighbours=k, offset=3.0)
        )
        torch.testing.assert_close(s._native(poses), s._fast(poses), rtol=1e-12, atol=0)
        torch.testing.assert_close(f._native(poses, v, w), f._fast(poses, v, w), rtol=1e-12, atol=0)


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")
def test_native_batched_equals_single() -> None:
    scene = get_scene("simple")
    poses = sample_free_poses(scene, 7, 2)
    v, w = _motions(7, torch.Generator().manual_seed(1), True)
    s, f = _pair(scene, Camera(), StereoConfig(), FlowConfig())
    bs, bf = s._native(poses), f._native(poses, v, w)
    for k in range(7):
        assert torch.equal(s._native(poses[k : k + 1])[0], bs[k])
        assert torch.equal(f._native(poses[k : k + 1], v[k : k + 1], w[k : k + 1])[0], bf[k])
    assert s.sense(poses[:0]).shape == (0, 3)  # an empty batch
    assert f.sense(poses[:0], v[:0], w[:0]).shape == (0, 3)


def _run(sensor: str, steps: int) -> tuple[list[int], torch.Tensor, torch.Tensor]:
    env = NavigationEnv("complex", sensor, seeds=[0, 1, 2])
    env.reset()
    gen = torch.Generator().manual_seed(9)
    states, rewards = [], []
    for _ in range(steps):
        acts = torch.where(
            torch.rand(3, generator=gen) < 0.6, 0, torch.randint(1, 3, (3,), generator=gen)
        )
        out = env.step(acts)
        states += out.observation.state.tolist()
        rewards.append(out.reward)
    return states, env.poses, torch.stack(rewards)


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")
@pytest.mark.parametrize("sensor", ["gt", "stereo", "flow"])
def test_native_environment_runs_like_the_torch_path(
    sensor: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    fast = _run(sensor, 150)
    monkeypatch.setenv("TORCHNAV_NATIVE", "0")
    slow = _run(sensor, 150)
    assert fast[0] == slow[0]
    assert torch.equal(fast[1], slow[1]) and torch.equal(fast[2], slow[2])


def test_native_disabled_by_environment(fresh: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TORCHNAV_NATIVE", "0")
    assert native.status() == {"native": False, "vector": False, "reason": "TORCHNAV_NATIVE=0"}
    s = StereoSensor(get_scene("simple"), Camera(), DIRS, StereoConfig())
    s.sense(torch.zeros(1, 3, dtype=F64))
    assert s._native is None
    assert not (fresh / "cache").exists()  # nothing was built


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")
def test_native_plain_build_where_the_vector_flags_fail(
    fresh: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without libmvec (here: a vector flag the compiler rejects) it builds without them;
    the scalar exp and log give the same distances to rounding."""
    scene = get_scene("complex")
    poses = sample_free_poses(scene, 12, 1)
    v, w = _motions(12, torch.Generator().manual_seed(8), True)
    vector = FlowSensor(scene, Camera(), DIRS, FlowConfig())
    vector.sense(poses, v, w)
    monkeypatch.setattr(native, "_VECTOR", ("-fno-such-flag-torchnav",))
    native._tried = False
    native._lib = None
    assert native.status() == {"native": True, "vector": False, "reason": ""}
    plain = FlowSensor(scene, Camera(), DIRS, FlowConfig())
    got, want = plain.sense(poses, v, w), vector.sense(poses, v, w)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=0)


def test_native_failed_build_warns_once_and_uses_torch(
    fresh: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fake = fresh / "fakecc"
    fake.write_text("#!/bin/sh\necho 'fakecc: cannot compile' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CC", str(fake))
    scene = get_scene("simple")
    poses = sample_free_poses(scene, 3, 0)
    with pytest.warns(RuntimeWarning, match="native sensor kernels unavailable.*cannot compile"):
        f = FlowSensor(scene, Camera(), DIRS, FlowConfig())
        out = f.sense(poses, torch.full((3,), 2.0, dtype=F64), torch.zeros(3, dtype=F64))
    assert f._native is None and out.shape == (3, 3) and torch.isfinite(out).all()
    st = native.status()
    assert not st["native"] and "cannot compile" in st["reason"]
    assert list((fresh / "cache").glob("*.so")) == []  # no half-written library left
    monkeypatch.setenv("CC", str(fresh / "missing-cc"))
    native._tried = False
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        assert not native.status()["native"]


def test_native_not_used_for_mesh_scenes() -> None:
    scene = get_scene("simple")
    tri = scene.triangles.clone()
    tri[-1, 1, 0] += 1e-3  # no longer a wall scene: the mesh renderer
    obj = Scene(tri, scene.walls, scene.spawn, "nudged")
    s = StereoSensor(obj, Camera(), DIRS, StereoConfig())
    s.sense(torch.zeros(1, 3, dtype=F64))
    assert s._native is None and s._fast is not None
    gt = GroundTruthSensor(obj, Camera(), DIRS)
    gt.sense(torch.zeros(1, 3, dtype=F64))
    assert gt._native is False  # the mesh caster
    assert math.isfinite(float(s.sense(torch.zeros(1, 3, dtype=F64))[0, 0]))


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")
@pytest.mark.parametrize("sensor", ["gt", "stereo", "flow"])
def test_native_environment_pickles_and_copies(sensor: str) -> None:
    """ctypes pointers do not pickle: a copy builds its own kernels and steps alike."""
    import copy
    import pickle

    env = NavigationEnv("complex", sensor, seeds=[0, 1])
    env.reset()
    env.step(torch.tensor([0, 1]))
    twins = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    want = env.step(torch.tensor([0, 2]))
    mine = env.truth._native if sensor == "gt" else env.sensor._native
    for twin in twins:
        kernel = twin.truth._native if sensor == "gt" else twin.sensor._native
        assert kernel and kernel is not mine
        got = twin.step(torch.tensor([0, 2]))
        assert torch.equal(got.observation.distances, want.observation.distances)
        assert torch.equal(got.observation.state, want.observation.state)


def test_native_cache_folder_falls_back_to_the_temp_dir(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.delenv("TORCHNAV_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert native._cache_dir() == tmp_path / "xdg" / "torchnav"
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))  # ~/.cache cannot be created
    assert native._cache_dir().parent == Path(tempfile.gettempdir())


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")
def test_native_more_directions_than_columns() -> None:
    """12 directions on an 8 x 8 image: more column samples (L H) than pixels (H W)."""
    cam = Camera(width=8, height=8)
    dirs = tuple(float(d) for d in range(-55, 56, 10))  # 12 directions
    scene = get_scene("complex")
    poses = sample_free_poses(scene, 10, 2)
    v, w = _motions(10, torch.Generator().manual_seed(5), True)
    s = StereoSensor(scene, cam, dirs, StereoConfig())
    f = FlowSensor(scene, cam, dirs, FlowConfig())
    out_s, out_f = s.sense(poses), f.sense(poses, v, w)
    assert s._native is not None and f._native is not None and out_f.shape == (10, 12)
    torch.testing.assert_close(out_s, s._fast(poses), rtol=1e-12, atol=0)
    torch.testing.assert_close(out_f, f._fast(poses, v, w), rtol=1e-12, atol=0)
    torch.testing.assert_close(out_f, f.read(poses, v, w).distances, rtol=1e-9, atol=1e-12)
