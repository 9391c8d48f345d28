"""Gaussian tuning, banks and the read-out (layers.tuning, docs/model.md §3)."""

from __future__ import annotations

import math

import pytest
import torch

from layers import DTypeError, ShapeError
from layers.tuning import (
    GaussianReadout,
    GaussianTuning,
    TuningCurve,
    TuningReadout,
    bank_plan,
    exp_floor,
    exp_flush,
    gaussian,
    gaussian_readout,
    gaussian_tuning,
    linear_bank,
    log_bank,
    per_element_readout,
    signed_log_bank,
    signed_tuning_readout,
    tuning_curve,
    tuning_readout,
)


def full_readout(values, bank, sigma, neighbors=1, *, log_space=False):
    """The per-element read-out with every bank entry evaluated (no window)."""
    plan = bank_plan(bank.to(values.dtype), sigma, neighbors, log_space=log_space)
    return per_element_readout(values, plan._replace(window=None), log_space)


# --------------------------------------------------------------------------------------------
# banks


def test_log_bank_known_values():
    b = log_bank(1.0, 100.0, 99)
    assert b.shape == (99,) and b.dtype == torch.float64
    assert b[0].item() == pytest.approx(1.0) and b[-1].item() == pytest.approx(100.0)
    ratios = b[1:] / b[:-1]
    assert torch.allclose(ratios, torch.full_like(ratios, 100.0 ** (1 / 98)), rtol=1e-12)
    v = log_bank(1e-5, 1e2, 245)
    assert v[0].item() == pytest.approx(1e-5) and v[-1].item() == pytest.approx(1e2)


def test_signed_and_linear_banks_known_values():
    s = signed_log_bank(1e-2, 1e2, 90)
    assert s.shape == (180,)
    assert torch.equal(s[:90], -s[90:].flip(0))
    assert bool((s[:90] < 0).all()) and bool((s[90:] > 0).all())
    assert bool((s.diff() > 0).all())
    yaw = linear_bank(-100, 100, 101)
    assert yaw[65].item() == 30.0 and yaw[50].item() == 0.0


@pytest.mark.parametrize(
    "args", [(0.0, 1.0, 5), (-1.0, 1.0, 5), (2.0, 1.0, 5), (1.0, 2.0, 0), (1.0, math.inf, 3)]
)
def test_log_bank_exceptions(args):
    with pytest.raises(ValueError):
        log_bank(*args)


def test_bank_dtype_device_follow_arguments():
    b = log_bank(1, 100, 7, dtype=torch.float32, device="cpu")
    assert b.dtype == torch.float32 and b.device.type == "cpu"


# --------------------------------------------------------------------------------------------
# gaussian_tuning / tuning_curve


def test_gaussian_tuning_known_values():
    bank = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    r = gaussian_tuning(torch.tensor([2.0, 2.5], dtype=torch.float64), bank, 0.5)
    expected = torch.tensor(
        [[math.exp(-2.0), 1.0, math.exp(-2.0)], [math.exp(-4.5), math.exp(-0.5), math.exp(-0.5)]],
        dtype=torch.float64,
    )
    assert torch.allclose(r, expected, rtol=1e-12)
    lb = log_bank(1, 100, 3)  # 1, 10, 100
    r = gaussian_tuning(
        torch.tensor([10.0 * math.e**0.1], dtype=torch.float64), lb, 0.1, log_space=True
    )
    assert r[0, 1].item() == pytest.approx(math.exp(-0.5), rel=1e-9)


def test_gaussian_tuning_shapes_and_dtypes():
    bank = log_bank(1, 100, 9)
    for dtype in (torch.float32, torch.float64):
        r = gaussian_tuning(torch.rand(2, 3, 4, dtype=dtype) + 1, bank, 0.3, log_space=True)
        assert r.shape == (2, 3, 4, 9) and r.dtype == dtype


def test_gaussian_tuning_bad_values_give_zero_not_nan():
    v = torch.tensor([0.0, -1.0, math.inf, math.nan, 5.0], dtype=torch.float64, requires_grad=True)
    r = gaussian_tuning(v, log_bank(1, 100, 5), 0.2, log_space=True)
    assert torch.isfinite(r).all() and bool((r[:4] == 0).all()) and r[4].max() > 0
    r.sum().backward()
    assert torch.isfinite(v.grad).all()


