"""Shared inputs of the layers tests: the Table 1 camera grid and the Fig. 3 reference.

``data/fig3_reference.{npz,json}`` hold an independent implementation's arrays and
estimates for the ``fig3`` scene at 50 x 50 (``docs/model.md`` §7): the layers are tested
on them without the simulator.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

DATA = Path(__file__).parent / "data"

#: Table 1 pinhole: 140 deg field of view on a 1 cm image plane.
F = 0.5 / math.tan(math.radians(70.0))
#: Ground-truth ranges of the Fig. 3 pose (docs/model.md §2), beta = (+60, 0, -60) deg.
FIG3_TRUTH = (20.0, 20.0 / math.sqrt(3.0), 20.0 / math.sqrt(3.0))


def make_grid(n: int = 50, dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """Cell-centre image grid of docs/model.md §1: ``x`` along columns, ``y`` down the rows."""
    c = -0.5 + (torch.arange(n, dtype=dtype) + 0.5) / n
    y, x = torch.meshgrid(c, c, indexing="ij")
    return x, y


@pytest.fixture(scope="session")
def fig3() -> dict:
    """The Fig. 3 reference arrays as float64 / bool tensors with a batch dim, plus the JSON."""
    arrays = np.load(DATA / "fig3_reference.npz")
    out: dict = {}
    for key in arrays.files:
        t = torch.from_numpy(np.array(arrays[key]))
        out[key] = t
    out["json"] = json.loads((DATA / "fig3_reference.json").read_text())
    return out


@pytest.fixture(scope="session")
def grid() -> tuple[torch.Tensor, torch.Tensor]:
    return make_grid()


@pytest.fixture(scope="session")
def focal() -> float:
    return F


@pytest.fixture(scope="session")
def fig3_truth() -> tuple[float, float, float]:
    return FIG3_TRUTH


@pytest.fixture(scope="session")
def grid_of():
    """``grid_of(n, dtype)``: the cell-centre grid of an ``n x n`` image."""
    return make_grid


def reference_readout(curve, coords, neighbors: int = 1, allowed=None) -> float:
    """Plain-Python read-out (docs/model.md §3): first argmax, then the response-weighted mean of
    ``coords`` over the winner and its ``neighbors`` on each side (clipped; optionally only
    where ``allowed[j]``). An independent check of layers.tuning, written from the spec."""
    curve = [float(c) for c in curve]
    coords = [float(c) for c in coords]
    best = max(range(len(curve)), key=lambda j: (curve[j], -j))
    num = den = 0.0
    for j in range(best - neighbors, best + neighbors + 1):
        if 0 <= j < len(curve) and (allowed is None or allowed[j]):
            num += curve[j] * coords[j]
            den += curve[j]
    return num / den


@pytest.fixture(scope="session")
def readout_ref():
    return reference_readout


def single_value_readout(value: float, bank, sigma: float, neighbors: int = 1) -> float:
    """Closed form: the log-space read-out of one sample ``value`` on a positive ``bank``."""
    logs = [math.log(float(b)) for b in bank]
    u = math.log(value)
    curve = [math.exp(-((u - g) ** 2) / (2 * sigma**2)) for g in logs]
    return math.exp(reference_readout(curve, logs, neighbors))


@pytest.fixture(scope="session")
def single_readout():
    return single_value_readout
