"""The fast evaluations of the flow stages equal the full (direct) evaluation.

:func:`layers.flow.yaw_rate_curve` forms the exponents of eq. 9 as one matrix product per
frame (the square expanded); here it is checked against the direct
``mean_p exp(-(a_p - f y_p omega_k)^2 / (2 s^2))`` on analytic and noisy flows, with and
without invalid pixels, to 1e-9 relative on every curve entry (and identical zeros).
"""

from __future__ import annotations

import math

import torch

from layers import FlowParams
from layers.flow import rotational_flow, yaw_rate, yaw_rate_curve
from layers.tuning import bank_plan, drop_floor, exp_floor, linear_bank, per_element_readout

F64 = torch.float64


def _grid(n: int = 24):
    c = (torch.arange(n, dtype=F64) + 0.5) / n - 0.5
    y, x = torch.meshgrid(c, c, indexing="ij")
    return x, y


def _direct(flow, x, y, f, bank, s, valid):
    ok = torch.isfinite(flow).all(1) & valid
    fl = torch.where(ok.unsqueeze(1), flow, 0.0)
    a = (fl[:, 1] * x - fl[:, 0] * y).reshape(flow.shape[0], -1, 1)
    r = -((a - (f * y).reshape(1, -1, 1) * bank) ** 2) / (2 * s * s)
    g = torch.exp(r.clamp(min=exp_floor(F64)))
    w = ok.reshape(flow.shape[0], -1, 1).to(F64)
    return drop_floor((g * w).sum(1) / w.sum(1).clamp(min=1))


def test_yaw_curve_equals_direct_evaluation() -> None:
    gen = torch.Generator().manual_seed(0)
    x, y = _grid()
    f = 0.182
    bank = torch.deg2rad(linear_bank(-100.0, 100.0, 101))
    b = 12  # the default yaw bank
    omega = torch.deg2rad(torch.rand(b, generator=gen, dtype=F64) * 160 - 80)
    depth = 5 + 100 * torch.rand(b, 24, 24, generator=gen, dtype=F64)
    v = torch.rand(b, 1, 1, generator=gen, dtype=F64) * 3
    flow = (v / depth).unsqueeze(1) * torch.stack([x, y]) + rotational_flow(x, y, f, omega)
    flow[6:] += 0.02 * torch.randn(6, 2, 24, 24, generator=gen, dtype=F64)  # not eq. 3 flow
    flow[9] *= 40.0  # large flows: far-off residuals
    valid = torch.rand(b, 24, 24, generator=gen) > 0.2
    valid[3] = False  # no valid pixel: a zero curve
    for s in (0.01, 0.003, 0.1):
        fast = yaw_rate_curve(flow, x, y, f, FlowParams(sigma_yaw_deg=math.degrees(s)),
                              valid=valid)  # fmt: skip
        ref = _direct(flow, x, y, f, bank, s, valid)
        assert torch.equal(fast == 0, ref == 0)
        nz = ref > 0
        assert torch.allclose(fast[nz], ref[nz], rtol=1e-9, atol=0)
    est = yaw_rate(flow, x, y, f, valid=valid)
    good = est.confidence > 0
    assert torch.allclose(est.omega[good][:6], omega[good][:6], atol=math.radians(1.0))


def test_yaw_curve_frames_do_not_depend_on_the_batch() -> None:
    gen = torch.Generator().manual_seed(1)
    x, y = _grid(16)
    flow = 0.05 * torch.randn(5, 2, 16, 16, generator=gen, dtype=F64)
    batch = yaw_rate_curve(flow, x, y, 0.18)
    for k in range(5):
        assert torch.equal(yaw_rate_curve(flow[k : k + 1], x, y, 0.18)[0], batch[k])


def test_windowed_readout_planes_equal_the_full_evaluation() -> None:
    """gaussian_readout's neighbors=1 window (by planes) against the whole bank."""
    from layers.tuning import gaussian_readout, log_bank

    gen = torch.Generator().manual_seed(2)
    bank = log_bank(1e-5, 1e2, 245)
    g = torch.log(bank)
    mids = torch.exp(0.5 * (g[1:] + g[:-1]))  # halfway between entries: near-ties
    values = torch.cat(
        [
            torch.exp(torch.rand(4000, generator=gen, dtype=F64) * 30 - 18),
            bank,
            mids,
            torch.tensor([0.0, 1e-300, 1e300, float("inf")], dtype=F64),
        ]
    ).reshape(-1, 1)
    for sigma in (1.0, 0.05, 7.0):
        fast = gaussian_readout(values, bank, sigma, 1, log_space=True)
        full = per_element_readout(
            values, bank_plan(bank, sigma, 1, log_space=True)._replace(window=None), True
        )
        assert torch.allclose(fast, full, rtol=1e-12, atol=0)
    lin = linear_bank(-3.0, 3.0, 61)
    x = torch.rand(3000, generator=gen, dtype=F64) * 10 - 5
    fast = gaussian_readout(x, lin, 0.2, 1)
    full = per_element_readout(
        x, bank_plan(lin, 0.2, 1, log_space=False)._replace(window=None), False
    )
    assert torch.allclose(fast, full, rtol=1e-12, atol=1e-15)


def test_pipelines_in_chunks_equal_one_batch(monkeypatch) -> None:
    """Large batches run in chunks of frames: every output is the same, bit for bit."""
    import layers.perception as P

    gen = torch.Generator().manual_seed(3)
    x, y = _grid(20)
    f = 0.182
    n = 2 * P.CHUNK_FRAMES + 5
    depth = torch.where(
        y > 0.05,
        f * 10 / y.clamp(min=1e-3),
        20 + 30 * torch.rand(n, 20, 20, generator=gen, dtype=F64),
    )
    valid = torch.rand(n, 20, 20, generator=gen) > 0.05
    omega = torch.deg2rad(torch.rand(n, generator=gen, dtype=F64) * 60 - 30)
    flow = (2.0 / depth).unsqueeze(1) * torch.stack([x, y]) + rotational_flow(x, y, f, omega)
    stereo = P.StereoPerception(x, y, f)
    flows = P.FlowPerception(x, y, f)
    chunked = (stereo(f * 10 / depth, valid), flows(flow, valid))
    monkeypatch.setattr(P, "CHUNK_FRAMES", 10 * n)
    whole = (stereo(f * 10 / depth, valid), flows(flow, valid))
    for a, b in zip(chunked, whole, strict=True):
        assert type(a) is type(b)
        for name, u, v in zip(a._fields, a, b, strict=True):
            assert torch.equal(u, v), name