def test_tuning_curve_is_masked_mean():
    bank = log_bank(1, 100, 11)
    v = torch.tensor([[3.0, 7.0, math.nan], [1.0, 1.0, 1.0]], dtype=torch.float64)
    m = torch.tensor([[True, True, False], [False, False, False]])
    c = tuning_curve(v, bank, 0.5, m, log_space=True)
    r = gaussian_tuning(v[0, :2], bank, 0.5, log_space=True)
    assert torch.allclose(c[0], r.mean(0), rtol=1e-12)
    assert bool((c[1] == 0).all())  # no sample: zero curve


def test_tuning_curve_batched_equals_single():
    torch.manual_seed(0)
    bank = log_bank(1, 100, 99)
    v = torch.rand(5, 3, 40, dtype=torch.float64) * 90 + 2
    m = torch.rand(5, 3, 40) > 0.3
    batched = tuning_curve(v, bank, 0.1, m, log_space=True)
    for i in range(5):
        assert torch.allclose(batched[i], tuning_curve(v[i], bank, 0.1, m[i], log_space=True))


def test_gradcheck_tuning_stage():
    torch.manual_seed(1)
    bank = log_bank(1, 100, 12)
    v = (torch.rand(2, 6, dtype=torch.float64) * 50 + 2).requires_grad_()
    m = torch.rand(2, 6) > 0.2
    assert torch.autograd.gradcheck(
        lambda t: gaussian_tuning(t, bank, 0.3, log_space=True), (v,), eps=1e-6, atol=1e-6
    )
    assert torch.autograd.gradcheck(
        lambda t: tuning_curve(t, bank, 0.3, m, log_space=True), (v,), eps=1e-6, atol=1e-6
    )
    lin = linear_bank(-1, 1, 9)
    w = (torch.rand(3, 5, dtype=torch.float64) * 2 - 1).requires_grad_()
    assert torch.autograd.gradcheck(lambda t: tuning_curve(t, lin, 0.4), (w,), eps=1e-6)


def test_exp_flush_and_floor():
    for dtype in (torch.float32, torch.float64):
        floor = exp_floor(dtype)
        assert math.exp(floor) < 1e-24 and math.exp(floor) * 1e-9 > torch.finfo(dtype).tiny
        e = torch.linspace(-2000, 0, 10001, dtype=dtype)
        got = exp_flush(e)
        keep = e > floor
        assert torch.equal(got[keep], torch.exp(e[keep]))  # exactly exp above the floor
        assert bool((got[~keep] == 0).all())  # exactly zero below it
        z = torch.linspace(-50, 50, 1001, dtype=dtype)
        g = gaussian(z.clone(), 0.5)
        assert torch.allclose(g, torch.exp(-0.5 * z * z).clamp(min=math.exp(floor)), rtol=1e-5)


# --------------------------------------------------------------------------------------------
# read-out


def test_tuning_readout_known_values(readout_ref):
    bank = torch.tensor([1.0, 2.0, 4.0, 8.0, 16.0], dtype=torch.float64)
    curve = torch.tensor([0.1, 0.5, 1.0, 0.25, 0.9], dtype=torch.float64)
    for k in (0, 1, 2):
        lin = tuning_readout(curve, bank, k)
        assert lin.value.item() == pytest.approx(readout_ref(curve, bank, k), rel=1e-12)
        assert lin.peak.item() == 1.0
        lg = tuning_readout(curve, bank, k, log_space=True)
        expected = math.exp(readout_ref(curve, [math.log(b) for b in bank], k))
        assert lg.value.item() == pytest.approx(expected, rel=1e-12)
    # the winner at the bank's end: the window is clipped
    end = tuning_readout(torch.tensor([0.0, 0.0, 0.0, 0.5, 1.0], dtype=torch.float64), bank)
    assert end.value.item() == pytest.approx((0.5 * 8 + 16) / 1.5)
    # ties go to the first maximum
    tie = tuning_readout(torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0], dtype=torch.float64), bank, 0)
    assert tie.value.item() == 1.0


