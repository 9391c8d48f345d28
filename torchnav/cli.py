"""The ``torchnav`` command line.

Subcommands: ``estimate`` (wall distances at given poses, or from camera images with
``--images``), ``render`` (depth, disparity and flow arrays; camera images with
``--images``), ``figure3`` (the paper's Fig. 3 panels), ``train`` (the tabular Q-learner, or
``--learner dqn``), ``reproduce`` (the paper's six experiments), ``accuracy`` (the image
sensors against the analytic ones), ``bench`` (speed), ``audit`` (near-wall bins),
``robustness`` (accuracy under perturbations), ``learn-perturbed`` (the learners under
one moderate level of each perturbation) and ``sweep`` (a grid of training runs over
configuration keys, on this machine or a Ray cluster). ``estimate``, ``render`` and
``robustness`` read a run's ``config.toml`` (``--config``) and dotted-key overrides
(``--set perturb.flow_sigma_px=0.2``). Bad input prints one line on stderr and exits with
status 2; nothing half-written is left behind.

Outputs go through :mod:`torchnav.io`: an output path that exists and is not a regular file
(a folder, FIFO, device node such as ``/dev/null``, or a link to one) is refused before any
work, never replaced; ``render`` writes to standard output where ``--out`` or ``--png`` is
``-``. Errors name the option and the path as given.

``train``, ``reproduce``, ``sweep`` and the other training commands import :mod:`training`
inside their functions — the one place where the dependency ``layers <- torchnav <-
training`` is reached upward, which keeps ``torchnav estimate`` quick to start.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import re
import signal
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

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


#: The output options that accept ``-`` for standard output.
STDOUT = "-"


def _out_file(path: str, option: str, *, stdout: bool = False) -> Path | None:
    """``path`` checked as a new or replaceable regular file; ``None`` for ``-`` (stdout).

    Raises :class:`CliError` for a missing folder, a folder, or anything that exists and is
    not a regular file (a device node, FIFO, socket or a link to one): those are never
    replaced.
    """
    from torchnav.io import OutputError, check_output_path

    if stdout and path == STDOUT:
        return None
    p = Path(path)
    if not p.parent.exists() or not p.parent.is_dir():
        raise CliError(f"{option}: folder {p.parent} does not exist")
    if p.is_dir():
        raise CliError(f"{option}: {p} is a folder, expected a file name")
    try:
        check_output_path(p)
    except OutputError as err:
        hint = f" (give {STDOUT} for standard output)" if stdout else ""
        raise CliError(f"{option}: {err}{hint}") from None
    return p


def _in_dir_arg(text: str) -> str:
    """An existing folder to read (argparse type)."""
    if not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} is not a folder")
    return text


def _out_dir_arg(text: str) -> str:
    """An output folder: its parent exists, and it is a folder if it exists (argparse type)."""
    p = Path(text)
    if not p.parent.is_dir():
        raise argparse.ArgumentTypeError(f"folder {p.parent} does not exist")
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{p} exists and is not a folder")
    return text


def _write_outputs(items: Sequence[tuple[str, Path | None, bytes]]) -> None:
    """Write ``(option, path, data)`` all or none (``path`` ``None``: to stdout, last).

    Errors name the option and the user's path (:class:`torchnav.io.OutputError`).
    """
    from torchnav.io import OutputError, atomic_write_many

    files = [(path, data) for _, path, data in items if path is not None]
    options = {str(path): option for option, path, _ in items if path is not None}
    try:
        atomic_write_many(files)
    except OutputError as err:
        raise CliError(f"{options.get(err.path, 'output')}: {err}") from None
    for _, path, data in items:
        if path is None:
            sys.stdout.flush()
            sys.stdout.buffer.write(data)
            sys.stdout.buffer.flush()


# ------------------------------------------------------------------------ estimate
def _read_poses_csv(path: str) -> tuple[list[list[float]], list[list[float]] | None, list[int]]:
    """The poses, the motions (``None`` without those columns) and each pose's line."""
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
    lines: list[int] = []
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
        lines.append(line)
    if not poses:
        raise CliError(f"--poses: {path} holds no poses")
    return poses, (motions if len(header) == 5 else None), lines


def _scene_arg(spec: str):
    from torchnav.scene import SceneError, load_scene

    try:
        return load_scene(spec)
    except SceneError as err:
        message = str(err)
        message = message[len("scene: ") :] if message.startswith("scene: ") else message
        raise CliError(f"--scene: {message}") from None


#: ``estimate --poses`` shows a progress bar from this many poses on (stderr a terminal).
PROGRESS_MIN_POSES = 500


def _progress_bar(total: int) -> Any:
    """A tqdm bar over ``total`` poses on stderr, or ``None``: only for a terminal (a log
    file or a pipe gets no control characters) and at least :data:`PROGRESS_MIN_POSES`."""
    if total < PROGRESS_MIN_POSES or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="pose", desc="estimate", file=sys.stderr, leave=False)


def _sensing_config(args: argparse.Namespace) -> Any:
    """The :class:`torchnav.config.SensingConfig` of ``--config`` and ``--set`` (one-line
    errors naming the key)."""
    from torchnav.config import RUN_ONLY_KEYS, ConfigError, SensingConfig, read_config

    try:
        return read_config(SensingConfig, args.config, args.set or (), ignore=RUN_ONLY_KEYS)
    except ConfigError as err:
        raise CliError(str(err)) from None


