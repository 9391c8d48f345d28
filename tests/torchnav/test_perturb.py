"""Perturbations (torchnav.perturb), the pitched camera, the fused sensor (torchnav.fusion).

- zero levels are exactly today's model: sensors, the environment's trajectories, the
  rendered depth at pitch 0 (the C renderer's bytes);
- noise is reproducible from its seed, differs between seeds, and a frame's noise is the
  same alone or in a batch (sensors, the environment, its checkpoints), on every backend;
- the pitched walls renderer equals the mesh path, and eq. 2's pitched flow equals finite
  differences of the projections along the mounted camera's motion;
- the fusion rules' contracts (bounds, zero confidences, weights).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from layers import DEFAULT_DIRECTIONS_DEG as DIRS  # the visual directions of the paper, deg
from layers import native
from layers.checks import ConfigError
from torchnav.camera import Camera
from torchnav.caster import SceneCaster
from torchnav.envs import NavigationEnv
from torchnav.fusion import BOUND_SLACK, RULES, fuse, gated_weights, product_readout
from torchnav.kinematics import sample_free_poses, step_poses
from torchnav.perturb import (
    PerturbConfig,
    PerturbStreams,
    frame_streams,
    perturb_disparity,
    perturb_flow,
)
from torchnav.render import render_depth
from torchnav.rng import make_generator
from torchnav.scene import get_scene
from torchnav.sensors import FlowSensor, FusedSensor, StereoSensor, make_sensor
from torchnav.signals import curvilinear_flow, pitched_curvilinear_flow

F64 = torch.float64
CAM = Camera()
NOISY = PerturbConfig(disparity_sigma_px=0.5, disparity_step_px=0.5, flow_sigma_px=0.2,
                      dropout=0.05)  # fmt: skip
BACKENDS = ["torch", "reference"] + (["native"] if native.available() else [])


def _poses(scene_name: str, n: int, seed: int = 0) -> torch.Tensor:
    gens = [make_generator(seed + k, "test") for k in range(n)]
    return sample_free_poses(get_scene(scene_name), n, gens)


def _motion(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    v = torch.tensor([2.0, 0.0, 0.0] * n, dtype=F64)[:n]
    om = torch.tensor([0.0, 0.5236, -0.5236] * n, dtype=F64)[:n]
    return v, om


# ----------------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    ("field", "value", "expect"),
    [
        ("disparity_sigma_px", -0.1, "disparity_sigma_px: expected a value in [0, inf]"),
        ("flow_sigma_px", math.nan, "flow_sigma_px: expected a finite number"),
        ("disparity_step_px", True, "disparity_step_px: expected a finite number"),
        ("dropout", 1.0, "dropout: expected a value in [0, 1)"),
        ("dropout", -0.01, "dropout: expected a value in [0, 1)"),
        ("pitch_deg", 31.0, "pitch_deg: expected a value in [-30, 30]"),
        ("height_error_cm", math.inf, "height_error_cm: expected a finite number"),
        ("seed", -1, "seed: expected a non-negative integer"),
        ("seed", 1.0, "seed: expected a non-negative integer"),
    ],
)
def test_config_refuses_bad_levels(field, value, expect):
    with pytest.raises(ConfigError, match=None) as err:
        PerturbConfig(**{field: value})
    assert str(err.value).startswith(expect), str(err.value)


def test_height_error_may_not_put_the_camera_below_the_floor():
    with pytest.raises(ConfigError, match="height_error_cm: expected more than -10"):
        StereoSensor(get_scene("simple"), CAM, DIRS, perturb=PerturbConfig(height_error_cm=-10))


def test_default_is_inactive_and_each_level_activates():
    assert not PerturbConfig().active
    for field in ("disparity_sigma_px", "disparity_step_px", "flow_sigma_px", "dropout",
                  "pitch_deg", "height_error_cm"):  # fmt: skip
        assert PerturbConfig(**{field: 0.1}).active, field
    assert PerturbConfig(height_error_cm=1).exact_flow and not PerturbConfig(pitch_deg=1).exact_flow


# ------------------------------------------------------------------ zero levels: today's


def test_zero_levels_leave_the_signals_as_they_are():
    d = torch.rand(2, 50, 12, dtype=F64)
    ok = torch.rand(2, 50, 12) > 0.1
    gens = frame_streams(2).generators["stereo"]
    state = [g.get_state() for g in gens]
    out = perturb_disparity(d, ok, PerturbConfig(), CAM, gens, list(range(12)))
    assert out[0] is d and out[1] is ok
    fl = torch.rand(2, 2, 50, 50, dtype=F64)
    out = perturb_flow(fl, ok[..., :1].expand(2, 50, 50), PerturbConfig(), CAM, gens)
    assert out[0] is fl
    assert all(torch.equal(g.get_state(), s) for g, s in zip(gens, state, strict=True))


@pytest.mark.parametrize("sensor", ["stereo", "flow", "gt"])
def test_zero_perturbation_env_is_todays_env(sensor):
    """The environment with an explicit all-zero PerturbConfig runs today's trajectory to
    the bit (the same sensed distances, states and rewards)."""
    a = NavigationEnv("complex", sensor, num_envs=3, seed=5)
    b = NavigationEnv("complex", sensor, num_envs=3, seed=5, perturb=PerturbConfig(seed=9))
    oa, ob = a.reset(), b.reset()
    assert torch.equal(oa.distances, ob.distances)
    g = torch.Generator().manual_seed(1)
    for _ in range(60):
        act = torch.randint(0, 3, (3,), generator=g)
        ra, rb = a.step(act), b.step(act)
        assert torch.equal(ra.observation.distances, rb.observation.distances)
        assert torch.equal(ra.reward, rb.reward)
    assert "perturb_streams" not in b.state_dict()


@pytest.mark.parametrize("scene_name", ["simple", "complex", "fig3"])
def test_pitch_zero_renders_todays_depth(scene_name):
    scene = get_scene(scene_name)
    p = _poses(scene_name, 6)
    for method in ("walls", "mesh"):
        d0, v0 = render_depth(scene, p, CAM, method=method)
        d1, v1 = render_depth(scene, p, CAM, method=method, pitch_deg=0.0)
        assert torch.equal(d0, d1) and torch.equal(v0, v1)
    level, zero = SceneCaster(scene, CAM), SceneCaster(scene, CAM, pitch_deg=0.0)
    assert level.native == zero.native
    assert torch.equal(level.render(p)[0], zero.render(p)[0])
    assert torch.equal(level.disparity(p, 1.8)[0], zero.disparity(p, 1.8)[0])


# --------------------------------------------------------------- seeds and batches


@pytest.mark.parametrize("name", ["stereo", "flow", "fused"])
def test_noise_reproducible_from_its_seed(name):
    scene = get_scene("simple")
    p = _poses("simple", 5)
    v, om = _motion(5)
    runs = []
    for seed in (3, 3, 4):
        sensor = make_sensor(name, scene, CAM, DIRS, perturb=PerturbConfig(
            disparity_sigma_px=1.0, flow_sigma_px=0.5, seed=seed))  # fmt: skip
        runs.append(sensor(p, v, om))
    assert torch.equal(runs[0], runs[1]) and not torch.equal(runs[0], runs[2])


@pytest.mark.parametrize("name", ["stereo", "flow", "fused"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_frame_noise_is_the_same_alone_or_in_a_batch(name, backend):
    scene = get_scene("complex")
    p = _poses("complex", 6)
    v, om = _motion(6)
    sensor = make_sensor(name, scene, CAM, DIRS, perturb=NOISY, backend=backend)
    batch = sensor(p, v, om, streams=PerturbStreams(range(10, 16)))
    for k in (0, 4):
        alone = sensor(p[k : k + 1], v[k : k + 1], om[k : k + 1], streams=PerturbStreams([10 + k]))
        assert torch.allclose(alone[0], batch[k], rtol=1e-12, atol=0), (k, alone, batch[k])


@pytest.mark.parametrize("name", ["stereo", "flow"])
def test_every_backend_sees_the_same_noise(name):
    """The stereo per-step path renders 12 columns and crops the noise drawn for the whole
    image: its distances equal the reference pipeline's on the full noisy image."""
    scene = get_scene("complex")
    p = _poses("complex", 16, seed=3)
    v, om = _motion(16)
    cls = StereoSensor if name == "stereo" else FlowSensor
    ref = cls(scene, CAM, DIRS, perturb=NOISY).estimate(p, v, om).distances
    for backend in BACKENDS:
        got = cls(scene, CAM, DIRS, perturb=NOISY, backend=backend)(p, v, om)
        assert torch.allclose(got, ref, rtol=1e-9, atol=1e-9), backend


