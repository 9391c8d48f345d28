"""Tests of torchnav.kinematics: actions, steps, collisions, distances, start poses."""

from __future__ import annotations

import math

import pytest
import torch

from layers.checks import InputError, ShapeError
from torchnav.kinematics import (
    ACTIONS,
    CCW,
    CW,
    FORWARD,
    KinematicsError,
    SamplingError,
    distance_to_walls,
    inside_room,
    make_actions,
    ray_segment_distance,
    sample_free_poses,
    sample_near_wall_poses,
    segment_hits_walls,
    step_collides,
    step_path,
    step_poses,
    wrap_heading,
)
from torchnav.scene import box_walls, get_scene, scene_from_walls

D64 = torch.float64
BOX = torch.tensor(box_walls(60.0, 30.0), dtype=D64)  # x in [-30, 30], z in [-15, 15]


def t(*rows):
    return torch.tensor(rows, dtype=D64)


# --------------------------------------------------------------------------- actions


def test_actions_table_known_values():
    assert (FORWARD, CW, CCW) == (0, 1, 2)
    assert ACTIONS.names == ("forward", "cw", "ccw") and len(ACTIONS) == 3
    assert ACTIONS.table.dtype == D64 and ACTIONS.table.shape == (3, 2)
    torch.testing.assert_close(
        ACTIONS.table, t([2.0, 0.0], [0.0, math.radians(30)], [0.0, -math.radians(30)])
    )
    step, turn = ACTIONS.lookup(torch.tensor([2, 0, 1, 1]))
    assert step.tolist() == [0.0, 2.0, 0.0, 0.0]
    torch.testing.assert_close(turn, t(-math.pi / 6, 0.0, math.pi / 6, math.pi / 6))


def test_actions_configurable_and_exceptions():
    acts = make_actions(step_cm=10.0, turn_deg=45.0)
    assert acts.table[FORWARD, 0] == 10.0
    assert acts.table[CW, 1] == pytest.approx(math.pi / 4)
    assert acts.index("ccw") == 2
    with pytest.raises(KinematicsError, match="unknown name 'left'"):
        acts.index("left")
    with pytest.raises(KinematicsError, match=r"expected indices in \[0, 3\)"):
        acts.lookup(torch.tensor([0, 3]))
    with pytest.raises(KinematicsError, match="integer indices"):
        acts.lookup(torch.tensor([0.0]))
    with pytest.raises(ShapeError, match="actions"):
        acts.lookup(torch.zeros(2, 2, dtype=torch.long))
    with pytest.raises(InputError, match="step_cm"):
        make_actions(step_cm=0.0)
    with pytest.raises(InputError, match="turn_deg"):
        make_actions(turn_deg=math.nan)


# --------------------------------------------------------------------------- steps


def test_step_poses_smoke_and_shapes():
    out = step_poses(torch.zeros(5, 3, dtype=D64), torch.ones(5, dtype=D64), torch.zeros(5))
    assert out.shape == (5, 3) and out.dtype == D64
    out32 = step_poses(torch.zeros(2, 3), torch.ones(2), torch.zeros(2))
    assert out32.dtype == torch.float32


def test_forward_step_known_values():
    poses = t(
        [0.0, 0.0, math.pi / 2], [1.0, 2.0, 0.0], [0.0, 0.0, math.pi], [0.0, 0.0, -math.pi / 2]
    )
    out = step_poses(poses, t(2.0, 2.0, 2.0, 2.0), torch.zeros(4, dtype=D64))
    expected = t(
        [2.0, 0.0, math.pi / 2], [1.0, 4.0, 0.0], [0.0, -2.0, math.pi], [-2.0, 0.0, 1.5 * math.pi]
    )
    torch.testing.assert_close(out, expected, atol=1e-12, rtol=0)


