"""Optic-flow template models, eqs. 9–12 (layers.flow, docs/model.md §3)."""

from __future__ import annotations

import math

import pytest
import torch

from layers import (
    SD_FLOW,
    Bank,
    ConfigError,
    DTypeError,
    FlowParams,
    FlowWallDistance,
    ReciprocalDepth,
    ShapeError,
    TranslationalSpeed,
    YawRate,
    flow_wall_distance,
    linear_bank,
    log_bank,
    reciprocal_depth,
    rotational_flow,
    segment,
    signed_log_bank,
    translational_flow,
    translational_speed,
    yaw_rate,
)
from layers.flow import yaw_rate_curve
from layers.tuning import bank_plan, per_element_readout

OMEGA = math.radians(30.0)  # Fig. 3: turning right in place at 30 deg/frame, a = 10 cm
VT = -10.0 * OMEGA  # vt = vz - a omega with vz = 0


def _fig3_stages(fig3, dtype=torch.float64):
    """The Fig. 3 flow through eqs. 9, 10 and the |V| segmentation."""
    x, y = fig3["x"].to(dtype), fig3["y"].to(dtype)
    flow = fig3["flow"].to(dtype)[None]
    valid = fig3["valid"][None]
    f = 0.5 / math.tan(math.radians(70.0))
    yaw = yaw_rate(flow, x, y, f, valid=valid)
    flow_t = translational_flow(flow, x, y, f, yaw.omega)
    depth = reciprocal_depth(flow_t, x, y, valid=valid)
    seg = segment(depth.magnitude, depth.valid)
    return x, y, f, flow, valid, yaw, flow_t, depth, seg


def _random_scene_flow(x, y, f, batch, gen, dtype=torch.float64):
    """Eq. 3 flow for random yaw rates, translational speeds and depths (a tilted plane)."""
    omega = torch.empty(batch, dtype=dtype).uniform_(-1.5, 1.5, generator=gen)
    vt = torch.empty(batch, dtype=dtype).uniform_(-8, 8, generator=gen)
    inv_z = 0.02 + 0.05 * torch.rand(batch, *x.shape, dtype=dtype, generator=gen)
    v = vt.view(-1, 1, 1) * inv_z
    return torch.stack([v * x, v * y], 1) + rotational_flow(x, y, f, omega), omega, vt


# --------------------------------------------------------------------------------------------
# eq. 3 pieces


def test_translational_flow_removes_rotation_exactly(grid_of, focal):
    x, y = grid_of(20)
    gen = torch.Generator().manual_seed(0)
    flow, omega, _ = _random_scene_flow(x, y, focal, 4, gen)
    t = translational_flow(flow, x, y, focal, omega)
    # what is left is radial: parallel to (x, y) everywhere
    cross = t[:, 0] * y - t[:, 1] * x
    assert cross.abs().max().item() < 1e-14
    # pure rotation at the image centre row moves left for omega > 0 (docs/model.md §1)
    rot = rotational_flow(x, y, focal, torch.tensor([0.1], dtype=torch.float64))
    assert bool((rot[0, 0] < 0).all())


# --------------------------------------------------------------------------------------------
# eq. 9


def test_yaw_rate_curve_equals_printed_residual(grid_of, focal):
    x, y = grid_of(12)
    gen = torch.Generator().manual_seed(1)
    flow = 0.2 * torch.randn(3, 2, 12, 12, dtype=torch.float64, generator=gen)
    valid = torch.rand(3, 12, 12, generator=gen) > 0.2
    bank = torch.deg2rad(linear_bank(-100, 100, 101))
    s = math.radians(FlowParams().sigma_yaw_deg)  # Table 1: 0.573 deg/frame
    xd, yd = flow[:, 0].unsqueeze(-1), flow[:, 1].unsqueeze(-1)
    xs, ys = x.unsqueeze(-1), y.unsqueeze(-1)
    resid = (yd + xs * ys * bank / focal) * xs - (xd + (focal**2 + xs**2) * bank / focal) * ys
    resp = torch.exp(-(resid**2) / (2 * s**2))
    expected = (resp * valid.unsqueeze(-1)).sum((1, 2)) / valid.sum((1, 2)).unsqueeze(-1)
    got = yaw_rate_curve(flow, x, y, focal, valid=valid)
    assert torch.allclose(got, expected, rtol=1e-9, atol=1e-12)