def test_noise_moves_the_distances_and_dropout_drops_pixels():
    scene = get_scene("simple")
    p = _poses("simple", 20)
    v, om = _motion(20)
    clean = FlowSensor(scene, CAM, DIRS)(p, v, om)
    noisy = FlowSensor(scene, CAM, DIRS, perturb=PerturbConfig(flow_sigma_px=1.0))(p, v, om)
    assert not torch.equal(clean, noisy)
    fs = FlowSensor(scene, CAM, DIRS, perturb=PerturbConfig(dropout=0.3))
    flow, ok = fs.signals(p, v, om)
    _, full = FlowSensor(scene, CAM, DIRS).signals(p, v, om)
    share = 1 - ok.sum().item() / full.sum().item()
    assert 0.27 < share < 0.33, share
    assert (flow[~ok.unsqueeze(1).expand_as(flow)] == 0).all()


def test_quantised_disparity_lies_on_the_steps():
    scene = get_scene("simple")
    step = PerturbConfig(disparity_step_px=1.0)
    disp, ok = StereoSensor(scene, CAM, DIRS, perturb=step).signals(_poses("simple", 3))
    k = disp[ok] / (CAM.plane_size / CAM.width)
    assert torch.allclose(k, torch.round(k), atol=1e-9)


def test_env_robot_noise_alone_or_among_others_and_resume():
    pc = PerturbConfig(disparity_sigma_px=0.5, flow_sigma_px=0.3, dropout=0.05, seed=2)
    many = NavigationEnv("simple", "fused", num_envs=4, seed=0, perturb=pc)
    one = NavigationEnv("simple", "fused", num_envs=1, seed=2, perturb=pc)
    om, oo = many.reset(), one.reset()
    assert torch.equal(om.distances[2], oo.distances[0])
    g = torch.Generator().manual_seed(0)
    acts = [torch.randint(0, 3, (4,), generator=g) for _ in range(80)]
    for t, a in enumerate(acts[:40]):
        rm, ro = many.step(a), one.step(a[2:3])
        assert torch.equal(rm.observation.distances[2], ro.observation.distances[0]), t
    state = many.state_dict()
    assert "perturb_streams" in state
    rest = [many.step(a).observation.distances for a in acts[40:]]
    again = NavigationEnv("simple", "fused", num_envs=4, seed=0, perturb=pc)
    again.load_state_dict(state)
    assert all(torch.equal(again.step(a).observation.distances, r)
               for a, r in zip(acts[40:], rest, strict=True))  # fmt: skip


