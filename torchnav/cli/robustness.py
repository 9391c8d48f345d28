"""``torchnav robustness``: each sensor's accuracy as each perturbation grows."""

from __future__ import annotations

import argparse
import csv
import io
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from torchnav.cli.common import (
    CliError,
    add_config,
    add_count,
    add_out,
    add_quiet,
    add_scene,
    add_seed,
    figure_png,
    nonneg_int,
    out_file,
    scene_arg,
    sensing_config,
)

HELP = "each sensor's accuracy as each perturbation grows"
DESCRIPTION = (
    "Measure each sensor's accuracy (distances within 10 %, bins read right) at random "
    "free poses and at poses near a wall as each perturbation (and both noises at once) "
    "grows level by level, and how each fusion rule does; write robustness.csv, "
    "robustness.png, robustness.md and fusion_rules.csv into DIR."
)

#: ``torchnav robustness``'s poses per level, and with ``--quick``.
POSES, QUICK_POSES = 400, 100

#: The files of ``--out``.
NAMES = ("robustness.csv", "robustness.png", "robustness.md", "fusion_rules.csv")


def add_arguments(rb: argparse.ArgumentParser) -> None:
    add_config(rb)
    add_out(rb, f"folder for {', '.join(NAMES[:-1])} and {NAMES[-1]}")
    rb.add_argument(
        "--quick",
        action="store_true",
        help=f"three to five levels per perturbation, {QUICK_POSES} poses "
        f"(default: the whole sweep, {POSES} poses)",
    )
    add_scene(rb)
    add_count(rb, "--poses", None, "free poses per level", "default: see --quick")
    rb.add_argument(
        "--near-poses",
        type=nonneg_int,
        default=None,
        help="poses per level whose nearest wall is under env.clearance (default: as many "
        "as --poses; 0: none)",
    )
    add_seed(rb, "seed of the poses, motions and noise")
    add_quiet(rb)


def csv_text(rows: list[dict[str, Any]], columns: Sequence[str]) -> bytes:
    """``rows`` as CSV with a header (floats with six decimals)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue().encode()


def run(args: argparse.Namespace) -> int:
    """Run the study, write its files and print their paths; 0."""
    from tqdm import tqdm

    from torchnav.io import OutputError, atomic_write_many
    from torchnav.robustness import (
        COLUMNS,
        LEVELS,
        QUICK_LEVELS,
        RULE_COLUMNS,
        robustness_markdown,
        robustness_study,
        study_figure,
    )

    cfg = sensing_config(args)
    scene = scene_arg(args.scene)
    out = Path(args.out)
    if out.is_dir():  # outputs that cannot be written are refused before any work
        for name in NAMES:
            out_file(str(out / name), "--out")
    levels = QUICK_LEVELS if args.quick else LEVELS
    poses = args.poses or (QUICK_POSES if args.quick else POSES)
    total = sum(len(v) for v in levels.values())
    with tqdm(total=total, unit="level", desc="robustness", file=sys.stderr,
              disable=args.quiet, leave=False) as bar:  # fmt: skip
        result = robustness_study(
            scene, poses=poses, levels=levels, seed=args.seed, camera=cfg.camera,
            config=cfg.env, progress=bar.update, near_poses=args.near_poses,
        )  # fmt: skip
    png = figure_png(study_figure(result))
    out.mkdir(exist_ok=True)
    files = [
        (out / NAMES[0], csv_text(result.rows, COLUMNS)),
        (out / NAMES[1], png),
        (out / NAMES[2], robustness_markdown(result).encode()),
        (out / NAMES[3], csv_text(result.rules, RULE_COLUMNS)),
    ]
    try:
        atomic_write_many(files)
    except OutputError as err:
        raise CliError(f"--out: {err}") from None
    for path, _ in files:
        print(path)
    return 0
