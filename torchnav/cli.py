"""The ``torchnav`` command line.

Subcommands: ``estimate`` (wall distances at given poses), ``render`` (depth, disparity and
flow arrays), ``figure3`` (the paper's Fig. 3 panels), ``train`` (the tabular Q-learner, or
``--learner dqn``), ``reproduce`` (the paper's six experiments) and ``bench`` (speed). Bad
input prints one line on stderr and exits with status 2; nothing half-written is left behind.

``train``, ``reproduce`` and ``bench`` import :mod:`training` inside their functions — the one
place where the dependency ``layers <- torchnav <- training`` is reached upward, which keeps
``torchnav estimate`` quick to start.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from torchnav.io import atomic_write_bytes

__all__ = ["CliError", "main"]


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


#: Arguments such as ``-1e3``, ``-inf`` or ``-nan`` are numbers, not options (argparse's own
#: pattern knows only ``-12`` and ``-1.5``): ``--pose -1e3 0 0`` reaches the number check.
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.I)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str) -> NoReturn:  # one line, exit 2 (argparse prints usage)
        raise CliError(message)


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _nonneg_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {value}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _out_file(path: str, option: str) -> Path:
    p = Path(path)
    if not p.parent.exists() or not p.parent.is_dir():
        raise CliError(f"{option}: folder {p.parent} does not exist")
    if p.is_dir():
        raise CliError(f"{option}: {p} is a folder, expected a file name")
    return p


# ------------------------------------------------------------------------ estimate
def _read_poses_csv(path: str) -> tuple[list[list[float]], list[list[float]] | None]:
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise CliError(f"--poses: cannot read {path}: {err.strerror}") from None
    except UnicodeDecodeError:
        raise CliError(f"--poses: {path} is not a UTF-8 text file") from None
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise CliError(
            f"--poses: {path} is empty; expected a header x,z,heading_deg[,v,omega_deg]"
        ) from None
    if header[:3] != ["x", "z", "heading_deg"] or header[3:] not in ([], ["v", "omega_deg"]):
        raise CliError(
            f"--poses: {path} has header {','.join(header)!r}; "
            "expected x,z,heading_deg[,v,omega_deg]"
        )
    poses: list[list[float]] = []
    motions: list[list[float]] = []
    for line, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise CliError(
                f"--poses: {path} line {line}: expected {len(header)} values, got {len(row)}"
            )
        try:
            values = [float(c) for c in row]
        except ValueError:
            raise CliError(f"--poses: {path} line {line}: expected numbers, got {row}") from None
        if not all(math.isfinite(v) for v in values):
            raise CliError(f"--poses: {path} line {line}: expected finite numbers, got {row}")
        poses.append(values[:3])
        motions.append(values[3:] if len(header) == 5 else [])
    if not poses:
        raise CliError(f"--poses: {path} holds no poses")
    return poses, (motions if len(header) == 5 else None)


def _scene_arg(spec: str):
    from torchnav.scene import SceneError, load_scene

    try:
        return load_scene(spec)
    except SceneError as err:
        message = str(err)
        message = message[len("scene: ") :] if message.startswith("scene: ") else message
        raise CliError(f"--scene: {message}") from None


def _cmd_estimate(args: argparse.Namespace) -> int:
    from torchnav.scene import FIG3_MOTION, FIG3_POSE
    from torchnav.sensors import estimate_poses

    scene = _scene_arg(args.scene)
    if args.pose is not None and args.poses is not None:
        raise CliError("--pose and --poses: give one of them, not both")
    if args.poses is not None:
        poses, motions = _read_poses_csv(args.poses)
        if motions is None:
            default = args.motion if args.motion is not None else [2.0, 0.0]
            motions = [list(default)] * len(poses)
    else:
        if args.pose is None:
            if args.scene != "fig3":
                raise CliError(
                    "--pose: required except for --scene fig3 (which uses the Fig. 3 pose)"
                )
            pose = list(FIG3_POSE)
            motion = list(args.motion) if args.motion is not None else list(FIG3_MOTION)
        else:
            pose = list(args.pose)
            motion = list(args.motion) if args.motion is not None else [2.0, 0.0]
        poses, motions = [pose], [motion]
    sensors = (
        ["gt", "stereo", "flow"]
        if args.sensor == "all"
        else (["gt"] if args.sensor == "gt" else ["gt", args.sensor])
    )
    try:
        results = estimate_poses(scene, poses, motions, sensors)
    except ValueError as err:
        raise CliError(str(err)) from None
    for res in results:
        if args.json:
            print(json.dumps(res))
        else:
            print(_format_estimate(res))
    return 0


def _format_estimate(res: dict[str, Any]) -> str:
    x, z, h = res["pose"]
    lines = [
        f"pose x={x:g} z={z:g} heading={h:g} deg, "
        f"motion v={res['motion'][0]:g} omega={res['motion'][1]:g}"
    ]
    dirs = "  ".join(f"{d:+.0f}°" for d in res["directions_deg"])
    lines.append(f"  {'directions':<13}{dirs}")

    def row(name: str, values: list[float]) -> str:
        return f"  {name:<13}" + "  ".join(f"{v:7.3f}" for v in values)

    lines.append(row("ground truth", res["ground_truth"]))
    if "stereo" in res:
        lines.append(row("stereo", res["stereo"]["distances"]))
    if "flow" in res:
        f = res["flow"]
        lines.append(row("flow", f["distances"]))
        lines.append(
            f"  flow: omega={f['omega_deg']:.3f} deg/frame  "
            f"v_trans={f['v_trans']:.3f}  v={f['v']:.3f} cm/frame"
        )
    return "\n".join(lines)


# ------------------------------------------------------------------------ render
def _cmd_render(args: argparse.Namespace) -> int:
    import numpy as np

    from torchnav.sensors import render_signals

    scene = _scene_arg(args.scene)
    out = _out_file(args.out, "--out")
    png = _out_file(args.png, "--png") if args.png else None
    motion = list(args.motion) if args.motion is not None else [0.0, 0.0]
    try:
        arrays = render_signals(scene, list(args.pose), motion)
    except ValueError as err:
        raise CliError(str(err)) from None
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    if png is not None:
        from torchnav.plotting import signals_figure

        fig = signals_figure(arrays, title=f"{args.scene} pose {args.pose} motion {motion}")
        pbuf = io.BytesIO()
        fig.savefig(pbuf, format="png", dpi=110)
        atomic_write_bytes(png, pbuf.getvalue())
    atomic_write_bytes(out, buf.getvalue())
    return 0


def _cmd_figure3(args: argparse.Namespace) -> int:
    from torchnav.plotting import figure3

    out = Path(args.out)
    if not out.parent.exists():
        raise CliError(f"--out: folder {out.parent} does not exist")
    if out.exists() and not out.is_dir():
        raise CliError(f"--out: {out} exists and is not a folder")
    out.mkdir(exist_ok=True)
    for path in figure3(out):
        print(path)
    return 0


# ------------------------------------------------------------------------ train & co
def _cmd_train(args: argparse.Namespace) -> int:
    import dataclasses

    from training.dqn import DQNConfig, DQNTrainConfig, train_dqn
    from training.qlearning import TrainConfig, train
    from training.runs import (
        Interrupted,
        RunConfig,
        RunError,
        check_run_folder,
        read_config,
        resume_changes,
    )

    names = ("scene", "sensor", "epochs", "seeds", "seed", "checkpoint_every")
    given: dict[str, Any] = {n: getattr(args, n) for n in names if getattr(args, n) is not None}
    dqn_options = {
        "--dqn-input": ("input", args.dqn_input),
        "--dqn-epsilon": ("epsilon_meaning", args.dqn_epsilon),
    }
    dqn_given = {key: value for key, value in dqn_options.values() if value is not None}
    config: RunConfig
    try:
        if args.resume:  # the run's own configuration, with the options given applied
            check_run_folder(Path(args.out), resume=True)
            previous = read_config(args.out, (TrainConfig, DQNTrainConfig))
            learner = args.learner or previous.learner
        else:
            learner = args.learner or "tabular"
        for option, (_, value) in dqn_options.items():
            if value is not None and learner != "dqn":
                raise CliError(f"{option}: only with --learner dqn")
        if "scene" in given or not args.resume:
            _scene_arg(given.get("scene", "simple"))  # validate early, nothing written
        if args.resume and learner == previous.learner:
            if isinstance(previous, DQNTrainConfig) and dqn_given:
                given["dqn"] = dataclasses.replace(previous.dqn, **dqn_given)
            config = dataclasses.replace(previous, **given)
            for key, was, now in resume_changes(previous, config, args.out):
                print(f"torchnav: --resume: {key} {was!r} -> {now!r}", file=sys.stderr)
        elif learner == "dqn":
            config = DQNTrainConfig(**given, dqn=DQNConfig(**dqn_given))
        else:
            config = TrainConfig(**given)
        if isinstance(config, DQNTrainConfig):
            result = train_dqn(config, args.out, resume=args.resume, progress=not args.quiet)
            what = f"DQN ({config.dqn.input}) {config.seeds} seed(s)"
            frames = f", {sum(result.env_steps)} frames"
        else:
            assert isinstance(config, TrainConfig)
            result = train(config, args.out, resume=args.resume, progress=not args.quiet)
            what, frames = f"{config.seeds} seed(s)", ""
    except RunError as err:
        raise CliError(str(err)) from None
    except Interrupted as stop:
        command = ["torchnav", "train", "--out", args.out, "--resume"]
        return _interrupted(stop, "the run is saved", command + (["--quiet"] * args.quiet))
    tail = [r["path_length_cm"] for r in result.metrics[-100 * config.seeds :]]
    print(
        f"trained {what} x {config.epochs} epochs in {result.wall_time:.1f} s{frames}; "
        f"mean path length over the last epochs {sum(tail) / max(len(tail), 1) / 100:.2f} m; "
        f"wrote {args.out}"
    )
    return 0


def _interrupted(stop: Any, saved: str, command: list[str]) -> int:
    """One line on stderr saying how to resume; the exit status 128 + the signal's number."""
    import shlex
    import signal

    name = signal.Signals(stop.signum).name
    print(
        f"torchnav: interrupted by {name}; {saved}: resume with {shlex.join(command)}",
        file=sys.stderr,
    )
    return 128 + int(stop.signum)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from training.reproduce import reproduce
    from training.runs import Interrupted, RunError

    try:
        summary = reproduce(
            args.out,
            epochs=args.epochs,
            seeds=args.seeds,
            full=args.full,
            progress=not args.quiet,
            with_dqn=args.with_dqn,
        )
    except RunError as err:
        raise CliError(str(err)) from None
    except Interrupted as stop:
        command = ["torchnav", "reproduce", "--out", args.out]
        command += [f"--epochs={args.epochs}"] * (args.epochs is not None)
        command += [f"--seeds={args.seeds}"] * (args.seeds is not None)
        flags = (("--full", args.full), ("--with-dqn", args.with_dqn), ("--quiet", args.quiet))
        command += [flag for flag, on in flags if on]
        return _interrupted(stop, "finished experiments are kept, the others checkpointed", command)
    for name, item in summary["experiments"].items():
        print(
            f"{name:<16} mean path (last 100 epochs) {item['mean_path_last100_cm'] / 100:6.2f} m  "
            f"reaches 5 m at epoch {item['first_epoch_mean20_5m']}  ({item['wall_time_s']:.0f} s)"
        )
    for name, item in summary.get("dqn", {}).get("experiments", {}).items():
        print(
            f"{'dqn ' + name:<16} mean path (last 100 epochs) "
            f"{item['mean_path_last100_cm'] / 100:6.2f} m  "
            f"reaches 5 m at epoch {item['first_epoch_mean20_5m']}  ({item['wall_time_s']:.0f} s)"
        )
    print(f"wrote {args.out}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from training.bench import run_bench

    if args.out is not None and not args.full:
        raise CliError("bench: --out names the scaling plot of --full; add --full")
    if args.out is not None:
        out = Path(args.out)
        if not out.parent.is_dir():
            raise CliError(f"bench: --out {out}: folder {out.parent} does not exist")
        result = run_bench(full=args.full, progress=not args.json, out=out)
    else:
        result = run_bench(full=args.full, progress=not args.json)
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"threads {result['threads']}, {result['machine']['processor']}")
    for key in ("render", "stereo", "flow"):
        rates = ", ".join(f"{b}: {v:.0f}" for b, v in result[key].items())
        print(f"{key:7s} frames/s  {rates}  (baseline {result['baseline'][key]:.0f})")
    for sensor, rates in result["env"].items():
        print(
            f"env {sensor:6s} robot steps/s  "
            + ", ".join(f"N={n}: {v:.0f}" for n, v in rates.items())
        )
    return 0


