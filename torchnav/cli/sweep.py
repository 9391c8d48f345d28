"""``torchnav sweep``: a grid of training runs over configuration keys."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from torchnav.cli.common import CliError, add_out, add_quiet, interrupted, positive_int

HELP = "a grid of training runs over configuration keys, on this machine or Ray"
DESCRIPTION = (
    "Train one run per cell of SPEC's grid into DIR/<cell>/ (docs/sweeps.md), then write "
    "DIR/sweep.csv, summary.md (mean and 95 % t-interval over seeds) and sweep.png. "
    "Rerunning the same command skips finished cells and resumes interrupted ones; a cell "
    "that fails is reported and the others go on."
)


def add_arguments(sw: argparse.ArgumentParser) -> None:
    sw.add_argument(
        "spec",
        metavar="SPEC.toml",
        help="the sweep: epochs, seeds, an optional [base] configuration (a run's "
        "config.toml) and a [grid] (or [[grid]] tables) of dotted keys with lists of values",
    )
    add_out(sw, "folder for the cells' run folders and the results")
    sw.add_argument(
        "--backend",
        default="local",
        metavar="NAME",
        help="local: worker processes on this machine; ray: one Ray task per cell with one "
        "CPU each, needs the ray extra (default local)",
    )
    sw.add_argument(
        "--ray-address",
        metavar="ADDR",
        help="with --backend ray: a running Ray cluster, HOST:PORT (ray start --head prints "
        "it), ray://HOST:PORT or auto (default: start a local Ray for the sweep)",
    )
    sw.add_argument(
        "--workers",
        type=positive_int,
        metavar="N",
        help="cells trained at once, at most (default: local, the CPU count; ray, as many "
        "as the cluster's CPUs take, and a local Ray gets N CPUs)",
    )
    add_quiet(sw)


def cells_done(spec: Any, out: str) -> int:
    """Cells of ``spec`` whose finished runs are in ``out`` already (those a run skips)."""
    from training.runs import finished_info

    return sum(finished_info(cell.experiment(Path(out))) is not None for cell in spec.cells())


def run(args: argparse.Namespace) -> int:
    """Run the sweep, print each cell's mean path and a summary line; 0."""
    from torchnav.config import ConfigError
    from training.runs import Interrupted, RunError
    from training.sweep import load_spec, run_sweep

    try:
        spec = load_spec(args.spec)
        before = cells_done(spec, args.out)
        result = run_sweep(
            spec, args.out, backend=args.backend, workers=args.workers,
            address=args.ray_address, progress=not args.quiet,
        )  # fmt: skip
    except (RunError, ConfigError) as err:
        raise CliError(str(err)) from None
    except Interrupted as stop:
        command = ["torchnav", "sweep", args.spec, "--out", args.out]
        command += [f"--backend={args.backend}"] * (args.backend != "local")
        command += [f"--ray-address={args.ray_address}"] * (args.ray_address is not None)
        command += [f"--workers={args.workers}"] * (args.workers is not None)
        command += ["--quiet"] * args.quiet
        others = "checkpointed" if args.backend == "local" else "start again"
        return interrupted(stop, f"finished cells are kept, the others {others}", command)
    late = min(spec.late_epochs, spec.epochs)
    for cell in result.cells:
        rows = [r for r in result.rows if r["cell"] == cell.folder]
        if rows:
            mean = sum(r["late_mean_path_cm"] for r in rows) / len(rows) / 100
            print(f"{cell.folder}  mean path (last {late} epochs) {mean:.2f} m")
    if result.failures:
        raise CliError(result.failure_message())
    wrote = f"wrote {Path(args.out) / 'sweep.csv'}, summary.md and sweep.png"
    each = f"{spec.seeds} seeds x {spec.epochs} epochs"
    if before == len(result.cells):
        print(f"all {before} cells already done ({each} each); {wrote}")
    else:
        done = f"swept {len(result.cells) - before} of {len(result.cells)} cells x {each}"
        print(
            f"{done} in {result.wall_time_s:.1f} s ({result.backend}, {result.workers} at "
            f"once; {before} already done); {wrote}"
        )
    return 0
