"""The stereo and flow perception pipelines (layers.perception) on the Fig. 3 reference."""

from __future__ import annotations

import math

import pytest
import torch

from layers import (
    Bank,
    ConfigError,
    DTypeError,
    FlowParams,
    FlowPerception,
    FlowResult,
    SegmentationParams,
    ShapeError,
    StereoDistance,
    StereoParams,
    StereoPerception,
    StereoResult,
    flow_perception,
    stereo_distance,
    stereo_perception,
)

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _finite(result) -> bool:
    return all(
        bool(torch.isfinite(t).all())
        for t in result
        if isinstance(t, torch.Tensor) and t.is_floating_point()
    )


@pytest.fixture(scope="module")
def sensors(grid, focal):
    x, y = grid
    return StereoPerception(x, y, focal), FlowPerception(x, y, focal)


# --------------------------------------------------------------------------------------------
# Fig. 3 (the "must show")


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fig3_stereo(fig3, sensors, fig3_truth, dtype):
    stereo, _ = sensors
    out = stereo(fig3["disparity"].to(dtype)[None], fig3["valid"][None])
    assert isinstance(out, StereoResult) and out.distances.dtype == dtype
    assert out.distances.shape == (1, 3) and out.curves.shape == (1, 3, 99)
    ref = fig3["json"]
    for got, truth, other in zip(
        out.distances[0].tolist(), fig3_truth, ref["stereo_distances"], strict=True
    ):
        assert abs(got - truth) < 1.0
        assert got == pytest.approx(other, abs=1e-3)
    # segmentation: exactly the reference masks (0 differing pixels)
    assert int((out.ground[0] != fig3["stereo_ground"]).sum()) == 0
    assert int((out.wall[0] != fig3["stereo_wall"]).sum()) == 0
    assert int(out.ground.sum()) == ref["pixels"]["stereo_ground"] == 592
    assert int(out.wall.sum()) == ref["pixels"]["stereo_wall"] == 1712
    assert bool((out.confidence > 0.9).all())


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fig3_flow(fig3, sensors, fig3_truth, dtype):
    _, flow = sensors
    out = flow(fig3["flow"].to(dtype)[None], fig3["valid"][None])
    assert isinstance(out, FlowResult) and out.distances.dtype == dtype
    ref = fig3["json"]
    for got, truth, other in zip(
        out.distances[0].tolist(), fig3_truth, ref["flow_distances"], strict=True
    ):
        assert abs(got - truth) < 1.0
        assert got == pytest.approx(other, abs=1e-3)
    assert abs(out.yaw_rate_deg.item() - 30.0) < 1.0
    assert out.yaw_rate.item() == pytest.approx(math.radians(ref["omega_deg"]), abs=1e-6)
    assert abs(abs(out.v_trans.item()) - 5.24) < 0.4
    assert out.v_trans.item() == pytest.approx(ref["v_trans"], abs=1e-3)  # signed: a right turn
    assert out.v.item() == pytest.approx(ref["v"], abs=1e-3)  # forward speed ~ 0
    assert out.v.item() == pytest.approx(out.v_trans.item() + 10 * out.yaw_rate.item(), abs=1e-6)
    assert int((out.ground[0] != fig3["flow_ground"]).sum()) == 0
    assert int((out.wall[0] != fig3["flow_wall"]).sum()) == 0
    assert int(out.ground.sum()) == ref["pixels"]["flow_ground"] == 567
    assert int(out.wall.sum()) == ref["pixels"]["flow_wall"] == 1663
    tol = 1e-9 if dtype == torch.float64 else 1e-5
    assert torch.allclose(out.reciprocal_depth[0].double(), fig3["reciprocal_depth"], rtol=tol)
    shapes = {
        "distances": (1, 3),
        "confidence": (1, 3),
        "yaw_rate": (1,),
        "v_trans": (1,),
        "v": (1,),
        "yaw_curve": (1, 101),
        "vt_curve": (1, 180),
        "distance_curves": (1, 3, 99),
        "reciprocal_depth": (1, 50, 50),
        "ground": (1, 50, 50),
        "translational_flow": (1, 2, 50, 50),
    }
    for name, shape in shapes.items():
        assert tuple(getattr(out, name).shape) == shape, name


