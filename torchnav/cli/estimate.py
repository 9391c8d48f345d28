"""``torchnav estimate``: wall distances at given poses, or from camera images."""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
from pathlib import Path
from typing import Any

from torchnav.cli.common import (
    POSE_HELP,
    CliError,
    add_config,
    add_json,
    add_motion,
    add_pose,
    add_scene,
    in_dir,
    scene_arg,
    sensing_config,
)

HELP = "wall distances at given poses, or from camera images"
DESCRIPTION = (
    "Print the ground truth and each sensor's distances (cm) and confidences along the "
    "three visual directions at one pose (--pose), at every pose of a CSV file (--poses), "
    "or from a folder of camera images (--images, as render --images writes them). The "
    "templates come from --config and --set."
)

#: ``estimate --poses`` shows a progress bar from this many poses on (stderr a terminal).
PROGRESS_MIN_POSES = 500

#: ``estimate --images``'s ``--sensor`` choices and the pipelines each runs.
IMAGE_SENSORS = {"all": ("stereo", "flow"), "stereo": ("stereo",), "flow": ("flow",),
                 "fused": ("stereo", "flow")}  # fmt: skip

#: Widths of the text table of ``estimate``: the row names, then each direction's column.
NAME_WIDTH, COLUMN_WIDTH = 20, 14


def add_arguments(e: argparse.ArgumentParser) -> None:
    from torchnav.sensors import SENSOR_NAMES

    add_config(e)
    add_scene(e, None, note="required, except with --images; no default")
    add_pose(
        e,
        f"one pose: {POSE_HELP} (default: the Fig. 3 pose 10 5 30 with --scene fig3; "
        "required otherwise unless --poses is given)",
    )
    e.add_argument(
        "--poses",
        metavar="FILE.csv",
        help="many poses: a CSV file with the header x,z,heading_deg[,v,omega_deg] "
        "(cm, deg, cm/frame, deg/frame); errors name its lines (default: none, use --pose)",
    )
    add_motion(
        e,
        "the flow sensor's motion: forward speed in cm/frame and yaw rate in deg/frame, "
        "positive to the right (default 2 0, the forward action; with --scene fig3 and no "
        "--pose the Fig. 3 motion 0 30)",
    )
    e.add_argument(
        "--sensor",
        choices=[*SENSOR_NAMES, "all"],
        default="all",
        help="which distances besides the ground truth; all: stereo, flow and fused (both "
        "cues fused per direction) (default all); with --images stereo, flow, fused or all",
    )
    e.add_argument(
        "--images",
        metavar="DIR",
        type=in_dir,
        help="estimate from camera images instead of a scene: DIR holds left.png, right.png "
        "(stereo), next.png and optionally prev.png (flow) and camera.toml, as render "
        "--images writes them (default: none, render the scene)",
    )
    add_json(e, "one JSON object per pose on stdout", "a text table per pose")


def read_poses_csv(path: str) -> tuple[list[list[float]], list[list[float]] | None, list[int]]:
    """The poses, the motions (``None`` without those columns) and each pose's line.

    Raises:
        CliError: an unreadable file, a wrong header, a row that is not finite numbers.
    """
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


def progress_bar(total: int) -> Any:
    """A tqdm bar over ``total`` poses on stderr, or ``None``: only for a terminal (a log
    file or a pipe gets no control characters) and at least :data:`PROGRESS_MIN_POSES`."""
    if total < PROGRESS_MIN_POSES or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="pose", desc="estimate", file=sys.stderr, leave=False)


def _poses(args: argparse.Namespace) -> tuple[list[list[float]], list[Any], list[str]]:
    """The poses, motions and error labels of ``--pose``/``--poses``/``--motion``."""
    from torchnav.scene import FIG3_MOTION, FIG3_POSE

    if args.pose is not None and args.poses is not None:
        raise CliError("--pose and --poses: give one of them, not both")
    if args.poses is not None:
        poses, motions, lines = read_poses_csv(args.poses)
        labels = [f"--poses: {args.poses} line {line}" for line in lines]
        if motions is None:
            default = args.motion if args.motion is not None else [2.0, 0.0]
            motions = [list(default)] * len(poses)
        return poses, motions, labels
    if args.pose is None:
        if args.scene != "fig3":
            raise CliError("--pose: required except for --scene fig3 (which uses the Fig. 3 pose)")
        pose = list(FIG3_POSE)
        motion = list(args.motion) if args.motion is not None else list(FIG3_MOTION)
    else:
        pose = list(args.pose)
        motion = list(args.motion) if args.motion is not None else [2.0, 0.0]
    return [pose], [motion], ["--pose"]


