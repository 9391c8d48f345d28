"""The stereo and flow sensors on rendered frames: accuracy, batch independence, Fig. 3."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from layers import FlowParams, StereoParams
from torchnav import Camera, get_scene
from torchnav.kinematics import sample_free_poses
from torchnav.sensors import (
    CHUNK_PIXELS,
    MAX_HEADING_DEG,
    FlowEstimate,
    FlowSensor,
    GroundTruthSensor,
    StereoEstimate,
    StereoSensor,
    chunk_frames,
    estimate_poses,
    render_signals,
)

CAM = Camera()
DIRS = (60.0, 0.0, -60.0)


def _action_motions(n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Cycle through the three learning actions: forward 2 cm, cw 30 deg, ccw 30 deg."""
    acts = torch.arange(n) % 3
    v = torch.where(acts == 0, 2.0, 0.0).double()
    turn = math.radians(30.0)
    w = torch.where(acts == 1, turn, torch.where(acts == 2, -turn, 0.0)).double()
    return acts, v, w


def _bracketing_directions() -> tuple[list[float], list[float]]:
    """Directions of the two pixel columns each distance column is interpolated between."""
    f = CAM.focal_length
    lo, hi = [], []
    for beta in DIRS:
        j = math.floor(CAM.column_of(beta))
        x0 = -0.5 + (j + 0.5) / CAM.width
        lo.append(math.degrees(math.atan(x0 / f)))
        hi.append(math.degrees(math.atan((x0 + 1.0 / CAM.width) / f)))
    return lo, hi


@pytest.mark.parametrize("scene_name", ["simple", "complex"])
def test_accuracy_over_random_poses(scene_name):
    """>= 95 % of stereo and >= 90 % of flow distances within 10 % of ground truth.

    Accuracy is judged where the true range lies in the bank (1-100 cm). In ``complex`` a
    wall end can fall between the two pixel columns a distance is read from; there the
    sensor cannot resolve which wall the ray meets, so the thresholds are checked on the
    directions whose ground truth is the same (within 10 %) along both bracketing pixel
    columns, and the share over all directions is printed beside it.
    """
    scene = get_scene(scene_name)
    n = 240
    poses = sample_free_poses(scene, n, torch.Generator().manual_seed(1))
    _, v, w = _action_motions(n)
    gt = GroundTruthSensor(scene, CAM, DIRS)(poses)
    stereo = StereoSensor(scene, CAM, DIRS, StereoParams())(poses)
    flow = FlowSensor(scene, CAM, DIRS, FlowParams())(poses, v, w)
    assert torch.isfinite(stereo).all() and torch.isfinite(flow).all()
    lo, hi = _bracketing_directions()
    gt_lo = GroundTruthSensor(scene, CAM, lo)(poses)
    gt_hi = GroundTruthSensor(scene, CAM, hi)(poses)
    in_bank = (gt >= 1) & (gt <= 100)
    resolvable = in_bank & ((gt_lo - gt).abs() <= 0.1 * gt) & ((gt_hi - gt).abs() <= 0.1 * gt)

    def share(est: torch.Tensor, mask: torch.Tensor) -> float:
        return float(((est - gt).abs() <= 0.1 * gt)[mask].double().mean())

    print(
        f"\n{scene_name}: {n} poses x 3 directions; within 10 % of ground truth — "
        f"all in bank ({int(in_bank.sum())}): stereo {share(stereo, in_bank):.1%}, "
        f"flow {share(flow, in_bank):.1%}; resolvable ({int(resolvable.sum())}): "
        f"stereo {share(stereo, resolvable):.1%}, flow {share(flow, resolvable):.1%}"
    )
    # Other stereo read-outs of the same two columns, for the record (README, "Fig. 3"):
    # each column alone, the nearer column, and an oracle that picks the better column.
    col_lo = StereoSensor(scene, CAM, lo, StereoParams())(poses)
    col_hi = StereoSensor(scene, CAM, hi, StereoParams())(poses)
    t = torch.tensor([CAM.column_of(b) % 1.0 for b in DIRS], dtype=torch.float64)
    nearer = torch.where(t < 0.5, col_lo, col_hi)
    oracle = torch.where((col_lo - gt).abs() < (col_hi - gt).abs(), col_lo, col_hi)
    hits = (stereo - gt).abs() <= 0.1 * gt
    per_direction = [f"{float(hits[:, k][in_bank[:, k]].double().mean()):.1%}" for k in range(3)]
    print(
        f"  stereo by direction {list(DIRS)}: {per_direction}; other read-outs over all: "
        f"left column {share(col_lo, in_bank):.1%}, right column {share(col_hi, in_bank):.1%}, "
        f"nearer column {share(nearer, in_bank):.1%}, oracle {share(oracle, in_bank):.1%}"
    )
    mask = in_bank if scene_name == "simple" else resolvable
    assert int(mask.sum()) >= 600  # at least 200 poses' worth of directions are judged
    assert share(stereo, mask) >= 0.95
    assert share(flow, mask) >= 0.90


