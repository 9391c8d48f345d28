"""Ground/wall segmentation, eqs. 4–7 (layers.segmentation, docs/model.md §3)."""

from __future__ import annotations

import math

import pytest
import torch

from layers import ConfigError, DTypeError, Segmentation, SegmentationParams, ShapeError, segment
from layers.segmentation import sobel


def test_smoke_shapes_and_dtypes():
    for dtype in (torch.float32, torch.float64):
        out = segment(torch.rand(3, 7, 9, dtype=dtype))
        assert out.ground.shape == out.wall.shape == (3, 7, 9)
        assert out.ground.dtype == torch.bool and out.tune_x.dtype == dtype
        assert not bool((out.ground & out.wall).any())


def test_sobel_known_values():
    # M = 3 * column - 2 * row: DiffX * M = -8 * 3 and DiffY * M = -DiffX^T * M = +8 * (-2)
    rows = torch.arange(5.0, dtype=torch.float64).view(1, 5, 1)
    cols = torch.arange(6.0, dtype=torch.float64).view(1, 1, 6)
    g = sobel(3 * cols - 2 * rows)
    assert g.shape == (1, 2, 3, 4)
    assert torch.equal(g[:, 0], torch.full((1, 3, 4), -24.0, dtype=torch.float64))
    assert torch.equal(g[:, 1], torch.full((1, 3, 4), -16.0, dtype=torch.float64))


def test_closed_forms_ground_wall_frontal():
    rows = torch.arange(6.0, dtype=torch.float64).view(1, 6, 1).expand(1, 6, 6)
    cols = rows.transpose(1, 2)
    ground = segment(0.01 * rows)  # d/dy only: tune_x = 1 > tune_y = exp(-(0.08)^2/0.02)
    assert bool(ground.ground[0, 1:-1, 1:-1].all()) and not bool(ground.wall.any())
    assert ground.tune_y[0, 2, 2].item() == pytest.approx(math.exp(-(0.08**2) / 0.02))
    wall = segment(0.01 * cols)  # d/dx only: tune_y = 1, tune_x = exp(-0.08^2/2e-4) ~ 0
    assert bool(wall.wall[0, 1:-1, 1:-1].all()) and not bool(wall.ground.any())
    frontal = segment(torch.full((1, 6, 6), 0.3, dtype=torch.float64))  # both 1: wall
    assert bool(frontal.wall[0, 1:-1, 1:-1].all())
    # steep in both directions: neither tuning passes eta -> junk
    junk = segment(rows + cols)
    assert not bool(junk.ground.any()) and not bool(junk.wall.any())


def test_border_and_invalid_neighbours_are_junk():
    m = torch.full((1, 8, 8), 0.2, dtype=torch.float64)
    valid = torch.ones(1, 8, 8, dtype=torch.bool)
    valid[0, 4, 4] = False
    m[0, 4, 4] = math.nan  # what an invalid pixel holds never reaches the output
    out = segment(m, valid)
    expected = torch.zeros(8, 8, dtype=torch.bool)
    expected[1:-1, 1:-1] = True
    expected[3:6, 3:6] = False
    assert torch.equal(out.wall[0], expected)
    assert torch.isfinite(out.tune_x).all() and torch.isfinite(out.tune_y).all()
    assert out.tune_x[0, 4, 3].item() == 0.0 and out.tune_x[0, 0, 0].item() == 0.0
    # non-finite values are invalid even without a mask
    assert torch.equal(segment(m).wall[0], expected)


def test_fig3_stereo_masks_equal_reference(fig3):
    for dtype in (torch.float64, torch.float32):
        disp = fig3["disparity"].to(dtype)[None]
        out = segment(disp, fig3["valid"][None])
        assert int((out.ground[0] != fig3["stereo_ground"]).sum()) == 0
        assert int((out.wall[0] != fig3["stereo_wall"]).sum()) == 0
    assert int(out.ground.sum()) == fig3["json"]["pixels"]["stereo_ground"]
    assert int(out.wall.sum()) == fig3["json"]["pixels"]["stereo_wall"]


def test_fig3_flow_masks_from_reference_v_map(fig3):
    out = segment(fig3["reciprocal_depth"][None], fig3["valid"][None])
    assert int((out.ground[0] != fig3["flow_ground"]).sum()) == 0
    assert int((out.wall[0] != fig3["flow_wall"]).sum()) == 0


def test_batched_equals_single_and_module_equals_function(fig3):
    torch.manual_seed(0)
    maps = torch.stack([fig3["disparity"], fig3["reciprocal_depth"], torch.rand(50, 50) * 0.01])
    valid = torch.rand(3, 50, 50) > 0.02
    batched = segment(maps, valid)
    module = Segmentation()(maps, valid)
    for a, b in zip(batched, module, strict=True):
        assert torch.equal(a, b)
    for i in range(3):
        one = segment(maps[i : i + 1], valid[i : i + 1])
        for a, b in zip(batched, one, strict=True):
            assert torch.equal(a[i : i + 1], b)
    params = SegmentationParams(sigma_x=0.02, sigma_y=0.2, eta=0.5)
    custom = Segmentation(params)
    assert [n for n, _ in custom.named_buffers()] == ["two_var_x", "two_var_y", "eta"]
    assert list(custom.parameters()) == []
    for a, b in zip(custom(maps), segment(maps, None, params), strict=True):
        assert torch.equal(a, b)


def test_gradcheck_tuning_maps():
    torch.manual_seed(1)
    m = (torch.rand(2, 5, 6, dtype=torch.float64) * 0.05).requires_grad_()
    assert torch.autograd.gradcheck(
        lambda t: segment(t, None, SegmentationParams(sigma_x=0.05)).tune_x, (m,), eps=1e-7
    )
    assert torch.autograd.gradcheck(
        lambda t: segment(t, None, SegmentationParams(sigma_x=0.05)).tune_y, (m,), eps=1e-7
    )


def test_exceptions_name_the_argument():
    with pytest.raises(ShapeError, match=r"map: expected shape \(B, H, W\), got \(5, 5\)"):
        segment(torch.zeros(5, 5))
    with pytest.raises(ShapeError, match="at least 3 x 3"):
        segment(torch.zeros(1, 2, 5))
    with pytest.raises(DTypeError, match="map: expected a floating dtype"):
        segment(torch.zeros(1, 5, 5, dtype=torch.int32))
    with pytest.raises(DTypeError, match=r"valid: expected dtype torch\.bool"):
        segment(torch.zeros(1, 5, 5), torch.ones(1, 5, 5))
    with pytest.raises(ShapeError, match=r"valid: expected shape \(B, H, W\) = \(1, 5, 5\)"):
        segment(torch.zeros(1, 5, 5), torch.ones(1, 5, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="eta"):
        segment(torch.zeros(1, 5, 5), None, SegmentationParams(eta=-0.1))
    with pytest.raises(ConfigError, match="sigma_x"):
        Segmentation(SegmentationParams(sigma_x=0.0))