# --------------------------------------------------------------------------- pitch


@pytest.mark.parametrize("scene_name", ["simple", "complex"])
@pytest.mark.parametrize("pitch", [-20.0, -3.0, 4.0, 25.0])
def test_pitched_walls_path_equals_the_mesh(scene_name, pitch):
    scene = get_scene(scene_name)
    p = _poses(scene_name, 8, seed=1)
    dw, vw = render_depth(scene, p, CAM, method="walls", pitch_deg=pitch)
    dm, vm = render_depth(scene, p, CAM, method="mesh", pitch_deg=pitch)
    assert torch.equal(vw, vm)
    assert torch.allclose(dw, dm, rtol=1e-9, atol=1e-9)
    level, _ = render_depth(scene, p, CAM)
    assert not torch.equal(dw, level)


@pytest.mark.parametrize("use_c", [None, False], ids=["c-where-it-builds", "torch"])
def test_pitched_caster_equals_the_renderer(use_c):
    """The caster's pitched images (the C walls renderer where it builds, else torch): the
    columns of the full image, and the torch renderer's depths to rounding."""
    scene = get_scene("complex")
    p = _poses("complex", 6)
    for pitch in (-15.0, 7.0):
        caster = SceneCaster(scene, CAM, use_c, pitch_deg=pitch)
        full, ok = caster.render(p)
        cols = [3, 8, 24, 41]
        part, _ = caster.render(p, cols)
        assert torch.equal(part, full[..., cols])
        ref, ref_ok = render_depth(scene, p, CAM, method="walls", pitch_deg=pitch)
        assert torch.equal(ok, ref_ok)
        assert torch.allclose(full, ref, rtol=1e-12, atol=1e-12)
        disp, _ = caster.disparity(p, 1.8, cols)
        assert torch.allclose(disp, torch.where(ok, 1.8 / full.clamp_min(1e-300), 0.0)[..., cols])


