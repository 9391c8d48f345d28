"""The image sensors: textures, rendered images, disparity and flow measured from them.

Run with ``-s`` to see the accuracy table of the small study.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("cv2")

from layers.checks import ConfigError, InputError, TorchnavError
from torchnav.camera import Camera
from torchnav.caster import native_status
from torchnav.cli import main
from torchnav.images import (
    Calibration,
    ExtraMissingError,
    FlowImageSensor,
    ImageError,
    ImageParams,
    ImageRenderer,
    StereoImageSensor,
    estimate_disparity,
    estimate_flow,
    estimate_image_set,
    pool_valid,
    read_image_set,
    render_image_set,
    stereo_poses,
    write_image_set,
)
from torchnav.render import ground_truth_distances
from torchnav.scene import SceneError, get_scene, load_scene
from torchnav.textures import Texture, TextureBank, TextureError, texture_tile

DIRS = (60.0, 0.0, -60.0)
GALLERY = Path(__file__).resolve().parents[2] / "torchnav" / "scenes" / "gallery.toml"
POSE_DEG = (-10.0, -5.0, 60.0)


def _pose(x: float, z: float, heading_deg: float) -> torch.Tensor:
    return torch.tensor([[x, z, math.radians(heading_deg)]], dtype=torch.float64)


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


BOX = "walls = [[-30, -15, 30, -15], [30, -15, 30, 15], [30, 15, -30, 15], [-30, 15, -30, -15]]\n"


# ------------------------------------------------------------------------- textures


def test_texture_tiles_are_reproducible_and_seeded():
    a = texture_tile(Texture(seed=3), 128)
    assert torch.equal(a, texture_tile(Texture(seed=3), 128))
    assert not torch.equal(a, texture_tile(Texture(seed=4), 128))
    assert 0.0 <= float(a.min()) and float(a.max()) <= 1.0
    assert abs(float(a.mean()) - 0.5) < 0.05 and 0.1 < float(a.std()) < 0.3
    plain = texture_tile(Texture(kind="plain", mean=0.7))
    assert plain.shape == (1, 1) and float(plain) == pytest.approx(0.7)


def test_mip_sampling_filters_detail_finer_than_the_footprint():
    """Sampled at a footprint of one texel the tile's contrast is there; at a footprint of
    the whole tile only its mean is left."""
    bank = TextureBank([Texture(seed=5)], texels=256)
    gen = torch.Generator().manual_seed(0)
    u = torch.rand(4000, generator=gen) * 64
    v = torch.rand(4000, generator=gen) * 64
    m = torch.zeros(4000, dtype=torch.long)
    sharp = bank.sample(m, u, v, torch.full((4000,), 0.25))
    blurred = bank.sample(m, u, v, torch.full((4000,), 1e4))
    assert float(sharp.std()) > 0.1
    assert float(blurred.std()) < 1e-6
    assert float(blurred.mean()) == pytest.approx(float(texture_tile(Texture(seed=5), 256).mean()),
                                                  abs=1e-5)  # fmt: skip


def test_scene_file_textures_and_their_errors(tmp_path):
    good = tmp_path / "room.toml"
    good.write_text(BOX + '[textures]\nfloor = { seed = 9 }\nwall2 = { kind = "plain" }\n')
    scene = load_scene(good)
    assert scene.textures["floor"].seed == 9 and scene.textures["floor"].mean == 0.35
    assert scene.textures["wall2"].kind == "plain"
    for body, message in [
        ("[textures]\nceiling = { seed = 1 }\n", "unknown material 'ceiling'"),
        ("[textures]\nwall4 = { seed = 1 }\n", "textures.wall4: the scene has 4 walls"),
        ("[textures]\nwalls = { colour = 1 }\n", "unknown field 'colour'"),
        ("[textures]\nwalls = { mean = 3 }\n", "textures.walls.mean: expected a number in [0, 1]"),
        ('[textures]\nwalls = { kind = "wood" }\n', "kind: expected one of"),
    ]:
        bad = tmp_path / "bad.toml"
        bad.write_text(BOX + body)
        with pytest.raises(SceneError) as err:
            load_scene(bad)
        assert str(bad) in str(err.value) and message in str(err.value), str(err.value)
        assert "\n" not in str(err.value)
    with pytest.raises(TextureError):
        Texture(feature_cm=0.1)


# ------------------------------------------------------------------------- rendering


def test_rendered_images_are_reproducible_from_the_seed():
    scene, cam = get_scene("complex"), Camera()
    p = _pose(5.0, -3.0, 40.0)
    a = ImageRenderer(scene, cam, ImageParams()).render(p)
    b = ImageRenderer(scene, cam, ImageParams()).render(p)
    c = ImageRenderer(scene, cam, ImageParams(texture_seed=1)).render(p)
    assert a.shape == (1, 200, 200) and a.dtype == torch.uint8
    assert torch.equal(a, b)
    assert float((a.float() - c.float()).abs().mean()) > 5.0  # other textures, same room
    torch_path = ImageRenderer(scene, cam, ImageParams(), native=False).render(p)
    assert float((a.int() - torch_path.int()).abs().max()) <= 1  # C or torch depth: same images


@pytest.mark.parametrize("name", ["simple", "complex", "gallery"])
@pytest.mark.parametrize("supersample", [1, 2])
def test_c_images_equal_the_torch_reference(name, supersample):
    """``tn_render_image`` shades as :meth:`ImageRenderer.shade` does, in float32 like it:
    the same grey levels but where the last bit of a float32 rounds a level the other way
    (libm's sin, cos and log2 against torch's)."""
    if not native_status()["native"]:
        pytest.skip("the C renderer does not build here")
    scene = load_scene(GALLERY) if name == "gallery" else get_scene(name)
    camera = Camera(width=20, height=20)
    params = ImageParams(supersample=supersample)
    fast = ImageRenderer(scene, camera, params)
    reference = ImageRenderer(scene, camera, params, native=False)
    assert fast.native and not reference.native
    gen = torch.Generator().manual_seed(1)
    xz = torch.cat([scene.walls[:, :2], scene.walls[:, 2:]])
    lo, hi = xz.amin(0).double() + 2, xz.amax(0).double() - 2
    u = torch.rand(24, 3, generator=gen, dtype=torch.float64)
    poses = torch.cat([lo + (hi - lo) * u[:, :2], (u[:, 2:] - 0.5) * 2 * math.pi], dim=1)
    a, b = fast.render(poses), reference.render(poses)
    diff = (a.int() - b.int()).abs()
    assert int(diff.max()) <= 1
    assert float((diff > 0).double().mean()) <= 1e-3
    assert bool((a != round(0.8 * 255)).any())  # not all sky


def test_a_pickled_renderer_renders_the_same_images():
    import pickle

    renderer = ImageRenderer(get_scene("simple"), Camera(width=10, height=10))
    copy = pickle.loads(pickle.dumps(renderer))
    p = _pose(*POSE_DEG)
    assert copy.native == renderer.native
    assert torch.equal(copy.render(p), renderer.render(p))


def test_sky_and_walls_render_where_the_analytic_map_says():
    """Pixels without a surface have the sky's intensity; the others a texture's."""
    from torchnav.render import render_depth

    scene = get_scene("simple")
    cam = Camera(width=20, height=20)
    prm = ImageParams(sky=1.0, scale=1)
    p = _pose(-25.0, 0.0, 90.0)  # far wall 55 cm away: sky above it
    img = ImageRenderer(scene, cam, prm).render(p)[0]
    _, valid = render_depth(scene, p, cam)
    assert bool((~valid[0]).any())
    assert bool((img[~valid[0]] == 255).all())
    assert bool((img[valid[0]] < 255).float().mean() > 0.95)


def test_stereo_rig_puts_the_right_camera_to_the_right():
    """Eq. 1's sign: the right camera is ``b`` to the camera's right, and a frontal wall's
    measured disparity is positive, ``f b / Z`` (scaled to the templates' baseline)."""
    p = _pose(0.0, 0.0, 90.0)  # heading +x: the right is -z
    q = stereo_poses(p, 2.0)
    assert q[0].tolist() == pytest.approx([0.0, -2.0, math.pi / 2])
    scene, cam = get_scene("simple"), Camera()
    sensor = StereoImageSensor(scene, cam, DIRS)
    disp, valid = sensor.maps(p)
    centre = disp[0, 15:25, 22:28][valid[0, 15:25, 22:28]]
    expected = cam.focal_length * 10.0 / 30.0  # the wall x = 30 is 30 cm ahead
    assert centre.numel() > 40
    assert float(centre.median()) == pytest.approx(expected, rel=0.03)


# ------------------------------------------------------------------------- estimation


def test_pool_valid_keeps_invalid_pixels_invalid():
    values = torch.arange(16.0, dtype=torch.float64).reshape(1, 1, 4, 4)
    valid = torch.zeros(1, 4, 4, dtype=torch.bool)
    valid[0, 0, :2] = True  # half of the first block
    valid[0, 2, 2] = True  # a quarter of the last one
    out, good = pool_valid(values, valid, 2, 0.5)
    assert good[0].tolist() == [[True, False], [False, False]]
    assert out[0, 0].tolist() == [[0.5, 0.0], [0.0, 0.0]]


def test_a_textureless_wall_gives_invalid_disparity_not_a_wrong_distance(tmp_path):
    """The wall ahead without texture: no disparity on it, and the distance ahead is "far"
    with confidence 0 (or, from its textured border, right); the same wall textured is
    measured."""
    path = tmp_path / "plain.toml"
    path.write_text(BOX + '[textures]\nwall1 = { kind = "plain", mean = 0.6 }\n')
    p = _pose(0.0, 0.0, 90.0)  # facing wall1, x = 30, 30 cm ahead
    truth = ground_truth_distances(get_scene("simple"), p)[0, 1].item()
    shares = {}
    for name, scene in (("plain", load_scene(path)), ("textured", get_scene("simple"))):
        sensor = StereoImageSensor(scene, Camera(), DIRS)
        _, valid = sensor.maps(p)
        shares[name] = float(valid[0, 15:25, 22:28].double().mean())
        res = sensor.read(p)
        d, conf = res.distances[0, 1].item(), res.confidence[0, 1].item()
        if name == "plain":
            assert conf == 0.0 or abs(d - truth) <= 0.1 * truth, (d, conf)
        else:
            assert abs(d - truth) <= 0.1 * truth and conf > 0.5
    assert shares["plain"] <= 0.05
    assert shares["textured"] >= 0.9


def test_flow_image_sensor_measures_the_motion():
    scene, cam = get_scene("simple"), Camera()
    sensor = FlowImageSensor(scene, cam, DIRS)
    p = torch.cat([_pose(*POSE_DEG), _pose(-5.0, 3.0, 10.0)])
    for v, om_deg in ((2.0, 0.0), (0.0, 30.0), (0.0, -30.0)):
        res = sensor.read(p, torch.full((2,), v), torch.full((2,), math.radians(om_deg)))
        assert res.yaw_rate_deg.tolist() == pytest.approx([om_deg] * 2, abs=2.5)
        vt = v - 10.0 * math.radians(om_deg)
        assert res.v_trans.tolist() == pytest.approx([vt] * 2, rel=0.1, abs=0.1)


def test_flow_settings_set_the_flow_and_leave_the_disparity_alone():
    """The ``flow_*`` DIS settings change the measured flow; the disparity is DIS's medium
    preset whatever they (or ``flow``) say."""
    scene, cam = get_scene("simple"), Camera()
    images = StereoImageSensor(scene, cam, DIRS).render(_pose(*POSE_DEG))
    left, right = images["left"][0].numpy(), images["right"][0].numpy()
    f_px = 36.0
    base = estimate_disparity(left, right, ImageParams(), f_px)
    for other in (ImageParams(flow="farneback"), ImageParams(flow_patch_stride=6)):
        got = estimate_disparity(left, right, other, f_px)
        assert np.array_equal(got[0], base[0]) and np.array_equal(got[1], base[1])
    fine = estimate_flow(left, right, None, ImageParams(flow_patch_stride=3,
                                                        flow_descent_iterations=25,
                                                        flow_refinement_iterations=5))  # fmt: skip
    coarse = estimate_flow(left, right, None, ImageParams())
    assert not np.array_equal(fine[0], coarse[0])
    for name in ("flow_patch_stride", "flow_descent_iterations"):
        with pytest.raises(ConfigError, match=name):
            ImageParams(**{name: 0})
    with pytest.raises(ConfigError, match="flow_refinement_iterations"):
        ImageParams(flow_refinement_iterations=-1)


# ------------------------------------------------------------------------- files & CLI


def test_round_trip_render_images_estimate_images(capsys, tmp_path):
    """``render --images`` writes the images; ``estimate --images`` reads them back and
    gives the distances of the in-memory sensors at that pose and motion."""
    out = tmp_path / "shot"
    x, z, h = POSE_DEG
    code, _, err = _cli(capsys, "render", "--scene", "simple", "--pose", str(x), str(z),
                        str(h), "--motion", "0", "30", "--images", str(out))  # fmt: skip
    assert code == 0 and err == ""
    assert sorted(p.name for p in out.iterdir()) == [
        "camera.toml", "left.png", "next.png", "prev.png", "right.png",
    ]  # fmt: skip
    code, text, err = _cli(capsys, "estimate", "--images", str(out), "--json")
    assert code == 0 and err == ""
    res = json.loads(text)
    scene, cam = get_scene("simple"), Camera()
    p = _pose(x, z, h)
    v, om = torch.tensor([0.0]), torch.tensor([math.radians(30.0)])
    st = StereoImageSensor(scene, cam, DIRS)
    fl = FlowImageSensor(scene, cam, DIRS)
    assert res["stereo"]["distances"] == pytest.approx(st.read(p).distances[0].tolist(), abs=1e-9)
    fres = fl.read(p, v, om)
    assert res["flow"]["distances"] == pytest.approx(fres.distances[0].tolist(), abs=1e-9)
    assert res["flow"]["omega_deg"] == pytest.approx(float(fres.yaw_rate_deg[0]), abs=1e-9)
    # the per-step path (the templates' fast backends) agrees
    assert st(p).tolist()[0] == pytest.approx(res["stereo"]["distances"], abs=1e-6)
    assert fl(p, v.double(), om.double()).tolist()[0] == pytest.approx(
        res["flow"]["distances"], abs=1e-6
    )
    code, text, _ = _cli(capsys, "estimate", "--images", str(out))
    assert code == 0 and "stereo (cm)" in text and "flow motion estimate" in text
    # the same images again: byte for byte
    again = tmp_path / "again"
    _cli(capsys, "render", "--scene", "simple", "--pose", str(x), str(z), str(h), "--motion",
         "0", "30", "--images", str(again))  # fmt: skip
    for name in ("left.png", "right.png", "prev.png", "next.png", "camera.toml"):
        assert (out / name).read_bytes() == (again / name).read_bytes(), name


def test_estimate_images_without_prev_uses_the_forward_difference(tmp_path):
    image_set = render_image_set(get_scene("simple"), _pose(*POSE_DEG), 2.0, 0.0)
    write_image_set(tmp_path / "s", image_set)
    (tmp_path / "s" / "prev.png").unlink()
    res = estimate_image_set(tmp_path / "s")
    truth = ground_truth_distances(get_scene("simple"), _pose(*POSE_DEG))[0].tolist()
    assert res["flow"]["v_trans"] == pytest.approx(2.0, rel=0.15)
    assert res["flow"]["distances"][0] == pytest.approx(truth[0], rel=0.2)


@pytest.fixture
def shot(tmp_path):
    image_set = render_image_set(get_scene("simple"), _pose(*POSE_DEG), 2.0, 0.0)
    folder = tmp_path / "shot"
    write_image_set(folder, image_set)
    return folder


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda d: (d / "left.png").unlink(), "left.png: no such file"),
        (lambda d: (d / "camera.toml").unlink(), "camera.toml: no such file"),
        (lambda d: (d / "right.png").write_bytes(b"not a png"), "right.png: not a PNG image"),
        (lambda d: (d / "next.png").write_bytes(_png(np.zeros((100, 100), np.uint8))),
         "next.png: 100 x 100 pixels; expected 200 x 200"),
        (lambda d: _edit(d, "width = 200", "width = 300"),
         "left.png: 200 x 200 pixels; expected 300"),
        (lambda d: _edit(d, "baseline_cm = 2.0", "baseline_cm = -2.0"), "'baseline_cm' must be"),
        (lambda d: _edit(d, "width = 200", "width = 200\nlens = 3"), "unknown key 'lens'"),
        (lambda d: _edit(d, "width = 200", "width = [200"), "not valid TOML"),
        (lambda d: _resize_all(d, 210), "expected square images whose side is a multiple of 50"),
    ],
    ids=["missing", "no-calibration", "unreadable", "wrong-size", "calibration-mismatch",
         "bad-value", "unknown-key", "bad-toml", "not-the-grid"],
)  # fmt: skip
def test_bad_image_files_give_one_line_and_exit_2(capsys, shot, damage, message):
    damage(shot)
    code, out, err = _cli(capsys, "estimate", "--images", str(shot))
    assert code == 2 and out == ""
    assert err.startswith("torchnav: error: --images: ") and err.count("\n") == 1, err
    assert message in err, err


