"""layers.calibration: the camera's pitch from the ground plane, the levelled disparity, the
mount height from the ground's flow of a known motion.

The oracle is a closed-form room: a camera at height ``h`` pitched down by ``p`` facing a
wall at horizontal distance ``D``; each pixel's ray meets the floor or the wall first.

- The pitch is recovered (eq. G2) at several pitches, and alone equals in a batch.
- The levelled map (eq. G3) is the level camera's closed-form map wherever the four pitched
  pixels it interpolates see one surface; eqs. 4-8 on it give the level camera's distance.
- Without ground the previous estimate holds (NaN: a level camera); the module equals the
  functions; bad parameters are refused.
- Flow (eqs. G4, G5): a camera at the true height ``h`` moving at a known ``vt`` over the
  closed-form floor reads ``h / hcam``, and its calibrated distances are those at ``hcam``;
  the running estimate's known values; every backend equals the reference, a batch its
  frames; an uncalibrated model ignores the known speed.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from layers import (
    ConfigError,
    FlowParams,
    FlowPerception,
    InputError,
    ShapeError,
    StereoParams,
    StereoPerception,
)
from layers.calibration import (
    GroundPlaneCalibration,
    ground_plane_pitch,
    height_ratio,
    level_disparity,
)

F, B, H = 0.18, 10.0, 10.0
ROWS = COLS = 50


def _grid() -> tuple[torch.Tensor, torch.Tensor]:
    s = (torch.arange(COLS, dtype=torch.float64) + 0.5) * (0.2 / COLS) - 0.1
    y, x = torch.meshgrid(s, s, indexing="ij")
    return x, y


def _room(pitch_deg: float, wall_cm: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Disparity, validity and surface (0 floor, 1 wall) of the closed-form room."""
    _, y = _grid()
    p = math.radians(pitch_deg)
    down = y * math.cos(p) + F * math.sin(p)  # the ray (x, y, f)'s parts in the level frame
    fwd = F * math.cos(p) - y * math.sin(p)
    t_floor = torch.where(down > 0, H / down.clamp(min=1e-12), math.inf)
    t_wall = torch.where(fwd > 0, wall_cm / fwd.clamp(min=1e-12), math.inf)
    t = torch.minimum(t_floor, t_wall)
    valid = torch.isfinite(t)
    depth = torch.where(valid, t * F, 1.0)  # Z along the optical axis
    disp = torch.where(valid, F * B / depth, 0.0)
    return disp[None], valid[None], (t_wall <= t_floor)[None].long()


@pytest.mark.parametrize("pitch_deg", [-10.0, -5.0, 0.0, 2.0, 5.0, 10.0])
def test_the_pitch_of_a_floor_and_wall_is_recovered(pitch_deg):
    d, v, _ = _room(pitch_deg, 60.0)
    _, y = _grid()
    est = ground_plane_pitch(d, v, y[:, 0], F, B / H)
    assert bool(est.seen[0])
    assert math.degrees(float(est.pitch[0])) == pytest.approx(pitch_deg, abs=1e-9)


def test_a_batch_equals_its_frames():
    frames = [_room(p, w) for p, w in ((5.0, 30.0), (-4.0, 12.0), (0.0, 0.5), (8.0, 60.0))]
    d, v = torch.cat([f[0] for f in frames]), torch.cat([f[1] for f in frames])
    _, y = _grid()
    batch = ground_plane_pitch(d, v, y[:, 0], F, B / H)
    for k in range(len(frames)):
        one = ground_plane_pitch(d[k : k + 1], v[k : k + 1], y[:, 0], F, B / H)
        assert torch.equal(one.pitch, batch.pitch[k : k + 1])
        assert torch.equal(one.seen, batch.seen[k : k + 1])


def test_without_ground_the_previous_estimate_holds():
    d, v, surface = _room(5.0, 0.5)  # a wall half a centimetre ahead fills the image
    assert bool((surface[v] == 1).all())
    _, y = _grid()
    previous = torch.tensor([math.radians(3.0)], dtype=torch.float64)
    est = ground_plane_pitch(d, v, y[:, 0], F, B / H, previous=previous)
    assert not bool(est.seen[0]) and torch.equal(est.pitch, previous)
    nan = ground_plane_pitch(d, v, y[:, 0], F, B / H, previous=torch.tensor([math.nan]))
    assert float(nan.pitch[0]) == 0.0  # none yet: a level camera


