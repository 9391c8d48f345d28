"""Every fast path equals its reference path.

- The walls renderer (``method="walls"``) against the general mesh path: identical validity,
  depth to 1e-9, on the fixed scenes and random TOML wall scenes (poses inside and outside
  the rooms, several wall and camera heights, float32 too); the 2-D ground truth likewise.
- Collisions of straight moves (no arc sub-segments, stacked distances, bounding-box
  pre-check) against the polyline test of ``step_path`` and a verbatim copy of the original
  segment test.
- The sensors on every backend (``sensor(...)``: column-cropped stereo, flow with eq. 9 by
  rows and windowed curves, in torch and in C) against ``read`` — render, signal and the
  ``layers`` reference pipeline on the whole image — and against each other; the C walls
  renderer against the torch walls path.
- The environment's cached step against a step written with the public functions only, and
  on every backend.
- The environment's C step against its torch step, bit for bit (simple, complex, l_room;
  collisions, truncations, resets, sensors, perturbations, bad actions), and the cases where
  it is declined.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from layers import DEFAULT_DIRECTIONS_DEG as DIRS  # the visual directions of the paper, deg
from layers import FlowParams, StereoParams
from torchnav.camera import Camera
from torchnav.caster import SceneCaster, native_status
from torchnav.config import EnvConfig
from torchnav.envs.navigation import NavigationEnv, Observation, state_index
from torchnav.kinematics import (
    point_segment_distance,
    sample_free_poses,
    segment_hits_walls,
    step_collides,
    step_path,
    step_poses,
    straight_collides,
    wall_boxes,
)
from torchnav.perturb import PerturbConfig
from torchnav.render import RenderError, ground_truth_distances, render_depth, wall_geometry
from torchnav.scene import Scene, get_scene, load_scene, parse_obj
from torchnav.sensors import FlowSensor, GroundTruthSensor, StereoSensor

F64 = torch.float64
CAM = Camera()
BACKENDS = ("native", "torch")
needs_native = pytest.mark.skipif(
    not native_status()["native"], reason="native code does not build here"
)


def _toml_scene(tmp_path: Path, k: int, gen: torch.Generator) -> Scene:
    """A random TOML wall scene: a box with random inner walls (some leaving it)."""
    n = 2 + k
    inner = (torch.rand(n, 4, generator=gen, dtype=F64) * 100 - 50).round(decimals=3).tolist()
    half = 40 + 5 * k
    box = [
        [-half, -half, half, -half],
        [half, -half, half, half],
        [half, half, -half, half],
        [-half, half, -half, -half],
    ]
    walls = ([] if k % 3 == 2 else box) + inner  # some scenes are open (no box)
    height = [100.0, 12.5, 30.0, 9.0][k % 4]
    lines = ["walls = ["] + [f"  [{a}, {b}, {c}, {d}]," for a, b, c, d in walls] + ["]"]
    lines.append(f"wall_height = {height}")
    path = tmp_path / f"random_{k}.toml"
    path.write_text("\n".join(lines) + "\n")
    return load_scene(path)


def _poses(n: int, lo: float, hi: float, gen: torch.Generator) -> torch.Tensor:
    u = torch.rand(n, 3, generator=gen, dtype=F64)
    return torch.stack(
        [lo + (hi - lo) * u[:, 0], lo + (hi - lo) * u[:, 1], 2 * math.pi * u[:, 2]], 1
    )


def _scenes(tmp_path: Path) -> list[Scene]:
    gen = torch.Generator().manual_seed(7)
    return [get_scene(n) for n in ("fig3", "simple", "complex")] + [
        _toml_scene(tmp_path, k, gen) for k in range(6)
    ]


# --------------------------------------------------------------------------- renderer


def test_wall_geometry_detects_wall_scenes_only(tmp_path: Path) -> None:
    for scene in _scenes(tmp_path):
        geom = wall_geometry(scene)
        assert geom is not None, scene.name
        assert torch.equal(geom.walls, scene.walls)
    simple = get_scene("simple")
    moved = simple.triangles.clone()
    moved[-1, 0, 1] = 0.5  # a floor corner lifted: not a flat floor any more
    assert wall_geometry(Scene(moved, simple.walls, simple.spawn)) is None
    obj = "v -10 0 -10\nv 10 0 -10\nv 10 5 10\nv -10 5 10\nf 1 2 3\nf 1 3 4\n"
    tri = parse_obj(obj)
    ramp = Scene(tri, torch.tensor([[-10.0, -10.0, 10.0, -10.0]], dtype=F64), (-5, -5, 5, 5))
    assert wall_geometry(ramp) is None
    with pytest.raises(RenderError, match="walls"):
        render_depth(ramp, torch.zeros(1, 3, dtype=F64), method="walls")
    with pytest.raises(RenderError, match="method"):
        render_depth(simple, torch.zeros(1, 3, dtype=F64), method="fast")


def test_walls_render_equals_mesh_on_fixed_and_random_scenes(tmp_path: Path) -> None:
    gen = torch.Generator().manual_seed(11)
    checked = 0
    for scene in _scenes(tmp_path):
        geom = wall_geometry(scene)
        assert geom is not None
        inside = sample_free_poses(scene, 12, 3, inside=False)
        anywhere = _poses(12, -70.0, 70.0, gen)  # also outside the rooms, open scenes
        for hcam in (min(10.0, geom.height), geom.height):
            cam = Camera(mount_height=hcam, width=36, height=31)
            for poses in (inside, anywhere):
                d_mesh, v_mesh = render_depth(scene, poses, cam, method="mesh")
                d_walls, v_walls = render_depth(scene, poses, cam, method="walls")
                assert torch.equal(v_mesh, v_walls), (scene.name, hcam)
                assert torch.allclose(d_walls, d_mesh, rtol=1e-9, atol=1e-9), (scene.name, hcam)
                assert torch.equal(d_walls == 0, ~v_walls)
                checked += int(v_mesh.sum())
    assert checked > 50_000


def test_walls_render_float32_and_auto_fallback() -> None:
    scene = get_scene("complex")
    poses = sample_free_poses(scene, 16, 5)
    d64, v64 = render_depth(scene, poses, method="mesh")
    d32, v32 = render_depth(scene, poses.float(), method="walls")
    assert d32.dtype == torch.float32
    assert (v32 != v64).double().mean() < 1e-3  # float32 rounding may flip a grazing ray
    both = v32 & v64
    assert torch.allclose(d32[both].double(), d64[both], rtol=1e-5)
    # a camera above the walls: auto takes the mesh path (and agrees with it)
    high = Camera(mount_height=150.0, width=20, height=20)
    d_auto, v_auto = render_depth(scene, poses, high)
    d_mesh, v_mesh = render_depth(scene, poses, high, method="mesh")
    assert torch.equal(v_auto, v_mesh) and torch.equal(d_auto, d_mesh)
    with pytest.raises(RenderError, match="no higher"):
        render_depth(scene, poses, high, method="walls")


def test_walls_ground_truth_equals_triangle_cast(tmp_path: Path) -> None:
    gen = torch.Generator().manual_seed(13)
    dirs = (60.0, 0.0, -60.0, 17.0, -89.0, 180.0)
    for scene in _scenes(tmp_path):
        poses = torch.cat(
            [sample_free_poses(scene, 32, 1, inside=False), _poses(32, -70.0, 70.0, gen)]
        )
        for hcam in (10.0, 95.0, 150.0):
            cam = Camera(mount_height=hcam)
            ref = ground_truth_distances(scene, poses, cam, dirs, method="mesh")
            fast = ground_truth_distances(scene, poses, cam, dirs, method="walls")
            assert torch.allclose(fast, ref, rtol=1e-9, atol=1e-9), (scene.name, hcam)


# --------------------------------------------------------------------------- kinematics


def _reference_hits(p: torch.Tensor, q: torch.Tensor, w: torch.Tensor, eps: float = 1e-9):
    """The original segment test, four separate point-segment distances (verbatim)."""

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    p1, q1 = p[:, None, :], q[:, None, :]
    a, b = w[None, :, 0:2], w[None, :, 2:4]
    d = q1 - p1
    e = b - a
    o1 = torch.sign(cross(d, a - p1))
    o2 = torch.sign(cross(d, b - p1))
    o3 = torch.sign(cross(e, p1 - a))
    o4 = torch.sign(cross(e, q1 - a))
    proper = (o1 * o2 < 0) & (o3 * o4 < 0)
    dist = torch.minimum(
        torch.minimum(point_segment_distance(a, p1, q1), point_segment_distance(b, p1, q1)),
        torch.minimum(point_segment_distance(p1, a, b), point_segment_distance(q1, a, b)),
    )
    return (proper | (dist <= eps)).any(dim=1)


def test_segment_test_equals_original_bitwise() -> None:
    gen = torch.Generator().manual_seed(0)
    hits = 0
    for trial in range(60):
        # lattice points make touching, collinear and end-point cases common
        p = (torch.rand(40, 2, generator=gen, dtype=F64) * 10).round() / 2
        q = (torch.rand(40, 2, generator=gen, dtype=F64) * 10).round() / 2
        if trial % 2:
            q = p + torch.rand(40, 2, generator=gen, dtype=F64)
        w = (torch.rand(6, 4, generator=gen, dtype=F64) * 10).round() / 2
        ref = _reference_hits(p, q, w)
        assert torch.equal(segment_hits_walls(p, q, w), ref)
        hits += int(ref.sum())
    assert 200 < hits < 2300


def test_straight_moves_equal_the_polyline_test() -> None:
    """arm = 0: the forward segment alone gives what the path's sub-segments give."""
    gen = torch.Generator().manual_seed(1)
    walls = get_scene("complex").walls
    poses = torch.cat(
        [_poses(300, -46.0, 46.0, gen), sample_free_poses(get_scene("complex"), 100, 2)]
    )
    fwd = torch.rand(poses.shape[0], generator=gen, dtype=F64) * 15
    turn = (torch.rand(poses.shape[0], generator=gen, dtype=F64) - 0.5) * 2
    fwd[::3] = 0.0
    path = step_path(poses, fwd, turn, 0.0, 8)
    b, n, _ = path.shape
    ref = _reference_hits(path[:, :-1].reshape(-1, 2), path[:, 1:].reshape(-1, 2), walls)
    ref = ref.reshape(b, n - 1).any(dim=1)
    assert torch.equal(step_collides(poses, fwd, turn, walls), ref)
    assert torch.equal(straight_collides(poses, fwd, walls), ref)
    assert torch.equal(straight_collides(poses, fwd, walls, boxes=wall_boxes(walls)), ref)
    far = torch.tensor([[0.0, 0.0, 0.3]], dtype=F64)  # far from every wall: the box test
    assert not bool(straight_collides(far, fwd[:1], walls, boxes=wall_boxes(walls)).any())
    assert 20 < int(ref.sum()) < 300


