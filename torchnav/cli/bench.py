"""``torchnav bench``: frames/s of rendering and perception, env steps/s."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from torchnav.cli.common import CliError, add_json, add_out, out_file

HELP = "frames/s of rendering and perception, env steps/s"
DESCRIPTION = (
    "Measure the library's speed on this machine (one torch thread unless --threads: on a "
    "shared machine extra threads wait on each other): frames/s of rendering and of the stereo "
    "and flow pipelines on each backend against a numpy reference, robot steps/s of the "
    "batched environment, env steps/s of both learners and the image sensors' cost. On a "
    "busy machine the ratios are not shown."
)

#: ``bench --full``'s scaling plot without ``--out`` (:func:`training.bench.run_bench`).
BENCH_PLOT = "bench_scaling.png"


def add_arguments(b: argparse.ArgumentParser) -> None:
    add_json(b, "the results as JSON on stdout", "a table")
    b.add_argument(
        "--full",
        action="store_true",
        help="also 100x100, 200x200, batches 1024, 4096 and the scaling plot "
        "(default: 50x50, batches up to 256)",
    )
    add_out(
        b,
        f"the scaling plot of --full (default {BENCH_PLOT} in the current folder)",
        folder=False,
        metavar="PNG",
    )


def run(args: argparse.Namespace) -> int:
    """Measure, printing each table as soon as it is measured (or the JSON at the end); 0."""
    from training.bench import run_bench

    if args.out is not None or args.full:  # the plot is refused before minutes of work
        out = out_file(args.out if args.out is not None else BENCH_PLOT, "--out")
    if args.out is not None and not args.full:
        raise CliError("--out: names the scaling plot of --full; add --full")
    kwargs: dict[str, Any] = {} if args.json else {"on_table": print_table}
    if args.out is not None:
        kwargs["out"] = out
    result = run_bench(full=args.full, progress=not args.json, **kwargs)
    if args.json:
        print(json.dumps(result))
    return 0


def _rates(table: dict[str, float], prefix: str = "") -> str:
    return ", ".join(f"{prefix}{key}: {value:.0f}" for key, value in table.items())


def print_table(name: str, result: dict[str, Any]) -> None:
    """Print the table of part ``name`` of :func:`training.bench.run_bench` as soon as it
    is measured (its ``on_table``); ``start`` says first whether the machine is busy."""
    if name == "start":
        print(f"threads {result['threads']}, {result['machine']['processor']}")
        early = result["early_load"]
        if early["busy"]:
            print(f"machine busy ({early['reason']}): the rates will be low and may not compare")
    elif name == "perception":
        print(f"{'render':<17} frames/s  {_rates(result['render'])}")
        for key in ("stereo", "flow"):
            for backend, table in result[key].items():
                print(f"{key + ' ' + backend:<17} frames/s  {_rates(table)}")
            base = result["baseline"]
            print(
                f"{key + ' numpy':<17} frames/s  vectorized {base['vectorized'][key]:.0f}, "
                f"loop {base['loop'][key]:.0f} (one frame at a time)"
            )
    elif name == "env":
        for backend, table in result["env"].items():
            for sensor, rates in table.items():
                print(
                    f"env {sensor} ({backend})".ljust(24) + f" robot steps/s  {_rates(rates, 'N=')}"
                )
    elif name == "perturbed":
        _print_perturbed(result["perturbed"])
    elif name == "image_sensors":
        _print_image_sensors(result["image_sensors"])
    elif name == "learners":
        _print_learners(result["learners"])
    elif name == "done":
        _print_verdict(result)
    sys.stdout.flush()


def _print_perturbed(perturbed: dict[str, Any]) -> None:
    """ms per robot step of each sensor unperturbed, and each moderate perturbation's cost
    over it (the levels of ``learn-perturbed``)."""
    for sensor, table in perturbed["ms"].items():
        base = ", ".join(f"N={n}: {v:.3f}" for n, v in table["none"].items())
        print(f"env {sensor} unperturbed".ljust(24) + f" ms per robot step  {base}")
        for name, ratios in perturbed["ratio"][sensor].items():
            figures = ", ".join(f"N={n}: {v:.2f}x" for n, v in ratios.items())
            print(f"  {name}".ljust(24) + f" over unperturbed  {figures}")


def _print_image_sensors(images: dict[str, Any]) -> None:
    if "skipped" in images:
        print(f"image sensors not measured: {images['skipped']}")
    for sensor, costs in images.items():
        if sensor != "skipped":
            print(
                f"env {sensor}".ljust(24)
                + " ms per robot step  "
                + ", ".join(f"N={n}: {v:.1f}" for n, v in costs.items())
            )


def _print_learners(learners: dict[str, Any]) -> None:
    print(
        f"{'tabular, 4 seeds':<24} env steps/s  {learners['tabular']['steps_per_s']:.0f} "
        f"({learners['tabular']['steps_per_cpu_s']:.0f} per CPU second)"
    )
    if "skipped" in learners["dqn"]:
        print(f"DQN not measured: {learners['dqn']['skipped']}")
    for n, item in learners["dqn"].items():
        if n != "skipped":
            print(
                f"DQN, N={n}".ljust(24)
                + f" env steps/s  {item['steps_per_s']:.0f} "
                + f"({item['steps_per_cpu_s']:.0f} per CPU second)"
            )


def _print_verdict(result: dict[str, Any]) -> None:
    """The ratios over numpy, or why they are not shown (the whole run's load report)."""
    load = result["load"]
    if not load["trusted"]:
        print(f"machine busy ({load['reason']}): ratios not shown; rerun on a quiet machine")
        return
    top = result["ratio"]["batch"]
    for key in ("stereo", "flow"):
        ratios = ", ".join(f"{b} {r:.1f}x numpy" for b, r in result["ratio"][key].items())
        print(f"{key + ' ratios':<17} {ratios}")
    print(f"ratios at batch {top} over numpy vectorized, one frame at a time, one thread")