def test_a_pitch_beyond_the_limit_is_no_estimate():
    d, v, _ = _room(12.0, 60.0)
    _, y = _grid()
    params = StereoParams(calibration="ground-plane", calibration_max_pitch_deg=20.0)
    assert bool(ground_plane_pitch(d, v, y[:, 0], F, B / H, params).seen[0])
    tight = StereoParams(calibration="ground-plane", calibration_max_pitch_deg=10.0)
    assert not bool(ground_plane_pitch(d, v, y[:, 0], F, B / H, tight).seen[0])


def test_invalid_pixels_are_never_read_and_empty_batches_work():
    x, y = _grid()
    d, v, _ = _room(5.0, 30.0)
    v = v.clone()
    v[0, 10:20] = False
    poisoned = torch.where(v, d, torch.nan)
    clean = torch.where(v, d, 0.0)
    cal = GroundPlaneCalibration(x, y, F, StereoParams(calibration="ground-plane"), hcam=H)
    for got, want in zip(cal(poisoned, v), cal(clean, v), strict=True):
        assert torch.equal(got, want)
    empty = cal(d[:0], v[:0])
    assert [tuple(t.shape) for t in empty] == [(0, ROWS, COLS), (0, ROWS, COLS), (0,), (0,)]


@pytest.mark.parametrize("pitch_deg", [-5.0, 5.0])
def test_the_levelled_map_is_the_level_camera_s(pitch_deg):
    # Exact on the wall (a constant); on the floor within the bilinear interpolation of its
    # level disparity b y / h, which is not linear in the pitched pixels.
    x, y = _grid()
    d, v, surface = _room(pitch_deg, 30.0)
    level, level_ok, level_surface = _room(0.0, 30.0)
    got, ok = level_disparity(d, v, x[0], y[:, 0], F, torch.tensor([math.radians(pitch_deg)]))
    # level pixels whose four pitched neighbours see the level pixel's surface
    p = math.radians(pitch_deg)
    fwd = F * math.cos(p) + y * math.sin(p)
    r0 = torch.floor(
        ((F * (y * math.cos(p) - F * math.sin(p)) / fwd) - y[0, 0]) / (y[1, 0] - y[0, 0])
    )
    c0 = torch.floor((F * x / fwd - x[0, 0]) / (x[0, 1] - x[0, 0]))
    one = torch.ones_like(ok)
    for dr in (0, 1):
        for dc in (0, 1):
            r, c = (r0 + dr).long().clamp(0, ROWS - 1), (c0 + dc).long().clamp(0, COLS - 1)
            one &= surface[0, r, c] == level_surface[0]
    check = ok & level_ok & one
    wall, floor = check & (level_surface == 1), check & (level_surface == 0)
    assert wall.sum() > 0.5 * ROWS * COLS and floor.sum() > 0.05 * ROWS * COLS
    torch.testing.assert_close(got[wall], level[wall], rtol=1e-8, atol=1e-12)
    torch.testing.assert_close(got[floor], level[floor], rtol=5e-3, atol=0.0)


@pytest.mark.parametrize("pitch_deg", [-5.0, 5.0])
def test_eq8_on_the_levelled_map_reads_the_level_camera_s_distance(pitch_deg):
    x, y = _grid()
    d, v, _ = _room(pitch_deg, 40.0)
    model = StereoPerception(x, y, F, StereoParams(baseline=B), directions_deg=(0.0,))
    raw = float(model(d, v).distances[0, 0])
    cal = GroundPlaneCalibration(x, y, F, StereoParams(baseline=B, calibration="ground-plane"),
                                 hcam=H)  # fmt: skip
    level, ok, pitch, seen = cal(d, v)
    assert bool(seen[0]) and math.degrees(float(pitch[0])) == pytest.approx(pitch_deg, abs=1e-9)
    seen_level = float(model(*_room(0.0, 40.0)[:2]).distances[0, 0])  # the level camera's
    assert seen_level == pytest.approx(40.0, rel=0.05)
    assert float(model(level, ok).distances[0, 0]) == pytest.approx(seen_level, rel=1e-9)
    assert raw > seen_level + 10  # uncalibrated, the wall reads as ground: "far"