@pytest.mark.parametrize("sensor", ["stereo", "flow"])
def test_batched_equals_single_bitwise(sensor):
    """A frame's estimates do not depend on the batch it is in (bit for bit)."""
    scene = get_scene("complex")
    poses = sample_free_poses(scene, 7, torch.Generator().manual_seed(3))
    _, v, w = _action_motions(7)
    if sensor == "stereo":
        s = StereoSensor(scene, CAM, DIRS, StereoParams())
        batch = s.read(poses)
        singles = [s.read(poses[k : k + 1]) for k in range(7)]
        fields = ("distances", "confidence", "ground", "wall")
    else:
        s = FlowSensor(scene, CAM, DIRS, FlowParams())
        batch = s.read(poses, v, w)
        singles = [s.read(poses[k : k + 1], v[k : k + 1], w[k : k + 1]) for k in range(7)]
        fields = ("distances", "confidence", "yaw_rate", "v_trans", "v", "ground", "wall")
    for k, one in enumerate(singles):
        for name in fields:
            assert torch.equal(getattr(batch, name)[k], getattr(one, name)[0]), (k, name)


@pytest.mark.parametrize("sensor", ["stereo", "flow"])
def test_estimate_in_chunks_equals_one_shot_bitwise(sensor):
    """The bounded-memory path gives ``read``'s estimates bit for bit, whatever the budget."""
    scene = get_scene("complex")
    n = 7
    poses = sample_free_poses(scene, n, torch.Generator().manual_seed(5))
    _, v, w = _action_motions(n)
    pixels = CAM.width * CAM.height
    budgets = (1, 2 * pixels + 1, 3 * pixels, CHUNK_PIXELS)  # 1, 2, 3 and all 7 frames
    if sensor == "stereo":
        s = StereoSensor(scene, CAM, DIRS, StereoParams())
        ref = s.read(poses)
        runs = [s.estimate(poses, chunk_pixels=b) for b in budgets]
        fields = StereoEstimate._fields
    else:
        f = FlowSensor(scene, CAM, DIRS, FlowParams())
        ref = f.read(poses, v, w)
        runs = [f.estimate(poses, v, w, chunk_pixels=b) for b in budgets]
        fields = FlowEstimate._fields
    for budget, est in zip(budgets, runs, strict=True):
        for name in fields:
            assert torch.equal(getattr(est, name), getattr(ref, name)), (budget, name)
    if sensor == "flow":
        assert torch.equal(runs[0].yaw_rate_deg, ref.yaw_rate_deg)