def test_yaw_rate_fig3(fig3):
    for dtype in (torch.float64, torch.float32):
        *_, yaw, _, _, _ = _fig3_stages(fig3, dtype)
        deg = math.degrees(yaw.omega.item())
        assert abs(deg - 30.0) < 1.0
        assert deg == pytest.approx(fig3["json"]["omega_deg"], abs=1e-3)
        assert yaw.curve.shape == (1, 101) and yaw.confidence.item() > 0.5


def test_yaw_rate_random_motions_within_a_degree(grid_of, focal):
    x, y = grid_of(50)
    gen = torch.Generator().manual_seed(2)
    flow, omega, _ = _random_scene_flow(x, y, focal, 16, gen)
    est = yaw_rate(flow, x, y, focal)
    assert (torch.rad2deg(est.omega - omega)).abs().max().item() < 1.0


def test_yaw_rate_no_valid_pixel_is_zero_with_zero_confidence(grid_of, focal):
    x, y = grid_of(10)
    flow = torch.full((2, 2, 10, 10), math.nan, dtype=torch.float64)
    est = yaw_rate(flow, x, y, focal, valid=torch.zeros(2, 10, 10, dtype=torch.bool))
    assert est.omega.tolist() == [0.0, 0.0] and est.confidence.tolist() == [0.0, 0.0]
    assert bool((est.curve == 0).all())


# --------------------------------------------------------------------------------------------
# eq. 10


def test_reciprocal_depth_fig3_equals_reference_map(fig3):
    *_, depth, _ = _fig3_stages(fig3)
    ref = fig3["reciprocal_depth"]
    assert bool(depth.valid.all())
    assert torch.allclose(depth.magnitude[0], ref, rtol=1e-9)
    # |V| = |vt| / Z up to the bank's quantisation (log step 0.066: +-3.4 %)
    exact = abs(VT) / fig3["depth"]
    assert ((depth.magnitude[0] / exact).log().abs().max().item()) < 0.034
    *_, depth32, _ = _fig3_stages(fig3, torch.float32)
    assert torch.allclose(depth32.magnitude[0].double(), ref, rtol=1e-5)


@pytest.mark.parametrize("neighbors", [0, 1, 2])
def test_reciprocal_depth_fast_equals_full(grid_of, focal, neighbors):
    x, y = grid_of(30)
    gen = torch.Generator().manual_seed(3)
    for dtype in (torch.float64, torch.float32):
        scale = torch.exp(torch.empty(8, 1, 1, 1, dtype=dtype).uniform_(-14, 6, generator=gen))
        flow_t = scale * torch.randn(8, 2, 30, 30, dtype=dtype, generator=gen)
        flow_t[0, :, :5] = 0.0  # no translation: reads the bank's lower end
        xg, yg = x.to(dtype), y.to(dtype)
        fast = reciprocal_depth(flow_t, xg, yg, FlowParams(depth_neighbors=neighbors))
        bank = log_bank(1e-5, 1e2, 245, dtype=dtype)
        r_xy = torch.hypot(xg, yg)
        ratio = torch.hypot(flow_t[:, 0], flow_t[:, 1]) / r_xy
        plan = bank_plan(bank, 1.0, neighbors, log_space=True)._replace(window=None)
        full = per_element_readout(ratio, plan, True)
        assert bool(fast.valid.all())
        assert torch.allclose(fast.magnitude, full, rtol=1e-5, atol=0)
        assert fast.magnitude[0, :5].eq(fast.magnitude.new_tensor(1e-5)).all()


def test_reciprocal_depth_centre_and_invalid_pixels(grid_of):
    x, y = grid_of(5)  # odd: pixel (2, 2) is the image centre (0, 0)
    flow_t = torch.full((1, 2, 5, 5), 0.1, dtype=torch.float64)
    valid = torch.ones(1, 5, 5, dtype=torch.bool)
    valid[0, 0, 0] = False
    flow_t[0, :, 0, 0] = math.inf
    out = reciprocal_depth(flow_t, x, y, valid=valid)
    assert not out.valid[0, 2, 2] and not out.valid[0, 0, 0] and int(out.valid.sum()) == 23
    assert out.magnitude[0, 2, 2].item() == 0.0 and torch.isfinite(out.magnitude).all()