def _cmd_estimate(args: argparse.Namespace) -> int:
    from torchnav.scene import FIG3_MOTION, FIG3_POSE
    from torchnav.sensors import estimate_poses

    cfg = _sensing_config(args)
    if args.images is not None:
        return _estimate_images(args, cfg)
    if args.scene is None:
        raise CliError("--scene: required (or --images DIR to read images)")
    scene = _scene_arg(args.scene)
    if args.pose is not None and args.poses is not None:
        raise CliError("--pose and --poses: give one of them, not both")
    if args.poses is not None:
        poses, motions, lines = _read_poses_csv(args.poses)
        labels = [f"--poses: {args.poses} line {line}" for line in lines]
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
        poses, motions, labels = [pose], [motion], ["--pose"]
    sensors = (
        ["gt", "stereo", "flow", "fused"]
        if args.sensor == "all"
        else (["gt"] if args.sensor == "gt" else ["gt", args.sensor])
    )
    bar = _progress_bar(len(poses)) if args.poses is not None else None
    try:
        results = estimate_poses(
            scene,
            poses,
            motions,
            sensors,
            cfg.camera,
            cfg.env.directions_deg,
            cfg.stereo,
            cfg.flow,
            labels=labels,
            progress=bar.update if bar is not None else None,
            perturb=cfg.perturb,
            images=cfg.images,
        )
    except ValueError as err:
        raise CliError(str(err)) from None
    finally:
        if bar is not None:
            bar.close()
    for res in results:
        if args.json:
            print(json.dumps(res))
        else:
            print(_format_estimate(res))
    return 0


#: ``estimate --images``'s ``--sensor`` choices and the pipelines each runs.
_IMAGE_SENSORS = {"all": ("stereo", "flow"), "stereo": ("stereo",), "flow": ("flow",)}


def _estimate_images(args: argparse.Namespace, cfg: Any) -> int:
    """``estimate --images DIR``: the stereo and flow distances of a folder of images, with
    the templates and directions of ``cfg`` (``--config``/``--set``; no perturbation)."""
    from torchnav.images import ImageError, estimate_image_set

    for option, value in (("--scene", args.scene), ("--pose", args.pose),
                          ("--poses", args.poses), ("--motion", args.motion)):  # fmt: skip
        if value is not None:
            raise CliError(f"{option}: not with --images (the images are the input)")
    if args.sensor not in _IMAGE_SENSORS:
        raise CliError(
            f"--sensor: with --images one of {', '.join(_IMAGE_SENSORS)}, got {args.sensor!r}"
        )
    if cfg.perturb.active:
        raise CliError("--set: perturb.*: not with --images (the images are measured as they are)")
    try:
        res = estimate_image_set(
            args.images,
            _IMAGE_SENSORS[args.sensor],
            cfg.stereo,
            cfg.flow,
            cfg.images,
            directions_deg=cfg.env.directions_deg,
        )
    except ImageError as err:
        raise CliError(f"--images: {err}") from None
    if args.json:
        print(json.dumps(res))
        return 0
    cal = res["calibration"]
    print(
        f"images {args.images}: {cal['width']} x {cal['height']} pixels, f = "
        f"{cal['focal_length_px']:.3f} px, baseline {cal['baseline_cm']:g} cm, frames "
        f"{cal['frame_interval']:g} steps apart"
    )
    print(_format_rows(res))
    return 0


#: Widths of the text table of ``estimate``: the row names, then each direction's column.
_NAME_WIDTH, _COLUMN_WIDTH = 20, 14


def _format_estimate(res: dict[str, Any]) -> str:
    """One pose's results as an aligned table: distances (cm) and confidences (0 to 1) per
    direction, then the flow sensor's motion estimate."""
    x, z, h = res["pose"]
    v, omega = res["motion"]
    lines = [
        f"pose x={x:g} cm, z={z:g} cm, heading={h:g} deg; "
        f"motion v={v:g} cm/frame, omega={omega:g} deg/frame"
    ]

    lines.append(_format_rows(res))
    return "\n".join(lines)


def _format_rows(res: dict[str, Any]) -> str:
    """The direction header, the ground truth (where given) and each sensor's distances,
    confidences and flow motion estimate, as rows of the ``estimate`` table."""

    names = ("stereo", "flow", "fused", "stereo-image", "flow-image", "fused-image")
    width = max([_NAME_WIDTH] + [len(n) + 12 for n in names if n in res])

    def row(name: str, cells: list[str]) -> str:
        return f"  {name:<{width}}" + "".join(f"{c:>{_COLUMN_WIDTH}}" for c in cells)

    lines = [row("", [f"d{k + 1} ({d:+g} deg)" for k, d in enumerate(res["directions_deg"])])]
    if "ground_truth" in res:
        lines.append(row("ground truth (cm)", [f"{d:.3f}" for d in res["ground_truth"]]))
    for name in names:
        if name in res:
            lines.append(row(f"{name} (cm)", [f"{d:.3f}" for d in res[name]["distances"]]))
            lines.append(row(f"{name} confidence", [f"{c:.3f}" for c in res[name]["confidence"]]))
    for name in names:
        if name in res and "omega_deg" in res[name]:
            f = res[name]
            lines.append(
                f"  {name} motion estimate: omega={f['omega_deg']:.3f} deg/frame, "
                f"v_trans={f['v_trans']:.3f} cm/frame, v={f['v']:.3f} cm/frame"
            )
    return "\n".join(lines)


