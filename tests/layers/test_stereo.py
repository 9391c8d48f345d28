"""Stereo wall distance, eq. 8 (layers.stereo, docs/model.md §3)."""

from __future__ import annotations

import math

import pytest
import torch

from layers import (
    Bank,
    ConfigError,
    DTypeError,
    ShapeError,
    StereoDistance,
    StereoParams,
    direction_columns,
    log_bank,
    segment,
    stereo_distance,
)
from layers.stereo import sample_column_mask, sample_columns


def _wall(disp, valid):
    return segment(disp, valid).wall


def test_direction_columns_known_values(grid, focal):
    x, _ = grid
    cols = direction_columns(x, focal)
    for beta, j0, t, xb in zip((60.0, 0.0, -60.0), cols.column, cols.weight, cols.x, strict=True):
        expected_x = focal * math.tan(math.radians(beta))
        frac = (expected_x + 0.49) / 0.02  # pixel j sits at x = -0.49 + 0.02 j
        assert xb.item() == pytest.approx(expected_x, abs=1e-15)
        assert int(j0) == math.floor(frac) and t.item() == pytest.approx(frac - math.floor(frac))


def test_direction_columns_exceptions(grid, focal):
    x, _ = grid
    with pytest.raises(ValueError, match="directions_deg"):
        direction_columns(x, focal, (75.0,))  # 75 deg > the 70 deg half field of view
    with pytest.raises(ValueError, match="directions_deg"):
        direction_columns(x, focal, (95.0,))
    with pytest.raises(ValueError, match="increasing"):
        direction_columns(x.flip(1), focal)


def test_column_sampling_interpolates_and_needs_both_pixels():
    m = torch.arange(5.0, dtype=torch.float64).expand(2, 3, 5)
    cols = direction_columns(m[0], 1.0, (math.degrees(math.atan(1.25)),))  # x = 1.25
    assert int(cols.column[0]) == 1 and cols.weight[0].item() == pytest.approx(0.25)
    assert torch.allclose(sample_columns(m, cols), torch.full((2, 1, 3), 1.25, dtype=torch.float64))
    mask = torch.ones(2, 3, 5, dtype=torch.bool)
    mask[0, 1, 2] = False  # right pixel of row 1 in frame 0
    s = sample_column_mask(mask, cols)
    assert s[0, 0].tolist() == [True, False, True] and bool(s[1].all())
    centred = m - 2.0  # columns at x = -2 .. 2: beta = 0 falls exactly on column 2
    on_pixel = direction_columns(centred[0], 1.0, (0.0,))
    assert int(on_pixel.column[0]) == 2 and on_pixel.weight.tolist() == [0.0]
    mask = torch.zeros(1, 3, 5, dtype=torch.bool)
    mask[..., 2] = True  # only column 2 is set: enough, its neighbour has weight 0
    assert bool(sample_column_mask(mask, on_pixel).all())


def test_fig3_distances(fig3, grid, focal, fig3_truth):
    x, _ = grid
    ref = fig3["json"]["stereo_distances"]
    for dtype in (torch.float64, torch.float32):
        disp = fig3["disparity"].to(dtype)[None]
        valid = fig3["valid"][None]
        est = stereo_distance(disp, _wall(disp, valid), x, focal, valid=valid)
        assert est.distance.dtype == dtype and est.curve.shape == (1, 3, 99)
        for got, truth, other in zip(est.distance[0].tolist(), fig3_truth, ref, strict=True):
            assert abs(got - truth) < 1.0
            assert got == pytest.approx(other, abs=1e-3)  # the independent implementation
        assert bool((est.confidence > 0.9).all())


def test_single_range_reads_the_closed_form(grid, focal, single_readout):
    """Every wall sample at one range R: the curve is one Gaussian, the read-out its closed form."""
    x, _ = grid
    bank = log_bank(1, 100, 99)
    for z in (7.0, 20.0, 33.3):
        disp = torch.full((1, 50, 50), focal * 10 / z, dtype=torch.float64)  # frontal wall
        est = stereo_distance(disp, torch.ones(1, 50, 50, dtype=torch.bool), x, focal)
        for beta, got in zip((60.0, 0.0, -60.0), est.distance[0].tolist(), strict=True):
            r = z / math.cos(math.radians(beta))
            assert got == pytest.approx(single_readout(r, bank, 0.1), rel=1e-9)