# --------------------------------------------------------------------------------------------
# eq. 11


def _literal_speed_curve(flow_t, x, y, f, ground, bank, hcam=10.0, s_v=0.1):
    """Eq. 11 as printed: every template vector, cosine and magnitude, one bank entry at a
    time (no factorisation)."""
    out = torch.zeros(flow_t.shape[0], bank.shape[0], dtype=flow_t.dtype)
    t = flow_t.permute(0, 2, 3, 1)  # (B, H, W, 2)
    tn = t.norm(dim=-1)
    for k, vk in enumerate(bank.tolist()):
        tmpl = vk / (hcam * f) * torch.stack([x * y, y * y], -1)  # (H, W, 2)
        mn = tmpl.norm(dim=-1)
        cos = (t * tmpl).sum(-1) / (tn * mn)
        r = torch.relu(cos) * torch.exp(-((tn.log() - mn.log()) ** 2) / (2 * s_v**2))
        r = torch.where(ground, r, torch.zeros_like(r))
        out[:, k] = r.sum((1, 2)) / ground.sum((1, 2))
    return out


def test_translational_speed_equals_literal_templates(grid_of, focal):
    x, y = grid_of(16)
    gen = torch.Generator().manual_seed(4)
    # flow near the ground templates of random signed speeds, plus noise of either sign
    vt = torch.tensor([-3.0, 0.5, 7.0], dtype=torch.float64).view(-1, 1, 1, 1)
    tmpl = torch.stack([x * y, y * y]) / (10 * focal)
    flow_t = vt * tmpl + 0.002 * torch.randn(3, 2, 16, 16, dtype=torch.float64, generator=gen)
    ground = (torch.rand(3, 16, 16, generator=gen) > 0.4) & (y > 0)
    bank = signed_log_bank(1e-2, 1e2, 90)
    got = translational_speed(flow_t, x, y, focal, ground)
    expected = _literal_speed_curve(flow_t, x, y, focal, ground, bank)
    assert torch.allclose(got.curve, expected, rtol=1e-10, atol=1e-13)
    signs = torch.sign(got.v_trans).tolist()
    assert signs == [-1.0, 1.0, 1.0]


def test_translational_speed_fig3_closed_form(fig3, single_readout):
    x, y, f, _, _, _, flow_t, depth, seg = _fig3_stages(fig3)
    est = translational_speed(flow_t, x, y, f, seg.ground, valid=depth.valid)
    # every ground pixel carries the exact template of vt = -a omega: the curve is one
    # Gaussian in log|vt| on the negative half, and zero on the positive half
    assert bool((est.curve[0, 90:] == 0).all())
    closed = -single_readout(abs(VT), log_bank(1e-2, 1e2, 90), 0.1)
    assert est.v_trans.item() == pytest.approx(closed, rel=1e-9)
    assert abs(abs(est.v_trans.item()) - 5.24) < 0.4
    assert est.v_trans.item() == pytest.approx(fig3["json"]["v_trans"], abs=1e-3)
    assert est.confidence.item() > 0.8


def test_translational_speed_without_ground_is_undefined(grid_of, focal):
    x, y = grid_of(10)
    flow_t = torch.randn(2, 2, 10, 10, dtype=torch.float64)
    est = translational_speed(flow_t, x, y, focal, torch.zeros(2, 10, 10, dtype=torch.bool))
    assert est.v_trans.tolist() == [0.0, 0.0] and est.confidence.tolist() == [0.0, 0.0]
    # ground pixels without translational flow respond to nothing
    zero = translational_speed(torch.zeros_like(flow_t), x, y, focal, y.expand(2, 10, 10) > 0)
    assert zero.confidence.tolist() == [0.0, 0.0] and torch.isfinite(zero.curve).all()


# --------------------------------------------------------------------------------------------
# eq. 12


