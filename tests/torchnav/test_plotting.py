"""Tests of the pictures (``torchnav.plotting``): what a reader needs to read them is drawn
(titles with fields and units, the sky's colour, the arrows' scale, the rays' names), and
nothing hides anything else (legends over the room, tick labels over each other, one
tuning curve under another)."""

from __future__ import annotations

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_rgba
from matplotlib.quiver import QuiverKey
from matplotlib.transforms import Bbox

from torchnav import plotting
from torchnav.scene import FIG3_MOTION, FIG3_POSE, get_scene, scene_from_walls
from torchnav.sensors import render_signals

matplotlib.use("Agg")


def _overlaps(boxes: list[Bbox]) -> list[tuple[int, int]]:
    return [
        (i, j)
        for i in range(len(boxes))
        for j in range(i + 1, len(boxes))
        if boxes[i].overlaps(boxes[j])
    ]


def _figure3_axes() -> tuple[plt.Figure, plt.Axes]:
    """An axes of the size it has in ``figure3.png`` (18 x 12 in, 3 x 4 panels)."""
    fig, axes = plt.subplots(3, 4, figsize=(18, 12))
    return fig, axes[2, 1]


def test_speed_tuning_tick_labels_do_not_overlap():
    """Panel (j): the symmetric-log axis of eq. 11's speed bank."""
    fig, ax = _figure3_axes()
    mags = np.exp(np.linspace(np.log(1e-2), np.log(1e2), 40))
    bank = np.concatenate([-mags[::-1], mags])
    curve = np.exp(-0.5 * ((bank + 5.0) / 0.3) ** 2)
    plotting._curves(ax, bank, curve[None], [-5.0], "(j)", "vt (cm/frame)", [], log="symlog")
    fig.tight_layout()
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    labels = [t for t in ax.get_xticklabels() if t.get_visible() and t.get_text()]
    assert len(labels) >= 5  # the axis is still labelled
    lo, hi = ax.get_xlim()
    boxes = [
        t.get_window_extent(renderer)
        for t, x in zip(labels, ax.get_xticks(), strict=True)
        if lo <= x <= hi
    ]
    assert _overlaps(boxes) == [], [t.get_text() for t in labels]
    plt.close(fig)


def test_coinciding_tuning_curves_are_told_apart():
    """Panels (e), (k): at the Fig. 3 pose d2 = d3, so their curves nearly coincide; the
    later one is dashed and its legend entry says which curve it is close to, and how
    close (not that they are equal)."""
    fig, ax = _figure3_axes()
    bank = np.linspace(1.0, 100.0, 99)
    d1 = np.exp(-0.5 * ((bank - 20.0) / 2.0) ** 2)
    d2 = np.exp(-0.5 * ((bank - 11.5) / 2.0) ** 2)
    names = ["d1 (+60)", "d2 (0)", "d3 (-60)"]
    plotting._curves(ax, bank, np.stack([d1, d2, d2 + 1e-3]), None, "(e)", "cm", names)
    lines = ax.get_lines()
    assert [ln.get_linestyle() for ln in lines[:2]] == ["-", "-"]
    assert lines[2].get_linestyle() != "-"  # dashed over the curve it equals
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts[:2] == names[:2] and texts[2] == "d3 (-60), dashed: within 0.001 of d2"
    plt.close(fig)


@pytest.fixture(scope="module")
def fig3():
    """Fig. 3's signals and panels (rendered once)."""
    signals = plotting.fig3_signals()
    return signals, dict(plotting.fig3_panels(signals))


def _drawn(panels, name):
    fig, ax = _figure3_axes()
    panels[name](ax)
    return fig, ax


def test_figure3_colourbars_name_their_units(fig3):
    _, panels = fig3
    for name, label in [("b_depth", "Z (cm)"), ("c_disparity", "disparity (cm)"),
                        ("h_reciprocal_depth", "|V| (1/frame)")]:  # fmt: skip
        fig, ax = _drawn(panels, name)
        (bar,) = [a for a in fig.axes if a is not ax and a.get_ylabel()]
        assert bar.get_ylabel() == label
        plt.close(fig)