def test_empty_batch_gives_empty_outputs():
    """Zero poses are a batch like any other: (0, 3) distances from every path."""
    scene = get_scene("simple")
    poses = torch.zeros(0, 3, dtype=torch.float64)
    speed = torch.zeros(0, dtype=torch.float64)
    stereo = StereoSensor(scene, CAM, DIRS, StereoParams())
    flow = FlowSensor(scene, CAM, DIRS, FlowParams())
    outs = {
        "gt": GroundTruthSensor(scene, CAM, DIRS)(poses),
        **{
            f"stereo/{b}": stereo.module.column_distances(
                torch.zeros(0, 50, 12, dtype=torch.float64),
                torch.zeros(0, 50, 12, dtype=torch.bool),
                backend=b,
            )
            for b in ("reference", "torch", "native")
        },
        "stereo": stereo(poses),
        "stereo.read": stereo.read(poses).distances,
        "stereo.estimate": stereo.estimate(poses).distances,
        "flow": flow(poses, speed, speed),
        **{
            f"flow/{b}": flow.module.distances(
                torch.zeros(0, 2, 50, 50, dtype=torch.float64), backend=b
            )
            for b in ("reference", "torch", "native")
        },
        "flow.read": flow.read(poses, speed, speed).distances,
        "flow.estimate": flow.estimate(poses, speed, speed).distances,
    }
    for name, out in outs.items():
        assert out.shape == (0, 3) and out.dtype == torch.float64, name


def test_chunk_frames_from_the_pixel_budget():
    assert chunk_frames(CAM) == CHUNK_PIXELS // 2500 == 419
    assert chunk_frames(Camera(width=200, height=200)) == 26
    assert chunk_frames(CAM, 1) == 1  # below one frame: one frame per chunk
    assert chunk_frames(CAM, 5000) == 2


@pytest.mark.parametrize("budget", [0, -4, 2.5, True, "4096", None])
def test_bad_chunk_pixels(budget):
    scene = get_scene("simple")
    poses = torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)
    with pytest.raises(ValueError, match="chunk_pixels: expected a positive integer"):
        chunk_frames(CAM, budget)
    with pytest.raises(ValueError, match="chunk_pixels"):
        StereoSensor(scene, CAM, DIRS, StereoParams()).estimate(poses, chunk_pixels=budget)
    with pytest.raises(ValueError, match="chunk_pixels"):
        FlowSensor(scene, CAM, DIRS, FlowParams()).estimate(
            poses, torch.zeros(1), torch.zeros(1), chunk_pixels=budget
        )
    with pytest.raises(ValueError, match="chunk_pixels"):
        estimate_poses(scene, [[0.0, 0.0, 0.0]], [[2.0, 0.0]], chunk_pixels=budget)


def test_flow_estimate_checks_the_speeds():
    scene = get_scene("simple")
    poses = torch.zeros(2, 3, dtype=torch.float64)
    f = FlowSensor(scene, CAM, DIRS, FlowParams())
    with pytest.raises(ValueError, match="forward_speed: expected shape"):
        f.estimate(poses, torch.zeros(3), torch.zeros(2))
    with pytest.raises(ValueError, match="yaw_rate: expected shape"):
        f.estimate(poses, torch.zeros(2), torch.zeros(1))


def test_estimate_poses_renders_in_chunks(monkeypatch):
    """``estimate_poses`` never renders more frames at once than its budget holds."""
    import torchnav.sensors as sensors

    scene = get_scene("complex")
    poses = sample_free_poses(scene, 5, torch.Generator().manual_seed(8))
    poses_deg = [[x, z, math.degrees(h)] for x, z, h in poses.tolist()]
    motions = [[2.0, 0.0], [0.0, 30.0], [0.0, -30.0], [2.0, 0.0], [0.0, 30.0]]
    one_shot = estimate_poses(scene, poses_deg, motions, chunk_pixels=5 * 2500)
    seen: list[int] = []
    render = sensors.render_depth

    def counting(scene, poses, *args, **kw):
        seen.append(poses.shape[0])
        return render(scene, poses, *args, **kw)

    monkeypatch.setattr(sensors, "render_depth", counting)
    done: list[int] = []
    chunked = estimate_poses(scene, poses_deg, motions, chunk_pixels=2 * 2500, progress=done.append)
    assert seen == [2, 2, 2, 2, 1, 1]  # per block of 2 poses: stereo, then flow
    assert done == [2, 2, 1]  # the progress callback counts the poses of each block
    assert chunked == one_shot