def test_fig3_windowed_and_full_depth_readouts_agree(fig3, grid, focal, monkeypatch):
    import layers.tuning

    x, y = grid
    flow = fig3["flow"][None]
    windowed = FlowPerception(x, y, focal)(flow)
    monkeypatch.setattr(layers.tuning, "uniform_step", lambda g, rtol=0: None)  # the whole bank
    full = flow_perception(flow, x, y, focal)
    assert torch.allclose(windowed.reciprocal_depth, full.reciprocal_depth, rtol=1e-12)
    assert torch.allclose(windowed.distances, full.distances, rtol=1e-12)


# --------------------------------------------------------------------------------------------
# batch, module/function twins, devices


def _flow_batch(fig3):
    base = fig3["flow"]
    flows = torch.stack(
        [
            base,
            1.3 * base,
            base.flip(-1) * torch.tensor([-1.0, 1.0]).view(2, 1, 1),
            torch.zeros_like(base),
            base,
        ]
    )
    valid = torch.ones(5, 50, 50, dtype=torch.bool)
    valid[1, :12] = False  # "sky": no signal in the top rows
    valid[4] = False  # nothing at all
    flows[4] = math.nan  # and what invalid pixels hold never matters
    return flows, valid


def test_flow_batched_equals_single(fig3, sensors):
    _, sensor = sensors
    flows, valid = _flow_batch(fig3)
    batched = sensor(flows, valid)
    assert _finite(batched)
    for i in range(flows.shape[0]):
        one = sensor(flows[i : i + 1], valid[i : i + 1])
        for name, a, b in zip(FlowResult._fields, batched, one, strict=True):
            if a.dtype == torch.bool:
                assert torch.equal(a[i : i + 1], b), name
            else:
                assert torch.allclose(a[i : i + 1], b, rtol=1e-12, atol=1e-14), name


def test_stereo_batched_equals_single(fig3, sensors):
    sensor, _ = sensors
    d = fig3["disparity"]
    disp = torch.stack([d, 0.8 * d, d.flip(-1), torch.full_like(d, math.inf)])
    valid = torch.isfinite(disp)
    batched = sensor(disp, valid)
    assert _finite(batched)
    for i in range(4):
        one = sensor(disp[i : i + 1], valid[i : i + 1])
        for name, a, b in zip(StereoResult._fields, batched, one, strict=True):
            assert torch.allclose(a[i : i + 1].double(), b.double(), rtol=1e-12, atol=1e-14), name
    # the mirrored image swaps the outer directions
    assert batched.distances[2].tolist() == pytest.approx(batched.distances[0].flip(0).tolist())


def test_modules_equal_functions(fig3, grid, focal):
    x, y = grid
    flows, valid = _flow_batch(fig3)
    other = FlowParams(neighbors=2, segmentation=SegmentationParams(eta=0.5))
    for params, dirs in ((None, (60.0, 0.0, -60.0)), (other, (45.0, 10.0, -30.0))):
        mod = FlowPerception(x, y, focal, params, directions_deg=dirs)(flows, valid)
        fn = flow_perception(flows, x, y, focal, params, valid=valid, directions_deg=dirs)
        for name, a, b in zip(FlowResult._fields, mod, fn, strict=True):
            assert torch.equal(a, b), name
    disp = fig3["disparity"][None].expand(2, 50, 50)
    for sp in (None, StereoParams(baseline=5.0, sigma_distance=0.2, neighbors=0)):
        mod = StereoPerception(x, y, focal, sp)(disp)
        fn = stereo_perception(disp, x, focal, sp)
        for name, a, b in zip(StereoResult._fields, mod, fn, strict=True):
            assert torch.equal(a, b), name
    fp = FlowParams(depth_neighbors=0, sigma_reciprocal_depth=0.5, offset=0.0)
    mod = FlowPerception(x, y, focal, fp)(flows[:1])
    fn = flow_perception(flows[:1], x, y, focal, fp)
    assert torch.equal(mod.v, fn.v) and torch.equal(mod.reciprocal_depth, fn.reciprocal_depth)
    assert torch.equal(mod.v, mod.v_trans)  # a = 0: forward speed is the translational speed


