"""``torchnav audit``: how often each sensor reads a wall within 10 cm in the near bin."""

from __future__ import annotations

import argparse
import json
from typing import Any

from torchnav.cli.common import (
    add_config,
    add_count,
    add_json,
    add_png,
    add_scene,
    add_seed,
    figure_png,
    out_file,
    scene_arg,
    sensing_config,
    write_outputs,
)

HELP = "how often each sensor reads a wall within 10 cm in the near bin"
DESCRIPTION = (
    "Drive robots with random actions and count, for each sensor, how often a wall closer "
    "than 10 cm falls into the near bin (and how often it is read as far, or a far wall as "
    "near): the audit behind the bins of the 27 states. Or, given a file for the trace, "
    "follow one robot whose camera's pitch drifts and steps, and draw the calibrated stereo "
    "sensor's estimate against the truth."
)


def add_arguments(a: argparse.ArgumentParser) -> None:
    from torchnav.sensors import ANALYTIC_SENSOR_NAMES

    add_config(a)
    add_scene(a)
    a.add_argument(
        "--sensor",
        choices=[*ANALYTIC_SENSOR_NAMES, "all"],
        default="all",
        help="the sensor(s) audited; all: gt, stereo, flow and fused (default all)",
    )
    add_count(a, "--steps", 1500, "batched random-action steps")
    add_count(a, "--robots", 32, "robots")
    add_seed(a, "seed of the start poses and the actions")
    add_json(a, "one JSON object per sensor", "a text line")
    add_png(a, "--pitch-trace", "instead of the audit, drive one robot (--seed) while the "
            "true pitch drifts from 0 to 6 deg and steps to -4 deg "
            "(torchnav.audit.DRIFT_AND_STEP_DEG), and draw the calibrated stereo sensor's "
            "estimate against it; prints the largest error (--sensor, --steps, --robots, "
            "--json and the perturbations are not read)")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Print one line (or JSON object) per sensor; 0."""
    from torchnav.audit import near_wall_audit
    from torchnav.sensors import ANALYTIC_SENSOR_NAMES

    cfg = sensing_config(args)
    scene = scene_arg(args.scene)
    if args.pitch_trace is not None:
        return _pitch_trace(args, cfg, scene)
    sensors = list(ANALYTIC_SENSOR_NAMES) if args.sensor == "all" else [args.sensor]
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


def _pitch_trace(args: argparse.Namespace, cfg: Any, scene: Any) -> int:
    """``--pitch-trace``: the figure, and one line with the largest error; 0."""
    import math

    from torchnav.audit import pitch_trace, pitch_trace_figure

    path = out_file(args.pitch_trace, "--pitch-trace")
    trace = pitch_trace(scene, seed=args.seed, camera=cfg.camera, stereo=cfg.stereo,
                        config=cfg.env)  # fmt: skip
    err = [abs(e - p) for e, p in zip(trace["estimate"], trace["truth"], strict=True)
           if not math.isnan(e)]  # fmt: skip
    fig = pitch_trace_figure(trace, f"Calibrated stereo, {args.scene} room: the pitch "
                                    "estimate against the truth")  # fmt: skip
    write_outputs([("--pitch-trace", path, figure_png(fig))])
    print(f"{args.scene}: {len(trace['truth'])} frames, {len(err)} with an estimate, "
          f"largest error {max(err, default=math.nan):.3f} deg, "
          f"{int(sum(trace['restart']))} restarts; wrote {path}")  # fmt: skip
    return 0