# --------------------------------------------------------------------------- sensors


def _motions(n: int, gen: torch.Generator, arbitrary: bool) -> tuple[torch.Tensor, torch.Tensor]:
    a = torch.arange(n) % 3
    v = torch.where(a == 0, 2.0, 0.0).to(F64)
    turn = math.radians(30.0)
    w = torch.where(a == 1, turn, torch.where(a == 2, -turn, 0.0)).to(F64)
    if arbitrary:  # off-bank yaw rates and mixed motions too
        v = torch.rand(n, generator=gen, dtype=F64) * 4 - 0.5
        w = torch.deg2rad(torch.rand(n, generator=gen, dtype=F64) * 140 - 70)
    return v, w


@pytest.mark.parametrize("arbitrary", [False, True])
def test_sensors_on_every_backend_equal_the_reference(tmp_path: Path, arbitrary: bool) -> None:
    gen = torch.Generator().manual_seed(17)
    scenes = _scenes(tmp_path)
    for scene in scenes[1:3] + scenes[3:9:2]:
        geom = wall_geometry(scene)
        assert geom is not None
        cam = Camera(mount_height=min(10.0, geom.height))
        poses = sample_free_poses(scene, 24, 4, inside=False)
        v, w = _motions(24, gen, arbitrary)
        ref_gt = ground_truth_distances(scene, poses, cam, DIRS, method="mesh")
        ref_s = StereoSensor(scene, cam, DIRS).read(poses, method="mesh").distances
        ref_f = FlowSensor(scene, cam, DIRS).read(poses, v, w, method="mesh").distances
        for backend in BACKENDS:
            native = None if backend == "native" else False
            gt = GroundTruthSensor(scene, cam, DIRS, native)
            assert torch.allclose(gt(poses), ref_gt, rtol=1e-9, atol=1e-9)
            stereo = StereoSensor(scene, cam, DIRS, backend=backend)
            assert torch.allclose(stereo(poses), ref_s, rtol=1e-9, atol=1e-12), backend
            flow = FlowSensor(scene, cam, DIRS, backend=backend)
            assert torch.allclose(flow(poses, v, w), ref_f, rtol=1e-9, atol=1e-12), backend