def _png(image: np.ndarray) -> bytes:
    from torchnav.images import png_bytes

    return png_bytes(image)


def _edit(folder: Path, old: str, new: str) -> None:
    path = folder / "camera.toml"
    path.write_text(path.read_text().replace(old, new, 1))


def _resize_all(folder: Path, side: int) -> None:
    for name in ("left.png", "right.png", "prev.png", "next.png"):
        (folder / name).write_bytes(_png(np.zeros((side, side), np.uint8)))
    _edit(folder, "width = 200", f"width = {side}")
    _edit(folder, "height = 200", f"height = {side}")


def test_estimate_images_refuses_scene_options(capsys, shot):
    code, _, err = _cli(capsys, "estimate", "--images", str(shot), "--scene", "simple")
    assert code == 2 and "--scene: not with --images" in err
    code, _, err = _cli(capsys, "estimate", "--images", str(shot), "--sensor", "gt")
    assert code == 2 and "--sensor: with --images one of all, stereo, flow" in err
    code, _, err = _cli(capsys, "estimate", "--pose", "0", "0", "0")
    assert code == 2 and "--scene: required" in err


def test_read_image_set_reads_what_was_written(shot):
    found = read_image_set(shot)
    assert set(found.images) == {"left.png", "right.png", "prev.png", "next.png"}
    assert found.calibration == Calibration.from_toml((shot / "camera.toml").read_text())
    with pytest.raises(ImageError, match="no such folder"):
        read_image_set(shot / "nothing")