def run(args: argparse.Namespace) -> int:
    """Print the distances at the poses (or of the images); 0."""
    from torchnav.sensors import estimate_poses

    cfg = sensing_config(args)
    if args.images is not None:
        return estimate_images(args, cfg)
    if args.scene is None:
        raise CliError("--scene: required (or --images DIR to read images)")
    scene = scene_arg(args.scene)
    poses, motions, labels = _poses(args)
    named = {"all": ["stereo", "flow", "fused"], "gt": []}.get(args.sensor, [args.sensor])
    sensors = ["gt", *named]
    bar = progress_bar(len(poses)) if args.poses is not None else None
    try:
        results = estimate_poses(
            scene, poses, motions, sensors, cfg.camera, cfg.env.directions_deg, cfg.stereo,
            cfg.flow, labels=labels, progress=bar.update if bar is not None else None,
            perturb=cfg.perturb, images=cfg.images,
        )  # fmt: skip
    finally:
        if bar is not None:
            bar.close()
    for res in results:
        print(json.dumps(res) if args.json else format_estimate(res))
    return 0


def estimate_images(args: argparse.Namespace, cfg: Any) -> int:
    """``estimate --images DIR``: the stereo and flow distances of a folder of images, with
    the templates and directions of ``cfg`` (``--config``/``--set``; no perturbation)."""
    from torchnav.images import ImageError, estimate_image_set

    for option, value in (("--scene", args.scene), ("--pose", args.pose),
                          ("--poses", args.poses), ("--motion", args.motion)):  # fmt: skip
        if value is not None:
            raise CliError(f"{option}: not with --images (the images are the input)")
    if args.sensor not in IMAGE_SENSORS:
        raise CliError(
            f"--sensor: with --images one of {', '.join(IMAGE_SENSORS)}, got {args.sensor!r}"
        )
    if cfg.perturb.active:
        raise CliError("--set: perturb.*: not with --images (the images are measured as they are)")
    try:
        res = estimate_image_set(args.images, IMAGE_SENSORS[args.sensor], cfg.stereo, cfg.flow,
                                 cfg.images, directions_deg=cfg.env.directions_deg)  # fmt: skip
    except ImageError as err:
        raise CliError(f"--images: {err}") from None
    if "stereo" in res and "flow" in res:  # all, fused: both cues fused, as the scene form
        res["fused"] = fused_entry(res["stereo"], res["flow"], cfg.stereo, cfg.flow)
        if args.sensor == "fused":
            del res["stereo"], res["flow"]
    if args.json:
        print(json.dumps(res))
        return 0
    cal = res["calibration"]
    print(
        f"images {args.images}: {cal['width']} x {cal['height']} pixels, f = "
        f"{cal['focal_length_px']:.3f} px, baseline {cal['baseline_cm']:g} cm, frames "
        f"{cal['frame_interval']:g} steps apart"
    )
    print(format_rows(res))
    return 0


def fused_entry(
    stereo: dict[str, Any], flow: dict[str, Any], stereo_params: Any, flow_params: Any
) -> dict[str, Any]:
    """The fused ``{distances, confidence}`` of an image set's stereo and flow entries, by
    :func:`torchnav.fusion.fuse`'s default rule from their measured ``variance`` (an image
    set has no known motion: eq. R5 is absent) with each cue's width from its parameter
    object (``stereo_params``, ``flow_params``), as the ``fused-image`` sensor fuses."""
    import torch

    from torchnav.fusion import fuse

    def t(entry: dict[str, Any], key: str) -> Any:
        return torch.tensor([entry[key]], dtype=torch.float64)

    d, c = fuse(t(stereo, "distances"), t(stereo, "confidence"), t(flow, "distances"),
                t(flow, "confidence"), measured=(t(stereo, "variance"), t(flow, "variance")),
                stereo_params=stereo_params,
                flow_params=flow_params)  # fmt: skip
    return {"distances": d[0].tolist(), "confidence": c[0].tolist()}


def format_estimate(res: dict[str, Any]) -> str:
    """One pose's results as an aligned table: distances (cm) and confidences (0 to 1) per
    direction, then the flow sensor's motion estimate."""
    x, z, h = res["pose"]
    v, omega = res["motion"]
    return (
        f"pose x={x:g} cm, z={z:g} cm, heading={h:g} deg; "
        f"motion v={v:g} cm/frame, omega={omega:g} deg/frame\n{format_rows(res)}"
    )


def format_rows(res: dict[str, Any]) -> str:
    """The direction header, the ground truth (where given) and each sensor's distances,
    confidences and flow motion estimate, as rows of the ``estimate`` table."""
    names = ("stereo", "flow", "fused", "stereo-image", "flow-image", "fused-image")
    width = max([NAME_WIDTH] + [len(n) + 12 for n in names if n in res])

    def row(name: str, cells: list[str]) -> str:
        return f"  {name:<{width}}" + "".join(f"{c:>{COLUMN_WIDTH}}" for c in cells)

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
