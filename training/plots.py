"""Plots and tables of the learning experiments: Fig. 4 and Table 2.

Matplotlib only, with the Agg backend (no screen needed).
"""

from __future__ import annotations

import itertools
import math
import string
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.figure import Figure

from torchnav.envs.navigation import ACTION_NAMES
from torchnav.scene import Scene

__all__ = [
    "compare_runs",
    "draw_scene",
    "fig4",
    "main",
    "mean_path",
    "path_curves",
    "smooth",
    "table2_markdown",
]

SENSOR_TITLES = {
    "gt": "ground truth",
    "stereo": "stereo",
    "flow": "optic flow",
    "fused": "stereo + flow fused",
    "stereo-image": "stereo from images",
    "flow-image": "optic flow from images",
    "fused-image": "stereo + flow fused, from images",
}
BIN_LABELS = ("10", "20", "40")


def path_curves(rows: Sequence[Mapping[str, Any]]) -> tuple[list[int], np.ndarray]:
    """Path length per epoch as a ``(seeds, epochs)`` array in metres, and the seeds."""
    seeds = sorted({int(r["seed"]) for r in rows})
    epochs = 1 + max(int(r["epoch"]) for r in rows)
    out = np.full((len(seeds), epochs), np.nan)
    index = {s: i for i, s in enumerate(seeds)}
    for r in rows:
        out[index[int(r["seed"])], int(r["epoch"])] = float(r["path_length_cm"]) / 100.0
    return seeds, out


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over the last axis (window shrinks at the start)."""
    if window <= 1:
        return values
    c = np.cumsum(np.nan_to_num(values), axis=-1)
    out = np.empty_like(values, dtype=float)
    for t in range(values.shape[-1]):
        lo = max(0, t - window + 1)
        total = c[..., t] - (c[..., lo - 1] if lo > 0 else 0.0)
        out[..., t] = total / (t - lo + 1)
    return out


def draw_scene(ax: Any, scene: Scene, title: str | None = None) -> None:
    """Top view of a scene's walls (``x`` right, ``z`` up)."""
    for x1, z1, x2, z2 in scene.walls.tolist():
        ax.plot([x1, x2], [z1, z2], color="k", lw=2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("z (cm)")
    if title:
        ax.set_title(title)


def _panel_letters() -> Iterator[str]:
    """Panel labels ``a``, ``b``, ..., ``z``, ``aa``, ``ab``, ..."""
    for n in itertools.count(1):
        for combo in itertools.product(string.ascii_lowercase, repeat=n):
            yield "".join(combo)


def fig4(
    results: Mapping[tuple[str, str], Sequence[Mapping[str, Any]]],
    scenes: Mapping[str, Scene],
    window: int = 10,
) -> Figure:
    """The paper's Fig. 4 layout: per scene a row with its top view and one panel per sensor
    (sharing y-limits): the path length per epoch (m), mean and min–max over seeds, each
    smoothed over ``window`` epochs."""
    scene_names = list(dict.fromkeys(s for s, _ in results))
    sensors = list(dict.fromkeys(s for _, s in results))
    fig, axes = plt.subplots(
        len(scene_names),
        1 + len(sensors),
        figsize=(4 * (1 + len(sensors)), 3.4 * len(scene_names)),
        squeeze=False,
    )
    letters = _panel_letters()
    for i, sc in enumerate(scene_names):
        draw_scene(axes[i, 0], scenes[sc], f"({next(letters)}) {sc} environment")
        for j, sensor in enumerate(sensors):
            ax = axes[i, j + 1]
            rows = results.get((sc, sensor))
            letter = next(letters)
            if not rows:
                ax.set_visible(False)
                continue
            seeds, curves = path_curves(rows)
            sm = smooth(curves, window)
            t = np.arange(curves.shape[1])
            ax.fill_between(
                t, sm.min(axis=0), sm.max(axis=0), alpha=0.25, label="min–max over seeds"
            )
            ax.plot(t, sm.mean(axis=0), lw=1.5, label=f"mean of {len(seeds)} seeds")
            ax.set_title(f"({letter}) {sc}, {SENSOR_TITLES.get(sensor, sensor)}")
            ax.set_xlabel("epoch")
            ax.set_ylabel(f"path length (m), {window}-epoch mean")
            ax.grid(alpha=0.3)
            if i == 0 and j == 0:
                ax.legend(loc="upper left", fontsize=8)
        shown = [ax for ax in axes[i, 1:] if ax.get_visible()]
        if shown:
            low = min(ax.get_ylim()[0] for ax in shown)
            high = max(ax.get_ylim()[1] for ax in shown)
            for ax in shown:
                ax.set_ylim(low, high)
    fig.tight_layout()
    return fig


def table2_markdown(policy: torch.Tensor, seeds: Sequence[int], title: str = "") -> str:
    """The greedy policy per state as a Markdown table (the paper's Table 2).

    Args:
        policy: ``(K, 27)`` greedy actions.
        seeds: The ``K`` seeds.
    """
    lines = []
    if title:
        lines += [title, ""]
    head = (
        "| d1 (cm) | d2 (cm) | d3 (cm) | "
        + " | ".join(f"seed {s}" for s in seeds)
        + " | majority |"
    )
    lines.append(head)
    lines.append("|" + "---|" * (4 + len(seeds)))
    for s in range(27):
        b = (s // 9, (s // 3) % 3, s % 3)
        acts = [ACTION_NAMES[int(policy[k, s])] for k in range(len(seeds))]
        majority = max(ACTION_NAMES, key=acts.count)
        lines.append(
            f"| {BIN_LABELS[b[0]]} | {BIN_LABELS[b[1]]} | {BIN_LABELS[b[2]]} | "
            + " | ".join(acts)
            + f" | {majority} |"
        )
    lines.append("")
    lines.append(
        "Bins: 10 = (0, 10] cm, 20 = (10, 20] cm, 40 = beyond 20 cm; d1 at +60 deg (right), "
        "d2 straight ahead, d3 at -60 deg (left); cw = clockwise (right) turn."
    )
    return "\n".join(lines) + "\n"


def mean_path(rows: Sequence[Mapping[str, Any]], first: int = 200, last: int = 299) -> float:
    """Mean path length in metres over epochs ``first`` to ``last`` and all seeds (NaN if the
    run has none of them)."""
    values = [float(r["path_length_cm"]) / 100 for r in rows if first <= int(r["epoch"]) <= last]
    return sum(values) / len(values) if values else math.nan


def compare_runs(
    runs: Mapping[tuple[str, str], str | Path], out: str | Path, window: int = 10
) -> dict[str, Any]:
    """Fig. 4's layout for some training runs (e.g. the image sensors beside the analytic
    ones), written to ``out`` (PNG), and each run's mean path over epochs 200–299.

    Args:
        runs: ``(scene, sensor)`` -> the run's folder (its ``metrics.csv``); the scene is a
            fixed name or a scene file.
        out: The PNG to write.
        window: Epochs of the moving average.

    Returns:
        ``{"scene/sensor": {"mean_path_200_299_m": ..., "seeds": ..., "epochs": ...}}``,
        and for each ``-image`` sensor with its analytic twin in the same scene
        ``ratio_to_analytic``.
    """
    from torchnav.io import atomic_write_bytes
    from torchnav.plotting import png_bytes
    from torchnav.scene import load_scene
    from training.experiments import read_metrics

    results = {key: read_metrics(Path(folder) / "metrics.csv") for key, folder in runs.items()}
    scenes = {sc: load_scene(sc) for sc, _ in results}
    fig = fig4(results, scenes, window=window)
    atomic_write_bytes(out, png_bytes(fig))
    plt.close(fig)
    summary: dict[str, Any] = {}
    for (sc, sensor), rows in results.items():
        seeds, curves = path_curves(rows)
        summary[f"{sc}/{sensor}"] = {
            "mean_path_200_299_m": mean_path(rows),
            "seeds": len(seeds),
            "epochs": int(curves.shape[1]),
        }
    for (sc, sensor), _ in results.items():
        twin = f"{sc}/{sensor.removesuffix('-image')}"
        if sensor.endswith("-image") and twin in summary:
            mine = summary[f"{sc}/{sensor}"]
            mine["ratio_to_analytic"] = (
                mine["mean_path_200_299_m"] / summary[twin]["mean_path_200_299_m"]
            )
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m training.plots --run SCENE:SENSOR=DIR ... --out PNG``: :func:`compare_runs`
    and a table of the mean paths."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m training.plots", description=main.__doc__)
    parser.add_argument("--run", action="append", required=True, metavar="SCENE:SENSOR=DIR",
                        help="a training run's folder (repeatable; required)")  # fmt: skip
    parser.add_argument("--out", required=True, metavar="PNG", help="the figure (required)")
    args = parser.parse_args(argv)
    runs: dict[tuple[str, str], str] = {}
    for item in args.run:
        key, sep, folder = item.partition("=")
        scene, colon, sensor = key.rpartition(":")
        if not sep or not colon or not scene or not sensor:
            parser.error(f"--run: expected SCENE:SENSOR=DIR, got {item!r}")
        runs[(scene, sensor)] = folder
    summary = compare_runs(runs, args.out)
    print("| run | seeds | epochs | mean path, epochs 200-299 | image / analytic |")
    print("|---|---:|---:|---:|---:|")
    for name, item in summary.items():
        ratio = item.get("ratio_to_analytic")
        print(
            f"| {name} | {item['seeds']} | {item['epochs']} | "
            f"{item['mean_path_200_299_m']:.2f} m | {'' if ratio is None else f'{ratio:.2f}'} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
