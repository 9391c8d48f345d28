"""Pictures of the simulator's signals and of the paper's Fig. 3 (matplotlib, Agg backend)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure

from torchnav.io import atomic_write_many, check_output_path

__all__ = [
    "FIG3_PANELS", "SKY", "fig3_panels", "fig3_signals", "figure3", "image_panel", "png_bytes",
    "quiver", "signals_figure", "signals_title"
]  # fmt: skip

#: The panels of :func:`figure3`, one file ``fig3_<name>.png`` each.
FIG3_PANELS: tuple[str, ...] = (
    "a_top_view",
    "b_depth",
    "c_disparity",
    "d_stereo_segmentation",
    "e_stereo_tuning",
    "f_flow",
    "g_yaw_tuning",
    "h_reciprocal_depth",
    "i_flow_segmentation",
    "j_speed_tuning",
    "k_flow_distance_tuning",
)


#: Colour of invalid pixels: no surface within the camera's range ("sky").
SKY = "#cfcfcf"
_SKY_NOTE = "Grey: no surface within range ('sky', invalid pixels)"


def image_panel(
    ax: Any,
    values: np.ndarray,
    valid: np.ndarray,
    title: str,
    cmap: str = "viridis",
    label: str = "",
) -> None:
    """Draw ``values`` (``(H, W)``) on ``ax`` as an image over the image plane (cm), with
    ``title``, colour map ``cmap`` and a colourbar labelled ``label`` (its unit); pixels
    where ``valid`` (``(H, W)`` bool) is false are drawn in :data:`SKY`."""
    shown = np.ma.masked_array(values, mask=~valid)
    colours = plt.get_cmap(cmap).with_extremes(bad=SKY)
    im = ax.imshow(shown, extent=(-0.5, 0.5, 0.5, -0.5), cmap=colours)
    ax.set_title(title)
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    bar = ax.figure.colorbar(im, ax=ax, fraction=0.046)
    if label:
        bar.set_label(label)


def _nice(value: float) -> float:
    """The largest of 1, 2, 5 times a power of ten not above ``value`` (> 0)."""
    power = 10.0 ** np.floor(np.log10(value))
    return float(max(m * power for m in (1.0, 2.0, 5.0) if m * power <= value * (1 + 1e-12)))


def quiver(
    ax: Any,
    flow: np.ndarray,
    valid: np.ndarray,
    title: str = "optic flow",
    every: int = 3,
    unit: str = "cm/frame",
) -> None:
    """Draw a ``(2, H, W)`` flow field as arrows (image ``y`` down), every ``every``-th pixel.

    Arrows are drawn at valid pixels only, over a :data:`SKY` background where the pixels
    are invalid. The arrow lengths are scaled to fit; a key arrow above the panel gives
    the scale in ``unit`` (none for a still scene).
    """
    h, w = valid.shape
    xs = -0.5 + (np.arange(w) + 0.5) / w
    ys = -0.5 + (np.arange(h) + 0.5) / h
    gx, gy = np.meshgrid(xs, ys)
    if not valid.all():
        sky = np.ma.masked_array(np.ones(valid.shape), mask=valid)
        ax.imshow(sky, extent=(-0.5, 0.5, 0.5, -0.5), cmap=ListedColormap([SKY]))
    s = (slice(None, None, every), slice(None, None, every))
    keep = valid[s]
    u, v = flow[0][s][keep], flow[1][s][keep]
    longest = float(np.hypot(u, v).max()) if u.size else 0.0
    # Autoscaling divides by the longest arrow: a still scene (all zero) needs a fixed scale.
    scale = None if longest > 0 else 1.0
    arrows = ax.quiver(
        gx[s][keep], gy[s][keep], u, v, angles="xy", scale_units="xy", scale=scale, width=0.004
    )
    if longest > 0:
        key = _nice(longest)
        ax.quiverkey(
            arrows, 0.70, 1.035, key, f"{key:g} {unit}", labelpos="E", coordinates="axes",
            fontproperties={"size": 8},
        )  # fmt: skip
    ax.set_xlim(-0.5, 0.5)
    ax.set_ylim(0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_title(title, loc="left" if longest > 0 else "center")
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")


def signals_title(scene: str, pose_deg: Any, motion: Any) -> str:
    """``scene``, a pose ``(x, z, heading_deg)`` and a motion ``(v, omega_deg)``, named and
    with units, for :func:`signals_figure`."""
    x, z, h = (float(p) for p in pose_deg)
    v, omega = (float(m) for m in motion)
    return (
        f"scene {scene}: pose x = {x:g} cm, z = {z:g} cm, heading = {h:g} deg; "
        f"motion v = {v:g} cm/frame, omega = {omega:g} deg/frame"
    )


def signals_figure(arrays: dict[str, np.ndarray], title: str = "") -> Figure:
    """Depth, disparity and flow side by side, from :func:`torchnav.sensors.render_signals`.

    Invalid pixels (no surface within the camera's range, "sky") are grey in every panel;
    a footnote says so and how the arrows are scaled.
    """
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.6))
    valid = arrays["valid"].astype(bool)
    image_panel(axes[0], arrays["depth"], valid, "depth Z", "magma", "depth Z (cm)")
    image_panel(axes[1], arrays["disparity"], valid, "disparity, eq. 1", label="disparity (cm)")
    quiver(axes[2], arrays["flow"], valid, "optic flow, eq. 3")
    if title:
        fig.suptitle(title)
    fig.text(
        0.5,
        0.01,
        f"x, y: image-plane coordinates (cm). {_SKY_NOTE}. Arrows: image-plane flow at "
        "every 3rd pixel, lengths scaled to fit; the key above the panel gives the scale.",
        ha="center",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return fig


def _top_view(ax: Any, scene: Any, pose_deg: tuple, directions: tuple, gt: list, est: dict) -> None:
    """The room from above: the ground-truth rays d1, d2, d3 (labelled at their ends) and
    where the stereo and flow sensors put the walls along them (markers); the legend sits
    below the room, never over it."""
    for x1, z1, x2, z2 in scene.walls.tolist():
        ax.plot([x1, x2], [z1, z2], color="k", lw=2)
    x, z, h = pose_deg
    ax.plot([x], [z], "o", color="tab:red", label="robot")
    for k, beta in enumerate(directions):
        a = np.radians(h + beta)
        ex, ez = x + gt[k] * np.sin(a), z + gt[k] * np.cos(a)
        ax.plot([x, ex], [z, ez], color="k", lw=1.2, label="ground truth" if k == 0 else None)
        sx, sz = np.sin(a), np.cos(a)
        ax.annotate(  # beyond the ray's end, along the ray
            f"d{k + 1} ({beta:+g}°)",
            (ex, ez),
            textcoords="offset points",
            xytext=(7 * sx, 7 * sz),
            fontsize=7,
            ha="left" if sx > 0.3 else "right" if sx < -0.3 else "center",
            va="bottom" if sz > 0.3 else "top" if sz < -0.3 else "center",
        )
    markers = {"stereo": ("tab:blue", "x", 7), "flow": ("tab:orange", "+", 9)}
    for name, dists in est.items():
        color, marker, size = markers[name]
        pts = [
            (x + d * np.sin(np.radians(h + b)), z + d * np.cos(np.radians(h + b)))
            for b, d in zip(directions, dists, strict=True)
        ]
        ax.plot(*zip(*pts, strict=True), ls="none", marker=marker, ms=size, mew=1.5,
                color=color, label=f"{name}: wall found at")  # fmt: skip
    ax.set_aspect("equal")
    ax.margins(0.15)  # room for the ray labels outside the walls
    ax.set_title("(a) top view: distances along +60, 0, -60 deg")
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("z (cm)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=2, frameon=False)


def _labels(ground: np.ndarray, wall: np.ndarray) -> np.ndarray:
    lab = np.zeros(ground.shape)
    lab[wall] = 1.0
    lab[ground] = 2.0
    return lab


def _segmentation(ax: Any, ground: np.ndarray, wall: np.ndarray, title: str) -> None:
    cmap = ListedColormap(["#dddddd", "#4c72b0", "#55a868"])
    ax.imshow(_labels(ground, wall), extent=(-0.5, 0.5, 0.5, -0.5), cmap=cmap, vmin=0, vmax=2)
    ax.set_title(title + " (grey junk, blue wall, green ground)", fontsize=9)
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")


#: Curves closer than this (max absolute difference of the mean response) are drawn as one
#: above the other: the later one dashed, and its legend entry says which one it is close to
#: and how close.
_SAME_CURVE = 0.02


def _curves(
    ax: Any,
    bank: np.ndarray,
    curves: np.ndarray,
    truth: list | None,
    title: str,
    xlabel: str,
    labels: list[str],
    log: bool | str = True,
    legend_loc: str = "best",
) -> None:
    """Tuning curves over ``bank`` with dotted lines at the true values. A curve within
    :data:`_SAME_CURVE` of an earlier one is dashed over it and its label says how close
    it is, e.g. ``d3 (-60), dashed: within 0.015 of d2`` (close, not equal: the distances
    read from the two may still differ), or ``same curve as d2`` (within 0.0005). The
    legend goes to ``legend_loc`` (matplotlib's name of a place)."""
    rows = np.atleast_2d(curves)
    for k, c in enumerate(rows):
        label = labels[k] if k < len(labels) else None
        gaps = {j: float(np.max(np.abs(rows[j] - c))) for j in range(k)}
        same = [j for j, gap in gaps.items() if gap < _SAME_CURVE]
        style: dict[str, Any] = {}
        if same and label is not None:
            gap, other = gaps[same[0]], labels[same[0]].split()[0]
            label += (
                f", dashed: {'same curve as' if gap < 5e-4 else f'within {gap:.2g} of'} {other}"
            )
            style = {"ls": (0, (4, 3)), "lw": 1.8}
        line = ax.plot(bank, c, label=label, **style)[0]
        if truth is not None:
            ax.axvline(truth[k], color=line.get_color(), ls=":", lw=1)
    if log == "symlog":
        ax.set_xscale("symlog", linthresh=1e-2)
        ticks = [-100.0, -1.0, -0.01, 0.0, 0.01, 1.0, 100.0]  # every other decade: no overlap
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
        ax.xaxis.set_minor_locator(plt.NullLocator())
    elif log:
        ax.set_xscale("log")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("mean response")
    if labels:
        ax.legend(fontsize=7, loc=legend_loc)


def figure3(out: Path) -> list[Path]:
    """The paper's Fig. 3 for scene ``fig3``: one PNG per panel plus ``figure3.png``.

    Panels: (a) top view with the ground-truth, stereo and flow distances as rays; (b) depth;
    (c) disparity; (d) stereo segmentation; (e) stereo distance tuning curves (eq. 8);
    (f) optic flow; (g) yaw-rate tuning (eq. 9); (h) the ``|V|`` map (eq. 10); (i) flow
    segmentation; (j) translational speed tuning (eq. 11); (k) flow distance tuning (eq. 12).
    Dotted vertical lines mark the true values. The files are written together
    (:func:`torchnav.io.atomic_write_many`), every target checked before any work.

    Args:
        out: An existing folder.

    Returns:
        The written paths: ``fig3_<panel>.png`` for each of :data:`FIG3_PANELS`, then
        ``figure3.png``.

    Raises:
        torchnav.io.OutputError: if one of the files cannot be written.
    """
    out = Path(out)
    for name in (*(f"fig3_{p}.png" for p in FIG3_PANELS), "figure3.png"):
        check_output_path(out / name)
    signals = fig3_signals()
    panels = fig3_panels(signals)
    assert [name for name, _ in panels] == list(FIG3_PANELS)
    files: list[tuple[Path, bytes]] = []
    big, axes = plt.subplots(3, 4, figsize=(18, 12))
    for (name, draw), ax in zip(panels, axes.flat, strict=False):
        draw(ax)
        fig, single = plt.subplots(figsize=(5.5, 4.5))
        draw(single)
        fig.tight_layout()
        files.append((out / f"fig3_{name}.png", png_bytes(fig, 100)))
        plt.close(fig)
    axes.flat[-1].axis("off")
    text = _fig3_text(signals["gt"], signals["stereo"], signals["flow"])
    axes.flat[-1].text(0.0, 0.5, text, family="monospace", fontsize=9, va="center")
    big.suptitle("Fig. 3 reproduced: scene fig3, pose (10, 5, 30 deg), v = 0, omega = 30 deg/frame")
    big.tight_layout()
    files.append((out / "figure3.png", png_bytes(big, 90)))
    plt.close(big)
    atomic_write_many(files)
    return [path for path, _ in files]


def fig3_signals() -> dict[str, Any]:
    """What Fig. 3 shows, computed: the scene ``fig3`` seen from its pose with its motion.

    Returns:
        ``scene``, ``directions`` (deg), ``arrays`` (:func:`torchnav.sensors.render_signals`),
        ``valid`` (bool image), ``gt`` (true distances, cm), ``stereo`` and ``flow`` (the
        sensors' module outputs), ``omega_deg`` and ``true_vt`` (cm/frame).
    """
    import torch

    from layers import FlowParams
    from torchnav.camera import Camera
    from torchnav.render import ground_truth_distances
    from torchnav.scene import FIG3_MOTION, FIG3_POSE, get_scene
    from torchnav.sensors import FlowSensor, StereoSensor, render_signals

    scene = get_scene("fig3")
    camera = Camera()
    directions = (60.0, 0.0, -60.0)
    pose = torch.tensor(
        [[FIG3_POSE[0], FIG3_POSE[1], np.radians(FIG3_POSE[2])]], dtype=torch.float64
    )
    v, omega_deg = FIG3_MOTION
    arrays = render_signals(scene, FIG3_POSE, FIG3_MOTION, camera)
    valid = arrays["valid"].astype(bool)
    valid_t = torch.from_numpy(valid)[None]
    return {
        "scene": scene,
        "directions": directions,
        "arrays": arrays,
        "valid": valid,
        "gt": ground_truth_distances(scene, pose, camera, directions)[0].tolist(),
        "stereo": StereoSensor(scene, camera, directions).module(
            torch.from_numpy(arrays["disparity"])[None], valid_t
        ),
        "flow": FlowSensor(scene, camera, directions).module(
            torch.from_numpy(arrays["flow"])[None], valid_t
        ),
        "omega_deg": omega_deg,
        "true_vt": v - FlowParams().offset * np.radians(omega_deg),
    }


#: The rays' names in Fig. 3's legends.
_RAY_NAMES = ["d1 (+60)", "d2 (0)", "d3 (-60)"]


def fig3_panels(signals: dict[str, Any]) -> list[tuple[str, Any]]:
    """Fig. 3's panels for :func:`fig3_signals`' ``signals``: ``(name, draw)`` per name of
    :data:`FIG3_PANELS`, ``draw(ax)`` drawing the panel into a matplotlib axes."""
    return [*_fig3_stereo_panels(signals), *_fig3_flow_panels(signals)]


def _distance_bank(signals: dict[str, Any]) -> np.ndarray:
    """The distances (cm) of the sensors' tuning curves, as drawn."""
    return signals["stereo"].curves.new_tensor(np.exp(np.linspace(0, np.log(100.0), 99))).numpy()


def _fig3_stereo_panels(signals: dict[str, Any]) -> list[tuple[str, Any]]:
    """Panels (a) to (e): the top view, depth, disparity, the stereo segmentation and the
    stereo distance tuning."""
    from torchnav.scene import FIG3_POSE

    arrays, valid, gt, stereo = (signals[k] for k in ("arrays", "valid", "gt", "stereo"))
    estimates = {
        "stereo": stereo.distances[0].tolist(),
        "flow": signals["flow"].distances[0].tolist(),
    }
    return [
        (
            "a_top_view",
            lambda ax: _top_view(
                ax, signals["scene"], FIG3_POSE, signals["directions"], gt, estimates
            ),
        ),
        (
            "b_depth",
            lambda ax: image_panel(
                ax, arrays["depth"], valid, "(b) depth Z (cm)", "magma", label="Z (cm)"
            ),
        ),
        (
            "c_disparity",
            lambda ax: image_panel(
                ax, arrays["disparity"], valid, "(c) disparity (cm), eq. 1", label="disparity (cm)"
            ),
        ),
        (
            "d_stereo_segmentation",
            lambda ax: _segmentation(
                ax, stereo.ground[0].numpy(), stereo.wall[0].numpy(), "(d) stereo"
            ),
        ),
        (
            "e_stereo_tuning",
            lambda ax: _curves(
                ax,
                _distance_bank(signals),
                stereo.curves[0].numpy(),
                gt,
                "(e) stereo distance tuning, eq. 8",
                "distance (cm)",
                _RAY_NAMES,
            ),
        ),
    ]


def _fig3_flow_panels(signals: dict[str, Any]) -> list[tuple[str, Any]]:
    """Panels (f) to (k): the optic flow, yaw-rate tuning, the ``|V|`` map, the flow
    segmentation, speed tuning and the flow distance tuning."""
    arrays, valid, flow = signals["arrays"], signals["valid"], signals["flow"]
    yaw_bank = np.linspace(-100, 100, int(flow.yaw_curve.shape[-1]))
    mags = np.exp(np.linspace(np.log(1e-2), np.log(1e2), flow.vt_curve.shape[-1] // 2))
    vt_bank = np.concatenate([-mags[::-1], mags])
    return [
        ("f_flow", lambda ax: quiver(ax, arrays["flow"], valid, "(f) optic flow, eq. 3")),
        (
            "g_yaw_tuning",
            lambda ax: _curves(
                ax,
                yaw_bank,
                flow.yaw_curve[0].numpy()[None],
                [signals["omega_deg"]],
                "(g) yaw-rate tuning, eq. 9",
                "omega (deg/frame)",
                [],
                log=False,
            ),
        ),
        (
            "h_reciprocal_depth",
            lambda ax: image_panel(
                ax,
                flow.reciprocal_depth[0].numpy(),
                flow.reciprocal_depth_valid[0].numpy(),
                "(h) |V| map (1/frame), eq. 10",
                label="|V| (1/frame)",
            ),
        ),
        (
            "i_flow_segmentation",
            lambda ax: _segmentation(ax, flow.ground[0].numpy(), flow.wall[0].numpy(), "(i) flow"),
        ),
        (
            "j_speed_tuning",
            lambda ax: _curves(
                ax,
                vt_bank,
                flow.vt_curve[0].numpy()[None],
                [signals["true_vt"]],
                "(j) translational speed tuning, eq. 11",
                "vt (cm/frame)",
                [],
                log="symlog",
            ),
        ),
        (
            "k_flow_distance_tuning",
            lambda ax: _curves(
                ax,
                _distance_bank(signals),
                flow.distance_curves[0].numpy(),
                signals["gt"],
                "(k) flow distance tuning, eq. 12",
                "distance (cm)",
                _RAY_NAMES,
                legend_loc="lower center",
            ),
        ),
    ]


def png_bytes(fig: Figure, dpi: int = 110) -> bytes:
    """``fig`` as PNG bytes (to be written with :func:`torchnav.io.atomic_write_bytes`)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _fig3_text(gt: list, stereo: Any, flow: Any) -> str:
    fmt = lambda v: "  ".join(f"{x:6.2f}" for x in v)  # noqa: E731
    return "\n".join(
        [
            "distances (cm)   d1     d2     d3",
            f"ground truth  {fmt(gt)}",
            f"stereo        {fmt(stereo.distances[0].tolist())}",
            f"flow          {fmt(flow.distances[0].tolist())}",
            "",
            f"omega   {float(flow.yaw_rate_deg[0]):7.3f} deg/frame",
            f"v_trans {float(flow.v_trans[0]):7.3f} cm/frame",
            f"v       {float(flow.v[0]):7.3f} cm/frame",
        ]
    )
