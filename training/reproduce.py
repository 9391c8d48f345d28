"""The paper's six experiments: simple and complex scenes x ground truth, stereo and flow.

:func:`reproduce` trains each experiment with :func:`training.experiments.train` into
``OUT/<scene>_<sensor>/``, then writes ``OUT/fig4.png`` (path length per epoch, mean and
spread over seeds, the paper's panel layout), ``OUT/table2.md`` (the greedy policy per state
for ground truth in the simple scene) and ``OUT/summary.json``.

Experiments run in parallel worker processes (one torch thread each, as many workers as
CPU cores, at most six). A finished experiment whose folder holds the same configuration is
reused, an interrupted one is resumed from its checkpoint, so rerunning the command after
a kill continues where it stopped.
"""

from __future__ import annotations

import json
import os
import queue
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import torch

from torchnav.io import atomic_write_bytes, atomic_write_text
from torchnav.scene import load_scene
from training.experiments import (
    CHECKPOINT,
    RunError,
    TrainConfig,
    config_from_toml_text,
    read_metrics,
    train,
)

__all__ = [
    "DEFAULT_EPOCHS",
    "DEFAULT_SEEDS",
    "EXPERIMENTS",
    "FULL_EPOCHS",
    "reproduce",
    "summarize",
]

EXPERIMENTS: tuple[tuple[str, str], ...] = tuple(
    (scene, sensor) for scene in ("simple", "complex") for sensor in ("gt", "stereo", "flow")
)
#: Default budget (``torchnav reproduce`` without options).
DEFAULT_EPOCHS = 100
DEFAULT_SEEDS = 2
#: The paper's protocol (``--full``).
FULL_EPOCHS = 500
FULL_SEEDS = 4


#: Milliseconds an environment step with the learner takes per sensor (4 robots, the native
#: kernels; measured in the README's ``--full`` run): only their order is used.
_STEP_COST = {"flow": 1.4, "stereo": 0.6, "gt": 0.43}


def _expected_cost(item: tuple[tuple[str, str], TrainConfig]) -> tuple[float, int]:
    """Sort key starting the costliest experiments first (flow, then stereo, ``simple``
    before ``complex``, whose epochs are shorter), so that the workers finish together."""
    (scene, sensor), _ = item
    return (-_STEP_COST[sensor], 0 if scene == "simple" else 1)


def _run_one(config: TrainConfig, folder: str, progress_queue: Any) -> dict[str, Any]:
    torch.set_num_threads(1)
    path = Path(folder)
    done = path / "run.json"
    cfg = path / "config.toml"
    if done.exists() and cfg.exists() and config_from_toml_text(cfg.read_text()) == config:
        info = json.loads(done.read_text())
        if progress_queue is not None:
            progress_queue.put(config.epochs * config.seeds)
        return info
    resume = (path / CHECKPOINT).exists()

    def on_epoch(n: int) -> None:
        if progress_queue is not None:
            progress_queue.put(n)

    result = train(config, path, resume=resume, progress=False, on_epoch=on_epoch)
    info = {"wall_time_s": result.wall_time, "env_steps": result.env_steps}
    atomic_write_text(done, json.dumps(info))
    return info


def summarize(rows: list[dict[str, Any]], epochs: int) -> dict[str, Any]:
    """Mean path length over the last 100 epochs and the first epoch whose 20-epoch mean
    (of the seed-averaged curve) reaches 5 m (``None`` if never)."""
    seeds = sorted({r["seed"] for r in rows})
    curve = torch.zeros(epochs, dtype=torch.float64)
    for r in rows:
        curve[r["epoch"]] += r["path_length_cm"] / len(seeds)
    last = curve[-min(100, epochs) :]
    first = None
    for t in range(19, epochs):
        if float(curve[t - 19 : t + 1].mean()) >= 500.0:
            first = t
            break
    return {
        "mean_path_last100_cm": float(last.mean()),
        "first_epoch_mean20_5m": first,
        "collision_rate_last100": sum(
            r["collided"] for r in rows if r["epoch"] >= epochs - min(100, epochs)
        )
        / (len(seeds) * min(100, epochs)),
    }


def reproduce(
    out: str | Path,
    epochs: int | None = None,
    seeds: int | None = None,
    full: bool = False,
    progress: bool = True,
    jobs: int | None = None,
    experiments: tuple[tuple[str, str], ...] = EXPERIMENTS,
    with_dqn: bool = False,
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
        with_dqn: Also train the DQN learner (:func:`training.dqn.reproduce_dqn`: state
            input, ``simple`` with gt, stereo and flow, into ``OUT/dqn_simple_<sensor>/``),
            write ``dqn_comparison.png`` and add a ``"dqn"`` entry to ``summary.json``.
    """
    from tqdm.auto import tqdm

    from training.plots import fig4, table2_markdown

    epochs = epochs or (FULL_EPOCHS if full else DEFAULT_EPOCHS)
    seeds = seeds or (FULL_SEEDS if full else DEFAULT_SEEDS)
    out = Path(out)
    if not out.parent.exists():
        raise RunError(f"out: folder {out.parent} does not exist")
    if out.exists() and not out.is_dir():
        raise RunError(f"out: {out} exists and is not a folder")
    configs = {
        (scene, sensor): TrainConfig(scene=scene, sensor=sensor, epochs=epochs, seeds=seeds, seed=0)
        for scene, sensor in experiments
    }
    for (scene, sensor), config in configs.items():  # refuse a folder of another run first
        cfg = out / f"{scene}_{sensor}" / "config.toml"
        if cfg.exists() and config_from_toml_text(cfg.read_text()) != config:
            raise RunError(
                f"out: {cfg.parent} holds a run with another configuration; choose another --out"
            )
    out.mkdir(exist_ok=True)
    jobs = jobs or min(os.cpu_count() or 1, len(configs))
    start = time.perf_counter()
    infos: dict[tuple[str, str], dict[str, Any]] = {}
    ctx = get_context("spawn")
    with ctx.Manager() as manager:
        q = manager.Queue()
        bar = tqdm(
            total=epochs * seeds * len(configs),
            unit="epoch",
            desc="reproduce",
            disable=not progress,
        )
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            futures = {
                pool.submit(_run_one, config, str(out / f"{scene}_{sensor}"), q): (scene, sensor)
                for (scene, sensor), config in sorted(configs.items(), key=_expected_cost)
            }
            pending = set(futures)
            while pending:
                try:
                    while True:
                        bar.update(q.get(timeout=0.2))
                except queue.Empty:
                    pass
                for fut in [f for f in pending if f.done()]:
                    pending.discard(fut)
                    infos[futures[fut]] = fut.result()
        while not q.empty():
            bar.update(q.get())
        bar.close()

    results = {key: read_metrics(out / f"{key[0]}_{key[1]}" / "metrics.csv") for key in configs}
    scenes = {sc: load_scene(sc) for sc in dict.fromkeys(s for s, _ in configs)}
    fig = fig4(results, scenes)
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write_bytes(out / "fig4.png", buf.getvalue())

    if ("simple", "gt") in configs:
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
        "wall_time_s": time.perf_counter() - start,
        "experiments": {},
    }
    for (scene, sensor), rows in results.items():
        item = summarize(rows, epochs)
        item.update(infos[(scene, sensor)])
        summary["experiments"][f"{scene}/{sensor}"] = item
    if with_dqn:
        from training.dqn import reproduce_dqn

        summary["dqn"] = reproduce_dqn(out, epochs, seeds, results, progress=progress, jobs=jobs)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary
