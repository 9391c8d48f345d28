"""``torchnav bench``: frames/s of rendering and perception, env steps/s."""

from __future__ import annotations

import argparse
import json
from typing import Any

from torchnav.cli.common import CliError, add_json, add_out, out_file

HELP = "frames/s of rendering and perception, env steps/s"
DESCRIPTION = (
    "Measure the library's speed on this machine: frames/s of rendering and of the stereo "
    "and flow pipelines on each backend against a numpy reference, robot steps/s of the "
    "batched environment, env steps/s of both learners and the image sensors' cost. On a "
    "busy machine the ratios are not shown."
)
THREADS: int | None = None

#: ``bench --full``'s scaling plot without ``--out`` (:func:`training.bench.run_bench`).
BENCH_PLOT = "bench_scaling.png"


def add_arguments(b: argparse.ArgumentParser) -> None:
    """``bench``'s options."""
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
    """Measure and print the tables (or the JSON); 0."""
    from training.bench import run_bench

    if args.out is not None or args.full:  # the plot is refused before minutes of work
        out = out_file(args.out if args.out is not None else BENCH_PLOT, "--out")
    if args.out is not None and not args.full:
        raise CliError("--out: names the scaling plot of --full; add --full")
    if args.out is not None:
        result = run_bench(full=args.full, progress=not args.json, out=out)
    else:
        result = run_bench(full=args.full, progress=not args.json)
    if args.json:
        print(json.dumps(result))
        return 0
    print_tables(result)
    return 0


def print_tables(result: dict[str, Any]) -> None:
    """The text tables of :func:`training.bench.run_bench`'s result."""
    print(f"threads {result['threads']}, {result['machine']['processor']}")
    load = result["load"]
    top = str(result["ratio"]["batch"])
    rates = ", ".join(f"{b}: {v:.0f}" for b, v in result["render"].items())
    print(f"{'render':<17} frames/s  {rates}")
    for key in ("stereo", "flow"):
        for backend, table in result[key].items():
            rates = ", ".join(f"{b}: {v:.0f}" for b, v in table.items())
            ratio = f"  ({result['ratio'][key][backend]:.1f}x numpy)" if load["trusted"] else ""
            print(f"{key + ' ' + backend:<17} frames/s  {rates}{ratio}")
        print(
            f"{key + ' numpy':<17} frames/s  vectorized {result['baseline']['vectorized'][key]:.0f}"
            f", loop {result['baseline']['loop'][key]:.0f} (one frame at a time)"
        )
    for backend, table in result["env"].items():
        for sensor, rates in table.items():
            print(
                f"env {sensor} ({backend})".ljust(24)
                + " robot steps/s  "
                + ", ".join(f"N={n}: {v:.0f}" for n, v in rates.items())
            )
    learners = result["learners"]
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
    images = result.get("image_sensors", {})
    if "skipped" in images:
        print(f"image sensors not measured: {images['skipped']}")
    for sensor, costs in images.items():
        if sensor != "skipped":
            print(
                f"env {sensor}".ljust(24)
                + " ms per robot step  "
                + ", ".join(f"N={n}: {v:.1f}" for n, v in costs.items())
            )
    if not load["trusted"]:
        print(f"machine busy ({load['reason']}): ratios not shown; rerun on a quiet machine")
    else:
        print(f"ratios at batch {top} over numpy vectorized, one frame at a time, one thread")