def test_figure3_flow_legend_states_what_is_drawn(fig3):
    """Panel (k): flow reads d2 and d3 apart (10.99 and 11.51 cm); the legend says the
    dashed d3 curve is close to d2's, not that the two are equal."""
    signals, panels = fig3
    d2, d3 = signals["flow"].distances[0, 1:].tolist()
    assert abs(d2 - d3) > 0.1
    fig, ax = _drawn(panels, "k_flow_distance_tuning")
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert not any("=" in t for t in texts), texts
    assert texts[2].startswith("d3 (-60), dashed: within 0.0") and texts[2].endswith(" of d2")
    plt.close(fig)


def test_top_view_legend_leaves_the_room_free_and_rays_are_named():
    """Panel (a): the legend covers no part of the room, and the rays say d1, d2, d3."""
    scene = get_scene("fig3")
    fig, ax = _figure3_axes()
    gt = [20.0, 11.547, 11.547]
    est = {"stereo": [20.2, 11.5, 11.5], "flow": [19.3, 11.0, 11.5]}
    plotting._top_view(ax, scene, FIG3_POSE, (60.0, 0.0, -60.0), gt, est)
    fig.tight_layout()
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    xmin, zmin, xmax, zmax = scene.bounds
    room = Bbox(ax.transData.transform([(xmin, zmin), (xmax, zmax)]))
    legend = ax.get_legend().get_window_extent(renderer)
    assert not legend.overlaps(room)
    names = {t.get_text().split()[0] for t in ax.texts}
    assert {"d1", "d2", "d3"} <= names
    plt.close(fig)


def test_signals_title_names_fields_and_units():
    title = plotting.signals_title("fig3", (10.0, 5.0, 30.0), (2.0, -10.0))
    for part in ("fig3", "x = 10 cm", "z = 5 cm", "heading = 30 deg", "v = 2 cm/frame",
                 "omega = -10 deg/frame"):  # fmt: skip
        assert part in title, part


def test_signals_figure_explains_sky_and_arrow_scale():
    """Walls lower than the camera leave sky in the upper image: it is drawn in one stated
    colour in every panel (not left blank), and the flow panel carries a scale key."""
    low = scene_from_walls([[-30, -15, 30, -15], [30, -15, 30, 15], [30, 15, -30, 15],
                            [-30, 15, -30, -15]], wall_height=5.0)  # fmt: skip
    arrays = render_signals(low, (0.0, 0.0, 0.0), (2.0, 10.0))
    assert not arrays["valid"].all()
    fig = plotting.signals_figure(arrays, "t")
    depth_ax, disp_ax, flow_ax = fig.axes[:3]  # then the two colour bars
    for ax in (depth_ax, disp_ax):
        (image,) = ax.get_images()
        assert image.get_cmap().get_bad() == pytest.approx(to_rgba(plotting.SKY))
    flow_images = flow_ax.get_images()
    assert flow_images and flow_images[0].get_cmap()(0) == pytest.approx(to_rgba(plotting.SKY))
    keys = [a for a in flow_ax.get_children() if isinstance(a, QuiverKey)]
    assert len(keys) == 1 and keys[0].text.get_text().endswith("cm/frame")
    notes = " ".join(t.get_text() for t in fig.texts)
    assert "sky" in notes and "invalid" in notes and "scale" in notes
    plt.close(fig)


def test_quiver_of_a_still_scene_has_no_key():
    arrays = render_signals(get_scene("fig3"), FIG3_POSE, (0.0, 0.0))
    fig, ax = plt.subplots()
    plotting.quiver(ax, arrays["flow"], arrays["valid"].astype(bool))
    assert not [a for a in ax.get_children() if isinstance(a, QuiverKey)]
    plt.close(fig)
    assert FIG3_MOTION != (0.0, 0.0)