def _pitched_camera_coords(world: np.ndarray, pose: np.ndarray, hcam: float, pitch: float):
    """World points in the camera frame of ``pose`` pitched ``pitch`` rad down."""
    right = np.array([math.cos(pose[2]), -math.sin(pose[2])])
    fwd = np.array([math.sin(pose[2]), math.cos(pose[2])])
    rel = world[:, [0, 2]] - pose[:2]
    big_x, level_z, level_y = rel @ right, rel @ fwd, hcam - world[:, 1]
    cp, sp = math.cos(pitch), math.sin(pitch)
    return np.stack([big_x, cp * level_y - sp * level_z, cp * level_z + sp * level_y], axis=1)


@pytest.mark.parametrize(
    ("pitch_deg", "vz", "omega", "arm"),
    [(8.0, 2.0, 0.0, 10.0), (-12.0, 0.0, 0.5, 10.0), (20.0, 1.5, -0.3, 4.0), (-5.0, 3.0, 0.2, 0.0)],
)
def test_pitched_flow_matches_finite_differences(pitch_deg, vz, omega, arm):
    """World points re-projected into the pitched camera after the mounted camera's step
    (forward ``vz dt``, turn ``omega dt`` about the vertical ``a`` cm to its left): their
    image velocity is eq. 2's flow of :func:`pitched_curvilinear_flow`."""
    scene = get_scene("complex")
    pose = _poses("complex", 1, seed=7)
    pitch = math.radians(pitch_deg)
    depth, valid = render_depth(scene, pose, CAM, pitch_deg=pitch_deg)
    f, hcam = CAM.focal_length, CAM.mount_height
    x, y = CAM.grid(F64)
    vzt, omt = torch.tensor([vz], dtype=F64), torch.tensor([omega], dtype=F64)
    flow = pitched_curvilinear_flow(depth, valid, x, y, f, vzt, omt, arm, pitch_deg)[0].numpy()
    ok = valid[0].numpy()
    z = depth[0].numpy()[ok]
    cam = np.stack([x.numpy()[ok] * z / f, y.numpy()[ok] * z / f, z], axis=1)
    # camera frame -> world: invert the pitch, then the pose
    cp, sp = math.cos(pitch), math.sin(pitch)
    level_y, level_z = cp * cam[:, 1] + sp * cam[:, 2], cp * cam[:, 2] - sp * cam[:, 1]
    p = pose[0].numpy()
    right = np.array([math.cos(p[2]), -math.sin(p[2])])
    fwd = np.array([math.sin(p[2]), math.cos(p[2])])
    xz = p[:2] + np.outer(cam[:, 0], right) + np.outer(level_z, fwd)
    world = np.stack([xz[:, 0], hcam - level_y, xz[:, 1]], axis=1)
    dt = 1e-6

    def project(t: float) -> np.ndarray:
        moved = step_poses(pose, vzt * t, omt * t, arm=arm)[0].numpy()
        c = _pitched_camera_coords(world, moved, hcam, pitch)
        return f * c[:, :2] / c[:, 2:3]

    fd = (project(dt) - project(-dt)) / (2 * dt)
    err = np.abs(flow[:, ok].T - fd)
    assert (err <= 1e-6 + 1e-6 * np.abs(fd)).all(), float(err.max())