def test_fig3_estimates():
    (res,) = estimate_poses(get_scene("fig3"), [[10.0, 5.0, 30.0]], [[0.0, 30.0]])
    assert res["ground_truth"] == pytest.approx([20.0, 11.547005, 11.547005], abs=1e-6)
    assert res["stereo"]["distances"] == pytest.approx([20.0, 11.547, 11.547], abs=1.0)
    assert res["flow"]["distances"] == pytest.approx([20.0, 11.547, 11.547], abs=1.0)
    assert res["flow"]["omega_deg"] == pytest.approx(30.0, abs=1.0)
    assert abs(res["flow"]["v_trans"]) == pytest.approx(5.24, abs=0.4)


@pytest.mark.parametrize(
    "pose,match",
    [
        ([100.0, 0.0, 0.0], "outside the room"),
        ([30.0, 0.0, 0.0], "on a wall"),
        ([float("nan"), 0.0, 0.0], "finite"),
    ],
)
def test_estimate_bad_poses(pose, match):
    with pytest.raises(ValueError, match=match):
        estimate_poses(get_scene("simple"), [pose], [[2.0, 0.0]], ["gt"])


def _without_pose(res: dict) -> dict:
    return {k: v for k, v in res.items() if k != "pose"}


def test_headings_reduced_modulo_360_exactly():
    """``h`` and ``h + 360 k`` are one pose: the same numbers to the bit from every sensor
    and in the rendered arrays (sin and cos of huge radians are reduced differently by
    torch and C, and differ from those of the reduced angle in the last bits). One pose
    per call: vectorised and scalar lanes of one batch may round differently."""
    scene = get_scene("simple")
    rows = [[3.0, 2.0, 30.0], [3.0, 2.0, 30.0 + 360.0 * 10**6], [3.0, 2.0, 30.0 - 360.0 * 2**21]]
    res = [estimate_poses(scene, [row], [[2.0, 5.0]])[0] for row in rows]
    assert [r["pose"] for r in res] == rows  # the poses as given
    assert _without_pose(res[1]) == _without_pose(res[0])
    assert _without_pose(res[2]) == _without_pose(res[0])
    a = render_signals(scene, rows[0], (2.0, 5.0))
    b = render_signals(scene, rows[1], (2.0, 5.0))
    assert all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("heading", [1e300, -1e10, 1e9 * (1 + 1e-15)])
def test_huge_headings_refused(heading):
    """Beyond MAX_HEADING_DEG (1e9 deg, where float64 still resolves 1.2e-7 deg) a
    heading is refused, naming the pose; at the bound it is accepted."""
    scene = get_scene("simple")
    with pytest.raises(ValueError, match=r"^pose 1: heading .* deg is too large; expected"):
        estimate_poses(scene, [[0.0, 0.0, 0.0], [0.0, 0.0, heading]], [[2.0, 0.0]] * 2, ["gt"])
    with pytest.raises(ValueError, match=r"^--pose: heading .* too large"):
        render_signals(scene, [0.0, 0.0, heading], label="--pose")
    assert MAX_HEADING_DEG == 1e9
    (ok,) = estimate_poses(scene, [[0.0, 0.0, -MAX_HEADING_DEG]], [[2.0, 0.0]], ["gt"])
    (ref,) = estimate_poses(scene, [[0.0, 0.0, math.fmod(-1e9, 360.0)]], [[2.0, 0.0]], ["gt"])
    assert ok["ground_truth"] == ref["ground_truth"]


def test_pose_labels_name_the_pose_in_messages():
    scene = get_scene("simple")
    rows = [[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]]
    with pytest.raises(ValueError, match=r"^poses\.csv line 7: \(100, 0\) is outside"):
        estimate_poses(scene, rows, [[2.0, 0.0]] * 2, ["gt"], labels=["a", "poses.csv line 7"])