def test_the_module_equals_the_functions():
    x, y = _grid()
    d, v, _ = _room(4.0, 20.0)
    params = StereoParams(baseline=B, calibration="ground-plane")
    level, ok, pitch, seen = GroundPlaneCalibration(x, y, F, params, hcam=H)(d, v)
    est = ground_plane_pitch(d, v, y[:, 0], F, B / H, params)
    assert torch.equal(pitch, est.pitch) and torch.equal(seen, est.seen)
    want, want_ok = level_disparity(d, v, x[0], y[:, 0], F, est.pitch)
    assert torch.equal(level, want) and torch.equal(ok, want_ok)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("calibration", "sky", "calibration: unknown 'sky'"),
        ("calibration_band", 1.5, "calibration_band: expected a share in"),
        ("calibration_band", 0.0, "calibration_band: expected a finite positive"),
        ("calibration_min_pixels", 1, "calibration_min_pixels: expected an integer >= 2"),
        ("calibration_max_pitch_deg", 75.0, "calibration_max_pitch_deg: expected degrees"),
    ],
)
def test_bad_calibration_parameters_are_refused(field, value, match):
    with pytest.raises(ConfigError, match=match):
        StereoParams(**{field: value})


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("calibration", "sky", "calibration: unknown 'sky'"),
        ("calibration_rate", 0.0, "calibration_rate: expected a finite positive"),
        ("calibration_rate", 1.5, "calibration_rate: expected a share in"),
    ],
)
def test_bad_flow_calibration_parameters_are_refused(field, value, match):
    with pytest.raises(ConfigError, match=match):
        FlowParams(**{field: value})


CAL_FLOW = FlowParams(calibration="ground-plane")


def _flow_room(h: float, wall_cm: float, vt: float = 2.0) -> torch.Tensor:
    """Eq. 3's flow of a level camera at height ``h`` moving ``vt`` straight at a frontal wall
    (no rotation): ``vt / Z (x, y)``, ``Z = f h / y`` on the floor."""
    x, y = _grid()
    z_floor = torch.where(y > 0, F * h / y.clamp(min=1e-12), math.inf)
    z = torch.minimum(z_floor, torch.full_like(y, wall_cm))
    return (vt / z * torch.stack([x, y]))[None]


def _flow_model(params: FlowParams = CAL_FLOW) -> FlowPerception:
    x, y = _grid()
    return FlowPerception(x, y, F, params, hcam=H, directions_deg=[0.0])


def test_the_running_height_ratio_s_known_values():
    vt_hat = torch.tensor([2.0 * H / 11.0, 1.0, -1.0, 1.0, 0.0, 1.0], dtype=torch.float64)
    defined = torch.tensor([True, True, True, False, True, True])
    known = torch.tensor([2.0, 2.0, 2.0, 2.0, 2.0, math.nan], dtype=torch.float64)
    first = height_ratio(vt_hat, defined, known, None, 0.5)
    assert float(first[0]) == pytest.approx(1.1, rel=1e-12)  # eq. G4 alone
    assert float(first[1]) == pytest.approx(2.0, rel=1e-12)
    assert torch.isnan(first[2:]).all()  # the other sign, undefined, 0, unknown: none
    prev = torch.full_like(vt_hat, 1.21)
    running = height_ratio(vt_hat, defined, known, prev, 0.5)
    assert float(running[0]) == pytest.approx(math.sqrt(1.21 * 1.1), rel=1e-12)  # eq. G5
    assert torch.equal(running[2:], prev[2:])  # no estimate: the last one holds
    assert torch.equal(height_ratio(vt_hat, defined, None, prev, 0.5), prev)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"rate": 0.0}, "rate: expected a share in"),
        ({"rate": 1.5}, "rate: expected a share in"),
        ({"previous": torch.tensor([-1.0])}, "previous: expected NaN .none. or finite positive"),
        ({"previous": torch.tensor([math.inf])}, "previous: expected NaN"),
    ],
)
def test_bad_height_ratio_arguments_are_refused(kw, match):
    args = {"rate": 1.0, "previous": None, **kw}
    one = torch.ones(1, dtype=torch.float64)
    with pytest.raises(InputError, match=match):
        height_ratio(one, one > 0, one, args["previous"], args["rate"])
    if "previous" in kw:  # every backend's entry point refuses it too
        with pytest.raises(InputError, match=match):
            _flow_model().distances(_flow_room(H, 30.0), known_speed=one,
                                    previous=kw["previous"].double())  # fmt: skip


