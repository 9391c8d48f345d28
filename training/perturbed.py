"""Learning under perturbation: the tabular learner with perturbed stereo, flow and fused
sensors in both rooms (``torchnav learn-perturbed``, ``docs/robustness.md``).

At one moderate level of each perturbation (:data:`MODERATE`: where a cue degrades but
does not fail) the stereo, flow and fused learners train in both rooms: the cells of the
shipped spec ``training/specs/learn-perturbed.toml`` (:data:`SPEC`), run by
:func:`training.sweep.run_sweep` into ``OUT/<perturbation>/<scene>_<sensor>/`` (reused
where finished, resumed where interrupted). Then ``OUT/summary.md`` (the last-100-epoch
mean path per run over seeds) and ``OUT/fig4_perturbed.png`` (Fig. 4's curves per
perturbation and room).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchnav.io import atomic_write_bytes, atomic_write_text
from training.plots import path_curves, smooth
from training.runs import RunError, read_metrics
from training.sweep import Grid, load_spec, run_sweep

__all__ = ["MODERATE", "SCENES", "SENSORS", "SPEC", "learn_perturbed"]

#: The spec of the runs (package data).
SPEC = Path(__file__).parent / "specs" / "learn-perturbed.toml"
_SHIPPED = load_spec(SPEC)


def _perturbation(grid: Grid) -> tuple[str, str]:
    """A grid's ``perturb.`` key and the perturbation's name."""
    key = next(k for k in grid.keys if k.startswith("perturb."))
    return key, key.removeprefix("perturb.")


#: The moderate level of each perturbation (``docs/robustness.md``), the spec's.
MODERATE: dict[str, float] = {
    _perturbation(g)[1]: float(g.keys[_perturbation(g)[0]][0]) for g in _SHIPPED.grids
}
SCENES: tuple[str, ...] = tuple(_SHIPPED.grids[0].keys["scene"])
SENSORS: tuple[str, ...] = tuple(_SHIPPED.grids[0].keys["sensor"])


def learn_perturbed(
    out: str | Path,
    *,
    epochs: int = _SHIPPED.epochs,
    seeds: int = _SHIPPED.seeds,
    levels: dict[str, float] | None = None,
    scenes: Sequence[str] = SCENES,
    sensors: Sequence[str] = SENSORS,
    jobs: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Every run of the protocol (module docstring), in parallel worker processes (``jobs``,
    default the CPU count), into ``out`` (created; its parent must exist): ``epochs`` per
    seed, seeds ``0 .. seeds - 1``, ``levels`` ``{perturbation: level}`` (default
    :data:`MODERATE`) over ``scenes`` and ``sensors``; ``progress`` shows a progress bar.

    Returns:
        ``{(perturbation, scene, sensor): (mean, std)}`` of the last-100-epoch mean path (m)
        under ``"runs"``, and ``"levels"``.

    Raises:
        RunError: an unknown perturbation, an unusable ``out`` (or one holding the runs of
            other arguments), or a run that failed (once the others have finished).
        training.runs.Interrupted: SIGINT or SIGTERM (a rerun resumes).
    """
    levels = dict(MODERATE if levels is None else levels)
    unknown = [name for name in levels if name not in MODERATE]
    if unknown:
        raise RunError(f"levels: unknown perturbation {unknown[0]!r}; expected one of "
                       f"{list(MODERATE)}")  # fmt: skip
    grids = []
    for grid in _SHIPPED.grids:
        key, name = _perturbation(grid)
        if name in levels:
            values = {key: (float(levels[name]),), "scene": tuple(scenes),
                      "sensor": tuple(sensors)}  # fmt: skip
            grids.append(dataclasses.replace(grid, keys={**grid.keys, **values}))
    spec = dataclasses.replace(_SHIPPED, epochs=epochs, seeds=seeds, grids=tuple(grids))
    result = run_sweep(
        spec, out, workers=jobs, progress=progress, reports=False, desc="learn-perturbed"
    )
    if result.failures:
        raise RunError(result.failure_message())
    out = Path(out)
    results = {}
    for cell in result.cells:
        name = next(k for k in cell.keys if k.startswith("perturb.")).removeprefix("perturb.")
        rows = read_metrics(out / cell.folder / "metrics.csv")
        results[(name, cell.config.scene, cell.config.sensor)] = rows
    runs = {key: _tail_mean(rows) for key, rows in results.items()}
    atomic_write_text(out / "summary.md", _summary(runs, levels, scenes, sensors, epochs, seeds))
    atomic_write_bytes(out / "fig4_perturbed.png", _figure(results, levels, scenes, sensors))
    return {"runs": runs, "levels": levels}


def _tail_mean(rows: Sequence[dict[str, Any]], last: int = 100) -> tuple[float, float]:
    """Mean over seeds of each seed's mean path (m) over its last ``last`` epochs, and the
    seeds' standard deviation."""
    _, curves = path_curves(rows)
    per_seed = np.nanmean(curves[:, -last:], axis=1)
    return float(per_seed.mean()), float(per_seed.std())


def _summary(runs: dict, levels: dict[str, float], scenes: Sequence[str],
             sensors: Sequence[str], epochs: int, seeds: int) -> str:  # fmt: skip
    lines = [
        f"# Learning under perturbation ({epochs} epochs x {seeds} seeds)",
        "",
        "Mean path length (m) over the last 100 epochs, mean +- std over seeds; "
        "**bold**: the best sensor of the row.",
        "",
        "| perturbation | level | room | " + " | ".join(sensors) + " | fused >= best single |",
        "|---" * (4 + len(sensors)) + "|",
    ]
    for name, level in levels.items():
        for scene in scenes:
            vals = {s: runs[(name, scene, s)] for s in sensors}
            best = max(vals, key=lambda s: vals[s][0])
            cells = [(f"**{m:.2f}** +- {sd:.2f}" if s == best else f"{m:.2f} +- {sd:.2f}")
                     for s, (m, sd) in vals.items()]  # fmt: skip
            single = max(vals[s][0] for s in sensors if s != "fused") if "fused" in vals else 0
            ok = "yes" if "fused" in vals and vals["fused"][0] >= single else "no"
            lines.append(f"| {name} | {level:g} | {scene} | " + " | ".join(cells) + f" | {ok} |")
    return "\n".join(lines) + "\n"


def _figure(results: dict, levels: dict[str, float], scenes: Sequence[str],
            sensors: Sequence[str]) -> bytes:  # fmt: skip
    import matplotlib.pyplot as plt

    from torchnav.plotting import png_bytes

    names = list(levels)
    fig, axes = plt.subplots(len(names), len(scenes), figsize=(5.0 * len(scenes),
                             2.4 * len(names)), squeeze=False, sharex=True)  # fmt: skip
    colors = {"stereo": "tab:blue", "flow": "tab:orange", "fused": "tab:green"}
    for i, name in enumerate(names):
        for j, scene in enumerate(scenes):
            ax = axes[i, j]
            for sensor in sensors:
                _, curves = path_curves(results[(name, scene, sensor)])
                mean = smooth(np.nanmean(curves, axis=0), 20)
                ax.plot(np.arange(mean.size), mean, color=colors.get(sensor), label=sensor)
            ax.set_title(f"{scene}, {name} = {levels[name]:g}", fontsize=9)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel("path length (m)")
    for ax in axes[-1]:
        ax.set_xlabel("epoch")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    data = png_bytes(fig)
    plt.close(fig)
    return data
