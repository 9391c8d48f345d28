"""The paper's six experiments: simple and complex scenes x ground truth, stereo and flow.

:func:`reproduce` runs the shipped spec ``training/specs/reproduce.toml`` (:data:`SPEC`)
with :func:`training.sweep.run_sweep` (tabular runs in ``OUT/<scene>_<sensor>/``, with the
DQN ``OUT/dqn_simple_<sensor>/``), then writes ``fig4.png``, ``table2.md``,
``summary.json`` and, with the DQN, ``dqn_comparison.png``. Finished experiments are
reused and interrupted ones resumed, so a rerun continues where it stopped.
"""

from __future__ import annotations

import dataclasses
import io
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from torchnav.io import atomic_write_bytes, atomic_write_text
from torchnav.scene import load_scene
from training.dqn import dqn_comparison_figure
from training.runs import RunError, read_metrics, summarize
from training.sweep import load_spec, run_sweep

__all__ = [
    "DEFAULT_EPOCHS",
    "DEFAULT_SEEDS",
    "DQN_SENSORS",
    "EXPERIMENTS",
    "FULL_EPOCHS",
    "FULL_SEEDS",
    "SPEC",
    "reproduce",
    "summarize",
]

#: The spec of the experiments (package data).
SPEC = Path(__file__).parent / "specs" / "reproduce.toml"
_SHIPPED = load_spec(SPEC)
_CELLS = _SHIPPED.cells()
#: ``(scene, sensor)`` of the tabular experiments, in the spec's order.
EXPERIMENTS: tuple[tuple[str, str], ...] = tuple(
    (c.config.scene, c.config.sensor) for c in _CELLS if c.learner == "tabular"
)
#: Sensors of the DQN runs of ``with_dqn`` (all in ``simple``, state input).
DQN_SENSORS: tuple[str, ...] = tuple(c.config.sensor for c in _CELLS if c.learner == "dqn")
#: Default budget (``torchnav reproduce`` without options): the spec's.
DEFAULT_EPOCHS = _SHIPPED.epochs
DEFAULT_SEEDS = _SHIPPED.seeds
#: The paper's protocol (``--full``).
FULL_EPOCHS = 500
FULL_SEEDS = 4


def reproduce(
    out: str | Path,
    epochs: int | None = None,
    seeds: int | None = None,
    full: bool = False,
    progress: bool = True,
    jobs: int | None = None,
    experiments: tuple[tuple[str, str], ...] = EXPERIMENTS,
    with_dqn: bool = False,
    dqn_sensors: tuple[str, ...] = DQN_SENSORS,
    base: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Run the six experiments and write ``fig4.png``, ``table2.md``, ``summary.json``.

    Args:
        out: Output folder (its parent must exist).
        epochs: Epochs per seed (default :data:`DEFAULT_EPOCHS`, or 500 with ``full``).
        seeds: Seeds per experiment (default :data:`DEFAULT_SEEDS`, or 4 with ``full``).
        full: The paper's protocol (500 epochs, 4 seeds) unless overridden.
        progress: Show a progress bar.
        jobs: Worker processes (default: CPU count, at most the number of experiments).
        experiments: ``(scene, sensor)`` pairs to run (of :data:`EXPERIMENTS`).
        with_dqn: Also train the default DQN in ``simple`` with each of ``dqn_sensors``,
            write ``dqn_comparison.png`` and add ``"dqn"`` to ``summary.json``.
        dqn_sensors: The sensors of the DQN runs.
        base: The configuration every experiment starts from (a run's ``config.toml`` as
            a table, :attr:`training.sweep.Spec.base`); default: the shipped spec's.

    Returns:
        The content of ``summary.json``.

    Raises:
        RunError: ``out`` unusable or holding other experiments' runs; an experiment
            that failed (once the others have finished).
        training.runs.Interrupted: SIGINT or SIGTERM (a rerun resumes).
    """
    from training.plots import fig4

    epochs = epochs or (FULL_EPOCHS if full else DEFAULT_EPOCHS)
    seeds = seeds or (FULL_SEEDS if full else DEFAULT_SEEDS)
    out = Path(out)
    spec = dataclasses.replace(_SHIPPED, epochs=epochs, seeds=seeds)
    if base is not None:
        spec = dataclasses.replace(spec, base=dict(base))
    cells = {(c.learner, c.config.scene, c.config.sensor): c for c in spec.cells()}
    wanted = [("tabular", scene, sensor) for scene, sensor in experiments]
    wanted += [("dqn", "simple", sensor) for sensor in dqn_sensors] if with_dqn else []
    missing = [key for key in wanted if key not in cells]
    if missing:
        raise RunError(f"experiments: {missing[0]} is not an experiment of {SPEC.name}")
    result = run_sweep(
        spec,
        out,
        workers=jobs,
        progress=progress,
        only=[cells[key].folder for key in wanted],
        reports=False,
        desc="reproduce",
    )
    if result.failures:
        raise RunError(result.failure_message())
    infos = {key: result.infos[cells[key].folder] for key in wanted}

    def metrics(key: tuple[str, str, str]) -> list[dict[str, Any]]:
        return read_metrics(out / cells[key].folder / "metrics.csv")

    results = {
        (scene, sensor): metrics(("tabular", scene, sensor)) for scene, sensor in experiments
    }
    scenes = {sc: load_scene(sc) for sc in dict.fromkeys(s for s, _ in experiments)}
    _save_png(fig4(results, scenes), out / "fig4.png")
    if ("simple", "gt") in experiments:
        _write_table2(out / cells[("tabular", "simple", "gt")].folder / "q_table.pt", out, epochs)
    summary: dict[str, Any] = {
        "epochs": epochs,
        "seeds": seeds,
        "jobs": result.workers,
        "wall_time_s": result.wall_time_s,
        "experiments": {
            f"{scene}/{sensor}": {**summarize(rows, epochs), **infos[("tabular", scene, sensor)]}
            for (scene, sensor), rows in results.items()
        },
    }
    if with_dqn:
        dqn = {("simple", s): metrics(("dqn", "simple", s)) for s in dqn_sensors}
        summary["dqn"] = _dqn_report(out, results, dqn, infos, epochs)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary


def _dqn_report(
    out: Path,
    tabular: dict[tuple[str, str], list[dict[str, Any]]],
    dqn: dict[tuple[str, str], list[dict[str, Any]]],
    infos: dict[tuple[str, str, str], dict[str, Any]],
    epochs: int,
) -> dict[str, Any]:
    """Write ``OUT/dqn_comparison.png``; the ``"dqn"`` entry of ``summary.json``."""
    _save_png(dqn_comparison_figure(tabular, dqn), out / "dqn_comparison.png")
    return {
        "input": "state",
        "figure": "dqn_comparison.png",
        "experiments": {
            f"simple/{s}": {**summarize(rows, epochs), **infos[("dqn", "simple", s)]}
            for (_, s), rows in dqn.items()
        },
    }


def _write_table2(q_table: Path, out: Path, epochs: int) -> None:
    """``OUT/table2.md``: the greedy policies of the tabular run whose ``q_table.pt`` is
    ``q_table`` (ground truth in ``simple``)."""
    from training.plots import table2_markdown

    q_state = torch.load(q_table, weights_only=False)
    policy = q_state["q"].argmax(dim=2)
    title = f"Greedy policy after {epochs} epochs, ground truth, simple scene"
    atomic_write_text(out / "table2.md", table2_markdown(policy, q_state["seeds"], title))


def _save_png(fig: Any, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write_bytes(path, buf.getvalue())
