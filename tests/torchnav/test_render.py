"""Tests of the renderer: Möller–Trumbore ray casts, depth images, ground-truth ranges.

Oracles: trimesh's rtree-based ``RayMeshIntersector`` (an independent ray–triangle
implementation) on random meshes and poses; the closed-form plane depth
``Z = f d / (nx x + ny y + nz f)`` of ``docs/model.md`` §2 for the box scenes; the paper's Fig. 3
ground truth; and the independent reference arrays of Fig. 3 the repository ships.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from layers.checks import InputError, TorchnavError
from torchnav.camera import Camera, camera_to_world
from torchnav.caster import native_status
from torchnav.render import (
    RenderError,
    default_chunk_size,
    ground_truth_distances,
    ray_triangle_intersect,
    render_depth,
)
from torchnav.scene import Scene, box_walls, get_scene, load_toml_scene, scene_from_walls

F64 = torch.float64
#: The independent implementation's Fig. 3 arrays the repository ships (tests/layers/data).
REFERENCE = Path(__file__).resolve().parents[1] / "layers" / "data" / "fig3_reference.npz"
#: A ray "grazes" a triangle when its plane hit lies within this barycentric margin of an
#: edge; validity may legitimately differ between two intersectors there.
GRAZE = 1e-7


def _poses(rows: list[list[float]]) -> torch.Tensor:
    return torch.tensor([[x, z, math.radians(h)] for x, z, h in rows], dtype=F64)


def _random_poses(scene: Scene, n: int, gen: torch.Generator, inset: float = 3.0) -> torch.Tensor:
    xmin, zmin, xmax, zmax = scene.spawn
    u = torch.rand(n, 3, dtype=F64, generator=gen)
    return torch.stack(
        [
            xmin + inset + u[:, 0] * (xmax - xmin - 2 * inset),
            zmin + inset + u[:, 1] * (zmax - zmin - 2 * inset),
            u[:, 2] * 2 * math.pi,
        ],
        dim=1,
    )


def _pixel_rays(camera: Camera, poses: torch.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World origins and unit directions of every pixel ray, and each ray's Z per unit length."""
    d = camera.ray_directions().reshape(-1, 3)
    d = d / d.norm(dim=1, keepdim=True)
    pts = camera_to_world(d.expand(poses.shape[0], -1, -1), poses, camera.mount_height)
    eye = camera_to_world(torch.zeros(poses.shape[0], 1, 3, dtype=F64), poses, camera.mount_height)
    dirs = (pts - eye).reshape(-1, 3)
    origins = eye.expand(-1, d.shape[0], -1).reshape(-1, 3)
    return origins.numpy(), dirs.numpy(), d[:, 2].repeat(poses.shape[0]).numpy()


