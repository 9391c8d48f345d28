"""``torchnav train``: the tabular Q-learner, or a DQN, into a run folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from torchnav.cli.common import (
    CliError,
    add_config,
    add_out,
    add_quiet,
    interrupted,
    nonneg_int,
    positive_int,
    scene_arg,
    scene_help,
)

HELP = "train the tabular Q-learner (or a DQN)"
DESCRIPTION = (
    "Train a learner into DIR. With --resume the run's configuration comes from DIR; of the "
    "options given, only a higher --epochs (training continues) and --checkpoint-every may "
    "differ from it. The configuration is --config's file, then the options named, then "
    "each --set."
)

#: The options that are another spelling of one dotted key of the run's configuration
#: (``--epochs 30`` is ``--set epochs=30``): option -> (key, argparse keywords, help).
ALIASES: dict[str, tuple[str, dict[str, Any], str]] = {
    "--scene": ("scene", {}, "the scene: {scenes}"),
    "--sensor": ("sensor", {"choices": ()}, "where the robot's distances come from (gt: the "
                 "ground truth; fused: stereo and flow fused per direction; the -image sensors "
                 "measure in rendered images, the extra 'images')"),
    "--epochs": ("epochs", {"type": positive_int}, "epochs per seed"),
    "--seeds": ("seeds", {"type": positive_int}, "seeds SEED, SEED+1, ..."),
    "--seed": ("seed", {"type": nonneg_int}, "the first seed"),
    "--checkpoint-every": ("checkpoint_every", {"type": positive_int, "metavar": "STEPS"},
                           "environment steps between checkpoints"),
    "--dqn-input": ("dqn.input", {"choices": ["state", "distances"]}, "DQN input: the one-hot "
                    "state index or the three scaled distances (only with --learner dqn)"),
    "--dqn-epsilon": ("dqn.epsilon_meaning", {"choices": ["paper", "exploration"]}, "DQN "
                      "exploration: the paper's (greedy with probability 0.7) or the standard "
                      "annealed one (random 1.0 -> 0.05 over 10 000 frames) (only with "
                      "--learner dqn)"),
}  # fmt: skip


def key_default(config: Any, key: str) -> Any:
    """The value of dotted ``key`` in ``config`` (a configuration's default, for help)."""
    for part in key.split("."):
        config = getattr(config, part)
    return config


def dest(option: str) -> str:
    """argparse's attribute name of ``option``."""
    return option.lstrip("-").replace("-", "_")


def add_arguments(t: argparse.ArgumentParser) -> None:
    """``train``'s options; an alias's help names its key and the key's default."""
    from torchnav.sensors import SENSOR_NAMES
    from training.dqn import DQNTrainConfig

    defaults = DQNTrainConfig()
    add_config(
        t,
        "a run's configuration in the format of its config.toml (any subset of keys; "
        "default: every key's default)",
        "override one dotted key, e.g. env.turn_deg=20 or perturb.flow_sigma_px=0.2; "
        "repeatable (default: none)",
    )
    for option, (key, kwargs, text) in ALIASES.items():
        if kwargs.get("choices") == ():
            kwargs = {**kwargs, "choices": list(SENSOR_NAMES)}
        t.add_argument(
            option, default=None, **kwargs,
            help=f"{text.format(scenes=scene_help())} (the key {key}; default "
            f"{key_default(defaults, key)})",
        )  # fmt: skip
    add_out(t, "the run's folder: config, metrics, checkpoints, policy")
    t.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in DIR with its own configuration (default: start a new run; "
        "DIR must hold none)",
    )
    add_quiet(t)
    t.add_argument(
        "--learner",
        choices=["tabular", "dqn"],
        default=None,
        help="the tabular Q-learner (default tabular) or torchrl's DQN (training/dqn.py)",
    )


def file_learner(path: str | None) -> str | None:
    """The ``learner`` key of a ``--config`` file, if it is readable TOML and has one (the
    file's errors are reported when it is read in full)."""
    import tomllib

    if path is None:
        return None
    try:
        value = tomllib.loads(Path(path).read_text()).get("learner")
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    return value if value in ("tabular", "dqn") else None


def configure(args: argparse.Namespace) -> Any:
    """The run's configuration: the run's own (``--resume``) or ``--config``'s, then the
    alias options given, then each ``--set``.

    Raises:
        CliError: ``--config`` with ``--resume``, a DQN option without ``--learner dqn``.
        RunError, ConfigError: what reading the run or the keys raises.
    """
    from torchnav.config import apply_overrides, read_config, set_keys
    from training.dqn import DQNTrainConfig
    from training.qlearning import TrainConfig
    from training.runs import check_run_folder, load_run_config, resume_changes

    given = {key: getattr(args, dest(o)) for o, (key, _, _) in ALIASES.items()}
    given = {key: value for key, value in given.items() if value is not None}
    previous = None
    if args.resume:  # the run's own configuration, with the options given applied
        if args.config is not None:
            raise CliError(
                "--config: not with --resume (the run's configuration is in its folder; "
                "--set changes its keys)"
            )
        check_run_folder(Path(args.out), resume=True)
        previous = load_run_config(args.out, (TrainConfig, DQNTrainConfig))
        learner = args.learner or previous.learner
    else:
        learner = args.learner or file_learner(args.config) or "tabular"
    for option, (key, _, _) in ALIASES.items():
        if key.startswith("dqn.") and key in given and learner != "dqn":
            raise CliError(f"{option}: only with --learner dqn")
    if previous is not None and learner == previous.learner:
        config = apply_overrides(set_keys(previous, given), args.set or ())
        for key, was, now in resume_changes(previous, config, args.out):
            print(f"torchnav: --resume: {key} {was!r} -> {now!r}", file=sys.stderr)
    else:
        cls = DQNTrainConfig if learner == "dqn" else TrainConfig
        base = read_config(cls, args.config, (), ignore=("learner",))
        config = apply_overrides(set_keys(base, given), args.set or ())
    if "scene" in given or not args.resume:
        scene_arg(config.scene)  # validate early, nothing written
    return config


def epochs_done(out: str | Path) -> int:
    """Epochs every seed of the run in ``out`` has finished (its ``metrics.csv``; 0 without
    one)."""
    from training.runs import read_metrics

    path = Path(out) / "metrics.csv"
    if not path.is_file():
        return 0
    counts: dict[int, int] = {}
    for row in read_metrics(path):
        counts[row["seed"]] = counts.get(row["seed"], 0) + 1
    return min(counts.values(), default=0)


def summary(what: str, epochs: int, before: int, seconds: float) -> str:
    """What this command trained: all ``epochs``, or (resumed) those after the ``before``
    already there, or nothing.

    >>> summary("1 seed", 30, 20, 1.25)
    'trained epochs 20-29 of 1 seed in 1.2 s (20 already there)'
    >>> summary("1 seed", 20, 20, 0.0)
    'nothing to train: 1 seed x 20 epochs already there'
    """
    if before >= epochs:
        return f"nothing to train: {what} x {epochs} epochs already there"
    if before == 0:
        return f"trained {what} x {epochs} epochs in {seconds:.1f} s"
    done = f"trained epochs {before}-{epochs - 1} of {what}"
    return f"{done} in {seconds:.1f} s ({before} already there)"


def run(args: argparse.Namespace) -> int:
    """Train (or resume) the run and print a one-line summary of what was trained this
    time; 0 (128 + signal when interrupted)."""
    import time

    from torchnav.config import ConfigError
    from training.dqn import DQNTrainConfig, train_dqn
    from training.qlearning import TrainConfig, train
    from training.runs import Interrupted, RunError

    try:
        config = configure(args)
        before = epochs_done(args.out) if args.resume else 0
        start = time.perf_counter()
        seeds = f"{config.seeds} seed{'s' * (config.seeds > 1)}"
        if isinstance(config, DQNTrainConfig):
            result = train_dqn(config, args.out, resume=args.resume, progress=not args.quiet)
            what = f"DQN ({config.dqn.input}) {seeds}"
            frames = f", {sum(result.env_steps)} frames in all"
        else:
            assert isinstance(config, TrainConfig)
            result = train(config, args.out, resume=args.resume, progress=not args.quiet)
            what, frames = seeds, ""
    except (RunError, ConfigError) as err:
        raise CliError(str(err)) from None
    except Interrupted as stop:
        command = ["torchnav", "train", "--out", args.out, "--resume"]
        return interrupted(stop, "the run is saved", command + (["--quiet"] * args.quiet))
    tail = [r["path_length_cm"] for r in result.metrics[-100 * config.seeds :]]
    print(
        f"{summary(what, config.epochs, before, time.perf_counter() - start)}{frames}; "
        f"mean path length over the last epochs {sum(tail) / max(len(tail), 1) / 100:.2f} m; "
        f"wrote {args.out}"
    )
    return 0
