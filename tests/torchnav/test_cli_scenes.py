"""Shipped scenes by name (``--scene l_room``) from any folder, and ``estimate --images``'s
fused result."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import torchnav
from torchnav.cli import main
from torchnav.scene import SCENES, SHIPPED_SCENES, get_scene, load_scene


def test_shipped_scene_files_are_scenes_by_name():
    assert SHIPPED_SCENES == Path(torchnav.__file__).parent / "scenes"
    for path in sorted(SHIPPED_SCENES.glob("*.toml")):
        assert path.stem in SCENES
        by_name, by_path = get_scene(path.stem), load_scene(path)
        assert by_name.name == path.stem
        assert by_name.walls.equal(by_path.walls) and by_name.triangles.equal(by_path.triangles)
    assert {"l_room", "gallery"} <= set(SCENES)


def _json(capsys, *argv: str) -> dict:
    assert main(list(argv)) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


def test_estimate_scene_l_room_by_name_from_another_folder(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no torchnav/scenes/ here: the name alone finds the room
    pose = ("--pose", "0", "0", "0", "--sensor", "gt", "--json")
    by_name = _json(capsys, "estimate", "--scene", "l_room", *pose)
    by_path = _json(capsys, "estimate", "--scene", str(SHIPPED_SCENES / "l_room.toml"), *pose)
    assert by_name["ground_truth"] == by_path["ground_truth"]


def test_scene_help_lists_the_shipped_scenes(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "one of fig3, simple, complex, gallery, l_room, or a scene file" in text


def test_estimate_images_gives_the_fused_result_of_the_scene_form(capsys, tmp_path):
    pytest.importorskip("cv2")
    where = ("--pose", "0", "0", "0", "--motion", "2", "0")
    assert main(["render", "--scene", "l_room", *where, "--images", str(tmp_path / "im")]) == 0
    images = _json(capsys, "estimate", "--images", str(tmp_path / "im"), "--json")
    scene = _json(capsys, "estimate", "--scene", "l_room", *where, "--sensor", "fused-image",
                  "--json")  # fmt: skip
    assert images["fused"]["distances"] == pytest.approx(scene["fused-image"]["distances"])
    assert images["fused"]["confidence"] == pytest.approx(scene["fused-image"]["confidence"])
    only = _json(capsys, "estimate", "--images", str(tmp_path / "im"), "--sensor", "fused",
                 "--json")  # fmt: skip
    assert only["fused"] == images["fused"] and "stereo" not in only and "flow" not in only


def test_estimate_images_fuses_with_the_configured_widths(capsys, tmp_path):
    """With ``--set`` tuning widths, the image set's fused result still equals the scene
    form's ``fused-image``: both weigh the cues by the configured widths."""
    pytest.importorskip("cv2")
    where = ("--pose", "0", "0", "0", "--motion", "2", "0")
    widths = ("--set", "stereo.sigma_distance=0.4", "--set", "flow.sigma_distance=0.3")
    assert main(["render", "--scene", "l_room", *where, "--images", str(tmp_path / "im")]) == 0
    images = _json(capsys, "estimate", "--images", str(tmp_path / "im"), *widths, "--json")
    scene = _json(capsys, "estimate", "--scene", "l_room", *where, "--sensor", "fused-image",
                  *widths, "--json")  # fmt: skip
    assert images["fused"]["distances"] == pytest.approx(scene["fused-image"]["distances"])
    assert images["fused"]["confidence"] == pytest.approx(scene["fused-image"]["confidence"])