def test_pitched_flow_at_zero_pitch_is_eq3():
    scene = get_scene("simple")
    p = _poses("simple", 3)
    depth, valid = render_depth(scene, p, CAM)
    x, y = CAM.grid(F64)
    v, om = _motion(3)
    a = curvilinear_flow(depth, valid, x, y, CAM.focal_length, v, om, 10.0)
    b = pitched_curvilinear_flow(depth, valid, x, y, CAM.focal_length, v, om, 10.0, 0.0)
    assert torch.allclose(a, b, rtol=1e-12, atol=1e-15)


def test_pitch_degrades_the_level_templates():
    """The templates assume a level camera: at 10 deg both cues read fewer distances within
    10 % than at 0 (the perturbation acts)."""
    scene = get_scene("simple")
    p = _poses("simple", 40)
    v, om = _motion(40)
    gt = make_sensor("gt", scene, CAM, DIRS)(p)
    mask = (gt >= 1) & (gt <= 100)

    def share(sensor) -> float:
        d = sensor(p, v, om)
        return float(((d - gt).abs() <= 0.1 * gt)[mask].double().mean())

    for name in ("stereo", "flow"):
        level = share(make_sensor(name, scene, CAM, DIRS))
        pitched = share(make_sensor(name, scene, CAM, DIRS, perturb=PerturbConfig(pitch_deg=10)))
        assert pitched < level - 0.1, (name, level, pitched)


# -------------------------------------------------------------------------- fusion


@pytest.mark.parametrize("rule", RULES)
def test_fusion_contracts(rule):
    ds = torch.tensor([10.0, 30.0, 100.0, 50.0], dtype=F64)
    cs = torch.tensor([0.9, 0.0, 0.0, 0.8], dtype=F64)
    df = torch.tensor([12.0, 25.0, 3.9, 100.0], dtype=F64)
    cf = torch.tensor([0.7, 0.6, 0.0, 0.0], dtype=F64)
    measured = (torch.full_like(ds, 0.01), torch.full_like(ds, 0.04))
    d, c = fuse(ds, cs, df, cf, rule, measured=measured)
    assert torch.equal(c, torch.maximum(cs, cf))
    assert 10.0 <= float(d[0]) <= 12.0  # between the two readings
    assert float(d[1]) == 25.0  # stereo has no reading: flow's
    assert float(d[2]) == 3.9  # neither: the flow's visibility bound
    assert float(d[3]) == 50.0  # flow reads "far" (a bound of 100): stereo's


def test_fusion_weights_follow_the_rule():
    ds, df = torch.tensor([10.0]), torch.tensor([40.0])
    cs, cf = torch.tensor([0.5]), torch.tensor([0.5])
    assert float(fuse(ds, cs, df, cf, "logmean")[0]) == pytest.approx(20.0)
    assert float(fuse(ds, cs, df, cf, "maxconf")[0]) == 10.0
    prec = float(fuse(ds, cs, df, cf, "precision")[0])
    assert 10.0 < prec < 11.0  # stereo's width 0.1 against flow's 0.83
    noisy = float(fuse(ds, cs, df, cf, "calibrated", stereo_variance=1.0)[0])
    assert float(fuse(ds, cs, df, cf, "calibrated")[0]) < noisy
    with pytest.raises(ValueError, match="rule: expected one of"):
        fuse(ds, cs, df, cf, "average")


