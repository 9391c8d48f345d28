"""Distance-only inference on the backends of layers.backends.

- Every backend equals the reference on the Fig. 3 frames, scaled and noisy variants, with
  invalid pixels, in float64 and float32 (the property over the whole configuration space
  is in ``tests/test_properties.py``).
- The crop: distances from the columns alone equal those of the whole image.
- Eq. 9 by rows for analytic flow equals eq. 9 over every pixel; eq. 9 over every pixel
  for yaw rates beyond the bank.
- Batched equals single; empty batches; ``auto``'s rule; bad names and gradients.
- The modules on the ``meta`` device (shape inference: nothing is read back).
"""

from __future__ import annotations

import pytest
import torch

from layers import BACKENDS, FlowParams, FlowPerception, StereoPerception, native
from layers.backends import resolve
from layers.flow import rotational_flow
from layers.stereo import crop_columns

HAVE_NATIVE = native.available()
TESTED = [b for b in ("torch", "native") if b != "native" or HAVE_NATIVE]


def _frames(fig3, dtype=torch.float64):
    """Fig. 3's disparity and flow, scaled, mirrored, noisy and partly invalid (6 frames)."""
    gen = torch.Generator().manual_seed(0)
    disp, flow, valid = fig3["disparity"], fig3["flow"], fig3["valid"]
    # yaw rates 30, 18, 48, -30, 30 and 60 deg/frame: never halfway between two bank entries,
    # where the winner is a tie that rounding breaks
    scale = torch.tensor([1.0, 0.6, 1.6, 1.0, 1.0, 2.0], dtype=torch.float64)
    d = disp[None] * scale.view(-1, 1, 1)
    d[3] = d[3].flip(-1)
    d[4] += 0.002 * torch.randn(50, 50, generator=gen, dtype=torch.float64)
    f = flow[None] * scale.view(-1, 1, 1, 1)
    f[3] = f[3].flip(-1) * torch.tensor([-1.0, 1.0], dtype=torch.float64).view(2, 1, 1)
    f[4] += 0.0005 * torch.randn(2, 50, 50, generator=gen, dtype=torch.float64)
    v = valid[None].expand(6, 50, 50).clone()
    v[5, 10:20, 5:45] = False
    return d.to(dtype), f.to(dtype), v


@pytest.mark.parametrize("backend", TESTED)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_backends_equal_the_reference(fig3, grid, focal, backend, dtype):
    x, y = grid
    d, f, v = _frames(fig3, dtype)
    stereo, flow = StereoPerception(x, y, focal), FlowPerception(x, y, focal)
    tol = {"rtol": 1e-9, "atol": 1e-12} if dtype == torch.float64 else {"rtol": 1e-4, "atol": 1e-4}
    got = stereo.distances(d, v, backend=backend)
    assert got.dtype == dtype
    torch.testing.assert_close(got, stereo(d, v).distances, **tol)
    got = flow.distances(f, v, backend=backend)
    torch.testing.assert_close(got, flow(f, v).distances, **tol)


@pytest.mark.parametrize("backend", ["reference", *TESTED])
def test_the_crop_reads_what_the_whole_image_reads(fig3, grid, focal, backend):
    x, y = grid
    d, _, v = _frames(fig3)
    stereo = StereoPerception(x, y, focal)
    assert stereo.columns == crop_columns(stereo.plan.columns.column, 50)
    assert len(stereo.columns) == 12
    crop = torch.tensor(stereo.columns)
    got = stereo.column_distances(d[..., crop], v[..., crop], backend=backend)
    torch.testing.assert_close(got, stereo(d, v).distances, rtol=1e-9, atol=1e-12)


def _moving_flow(x, y, focal, vt, depth, omega):
    """Eq. 3's flow of translational speeds ``vt`` ``(B,)`` at ``depth`` ``(B, H, W)`` and yaw
    rates ``omega`` ``(B,)``."""
    trans = (vt.view(-1, 1, 1).double() / depth).unsqueeze(1) * torch.stack([x, y])
    return trans + rotational_flow(x, y, focal, omega)