def test_window_reaches_the_read_out_beyond_the_bank(tmp_path: Path) -> None:
    """One frame whose 60-deg ranges all lie beyond the bank's top (100 cm): the curve's
    argmax is the last entry and its neighbour must be evaluated too (the torch backend
    shares one window width among the curves of a batch, so it could go wrong only where no
    other curve widened it: one direction)."""
    scene = _scenes(tmp_path)[7]  # random_4
    cam = Camera(mount_height=min(10.0, wall_geometry(scene).height))
    pose = torch.tensor([[57.54771313022199, 39.094752280209676, 1.6503812905003568]], dtype=F64)
    v = torch.tensor([1.4396135143917421], dtype=F64)
    w = torch.tensor([0.3316245276918869], dtype=F64)
    ref = FlowSensor(scene, cam, DIRS).read(pose, v, w, method="mesh").distances
    assert 97.0 < float(ref[0, 0]) < 99.0  # read out between the last two entries
    for backend in BACKENDS:
        flow = FlowSensor(scene, cam, DIRS, backend=backend)
        assert torch.allclose(flow(pose, v, w), ref, rtol=1e-9)
        one = FlowSensor(scene, cam, DIRS[:1], backend=backend)
        assert torch.allclose(one(pose, v, w), ref[:, :1], rtol=1e-9)