def test_turn_in_place_keeps_position_and_wraps_heading():
    poses = t([3.0, -4.0, 0.2], [1.0, 1.0, 6.0], [0.0, 0.0, 0.1])
    turn = t(math.pi / 6, 0.5, -0.3)
    out = step_poses(poses, torch.zeros(3, dtype=D64), turn)
    assert torch.equal(out[:, :2], poses[:, :2])
    torch.testing.assert_close(
        out[:, 2], t(0.2 + math.pi / 6, 6.5 - 2 * math.pi, 2 * math.pi - 0.2)
    )
    assert ((out[:, 2] >= 0) & (out[:, 2] < 2 * math.pi)).all()
    assert wrap_heading(t(-1e-18, 2 * math.pi, 7.0)).tolist() == [0.0, 0.0, 7.0 - 2 * math.pi]


def test_mounted_turn_chord_and_backward_for_right_turn():
    theta = math.radians(30)
    poses = t([0.0, 0.0, 0.0], [5.0, 5.0, math.pi / 2], [0.0, 0.0, 0.0])
    turn = t(theta, theta, -theta)
    out = step_poses(poses, torch.zeros(3, dtype=D64), turn, arm=10.0)
    chord = torch.linalg.vector_norm(out[:, :2] - poses[:, :2], dim=1)
    torch.testing.assert_close(chord, torch.full((3,), 2 * 10 * math.sin(theta / 2), dtype=D64))
    assert chord[0].item() == pytest.approx(5.176, abs=1e-3)
    fwd = torch.stack([torch.sin(poses[:, 2]), torch.cos(poses[:, 2])], 1)
    along = ((out[:, :2] - poses[:, :2]) * fwd).sum(1)
    # a right turn swings the nodal point backward (by a sin theta), a left turn forward
    torch.testing.assert_close(along, t(-5.0, -5.0, 5.0))
    # right turn from heading 0: the centre is at (-10, 0); the nodal point swings to the left
    torch.testing.assert_close(out[0, :2], t(10 * math.cos(theta) - 10, -10 * math.sin(theta)))
    # the rotation centre (a to the camera's left) stays put
    left0 = -10 * torch.stack([torch.cos(poses[:, 2]), -torch.sin(poses[:, 2])], 1)
    left1 = -10 * torch.stack([torch.cos(out[:, 2]), -torch.sin(out[:, 2])], 1)
    torch.testing.assert_close(poses[:, :2] + left0, out[:, :2] + left1)


def test_step_poses_batched_equals_single():
    gen = torch.Generator().manual_seed(0)
    poses = torch.rand(6, 3, generator=gen, dtype=D64) * 10
    fwd = torch.rand(6, generator=gen, dtype=D64)
    turn = torch.rand(6, generator=gen, dtype=D64) - 0.5
    full = step_poses(poses, fwd, turn, arm=10.0)
    for k in range(6):
        s = slice(k, k + 1)
        assert torch.equal(full[s], step_poses(poses[s], fwd[s], turn[s], arm=10.0))


def test_step_poses_exceptions():
    with pytest.raises(ShapeError, match=r"poses: expected shape \(B, 3\), got \(2, 2\)"):
        step_poses(torch.zeros(2, 2), torch.zeros(2), torch.zeros(2))
    with pytest.raises(ShapeError, match=r"forward: expected shape \(B,\) = \(2,\), got \(3,\)"):
        step_poses(torch.zeros(2, 3), torch.zeros(3), torch.zeros(2))
    with pytest.raises(ShapeError, match="turn"):
        step_poses(torch.zeros(2, 3), torch.zeros(2), torch.zeros(2, 1))
    with pytest.raises(InputError, match="arm"):
        step_poses(torch.zeros(2, 3), torch.zeros(2), torch.zeros(2), arm=-1.0)
    with pytest.raises(KinematicsError, match="forward: expected finite"):
        step_poses(torch.zeros(1, 3), t(math.nan), torch.zeros(1))
    with pytest.raises(InputError, match="arc_segments"):
        step_path(torch.zeros(1, 3), torch.zeros(1), torch.zeros(1), arc_segments=0)


