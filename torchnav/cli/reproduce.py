"""``torchnav reproduce``: the paper's six experiments, Fig. 4 and Table 2."""

from __future__ import annotations

import argparse
from typing import Any

from torchnav.cli.common import CliError, add_config, add_count, add_out, add_quiet, interrupted

HELP = "the paper's six experiments, Fig. 4 and Table 2"
DESCRIPTION = (
    "Run the paper's six experiments into DIR. Rerunning the same command reuses the "
    "finished experiments and resumes the interrupted ones (Ctrl-C stops them at a "
    "checkpoint)."
)


def add_arguments(rp: argparse.ArgumentParser) -> None:
    """``reproduce``'s options; the protocols' numbers are :mod:`training.reproduce`'s."""
    from training.reproduce import DEFAULT_EPOCHS, DEFAULT_SEEDS, FULL_EPOCHS, FULL_SEEDS

    add_out(rp, "folder for the runs, fig4.png, table2.md and summary.json")
    add_count(rp, "--epochs", None, "epochs per seed",
              f"default {DEFAULT_EPOCHS}, or {FULL_EPOCHS} with --full")  # fmt: skip
    add_count(rp, "--seeds", None, "seeds per experiment",
              f"default {DEFAULT_SEEDS}, or {FULL_SEEDS} with --full")  # fmt: skip
    rp.add_argument(
        "--full",
        action="store_true",
        help=f"the paper's protocol: {FULL_EPOCHS} epochs x {FULL_SEEDS} seeds; --epochs and "
        "--seeds still override it, and the summary says so (default: the quick protocol)",
    )
    add_quiet(rp)
    add_config(
        rp,
        "the env, stereo, flow, perturb and learning sections of a run's config.toml for "
        "every experiment (its scene, sensor, epochs and seeds are the experiments' own; "
        "default: the paper's values)",
        "override one dotted key of every experiment after --config, e.g. "
        "flow.no_ground=far (the paper's rule); repeatable (default: none)",
    )
    rp.add_argument(
        "--with-dqn",
        action="store_true",
        help="also train DQN (state input) in simple with gt, stereo, flow: "
        "dqn_comparison.png (default: tabular only)",
    )


def base_config(args: argparse.Namespace) -> dict[str, Any] | None:
    """The experiments' shared configuration from ``--config`` and ``--set`` (a run's
    ``config.toml`` table without the keys each experiment sets), ``None`` without them."""
    from torchnav.config import ConfigError, read_config, to_dict
    from training.qlearning import TrainConfig

    if args.config is None and not args.set:
        return None
    try:
        table = to_dict(read_config(TrainConfig, args.config, args.set, ignore=("learner",)))
    except ConfigError as err:
        raise CliError(str(err)) from None
    for key in ("scene", "sensor", "epochs", "seeds", "seed"):  # each experiment's own
        table.pop(key, None)
    return table


def run(args: argparse.Namespace) -> int:
    """Run (or finish) the experiments and print their summary; 0."""
    from training.reproduce import reproduce
    from training.runs import Interrupted, RunError

    base = base_config(args)
    try:
        summary = reproduce(
            args.out, epochs=args.epochs, seeds=args.seeds, full=args.full,
            progress=not args.quiet, with_dqn=args.with_dqn, base=base,
        )  # fmt: skip
    except RunError as err:
        raise CliError(str(err)) from None
    except Interrupted as stop:
        command = ["torchnav", "reproduce", "--out", args.out]
        command += [f"--epochs={args.epochs}"] * (args.epochs is not None)
        command += [f"--seeds={args.seeds}"] * (args.seeds is not None)
        command += [f"--config={args.config}"] * (args.config is not None)
        command += [f"--set={item}" for item in args.set or ()]
        flags = (("--full", args.full), ("--with-dqn", args.with_dqn), ("--quiet", args.quiet))
        command += [flag for flag, on in flags if on]
        return interrupted(stop, "finished experiments are kept, the others checkpointed", command)
    print_summary(args, summary)
    print(f"wrote {args.out}")
    return 0


def print_summary(args: argparse.Namespace, summary: dict[str, Any]) -> None:
    """One line per experiment: the mean path over the last ``min(100, epochs)`` epochs and
    the first epoch whose 20-epoch mean reaches 5 m (``never``; ``n/a`` below 20 epochs),
    after a line stating the protocol, and that it is not the paper's where ``--full``
    was overridden."""
    from training.reproduce import FULL_EPOCHS, FULL_SEEDS

    epochs, seeds = int(summary["epochs"]), int(summary["seeds"])
    protocol = f"protocol: {epochs} epochs x {seeds} seeds per experiment"
    if args.full and (args.epochs is not None or args.seeds is not None):
        protocol += (
            f" (--full overridden by --epochs/--seeds: not the paper's "
            f"{FULL_EPOCHS} epochs x {FULL_SEEDS} seeds)"
        )
    print(protocol)
    last = min(100, epochs)
    items = list(summary["experiments"].items())
    items += [(f"dqn {n}", i) for n, i in summary.get("dqn", {}).get("experiments", {}).items()]
    for name, item in items:
        first = item["first_epoch_mean20_5m"]
        if first is not None:
            reaches = f"at epoch {first}"
        else:
            reaches = "never" if epochs >= 20 else "n/a (needs 20 epochs)"
        print(
            f"{name:<16} mean path (last {last} epochs) "
            f"{item['mean_path_last100_cm'] / 100:6.2f} m  "
            f"reaches 5 m (20-epoch mean) {reaches}  ({item['wall_time_s']:.0f} s)"
        )
