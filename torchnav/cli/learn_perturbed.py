"""``torchnav learn-perturbed``: the learners under one moderate level of each
perturbation."""

from __future__ import annotations

import argparse

from torchnav.cli.common import CliError, add_count, add_out, add_quiet, interrupted

HELP = "stereo, flow and fused learners under each perturbation"
DESCRIPTION = (
    "Train the stereo, flow and fused learners under one moderate level of each "
    "perturbation into DIR (one run per perturbation, scene and sensor), then write "
    "summary.md and fig4_perturbed.png. Rerunning the same command reuses the finished runs."
)


def add_arguments(lp: argparse.ArgumentParser) -> None:
    add_out(lp, "folder for the runs, summary.md and fig4_perturbed.png; finished runs in it "
            "are reused")  # fmt: skip
    add_count(lp, "--epochs", 300, "epochs per seed")
    add_count(lp, "--seeds", 4, "seeds per run")
    add_count(lp, "--jobs", None, "worker processes", "default: CPU count")
    add_quiet(lp)


def run(args: argparse.Namespace) -> int:
    """Train the runs and print each one's mean path; 0."""
    from training.perturbed import learn_perturbed
    from training.runs import Interrupted, RunError

    try:
        result = learn_perturbed(
            args.out, epochs=args.epochs, seeds=args.seeds, jobs=args.jobs, progress=not args.quiet
        )
    except RunError as err:
        raise CliError(str(err)) from None
    except Interrupted as stop:
        command = ["torchnav", "learn-perturbed", "--out", args.out, f"--epochs={args.epochs}",
                   f"--seeds={args.seeds}"] + ["--quiet"] * args.quiet  # fmt: skip
        command += [f"--jobs={args.jobs}"] * (args.jobs is not None)
        return interrupted(stop, "finished runs are kept, the others checkpointed", command)
    for (name, scene, sensor), (mean, std) in result["runs"].items():
        print(f"{name:<20} {scene:<8} {sensor:<7} mean path (last 100 epochs) {mean:6.2f} m "
              f"+- {std:.2f}")  # fmt: skip
    print(f"wrote {args.out}")
    return 0