@pytest.mark.parametrize("backend", TESTED)
def test_eq9_by_rows_equals_eq9_over_every_pixel(grid, focal, backend):
    x, y = grid
    gen = torch.Generator().manual_seed(2)
    n = 8
    omega = torch.deg2rad(torch.rand(n, generator=gen, dtype=torch.float64) * 140 - 70)
    vt = torch.rand(n, generator=gen, dtype=torch.float64) * 4
    depth = torch.where(y > 0.02, focal * 10 / y.clamp(min=1e-3), torch.full_like(y, 40.0))
    depth = depth.clamp(max=40.0) + 5 * torch.rand(n, 50, 50, generator=gen, dtype=torch.float64)
    flow = _moving_flow(x, y, focal, vt, depth, omega)
    valid = torch.rand(n, 50, 50, generator=gen) > 0.05
    model = FlowPerception(x, y, focal)
    rows = model.distances(flow, valid, backend=backend, analytic_yaw_rate=omega)
    full = model.distances(flow, valid, backend=backend)
    torch.testing.assert_close(rows, full, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(rows, model(flow, valid).distances, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("backend", TESTED)
def test_eq9_over_every_pixel_with_yaw_rates_beyond_the_bank(grid, focal, backend):
    # The top rows turn at 250-300 deg/frame, beyond the bank's 100: their tuning is below
    # the normal range at some bank entries and above exp_floor at others (the native
    # backend's recurrence along the bank restarts from direct exponentials there).
    x, y = grid
    depth = 20 + 10 * torch.rand(4, 50, 50, generator=torch.Generator().manual_seed(3))
    omega = torch.deg2rad(torch.tensor([20.0, -36.0, 50.0, 6.0], dtype=torch.float64))
    fast = torch.deg2rad(torch.tensor([250.0, -280.0, 300.0, 260.0], dtype=torch.float64))
    flow = _moving_flow(x, y, focal, torch.full((4,), 1.5), depth.double(), omega)
    flow[..., :15, :] = _moving_flow(x, y, focal, torch.full((4,), 1.5), depth.double(), fast)[
        ..., :15, :
    ]
    model, plan = FlowPerception(x, y, focal), FlowPerception(x, y, focal).plan
    a = (flow[:, 1] * x - flow[:, 0] * y).reshape(4, -1, 1)
    e = -plan.yaw.scale * (a - (focal * y).reshape(1, -1, 1) * plan.yaw.bank) ** 2
    assert ((e < -708).any(-1) & (e > -600).any(-1)).any()  # the premise
    valid = torch.ones(4, 50, 50, dtype=torch.bool)
    got = model.distances(flow, valid, backend=backend)
    torch.testing.assert_close(got, model(flow, valid).distances, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("backend", ["reference", *TESTED])
def test_batched_equals_single_and_empty_batches(fig3, grid, focal, backend):
    x, y = grid
    d, f, v = _frames(fig3)
    stereo, flow = StereoPerception(x, y, focal), FlowPerception(x, y, focal)
    bs, bf = stereo.distances(d, v, backend=backend), flow.distances(f, v, backend=backend)
    for k in range(d.shape[0]):
        s = slice(k, k + 1)
        assert torch.equal(stereo.distances(d[s], v[s], backend=backend), bs[s])
        assert torch.equal(flow.distances(f[s], v[s], backend=backend), bf[s])
    assert stereo.distances(d[:0], v[:0], backend=backend).shape == (0, 3)
    assert flow.distances(f[:0], v[:0], backend=backend).shape == (0, 3)


def test_auto_picks_by_one_rule(fig3, grid, focal):
    d, _, _ = _frames(fig3)
    assert set(BACKENDS) == {"reference", "torch", "native"}
    assert resolve("auto", (d,), True) == "native"
    assert resolve("auto", (d,), False) == "torch"
    assert resolve("auto", (d.requires_grad_(),), True) == "reference"
    assert resolve("auto", (torch.zeros(1, device="meta"),), True) == "torch"
    with pytest.raises(ValueError, match=r"backend: unknown 'fast'; expected one of "
                       r"\['reference', 'torch', 'native', 'auto'\]"):  # fmt: skip
        resolve("fast", (d,), True)
    with pytest.raises(ValueError, match="computes no gradients"):
        resolve("torch", (d,), True)
    with pytest.raises(ValueError, match=r"'native' is not available \(no compiler\)"):
        resolve("native", (d.detach(),), False, "no compiler")
    x, y = grid
    g = fig3["disparity"][None].clone().requires_grad_()
    out = StereoPerception(x, y, focal).distances(g)  # auto: the reference, with gradients
    out.sum().backward()
    assert g.grad is not None and torch.isfinite(g.grad).all()


def test_modules_on_the_meta_device(grid, focal):
    """Shape inference: built from meta grids or moved there, nothing is read back."""
    x, y = grid
    for xx, yy in ((x, y), (x.to("meta"), y.to("meta"))):
        stereo = StereoPerception(xx, yy, focal).to("meta")
        out = stereo(torch.zeros(4, 50, 50, device="meta"))
        assert out.distances.shape == (4, 3) and out.distances.is_meta
        assert out.curves.shape == (4, 3, 99) and out.wall.shape == (4, 50, 50)
        flow = FlowPerception(xx, yy, focal, FlowParams(neighbors=2)).to("meta")
        res = flow(torch.zeros(2, 2, 50, 50, device="meta"))
        assert res.distances.shape == (2, 3) and res.vt_curve.shape == (2, 180)
        assert res.reciprocal_depth.is_meta