def test_reliability_rule_known_values():
    """``reliability``: weights 1 / v of the measured variances; readings more than two
    standard deviations of their difference apart: the one of smaller variance alone."""
    ten, c = torch.tensor([10.0], dtype=F64), torch.tensor([0.5], dtype=F64)
    near, far = torch.tensor([11.0], dtype=F64), torch.tensor([20.0], dtype=F64)
    v = (torch.tensor([0.01], dtype=F64), torch.tensor([0.03], dtype=F64))  # sd 0.2 apart
    # within 2 sd (log 1.1 = 0.095 < 0.4): exp((100 log 10 + 33.3 log 11) / 133.3)
    expected = math.exp((3 * math.log(10.0) + math.log(11.0)) / 4)
    assert float(fuse(ten, c, near, c, "reliability", measured=v)[0]) == pytest.approx(expected)
    assert float(fuse(ten, c, far, c, "reliability", measured=v)[0]) == 10.0  # log 2 > 0.4
    swapped = (v[1], v[0])
    assert float(fuse(ten, c, far, c, "reliability", measured=swapped)[0]) == 20.0
    # noise-free readings (variance 0) weigh alike, at the floor
    zero = (torch.zeros(1, dtype=F64), torch.zeros(1, dtype=F64))
    close = fuse(ten, c, ten * (1 + 1e-7), c, "reliability", measured=zero)[0]
    assert float(close) == pytest.approx(10.0)
    with pytest.raises(ValueError, match="measured: the rule 'reliability' needs"):
        fuse(ten, c, near, c, "reliability")


def test_gated_rule_known_values():
    """``gated``: weights c^3 / v (stereo 0.1^2 plus its matcher's error, flow 3 log 2);
    readings within a factor e are averaged in log distance, farther apart the heavier is
    taken alone."""
    c = torch.tensor([0.5], dtype=F64)
    ws, wf = gated_weights(c, c)
    assert float(ws) == pytest.approx(12.5) and float(wf) == pytest.approx(0.0601123, rel=1e-5)
    near, far = torch.tensor([12.0], dtype=F64), torch.tensor([40.0], dtype=F64)
    ten = torch.tensor([10.0], dtype=F64)
    assert float(fuse(ten, c, near, c, "gated")[0]) == pytest.approx(10.0087297, rel=1e-7)
    noisy = fuse(ten, c, near, c, "gated", stereo_variance=1.0)[0]
    assert float(noisy) == pytest.approx(10.6141673, rel=1e-7)  # stereo weighs 0.1238
    assert float(fuse(ten, c, far, c, "gated")[0]) == 10.0  # a factor 4 apart: stereo alone
    assert float(fuse(ten, c, far, c, "gated", stereo_variance=1e3)[0]) == 40.0  # flow alone


@pytest.mark.parametrize("rule", RULES)
def test_flow_bound_is_enforced_beyond_its_slack(rule):
    """A zero-confidence flow reading bounds the fused distance only beyond BOUND_SLACK
    times it (the bound assumes the templates' height and a level camera)."""
    bound = torch.tensor([6.0, 6.0], dtype=F64)
    ds = torch.tensor([0.9 * BOUND_SLACK * 6.0, 1.1 * BOUND_SLACK * 6.0], dtype=F64)
    measured = (torch.full_like(ds, 0.01), torch.full_like(ds, 0.01))
    d, _ = fuse(ds, torch.full((2,), 0.9, dtype=F64), bound, torch.zeros(2, dtype=F64), rule,
                measured=measured)  # fmt: skip
    assert d.tolist() == [ds[0].item(), 6.0]