@pytest.mark.parametrize("backend", ["reference", "torch", "native"])
@pytest.mark.parametrize("scene_name", ["simple", "complex"])
def test_flow_reads_near_walls_near(scene_name, backend):
    """Within 8 cm of a wall the floor may be out of view (eq. 11 then has no ground): the
    flow sensor still reads the near bin (the floor's visibility limit, ``no_ground =
    "bound"``), as ground truth does; the paper's rule reads "far" there."""
    scene = get_scene(scene_name)
    gen = torch.Generator().manual_seed(11)
    poses = sample_free_poses(scene, 600, gen, clearance=0.2)
    truth = GroundTruthSensor(scene, CAM, DIRS)(poses)
    near = truth.min(dim=1).values <= 8.0
    poses, truth = poses[near], truth[near]
    _, v, w = _action_motions(poses.shape[0])
    if backend == "reference":
        got = FlowSensor(scene, CAM, DIRS).read(poses, v, w).distances
    else:
        got = FlowSensor(scene, CAM, DIRS, backend=backend)(poses, v, w)
    close = truth <= 10.0
    assert int(close.sum()) >= 100
    assert float((got[close] <= 10.0).double().mean()) >= 0.97
    assert float((got[close] > 20.0).double().mean()) <= 0.01
    paper = FlowSensor(scene, CAM, DIRS, FlowParams(no_ground="far")).read(poses, v, w)
    assert float((paper.distances[close] > 20.0).double().mean()) > 0.02  # what was fixed


def _gated_by_hand(ds, cs, df, cf, sigma_s, sigma_f):
    """The ``gated`` rule's fused distance where both cues weigh and agree within a factor
    e, from the widths given (``torchnav.fusion``'s docstring), and that mask."""
    ws = cs**3 / sigma_s**2
    wf = cf**3 / (3.0 * sigma_f**2)
    mean = torch.exp((ws * torch.log(ds) + wf * torch.log(df)) / (ws + wf).clamp_min(1e-300))
    both = (ws > 0) & (wf > 0) & ((torch.log(ds) - torch.log(df)).abs() <= 1.0)
    return mean, both


def _reliability_by_hand(ds, cs, vs, df, cf, vf):
    """The ``reliability`` rule's fused distance where both cues weigh and agree within two
    standard deviations of their difference (``torchnav.fusion``'s docstring), and that
    mask."""
    ws, wf = 1 / vs.clamp_min(1e-12), 1 / vf.clamp_min(1e-12)
    mean = torch.exp((ws * torch.log(ds) + wf * torch.log(df)) / (ws + wf))
    gate = 2.0 * torch.sqrt(vs.clamp_min(1e-12) + vf.clamp_min(1e-12))
    both = (cs > 0) & (cf > 0) & ((torch.log(ds) - torch.log(df)).abs() <= gate)
    return mean, both


def test_fused_weights_read_the_configured_widths():
    """``stereo.sigma_distance`` and ``flow.sigma_distance`` set the weights of the rules
    that read widths (``gated``): the ``fused`` sensor fuses by the configured ones; the
    default rule reads the measured variances, which ``estimate_poses`` reports."""
    from torchnav.sensors import FusedSensor, make_sensor

    scene = get_scene("simple")
    n = 40
    poses = sample_free_poses(scene, n, torch.Generator().manual_seed(11))
    _, v, w = _action_motions(n)
    stereo, flow = StereoParams(sigma_distance=0.5), FlowParams(sigma_distance=0.3)
    rows = [[float(p[0]), float(p[1]), math.degrees(float(p[2]))] for p in poses]
    motions = [[float(a), math.degrees(float(b))] for a, b in zip(v, w, strict=True)]
    out = estimate_poses(scene, rows, motions, ("stereo", "flow", "fused"), stereo=stereo,
                         flow=flow)  # fmt: skip

    def field(sensor, name):
        return torch.tensor([item[sensor][name] for item in out], dtype=torch.float64)

    ds, cs, vs = (field("stereo", k) for k in ("distances", "confidence", "variance"))
    df, cf, vf = (field("flow", k) for k in ("distances", "confidence", "variance"))
    want, both = _reliability_by_hand(ds, cs, vs, df, cf, vf)
    assert int(both.sum()) >= 20
    assert torch.allclose(field("fused", "distances")[both], want[both], rtol=1e-12, atol=0)

    gated = FusedSensor(scene, CAM, DIRS, stereo, flow, backend="torch", rule="gated")
    ds, cs = make_sensor("stereo", scene, CAM, DIRS, stereo, backend="torch")(
        poses, v, w, confidence=True
    )
    df, cf = make_sensor("flow", scene, CAM, DIRS, None, flow, backend="torch")(
        poses, v, w, confidence=True
    )
    want, both = _gated_by_hand(ds, cs, df, cf, 0.5, 0.3)
    table1, _ = _gated_by_hand(ds, cs, df, cf, 0.1, math.sqrt(math.log(2.0)))
    assert int(both.sum()) >= 20
    got = gated(poses, v, w)
    assert torch.allclose(got[both], want[both], rtol=1e-12, atol=0)
    assert float(((got - table1).abs() / got)[both].max()) > 0.01