def test_estimate_with_image_sensors_at_poses(capsys):
    x, z, h = POSE_DEG
    code, text, err = _cli(capsys, "estimate", "--scene", "simple", "--pose", str(x), str(z),
                           str(h), "--sensor", "stereo-image", "--json")  # fmt: skip
    assert code == 0 and err == ""
    res = json.loads(text)
    truth = res["ground_truth"]
    got = res["stereo-image"]["distances"]
    assert all(abs(g - t) <= 0.1 * t for g, t in zip(got, truth, strict=True)), (got, truth)


def test_fused_image_sensor_lies_between_its_cues_and_near_the_truth(capsys):
    """``fused-image``: per direction between the two image cues' distances (a weighted
    log mean, or the lower where flow reads an upper bound); the CLI's reference pipeline
    gives the environment path's distances to rounding."""
    from torchnav.images import FusedImageSensor

    scene = get_scene("simple")
    cam = Camera()
    p = torch.cat([_pose(*POSE_DEG), _pose(-5.0, 3.0, 10.0)])
    v = torch.tensor([2.0, 0.0], dtype=torch.float64)
    om = torch.tensor([0.0, math.radians(30)], dtype=torch.float64)
    fused = FusedImageSensor(scene, cam, DIRS)(p, v, om)
    ds = StereoImageSensor(scene, cam, DIRS)(p)
    df = FlowImageSensor(scene, cam, DIRS)(p, v, om)
    assert bool((fused >= torch.minimum(ds, df) - 1e-9).all())
    assert bool((fused <= torch.maximum(ds, df) + 1e-9).all())
    truth = ground_truth_distances(scene, p, cam, DIRS)
    assert float(((fused - truth).abs() <= 0.1 * truth).double().mean()) >= 0.5
    x, z, h = POSE_DEG
    code, text, err = _cli(capsys, "estimate", "--scene", "simple", "--pose", str(x), str(z),
                           str(h), "--sensor", "fused-image", "--json")  # fmt: skip
    assert code == 0 and err == ""
    got = json.loads(text)["fused-image"]["distances"]
    assert got == pytest.approx(fused[0].tolist(), rel=1e-9)