# ------------------------------------------------------------------------ render
def _cmd_render(args: argparse.Namespace) -> int:
    import numpy as np

    from torchnav.sensors import render_signals

    scene = _scene_arg(args.scene)
    if args.out is None and args.images is None:
        raise CliError("--out: required (or --images DIR for camera images)")
    if args.out is None:
        if args.png:
            raise CliError("--png: pictures the arrays of --out; add --out")
        return _render_images(args, scene)
    if args.out == STDOUT and args.png == STDOUT:
        raise CliError("--out and --png: only one of them can be - (standard output)")
    out = _out_file(args.out, "--out", stdout=True)
    png = _out_file(args.png, "--png", stdout=True) if args.png else None
    if STDOUT in (args.out, args.png) and sys.stdout.isatty():
        option = "--out" if args.out == STDOUT else "--png"
        raise CliError(f"{option}: - writes binary data; redirect standard output first")
    motion = list(args.motion) if args.motion is not None else [0.0, 0.0]
    cfg = _sensing_config(args)
    try:
        arrays = render_signals(
            scene, list(args.pose), motion, cfg.camera, cfg.stereo.baseline, cfg.flow.offset,
            label="--pose", perturb=cfg.perturb,
        )  # fmt: skip
    except ValueError as err:
        raise CliError(str(err)) from None
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    items: list[tuple[str, Path | None, bytes]] = [("--out", out, buf.getvalue())]
    if args.png:
        import matplotlib.pyplot as plt

        from torchnav.plotting import png_bytes, signals_figure, signals_title

        fig = signals_figure(arrays, title=signals_title(args.scene, args.pose, motion))
        data = png_bytes(fig)
        plt.close(fig)
        items.append(("--png", png, data))
    _write_outputs(items)
    if args.images is not None:
        return _render_images(args, scene)
    return 0


def _render_images(args: argparse.Namespace, scene: Any) -> int:
    """``render --images DIR``: the image sensors' images and ``camera.toml``."""
    from torchnav.images import ImageParams, render_image_set, write_image_set
    from torchnav.io import OutputError
    from torchnav.sensors import _poses_tensor, check_poses_in_scene

    motion = list(args.motion) if args.motion is not None else [0.0, 0.0]
    try:
        pose = _poses_tensor([list(args.pose)], ["--pose"])
        check_poses_in_scene(scene, pose, ["--pose"])
        image_set = render_image_set(
            scene, pose, motion[0], math.radians(motion[1]),
            images=ImageParams(texture_seed=args.texture_seed),
        )  # fmt: skip
    except ValueError as err:
        raise CliError(str(err)) from None
    try:
        write_image_set(args.images, image_set)
    except OutputError as err:
        raise CliError(f"--images: {err}") from None
    return 0


def _accuracy_scenes(specs: Sequence[str] | None) -> list[str]:
    """The scenes of ``accuracy``: those given, or simple, complex and the gallery room."""
    if specs:
        return list(specs)
    return ["simple", "complex", str(Path(__file__).parent / "scenes" / "gallery.toml")]


def _cmd_accuracy(args: argparse.Namespace) -> int:
    from torchnav.accuracy import accuracy_figure, accuracy_study, format_accuracy

    scenes = [_scene_arg(spec) for spec in _accuracy_scenes(args.scene)]
    figure = _out_file(args.figure, "--figure") if args.figure else None
    rows = []
    bar = None
    if not args.json and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=args.poses * len(scenes), unit="pose", desc="accuracy", file=sys.stderr,
                   leave=False)  # fmt: skip
    try:
        update = bar.update if bar is not None else None
        for scene in scenes:
            rows.append(accuracy_study(scene, args.poses, args.seed, progress=update))
    finally:
        if bar is not None:
            bar.close()
    if figure is not None:
        import matplotlib.pyplot as plt

        from torchnav.plotting import png_bytes
        from torchnav.sensors import _poses_tensor, check_poses_in_scene

        scene = scenes[0]
        where = list(args.figure_pose) if args.figure_pose is not None else [-10.0, -5.0, 60.0]
        pose = _poses_tensor([where], ["--figure-pose"])
        try:
            check_poses_in_scene(scene, pose, ["--figure-pose"])
        except ValueError as err:
            raise CliError(str(err)) from None
        v, omega = args.figure_motion if args.figure_motion is not None else (2.0, 0.0)
        x, z, h = where
        fig = accuracy_figure(scene, pose, v, math.radians(omega),
                              title=f"scene {scene.name}: pose x = {x:g} cm, z = {z:g} cm, "
                              f"heading = {h:g} deg; motion v = {v:g} cm/step, omega = "
                              f"{omega:g} deg/step")  # fmt: skip
        data = png_bytes(fig)
        plt.close(fig)
        _write_outputs([("--figure", figure, data)])
    if args.json:
        print(json.dumps(rows))
    else:
        print(format_accuracy(rows))
    return 0


def _cmd_figure3(args: argparse.Namespace) -> int:
    from torchnav.io import OutputError
    from torchnav.plotting import figure3

    out = Path(args.out)
    created = not out.exists()
    out.mkdir(exist_ok=True)
    try:
        paths = figure3(out)
    except OutputError as err:
        raise CliError(f"--out: {err}") from None
    finally:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # a failed run leaves no empty folder behind
    for path in paths:
        print(path)
    return 0


