"""Tests of scenes: the fixed scenes, TOML/OBJ loading, wall slicing and bad input (model.md §2)."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest
import torch

from torchnav.scene import (
    COMPLEX_INNER_WALLS,
    DEFAULT_WALL_HEIGHT,
    SCENES,
    Scene,
    SceneError,
    SceneWarning,
    box_walls,
    floor_quad,
    get_scene,
    has_floor,
    load_scene,
    parse_obj,
    scene_from_walls,
    slice_walls,
    wall_quad,
)


def _canonical(walls: torch.Tensor) -> list[tuple[float, ...]]:
    """Wall segments as a sorted list of end-point-ordered tuples (orientation-free)."""
    out = []
    for x1, z1, x2, z2 in walls.tolist():
        a, b = (round(x1, 9), round(z1, 9)), (round(x2, 9), round(z2, 9))
        out.append((*min(a, b), *max(a, b)))
    return sorted(out)


def _write_obj(path: Path, triangles: torch.Tensor) -> None:
    lines = ["# written by test_scene", "o room"]
    for tri in triangles.tolist():
        lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in tri]
    lines += [f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}" for i in range(triangles.shape[0])]
    path.write_text("\n".join(lines) + "\n")


BOX_OBJ = """\
# a 60 x 30 box of four wall quads (y up) and a floor quad
v -30 0 -15
v 30 0 -15
v 30 0 15
v -30 0 15
v -30 100 -15
v 30 100 -15
v 30 100 15
v -30 100 15
vn 0 1 0
f 1//1 2//1 6//1 5//1
f 2/1/1 3/1/1 7/1/1 6/1/1
f -6 -5 -1 -2
f 4 1 5 8
f 1 2 3 4
"""


# ---------------------------------------------------------------------------- fixed scenes


def test_fixed_scenes_smoke_and_shapes() -> None:
    assert sorted(SCENES) == ["complex", "fig3", "gallery", "l_room", "simple"]
    for name in SCENES:
        scene = get_scene(name)
        assert isinstance(scene, Scene) and scene.name == name
        assert scene.triangles.dtype == torch.float64 and scene.walls.dtype == torch.float64
    fig3 = get_scene("fig3")
    assert fig3.triangles.shape == (10, 3, 3) and fig3.walls.shape == (4, 4)
    assert fig3.bounds == (-30.0, -15.0, 30.0, 15.0) == fig3.spawn
    assert float(fig3.triangles[..., 1].max()) == DEFAULT_WALL_HEIGHT
    cplx = get_scene("complex")
    assert cplx.triangles.shape == (2 * 14 + 2, 3, 3) and cplx.walls.shape == (14, 4)
    assert cplx.bounds == (-45.0, -30.0, 45.0, 30.0)
    torch.testing.assert_close(cplx.walls[4:], torch.tensor(COMPLEX_INNER_WALLS).double())


def test_load_scene_names_equal_get_scene() -> None:
    for name in SCENES:
        a, b = load_scene(name), get_scene(name)
        assert torch.equal(a.triangles, b.triangles) and torch.equal(a.walls, b.walls)


def test_unknown_scene_name_lists_valid_names() -> None:
    for call in (get_scene, load_scene):
        with pytest.raises(SceneError, match=r"unknown name 'kitchen'.*complex.*fig3.*simple"):
            call("kitchen")


def test_scene_bounds_without_walls_uses_triangles() -> None:
    scene = Scene(wall_quad(0, 0, 4, 2, 5.0), torch.zeros(0, 4, dtype=torch.float64), (0, 0, 4, 2))
    assert scene.bounds == (0.0, 0.0, 4.0, 2.0)


# ---------------------------------------------------------------------------- TOML


def test_toml_round_trip(tmp_path: Path) -> None:
    walls = [*box_walls(40.0, 20.0), [-5.0, -5.0, 5.0, 5.0]]
    rows = ", ".join("[" + ", ".join(repr(v) for v in w) + "]" for w in walls)
    path = tmp_path / "room.toml"
    path.write_text(
        f'name = "my room"\nwall_height = 50\nspawn = [-10, -5, 10, 5.5]\nwalls = [{rows}]\n'
    )
    scene = load_scene(path)
    expected = scene_from_walls(walls, 50.0, [-10, -5, 10, 5.5], "my room")
    assert scene.name == "my room" and scene.spawn == (-10.0, -5.0, 10.0, 5.5)
    assert torch.equal(scene.triangles, expected.triangles)
    assert torch.equal(scene.walls, torch.tensor(walls, dtype=torch.float64))
    assert float(scene.triangles[..., 1].max()) == 50.0
    # String paths work too, and the defaults: name = stem, height 100, spawn = bounds.
    minimal = tmp_path / "Box.TOML"
    minimal.write_text(f"walls = [{rows}]\n")
    scene = load_scene(str(minimal))
    assert scene.name == "Box" and scene.spawn == scene.bounds == (-20.0, -10.0, 20.0, 10.0)
    assert float(scene.triangles[..., 1].max()) == DEFAULT_WALL_HEIGHT


# ---------------------------------------------------------------------------- OBJ


def test_obj_round_trip_of_complex_scene(tmp_path: Path) -> None:
    original = get_scene("complex")
    path = tmp_path / "complex_copy.obj"
    _write_obj(path, original.triangles)
    scene = load_scene(path)
    assert scene.name == "complex_copy"
    assert torch.equal(scene.triangles, original.triangles)  # used as it is
    assert _canonical(scene.walls) == _canonical(original.walls)
    assert scene.spawn == original.bounds


def test_obj_quads_slashes_and_negative_indices(tmp_path: Path) -> None:
    path = tmp_path / "box.obj"
    path.write_text(BOX_OBJ)
    scene = load_scene(path)
    assert scene.triangles.shape == (10, 3, 3)  # five quads, fan-triangulated
    assert _canonical(scene.walls) == _canonical(torch.tensor(box_walls(60.0, 30.0)))
    assert scene.spawn == (-30.0, -15.0, 30.0, 15.0)
    # The third face "f -6 -5 -1 -2" is vertices 3, 4, 8, 7.
    torch.testing.assert_close(
        scene.triangles[4],
        torch.tensor([[30.0, 0, 15], [-30, 0, 15], [-30, 100, 15]], dtype=torch.float64),
    )
    # The renderer sees the same box as the TOML builder's: fig3's ground truth holds.
    from torchnav.render import ground_truth_distances

    pose = torch.tensor([[10.0, 5.0, torch.pi / 6]], dtype=torch.float64)
    torch.testing.assert_close(
        ground_truth_distances(scene, pose),
        ground_truth_distances(get_scene("fig3"), pose),
        rtol=0,
        atol=1e-9,
    )


def test_parse_obj_known_values() -> None:
    tri = parse_obj("v 0 0 0 1.0\nv 1 0 0\nv 1 1 0 \\\n 0.5 0.5 0.5\nf 1 2 3 # comment\n")
    torch.testing.assert_close(
        tri, torch.tensor([[[0.0, 0, 0], [1, 0, 0], [1, 1, 0]]], dtype=torch.float64)
    )
    # A forward reference (positive index to a later vertex) is resolved at the end.
    tri = parse_obj("v 0 0 0\nv 1 0 0\nf 1 2 3\nv 0 1 0\n")
    assert tri.shape == (1, 3, 3)


def test_obj_slice_height_parameter(tmp_path: Path) -> None:
    # An L of two tall walls and a low wall 0..5 high.
    tris = torch.cat(
        [wall_quad(0, 0, 20, 0, 100.0), wall_quad(0, 0, 0, 20, 100.0), wall_quad(5, 5, 10, 10, 5.0)]
    )
    path = tmp_path / "walls.obj"
    _write_obj(path, tris)
    assert load_scene(path).walls.shape == (2, 4)  # the low wall is below 10 cm
    assert load_scene(path, slice_height=2.0).walls.shape == (3, 4)
    _write_obj(path, wall_quad(0, 0, 20, 0, 100.0))
    with pytest.raises(SceneError, match="span no area"):
        load_scene(path)
    with pytest.raises(SceneError, match="slice_height"):
        load_scene(path, slice_height=float("inf"))


# ---------------------------------------------------------------------------- slice_walls


def test_slice_walls_on_box_known_values() -> None:
    box = get_scene("simple")
    walls = slice_walls(box.triangles, 10.0)
    assert walls.shape == (4, 4) and walls.dtype == torch.float64
    assert _canonical(walls) == _canonical(box.walls)
    # Unmerged: each wall quad gives two pieces that meet on the quad's diagonal.
    pieces = slice_walls(box.triangles, 10.0, merge=False)
    assert pieces.shape == (8, 4)
    lengths = torch.hypot(pieces[:, 2] - pieces[:, 0], pieces[:, 3] - pieces[:, 1])
    assert float(lengths.sum()) == pytest.approx(2 * (60 + 30))
    # Above the walls, nothing; an oblique slice of a tilted triangle is a known chord.
    assert slice_walls(box.triangles, 150.0).shape == (0, 4)
    tilted = torch.tensor([[[0.0, 0, 0], [10, 0, 0], [0, 20, 10]]], dtype=torch.float64)
    torch.testing.assert_close(
        slice_walls(tilted, 10.0), torch.tensor([[0.0, 5, 5, 5]], dtype=torch.float64)
    )


def test_slice_walls_edge_in_plane_appears_once() -> None:
    # Two stacked quads with their seam exactly at the slicing height.
    tris = torch.cat(
        [wall_quad(0, 0, 10, 0, 10.0), wall_quad(0, 0, 10, 0, 10.0) + torch.tensor([0, 10.0, 0])]
    )
    walls = slice_walls(tris, 10.0)
    assert _canonical(walls) == [(0.0, 0.0, 10.0, 0.0)]


def test_slice_walls_exceptions() -> None:
    with pytest.raises(SceneError, match=r"triangles: expected shape \(T, 3, 3\)"):
        slice_walls(torch.zeros(4, 3), 10.0)
    with pytest.raises(SceneError, match="height"):
        slice_walls(get_scene("fig3").triangles, float("nan"))


# ---------------------------------------------------------------------------- bad input


def _scene_error(path: Path, text: str, fragment: str) -> SceneError:
    """Writes ``text`` to ``path``; ``load_scene(path)`` must raise a SceneError that matches
    ``fragment`` and names the file. Returns it."""
    path.write_text(text)
    with pytest.raises(SceneError, match=fragment) as info:
        load_scene(path)
    assert str(path) in str(info.value)
    return info.value


WALLS_OK = "[[-30, -15, 30, -15], [30, -15, 30, 15], [30, 15, -30, 15], [-30, 15, -30, -15]]"


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("walls = [[0, 0, 1, 1]", "not valid TOML"),  # truncated
        ("walls = = 3", "not valid TOML"),
        ("wall_height = 50\n", "missing the required key 'walls'"),
        (f"walls = {WALLS_OK}\nwall_heigth = 5\n", "unknown key 'wall_heigth'"),
        ("walls = 5\n", "'walls' must be a non-empty list"),
        ("walls = []\n", "'walls' must be a non-empty list"),
        ("walls = [[0, 0, 1]]\n", r"'walls\[0\]' must have exactly 4 numbers"),
        ("walls = [[0, 0, 1, 1, 2]]\n", r"'walls\[0\]' must have exactly 4 numbers"),
        ("walls = [[0, 0, 1, 1], 7]\n", r"'walls\[1\]' must be a list of 4 numbers"),
        ('walls = [[0, 0, "a", 1]]\n', r"'walls\[0\]' must hold numbers only"),
        ("walls = [[0, 0, true, 1]]\n", r"'walls\[0\]' must hold numbers only"),
        ("walls = [[0, 0, nan, 1]]\n", r"'walls\[0\]' must hold finite numbers"),
        ("walls = [[0, 0, inf, 1]]\n", r"'walls\[0\]' must hold finite numbers"),
        (f"walls = {WALLS_OK}\nwall_height = -1\n", "'wall_height' must be a positive number"),
        (f"walls = {WALLS_OK}\nwall_height = 0\n", "'wall_height' must be a positive number"),
        (f"walls = {WALLS_OK}\nwall_height = nan\n", "'wall_height' must be a positive number"),
        (f'walls = {WALLS_OK}\nwall_height = "tall"\n', "'wall_height' must be a positive"),
        (f"walls = {WALLS_OK}\nspawn = [0, 0, 1]\n", "'spawn' must have exactly 4 numbers"),
        (f"walls = {WALLS_OK}\nspawn = [5, 0, 1, 1]\n", "spawn: expected .* xmin < xmax"),
        (f"walls = {WALLS_OK}\nname = 3\n", "'name' must be a non-empty string"),
        ("walls = [[1, 1, 1, 1], [0, 0, 5, 5]]\n", r"walls\[0\]: expected two distinct end"),
    ],
)
def test_toml_exceptions(tmp_path: Path, text: str, fragment: str) -> None:
    error = _scene_error(tmp_path / "bad.toml", text, fragment)
    assert "\n" not in str(error)


def test_toml_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\xff\xfe\x00walls")
    with pytest.raises(SceneError, match="not a UTF-8 text file"):
        load_scene(path)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", r"no faces \('f' lines\)"),
        ("# empty\n", "no faces"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "line 4: vertex index 4 out of range"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -4\n", "line 4: vertex index -4 out of range"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "line 4: vertex index 0 is invalid"),
        ("v 0 0 0\nv 1 0 0\nf 1 2\n", "line 3: a face needs at least 3 vertices"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 b 3\n", "line 4: expected integer vertex indices"),
        ("v 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "line 1: expected 'v x y z'"),
        ("v 0 0 x\n", "line 1: expected 'v x y z'"),
        ("v 0 nan 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "line 1: expected finite vertex"),
        ("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "line 4: face gives a zero-area triangle"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 2\n", "line 4: face gives a zero-area triangle"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3 \\\n", "file ends inside a continued line"),
        ("v 0 0 0\nv 1 0 0\nv 0 0 1\nf 1 2 3\n", "no wall of the mesh crosses"),
    ],
)
def test_obj_exceptions(tmp_path: Path, text: str, fragment: str) -> None:
    _scene_error(tmp_path / "bad.obj", text, fragment)


def test_file_exceptions(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match="no such scene file"):
        load_scene(tmp_path / "missing.toml")
    with pytest.raises(SceneError, match="no such scene file"):
        load_scene(tmp_path / "missing.obj")
    (tmp_path / "dir.toml").mkdir()
    with pytest.raises(SceneError, match="not a regular file"):
        load_scene(tmp_path / "dir.toml")
    for name in ("room.json", "room.stl"):
        with pytest.raises(SceneError, match=r"unknown scene file extension '\.(json|stl)'"):
            load_scene(tmp_path / name)
    (tmp_path / "noext").write_text("walls = []")
    with pytest.raises(SceneError, match="unknown scene file extension '\\(none\\)'"):
        load_scene(tmp_path / "noext")
    with pytest.raises(SceneError, match="expected a scene name or a path"):
        load_scene(42)  # type: ignore[arg-type]


def test_scene_error_is_value_error() -> None:
    assert issubclass(SceneError, ValueError)
    with pytest.raises(ValueError):
        get_scene("nope")


# ---------------------------------------------------------------------------- floors

NO_FLOOR_OBJ = "\n".join(BOX_OBJ.splitlines()[:-1]) + "\n"  # the box without its floor quad


def test_has_floor_known_values() -> None:
    walls = torch.tensor(box_walls(60.0, 30.0), dtype=torch.float64)
    box = get_scene("simple")
    assert has_floor(box.triangles, box.walls, 10.0)
    assert not has_floor(box.triangles[:-2], box.walls, 10.0)  # the floor's two triangles
    floor = floor_quad(-30.0, -15.0, 30.0, 15.0)
    assert not has_floor(floor + torch.tensor([0.0, 20.0, 0.0]), walls, 10.0)  # above y = 10
    assert not has_floor(floor + torch.tensor([100.0, 0.0, 0.0]), walls, 10.0)  # beside them
    tilted = floor.clone()
    tilted[:, :, 1] = tilted[:, :, 0] * 0.1  # 5.7 deg: still a floor
    assert has_floor(tilted - torch.tensor([0.0, 5.0, 0.0]), walls, 10.0)
    steep = floor.clone()
    steep[:, :, 1] = steep[:, :, 0] * 2.0  # 63 deg from horizontal: a ramp, not a floor
    assert not has_floor(steep, walls, 1e9)


def test_obj_without_floor_warns_once_per_file(tmp_path: Path) -> None:
    """A mesh without a floor: one SceneWarning naming the file, however often it is
    loaded; another such file warns for itself; a mesh with a floor never warns."""
    a, b, ok = tmp_path / "a.obj", tmp_path / "b.obj", tmp_path / "ok.obj"
    a.write_text(NO_FLOOR_OBJ)
    b.write_text(NO_FLOOR_OBJ)
    ok.write_text(BOX_OBJ)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # no deduplication by the warnings module itself
        for _ in range(3):
            load_scene(a)
            load_scene(ok)
        load_scene(b)
    messages = [str(w.message) for w in caught if issubclass(w.category, SceneWarning)]
    assert len(messages) == 2 and len(caught) == 2, [str(w.message) for w in caught]
    assert messages[0].startswith(f"{a}: the mesh has no floor")
    assert messages[1].startswith(f"{b}: the mesh has no floor")
    assert "no-ground rule" in messages[0]