def test_modules_equal_functions_in_float32(fig3, grid, focal):
    """One plan per model, its constants rounded once: in float32 too the functions and the
    modules (and the stereo twin of eq. 8) give the same bits."""
    x, y = grid
    flows, valid = _flow_batch(fig3)
    fl = flows.float()
    mod = FlowPerception(x, y, focal)(fl, valid)
    fn = flow_perception(fl, x, y, focal, valid=valid)
    for name, a, b in zip(FlowResult._fields, mod, fn, strict=True):
        assert a.dtype in (torch.float32, torch.bool) and torch.equal(a, b), name
    disp = fig3["disparity"][None].expand(2, 50, 50).float()
    mod = StereoPerception(x, y, focal)(disp)
    fn = stereo_perception(disp, x, focal)
    for name, a, b in zip(StereoResult._fields, mod, fn, strict=True):
        assert torch.equal(a, b), name
    twin = StereoDistance(x, focal)(disp, mod.wall)
    assert torch.equal(twin.distance, stereo_distance(disp, mod.wall, x, focal).distance)


@pytest.mark.parametrize("device", DEVICES)
def test_device_and_dtype_follow_the_input(fig3, grid, focal, device):
    x, y = grid
    stereo = StereoPerception(x, y, focal).to(device)
    flow = FlowPerception(x, y, focal).to(device)
    assert list(stereo.parameters()) == [] and list(flow.parameters()) == []
    assert len(list(flow.buffers())) > 0
    s = stereo(fig3["disparity"][None].float().to(device))
    r = flow(fig3["flow"][None].float().to(device))
    assert s.distances.device.type == device and r.distances.dtype == torch.float32
    cpu = FlowPerception(x, y, focal)(fig3["flow"][None])
    assert torch.allclose(r.distances.cpu().double(), cpu.distances, rtol=1e-4)


# --------------------------------------------------------------------------------------------
# degenerate cases: far with confidence 0, never NaN


def test_no_signal_at_all(grid, focal, sensors):
    stereo, flow = sensors
    none = torch.zeros(3, 50, 50, dtype=torch.bool)
    s = stereo(torch.full((3, 50, 50), math.nan), none)
    r = flow(torch.full((3, 2, 50, 50), math.inf), none)
    for out in (s, r):
        assert _finite(out)
        assert torch.equal(out.distances, torch.full((3, 3), 100.0))
        assert torch.equal(out.confidence, torch.zeros(3, 3))
    assert r.yaw_rate.tolist() == [0.0] * 3 and r.yaw_rate_confidence.tolist() == [0.0] * 3
    assert r.v_trans.tolist() == [0.0] * 3 and r.v.tolist() == [0.0] * 3
    assert r.v_trans_confidence.tolist() == [0.0] * 3


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_empty_batch_gives_empty_outputs(sensors, dtype):
    """An empty batch is a batch: every output keeps its trailing shape, with 0 frames."""
    stereo, flow = sensors
    s = stereo(torch.zeros(0, 50, 50, dtype=dtype))
    r = flow(torch.zeros(0, 2, 50, 50, dtype=dtype))
    for out, full in (
        (s, stereo(torch.ones(1, 50, 50, dtype=dtype))),
        (r, flow(torch.ones(1, 2, 50, 50, dtype=dtype))),
    ):
        for name, value in out._asdict().items():
            assert value.shape == (0, *getattr(full, name).shape[1:]), name
            assert value.dtype == getattr(full, name).dtype, name


def test_no_ground_leaves_vt_undefined(grid, focal, sensors):
    """Facing a frontal wall 3.5 cm away, the ground is out of view (the lowest row would
    see it at f hcam / y = 3.7 cm): vt is undefined; the distances are the floor's
    visibility limit (the default rule) or far (the paper's)."""
    x, y = grid
    _, flow = sensors
    z = torch.full((1, 50, 50), 3.5, dtype=torch.float64)
    vz = 2.0
    f = torch.stack([vz / z * x, vz / z * y], 1)
    out = flow(f)
    assert int(out.ground.sum()) == 0 and int(out.wall.sum()) > 0
    assert out.v_trans_confidence.item() == 0.0 and out.v_trans.item() == 0.0
    assert out.v.item() == 0.0
    truth = torch.tensor([[7.0, 3.5, 7.0]], dtype=torch.float64)  # ranges to the wall
    assert out.distance_bounded.all() and bool((out.distances >= truth).all())
    assert bool((out.distances < 10.0).all())  # the near bin, as the truth
    assert torch.equal(out.confidence, torch.zeros(1, 3, dtype=torch.float64))
    assert _finite(out)
    paper = FlowPerception(x, y, focal, FlowParams(no_ground="far"))(f)
    assert torch.equal(paper.distances, torch.full((1, 3), 100.0, dtype=torch.float64))
    assert not paper.distance_bounded.any()


