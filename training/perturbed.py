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
from training.runs import RunError, finished_info, read_metrics
from training.sweep import Grid, Spec, difference_ci, load_spec, mean_ci, run_sweep

__all__ = [
    "LATE_EPOCHS", "MODERATE", "SCENES", "SENSORS", "SPEC", "learn_perturbed", "perturbed_spec",
    "report",
]  # fmt: skip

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


def perturbed_spec(
    epochs: int = _SHIPPED.epochs,
    seeds: int = _SHIPPED.seeds,
    levels: dict[str, float] | None = None,
    scenes: Sequence[str] = SCENES,
    sensors: Sequence[str] = SENSORS,
) -> Spec:
    """The shipped spec (:data:`SPEC`) narrowed to ``levels`` ``{perturbation: level}``
    (default :data:`MODERATE`), ``scenes`` and ``sensors``, at ``epochs`` and ``seeds``.

    Raises:
        RunError: an unknown perturbation.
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
    return dataclasses.replace(_SHIPPED, epochs=epochs, seeds=seeds, grids=tuple(grids))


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
    Then :func:`report`.

    Returns:
        :func:`report`'s result.

    Raises:
        RunError: an unknown perturbation, an unusable ``out`` (or one holding the runs of
            other arguments), or a run that failed (once the others have finished).
        training.runs.Interrupted: SIGINT or SIGTERM (a rerun resumes).
    """
    spec = perturbed_spec(epochs, seeds, levels, scenes, sensors)
    result = run_sweep(
        spec, out, workers=jobs, progress=progress, reports=False, desc="learn-perturbed"
    )
    if result.failures:
        raise RunError(result.failure_message())
    return report(out, spec)


def report(out: str | Path, spec: Spec | None = None) -> dict[str, Any]:
    """Write ``out/summary.md`` and ``out/fig4_perturbed.png`` from the finished runs of
    ``spec`` (default: the one the folder's ``sweep.toml`` records) in ``out``; runs not
    finished are "not run" in the table and left out of the figure, so a study can be
    reported while it runs.

    The table gives, per run, the mean over seeds of each seed's mean path over the last
    :data:`LATE_EPOCHS` epochs (epochs 200-299 of 300) with its 95 % Student's t interval,
    and judges the fused sensor against the better single cue by the 95 % interval of the
    difference of the means (Welch's standard error, ``min(n) - 1`` degrees of freedom,
    the conservative choice): *better* above 0, *worse* below, else *equal*.

    Returns:
        ``{"runs": {(perturbation, scene, sensor): (mean, half_width)}, "levels": ...,
        "verdicts": {(perturbation, scene): (verdict, difference, half_width)}}`` of the
        finished runs (``half_width`` ``None`` with one seed, and then no verdict).

    Raises:
        RunError: ``out`` holds no sweep (no ``sweep.toml``).
    """
    out = Path(out)
    record = out / "sweep.toml"
    if not record.is_file():
        raise RunError(f"out: expected a folder of learn-perturbed runs (with its sweep.toml), "
                       f"got {str(out)!r}")  # fmt: skip
    if spec is None:
        spec = Spec.from_toml_text(record.read_text(), str(record), out)
    seeds: dict[tuple[str, str, str], list[float]] = {}
    curves: dict[tuple[str, str, str], np.ndarray] = {}
    levels: dict[str, float] = {}
    cells = spec.cells()  # each builds and checks its run's configuration: once
    for cell in cells:
        key, name = next((k, k.removeprefix("perturb.")) for k in cell.keys
                         if k.startswith("perturb."))  # fmt: skip
        levels[name] = float(cell.keys[key])
        if finished_info(cell.experiment(out)) is None:
            continue
        _, per_epoch = path_curves(read_metrics(out / cell.folder / "metrics.csv"))
        run = (name, cell.config.scene, cell.config.sensor)
        curves[run] = per_epoch
        seeds[run] = [float(v) for v in np.nanmean(per_epoch[:, -LATE_EPOCHS:], axis=1)]
    runs = {run: mean_ci(values) for run, values in seeds.items()}
    scenes = list(dict.fromkeys(cell.config.scene for cell in cells))
    sensors = list(dict.fromkeys(cell.config.sensor for cell in cells))
    verdicts = {}
    for name in levels:
        for scene in scenes:
            verdict = _verdict({s: seeds.get((name, scene, s)) for s in sensors})
            if verdict is not None:
                verdicts[(name, scene)] = verdict
    text = _summary(runs, verdicts, levels, scenes, sensors, spec)
    atomic_write_text(out / "summary.md", text)
    atomic_write_bytes(out / "fig4_perturbed.png", _figure(curves, levels, scenes, sensors))
    return {"runs": runs, "levels": levels, "verdicts": verdicts}