def test_flow_wall_distance_fig3(fig3, fig3_truth):
    x, y, f, _, _, _, flow_t, depth, seg = _fig3_stages(fig3)
    vt = translational_speed(flow_t, x, y, f, seg.ground, valid=depth.valid).v_trans
    est = flow_wall_distance(flow_t, x, y, f, vt, seg.wall, valid=depth.valid)
    ref = fig3["json"]["flow_distances"]
    for got, truth, other in zip(est.distance[0].tolist(), fig3_truth, ref, strict=True):
        assert abs(got - truth) < 1.0
        assert got == pytest.approx(other, abs=1e-3)
    assert est.curve.shape == (1, 3, 99)


def test_flow_wall_distance_closed_form_on_pixel_columns(grid_of, single_readout):
    """A frontal wall at depth Z and beta on pixel columns: R = |vt| / (V cos beta) exactly."""
    x, y = grid_of(21)  # odd: a column at x = 0
    f = float(x[0, 15])  # x = f tan(45 deg) falls on column 15 (up to rounding)
    z, vt = 30.0, 2.0
    flow_t = (vt / z * torch.stack([x, y])).unsqueeze(0)
    wall = torch.ones(1, 21, 21, dtype=torch.bool)
    est = flow_wall_distance(
        flow_t, x, y, f, torch.tensor([vt], dtype=torch.float64), wall, directions_deg=(45.0, 0.0)
    )
    bank = log_bank(1, 100, 99)
    for beta, got in zip((45.0, 0.0), est.distance[0].tolist(), strict=True):
        r = z / math.cos(math.radians(beta))
        assert got == pytest.approx(single_readout(r, bank, SD_FLOW), rel=1e-6)


def test_flow_wall_distance_degenerate(grid_of, focal):
    x, y = grid_of(20)
    flow_t = torch.zeros(3, 2, 20, 20, dtype=torch.float64)  # no translational flow at all
    wall = torch.ones(3, 20, 20, dtype=torch.bool)
    wall[2] = False
    vt = torch.tensor([2.0, 0.0, 2.0], dtype=torch.float64)  # frame 1: vt undefined
    far = FlowParams(no_ground="far")
    est = flow_wall_distance(flow_t, x, y, focal, vt, wall, far)
    assert torch.equal(est.distance, torch.full((3, 3), 100.0, dtype=torch.float64))
    assert torch.equal(est.confidence, torch.zeros(3, 3, dtype=torch.float64))
    assert torch.isfinite(est.curve).all() and not est.bounded.any()
    undefined = flow_wall_distance(
        torch.ones_like(flow_t), x, y, focal, vt, wall, far,
        v_trans_valid=torch.tensor([False, False, False]),
    )  # fmt: skip
    assert torch.equal(undefined.confidence, torch.zeros(3, 3, dtype=torch.float64))


def test_flow_wall_distance_bound_without_ground(grid_of, focal):
    """vt undefined (no ground): a column's lowest wall pixel hides the floor that pixel
    would see at depth f hcam / y, so the direction reads that bound (no_ground "bound",
    the default); a column without wall samples below the horizon stays far."""
    x, y = grid_of(20)
    flow_t = 0.3 * torch.stack([x, y]).expand(2, 2, 20, 20)  # a frontal wall, V = 0.3
    wall = torch.ones(2, 20, 20, dtype=torch.bool)
    wall[1, 13:, :7] = False  # frame 1: the left columns' lowest wall pixel is row 12
    wall[1, 10:, 14:] = False  # and the right columns have none below the horizon
    vt = torch.zeros(2, dtype=torch.float64)  # undefined in both frames
    dirs = (45.0, 0.0, -45.0)
    est = flow_wall_distance(flow_t, x, y, focal, vt, wall, directions_deg=dirs, hcam=8.0)

    def bound(row: int, beta: float) -> float:
        return focal * 8.0 / (float(y[row, 0]) * math.cos(math.radians(beta)))

    assert est.distance[0].tolist() == pytest.approx([bound(19, b) for b in dirs], rel=1e-12)
    assert est.distance[1, 1].item() == pytest.approx(bound(19, 0.0), rel=1e-12)
    assert est.distance[1, 2].item() == pytest.approx(bound(12, -45.0), rel=1e-12)
    assert est.distance[1, 0].item() == 100.0  # +45 deg looks right: no wall below horizon
    assert est.bounded.tolist() == [[True, True, True], [False, True, True]]
    assert torch.equal(est.confidence, torch.zeros(2, 3, dtype=torch.float64))
    # a defined vt never reads the bound; neither does the paper's rule
    defined = flow_wall_distance(flow_t, x, y, focal, vt + 2.0, wall, directions_deg=dirs)
    assert not defined.bounded.any()
    paper = flow_wall_distance(flow_t, x, y, focal, vt, wall, FlowParams(no_ground="far"))
    assert not paper.bounded.any() and bool((paper.distance == 100.0).all())
    # without motion nothing is seen to be near
    still = flow_wall_distance(torch.zeros_like(flow_t), x, y, focal, vt, wall)
    assert not still.bounded.any() and bool((still.distance == 100.0).all())