@pytest.mark.parametrize("h", [8.0, 9.0, 11.0, 12.5])
def test_the_flow_of_a_camera_at_the_true_height_reads_its_ratio(h):
    model, known = _flow_model(), torch.tensor([2.0], dtype=torch.float64)
    at_hcam = model(_flow_room(H, 30.0), known_speed=known)
    res = model(_flow_room(h, 30.0), known_speed=known)
    # eq. 11's own bias at hcam cancels in the ratio; its 10 % bank spacing leaves 1 %
    assert float(res.height_ratio[0] / at_hcam.height_ratio[0]) == pytest.approx(h / H, rel=1e-2)
    assert float(res.distances[0, 0]) == pytest.approx(float(at_hcam.distances[0, 0]), rel=1e-4)
    assert float(res.v_trans[0]) == pytest.approx(2.0, rel=1e-12)  # r vt_hat = vt at rate 1
    slow = _flow_model(dataclasses.replace(CAL_FLOW, calibration_rate=0.5))
    prev = torch.tensor([1.0], dtype=torch.float64)
    half = slow(_flow_room(h, 30.0), known_speed=known, previous=prev)
    r = math.sqrt(float(res.height_ratio[0]))  # eq. G5 from 1 at rate 0.5
    assert float(half.height_ratio[0]) == pytest.approx(r, rel=1e-12)
    assert float(half.v_trans[0]) == pytest.approx(2.0 * r / float(res.height_ratio[0]))
    raw = float(_flow_model(FlowParams())(_flow_room(h, 30.0)).distances[0, 0])
    ratio = raw / float(res.distances[0, 0])  # uncalibrated: off by about hcam / h
    assert abs(ratio - H / h) < abs(H / h - 1) / 2


def test_every_flow_backend_equals_the_reference_with_a_calibration():
    pytest.importorskip("cffi")
    model = _flow_model()
    flows = torch.cat([_flow_room(h, w) for h, w in ((11.0, 30.0), (9.0, 12.0), (10.0, 0.5),
                                                     (12.0, 60.0), (10.5, 20.0))])  # fmt: skip
    known = torch.tensor([2.0, 2.0, 2.0, -2.0, math.nan], dtype=torch.float64)
    for previous in (torch.tensor([math.nan, 0.9, 1.2, 1.1, 1.05], dtype=torch.float64),
                     torch.tensor([math.nan, math.nan, 1.2, math.nan, math.nan],
                                  dtype=torch.float64)):  # fmt: skip
        want = model(flows, known_speed=known, previous=previous)
        for backend in ("reference", "torch", "native"):
            d, c, ratio = model.distances(flows, backend=backend, confidence=True,
                                          known_speed=known, previous=previous,
                                          with_ratio=True)  # fmt: skip
            torch.testing.assert_close(d, want.distances, rtol=1e-12, atol=1e-12)
            torch.testing.assert_close(c, want.confidence, rtol=1e-12, atol=1e-12)
            torch.testing.assert_close(ratio, want.height_ratio, rtol=1e-14, atol=0,
                                       equal_nan=True)  # fmt: skip
    assert torch.isnan(want.height_ratio[3:]).all()  # the other sign, unknown: none, hcam
    fresh = _flow_model(FlowParams())(flows[3:])
    torch.testing.assert_close(want.distances[3:], fresh.distances, rtol=0, atol=0)
    plain = model.distances(flows, backend="native", known_speed=known)
    torch.testing.assert_close(plain, model(flows, known_speed=known).distances)


def test_a_calibrated_flow_batch_equals_its_frames():
    heights = [9.0 + 0.1 * k for k in range(40)]  # more frames than one chunk
    flows = torch.cat([_flow_room(h, 25.0) for h in heights])
    known = torch.full((40,), 2.0, dtype=torch.float64)
    previous = torch.linspace(0.9, 1.2, 40, dtype=torch.float64)
    slow = _flow_model(dataclasses.replace(CAL_FLOW, calibration_rate=0.3))
    batch = slow(flows, known_speed=known, previous=previous)
    for k in (0, 33, 39):
        one = slow(flows[k : k + 1], known_speed=known[k : k + 1], previous=previous[k : k + 1])
        assert torch.equal(batch.height_ratio[k : k + 1], one.height_ratio)
        assert torch.equal(batch.distances[k : k + 1], one.distances)


def test_an_uncalibrated_flow_model_ignores_the_known_speed():
    model = _flow_model(FlowParams())
    flow, known = _flow_room(11.0, 30.0), torch.tensor([2.0], dtype=torch.float64)
    res = model(flow, known_speed=known)
    assert torch.equal(res.distances, model(flow).distances)
    assert torch.equal(res.height_ratio, torch.ones(1, dtype=torch.float64))
    assert torch.equal(model.distances(flow, known_speed=known), model.distances(flow))
    _, ones = model.distances(flow, known_speed=known, with_ratio=True)
    assert torch.equal(ones, torch.ones(1, dtype=torch.float64))
    with pytest.raises(ShapeError, match="known_speed"):
        model(flow, known_speed=torch.ones(2, dtype=torch.float64))