def test_step_path_ends_at_new_pose_and_follows_arc():
    poses = t([1.0, 2.0, 0.3], [0.0, 0.0, 0.0])
    fwd, turn = t(2.0, 0.0), t(0.0, math.radians(30))
    path = step_path(poses, fwd, turn, arm=10.0, arc_segments=4)
    assert path.shape == (2, 6, 2)
    torch.testing.assert_close(path[:, -1], step_poses(poses, fwd, turn, arm=10.0)[:, :2])
    centre = t(-10.0, 0.0)
    radius = torch.linalg.vector_norm(path[1, 1:] - centre, dim=1)
    torch.testing.assert_close(radius, torch.full((5,), 10.0, dtype=D64))


# --------------------------------------------------------------------------- collisions


WALL = t([0.0, -1.0, 0.0, 1.0])  # vertical wall on x = 0, z in [-1, 1]


def test_segment_hits_walls_smoke_and_shapes():
    hits = segment_hits_walls(torch.zeros(4, 2, dtype=D64), torch.ones(4, 2, dtype=D64), BOX)
    assert hits.shape == (4,) and hits.dtype == torch.bool
    assert not segment_hits_walls(torch.zeros(2, 2), torch.ones(2, 2), torch.zeros(0, 4)).any()


def test_segment_hits_walls_cases():
    cases = [  # (start, end, expected)
        ((-1.0, 0.0), (1.0, 0.0), True),  # crossing
        ((-1.0, 0.5), (0.0, 0.5), True),  # ends touching the wall
        ((0.0, 0.5), (1.0, 0.5), True),  # starts touching the wall
        ((-1.0, 2.0), (1.0, 0.0), True),  # passes through the wall's end point (0, 1)
        ((-1.0, 1.0), (0.0, 1.0), True),  # ends on the wall's end point
        ((0.0, 2.0), (0.0, 0.0), True),  # collinear, sliding onto the wall
        ((0.0, -0.5), (0.0, 0.5), True),  # collinear, inside the wall
        ((0.0, 1.0), (0.0, 3.0), True),  # collinear, touching the end point
        ((0.0, 0.3), (0.0, 0.3), True),  # zero-length move on the wall
        ((-1.0, 0.0), (-0.1, 0.0), False),  # stops short
        ((-1.0, 1.5), (1.0, 1.5), False),  # passes above the wall's end
        ((0.0, 1.5), (0.0, 3.0), False),  # collinear but beyond the end
        ((-0.5, 0.0), (-0.5, 0.0), False),  # zero-length move in free space
        ((0.1, -2.0), (0.1, 2.0), False),  # parallel, 1 mm away
    ]
    start = t(*[c[0] for c in cases])
    end = t(*[c[1] for c in cases])
    expected = [c[2] for c in cases]
    assert segment_hits_walls(start, end, WALL).tolist() == expected
    # the other direction of travel gives the same answers
    assert segment_hits_walls(end, start, WALL).tolist() == expected
    # so does a wall stored with reversed end points
    assert segment_hits_walls(start, end, WALL[:, [2, 3, 0, 1]]).tolist() == expected


def test_segment_hits_walls_batched_equals_single():
    gen = torch.Generator().manual_seed(1)
    start = 80 * (torch.rand(50, 2, generator=gen, dtype=D64) - 0.5)
    end = start + 10 * (torch.rand(50, 2, generator=gen, dtype=D64) - 0.5)
    walls = get_scene("complex").walls
    full = segment_hits_walls(start, end, walls)
    assert full.any() and not full.all()
    single = [bool(segment_hits_walls(start[k : k + 1], end[k : k + 1], walls)) for k in range(50)]
    assert full.tolist() == single


def test_segment_hits_walls_exceptions():
    with pytest.raises(ShapeError, match=r"end: expected shape \(B, 2\) = \(2, 2\), got \(3, 2\)"):
        segment_hits_walls(torch.zeros(2, 2), torch.zeros(3, 2), WALL)
    with pytest.raises(ShapeError, match=r"walls: expected shape \(W, 4\)"):
        segment_hits_walls(torch.zeros(2, 2), torch.zeros(2, 2), torch.zeros(4))


