"""``torchnav learn-perturbed``: the learners under one moderate level of each
perturbation."""

from __future__ import annotations

import argparse

from torchnav.cli.common import CliError, add_count, add_out, add_quiet, interrupted

HELP = "stereo, flow and fused learners under each perturbation"
DESCRIPTION = (
    "Train the stereo, flow and fused learners under one moderate level of each "
    "perturbation into DIR (one run per perturbation, scene and sensor), then write "
    "summary.md and fig4_perturbed.png. Rerunning the same command reuses the finished runs; "
    "--report writes the summary and the figure of the runs finished so far without training."
)


def add_arguments(lp: argparse.ArgumentParser) -> None:
    add_out(lp, "folder for the runs, summary.md and fig4_perturbed.png; finished runs in it "
            "are reused")  # fmt: skip
    add_count(lp, "--epochs", 300, "epochs per seed")
    add_count(lp, "--seeds", 4, "seeds per run")
    add_count(lp, "--jobs", None, "worker processes", "default: CPU count")
    add_quiet(lp)
    lp.add_argument("--report", action="store_true",
                    help="only write summary.md and fig4_perturbed.png from the runs finished "
                    "in DIR, of the study DIR's sweep.toml records (--epochs and --seeds are "
                    "not read; the others read \"not run\"); trains nothing")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Train the runs and print each one's mean path; 0."""
    from training.perturbed import learn_perturbed, report
    from training.runs import Interrupted, RunError

    try:
        if args.report:
            result = report(args.out)
        else:
            result = learn_perturbed(args.out, epochs=args.epochs, seeds=args.seeds,
                                     jobs=args.jobs, progress=not args.quiet)  # fmt: skip
    except RunError as err:
        raise CliError(str(err)) from None
    except Interrupted as stop:
        command = ["torchnav", "learn-perturbed", "--out", args.out, f"--epochs={args.epochs}",
                   f"--seeds={args.seeds}"] + ["--quiet"] * args.quiet  # fmt: skip
        command += [f"--jobs={args.jobs}"] * (args.jobs is not None)
        return interrupted(stop, "finished runs are kept, the others checkpointed", command)
    for (name, scene, sensor), (mean, half) in result["runs"].items():
        ci = "" if half is None else f" +- {half:.2f} (95 % t)"
        print(f"{name:<20} {scene:<8} {sensor:<7} mean path (last 100 epochs) {mean:6.2f} m{ci}")
    print(f"wrote {args.out}")
    return 0