# --------------------------------------------------------------------------------------------
# batch, modules, gradients


def test_batched_equals_single_and_modules_equal_functions(grid_of, focal):
    x, y = grid_of(24)
    gen = torch.Generator().manual_seed(5)
    flow, _, _ = _random_scene_flow(x, y, focal, 5, gen)
    valid = torch.rand(5, 24, 24, generator=gen) > 0.05
    yaw = yaw_rate(flow, x, y, focal, valid=valid)
    flow_t = translational_flow(flow, x, y, focal, yaw.omega)
    depth = reciprocal_depth(flow_t, x, y, valid=valid)
    seg = segment(depth.magnitude, depth.valid)
    ground = y.expand(5, 24, 24) > 0.1  # a fixed mask, so every frame has samples
    wall = ~ground & depth.valid
    speed = translational_speed(flow_t, x, y, focal, ground, valid=depth.valid)
    dist = flow_wall_distance(flow_t, x, y, focal, speed.v_trans, wall, valid=depth.valid)
    assert seg.ground.shape == (5, 24, 24)

    mods = (
        (YawRate(x, y, focal)(flow, valid), yaw),
        (ReciprocalDepth(x, y)(flow_t, valid), depth),
        (TranslationalSpeed(x, y, focal)(flow_t, ground, depth.valid), speed),
        (FlowWallDistance(x, y, focal)(flow_t, speed.v_trans, wall, None, depth.valid), dist),
    )
    for mod_out, fn_out in mods:
        for a, b in zip(mod_out, fn_out, strict=True):
            assert torch.equal(a, b)
    for i in range(5):
        s = slice(i, i + 1)
        one = (
            yaw_rate(flow[s], x, y, focal, valid=valid[s]),
            reciprocal_depth(flow_t[s], x, y, valid=valid[s]),
            translational_speed(flow_t[s], x, y, focal, ground[s], valid=depth.valid[s]),
            flow_wall_distance(
                flow_t[s], x, y, focal, speed.v_trans[s], wall[s], valid=depth.valid[s]
            ),
        )
        for batched, single in zip((yaw, depth, speed, dist), one, strict=True):
            for a, b in zip(batched, single, strict=True):
                if a.dtype == torch.bool:
                    assert torch.equal(a[s], b)
                else:
                    assert torch.allclose(a[s], b, rtol=1e-12, atol=1e-15)


def test_modules_hold_buffers_and_follow_input_dtype(grid_of, focal):
    x, y = grid_of(10)
    mod = YawRate(x.float(), y.float(), focal)
    assert list(mod.parameters()) == [] and mod.yaw_bank.dtype == torch.float64
    assert {"x", "y", "yaw_bank", "depth_coords"} <= set(dict(mod.named_buffers()))
    assert mod.plan.yaw.bank is mod.yaw_bank  # the buffers are the plan's tensors
    flow = rotational_flow(x, y, focal, torch.tensor([0.3], dtype=torch.float64))
    out32 = mod(flow.float())
    assert out32.omega.dtype == torch.float32
    assert math.degrees(out32.omega.item()) == pytest.approx(math.degrees(0.3), abs=1.0)
    assert TranslationalSpeed(x, y, focal).speed_bank.shape == (180,)