def test_sensors_other_parameters_and_mesh_scenes(tmp_path: Path) -> None:
    """Read-out width 2 (the general |V| window), and an OBJ scene (mesh path rendering)."""
    scene = get_scene("simple")
    poses = sample_free_poses(scene, 24, 6)
    v, w = _motions(24, torch.Generator().manual_seed(2), True)
    # the same box as an OBJ mesh with one vertex nudged: no longer a wall scene
    tri = scene.triangles.clone()
    tri[-1, 1, 0] += 1e-3
    obj = Scene(tri, scene.walls, scene.spawn, "nudged")
    assert wall_geometry(obj) is None
    assert not SceneCaster(obj, CAM).native
    for backend in BACKENDS:
        flow = FlowSensor(scene, CAM, DIRS, FlowParams(neighbors=2, depth_neighbors=2),
                          backend=backend)  # fmt: skip
        assert torch.allclose(flow(poses, v, w), flow.read(poses, v, w).distances, rtol=1e-9)
        stereo = StereoSensor(scene, CAM, DIRS, StereoParams(neighbors=2), backend=backend)
        assert torch.allclose(stereo(poses), stereo.read(poses).distances, rtol=1e-9)
        stereo = StereoSensor(obj, CAM, DIRS, backend=backend)
        assert torch.allclose(stereo(poses), stereo.read(poses).distances, rtol=1e-9)
        flow = FlowSensor(obj, CAM, DIRS, backend=backend)
        assert torch.allclose(flow(poses, v, w), flow.read(poses, v, w).distances, rtol=1e-9)
    gt = GroundTruthSensor(obj, CAM, DIRS)
    ref = ground_truth_distances(obj, poses, CAM, DIRS)
    assert torch.allclose(gt(poses), ref, rtol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("sensor", ["gt", "stereo", "flow"])
def test_sensors_do_not_depend_on_the_batch(sensor: str, backend: str) -> None:
    scene = get_scene("complex")
    poses = sample_free_poses(scene, 9, 8)
    v, w = _motions(9, torch.Generator().manual_seed(3), False)
    if sensor == "gt":
        one = GroundTruthSensor(scene, CAM, DIRS, None if backend == "native" else False)
    else:
        cls = StereoSensor if sensor == "stereo" else FlowSensor
        one = cls(scene, CAM, DIRS, backend=backend)
    batch = one(poses, v, w)
    for k in range(9):
        assert torch.equal(one(poses[k : k + 1], v[k : k + 1], w[k : k + 1])[0], batch[k])
    assert one(poses[:0], v[:0], w[:0]).shape == (0, 3)  # an empty batch


@needs_native
def test_native_walls_renderer_equals_the_torch_walls_path(tmp_path: Path) -> None:
    gen = torch.Generator().manual_seed(19)
    for scene in _scenes(tmp_path):
        geom = wall_geometry(scene)
        cam = Camera(mount_height=min(10.0, geom.height), width=30, height=27)
        c, t = SceneCaster(scene, cam), SceneCaster(scene, cam, native=False)
        assert c.native and not t.native
        poses = torch.cat([sample_free_poses(scene, 16, 3, inside=False), _poses(16, -70, 70, gen)])
        for columns in (None, [0, 3, 4, 5, 29]):
            dn, vn = c.render(poses, columns)
            dt, vt = t.render(poses, columns)
            assert torch.equal(vn, vt), scene.name
            torch.testing.assert_close(dn, dt, rtol=1e-12, atol=0)
        beta = torch.deg2rad(torch.tensor([75.0, 0.0, -33.0, 180.0], dtype=F64))
        for height in (5.0, 10.0, 150.0):  # 150: above the walls, nothing is seen
            hc = Camera(mount_height=height)
            got = SceneCaster(scene, hc).ground_truth(poses, beta)
            want = SceneCaster(scene, hc, native=False).ground_truth(poses, beta)
            torch.testing.assert_close(got, want, rtol=1e-12, atol=0)


@needs_native
def test_more_directions_than_columns() -> None:
    """12 directions on an 8 x 8 image: more column samples (L H) than pixels (H W)."""
    cam = Camera(width=8, height=8)
    dirs = tuple(float(d) for d in range(-55, 56, 10))  # 12 directions
    scene = get_scene("complex")
    poses = sample_free_poses(scene, 10, 2)
    v, w = _motions(10, torch.Generator().manual_seed(5), True)
    outs = {
        b: (
            StereoSensor(scene, cam, dirs, backend=b)(poses),
            FlowSensor(scene, cam, dirs, backend=b)(poses, v, w),
        )
        for b in BACKENDS
    }
    assert outs["native"][1].shape == (10, 12)
    torch.testing.assert_close(outs["native"][0], outs["torch"][0], rtol=1e-12, atol=0)
    torch.testing.assert_close(outs["native"][1], outs["torch"][1], rtol=1e-12, atol=0)
    ref = FlowSensor(scene, cam, dirs).read(poses, v, w).distances
    torch.testing.assert_close(outs["native"][1], ref, rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- environment


def _reference_step(env: NavigationEnv, actions: torch.Tensor):
    """One step written with the public, validated functions (the original step)."""
    r = env._robot_state
    cfg = env.config
    move = env.action_table[actions]
    new_poses = step_poses(r.poses, move[:, 0], move[:, 1], arm=env.arm)
    moved = (new_poses[:, :2] != r.poses[:, :2]).any(dim=1)
    collided = torch.zeros(env.num_envs, dtype=torch.bool)
    if moved.any():
        collided[moved] = step_collides(
            r.poses[moved], move[moved, 0], move[moved, 1], env.scene.walls, arm=env.arm
        )
    reward = torch.where(actions != 0, cfg.turn_reward, 0.0).to(F64)
    reward = reward + torch.where(collided, cfg.collision_reward, 0.0)
    r.poses = torch.where(collided[:, None], r.poses, new_poses)
    r.steps = r.steps + 1
    true = ground_truth_distances(env.scene, r.poses, env.camera, cfg.directions_deg, method="mesh")
    if env.sensor_name == "gt":
        sensed = true
    elif env.sensor_name == "stereo":
        sensed = env.sensor.read(r.poses, method="mesh").distances
    else:
        sensed = env.sensor.read(r.poses, move[:, 0], move[:, 1], method="mesh").distances
    obs = Observation(sensed, state_index(sensed, cfg.bin_edges), true)
    done = collided | (r.steps >= cfg.max_steps)
    return obs, reward, collided, done


@pytest.mark.parametrize("sensor", ["gt", "stereo", "flow"])
@pytest.mark.parametrize("scene", ["simple", "complex"])
def test_env_fast_step_equals_reference_step(scene: str, sensor: str) -> None:
    """Same states, poses, rewards and collisions; distances to 1e-9 (no resets between)."""
    fast = NavigationEnv(scene, sensor, seeds=[3, 4, 5], auto_reset=False)
    ref = NavigationEnv(scene, sensor, seeds=[3, 4, 5], auto_reset=False)
    fast.reset()
    ref.reset()
    gen = torch.Generator().manual_seed(5)
    steps = 60 if sensor == "gt" else 25
    collisions = 0
    for _ in range(steps):
        acts = torch.where(
            torch.rand(3, generator=gen) < 0.7, 0, torch.randint(1, 3, (3,), generator=gen)
        )
        out = fast.step(acts)
        obs, reward, collided, done = _reference_step(ref, acts)
        assert torch.equal(fast.poses, ref.poses)
        assert torch.equal(out.reward, reward) and torch.equal(out.terminated, collided)
        assert torch.equal(out.observation.state, obs.state)
        assert torch.allclose(out.observation.distances, obs.distances, rtol=1e-9, atol=1e-12)
        assert torch.allclose(out.observation.true_distances, obs.true_distances, rtol=1e-9)
        collisions += int(collided.sum())
        if bool(done.any()):  # start both again from the same fresh poses
            fresh = fast.reset_where(done)
            ref._robot_state.poses[done] = fast.poses[done]
            ref._robot_state.steps[done] = 0
            assert fresh.state.shape[0] == int(done.sum())


def _run(sensor: str, steps: int, backend: str) -> tuple[list[int], torch.Tensor, torch.Tensor]:
    env = NavigationEnv("complex", sensor, seeds=[0, 1, 2], backend=backend)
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


@needs_native
@pytest.mark.parametrize("sensor", ["gt", "stereo", "flow"])
def test_environment_runs_alike_on_every_backend(sensor: str) -> None:
    fast = _run(sensor, 150, "native")
    slow = _run(sensor, 150, "torch")
    assert fast[0] == slow[0]
    assert torch.equal(fast[1], slow[1]) and torch.equal(fast[2], slow[2])


@pytest.mark.parametrize("sensor", ["gt", "stereo", "flow"])
def test_environment_pickles_and_copies(sensor: str) -> None:
    """C structures do not pickle: a copy builds its own and steps alike."""
    import copy
    import pickle

    env = NavigationEnv("complex", sensor, seeds=[0, 1])
    env.reset()
    env.step(torch.tensor([0, 1]))
    twins = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    want = env.step(torch.tensor([0, 2]))
    for twin in twins:
        got = twin.step(torch.tensor([0, 2]))
        assert torch.equal(got.observation.distances, want.observation.distances)
        assert torch.equal(got.observation.state, want.observation.state)


# --------------------------------------------------------------------------- the C step

_L_ROOM = Path(__file__).resolve().parents[2] / "torchnav" / "scenes" / "l_room.toml"


def _step_twins(scene: str, sensor: str, **kw) -> tuple[NavigationEnv, NavigationEnv]:
    """Two equal environments: the C step and the torch step (the same sensors)."""
    spec = str(_L_ROOM) if scene == "l_room" else scene
    native = NavigationEnv(spec, sensor, seeds=[7, 8, 9, 10], **kw)
    ref = NavigationEnv(spec, sensor, seeds=[7, 8, 9, 10], **kw)
    ref._use_native = False  # the reference: NavigationEnv.step's torch path
    native.reset()
    ref.reset()
    assert ref._native_step() is None
    return native, ref


def _assert_same(a, b) -> None:
    if isinstance(a, tuple):
        assert type(a) is type(b) and len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    else:  # the same dtype, shape and bits (NaN where the other has NaN)
        assert a.dtype == b.dtype and a.shape == b.shape
        assert torch.equal(a.view(torch.int64) if a.dtype == F64 else a,
                           b.view(torch.int64) if b.dtype == F64 else b)  # fmt: skip


@needs_native
@pytest.mark.parametrize("scene", ["simple", "complex", "l_room"])
def test_native_step_equals_the_torch_step_bitwise(scene: str) -> None:
    """Poses, rewards, flags, states, odometers, truth: bit for bit over many random steps
    with collisions, truncations and automatic resets."""
    cfg = EnvConfig(max_steps=12)
    native, ref = _step_twins(scene, "gt", config=cfg)
    assert native._native_step() is not None
    gen = torch.Generator().manual_seed(11)
    collided = truncated = 0
    for _ in range(400):
        acts = torch.where(
            torch.rand(4, generator=gen) < 0.6, 0, torch.randint(1, 3, (4,), generator=gen)
        )
        got, want = native.step(acts), ref.step(acts)
        _assert_same(tuple(got), tuple(want))
        _assert_same(native.poses, ref.poses)
        for name in ("odometer", "steps", "epochs", "finished"):
            _assert_same(getattr(native._robot_state, name), getattr(ref._robot_state, name))
        collided += int(want.terminated.sum())
        truncated += int(want.truncated.sum())
    assert collided > 5 and truncated > 5


@needs_native
@pytest.mark.parametrize(
    ("sensor", "perturb"),
    [
        ("stereo", None),
        ("flow", None),
        ("stereo", PerturbConfig(disparity_sigma_px=0.3, dropout=0.1, pitch_deg=2.0)),
        ("flow", PerturbConfig(flow_sigma_px=0.2, height_error_cm=0.5)),
    ],
)
def test_native_step_with_a_sensor_equals_the_torch_step(
    sensor: str, perturb: PerturbConfig | None
) -> None:
    """The step does not perturb (the sensor does, with its streams): bit for bit."""
    native, ref = _step_twins("complex", sensor, perturb=perturb)
    assert native._native_step() is not None
    gen = torch.Generator().manual_seed(12)
    for _ in range(25):
        acts = torch.randint(0, 3, (4,), generator=gen)
        _assert_same(tuple(native.step(acts)), tuple(ref.step(acts)))


@needs_native
def test_native_step_rejects_what_the_torch_step_rejects() -> None:
    native, ref = _step_twins("simple", "gt")
    for bad in ([0, 1, 3, 0], [-1, 0, 0, 0], [0, 0, 0, 9]):
        errors = []
        for env in (native, ref):
            with pytest.raises(ValueError) as err:
                env.step(torch.tensor(bad))
            errors.append(str(err.value))
        assert errors[0] == errors[1] and "0..2" in errors[0]
    _assert_same(native.poses, ref.poses)  # nothing moved
    _assert_same(tuple(native.step(torch.tensor([0, 1, 2, 0]))),
                 tuple(ref.step(torch.tensor([0, 1, 2, 0]))))  # fmt: skip


@pytest.mark.parametrize(
    "kw",
    [
        {"backend": "torch"},
        {"backend": "reference"},
        {"config": EnvConfig(mounted_camera=True)},
    ],
)
def test_native_step_declined_where_unsupported(kw) -> None:
    env = NavigationEnv("simple", "gt", seeds=[0, 1], **kw)
    env.reset()
    assert env._native_step() is None
    env.step(torch.tensor([0, 1]))


@needs_native
def test_native_states_equal_state_index_at_the_edges() -> None:
    env = NavigationEnv("simple", "stereo", seeds=[0])
    stepper = env._native_step()
    assert stepper is not None
    lo, hi = (float(b) for b in env._bounds)
    values = torch.tensor([0.0, lo, math.nextafter(lo, 0), math.nextafter(lo, math.inf), hi,
                           math.nextafter(hi, math.inf), math.inf, -math.inf, math.nan],
                          dtype=F64)  # fmt: skip
    grid = torch.cartesian_prod(values, values, values).contiguous()
    want = (torch.bucketize(grid, env._bounds) * torch.tensor([9, 3, 1])).sum(dim=1)
    assert torch.equal(stepper.states(grid), want)
    assert torch.equal(stepper.states(grid), state_index(grid, env.config.bin_edges))