def test_stereo_wall_beyond_bank_saturates_far(grid, focal, sensors):
    stereo, _ = sensors
    out = stereo(torch.full((1, 50, 50), focal * 10 / 1000.0, dtype=torch.float64))  # 10 m
    assert torch.allclose(out.distances, torch.full((1, 3), 100.0, dtype=torch.float64), rtol=1e-3)
    assert bool((out.confidence < 1e-100).all())  # the curve's far tail only


def test_gradients_through_the_pipelines_stay_finite(fig3, sensors):
    """Invalid pixels holding NaN or inf must not poison the backward pass either."""
    stereo, flow = sensors
    valid = fig3["valid"][None].clone()
    valid[0, :5] = False
    disp = fig3["disparity"][None].clone()
    disp[~valid] = math.nan
    disp.requires_grad_()
    out = stereo(disp, valid)
    (out.curves.sum() + out.distances.sum()).backward()
    assert torch.isfinite(disp.grad).all() and disp.grad.abs().sum() > 0
    fl = fig3["flow"][None].clone()
    fl[:, :, :5] = math.inf
    fl.requires_grad_()
    res = flow(fl, valid)
    (res.distance_curves.sum() + res.vt_curve.sum() + res.yaw_curve.sum()).backward()
    assert torch.isfinite(fl.grad).all() and fl.grad.abs().sum() > 0


# --------------------------------------------------------------------------------------------
# exceptions


def test_exceptions_name_the_argument(grid, focal, sensors):
    x, y = grid
    stereo, flow = sensors
    with pytest.raises(ShapeError, match=r"disparity: expected shape \(B, H, W\) = \(B, 50, 50\)"):
        stereo(torch.zeros(2, 40, 40))
    with pytest.raises(ShapeError, match=r"disparity: expected shape \(B, H, W\)"):
        stereo(torch.zeros(50, 50))
    with pytest.raises(DTypeError, match="disparity"):
        stereo(torch.zeros(1, 50, 50, dtype=torch.int64))
    with pytest.raises(DTypeError, match="valid"):
        stereo(torch.zeros(1, 50, 50), torch.ones(1, 50, 50))
    with pytest.raises(ShapeError, match=r"valid: expected shape \(B, H, W\) = \(1, 50, 50\)"):
        stereo(torch.zeros(1, 50, 50), torch.ones(2, 50, 50, dtype=torch.bool))
    with pytest.raises(ShapeError, match=r"flow: expected shape \(B, 2, H, W\) = \(B, 2, 50, 50\)"):
        flow(torch.zeros(1, 3, 50, 50))
    with pytest.raises(DTypeError, match="flow"):
        flow(torch.zeros(1, 2, 50, 50, dtype=torch.int32))
    with pytest.raises(DTypeError, match="float32 or float64"):
        flow(torch.zeros(1, 2, 50, 50, dtype=torch.float16))
    with pytest.raises(ShapeError, match=r"valid: .*flow\[:, 0\]"):
        flow(torch.zeros(1, 2, 50, 50), torch.ones(1, 2, 50, 50, dtype=torch.bool))
    with pytest.raises(ShapeError, match=r"y: expected shape \(H, W\) = \(50, 50\)"):
        FlowPerception(x, y[:10], focal)
    with pytest.raises(ConfigError, match="offset"):
        FlowParams(offset=-1.0)
    with pytest.raises(ConfigError, match="sigma_speed"):
        FlowParams(sigma_speed=0.0)
    with pytest.raises(ValueError, match="directions_deg"):
        StereoPerception(x, y, focal, directions_deg=(60.0, 89.0))
    with pytest.raises(ConfigError, match="low: a log bank needs low > 0"):
        Bank(0.0, 100.0, 99)
    with pytest.raises(ConfigError, match="count: a signed_log bank needs an even count"):
        Bank(1e-2, 1e2, 181, "signed_log")
    with pytest.raises(ConfigError, match="high: expected high > low"):
        Bank(100.0, 1.0, 99)
    with pytest.raises(ValueError, match="backend: unknown 'gpu'"):
        StereoPerception(x, y, focal).distances(torch.zeros(1, 50, 50), backend="gpu")


def test_layers_import_nothing_of_ours():
    """layers is pure torch: no import of torchnav or training (ARCHITECTURE.md)."""
    import ast
    from pathlib import Path

    import layers

    for path in Path(layers.__file__).parent.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] not in {"torchnav", "training"}, (path.name, name)