def test_step_collides_forward_and_clear_steps():
    # a robot 1 cm from the right wall of the box, facing it: a 2 cm step hits, 0.5 cm does not
    poses = t([29.0, 0.0, math.pi / 2], [29.0, 0.0, math.pi / 2], [28.0, 0.0, math.pi / 2])
    hits = step_collides(poses, t(2.0, 0.5, 2.0), torch.zeros(3, dtype=D64), BOX)
    assert hits.tolist() == [True, False, True]  # the last one ends exactly on the wall
    # turns in place never collide away from walls
    assert not step_collides(poses, torch.zeros(3, dtype=D64), t(0.5, -0.5, 0.5), BOX).any()


def test_step_collides_mounted_swing():
    # facing +z in front of the bottom wall z = -15: a right turn (arm 10, 30 deg) swings the
    # nodal point back by 5 cm — clear from z = -9.9, a hit from -10.1; a left turn is clear.
    theta = math.radians(30)
    poses = t([0.0, -9.9, 0.0], [0.0, -10.1, 0.0], [0.0, -10.1, 0.0])
    turn = t(theta, theta, -theta)
    hits = step_collides(poses, torch.zeros(3, dtype=D64), turn, BOX, arm=10.0)
    assert hits.tolist() == [False, True, False]
    # turning in place from the same poses never collides
    assert not step_collides(poses, torch.zeros(3, dtype=D64), turn, BOX).any()


def test_step_collides_checks_the_arc_not_only_the_chord():
    # from (0, 0) heading 0 a right turn swings along the arc about (-10, 0) to (-1.34, -5);
    # at z = -2.588 the arc is at x = -0.341, the chord at x = -0.694: a small wall between
    # them is hit by the arc only.
    theta = math.radians(30)
    z_mid = -10 * math.sin(theta / 2)
    wall = t([-0.45, z_mid, 0.5, z_mid])
    args = (torch.zeros(1, 3, dtype=D64), torch.zeros(1, dtype=D64), t(theta), wall)
    assert step_collides(*args, arm=10.0, arc_segments=8).tolist() == [True]
    assert step_collides(*args, arm=10.0, arc_segments=1).tolist() == [False]


# --------------------------------------------------------------------------- distances


def test_distance_to_walls_known_values():
    pts = t([0.0, 0.0], [29.0, 0.0], [3.0, 4.0], [0.0, 3.0])
    d = distance_to_walls(pts, torch.cat([BOX, t([3.0, 0.0, 3.0, 3.0])]))
    torch.testing.assert_close(d, t(3.0, 1.0, 1.0, 3.0))
    d_wall = distance_to_walls(t([3.0, 4.0], [0.0, 0.0], [-1.0, -2.0]), WALL)
    torch.testing.assert_close(d_wall, t(math.hypot(3.0, 3.0), 0.0, math.sqrt(2.0)))
    assert distance_to_walls(t([0.0, 0.0]), torch.zeros(0, 4)).tolist() == [math.inf]


def test_distance_to_walls_batched_equals_single_and_exceptions():
    gen = torch.Generator().manual_seed(2)
    pts = 80 * (torch.rand(20, 2, generator=gen, dtype=D64) - 0.5)
    walls = get_scene("complex").walls
    full = distance_to_walls(pts, walls)
    for k in range(20):
        assert torch.equal(full[k : k + 1], distance_to_walls(pts[k : k + 1], walls))
    with pytest.raises(ShapeError, match="points"):
        distance_to_walls(torch.zeros(3), walls)


def test_ray_segment_distance_known_values():
    dirs = t([0.0, 1.0], [1.0, 0.0], [0.0, -3.0], [-1.0, 0.0], [1.0, 1.0])
    d = ray_segment_distance(t([0.0, 0.0], [10.0, 5.0]), dirs, BOX)
    expected = t(
        [15.0, 30.0, 15.0, 30.0, 15.0 * math.sqrt(2)],
        [10.0, 20.0, 20.0, 40.0, 10.0 * math.sqrt(2)],
    )
    torch.testing.assert_close(d, expected)
    # per-origin directions, a miss, a ray along a wall's line
    d2 = ray_segment_distance(
        t([0.0, 0.0], [0.0, 5.0]), torch.tensor([[[1.0, 0.0]], [[0.0, -1.0]]], dtype=D64), WALL
    )
    assert d2.tolist() == [[0.0], [4.0]]
    assert ray_segment_distance(t([-1.0, 5.0]), t([1.0, 0.0]), WALL).tolist() == [[math.inf]]
    with pytest.raises(KinematicsError, match="directions"):
        ray_segment_distance(t([0.0, 0.0]), t([0.0, 0.0]), WALL)
    with pytest.raises(ShapeError, match=r"directions: expected shape \(B, K, 2\)"):
        ray_segment_distance(t([0.0, 0.0]), torch.zeros(2, 1, 2, dtype=D64), WALL)