# ------------------------------------------------------------------------ train & co
def _cmd_train(args: argparse.Namespace) -> int:
    import dataclasses

    from torchnav.config import ConfigError, apply_overrides, read_config
    from training.dqn import DQNTrainConfig, train_dqn
    from training.qlearning import TrainConfig, train
    from training.runs import (
        Interrupted,
        RunConfig,
        RunError,
        check_run_folder,
        load_run_config,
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
            if args.config is not None:
                raise CliError(
                    "--config: not with --resume (the run's configuration is in its folder; "
                    "--set changes its keys)"
                )
            check_run_folder(Path(args.out), resume=True)
            previous = load_run_config(args.out, (TrainConfig, DQNTrainConfig))
            learner = args.learner or previous.learner
        else:
            learner = args.learner or _file_learner(args.config) or "tabular"
        for option, (_, value) in dqn_options.items():
            if value is not None and learner != "dqn":
                raise CliError(f"{option}: only with --learner dqn")
        if args.resume and learner == previous.learner:
            if isinstance(previous, DQNTrainConfig) and dqn_given:
                given["dqn"] = dataclasses.replace(previous.dqn, **dqn_given)
            config = apply_overrides(dataclasses.replace(previous, **given), args.set or ())
            for key, was, now in resume_changes(previous, config, args.out):
                print(f"torchnav: --resume: {key} {was!r} -> {now!r}", file=sys.stderr)
        else:
            cls = DQNTrainConfig if learner == "dqn" else TrainConfig
            base = read_config(cls, args.config, (), ignore=("learner",))
            if isinstance(base, DQNTrainConfig):
                given["dqn"] = dataclasses.replace(base.dqn, **dqn_given)
            config = apply_overrides(dataclasses.replace(base, **given), args.set or ())
        if "scene" in given or not args.resume:
            _scene_arg(config.scene)  # validate early, nothing written
        if isinstance(config, DQNTrainConfig):
            result = train_dqn(config, args.out, resume=args.resume, progress=not args.quiet)
            what = f"DQN ({config.dqn.input}) {config.seeds} seed(s)"
            frames = f", {sum(result.env_steps)} frames"
        else:
            assert isinstance(config, TrainConfig)
            result = train(config, args.out, resume=args.resume, progress=not args.quiet)
            what, frames = f"{config.seeds} seed(s)", ""
    except (RunError, ConfigError) as err:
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


def _file_learner(path: str | None) -> str | None:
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


def _reproduce_base(args: argparse.Namespace) -> dict[str, Any] | None:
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


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from training.reproduce import reproduce
    from training.runs import Interrupted, RunError

    base = _reproduce_base(args)
    try:
        summary = reproduce(
            args.out,
            epochs=args.epochs,
            seeds=args.seeds,
            full=args.full,
            progress=not args.quiet,
            with_dqn=args.with_dqn,
            base=base,
        )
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
        return _interrupted(stop, "finished experiments are kept, the others checkpointed", command)
    _print_reproduce_summary(args, summary)
    print(f"wrote {args.out}")
    return 0


#: :func:`training.reproduce.reproduce`'s protocols (its ``DEFAULT_*`` and ``FULL_*``), for
#: the help texts without importing :mod:`training` (a test keeps them equal).
REPRODUCE_EPOCHS, REPRODUCE_SEEDS, FULL_EPOCHS, FULL_SEEDS = 100, 2, 500, 4

#: ``bench --full``'s scaling plot without ``--out`` (:func:`training.bench.run_bench`).
BENCH_PLOT = "bench_scaling.png"


def _print_reproduce_summary(args: argparse.Namespace, summary: dict[str, Any]) -> None:
    """One line per experiment: the mean path over the last ``min(100, epochs)`` epochs and
    the first epoch whose 20-epoch mean reaches 5 m (``never``; ``n/a`` below 20 epochs),
    after a line stating the protocol, and that it is not the paper's where ``--full``
    was overridden."""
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


def _cmd_bench(args: argparse.Namespace) -> int:
    from training.bench import run_bench

    if args.out is not None or args.full:  # the plot is refused before minutes of work
        out = _out_file(args.out if args.out is not None else BENCH_PLOT, "--out")
    if args.out is not None and not args.full:
        raise CliError("--out: names the scaling plot of --full; add --full")
    if args.out is not None:
        result = run_bench(full=args.full, progress=not args.json, out=out)
    else:
        result = run_bench(full=args.full, progress=not args.json)
    if args.json:
        print(json.dumps(result))
        return 0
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
    return 0


#: ``torchnav robustness``'s poses per level, and with ``--quick``.
ROBUSTNESS_POSES, ROBUSTNESS_QUICK_POSES = 400, 100


def _cmd_robustness(args: argparse.Namespace) -> int:
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    from torchnav.io import OutputError, atomic_write_many
    from torchnav.plotting import png_bytes
    from torchnav.robustness import (
        COLUMNS,
        LEVELS,
        QUICK_LEVELS,
        robustness_markdown,
        robustness_study,
        study_figure,
    )

    cfg = _sensing_config(args)
    scene = _scene_arg(args.scene)
    out = Path(args.out)
    names = ("robustness.csv", "robustness.png", "robustness.md", "fusion_rules.csv")
    if out.is_dir():  # outputs that cannot be written are refused before any work
        for name in names:
            _out_file(str(out / name), "--out")
    levels = QUICK_LEVELS if args.quick else LEVELS
    poses = args.poses or (ROBUSTNESS_QUICK_POSES if args.quick else ROBUSTNESS_POSES)
    total = sum(len(v) for v in levels.values())
    with tqdm(total=total, unit="level", desc="robustness", file=sys.stderr,
              disable=args.quiet, leave=False) as bar:  # fmt: skip
        result = robustness_study(
            scene, poses=poses, levels=levels, seed=args.seed, camera=cfg.camera,
            config=cfg.env, progress=bar.update,
        )  # fmt: skip

    def csv_text(rows: list[dict[str, Any]], columns: Sequence[str]) -> bytes:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in r.items()})
        return buf.getvalue().encode()

    fig = study_figure(result)
    png = png_bytes(fig)
    plt.close(fig)
    rule_columns = ("perturbation", "level", "rule", "within_10pct", "bin_accuracy")
    out.mkdir(exist_ok=True)
    files = [
        (out / "robustness.csv", csv_text(result.rows, COLUMNS)),
        (out / "robustness.png", png),
        (out / "robustness.md", robustness_markdown(result).encode()),
        (out / "fusion_rules.csv", csv_text(result.rules, rule_columns)),
    ]
    try:
        atomic_write_many(files)
    except OutputError as err:
        raise CliError(f"--out: {err}") from None
    for path, _ in files:
        print(path)
    return 0