def test_degenerate_no_wall_far_and_zero_confidence(grid, focal):
    x, _ = grid
    disp = torch.full((2, 50, 50), 0.05, dtype=torch.float64)
    wall = torch.zeros(2, 50, 50, dtype=torch.bool)
    wall[1, :, :20] = True  # frame 1: walls only on the left: beta = +60, 0 have none
    disp[1, :, :20] = math.nan  # and their values are not finite either
    disp[1, :, 30:] = 0.0  # a zero disparity is infinitely far, never a division by zero
    est = stereo_distance(disp, wall, x, focal)
    assert torch.equal(est.distance, torch.full((2, 3), 100.0, dtype=torch.float64))
    assert torch.equal(est.confidence, torch.zeros(2, 3, dtype=torch.float64))
    assert torch.isfinite(est.curve).all() and bool((est.curve == 0).all())


def test_beyond_bank_saturates_far(grid, focal):
    x, _ = grid
    disp = torch.full((1, 50, 50), focal * 10 / 500.0, dtype=torch.float64)  # 500 cm away
    est = stereo_distance(disp, torch.ones(1, 50, 50, dtype=torch.bool), x, focal)
    assert torch.allclose(est.distance, torch.full((1, 3), 100.0, dtype=torch.float64), rtol=0.01)


def test_batched_equals_single_and_module_equals_function(fig3, grid, focal):
    x, _ = grid
    base = fig3["disparity"]
    disp = torch.stack([base, base * 1.3, base * 0.7, torch.full_like(base, 0.02)])
    valid = torch.ones(4, 50, 50, dtype=torch.bool)
    valid[2, 10:20, 30:45] = False
    wall = _wall(disp, valid)
    batched = stereo_distance(disp, wall, x, focal, valid=valid)
    module = StereoDistance(x, focal)(disp, wall, valid)
    for a, b in zip(batched, module, strict=True):
        assert torch.equal(a, b)
    for i in range(4):
        one = stereo_distance(disp[i : i + 1], wall[i : i + 1], x, focal, valid=valid[i : i + 1])
        for a, b in zip(batched, one, strict=True):
            assert torch.allclose(a[i : i + 1], b, rtol=1e-12, atol=1e-15)
    params = StereoParams(baseline=5.0, sigma_distance=0.2, neighbors=2)
    mod = StereoDistance(x, focal, params, directions_deg=(30.0, -10.0))
    assert list(mod.parameters()) == []
    fn = stereo_distance(disp, wall, x, focal, params, directions_deg=(30.0, -10.0))
    for a, b in zip(mod(disp, wall), fn, strict=True):
        assert torch.equal(a, b)


def test_gradcheck_curve_in_disparity(grid_of, focal):
    x, _ = grid_of(9)
    torch.manual_seed(2)
    disp = (0.05 + 0.05 * torch.rand(1, 9, 9, dtype=torch.float64)).requires_grad_()
    wall = torch.rand(1, 9, 9) > 0.3
    params = StereoParams(sigma_distance=0.3, distance_bank=Bank(1.0, 100.0, 15))
    assert torch.autograd.gradcheck(
        lambda d: stereo_distance(d, wall, x, focal, params).curve,
        (disp,),
        eps=1e-7,
        atol=1e-6,
    )


def test_exceptions_name_the_argument(grid, focal):
    x, _ = grid
    d = torch.zeros(2, 50, 50)
    w = torch.zeros(2, 50, 50, dtype=torch.bool)
    with pytest.raises(ShapeError, match=r"disparity: expected shape \(B, H, W\)"):
        stereo_distance(d[0], w, x, focal)
    with pytest.raises(DTypeError, match="disparity"):
        stereo_distance(d.long(), w, x, focal)
    with pytest.raises(DTypeError, match=r"wall: expected dtype torch\.bool"):
        stereo_distance(d, w.float(), x, focal)
    with pytest.raises(ShapeError, match=r"wall: expected shape \(B, H, W\) = \(2, 50, 50\)"):
        stereo_distance(d, w[:1], x, focal)
    with pytest.raises(ShapeError, match=r"valid: expected shape"):
        stereo_distance(d, w, x, focal, valid=w[:, :40])
    with pytest.raises(ShapeError, match=r"x: expected shape \(H, W\) = \(50, 50\)"):
        stereo_distance(d, w, x[:40], focal)
    with pytest.raises(ValueError, match="f: expected a finite positive"):
        stereo_distance(d, w, x, -1.0)
    with pytest.raises(ConfigError, match="baseline"):
        StereoParams(baseline=0.0)
    with pytest.raises(ConfigError, match="neighbors"):
        StereoParams(neighbors=-1)
