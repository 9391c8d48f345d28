"""Learning under perturbation: the tabular learner with perturbed stereo, flow and fused
sensors in both rooms (``torchnav learn-perturbed``, ``docs/robustness.md``).

At one moderate level of each perturbation (:data:`MODERATE`, from the robustness sweep:
where a cue degrades but does not fail) the stereo, flow and fused learners train in the
simple and complex rooms, ``seeds`` seeds batched per run as :func:`training.experiments.
train` does (the same learner, environment and metric: the path length per epoch). Each
run writes ``OUT/<perturbation>/<scene>_<sensor>/metrics.csv`` and its ``config.toml``
(the run's sections with ``[perturb]``); a run whose metrics exist with the same
configuration is reused, so a rerun after a kill continues with the runs not yet done.
Then ``OUT/summary.md`` (the mean path over the last 100 epochs per run, mean and spread
over seeds) and ``OUT/fig4_perturbed.png`` (Fig. 4's curves, one row per perturbation, one
column per room, one line per sensor).
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
import torch

from torchnav.config import EnvConfig, to_dict
from torchnav.envs.navigation import NavigationEnv
from torchnav.io import atomic_write_bytes, atomic_write_text
from torchnav.perturb import PerturbConfig
from training.plots import path_curves, smooth
from training.qlearning import QLearningConfig, TabularQLearner

__all__ = ["MODERATE", "SCENES", "SENSORS", "learn_perturbed", "run_one"]

#: The moderate level of each perturbation (``docs/robustness.md``).
MODERATE: dict[str, float] = {
    "disparity_sigma_px": 1.0,
    "disparity_step_px": 1.0,
    "flow_sigma_px": 0.2,
    "dropout": 0.15,
    "pitch_deg": 5.0,
    "height_error_cm": 1.0,
}
SCENES: tuple[str, ...] = ("simple", "complex")
SENSORS: tuple[str, ...] = ("stereo", "flow", "fused")
COLUMNS = ("seed", "epoch", "path_length_cm", "steps", "collided")


def _config_text(scene: str, sensor: str, epochs: int, seeds: Sequence[int],
                 perturb: PerturbConfig) -> str:  # fmt: skip
    return tomli_w.dumps({
        "scene": scene, "sensor": sensor, "epochs": epochs, "seeds": len(seeds),
        "seed": int(seeds[0]), "env": to_dict(EnvConfig()),
        "learning": to_dict(QLearningConfig()), "perturb": to_dict(perturb),
    })  # fmt: skip


def run_one(
    scene: str, sensor: str, perturb: PerturbConfig, epochs: int, seeds: Sequence[int],
    out: str | Path, on_epoch: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:  # fmt: skip
    """Train the tabular learner (Table 5) with ``sensor`` under ``perturb``; write
    ``out/metrics.csv`` and ``out/config.toml``; return the metrics' rows.

    The seeds train together in one batched environment; a robot's trajectory and noise
    do not depend on the others (``NavigationEnv``), so a seed's curve is the same in any
    batch.
    """
    out = Path(out)
    cfg_text = _config_text(scene, sensor, epochs, seeds, perturb)
    metrics = out / "metrics.csv"
    if metrics.exists() and (out / "config.toml").exists():
        if (out / "config.toml").read_text() == cfg_text:
            return [dict(r) for r in csv.DictReader(metrics.open())]
    env = NavigationEnv(scene, sensor, seeds=list(seeds), perturb=perturb)
    agent = TabularQLearner(list(seeds), QLearningConfig())
    obs = env.reset().state
    done_epochs = torch.zeros(len(seeds), dtype=torch.long)
    rows: list[dict[str, Any]] = []
    while bool((done_epochs < epochs).any()):
        active = done_epochs < epochs
        actions = agent.act(obs)
        res = env.step(actions)
        agent.update(obs, actions, res.reward, res.final_state, res.terminated, active)
        done = (res.terminated | res.truncated) & active
        for k in torch.nonzero(done).flatten().tolist():
            rows.append({
                "seed": int(seeds[k]), "epoch": int(done_epochs[k]),
                "path_length_cm": round(float(res.path_length[k]), 6),
                "steps": int(res.steps[k]), "collided": int(res.terminated[k]),
            })  # fmt: skip
        done_epochs += done.long()
        if on_epoch is not None and bool(done.any()):
            on_epoch(int(done.sum()))
        obs = res.observation.state
    rows.sort(key=lambda r: (r["seed"], r["epoch"]))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(COLUMNS), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(metrics, buf.getvalue())
    atomic_write_text(out / "config.toml", cfg_text)
    return rows


def _job(args: tuple[str, str, str, float, int, list[int], str]) -> tuple[str, str, str, list]:
    name, scene, sensor, level, epochs, seeds, folder = args
    torch.set_num_threads(1)
    perturb = PerturbConfig(**{name: level})  # type: ignore[arg-type]
    return name, scene, sensor, run_one(scene, sensor, perturb, epochs, seeds, folder)


def _tail_mean(rows: Sequence[dict[str, Any]], last: int = 100) -> tuple[float, float]:
    """Mean over seeds of each seed's mean path (m) over its last ``last`` epochs, and the
    seeds' standard deviation."""
    _, curves = path_curves(rows)
    per_seed = np.nanmean(curves[:, -last:], axis=1)
    return float(per_seed.mean()), float(per_seed.std())


def learn_perturbed(
    out: str | Path,
    *,
    epochs: int = 300,
    seeds: int = 4,
    levels: dict[str, float] | None = None,
    scenes: Sequence[str] = SCENES,
    sensors: Sequence[str] = SENSORS,
    jobs: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Every run of the protocol (module docstring), in parallel worker processes.

    Args:
        out: The output folder (created; its parent must exist).
        epochs: Epochs per seed.
        seeds: Seeds ``0 .. seeds - 1`` per run.
        levels: ``{perturbation: level}`` (default :data:`MODERATE`).
        scenes: The rooms.
        sensors: The sensors.
        jobs: Worker processes (default: the CPU count).
        progress: A progress bar over the runs.

    Returns:
        ``{(perturbation, scene, sensor): (mean, std)}`` of the last-100-epoch mean path (m)
        under ``"runs"``, and ``"levels"``.
    """
    from tqdm.auto import tqdm

    out = Path(out)
    out.mkdir(exist_ok=True)
    levels = dict(MODERATE if levels is None else levels)
    seed_list = list(range(seeds))
    work = [
        (name, scene, sensor, float(level), epochs, seed_list,
         str(out / name / f"{scene}_{sensor}"))
        for name, level in levels.items()
        for scene in scenes
        for sensor in sensors
    ]  # fmt: skip
    results: dict[tuple[str, str, str], list] = {}
    ctx = get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs or os.cpu_count() or 1, mp_context=ctx) as pool, \
            tqdm(total=len(work), unit="run", disable=not progress) as bar:  # fmt: skip
        for name, scene, sensor, rows in pool.map(_job, work):
            results[(name, scene, sensor)] = rows
            bar.update(1)
    runs = {key: _tail_mean(rows) for key, rows in results.items()}
    atomic_write_text(out / "summary.md", _summary(runs, levels, scenes, sensors, epochs, seeds))
    atomic_write_bytes(out / "fig4_perturbed.png", _figure(results, levels, scenes, sensors))
    return {"runs": runs, "levels": levels}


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
