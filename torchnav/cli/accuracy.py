"""``torchnav accuracy``: the image sensors against the analytic ones."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence

from torchnav.cli.common import (
    POSE_HELP,
    add_count,
    add_json,
    add_motion,
    add_png,
    add_pose,
    add_scene,
    add_seed,
    figure_png,
    out_file,
    scene_arg,
    write_outputs,
)

HELP = "the image sensors against the analytic ones (docs/images.md)"
DESCRIPTION = (
    "Measure the image sensors (disparity and flow matched in rendered camera images) "
    "against the analytic ones at random poses in each scene: the share of distances "
    "within 10 % and of bins read right, as Markdown tables (docs/images.md); --figure "
    "draws one pose's maps side by side."
)

#: The scenes measured without ``--scene``: the fixed two and the textured gallery room.
DEFAULT_SCENES = ("simple", "complex", "gallery")


def add_arguments(a: argparse.ArgumentParser) -> None:
    add_scene(a, repeat=True, note=f"default: {', '.join(DEFAULT_SCENES)}")
    add_count(a, "--poses", 200, "random poses per scene")
    add_seed(a, "the poses' seed")
    add_json(a, "the results as JSON", "Markdown tables")
    add_png(a, "--figure", "also analytic and estimated disparity and flow side by side at "
            "--figure-pose in the first scene")  # fmt: skip
    add_pose(a, f"the figure's pose: {POSE_HELP} (default -10 -5 60)", "--figure-pose")
    add_motion(a, "the figure's motion, cm/step and deg/step (default 2 0)", "--figure-motion")


def accuracy_scenes(specs: Sequence[str] | None) -> list[str]:
    """The scenes of ``accuracy``: those given, or :data:`DEFAULT_SCENES`."""
    return list(specs) if specs else list(DEFAULT_SCENES)


def run(args: argparse.Namespace) -> int:
    """Print the accuracy tables (and write the figure); 0."""
    from torchnav.accuracy import accuracy_figure, accuracy_study, format_accuracy

    scenes = [scene_arg(spec) for spec in accuracy_scenes(args.scene)]
    figure = out_file(args.figure, "--figure") if args.figure else None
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
        from torchnav.sensors import check_poses_in_scene, poses_tensor

        scene = scenes[0]
        where = list(args.figure_pose) if args.figure_pose is not None else [-10.0, -5.0, 60.0]
        pose = poses_tensor([where], ["--figure-pose"])
        check_poses_in_scene(scene, pose, ["--figure-pose"])
        v, omega = args.figure_motion if args.figure_motion is not None else (2.0, 0.0)
        x, z, h = where
        fig = accuracy_figure(scene, pose, v, math.radians(omega),
                              title=f"scene {scene.name}: pose x = {x:g} cm, z = {z:g} cm, "
                              f"heading = {h:g} deg; motion v = {v:g} cm/step, omega = "
                              f"{omega:g} deg/step")  # fmt: skip
        write_outputs([("--figure", figure, figure_png(fig))])
    if args.json:
        print(json.dumps(rows))
    else:
        print(format_accuracy(rows))
    return 0
