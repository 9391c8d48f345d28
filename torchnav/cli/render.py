"""``torchnav render``: depth, disparity and optic flow arrays, and camera images."""

from __future__ import annotations

import argparse
import io
import math
import sys
from pathlib import Path
from typing import Any

from torchnav.cli.common import (
    POSE_HELP,
    STDOUT,
    CliError,
    add_config,
    add_motion,
    add_out,
    add_out_folder,
    add_png,
    add_pose,
    add_scene,
    figure_png,
    nonneg_int,
    out_file,
    scene_arg,
    sensing_config,
    write_outputs,
)

HELP = "depth, disparity and optic flow arrays (.npz)"
DESCRIPTION = (
    "Render the scene at one pose: the arrays the sensors read (depth, disparity, eq. 3's "
    "optic flow) into an .npz file (--out), a picture of them (--png), and the image "
    "sensors' camera images (--images), which estimate --images reads back."
)


def add_arguments(r: argparse.ArgumentParser) -> None:
    add_config(r)
    add_scene(r, required=True)
    add_pose(r, f"the pose: {POSE_HELP} (required)", required=True)
    add_motion(
        r,
        "forward speed in cm/frame and yaw rate in deg/frame of eq. 3's flow "
        "(default 0 0: no motion, zero flow)",
    )
    add_out(
        r,
        "the arrays depth (cm), valid, disparity (cm), flow (cm/frame on the image "
        "plane), x, y (cm); - for stdout (required unless --images; no default)",
        folder=False,
        metavar="FILE.npz",
    )
    add_out_folder(
        r,
        "--images",
        "also (or only) the image sensors' camera images: left.png, right.png, prev.png, "
        "next.png and camera.toml, in DIR (default: none)",
        required=False,
    )
    r.add_argument(
        "--texture-seed",
        type=nonneg_int,
        default=0,
        metavar="N",
        help="added to every texture's seed for --images: other textures, same room (default 0)",
    )
    add_png(r, "--png", "also a picture of depth, disparity and flow; - for stdout")


def run(args: argparse.Namespace) -> int:
    """Write the arrays (and the picture, and the images); 0."""
    import numpy as np

    from torchnav.sensors import render_signals

    scene = scene_arg(args.scene)
    if args.out is None and args.images is None:
        raise CliError("--out: required (or --images DIR for camera images)")
    if args.out is None:
        if args.png:
            raise CliError("--png: pictures the arrays of --out; add --out")
        return render_images(args, scene)
    if args.out == STDOUT and args.png == STDOUT:
        raise CliError("--out and --png: only one of them can be - (standard output)")
    out = out_file(args.out, "--out", stdout=True)
    png = out_file(args.png, "--png", stdout=True) if args.png else None
    if STDOUT in (args.out, args.png) and sys.stdout.isatty():
        option = "--out" if args.out == STDOUT else "--png"
        raise CliError(f"{option}: - writes binary data; redirect standard output first")
    motion = list(args.motion) if args.motion is not None else [0.0, 0.0]
    cfg = sensing_config(args)
    arrays = render_signals(
        scene, list(args.pose), motion, cfg.camera, cfg.stereo.baseline, cfg.flow.offset,
        label="--pose", perturb=cfg.perturb,
    )  # fmt: skip
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    items: list[tuple[str, Path | None, bytes]] = [("--out", out, buf.getvalue())]
    if args.png:
        from torchnav.plotting import signals_figure, signals_title

        fig = signals_figure(arrays, title=signals_title(args.scene, args.pose, motion))
        items.append(("--png", png, figure_png(fig)))
    write_outputs(items)
    if args.images is not None:
        return render_images(args, scene)
    return 0


def render_images(args: argparse.Namespace, scene: Any) -> int:
    """``render --images DIR``: the image sensors' images and ``camera.toml``."""
    from torchnav.images import ImageParams, render_image_set, write_image_set
    from torchnav.io import OutputError
    from torchnav.sensors import check_poses_in_scene, poses_tensor

    motion = list(args.motion) if args.motion is not None else [0.0, 0.0]
    pose = poses_tensor([list(args.pose)], ["--pose"])
    check_poses_in_scene(scene, pose, ["--pose"])
    image_set = render_image_set(
        scene, pose, motion[0], math.radians(motion[1]),
        images=ImageParams(texture_seed=args.texture_seed),
    )  # fmt: skip
    try:
        write_image_set(args.images, image_set)
    except OutputError as err:
        raise CliError(f"--images: {err}") from None
    return 0