@pytest.mark.parametrize("rule", RULES)
def test_fusion_of_a_batch_equals_each_row_alone(rule):
    g = torch.Generator().manual_seed(3)
    ds, df = (torch.exp(torch.rand(6, 3, generator=g, dtype=F64) * 4.6) for _ in range(2))
    cs, cf = (torch.rand(6, 3, generator=g, dtype=F64) for _ in range(2))
    cs[0, 1], cf[1, 2], cs[2, 0], cf[2, 0] = 0.0, 0.0, 0.0, 0.0
    var = torch.rand(6, 3, generator=g, dtype=F64)
    vs, vf = (torch.rand(6, 3, generator=g, dtype=F64) * 0.1 for _ in range(2))
    d, c = fuse(ds, cs, df, cf, rule, stereo_variance=var, measured=(vs, vf))
    for k in range(6):
        dk, ck = fuse(ds[k : k + 1], cs[k : k + 1], df[k : k + 1], cf[k : k + 1], rule,
                      stereo_variance=var[k : k + 1],
                      measured=(vs[k : k + 1], vf[k : k + 1]))  # fmt: skip
        assert torch.equal(dk[0], d[k]) and torch.equal(ck[0], c[k])


def test_fused_sensor_fuses_what_the_single_sensors_read():
    scene = get_scene("complex")
    p = _poses("complex", 10, seed=2)
    v, om = _motion(10)
    st = frame_streams(10, NOISY.seed)
    ds, cs = StereoSensor(scene, CAM, DIRS, perturb=NOISY)(p, streams=st, confidence=True)
    df, cf = FlowSensor(scene, CAM, DIRS, perturb=NOISY)(p, v, om, streams=st, confidence=True)
    fused = FusedSensor(scene, CAM, DIRS, perturb=NOISY, rule="gated")
    assert torch.equal(fused(p, v, om), fused.fuse(ds, cs, df, cf)[0])
    st = frame_streams(10, NOISY.seed)  # the streams drawn from again, from their start
    kw = {"streams": st, "confidence": True, "variance": True}
    ds2, cs2, vs = StereoSensor(scene, CAM, DIRS, perturb=NOISY)(p, **kw)
    df2, cf2, vf = FlowSensor(scene, CAM, DIRS, perturb=NOISY)(p, v, om, **kw)
    assert all(torch.equal(a, b) for a, b in ((ds, ds2), (cs, cs2), (df, df2), (cf, cf2)))
    measuring = FusedSensor(scene, CAM, DIRS, perturb=NOISY)  # the default rule measures
    assert measuring.measures
    assert torch.equal(measuring(p, v, om), measuring.fuse(ds, cs, df, cf, (vs, vf))[0])


def test_product_readout_of_one_curve_reads_it():
    bank = torch.exp(torch.linspace(0.0, math.log(100.0), 99, dtype=F64))
    curve = torch.exp(-((torch.log(bank) - math.log(20.0)) ** 2) / (2 * 0.1**2))
    zero = torch.zeros_like(curve)
    got = product_readout(curve[None, None], zero[None, None], bank)
    assert float(got) == pytest.approx(20.0, rel=0.02)
    assert float(product_readout(zero[None, None], zero[None, None], bank)) == float(bank[-1])


def _study(fused_at_1: float):
    from torchnav.robustness import RULES as STUDY_RULES
    from torchnav.robustness import RobustnessResult

    shares = {0.0: {"gt": 1.0, "stereo": 0.9, "flow": 0.8, "fused": 0.9},
              1.0: {"gt": 1.0, "stereo": 0.6, "flow": 0.5, "fused": fused_at_1}}  # fmt: skip
    for by in shares.values():  # the calibrated sensors read as today's
        by.update({f"{s}-cal": by[s] for s in ("stereo", "flow", "fused")})
    rows = [{"perturbation": "dropout", "level": lv, "poses": "free", "sensor": s,
             "within_10pct": w, "bin_accuracy": w}
            for lv, by in shares.items() for s, w in by.items()]  # fmt: skip
    rules = [{"perturbation": "dropout", "level": lv, "poses": "free", "rule": r,
              "within_10pct": 0.5, "bin_accuracy": 0.5}
             for lv in shares for r in STUDY_RULES]  # fmt: skip
    return RobustnessResult(rows, rules, "simple", 4, 0)


def test_robustness_markdown_checks_the_fusion_target():
    """Where both cues degrade the fused sensor must be strictly above the better one."""
    from torchnav.robustness import robustness_markdown

    assert "- met at every level" in robustness_markdown(_study(0.61))
    tied = robustness_markdown(_study(0.6))
    assert "- dropout = 1: fused 60.0 % against 60.0 % (both cues degrade)" in tied
    assert "- dropout = 1: fused 59.0 % against 60.0 %" in robustness_markdown(_study(0.59))