def test_inside_room():
    pts = t([0.0, 0.0], [29.9, 14.9], [-29.0, -14.0], [31.0, 0.0], [0.0, 16.0], [100.0, 100.0])
    assert inside_room(pts, BOX).tolist() == [True, True, True, False, False, False]
    complex_walls = get_scene("complex").walls
    assert inside_room(t([0.0, 25.0], [44.0, -29.0], [46.0, 0.0]), complex_walls).tolist() == [
        True,
        True,
        False,
    ]
    assert not inside_room(t([1.0, 0.0]), WALL).any()  # a lone wall encloses nothing


# --------------------------------------------------------------------------- start poses


@pytest.mark.parametrize("name", ["simple", "complex"])
def test_sample_free_poses_within_spawn_and_clear(name):
    scene = get_scene(name)
    poses = sample_free_poses(scene, 500, torch.Generator().manual_seed(3), clearance=2.0)
    assert poses.shape == (500, 3) and poses.dtype == D64
    xmin, zmin, xmax, zmax = scene.spawn
    assert ((poses[:, 0] >= xmin) & (poses[:, 0] <= xmax)).all()
    assert ((poses[:, 1] >= zmin) & (poses[:, 1] <= zmax)).all()
    assert ((poses[:, 2] >= 0) & (poses[:, 2] < 2 * math.pi)).all()
    assert (distance_to_walls(poses[:, :2], scene.walls) >= 2.0).all()
    assert inside_room(poses[:, :2], scene.walls).all()
    # headings cover the circle, positions the room
    assert poses[:, 2].min() < 0.1 and poses[:, 2].max() > 2 * math.pi - 0.1
    assert poses[:, 0].min() < xmin + 5 and poses[:, 0].max() > xmax - 5


def test_sample_free_poses_reproducible_from_seed():
    scene = get_scene("complex")
    a = sample_free_poses(scene, 20, torch.Generator().manual_seed(7))
    b = sample_free_poses(scene, 20, torch.Generator().manual_seed(7))
    c = sample_free_poses(scene, 20, torch.Generator().manual_seed(8))
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert torch.equal(a, sample_free_poses(scene, 20, 7))  # an int seed is a fresh generator


def test_sample_free_poses_per_robot_generators():
    scene = get_scene("complex")
    seeds = [11, 12, 13, 14, 15]
    together = sample_free_poses(scene, 5, [torch.Generator().manual_seed(s) for s in seeds])
    assert together.shape == (5, 3)
    for k, s in enumerate(seeds):
        alone = sample_free_poses(scene, 1, [torch.Generator().manual_seed(s)])
        assert torch.equal(alone[0], together[k])
    # robot 2 among a different set of neighbours
    other = sample_free_poses(scene, 2, [torch.Generator().manual_seed(s) for s in (99, 13)])
    assert torch.equal(other[1], together[2])
    # the generator advances: the next pose of a robot differs from its first
    g = torch.Generator().manual_seed(11)
    first = sample_free_poses(scene, 1, [g])
    second = sample_free_poses(scene, 1, [g])
    assert not torch.equal(first, second)


