"""The paper's six experiments: simple and complex scenes x ground truth, stereo and flow.

:func:`reproduce` trains each experiment with the tabular learner
(:func:`training.qlearning.train`) into ``OUT/<scene>_<sensor>/`` and, ``with_dqn``, the DQN
(:func:`training.dqn.train_dqn`) in ``simple`` for each sensor into
``OUT/dqn_simple_<sensor>/``. It then writes ``OUT/fig4.png`` (path length per epoch, mean
and spread over seeds, the paper's panel layout), ``OUT/table2.md`` (the greedy policy per
state for ground truth in the simple scene), ``OUT/summary.json`` and, with the DQN,
``OUT/dqn_comparison.png``.

Experiments run in parallel worker processes (:func:`training.runs.run_experiments`: one
torch thread each, as many workers as CPU cores, at most one per experiment). A finished
experiment whose folder holds the same configuration is reused, an interrupted one is
resumed from its checkpoint, so rerunning the command after a kill or a Ctrl-C continues
where it stopped.
"""

from __future__ import annotations

import io
import json
import os
import time
from pathlib import Path
from typing import Any

import torch

from torchnav.io import atomic_write_bytes, atomic_write_text
from torchnav.scene import load_scene
from training import runs
from training.dqn import DQNTrainConfig, dqn_comparison_figure, train_dqn
from training.qlearning import TrainConfig, train
from training.runs import Experiment, RunConfig, RunError, read_metrics, summarize

__all__ = [
    "DEFAULT_EPOCHS",
    "DEFAULT_SEEDS",
    "DQN_SENSORS",
    "EXPERIMENTS",
    "FULL_EPOCHS",
    "FULL_SEEDS",
    "reproduce",
    "summarize",
]

EXPERIMENTS: tuple[tuple[str, str], ...] = tuple(
    (scene, sensor) for scene in ("simple", "complex") for sensor in ("gt", "stereo", "flow")
)
#: Sensors of the DQN runs of ``with_dqn`` (all in ``simple``, state input).
DQN_SENSORS: tuple[str, ...] = ("gt", "stereo", "flow")
#: Default budget (``torchnav reproduce`` without options).
DEFAULT_EPOCHS = 100
DEFAULT_SEEDS = 2
#: The paper's protocol (``--full``).
FULL_EPOCHS = 500
FULL_SEEDS = 4


#: Milliseconds an environment step with the learner takes per sensor (4 robots, the native
#: kernels; measured in the README's ``--full`` run): only their order is used.
_STEP_COST = {"flow": 1.4, "stereo": 0.6, "gt": 0.43}