def _parser() -> _Parser:
    p = _Parser(prog="torchnav", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    e = sub.add_parser("estimate", help="wall distances at given poses")
    e.add_argument("--scene", required=True, help="fig3, simple, complex, PATH.toml or PATH.obj")
    e.add_argument("--pose", nargs=3, type=_finite, metavar=("X", "Z", "HEADING_DEG"))
    e.add_argument("--poses", metavar="FILE.csv", help="header x,z,heading_deg[,v,omega_deg]")
    e.add_argument(
        "--motion",
        nargs=2,
        type=_finite,
        metavar=("V", "OMEGA_DEG"),
        help="forward speed cm/frame and yaw rate deg/frame (default: the forward action, 2 0)",
    )
    e.add_argument("--sensor", choices=["gt", "stereo", "flow", "all"], default="all")
    e.add_argument("--json", action="store_true", help="one JSON object per pose on stdout")
    e.set_defaults(func=_cmd_estimate)

    r = sub.add_parser("render", help="depth, disparity and optic flow arrays (.npz)")
    r.add_argument("--scene", required=True)
    r.add_argument(
        "--pose", nargs=3, type=_finite, required=True, metavar=("X", "Z", "HEADING_DEG")
    )
    r.add_argument("--motion", nargs=2, type=_finite, metavar=("V", "OMEGA_DEG"))
    r.add_argument("--out", required=True, metavar="FILE.npz")
    r.add_argument("--png", metavar="FILE.png")
    r.set_defaults(func=_cmd_render)

    f = sub.add_parser("figure3", help="the paper's Fig. 3 panels as PNG")
    f.add_argument("--out", required=True, metavar="DIR")
    f.set_defaults(func=_cmd_figure3)

    t = sub.add_parser(
        "train",
        help="train the tabular Q-learner (or a DQN)",
        description="Train a learner into DIR. With --resume the run's configuration comes "
        "from DIR; of the options given, only a higher --epochs (training continues) and "
        "--checkpoint-every may differ from it.",
    )
    t.add_argument("--scene", default=None, help="simple (default), complex, fig3 or a file")
    t.add_argument("--sensor", choices=["gt", "stereo", "flow"], default=None, help="default gt")
    t.add_argument("--epochs", type=_positive_int, default=None, help="default 500")
    t.add_argument("--seeds", type=_positive_int, default=None, help="default 1")
    t.add_argument("--seed", type=_nonneg_int, default=None, help="first seed, default 0")
    t.add_argument("--out", required=True, metavar="DIR")
    t.add_argument("--resume", action="store_true", help="continue the run in DIR")
    t.add_argument(
        "--checkpoint-every",
        type=_positive_int,
        default=None,
        metavar="STEPS",
        help="environment steps between checkpoints (default 5000)",
    )
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument(
        "--learner",
        choices=["tabular", "dqn"],
        default=None,
        help="the tabular Q-learner (default) or torchrl's DQN (training/dqn.py)",
    )
    t.add_argument(
        "--dqn-input",
        choices=["state", "distances"],
        default=None,
        help="DQN input: one-hot state index (default) or the three scaled distances",
    )
    t.add_argument(
        "--dqn-epsilon",
        choices=["paper", "exploration"],
        default=None,
        help="DQN exploration: the paper's (greedy with probability 0.7, default) or the "
        "standard annealed one (random 1.0 -> 0.05 over 10 000 frames)",
    )
    t.set_defaults(func=_cmd_train)

    rp = sub.add_parser(
        "reproduce",
        help="the paper's six experiments, Fig. 4 and Table 2",
        description="Run the paper's six experiments into DIR. Rerunning the same command "
        "reuses the finished experiments and resumes the interrupted ones (Ctrl-C stops "
        "them at a checkpoint).",
    )
    rp.add_argument("--out", required=True, metavar="DIR")
    rp.add_argument("--epochs", type=_positive_int, default=None)
    rp.add_argument("--seeds", type=_positive_int, default=None)
    rp.add_argument("--full", action="store_true", help="the paper's protocol: 500 epochs")
    rp.add_argument("--quiet", action="store_true")
    rp.add_argument(
        "--with-dqn",
        action="store_true",
        help="also train DQN (state input) in simple with gt, stereo, flow: dqn_comparison.png",
    )
    rp.set_defaults(func=_cmd_reproduce)

    b = sub.add_parser("bench", help="frames/s of rendering and perception, env steps/s")
    b.add_argument("--json", action="store_true")
    b.add_argument("--full", action="store_true", help="also 100x100, 200x200, batches 1024, 4096")
    b.add_argument(
        "--out", metavar="PNG", help="scaling plot of --full (default bench_scaling.png)"
    )
    b.set_defaults(func=_cmd_bench)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (2 on bad input)."""
    try:
        args = _parser().parse_args(argv)
        return int(args.func(args))
    except CliError as err:
        print(f"torchnav: error: {err}", file=sys.stderr)
        return 2
    except (ValueError, TypeError, OSError) as err:  # library validation errors
        print(f"torchnav: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("torchnav: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