def test_fused_image_weights_read_the_configured_widths():
    """``fused-image`` weighs its cues by the widths of the parameter objects it was built
    with (``--set stereo.sigma_distance=...`` reaches the fusion), not Table 1's."""
    from layers import FlowParams, StereoParams
    from torchnav.fusion import fuse
    from torchnav.images import FusedImageSensor

    stereo, flow = StereoParams(sigma_distance=0.4), FlowParams(sigma_distance=0.3)
    sensor = FusedImageSensor(get_scene("simple"), Camera(), DIRS, stereo, flow)
    sensor.rule = "gated"  # a rule that reads the widths (the default reads variances)
    ds = torch.tensor([[12.0, 30.0, 55.0]], dtype=torch.float64)
    df = torch.tensor([[14.0, 25.0, 70.0]], dtype=torch.float64)
    cs = torch.tensor([[0.9, 0.5, 0.7]], dtype=torch.float64)
    cf = torch.tensor([[0.6, 0.8, 0.4]], dtype=torch.float64)
    got = sensor.fuse(ds, cs, df, cf)[0]
    want = fuse(ds, cs, df, cf, sensor.rule, stereo_params=stereo, flow_params=flow)[0]
    default = fuse(ds, cs, df, cf, sensor.rule)[0]
    assert torch.equal(got, want)
    assert not torch.allclose(got, default)