def test_gradcheck_flow_tuning_stages(grid_of, focal):
    x, y = grid_of(7)
    gen = torch.Generator().manual_seed(6)
    flow = (0.05 * torch.randn(1, 2, 7, 7, dtype=torch.float64, generator=gen)).requires_grad_()
    params = FlowParams(
        yaw_bank_deg=Bank(-100.0, 100.0, 11, "linear"), sigma_yaw_deg=math.degrees(0.05),
        speed_bank=Bank(0.1, 10.0, 12, "signed_log"), sigma_speed=0.5,
        distance_bank=Bank(1.0, 100.0, 8),
    )  # fmt: skip
    assert torch.autograd.gradcheck(
        lambda t: yaw_rate_curve(t, x, y, focal, params), (flow,), eps=1e-7
    )
    vt = torch.tensor([-1.0], dtype=torch.float64).view(-1, 1, 1, 1)
    tmpl = torch.stack([x * y, y * y]) / (10 * focal)
    flow_t = vt * tmpl + 0.001 * torch.randn(1, 2, 7, 7, dtype=torch.float64, generator=gen)
    flow_t = flow_t.requires_grad_()
    ground = (y > 0).expand(1, 7, 7)
    assert torch.autograd.gradcheck(
        lambda t: translational_speed(t, x, y, focal, ground, params).curve,
        (flow_t,),
        eps=1e-7,
        atol=1e-6,
    )
    wall = torch.ones(1, 7, 7, dtype=torch.bool)
    assert torch.autograd.gradcheck(
        lambda t: (
            flow_wall_distance(
                t,
                x,
                y,
                focal,
                torch.tensor([2.0], dtype=torch.float64),
                wall,
                params,
                directions_deg=(20.0, -20.0),
            ).curve
        ),
        (flow_t,),
        eps=1e-7,
        atol=1e-6,
    )


def test_exceptions_name_the_argument(grid_of, focal):
    x, y = grid_of(10)
    flow = torch.zeros(2, 2, 10, 10)
    mask = torch.ones(2, 10, 10, dtype=torch.bool)
    with pytest.raises(ShapeError, match=r"flow: expected shape \(B, 2, H, W\)"):
        yaw_rate(torch.zeros(2, 3, 10, 10), x, y, focal)
    with pytest.raises(DTypeError, match="flow"):
        yaw_rate(flow.long(), x, y, focal)
    with pytest.raises(ShapeError, match=r"x: expected shape \(H, W\) = \(10, 10\)"):
        yaw_rate(flow, x[:5], y, focal)
    with pytest.raises(DTypeError, match="valid"):
        reciprocal_depth(flow, x, y, valid=mask.float())
    with pytest.raises(ShapeError, match=r"valid: expected shape \(B, H, W\) = \(2, 10, 10\)"):
        reciprocal_depth(flow, x, y, valid=mask[:1])
    with pytest.raises(ShapeError, match="ground"):
        translational_speed(flow, x, y, focal, mask[:, :5])
    with pytest.raises(ShapeError, match=r"v_trans: expected shape \(B,\) = \(2,\)"):
        flow_wall_distance(flow, x, y, focal, torch.zeros(3), mask)
    with pytest.raises(ValueError, match="f: expected"):
        yaw_rate(flow, x, y, 0.0)
    with pytest.raises(ValueError, match="y: expected"):
        YawRate(x, y.flip(0), focal)
    with pytest.raises(ConfigError, match="count"):
        Bank(1e-2, 1e2, 181, "signed_log")
    with pytest.raises(ConfigError, match="speed_bank"):
        FlowParams(speed_bank=Bank(1e-2, 1e2, 180, "log"))
    with pytest.raises(ValueError, match="directions_deg"):
        FlowWallDistance(x, y, focal, directions_deg=(80.0,))


def test_every_hcam_default_is_the_declared_mount_height():
    import inspect

    import layers
    from layers import perception

    takers = [layers.translational_speed, layers.flow_wall_distance, layers.flow_perception,
              layers.TranslationalSpeed, layers.FlowWallDistance, layers.FlowPerception,
              layers.flow.flow_plan, perception.FlowPerception]  # fmt: skip
    for fn in takers:
        assert inspect.signature(fn).parameters["hcam"].default == layers.DEFAULT_MOUNT_HEIGHT
    plan = layers.FlowPerception(*torch.meshgrid(torch.linspace(-.4, .4, 5),
                                                 torch.linspace(-.4, .4, 5), indexing="xy"),
                                 0.18).plan  # fmt: skip
    assert float(plan.hcam) == layers.DEFAULT_MOUNT_HEIGHT == 10.0