def test_tuning_readout_symmetric_curve_reads_its_centre():
    bank = linear_bank(-100, 100, 101)
    curve = torch.exp(-((bank - 30.0) ** 2) / 50.0)
    assert tuning_readout(curve, bank).value.item() == pytest.approx(30.0, abs=1e-12)


def test_tuning_readout_empty_curve_fills():
    bank = log_bank(1, 100, 99)
    out = tuning_readout(torch.zeros(3, 99, dtype=torch.float64), bank, log_space=True)
    assert torch.equal(out.value, torch.full((3,), 100.0, dtype=torch.float64))
    assert torch.equal(out.peak, torch.zeros(3, dtype=torch.float64))
    assert tuning_readout(torch.zeros(99), bank, fill=7.0).value.item() == 7.0


def test_signed_readout_known_values(readout_ref):
    bank = signed_log_bank(0.01, 100, 90)
    logs = [math.log(abs(float(b))) for b in bank]
    sign = [bool(b > 0) for b in bank]
    torch.manual_seed(2)
    for winner in (0, 40, 89, 90, 130, 179):
        curve = torch.rand(180, dtype=torch.float64) * 0.5
        curve[winner] = 1.0
        out = signed_tuning_readout(curve, bank)
        same = [s == sign[winner] for s in sign]
        expected = math.exp(readout_ref(curve, logs, 1, same)) * (1 if sign[winner] else -1)
        assert out.value.item() == pytest.approx(expected, rel=1e-12)
    # at the sign boundary the other sign's neighbour is ignored
    curve = torch.zeros(180, dtype=torch.float64)
    curve[89], curve[90] = 1.0, 0.9
    assert signed_tuning_readout(curve, bank).value.item() == pytest.approx(-0.01, rel=1e-9)
    assert signed_tuning_readout(torch.zeros(180), bank).value.item() == 0.0


def test_readout_gradcheck_in_curve():
    bank = log_bank(1, 100, 9)
    curve = torch.tensor([[0.1, 0.3, 0.9, 0.5, 0.2, 0.1, 0.0, 0.0, 0.0]], dtype=torch.float64)
    curve.requires_grad_()
    assert torch.autograd.gradcheck(
        lambda c: tuning_readout(c, bank, log_space=True).value, (curve,), eps=1e-7
    )


@pytest.mark.parametrize("neighbors", [0, 1, 2])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gaussian_readout_fast_equals_full(neighbors, dtype):
    gen = torch.Generator().manual_seed(3)
    bank = log_bank(1e-5, 1e2, 245, dtype=dtype)
    # log-uniform over and beyond the bank, plus exact zeros, bank values and infinities
    v = torch.exp(torch.empty(20000, dtype=torch.float64).uniform_(-16, 8, generator=gen))
    v = torch.cat([v, torch.tensor([0.0, 1e-30, 1e30, math.inf]), bank.double()]).to(dtype)
    fast = gaussian_readout(v, bank, 1.0, neighbors, log_space=True)
    full = full_readout(v, bank, 1.0, neighbors, log_space=True)
    assert torch.isfinite(fast).all()
    assert torch.allclose(fast, full, rtol=1e-5, atol=0)
    # and the full path is the generic read-out of the per-element curve
    some = v[:50].double()
    ref = tuning_readout(
        gaussian_tuning(some, bank.double(), 1.0, log_space=True),
        bank.double(),
        neighbors,
        log_space=True,
    )
    assert torch.allclose(full[:50].double(), ref.value, rtol=1e-5)


def test_gaussian_readout_linear_bank_and_narrow_width():
    gen = torch.Generator().manual_seed(4)
    bank = linear_bank(-3, 3, 61)
    v = torch.empty(5000, dtype=torch.float64).uniform_(-4, 4, generator=gen)
    for sigma in (0.05, 0.3):
        fast = gaussian_readout(v, bank, sigma)
        full = full_readout(v, bank, sigma)
        assert torch.allclose(fast, full, rtol=1e-9, atol=1e-12)


def test_gaussian_readout_closed_form(single_readout):
    bank = log_bank(1e-5, 1e2, 245)
    for value in (0.3, 0.7331, 12.5):
        got = gaussian_readout(
            torch.tensor([value], dtype=torch.float64), bank, 1.0, log_space=True
        )
        assert got.item() == pytest.approx(single_readout(value, bank, 1.0), rel=1e-12)


