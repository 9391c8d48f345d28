"""layers.reliability (eqs. R1–R5): known values, independent evidence (numpy's variance,
the spread of repeated noisy read-outs, the uniform rounding error), and every backend's
variances against the reference pipeline's."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from layers import FlowPerception, StereoPerception, native
from layers.reliability import (
    bank_resolution,
    log_spread,
    reading_variance,
    resolution,
    resolution_variance,
    robust_spread,
    scale_variance,
)

F64 = torch.float64
TESTED = [b for b in ("torch", "native") if b != "native" or native.available()]


def test_log_spread_is_numpys_unbiased_variance():
    g = torch.Generator().manual_seed(1)
    u = torch.randn(5, 40, generator=g, dtype=F64)
    ok = torch.rand(5, 40, generator=g) < 0.6
    ok[3] = False
    ok[4] = False
    ok[4, 7] = True
    var, n = log_spread(u, ok)
    for k in range(3):
        assert float(var[k]) == pytest.approx(np.var(u[k][ok[k]].numpy(), ddof=1), rel=1e-12)
    assert n.tolist()[3:] == [0.0, 1.0] and var.tolist()[3:] == [0.0, 0.0]


def test_robust_spread_ignores_an_outlier_and_is_gaussian_consistent():
    u = torch.tensor([[0.0, 1.0, 2.0, 40.0]], dtype=F64)
    var, n = robust_spread(u, torch.ones_like(u, dtype=torch.bool))
    assert float(var) == pytest.approx(1.4826**2 * 4 / 3) and float(n) == 4
    g = torch.Generator().manual_seed(3)
    big = 0.3 * torch.randn(1, 20_000, generator=g, dtype=F64)
    var, _ = robust_spread(big, torch.ones_like(big, dtype=torch.bool))
    assert float(var) == pytest.approx(0.09, rel=0.03)


def test_reading_variance_pools_over_the_frame():
    r = torch.tensor([[[1.0, math.e, math.e**2], [5.0, 0.0, math.inf], [3.0, 4.0, 5.0]]], dtype=F64)
    m = torch.tensor([[[True, True, True], [True, True, True], [False, False, False]]])
    v = reading_variance(r, m)[0]
    # direction 0: MAD 1 of three samples, and the pool (itself) as a third degree of
    # freedom; 1: one finite positive sample, the pool alone; 2: none (the pool, unread)
    s2 = 1.4826**2 * 3 / 2
    assert v.tolist() == pytest.approx([s2 / 3, s2, s2])


def test_reading_variance_predicts_the_spread_of_noisy_means():
    """Gaussian log-range noise of sd 0.2 on n = 25 samples: the mean's variance 0.04 / 25,
    against the spread of 2 000 repeated means (independent evidence)."""
    g = torch.Generator().manual_seed(4)
    u = math.log(30.0) + 0.2 * torch.randn(2000, 1, 25, generator=g, dtype=F64)
    v = reading_variance(torch.exp(u), torch.ones_like(u, dtype=torch.bool))
    spread = float(u.mean(-1).var())
    assert float(v.mean()) == pytest.approx(0.04 / 25, rel=0.08)
    assert float(v.mean()) == pytest.approx(spread, rel=0.08)


def test_resolution_finds_the_lattice_of_rounded_values():
    g = torch.Generator().manual_seed(2)
    x = torch.rand(3, 200, generator=g, dtype=F64) * 10
    q = torch.round(x / 0.25) * 0.25
    ok = torch.ones_like(q, dtype=torch.bool)
    delta = resolution(torch.cat([q[:2], x[2:]]), ok)
    assert delta[:2].tolist() == pytest.approx([0.25, 0.25])
    assert 0 < float(delta[2]) < 0.01  # continuous values: as fine as their spacing
    assert resolution(torch.ones(1, 5, dtype=F64), ok[:1, :5]).tolist() == [0.0]


def test_resolution_variance_is_the_uniform_rounding_error():
    """Disparity ``d = f b / R`` rounded to steps ``delta``: the log range's variance
    against a Monte-Carlo of the rounding error."""
    fb, r, delta = 1.8, 25.0, 0.01
    d = fb / r + delta * (torch.rand(200_000, generator=torch.Generator().manual_seed(0),
                                     dtype=F64) - 0.5)  # fmt: skip
    mc = float(torch.log(fb / d).var())
    one, half = torch.ones(1, dtype=F64), torch.full((1,), 0.5, dtype=F64)
    v = resolution_variance(torch.tensor([delta], dtype=F64), torch.tensor([[r]], dtype=F64),
                            fb, one, 0 * one)  # fmt: skip
    assert float(v) == pytest.approx(mc, rel=0.02)
    # halfway between two columns rounded independently: half the variance
    g = torch.Generator().manual_seed(1)
    e = delta * (torch.rand(2, 200_000, generator=g, dtype=F64) - 0.5)
    mc = float(torch.log(fb / (fb / r + e.mean(0))).var())
    v = resolution_variance(torch.tensor([delta], dtype=F64), torch.tensor([[r]], dtype=F64),
                            fb, one, half)  # fmt: skip
    assert float(v) == pytest.approx(mc, rel=0.02)


def test_scale_variance_known_values():
    vt = torch.tensor([2.2, 2.0, 0.0, -2.0], dtype=F64)
    known = torch.tensor([2.0, 2.0, 2.0, 2.0], dtype=F64)
    assert scale_variance(vt, known).tolist() == pytest.approx([math.log(1.1) ** 2, 0, 0, 0])
    assert scale_variance(vt, None).tolist() == [0.0] * 4


def _noisy(fig3, sigma, step=0.0):
    g = torch.Generator().manual_seed(5)
    d = fig3["disparity"][None].repeat(3, 1, 1) + sigma * torch.randn(3, 50, 50, generator=g,
                                                                       dtype=F64)  # fmt: skip
    if step:
        d = torch.round(d / step) * step
    f = fig3["flow"][None].repeat(3, 1, 1, 1) + sigma * torch.randn(3, 2, 50, 50, generator=g,
                                                                     dtype=F64)  # fmt: skip
    return d, f, fig3["valid"][None].expand(3, 50, 50)


@pytest.mark.parametrize("backend", TESTED)
@pytest.mark.parametrize("noise", [(0.0, 0.0), (0.002, 0.0), (0.0, 0.004)])
def test_backends_measure_the_reference_variances(fig3, grid, focal, backend, noise):
    x, y = grid
    d, f, v = _noisy(fig3, *noise)
    stereo, flow = StereoPerception(x, y, focal), FlowPerception(x, y, focal)
    ref = stereo(d, v).variance
    got = stereo.distances(d, v, backend=backend, confidence=True, variance=True)[2]
    torch.testing.assert_close(got, ref, rtol=1e-9, atol=1e-15)
    known = torch.tensor([-5.2, -5.0, -5.4], dtype=F64)  # fig3: v 0, omega 30 deg: vt -5.24
    ref = flow(f, v, known_speed=known).variance
    got = flow.distances(f, v, backend=backend, variance=True, known_speed=known)[1]
    torch.testing.assert_close(got, ref, rtol=1e-9, atol=1e-15)


def test_variances_grow_with_the_noise_and_see_the_steps(fig3, grid, focal):
    """Slight noise (continuous values) against ten times more, and against the same
    rounded to steps of 0.01 (disparities 0.1-0.5 image cm)."""
    x, y = grid
    stereo, flow = StereoPerception(x, y, focal), FlowPerception(x, y, focal)
    slight, noisy, stepped = (_noisy(fig3, s, q) for s, q in ((5e-4, 0), (5e-3, 0), (5e-4, 0.01)))
    floor = bank_resolution(stereo.plan.distance)  # the bank's h^2 / 12, in every variance
    vs = [stereo(d, v).variance - floor for d, _, v in (slight, noisy, stepped)]
    assert bool((vs[0] > 0).all())
    assert bool((vs[1] > 3 * vs[0]).all()) and bool((vs[2] > 3 * vs[0]).all())
    floor = bank_resolution(flow.plan.distance) + bank_resolution(flow.plan.speed.mags)
    vf = [flow(f, v).variance - floor for _, f, v in (slight, noisy)]
    assert bool((vf[1] > vf[0]).all()) and float(vf[1].sum()) > 3 * float(vf[0].sum())