def _trimesh_first_hit(origins: np.ndarray, dirs: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Nearest hit distance per unit ray by trimesh's ray_triangle intersector (inf: none)."""
    trimesh = pytest.importorskip("trimesh")
    pytest.importorskip("rtree")
    from trimesh.ray.ray_triangle import RayMeshIntersector

    mesh = trimesh.Trimesh(
        vertices=triangles.reshape(-1, 3),
        faces=np.arange(3 * triangles.shape[0]).reshape(-1, 3),
        process=False,
    )
    _, index_ray, loc = RayMeshIntersector(mesh).intersects_id(
        origins, dirs, multiple_hits=False, return_locations=True
    )
    t = np.full(origins.shape[0], np.inf)
    if len(index_ray):
        t[index_ray] = ((loc - origins[index_ray]) * dirs[index_ray]).sum(axis=1)
    return t


def _grazing(origins: np.ndarray, dirs: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Rays passing within GRAZE (barycentric) of some triangle's edge, in front of the origin.

    Textbook Möller–Trumbore in numpy, one (R, T) broadcast.
    """
    v0, v1, v2 = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    d = dirs[:, None, :]
    p = np.cross(d, e2[None])
    det = (e1[None] * p).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = origins[:, None, :] - v0[None]
        u = (s * p).sum(-1) * inv
        q = np.cross(s, e1[None])
        v = (d * q).sum(-1) * inv
        t = (e2[None] * q).sum(-1) * inv
    margin = np.minimum(np.minimum(u, v), 1 - u - v)
    return ((np.abs(margin) < GRAZE) & (t > 0) & np.isfinite(t)).any(axis=1)


def _compare_with_oracle(
    ours: np.ndarray, oracle: np.ndarray, origins: np.ndarray, dirs: np.ndarray, tris: np.ndarray
) -> tuple[float, int]:
    """Assert agreement to 1e-6 and exact validity except grazing rays; return (max diff, n)."""
    hit_a, hit_b = np.isfinite(ours), np.isfinite(oracle)
    differ = (hit_a != hit_b) | (hit_a & hit_b & ~np.isclose(ours, oracle, rtol=0, atol=1e-6))
    if differ.any():
        assert _grazing(origins[differ], dirs[differ], tris).all(), "non-grazing disagreement"
    assert differ.sum() <= max(2, 0.001 * len(ours))
    both = hit_a & hit_b & ~differ
    return float(np.abs(ours[both] - oracle[both]).max(initial=0.0)), int(both.sum())


# --------------------------------------------------------------------- ray_triangle_intersect


def test_intersect_smoke_shapes_dtypes() -> None:
    tri = get_scene("fig3").triangles
    o = torch.zeros(7, 3, dtype=F64) + torch.tensor([0.0, 10.0, 0.0], dtype=F64)
    d = torch.randn(7, 3, dtype=F64, generator=torch.Generator().manual_seed(0))
    t = ray_triangle_intersect(o, d, tri)
    assert t.shape == (7,) and t.dtype == F64 and bool(torch.isfinite(t).all())
    t32 = ray_triangle_intersect(o.float(), d, tri)
    assert t32.dtype == torch.float32
    torch.testing.assert_close(t32.double(), t, rtol=1e-5, atol=1e-4)
    assert ray_triangle_intersect(o[:0], d[:0], tri).shape == (0,)
    assert bool(torch.isinf(ray_triangle_intersect(o, d, tri[:0])).all())


def test_intersect_known_values_edges_vertices_parallel() -> None:
    # Unit quad z = 5 split along its diagonal (0,0)-(1,1) into two triangles.
    quad = torch.tensor(
        [[[0.0, 0, 5], [1, 0, 5], [1, 1, 5]], [[0.0, 0, 5], [1, 1, 5], [0, 1, 5]]], dtype=F64
    )
    o = torch.tensor(
        [
            [0.3, 0.6, 0.0],  # inside the second triangle
            [0.5, 0.5, 0.0],  # through the shared diagonal: no crack
            [0.0, 0.0, 0.0],  # through a shared vertex
            [1.0, 0.5, 0.0],  # through an outer edge: edges are closed
            [1.5, 0.5, 0.0],  # beside the quad
            [0.5, 0.5, 10.0],  # quad behind the origin
            [0.5, 0.5, 0.0],  # parallel to the plane, off it
            [0.0, 0.5, 5.0],  # in the plane (coplanar): no hit
            [0.5, 0.5, 0.0],  # oblique, unnormalised direction: t in units of |d|
        ],
        dtype=F64,
    )
    d = torch.tensor([[0, 0, 1]] * 6 + [[1, 0, 0]] * 2 + [[0, 0.1, 2]], dtype=F64)  # one per ray
    t = ray_triangle_intersect(o, d, quad)
    expected = torch.tensor([5, 5, 5, 5, math.inf, math.inf, math.inf, math.inf, 2.5], dtype=F64)
    torch.testing.assert_close(t, expected, rtol=0, atol=1e-12)
    # t_max: hits beyond it are ignored.
    assert float(ray_triangle_intersect(o[:1], d[:1], quad, t_max=4.9)[0]) == math.inf
    assert float(ray_triangle_intersect(o[:1], d[:1], quad, t_max=5.0)[0]) == 5.0
    # Nearest of several hits, and a zero-area triangle is never hit.
    stack = torch.cat([quad + torch.tensor([0, 0, 3.0], dtype=F64), quad])
    degenerate = torch.tensor([[[0.0, 0, 1], [1, 1, 1], [2, 2, 1]]], dtype=F64)
    t = ray_triangle_intersect(o[:1], d[:1], torch.cat([degenerate, stack]))
    assert float(t[0]) == pytest.approx(5.0)


def test_intersect_agrees_with_trimesh_on_random_meshes() -> None:
    gen = np.random.default_rng(1234)
    worst, rays = 0.0, 0
    for _ in range(4):
        tris = gen.uniform(-20, 20, size=(40, 3, 3))
        origins = gen.uniform(-25, 25, size=(1500, 3))
        dirs = gen.normal(size=(1500, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        ours = ray_triangle_intersect(
            torch.from_numpy(origins), torch.from_numpy(dirs), torch.from_numpy(tris)
        ).numpy()
        oracle = _trimesh_first_hit(origins, dirs, tris)
        assert 0.1 < np.isfinite(oracle).mean() < 0.9  # the test discriminates
        diff, n = _compare_with_oracle(ours, oracle, origins, dirs, tris)
        worst, rays = max(worst, diff), rays + n
    assert worst <= 1e-6 and rays > 1000


def test_intersect_unnormalised_directions_and_chunking() -> None:
    gen = torch.Generator().manual_seed(5)
    tris = torch.rand(25, 3, 3, dtype=F64, generator=gen) * 40 - 20
    o = torch.rand(300, 3, dtype=F64, generator=gen) * 50 - 25
    d = torch.randn(300, 3, dtype=F64, generator=gen)
    ref = ray_triangle_intersect(o, d / d.norm(dim=1, keepdim=True), tris)
    scaled = ray_triangle_intersect(o, 3.0 * d / d.norm(dim=1, keepdim=True), tris)
    torch.testing.assert_close(scaled * 3.0, ref, rtol=1e-12, atol=1e-12)
    for chunk in (1, 7, 64, 300, 10**6):
        torch.testing.assert_close(
            ray_triangle_intersect(o, d, tris, chunk_size=chunk),
            ray_triangle_intersect(o, d, tris),
            rtol=0,
            atol=1e-12,
        )


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"origins": torch.zeros(4, 2)}, r"origins: expected shape \(R, 3\), got \(4, 2\)"),
        ({"directions": torch.ones(3, 3)}, r"directions: expected shape \(4, 3\)"),
        ({"triangles": torch.zeros(2, 3)}, r"triangles: expected shape \(T, 3, 3\), got \(2, 3\)"),
        ({"origins": torch.full((4, 3), math.nan)}, "origins: expected finite"),
        ({"triangles": torch.full((1, 3, 3), math.inf)}, "triangles: expected finite"),
        ({"directions": torch.zeros(4, 3)}, r"directions\[0\]: expected a non-zero"),
        ({"t_max": 0.0}, "t_max: expected a positive"),
        ({"t_max": "far"}, "t_max"),
        ({"chunk_size": 0}, "chunk_size: expected a positive integer"),
        ({"chunk_size": 2.5}, "chunk_size"),
        ({"origins": "abc"}, "origins"),
        ({"origins": torch.zeros(4, 3, dtype=torch.bool)}, "origins: expected real numbers"),
    ],
)
def test_intersect_exceptions(kwargs: dict, fragment: str) -> None:
    args = {
        "origins": torch.zeros(4, 3),
        "directions": torch.ones(4, 3),
        "triangles": get_scene("fig3").triangles,
    } | kwargs
    with pytest.raises(RenderError, match=fragment):
        ray_triangle_intersect(**args)


# --------------------------------------------------------------------- render_depth


def test_render_smoke_shapes_dtypes() -> None:
    cam = Camera(width=12, height=9)
    poses = _poses([[0, 0, 0], [10, 5, 30]])
    depth, valid = render_depth(get_scene("fig3"), poses, cam)
    assert depth.shape == valid.shape == (2, 9, 12)
    assert depth.dtype == F64 and valid.dtype == torch.bool and bool(valid.all())
    d32, v32 = render_depth(get_scene("fig3"), poses.float(), cam)
    assert d32.dtype == torch.float32 and torch.equal(v32, valid)
    torch.testing.assert_close(d32.double(), depth, rtol=1e-5, atol=1e-5)
    # Lists are accepted (float64), and an empty batch gives empty images.
    depth_list, _ = render_depth(get_scene("fig3"), [[0.0, 0.0, 0.0]], cam)
    assert depth_list.dtype == F64 and torch.equal(depth_list[0], depth[0])
    assert render_depth(get_scene("fig3"), poses[:0], cam)[0].shape == (0, 9, 12)


def _box_closed_form(
    camera: Camera, pose: tuple[float, float, float], bounds: tuple, wall_height: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth in a convex box from the plane formula Z = f d / (nx x + ny y + nz f).

    Inside a convex room every ray leaves through the nearest of the planes it moves
    toward (``n . direction > 0`` for outward normals): the four walls, the floor, or the
    open top at ``y = wall_height`` (sky: no signal).
    """
    xmin, zmin, xmax, zmax = bounds
    px, pz, h = pose
    f = camera.focal_length
    x, y = camera.grid()
    right = np.array([math.cos(h), 0.0, -math.sin(h)])
    up = np.array([0.0, 1.0, 0.0])
    fwd = np.array([math.sin(h), 0.0, math.cos(h)])
    eye = np.array([px, camera.mount_height, pz])
    planes = [  # outward normal n and offset c of n . p = c (world)
        ((1, 0, 0), xmax),
        ((-1, 0, 0), -xmin),
        ((0, 0, 1), zmax),
        ((0, 0, -1), -zmin),
        ((0, -1, 0), 0.0),  # floor
        ((0, 1, 0), wall_height),  # open top
    ]
    zs = []
    for n, c in planes:
        n = np.array(n, dtype=float)
        nx, ny, nz = n @ right, -(n @ up), n @ fwd  # camera frame: X right, Y down, Z fwd
        d = c - n @ eye
        den = nx * x + ny * y + nz * f
        zs.append(torch.where(den > 0, f * d / den, math.inf))
    stack = torch.stack(zs)
    z, which = stack.min(dim=0)
    valid = which != len(planes) - 1
    return torch.where(valid, z, 0.0), valid


@pytest.mark.parametrize("pose_deg", [(0.0, 0.0, 0.0), (10.0, 5.0, 30.0), (-20.0, -8.0, 200.0)])
def test_render_closed_form_plane_depth_fig3(pose_deg: tuple[float, float, float]) -> None:
    cam = Camera()
    scene = get_scene("fig3")
    pose = (pose_deg[0], pose_deg[1], math.radians(pose_deg[2]))
    depth, valid = render_depth(scene, torch.tensor([pose], dtype=F64), cam)
    exp_depth, exp_valid = _box_closed_form(cam, pose, scene.bounds, 100.0)
    assert torch.equal(valid[0], exp_valid)
    torch.testing.assert_close(depth[0], exp_depth, rtol=0, atol=1e-9)


def test_render_known_values_ground_and_frontal_wall() -> None:
    cam = Camera()
    f, x, y = cam.focal_length, *cam.grid()
    depth, valid = render_depth(get_scene("fig3"), _poses([[0, 0, 0]]), cam)
    # Bottom rows see the floor: Z = f hcam / y (docs/model.md §2, n = (0, 1, 0), d = hcam).
    torch.testing.assert_close(depth[0, 45:], f * 10.0 / y[45:], rtol=0, atol=1e-12)
    # The centre row sees the frontal wall z = 15 (n = (0, 0, 1), d = 15): Z = 15 where
    # the hit lies between the side walls (|x| 15 / f < 30).
    cols = (x[24].abs() * 15 / f) < 30
    assert int(cols.sum()) == 36
    torch.testing.assert_close(depth[0, 24, cols], torch.full((36,), 15.0, dtype=F64))
    assert bool(valid.all())  # no sky in fig3 from its centre: walls nearer than 33 cm


def test_render_matches_the_reference_arrays() -> None:
    ref = np.load(REFERENCE)
    cam = Camera()
    depth, valid = render_depth(get_scene("fig3"), _poses([[10.0, 5.0, 30.0]]), cam)
    np.testing.assert_allclose(cam.grid()[0].numpy(), ref["x"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(cam.grid()[1].numpy(), ref["y"], rtol=0, atol=1e-12)
    assert np.array_equal(valid[0].numpy(), ref["valid"])
    np.testing.assert_allclose(depth[0].numpy(), ref["depth"], rtol=0, atol=1e-9)


def test_render_agrees_with_trimesh_in_random_boxes_with_walls() -> None:
    gen = np.random.default_rng(99)
    tgen = torch.Generator().manual_seed(99)
    cam = Camera(width=16, height=16)
    worst, rays, invalid = 0.0, 0, 0
    for _ in range(4):
        sx, sz = gen.uniform(40, 100), gen.uniform(30, 80)
        inner = [
            [
                *gen.uniform([-sx / 2, -sz / 2], [sx / 2, sz / 2]),
                *gen.uniform([-sx / 2, -sz / 2], [sx / 2, sz / 2]),
            ]
            for _ in range(3)
        ]
        scene = scene_from_walls(box_walls(sx, sz) + inner, wall_height=float(gen.uniform(15, 100)))
        poses = _random_poses(scene, 4, tgen)
        depth, valid = render_depth(scene, poses, cam)
        origins, dirs, zunit = _pixel_rays(cam, poses)
        tris = scene.triangles.numpy()
        t_oracle = _trimesh_first_hit(origins, dirs, tris)
        t_oracle[t_oracle > cam.max_range] = np.inf
        ours = np.where(valid.reshape(-1).numpy(), depth.reshape(-1).numpy() / zunit, np.inf)
        diff, n = _compare_with_oracle(ours, t_oracle, origins, dirs, tris)
        worst, rays, invalid = max(worst, diff), rays + n, invalid + int((~valid).sum())
        assert not bool(torch.isnan(depth).any()) and bool((depth[~valid] == 0).all())
    assert worst <= 1e-6 and rays > 2000 and invalid > 0  # some sky over low walls


def test_render_range_is_euclidean_along_the_ray() -> None:
    scene = get_scene("fig3")
    poses = _poses([[0, 0, 0]])
    far_cam, near_cam = Camera(), Camera(max_range=16.0)
    depth, _ = render_depth(scene, poses, far_cam)
    x, y = far_cam.grid()
    ray_length = depth[0] * torch.sqrt(x**2 + y**2 + far_cam.focal_length**2) / far_cam.focal_length
    d16, v16 = render_depth(scene, poses, near_cam)
    assert torch.equal(v16[0], ray_length <= 16.0)
    assert bool(((depth[0] <= 16.0) & (ray_length > 16.0)).any())  # depth alone would differ
    torch.testing.assert_close(d16[0], torch.where(v16[0], depth[0], 0.0), rtol=0, atol=0)


def test_render_batched_equals_single() -> None:
    scene = get_scene("complex")
    cam = Camera(width=20, height=15)
    poses = _random_poses(scene, 5, torch.Generator().manual_seed(7))
    depth, valid = render_depth(scene, poses, cam)
    for b in range(poses.shape[0]):
        d1, v1 = render_depth(scene, poses[b : b + 1], cam)
        assert torch.equal(v1[0], valid[b])
        torch.testing.assert_close(d1[0], depth[b], rtol=0, atol=1e-12)


def test_render_chunking_does_not_change_results() -> None:
    scene = get_scene("complex")
    cam = Camera(width=10, height=10)
    poses = _random_poses(scene, 3, torch.Generator().manual_seed(8))
    depth, valid = render_depth(scene, poses, cam)
    for chunk in (7, 100, 250, 10**6):
        d, v = render_depth(scene, poses, cam, chunk_size=chunk)
        assert torch.equal(v, valid)
        torch.testing.assert_close(d, depth, rtol=0, atol=1e-12)
    assert default_chunk_size(30) * 30 <= 2**18 and default_chunk_size(10**9) == 1


def test_render_invalid_sky_pixels() -> None:
    cam = Camera()
    # Over a low wall (5 cm, below the 10 cm camera) every upward ray sees sky.
    low = scene_from_walls(box_walls(60.0, 30.0), wall_height=5.0)
    depth, valid = render_depth(low, _poses([[0, 0, 0]]), cam)
    assert not bool(valid[0, :25].any()) and bool(valid[0, 40:].all())
    assert not bool(valid[0, 25].all())  # just below the horizon: over the wall, no floor
    assert bool((depth[~valid] == 0).all()) and bool((depth[valid] > 0).all())
    # Far walls (55 cm ahead) leave sky in the top rows of the fig3 box.
    scene = get_scene("fig3")
    depth, valid = render_depth(scene, _poses([[-25, 0, 90]]), cam)
    assert int((~valid).sum()) > 0 and not bool(valid[0, 0, 22:28].any())
    exp_depth, exp_valid = _box_closed_form(cam, (-25.0, 0.0, math.pi / 2), scene.bounds, 100.0)
    assert torch.equal(valid[0], exp_valid)
    torch.testing.assert_close(depth[0], exp_depth, rtol=0, atol=1e-9)
    assert bool((depth[~valid] == 0).all()) and bool((depth[valid] > 0).all())
    assert not bool(torch.isnan(depth).any())


@pytest.mark.parametrize(
    ("poses", "fragment"),
    [
        (torch.zeros(3), r"poses: expected shape \(B, 3\) .*got \(3,\)"),
        (torch.zeros(2, 4), r"poses: expected shape \(B, 3\) .*got \(2, 4\)"),
        (torch.tensor([[0.0, 0.0, 0.0], [math.nan, 0.0, 0.0]]), r"poses\[1\]: expected finite"),
        (torch.tensor([[0.0, math.inf, 0.0]]), r"poses\[0\]: expected finite"),
        ("pose", "poses"),
    ],
)
def test_render_and_ground_truth_pose_exceptions(poses: object, fragment: str) -> None:
    scene = get_scene("fig3")
    with pytest.raises(RenderError, match=fragment):
        render_depth(scene, poses)  # type: ignore[arg-type]
    with pytest.raises(RenderError, match=fragment):
        ground_truth_distances(scene, poses)  # type: ignore[arg-type]


def test_render_other_exceptions() -> None:
    scene, pose = get_scene("fig3"), _poses([[0, 0, 0]])
    with pytest.raises(RenderError, match="scene: expected a torchnav Scene"):
        render_depth("fig3", pose)  # type: ignore[arg-type]
    with pytest.raises(RenderError, match="camera: expected a torchnav Camera"):
        render_depth(scene, pose, camera=50)  # type: ignore[arg-type]
    with pytest.raises(RenderError, match="chunk_size"):
        render_depth(scene, pose, chunk_size=-1)
    with pytest.raises(RenderError, match="directions_deg"):
        ground_truth_distances(scene, pose, directions_deg=(60.0, math.nan))
    with pytest.raises(RenderError, match="directions_deg"):
        ground_truth_distances(scene, pose, directions_deg=())
    with pytest.raises(RenderError, match="directions_deg"):
        ground_truth_distances(scene, pose, directions_deg="60")
    assert issubclass(RenderError, ValueError)
    assert issubclass(RenderError, InputError) and issubclass(RenderError, TorchnavError)


# --------------------------------------------------------------------- ground truth


def test_ground_truth_fig3_paper_values() -> None:
    # docs/model.md §2: (20, 20/sqrt(3), 20/sqrt(3)) for beta = (+60, 0, -60) at (10, 5, 30 deg).
    gt = ground_truth_distances(get_scene("fig3"), _poses([[10.0, 5.0, 30.0]]))
    assert gt.shape == (1, 3) and gt.dtype == F64
    expected = torch.tensor([[20.0, 20 / math.sqrt(3), 20 / math.sqrt(3)]], dtype=F64)
    torch.testing.assert_close(gt, expected, rtol=0, atol=1e-6)
    assert gt[0].tolist() == pytest.approx([20.000, 11.547, 11.547], abs=1e-3)


def test_ground_truth_axis_aligned_known_values() -> None:
    scene = get_scene("fig3")  # x in [-30, 30], z in [-15, 15]
    gt = ground_truth_distances(scene, _poses([[0, 0, 0], [0, 0, 90], [20, -10, 180]]))
    s3 = math.sqrt(3)
    expected = [
        [30.0, 15.0, 30.0],  # +60: min(30 / sin 60, 15 / cos 60) = 30; ahead z = 15
        [10 * s3, 30.0, 10 * s3],  # facing +x: ahead 30; +-60 reach z = -+15 at 15 / cos 30
        [10 / math.cos(math.radians(30)) * 1, 5.0, 10 / math.cos(math.radians(30))],
    ]
    # Third pose faces -z from (20, -10): ahead z = -15 at 5; +60 (heading 240 deg, toward
    # -x, -z) reaches z = -15 at 5 / cos 60 = 10 before x = -30; -60 (heading 120 deg,
    # toward +x, -z) reaches x = 30 at 10 / sin 60 = 11.547 or z = -15 at 10: 10.
    expected[2] = [10.0, 5.0, 10.0]
    torch.testing.assert_close(gt, torch.tensor(expected, dtype=F64), rtol=0, atol=1e-9)
    # Custom directions, in the given order; 90 deg right of heading 0 is +x: 30.
    gt = ground_truth_distances(scene, _poses([[0, 0, 0]]), directions_deg=[90.0, -90.0, 180.0])
    torch.testing.assert_close(gt, torch.tensor([[30.0, 30.0, 15.0]], dtype=F64))


@pytest.mark.parametrize("method", ["auto", "walls", "mesh"])
def test_ground_truth_sees_walls_lower_than_the_camera(tmp_path, method) -> None:
    """Walls 5 cm high, camera at 10 cm: the robot collides with them, so ground truth
    measures them, as for tall walls (it used to read 1000 cm in every direction)."""
    toml = tmp_path / "low.toml"
    toml.write_text(f"walls = {box_walls(60.0, 30.0)}\nwall_height = 5\n")
    low = load_toml_scene(toml)
    poses = _poses([[0, 0, 0], [3, 4, 45], [-20, 10, 200]])
    tall = ground_truth_distances(get_scene("simple"), poses, method="mesh")
    gt = ground_truth_distances(low, poses, method=method)
    torch.testing.assert_close(gt, tall, rtol=0, atol=1e-9)
    assert bool((gt < 100.0).all())
    # the images do see over them: the rows above the horizon are sky
    _, valid = render_depth(low, poses[:1])
    assert not bool(valid[0, 0].any()) and bool(valid[0, -1].all())


@pytest.mark.parametrize("backend", ["native", "torch"])
def test_environment_ground_truth_sees_low_walls(tmp_path, backend) -> None:
    """``NavigationEnv(sensor="gt")`` senses the low walls on every backend (the C walls
    caster where it builds, the torch one otherwise), and its readings equal
    :func:`ground_truth_distances` (the ranges the collision check stops the robot at)."""
    from torchnav.envs.navigation import NavigationEnv

    toml = tmp_path / "low.toml"
    toml.write_text(f"walls = {box_walls(60.0, 30.0)}\nwall_height = 5\n")
    env = NavigationEnv(str(toml), "gt", num_envs=8, seed=3, backend=backend)
    obs = env.reset()
    assert env.truth.caster.native == (backend == "native" and native_status()["native"])
    expected = ground_truth_distances(get_scene("simple"), env.poses)
    torch.testing.assert_close(obs.distances, expected, rtol=0, atol=1e-9)
    assert bool((obs.distances < 100.0).all())


def test_ground_truth_no_hit_gives_max_range_and_float32() -> None:
    near = ground_truth_distances(get_scene("fig3"), _poses([[10, 5, 30]]), Camera(max_range=15.0))
    torch.testing.assert_close(
        near, torch.tensor([[15.0, 20 / math.sqrt(3), 20 / math.sqrt(3)]], dtype=F64)
    )
    g32 = ground_truth_distances(get_scene("fig3"), _poses([[10, 5, 30]]).float())
    assert g32.dtype == torch.float32
    torch.testing.assert_close(
        g32, torch.tensor([[20.0, 11.547005, 11.547005]]), rtol=1e-5, atol=1e-5
    )


def test_ground_truth_batched_equals_single_and_matches_trimesh() -> None:
    scene = get_scene("complex")
    poses = _random_poses(scene, 16, torch.Generator().manual_seed(11))
    gt = ground_truth_distances(scene, poses)
    for b in range(4):
        torch.testing.assert_close(
            ground_truth_distances(scene, poses[b : b + 1]), gt[b : b + 1], rtol=0, atol=0
        )
    # Independent oracle: the same horizontal rays through trimesh.
    beta = torch.tensor([math.radians(a) for a in (60.0, 0.0, -60.0)], dtype=F64)
    ang = (poses[:, 2:3] + beta).reshape(-1)
    dirs = torch.stack([torch.sin(ang), torch.zeros_like(ang), torch.cos(ang)], dim=1).numpy()
    eye = torch.stack([poses[:, 0], torch.full((16,), 10.0, dtype=F64), poses[:, 1]], dim=1)
    origins = eye.repeat_interleave(3, dim=0).numpy()
    oracle = _trimesh_first_hit(origins, dirs, scene.triangles.numpy())
    oracle = np.minimum(oracle, 1000.0)
    np.testing.assert_allclose(gt.reshape(-1).numpy(), oracle, rtol=0, atol=1e-6)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_render_on_cuda_matches_cpu() -> None:
    scene = get_scene("complex")
    poses = _random_poses(scene, 8, torch.Generator().manual_seed(12))
    depth, valid = render_depth(scene, poses)
    d_gpu, v_gpu = render_depth(scene, poses.cuda())
    assert d_gpu.is_cuda and torch.equal(v_gpu.cpu(), valid)
    torch.testing.assert_close(d_gpu.cpu(), depth, rtol=0, atol=1e-9)
    gt = ground_truth_distances(scene, poses.cuda())
    torch.testing.assert_close(gt.cpu(), ground_truth_distances(scene, poses), rtol=0, atol=1e-9)