def _expected_cost(item: tuple[str, Experiment]) -> tuple[int, float, int]:
    """Sort key starting the costliest experiments first (DQN, then flow, then stereo,
    ``simple`` before ``complex``, whose epochs are shorter), so that the workers finish
    together."""
    _, exp = item
    dqn = isinstance(exp.config, DQNTrainConfig)
    return (
        0 if dqn else 1,
        -_STEP_COST[exp.config.sensor],
        0 if exp.config.scene == "simple" else 1,
    )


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
) -> dict[str, Any]:
    """Run the six experiments and write ``fig4.png``, ``table2.md``, ``summary.json``.

    Args:
        out: Output folder (its parent must exist).
        epochs: Epochs per seed (default :data:`DEFAULT_EPOCHS`, or 500 with ``full``).
        seeds: Seeds per experiment (default :data:`DEFAULT_SEEDS`, or 4 with ``full``).
        full: The paper's protocol (500 epochs, 4 seeds) unless overridden.
        progress: Show a progress bar over all epochs of all experiments.
        jobs: Worker processes (default: CPU count, at most the number of experiments).
        experiments: ``(scene, sensor)`` pairs to run.
        with_dqn: Also train the DQN learner (default :class:`training.dqn.DQNConfig`: state
            input) in ``simple`` with each of ``dqn_sensors`` into
            ``OUT/dqn_simple_<sensor>/``, write ``dqn_comparison.png`` and add a ``"dqn"``
            entry to ``summary.json``.
        dqn_sensors: The sensors of the DQN runs (default :data:`DQN_SENSORS`).

    Returns:
        The content of ``summary.json``.

    Raises:
        RunError: ``out`` unusable, or one of its experiment folders holds a run with
            another configuration.
        training.runs.Interrupted: SIGINT or SIGTERM; finished experiments are kept, the
            others resume from their checkpoints when called again with the same arguments.
    """
    from training.plots import fig4, table2_markdown

    epochs = epochs or (FULL_EPOCHS if full else DEFAULT_EPOCHS)
    seeds = seeds or (FULL_SEEDS if full else DEFAULT_SEEDS)
    out = Path(out)
    if not out.parent.exists():
        raise RunError(f"out: folder {out.parent} does not exist")
    if out.exists() and not out.is_dir():
        raise RunError(f"out: {out} exists and is not a folder")
    todo: dict[str, Experiment] = {
        f"{scene}_{sensor}": Experiment(
            train,
            TrainConfig(scene=scene, sensor=sensor, epochs=epochs, seeds=seeds),
            out / f"{scene}_{sensor}",
        )
        for scene, sensor in experiments
    }
    if with_dqn:
        for sensor in dqn_sensors:
            config = DQNTrainConfig(scene="simple", sensor=sensor, epochs=epochs, seeds=seeds)
            todo[f"dqn_simple_{sensor}"] = Experiment(
                train_dqn, config, out / f"dqn_simple_{sensor}"
            )
    for exp in todo.values():  # refuse a folder of another run first
        _check_folder(exp.folder, exp.config)
    out.mkdir(exist_ok=True)
    jobs = jobs or min(os.cpu_count() or 1, len(todo))
    start = time.perf_counter()
    infos = runs.run_experiments(
        dict(sorted(todo.items(), key=_expected_cost)), jobs, progress, desc="reproduce"
    )
    wall_time = time.perf_counter() - start

    results = {key: read_metrics(out / f"{key[0]}_{key[1]}" / "metrics.csv") for key in experiments}
    scenes = {sc: load_scene(sc) for sc in dict.fromkeys(s for s, _ in experiments)}
    _save_png(fig4(results, scenes), out / "fig4.png")
    if ("simple", "gt") in experiments:
        q_state = torch.load(out / "simple_gt" / "q_table.pt", weights_only=False)
        policy = q_state["q"].argmax(dim=2)
        atomic_write_text(
            out / "table2.md",
            table2_markdown(
                policy,
                q_state["seeds"],
                f"Greedy policy after {epochs} epochs, ground truth, simple scene",
            ),
        )
    summary: dict[str, Any] = {
        "epochs": epochs,
        "seeds": seeds,
        "jobs": jobs,
        "wall_time_s": wall_time,
        "experiments": {
            f"{scene}/{sensor}": {**summarize(rows, epochs), **infos[f"{scene}_{sensor}"]}
            for (scene, sensor), rows in results.items()
        },
    }
    if with_dqn:
        dqn = {
            ("simple", s): read_metrics(out / f"dqn_simple_{s}" / "metrics.csv")
            for s in dqn_sensors
        }
        _save_png(dqn_comparison_figure(results, dqn), out / "dqn_comparison.png")
        summary["dqn"] = {
            "input": "state",
            "figure": "dqn_comparison.png",
            "experiments": {
                f"simple/{s}": {**summarize(rows, epochs), **infos[f"dqn_simple_{s}"]}
                for (_, s), rows in dqn.items()
            },
        }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary


def _check_folder(folder: Path, config: RunConfig) -> None:
    """Refuse an experiment folder that holds a run of another configuration."""
    if not (folder / runs.CONFIG).exists():
        return
    try:
        same = runs.same_run(runs.load_run_config(folder, (type(config),)), config)
    except RunError:
        same = False
    if not same:
        raise RunError(
            f"out: {folder} holds a run with another configuration; choose another --out"
        )


def _save_png(fig: Any, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write_bytes(path, buf.getvalue())