def test_errors_derive_from_the_project_root():
    assert issubclass(ImageError, InputError) and issubclass(ImageError, ValueError)
    assert issubclass(ExtraMissingError, TorchnavError)
    assert issubclass(ExtraMissingError, ImportError)
    with pytest.raises(ConfigError, match="scale"):
        ImageParams(scale=0)
    with pytest.raises(InputError, match="without a scene"):
        _ = StereoImageSensor(None, Camera(), DIRS).renderer


def test_missing_opencv_names_the_extra(capsys, monkeypatch, shot):
    monkeypatch.setitem(sys.modules, "cv2", None)  # import cv2 raises ImportError
    with pytest.raises(ExtraMissingError, match="install the extra 'images'"):
        StereoImageSensor(get_scene("simple"), Camera(), DIRS)
    code, out, err = _cli(capsys, "estimate", "--images", str(shot))
    assert code == 2 and out == "" and err.count("\n") == 1
    assert "opencv-python-headless" in err and "'images'" in err


def test_fused_image_sensor_shares_its_frames_and_gives_its_cues_results():
    """``fused-image`` renders the sensor's camera once for both cues and one renderer
    serves both: the cues' distances and confidences are those of the two sensors alone."""
    from torchnav.images import FusedImageSensor

    scene, cam = get_scene("simple"), Camera()
    p = torch.cat([_pose(*POSE_DEG), _pose(-5.0, 3.0, 10.0)])
    v = torch.tensor([2.0, 0.0], dtype=torch.float64)
    om = torch.tensor([0.0, math.radians(-30)], dtype=torch.float64)
    sensor = FusedImageSensor(scene, cam, DIRS)
    assert sensor.flow.renderer is sensor.stereo.renderer
    stereo, flow = StereoImageSensor(scene, cam, DIRS), FlowImageSensor(scene, cam, DIRS)
    ds, cs, vs = stereo.module.distances(*stereo.maps(p), confidence=True, variance=True)
    df, cf, vf = flow.module.distances(*flow.maps(p, v, om), confidence=True, variance=True)
    want = sensor.fuse(ds, cs, df, cf, (vs, vf))
    got = sensor.estimate(p, v, om, "auto")
    assert torch.equal(got[0], want[0]) and torch.equal(got[1], want[1])
    frames = {**stereo.frame_poses(p), **flow.frame_poses(p, v, om)}
    assert sorted(frames) == ["left", "next", "prev", "right"]
    images = stereo.render_frames(frames)
    assert torch.equal(images["right"], stereo.render(p)["right"])
    assert torch.equal(images["prev"], flow.render(p, v, om)["prev"])


# ------------------------------------------------------------------------- environment


def test_navigation_env_with_image_sensors():
    from torchnav.envs.navigation import NavigationEnv

    for sensor in ("stereo-image", "flow-image", "fused-image"):
        runs = []
        for _ in range(2):
            env = NavigationEnv("simple", sensor, num_envs=2, seed=3)
            obs = env.reset()
            steps = [obs.distances]
            for a in ([0, 1], [2, 0]):
                steps.append(env.step(torch.tensor(a)).observation.distances)
            runs.append(torch.stack(steps))
        assert torch.equal(runs[0], runs[1])  # reproducible
        assert bool(torch.isfinite(runs[0]).all()) and bool((runs[0] > 0).all())
        err = (runs[0][0] - obs.true_distances).abs() / obs.true_distances
        assert float((err <= 0.1).double().mean()) >= 0.5, (sensor, runs[0][0], obs.true_distances)


def test_train_accepts_the_image_sensors(tmp_path):
    from training.experiments import TrainConfig, train

    result = train(TrainConfig(sensor="stereo-image", epochs=1, seeds=1), tmp_path / "run",
                   progress=False)  # fmt: skip
    assert len(result.metrics) == 1