def test_rig_reads_the_geometry_and_the_sensors_read_the_rig():
    """Mount height, baseline, arm and directions come from their one configuration field."""
    from torchnav.rig import DIRECTIONS_DEG, Rig

    cam = Camera(mount_height=12.0)
    rig = Rig.of(cam, StereoParams(baseline=5.0), FlowParams(offset=3.0), [30, 0, -30])
    assert (rig.height, rig.baseline, rig.arm) == (12.0, 5.0, 3.0)
    assert rig.directions_deg == (30.0, 0.0, -30.0)
    assert rig.fb == cam.focal_length * 5.0
    assert torch.allclose(rig.cos_beta(), torch.tensor([math.sqrt(3) / 2, 1.0, math.sqrt(3) / 2],
                                                       dtype=torch.float64))  # fmt: skip
    assert Rig().directions_deg == DIRECTIONS_DEG == DIRS
    flow = FlowSensor(get_scene("simple"), cam, (30, 0, -30), FlowParams(offset=3.0))
    assert float(flow.module.hcam) == 12.0 and flow.rig.arm == 3.0
    assert flow.directions_deg == (30.0, 0.0, -30.0)
    with pytest.raises(ValueError, match="directions_deg: expected finite numbers"):
        Rig.of(directions_deg=[math.nan])


def test_fusion_combines_any_stereo_and_flow_sensor():
    """``Fusion`` of two sensors is the ``fused`` sensor of their parameters, bit for bit,
    and fuses by their widths."""
    from torchnav.fusion import fuse
    from torchnav.perturb import PerturbConfig
    from torchnav.sensors import FusedSensor, Fusion, make_sensor

    scene = get_scene("complex")
    poses = sample_free_poses(scene, 6, torch.Generator().manual_seed(4))
    _, v, w = _action_motions(6)
    sp, fp = StereoParams(sigma_distance=0.3), FlowParams(sigma_distance=0.5)
    pert = PerturbConfig(disparity_sigma_px=0.3, dropout=0.05)
    st, fl = StereoSensor(scene, CAM, DIRS, sp, perturb=pert), FlowSensor(scene, CAM, DIRS, fp,
                                                                          perturb=pert)  # fmt: skip
    both = Fusion(st, fl)
    d, c = both(poses, v, w, confidence=True)
    d2, c2 = FusedSensor(scene, CAM, DIRS, sp, fp, perturb=pert)(poses, v, w, confidence=True)
    assert torch.equal(d, d2) and torch.equal(c, c2)
    assert torch.equal(d, make_sensor("fused", scene, CAM, DIRS, sp, fp, perturb=pert)(poses, v, w))
    ds, cs = st(poses, confidence=True)
    df, cf = fl(poses, v, w, confidence=True)
    plain = Fusion(st, fl, "precision").fuse(ds, cs, df, cf)[0]
    assert torch.equal(plain, fuse(ds, cs, df, cf, "precision", stereo_params=sp,
                                   flow_params=fp)[0])  # fmt: skip
    with pytest.raises(ValueError, match="rule: expected one of"):
        Fusion(st, fl, "average")


def test_make_sensor_refuses_an_unknown_name():
    from layers.checks import InputError
    from torchnav.sensors import SENSOR_NAMES, make_sensor

    with pytest.raises(InputError, match="sensor: unknown name 'sonar'"):
        make_sensor("sonar", get_scene("simple"), CAM)
    assert {"gt", "stereo", "flow", "fused"} <= set(SENSOR_NAMES)