def _cmd_learn_perturbed(args: argparse.Namespace) -> int:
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
        return _interrupted(stop, "finished runs are kept, the others checkpointed", command)
    for (name, scene, sensor), (mean, std) in result["runs"].items():
        print(f"{name:<20} {scene:<8} {sensor:<7} mean path (last 100 epochs) {mean:6.2f} m "
              f"+- {std:.2f}")  # fmt: skip
    print(f"wrote {args.out}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from torchnav.config import ConfigError
    from training.runs import Interrupted, RunError
    from training.sweep import load_spec, run_sweep

    try:
        spec = load_spec(args.spec)
        result = run_sweep(
            spec,
            args.out,
            backend=args.backend,
            workers=args.workers,
            address=args.ray_address,
            progress=not args.quiet,
        )
    except (RunError, ConfigError) as err:
        raise CliError(str(err)) from None
    except Interrupted as stop:
        command = ["torchnav", "sweep", args.spec, "--out", args.out]
        command += [f"--backend={args.backend}"] * (args.backend != "local")
        command += [f"--ray-address={args.ray_address}"] * (args.ray_address is not None)
        command += [f"--workers={args.workers}"] * (args.workers is not None)
        command += ["--quiet"] * args.quiet
        others = "checkpointed" if args.backend == "local" else "start again"
        return _interrupted(stop, f"finished cells are kept, the others {others}", command)
    late = min(spec.late_epochs, spec.epochs)
    for cell in result.cells:
        rows = [r for r in result.rows if r["cell"] == cell.folder]
        if rows:
            mean = sum(r["late_mean_path_cm"] for r in rows) / len(rows) / 100
            print(f"{cell.folder}  mean path (last {late} epochs) {mean:.2f} m")
    if result.failures:
        raise CliError(result.failure_message())
    print(
        f"swept {len(result.cells)} cells x {spec.seeds} seeds x {spec.epochs} epochs in "
        f"{result.wall_time_s:.1f} s ({result.backend}, {result.workers} at once); wrote "
        f"{Path(args.out) / 'sweep.csv'}, summary.md and sweep.png"
    )
    return 0


def _cmd_audit(args: argparse.Namespace) -> int:
    from torchnav.audit import near_wall_audit

    cfg = _sensing_config(args)
    scene = _scene_arg(args.scene)
    sensors = ["gt", "stereo", "flow", "fused"] if args.sensor == "all" else [args.sensor]
    for name in sensors:
        res = near_wall_audit(
            scene, name, steps=args.steps, num_envs=args.robots, seed=args.seed,
            camera=cfg.camera, config=cfg.env, stereo=cfg.stereo, flow=cfg.flow,
            perturb=cfg.perturb,
        )  # fmt: skip
        if args.json:
            print(json.dumps({"scene": args.scene, "sensor": name, **res}))
            continue
        by = "  ".join(f"{k} {100 * v:.1f}%" for k, v in res["far_by_distance"].items())
        print(
            f"{args.scene} {name:<6} walls within 10 cm: near bin {100 * res['near_bin']:.1f}%, "
            f"far {100 * res['far']:.2f}% of {res['near_samples']} samples; far by cm: {by}; "
            f"false near {100 * res['false_near']:.2f}%"
        )
    return 0


#: Torch threads per subcommand unless ``--threads`` or ``OMP_NUM_THREADS`` says otherwise
#: (``None``: torch's own choice, one thread per core). One thread where the work is many
#: small operations (the learners' per-step tensors, one 50 x 50 frame at a time) and for
#: ``estimate``'s batches: on a machine whose cores are busy, extra threads wait on each
#: other instead of working. ``bench`` measures the library at torch's own thread count
#: and reports it.
DEFAULT_THREADS: dict[str, int | None] = {
    "accuracy": 1,
    "estimate": 1,
    "render": 1,
    "figure3": 1,
    "train": 1,
    "reproduce": 1,
    "bench": None,
    "audit": 1,
    "robustness": 1,
    "learn-perturbed": 1,
    "sweep": 1,
}


def _threads(args: argparse.Namespace) -> int | None:
    """The torch threads to use, ``None`` to leave torch's own choice (``OMP_NUM_THREADS``)."""
    if args.threads is not None:
        return int(args.threads)
    if os.environ.get("OMP_NUM_THREADS", "").strip():
        return None
    return DEFAULT_THREADS[args.command]


def _threads_help(command: str) -> str:
    default = DEFAULT_THREADS[command]
    if default is None:
        return "torch threads (default: OMP_NUM_THREADS if set, else torch's own, one per core)"
    extra = "; each experiment's worker process uses one" if command == "reproduce" else ""
    return f"torch threads (default {default}; OMP_NUM_THREADS instead if set{extra})"


#: ``--scene``'s help: the fixed scenes and the scene files.
_SCENE_HELP = "fig3, simple, complex, or a scene file PATH.toml or PATH.obj"
_POSE_HELP = "position x, z in cm and heading in deg from +z toward +x (|heading| <= 1e9 deg)"


def _parser() -> _Parser:
    from torchnav import __version__

    p = _Parser(prog="torchnav", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"torchnav {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def add(name: str, **kwargs: Any) -> _Parser:
        command = sub.add_parser(name, **kwargs)
        command.add_argument(
            "--threads", type=_positive_int, default=None, metavar="N", help=_threads_help(name)
        )
        return command

    def config_options(
        command: _Parser,
        config_help: str = "the camera, stereo, flow, env and perturb sections of a run's "
        "config.toml (a training run's other keys are ignored; default: Table 1's values)",
        set_help: str = "override one dotted key after --config, e.g. "
        "perturb.flow_sigma_px=0.2 or camera.width=100; repeatable (default: none)",
    ) -> None:
        command.add_argument("--config", metavar="FILE.toml", help=config_help)
        command.add_argument("--set", action="append", metavar="KEY=VALUE", help=set_help)

    e = add("estimate", help="wall distances at given poses, or from camera images")
    config_options(e)
    e.add_argument(
        "--scene",
        help=f"the scene: {_SCENE_HELP} (required, except with --images; no default)",
    )
    e.add_argument(
        "--pose",
        nargs=3,
        type=_finite,
        metavar=("X", "Z", "HEADING_DEG"),
        help=f"one pose: {_POSE_HELP} (default: the Fig. 3 pose 10 5 30 with --scene fig3; "
        "required otherwise unless --poses is given)",
    )
    e.add_argument(
        "--poses",
        metavar="FILE.csv",
        help="many poses: a CSV file with the header x,z,heading_deg[,v,omega_deg] "
        "(cm, deg, cm/frame, deg/frame); errors name its lines (default: none, use --pose)",
    )
    e.add_argument(
        "--motion",
        nargs=2,
        type=_finite,
        metavar=("V", "OMEGA_DEG"),
        help="the flow sensor's motion: forward speed in cm/frame and yaw rate in deg/frame, "
        "positive to the right (default 2 0, the forward action; with --scene fig3 and no "
        "--pose the Fig. 3 motion 0 30)",
    )
    e.add_argument(
        "--sensor",
        choices=[
            "gt",
            "stereo",
            "flow",
            "fused",
            "stereo-image",
            "flow-image",
            "fused-image",
            "all",
        ],
        default="all",
        help="which distances besides the ground truth; all: stereo, flow and fused (both "
        "cues fused per direction) (default all); with --images stereo, flow or all",
    )
    e.add_argument(
        "--images",
        metavar="DIR",
        type=_in_dir_arg,
        help="estimate from camera images instead of a scene: DIR holds left.png, right.png "
        "(stereo), next.png and optionally prev.png (flow) and camera.toml, as render "
        "--images writes them (default: none, render the scene)",
    )
    e.add_argument(
        "--json",
        action="store_true",
        help="one JSON object per pose on stdout (default: a text table per pose)",
    )
    e.set_defaults(func=_cmd_estimate)

    r = add("render", help="depth, disparity and optic flow arrays (.npz)")
    config_options(r)
    r.add_argument("--scene", required=True, help=f"the scene: {_SCENE_HELP} (required)")
    r.add_argument(
        "--pose",
        nargs=3,
        type=_finite,
        required=True,
        metavar=("X", "Z", "HEADING_DEG"),
        help=f"the pose: {_POSE_HELP} (required)",
    )
    r.add_argument(
        "--motion",
        nargs=2,
        type=_finite,
        metavar=("V", "OMEGA_DEG"),
        help="forward speed in cm/frame and yaw rate in deg/frame of eq. 3's flow "
        "(default 0 0: no motion, zero flow)",
    )
    r.add_argument(
        "--out",
        metavar="FILE.npz",
        help="the arrays depth (cm), valid, disparity (cm), flow (cm/frame on the image "
        "plane), x, y (cm); - for stdout (required unless --images; no default)",
    )
    r.add_argument(
        "--images",
        metavar="DIR",
        type=_out_dir_arg,
        help="also (or only) the image sensors' camera images: left.png, right.png, "
        "prev.png, next.png and camera.toml, in DIR, created if missing (default: none)",
    )
    r.add_argument(
        "--texture-seed",
        type=_nonneg_int,
        default=0,
        metavar="N",
        help="added to every texture's seed for --images: other textures, same room (default 0)",
    )
    r.add_argument(
        "--png",
        metavar="FILE.png",
        help="also a picture of depth, disparity and flow; - for stdout (default: none)",
    )
    r.set_defaults(func=_cmd_render, on_sigterm=True)

    f = add("figure3", help="the paper's Fig. 3 panels as PNG")
    f.add_argument(
        "--out",
        required=True,
        type=_out_dir_arg,
        metavar="DIR",
        help="folder for fig3_*.png and figure3.png, created if missing; its parent must "
        "exist (required)",
    )
    f.set_defaults(func=_cmd_figure3, on_sigterm=True)

    t = add(
        "train",
        help="train the tabular Q-learner (or a DQN)",
        description="Train a learner into DIR. With --resume the run's configuration comes "
        "from DIR; of the options given, only a higher --epochs (training continues) and "
        "--checkpoint-every may differ from it. The configuration is --config's file, then "
        "the options named, then each --set.",
    )
    t.add_argument(
        "--config",
        metavar="FILE.toml",
        help="a run's configuration in the format of its config.toml (any subset of keys; "
        "default: every key's default)",
    )
    t.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override one dotted key, e.g. env.turn_deg=20 or perturb.flow_sigma_px=0.2; "
        "repeatable (default: none)",
    )
    t.add_argument("--scene", default=None, help=f"the scene: {_SCENE_HELP} (default simple)")
    t.add_argument(
        "--sensor",
        choices=["gt", "stereo", "flow", "fused", "stereo-image", "flow-image", "fused-image"],
        default=None,
        help="where the robot's distances come from (default gt, the ground truth); fused: "
        "stereo and flow fused per direction; the -image sensors measure in rendered images "
        "(the extra 'images')",
    )
    t.add_argument(
        "--epochs", type=_positive_int, default=None, help="epochs per seed (default 500)"
    )
    t.add_argument(
        "--seeds", type=_positive_int, default=None, help="seeds SEED, SEED+1, ... (default 1)"
    )
    t.add_argument("--seed", type=_nonneg_int, default=None, help="the first seed (default 0)")
    t.add_argument(
        "--out",
        required=True,
        type=_out_dir_arg,
        metavar="DIR",
        help="the run's folder: config, metrics, checkpoints, policy (required)",
    )
    t.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in DIR with its own configuration (default: start a new run; "
        "DIR must hold none)",
    )
    t.add_argument(
        "--checkpoint-every",
        type=_positive_int,
        default=None,
        metavar="STEPS",
        help="environment steps between checkpoints (default 5000)",
    )
    t.add_argument(
        "--quiet", action="store_true", help="no progress bar (default: a bar on stderr)"
    )
    t.add_argument(
        "--learner",
        choices=["tabular", "dqn"],
        default=None,
        help="the tabular Q-learner (default tabular) or torchrl's DQN (training/dqn.py)",
    )
    t.add_argument(
        "--dqn-input",
        choices=["state", "distances"],
        default=None,
        help="DQN input: the one-hot state index or the three scaled distances "
        "(default state; only with --learner dqn)",
    )
    t.add_argument(
        "--dqn-epsilon",
        choices=["paper", "exploration"],
        default=None,
        help="DQN exploration: the paper's (greedy with probability 0.7) or the standard "
        "annealed one (random 1.0 -> 0.05 over 10 000 frames) (default paper; only with "
        "--learner dqn)",
    )
    t.set_defaults(func=_cmd_train)

    rp = add(
        "reproduce",
        help="the paper's six experiments, Fig. 4 and Table 2",
        description="Run the paper's six experiments into DIR. Rerunning the same command "
        "reuses the finished experiments and resumes the interrupted ones (Ctrl-C stops "
        "them at a checkpoint).",
    )
    rp.add_argument(
        "--out",
        required=True,
        type=_out_dir_arg,
        metavar="DIR",
        help="folder for the runs, fig4.png, table2.md and summary.json (required)",
    )
    rp.add_argument(
        "--epochs",
        type=_positive_int,
        default=None,
        help=f"epochs per seed (default {REPRODUCE_EPOCHS}, or {FULL_EPOCHS} with --full)",
    )
    rp.add_argument(
        "--seeds",
        type=_positive_int,
        default=None,
        help=f"seeds per experiment (default {REPRODUCE_SEEDS}, or {FULL_SEEDS} with --full)",
    )
    rp.add_argument(
        "--full",
        action="store_true",
        help=f"the paper's protocol: {FULL_EPOCHS} epochs x {FULL_SEEDS} seeds; --epochs and "
        "--seeds still override it, and the summary says so (default: the quick protocol)",
    )
    rp.add_argument(
        "--quiet", action="store_true", help="no progress bar (default: a bar on stderr)"
    )
    config_options(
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
    rp.set_defaults(func=_cmd_reproduce)

    a = add("accuracy", help="the image sensors against the analytic ones (docs/images.md)")
    a.add_argument(
        "--scene",
        action="append",
        metavar="SCENE",
        help=f"a scene ({_SCENE_HELP}), repeatable (default: simple, complex and "
        "torchnav/scenes/gallery.toml)",
    )
    a.add_argument(
        "--poses", type=_positive_int, default=200, help="random poses per scene (default 200)"
    )
    a.add_argument("--seed", type=_nonneg_int, default=0, help="the poses' seed (default 0)")
    a.add_argument(
        "--json", action="store_true", help="the results as JSON (default: Markdown tables)"
    )
    a.add_argument(
        "--figure",
        metavar="PNG",
        help="also analytic and estimated disparity and flow side by side at --figure-pose "
        "in the first scene (default: none)",
    )
    a.add_argument(
        "--figure-pose",
        nargs=3,
        type=_finite,
        metavar=("X", "Z", "HEADING_DEG"),
        help=f"the figure's pose: {_POSE_HELP} (default -10 -5 60)",
    )
    a.add_argument(
        "--figure-motion",
        nargs=2,
        type=_finite,
        metavar=("V", "OMEGA_DEG"),
        help="the figure's motion, cm/step and deg/step (default 2 0)",
    )
    a.set_defaults(func=_cmd_accuracy, on_sigterm=True)

    b = add("bench", help="frames/s of rendering and perception, env steps/s")
    b.add_argument(
        "--json", action="store_true", help="the results as JSON on stdout (default: a table)"
    )
    b.add_argument(
        "--full",
        action="store_true",
        help="also 100x100, 200x200, batches 1024, 4096 and the scaling plot "
        "(default: 50x50, batches up to 256)",
    )
    b.add_argument(
        "--out",
        metavar="PNG",
        help=f"the scaling plot of --full (default {BENCH_PLOT} in the current folder)",
    )
    b.set_defaults(func=_cmd_bench)

    rb = add("robustness", help="each sensor's accuracy as each perturbation grows")
    config_options(rb)
    rb.add_argument(
        "--out",
        required=True,
        type=_out_dir_arg,
        metavar="DIR",
        help="folder for robustness.csv, robustness.png, robustness.md and fusion_rules.csv, "
        "created if missing; its parent must exist (required)",
    )
    rb.add_argument(
        "--quick",
        action="store_true",
        help=f"four or five levels per perturbation, {ROBUSTNESS_QUICK_POSES} poses "
        f"(default: the whole sweep, {ROBUSTNESS_POSES} poses)",
    )
    rb.add_argument("--scene", default="simple", help=f"the scene: {_SCENE_HELP} (default simple)")
    rb.add_argument(
        "--poses", type=_positive_int, default=None, help="poses per level (default: see --quick)"
    )
    rb.add_argument(
        "--seed",
        type=_nonneg_int,
        default=0,
        help="seed of the poses, motions and noise (default 0)",
    )
    rb.add_argument(
        "--quiet", action="store_true", help="no progress bar (default: a bar on stderr)"
    )
    rb.set_defaults(func=_cmd_robustness, on_sigterm=True)

    lp = add("learn-perturbed", help="stereo, flow and fused learners under each perturbation")
    lp.add_argument(
        "--out",
        required=True,
        type=_out_dir_arg,
        metavar="DIR",
        help="folder for the runs, summary.md and fig4_perturbed.png; finished runs in it are "
        "reused (required)",
    )
    lp.add_argument(
        "--epochs", type=_positive_int, default=300, help="epochs per seed (default 300)"
    )
    lp.add_argument("--seeds", type=_positive_int, default=4, help="seeds per run (default 4)")
    lp.add_argument(
        "--jobs", type=_positive_int, default=None, help="worker processes (default: CPU count)"
    )
    lp.add_argument(
        "--quiet", action="store_true", help="no progress bar (default: a bar on stderr)"
    )
    lp.set_defaults(func=_cmd_learn_perturbed)

    sw = add(
        "sweep",
        help="a grid of training runs over configuration keys, on this machine or Ray",
        description="Train one run per cell of SPEC's grid into DIR/<cell>/ (docs/sweeps.md), "
        "then write DIR/sweep.csv, summary.md (mean and 95 %% t-interval over seeds) and "
        "sweep.png. Rerunning the same command skips finished cells and resumes interrupted "
        "ones; a cell that fails is reported and the others go on.",
    )
    sw.add_argument(
        "spec",
        metavar="SPEC.toml",
        help="the sweep: epochs, seeds, an optional [base] configuration (a run's "
        "config.toml) and a [grid] (or [[grid]] tables) of dotted keys with lists of values",
    )
    sw.add_argument(
        "--out",
        required=True,
        type=_out_dir_arg,
        metavar="DIR",
        help="folder for the cells' run folders and the results, created if missing; its "
        "parent must exist (required)",
    )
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
        type=_positive_int,
        metavar="N",
        help="cells trained at once, at most (default: local, the CPU count; ray, as many "
        "as the cluster's CPUs take, and a local Ray gets N CPUs)",
    )
    sw.add_argument(
        "--quiet", action="store_true", help="no progress bar (default: a bar on stderr)"
    )
    sw.set_defaults(func=_cmd_sweep)

    a = add("audit", help="how often each sensor reads a wall within 10 cm in the near bin")
    config_options(a)
    a.add_argument("--scene", default="simple", help=f"the scene: {_SCENE_HELP} (default simple)")
    a.add_argument(
        "--sensor",
        choices=["gt", "stereo", "flow", "fused", "all"],
        default="all",
        help="the sensor(s) audited; all: gt, stereo, flow and fused (default all)",
    )
    a.add_argument(
        "--steps",
        type=_positive_int,
        default=1500,
        help="batched random-action steps (default 1500)",
    )
    a.add_argument("--robots", type=_positive_int, default=32, help="robots (default 32)")
    a.add_argument(
        "--seed",
        type=_nonneg_int,
        default=0,
        help="seed of the start poses and the actions (default 0)",
    )
    a.add_argument(
        "--json", action="store_true", help="one JSON object per sensor (default: a text line)"
    )
    a.set_defaults(func=_cmd_audit)
    return p


class _Terminated(BaseException):
    """SIGTERM, raised where the process was, so that ``finally`` clauses clean up."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise _Terminated(signum)


def _run(args: argparse.Namespace) -> int:
    """``args.func(args)`` with :func:`_threads` torch threads (restored afterwards)."""
    threads = _threads(args)
    if threads is None:
        return _run_command(args)
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _run_command(args)
    finally:
        torch.set_num_threads(previous)


def _run_command(args: argparse.Namespace) -> int:
    """``args.func(args)``; commands marked ``on_sigterm`` turn SIGTERM into an exception
    while they run, so a kill between writing and renaming leaves no temporary file."""
    if not getattr(args, "on_sigterm", False):
        return int(args.func(args))
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread: leave signals alone
        return int(args.func(args))
    try:
        return int(args.func(args))
    finally:
        signal.signal(signal.SIGTERM, previous)


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    """Warnings as one line each on stderr, ``torchnav: warning: ...``."""
    print(f"torchnav: warning: {message}", file=sys.stderr)


def _silence_stdout() -> None:
    """Point stdout at the null device, so that flushing it at exit cannot fail again (the
    standard answer to a closed pipe, Python's ``signal`` documentation)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
        pass  # stdout is not a file descriptor (e.g. captured in-process)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (2 on bad input, 130 on Ctrl-C, 143 on SIGTERM,
    0 where the reader of stdout closed it early).

    Warnings print one line each, ``torchnav: warning: ...`` (a scene's, such as a mesh
    without a floor, once per scene file: :func:`torchnav.scene.load_obj_scene`).
    """
    try:
        args = _parser().parse_args(argv)
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            status = _run(args)
        sys.stdout.flush()  # a closed pipe shows here, not at the interpreter's exit
        return status
    except BrokenPipeError:  # e.g. `torchnav estimate ... | head -1`: the reader is done
        _silence_stdout()
        return 0
    except _Terminated:
        print("torchnav: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except CliError as err:
        print(f"torchnav: error: {err}", file=sys.stderr)
        return 2
    except (ValueError, TypeError, OSError) as err:  # library validation errors
        print(f"torchnav: error: {err}", file=sys.stderr)
        return 2
    except ImportError as err:  # an optional extra that is not installed names itself
        if getattr(err, "extra", None) is None:
            raise
        print(f"torchnav: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("torchnav: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