#: Epochs at the end of a run whose mean path :func:`report` compares (the paper's last 100).
LATE_EPOCHS = 100


def _verdict(seeds: dict[str, list[float] | None]) -> tuple[str, float, float | None] | None:
    """The fused sensor against the better single cue (the larger mean), from each sensor's
    per-seed values: ``(verdict, difference, half_width)`` (:func:`training.sweep.
    difference_ci`), or ``None`` where a run is missing, there is no fused sensor, or one
    seed gives no interval."""
    fused = seeds.get("fused")
    singles = [v for s, v in seeds.items() if s != "fused"]
    if fused is None or not singles or any(v is None for v in singles):
        return None
    best = max((v for v in singles if v is not None), key=lambda v: mean_ci(v)[0])
    diff, half = difference_ci(fused, best)
    if half is None:  # one seed: no interval to judge by
        return None
    return ("better" if diff > half else "worse" if diff < -half else "equal"), diff, half


def _summary(runs: dict, verdicts: dict, levels: dict[str, float], scenes: Sequence[str],
             sensors: Sequence[str], spec: Spec) -> str:  # fmt: skip
    def ci(value: tuple[float, float | None], bold: bool = False) -> str:
        mean = f"**{value[0]:.2f}**" if bold else f"{value[0]:.2f}"
        return mean if value[1] is None else f"{mean} ± {value[1]:.2f}"

    first = max(0, spec.epochs - LATE_EPOCHS)
    lines = [
        f"# Learning under perturbation ({spec.epochs} epochs x {spec.seeds} seeds)",
        "",
        f"Mean path length (m) over epochs {first}-{spec.epochs - 1}: the mean over seeds of "
        "each seed's mean, ± the half width of its 95 % Student's t interval; **bold**: the "
        "row's best. Fused against the better single cue: the difference of the means and "
        "its 95 % interval (Welch's standard error, min(n) - 1 degrees of freedom): better "
        "(above 0), equal (the interval holds 0) or worse (below 0). A run not finished "
        'reads "not run".',
        "",
        "| perturbation | level | room | " + " | ".join(sensors) + " | fused vs better cue |",
        "|---" * (4 + len(sensors)) + "|",
    ]
    for name, level in levels.items():
        for scene in scenes:
            vals = {s: runs.get((name, scene, s)) for s in sensors}
            done = [v[0] for v in vals.values() if v is not None]
            cells = ["not run" if v is None else ci(v, v[0] == max(done)) for v in vals.values()]
            verdict = verdicts.get((name, scene))
            judged = (
                ""
                if verdict is None
                else f"{verdict[0]} ({verdict[1]:+.2f}"
                + (")" if verdict[2] is None else f" ± {verdict[2]:.2f})")
            )
            lines.append(
                f"| {name} | {level:g} | {scene} | " + " | ".join(cells) + f" | {judged} |"
            )
    return "\n".join(lines) + "\n"


def _figure(results: dict[tuple[str, str, str], np.ndarray], levels: dict[str, float],
            scenes: Sequence[str], sensors: Sequence[str]) -> bytes:  # fmt: skip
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
                curves = results.get((name, scene, sensor))
                if curves is None:
                    continue
                mean = smooth(np.nanmean(curves, axis=0), 20)
                ax.plot(np.arange(mean.size), mean, color=colors.get(sensor), label=sensor)
            ax.set_title(f"{scene}, {name} = {levels[name]:g}", fontsize=9)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel("path length (m)")
    for ax in axes[-1]:
        ax.set_xlabel("epoch")
    handles = {h.get_label(): h for ax in axes.flat for h in ax.get_lines()}
    if handles:
        axes[0, 0].legend(list(handles.values()), list(handles), fontsize=8)
    fig.tight_layout()
    data = png_bytes(fig)
    plt.close(fig)
    return data
