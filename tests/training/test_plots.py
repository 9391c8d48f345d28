"""Tests of the learning plots (``training.plots``)."""

from __future__ import annotations

import matplotlib.pyplot as plt

from torchnav.scene import get_scene
from training.plots import fig4


def _rows(top_cm: float, seeds: int = 2, epochs: int = 30) -> list[dict]:
    """Path lengths rising linearly to ``top_cm`` over the epochs, one row per seed and epoch."""
    return [
        {"seed": s, "epoch": e, "path_length_cm": top_cm * (e + 1) / epochs * (1 + 0.1 * s)}
        for s in range(seeds)
        for e in range(epochs)
    ]


def test_fig4_panels_of_a_row_share_y_limits():
    """One scene's sensor panels compare at a glance: the same y-limits across the row
    (here the curves reach 8, 3 and 0.5 m), while another row keeps its own."""
    results = {
        ("simple", "gt"): _rows(800.0),
        ("simple", "stereo"): _rows(300.0),
        ("simple", "flow"): _rows(50.0),
        ("complex", "gt"): _rows(200.0),
        ("complex", "stereo"): _rows(100.0),
    }
    fig = fig4(results, {name: get_scene(name) for name in ("simple", "complex")})
    axes = [ax for ax in fig.axes if ax.get_visible()]
    panels = {ax.get_title()[4:]: ax for ax in axes if ", " in ax.get_title()}
    simple = [panels[f"simple, {s}"] for s in ("ground truth", "stereo", "optic flow")]
    complex_ = [panels[f"complex, {s}"] for s in ("ground truth", "stereo")]
    for row in (simple, complex_):
        (limits,) = {ax.get_ylim() for ax in row}  # one pair of limits per row
        for ax in row:  # every curve and band still fits
            assert limits[0] <= ax.dataLim.y0 and ax.dataLim.y1 <= limits[1], ax.get_title()
    assert simple[0].get_ylim()[1] > 2 * complex_[0].get_ylim()[1]  # rows keep their own
    plt.close(fig)


def test_fig4_labels_more_panels_than_the_alphabet_has_letters():
    """Two rooms of 14 runs each: 30 panels, labelled a to z and then aa to ad."""
    results = {
        (sc, f"run {k}"): _rows(100.0 + k) for sc in ("simple", "complex") for k in range(14)
    }
    fig = fig4(results, {name: get_scene(name) for name in ("simple", "complex")})
    labels = [ax.get_title().split(")")[0] + ")" for ax in fig.axes if ax.get_title()]
    assert labels[:2] == ["(a)", "(b)"] and labels[-1] == "(ad)" and len(set(labels)) == 30
    plt.close(fig)