def test_gaussian_readout_non_uniform_bank_is_evaluated_in_full():
    bank = torch.tensor([1.0, 2.0, 5.0, 6.0, 9.0, 20.0], dtype=torch.float64)
    v = torch.tensor([0.5, 3.0, 5.6, 7.7, 14.0, 30.0], dtype=torch.float64)
    ref = tuning_readout(gaussian_tuning(v, bank, 2.0), bank, 1).value
    assert torch.allclose(gaussian_readout(v, bank, 2.0), ref, rtol=1e-12)


# --------------------------------------------------------------------------------------------
# modules


def test_modules_equal_functions():
    torch.manual_seed(5)
    bank = log_bank(1, 100, 99)
    v = torch.rand(4, 3, 30, dtype=torch.float64) * 80 + 1
    m = torch.rand(4, 3, 30) > 0.5
    assert torch.equal(
        GaussianTuning(bank, 0.1, log_space=True)(v), gaussian_tuning(v, bank, 0.1, log_space=True)
    )
    curve = tuning_curve(v, bank, 0.1, m, log_space=True)
    assert torch.equal(TuningCurve(bank, 0.1, log_space=True)(v, m), curve)
    a = TuningReadout(bank, 1, log_space=True)(curve)
    b = tuning_readout(curve, bank, 1, log_space=True)
    assert torch.equal(a.value, b.value) and torch.equal(a.peak, b.peak)
    sb = signed_log_bank(0.01, 100, 90)
    sc = torch.rand(4, 180, dtype=torch.float64)
    assert torch.equal(
        TuningReadout(sb, signed=True)(sc).value, signed_tuning_readout(sc, sb).value
    )
    vb = log_bank(1e-5, 1e2, 245)
    assert torch.equal(
        GaussianReadout(vb, 1.0, log_space=True)(v), gaussian_readout(v, vb, 1.0, log_space=True)
    )


def test_modules_hold_buffers_not_parameters_and_follow_input_dtype():
    mod = TuningCurve(log_bank(1, 100, 99), 0.1, log_space=True)
    assert list(mod.parameters()) == []
    assert {n for n, _ in mod.named_buffers()} == {"bank", "sigma"}
    out = mod(torch.full((2, 5), 20.0, dtype=torch.float32))
    assert out.dtype == torch.float32
    assert mod(torch.full((2, 5), 20.0, dtype=torch.float64)).dtype == torch.float64


# --------------------------------------------------------------------------------------------
# exceptions


def test_exceptions_name_the_argument():
    bank = log_bank(1, 100, 9)
    with pytest.raises(DTypeError, match="values"):
        gaussian_tuning(torch.ones(3, dtype=torch.int64), bank, 0.1)
    with pytest.raises(TypeError, match="values"):
        gaussian_tuning([1.0, 2.0], bank, 0.1)  # type: ignore[arg-type]
    with pytest.raises(ShapeError, match=r"bank: expected shape \(K,\)"):
        gaussian_tuning(torch.ones(3), bank.view(3, 3), 0.1)
    with pytest.raises(ValueError, match="sigma"):
        gaussian_tuning(torch.ones(3), bank, -1.0)
    with pytest.raises(DTypeError, match=r"mask: expected dtype torch\.bool"):
        tuning_curve(torch.ones(2, 3), bank, 0.1, torch.ones(2, 3))
    with pytest.raises(ShapeError, match=r"mask: expected shape .*\(2, 3\).*got \(2, 4\)"):
        tuning_curve(torch.ones(2, 3), bank, 0.1, torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(ShapeError, match=r"curve: expected shape \(\*, K\) = \(\*, 9\)"):
        tuning_readout(torch.ones(2, 8), bank)
    with pytest.raises(ValueError, match="neighbors"):
        tuning_readout(torch.ones(9), bank, -1)
    with pytest.raises(ValueError, match="positive bank"):
        tuning_readout(torch.ones(3), torch.tensor([-1.0, 0.0, 1.0]), log_space=True)
    with pytest.raises(ValueError, match="must not contain 0"):
        signed_tuning_readout(torch.ones(3), torch.tensor([-1.0, 0.0, 1.0]))