@pytest.mark.parametrize("name", ["simple", "complex"])
def test_sample_near_wall_poses_within_the_band_and_inside(name):
    """Near-wall poses: the nearest wall in [0, clearance), inside the room and the spawn
    box, headings around the circle; the complement of the free poses' distances."""
    scene = get_scene(name)
    poses = sample_near_wall_poses(scene, 300, torch.Generator().manual_seed(4), clearance=2.0)
    assert poses.shape == (300, 3) and poses.dtype == D64
    dist = distance_to_walls(poses[:, :2], scene.walls)
    assert ((dist >= 0.0) & (dist < 2.0)).all()
    assert inside_room(poses[:, :2], scene.walls).all()
    xmin, zmin, xmax, zmax = scene.spawn
    assert ((poses[:, 0] >= xmin) & (poses[:, 0] <= xmax)).all()
    assert ((poses[:, 1] >= zmin) & (poses[:, 1] <= zmax)).all()
    assert ((poses[:, 2] >= 0) & (poses[:, 2] < 2 * math.pi)).all()
    assert poses[:, 2].min() < 0.2 and poses[:, 2].max() > 2 * math.pi - 0.2
    assert dist.max() > 1.8 and dist.min() < 0.2  # the whole band
    # a band of sample_free_poses: between 1 and 1.5 cm
    band = sample_free_poses(scene, 50, 5, 1.0, max_clearance=1.5)
    dist = distance_to_walls(band[:, :2], scene.walls)
    assert ((dist >= 1.0) & (dist < 1.5)).all()


def test_sample_near_wall_poses_per_robot_generators():
    scene = get_scene("complex")
    seeds = [21, 22, 23, 24]
    together = sample_near_wall_poses(scene, 4, [torch.Generator().manual_seed(s) for s in seeds])
    for k, s in enumerate(seeds):
        alone = sample_near_wall_poses(scene, 1, [torch.Generator().manual_seed(s)])
        assert torch.equal(alone[0], together[k])
    again = sample_near_wall_poses(scene, 4, [torch.Generator().manual_seed(s) for s in seeds])
    assert torch.equal(together, again)
    # the same generators as the free sampler's, another band: other poses
    free = sample_free_poses(scene, 4, [torch.Generator().manual_seed(s) for s in seeds])
    assert not torch.equal(free, together)


def test_sample_near_wall_poses_exceptions():
    scene = get_scene("simple")
    gen = torch.Generator().manual_seed(0)
    with pytest.raises(InputError, match="clearance: expected a finite positive number"):
        sample_near_wall_poses(scene, 2, gen, clearance=0.0)
    with pytest.raises(InputError, match=r"max_clearance: expected a number above clearance"):
        sample_free_poses(scene, 2, gen, 2.0, max_clearance=2.0)
    with pytest.raises(InputError, match="max_clearance: expected a finite positive"):
        sample_free_poses(scene, 2, gen, 0.0, max_clearance=-1.0)
    # a spawn box 5 cm inside the walls has no position near them
    inset = scene_from_walls(box_walls(60.0, 30.0), spawn=[-25, -10, 25, 10])
    with pytest.raises(SamplingError, match=r"at least 0\.0 and under 2\.0 cm from the nearest"):
        sample_near_wall_poses(inset, 1, gen, max_tries=200)
    assert sample_near_wall_poses(scene, 0, [], 2.0).shape == (0, 3)


def test_sample_free_poses_exceptions():
    scene = get_scene("simple")
    gen = torch.Generator().manual_seed(0)
    with pytest.raises(KinematicsError, match=r"list of n = 3 generators, got 2"):
        sample_free_poses(scene, 3, [gen, gen])
    with pytest.raises(KinematicsError, match="got float"):
        sample_free_poses(scene, 3, 1.5)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="clearance"):
        sample_free_poses(scene, 3, gen, clearance=-1.0)
    with pytest.raises(InputError, match="n: expected"):
        sample_free_poses(scene, -1, gen)
    # a clearance no position can satisfy
    with pytest.raises(SamplingError, match=r"found 0 of 2 poses at least 20\.0 cm"):
        sample_free_poses(scene, 2, gen, clearance=20.0, max_tries=500)
    # a scene whose walls do not enclose the spawn box
    open_scene = scene_from_walls([[0, 0, 10, 0], [0, 0, 0, 10]], spawn=[1, 1, 9, 9])
    with pytest.raises(SamplingError, match="inside the room"):
        sample_free_poses(open_scene, 1, gen, max_tries=200)
    assert sample_free_poses(open_scene, 1, gen, inside=False).shape == (1, 3)
    assert sample_free_poses(scene, 0, gen).shape == (0, 3)