# ------------------------------------------------------------------- signal transforms


def test_signal_transforms_one_per_positive_level_in_order():
    from torchnav.perturb import Dropout, GaussianNoise, Quantise, signal_transforms

    assert signal_transforms(PerturbConfig(pitch_deg=5.0), "stereo", CAM) == []
    kinds = [type(t) for t in signal_transforms(NOISY, "stereo", CAM)]
    assert kinds == [GaussianNoise, Quantise, Dropout]
    assert [type(t) for t in signal_transforms(NOISY, "flow", CAM)] == [GaussianNoise, Dropout]
    with pytest.raises(ValueError, match="cue: expected one of"):
        signal_transforms(NOISY, "sonar", CAM)


def test_each_transform_known_values():
    """Noise adds sigma px times each frame's own standard normals; quantisation rounds to
    the step; dropout keeps a pixel where its uniform number reaches the rate."""
    from torchnav.perturb import Dropout, GaussianNoise, Quantise

    cam = Camera(width=4, height=3)
    px = cam.plane_size / cam.width
    d = torch.full((2, 3, 4), 0.3, dtype=F64)
    ok = torch.ones(2, 3, 4, dtype=torch.bool)
    ok[1, 0, 0] = False
    gens = [make_generator(k, "t") for k in range(2)]
    noisy, v = GaussianNoise("stereo", 0.5, cam)(d, ok, gens)
    want = torch.stack([0.3 + 0.5 * px * torch.randn((3, 4), generator=make_generator(k, "t"),
                                                       dtype=F64) for k in range(2)])  # fmt: skip
    assert torch.equal(noisy, torch.where(ok, want, 0.0)) and torch.equal(v, ok)
    q, _ = Quantise(1.0, cam)(torch.tensor([[[0.26, 0.24, -0.13, -0.12]]], dtype=F64),
                              torch.ones(1, 1, 4, dtype=torch.bool))  # fmt: skip
    assert q.tolist() == [[[0.25, 0.25, -0.25, 0.0]]]
    kept, k_ok = Dropout("stereo", 0.5, cam)(d, ok, [make_generator(k, "t") for k in range(2)])
    u = torch.stack([torch.rand((3, 4), generator=make_generator(k, "t"), dtype=F64)
                     for k in range(2)])  # fmt: skip
    assert torch.equal(k_ok, ok & (u >= 0.5)) and torch.equal(kept, torch.where(k_ok, d, 0.0))


def test_transforms_compose_as_perturb_disparity_and_draw_per_frame():
    """The chain of a configuration is :func:`perturb_disparity`; a frame's draws are the
    same alone or in a batch, and a drawing transform needs streams."""
    from layers.checks import InputError
    from torchnav.perturb import apply_transforms, signal_transforms

    scene = get_scene("simple")
    p = _poses("simple", 3)
    depth, valid = render_depth(scene, p, CAM)
    disp = torch.where(valid, CAM.focal_length * 10.0 / depth.clamp_min(1e-9), 0.0)
    st = frame_streams(3, NOISY.seed)
    chain = signal_transforms(NOISY, "stereo", CAM)
    got, ok = apply_transforms(chain, disp, valid, st.generators)
    ref, ref_ok = perturb_disparity(disp, valid, NOISY, CAM, frame_streams(3).generators["stereo"])
    assert torch.equal(got, ref) and torch.equal(ok, ref_ok)
    for k in range(3):
        one, one_ok = apply_transforms(chain, disp[k : k + 1], valid[k : k + 1],
                                       frame_streams(3).select([k]).generators)  # fmt: skip
        assert torch.equal(one[0], got[k]) and torch.equal(one_ok[0], ok[k])
    with pytest.raises(InputError, match="streams"):
        apply_transforms(chain, disp, valid, None)
