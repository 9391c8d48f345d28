"""The robustness study: each sensor's accuracy as each perturbation grows (``torchnav
robustness``, ``docs/robustness.md``).

For every perturbation a sweep of levels (:data:`LEVELS`) runs from none to where the
sensors fail; at each level every sensor reads the same seeded random poses and actions on
the environment's per-step paths, pose ``k``'s noise from its own stream
(:func:`torchnav.perturb.frame_streams`). Two numbers per level and sensor:

- ``within_10pct`` — the share of distances within 10 % of the true range, over the
  directions whose true range lies in the distance bank (1 to 100 cm);
- ``bin_accuracy`` — the share of distances whose state bin (``(0, 10]``, ``(10, 20]``,
  beyond; ``docs/model.md`` §5) is the true range's, over all directions.

Every rule of :data:`torchnav.fusion.RULES` is scored on the same readings (the fusion-rule
comparison).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from layers import checks
from torchnav.camera import Camera
from torchnav.config import EnvConfig
from torchnav.envs.navigation import distance_bins
from torchnav.fusion import DEFAULT_RULE, RULES
from torchnav.kinematics import sample_free_poses
from torchnav.perturb import PerturbConfig, frame_streams
from torchnav.rng import make_generator
from torchnav.scene import Scene, load_scene
from torchnav.sensors import FlowSensor, GroundTruthSensor, StereoSensor, fuse_estimates

__all__ = [
    "COLUMNS", "LEVELS", "QUICK_LEVELS", "SENSORS", "RobustnessResult", "robustness_markdown",
    "robustness_study", "study_figure"
]  # fmt: skip

#: The sensors of the study, in the order of the outputs.
SENSORS: tuple[str, ...] = ("gt", "stereo", "flow", "fused")

#: Columns of ``robustness.csv``.
COLUMNS: tuple[str, ...] = ("perturbation", "level", "sensor", "within_10pct", "bin_accuracy")

#: The sweep of each perturbation (its :class:`PerturbConfig` field and unit), none first.
LEVELS: dict[str, tuple[float, ...]] = {
    "disparity_sigma_px": (0.0, 0.1, 0.2, 0.5, 1.0, 2.0, 4.0),
    "disparity_step_px": (0.0, 0.25, 0.5, 1.0, 2.0, 4.0),
    "flow_sigma_px": (0.0, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0),
    "dropout": (0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.6),
    "pitch_deg": (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, -1.0, -2.0, -5.0, -10.0, -20.0),
    "height_error_cm": (0.0, 0.5, 1.0, 2.0, 5.0, -0.5, -1.0, -2.0, -5.0),
}

#: ``--quick``'s sweep: fewer levels.
QUICK_LEVELS: dict[str, tuple[float, ...]] = {
    "disparity_sigma_px": (0.0, 0.2, 1.0, 4.0),
    "disparity_step_px": (0.0, 0.5, 1.0, 4.0),
    "flow_sigma_px": (0.0, 0.05, 0.2, 1.0),
    "dropout": (0.0, 0.1, 0.4, 0.8),
    "pitch_deg": (0.0, 2.0, 10.0, -2.0, -10.0),
    "height_error_cm": (0.0, 1.0, 5.0, -1.0, -5.0),
}

#: Units of the levels, for the outputs.
UNITS: dict[str, str] = {
    "disparity_sigma_px": "px",
    "disparity_step_px": "px",
    "flow_sigma_px": "px/frame",
    "dropout": "share",
    "pitch_deg": "deg",
    "height_error_cm": "cm",
}


@dataclass
class RobustnessResult:
    """What :func:`robustness_study` returns.

    Attributes:
        rows: One dictionary per perturbation, level and sensor (:data:`COLUMNS`).
        rules: The same for every fusion rule: ``perturbation, level, rule, within_10pct,
            bin_accuracy``.
        scene: The scene's name.
        poses: Poses per level.
        seed: The seed of the poses, motions and noise.
    """

    rows: list[dict[str, Any]]
    rules: list[dict[str, Any]]
    scene: str
    poses: int
    seed: int


def _scores(
    est: Tensor, gt: Tensor, in_bank: Tensor, edges: Sequence[float]
) -> tuple[float, float]:
    within = ((est - gt).abs() <= 0.1 * gt)[in_bank].double().mean()
    bins = (distance_bins(est, edges) == distance_bins(gt, edges)).double().mean()
    return float(within), float(bins)


def _motions(n: int, seed: int, config: EnvConfig) -> tuple[Tensor, Tensor]:
    """Random actions' motions: forward, or a turn to either side, each a third."""
    action = torch.randint(0, 3, (n,), generator=make_generator(seed, "robustness-motion"))
    turn = math.radians(config.turn_deg)
    v = torch.where(action == 0, config.step_cm, 0.0).to(torch.float64)
    om = torch.where(action == 1, turn, torch.where(action == 2, -turn, 0.0)).to(torch.float64)
    return v, om


def robustness_study(
    scene: Scene | str = "simple",
    *,
    poses: int = 400,
    levels: Mapping[str, Sequence[float]] | None = None,
    seed: int = 0,
    camera: Camera | None = None,
    config: EnvConfig | None = None,
    backend: str = "auto",
    progress: Callable[[int], object] | None = None,
) -> RobustnessResult:
    """Each sensor's accuracy at each level of each perturbation (module docstring).

    Args:
        scene: The scene (a name, a file or a :class:`Scene`).
        poses: Random free poses per level (the same at every level).
        levels: ``{perturbation: levels}`` (default :data:`LEVELS`).
        seed: Seed of the poses, the motions and the perturbations' noise.
        camera, config, backend: The camera, the task and the sensors' backend.
        progress: Called with 1 after each level (a progress bar's ``update``).

    Returns:
        A :class:`RobustnessResult`.

    Raises:
        InputError: an unknown perturbation (:func:`layers.checks.check_choice`), or a level
            :class:`PerturbConfig` refuses.

    Example:
        >>> res = robustness_study("simple", poses=8, levels={"dropout": [0.0, 0.5]})
        >>> sorted({r["sensor"] for r in res.rows}), len(res.rows)
        (['flow', 'fused', 'gt', 'stereo'], 8)
    """
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    camera = camera or Camera()
    config = config or EnvConfig()
    levels = dict(LEVELS if levels is None else levels)
    names = [f.name for f in PerturbConfig.__dataclass_fields__.values() if f.name != "seed"]
    for name in levels:
        checks.check_choice("perturbation", name, names)
    gens = [make_generator(seed + k, "robustness-pose") for k in range(poses)]
    p = sample_free_poses(sc, poses, gens, clearance=config.clearance)
    v, om = _motions(poses, seed, config)
    dirs = config.directions_deg
    gt = GroundTruthSensor(sc, camera, dirs, None if backend in ("auto", "native") else False)(p)
    in_bank = (gt >= 1.0) & (gt <= 100.0)
    cos_b = torch.cos(torch.deg2rad(torch.tensor(list(dirs), dtype=torch.float64)))
    edges = config.bin_edges
    rows: list[dict[str, Any]] = []
    rules: list[dict[str, Any]] = []
    for name, values in levels.items():
        for level in values:
            perturb = PerturbConfig(**{name: float(level)}, seed=seed)
            stereo = StereoSensor(sc, camera, dirs, backend=backend, perturb=perturb)
            flow = FlowSensor(sc, camera, dirs, backend=backend, perturb=perturb)
            streams = frame_streams(poses, seed)
            with checks.disabled():
                ds, cs = stereo(p, streams=streams, confidence=True)
                df, cf = flow(p, v, om, streams=streams, confidence=True)
            est = {"gt": gt, "stereo": ds, "flow": df}
            for rule in RULES:
                fused = fuse_estimates(ds, cs, df, cf, rule, perturb, camera, stereo.params,
                                       cos_b)[0]  # fmt: skip
                if rule == DEFAULT_RULE:
                    est["fused"] = fused
                w, b = _scores(fused, gt, in_bank, edges)
                rules.append({"perturbation": name, "level": float(level), "rule": rule,
                              "within_10pct": w, "bin_accuracy": b})  # fmt: skip
            for sensor in SENSORS:
                w, b = _scores(est[sensor], gt, in_bank, edges)
                rows.append({"perturbation": name, "level": float(level), "sensor": sensor,
                             "within_10pct": w, "bin_accuracy": b})  # fmt: skip
            if progress is not None:
                progress(1)
    return RobustnessResult(rows, rules, sc.name, poses, seed)


def _sorted_levels(rows: Sequence[dict[str, Any]], name: str) -> list[float]:
    return sorted({r["level"] for r in rows if r["perturbation"] == name})


def _table(rows: Sequence[dict[str, Any]], key: str, names: Sequence[str]) -> dict:
    return {(r["perturbation"], r["level"], r[key]): r for r in rows}


def robustness_markdown(result: RobustnessResult) -> str:
    """``robustness.md``: per perturbation a table of both scores by level and sensor, the
    fusion rules' within-10 % shares, and the fused sensor against the better single cue."""
    rows, by = result.rows, _table(result.rows, "sensor", SENSORS)
    rules = _table(result.rules, "rule", RULES)
    out = [
        f"# Robustness of the distance sensors ({result.scene})",
        "",
        f"{result.poses} seeded random free poses and motions (seed {result.seed}) per level; "
        "within 10 %: share of distances within 10 % of the true range (true range 1-100 cm); "
        "bins: share of distances in the true range's state bin. Written by "
        "`torchnav robustness`.",
    ]
    perturbations = list(dict.fromkeys(r["perturbation"] for r in rows))
    # Every perturbation's level 0 is the unperturbed model; a sweep without one has none.
    clean = {r["sensor"]: r["within_10pct"] for r in rows if r["level"] == 0.0}
    worst: list[str] = []
    for name in perturbations:
        out += ["", f"## {name} ({UNITS.get(name, '')})", ""]
        head = "| level | " + " | ".join(f"{s} within 10 % | {s} bins" for s in SENSORS)
        out += [head + " |", "|---" * (1 + 2 * len(SENSORS)) + "|"]
        for level in _sorted_levels(rows, name):
            cells = []
            for s in SENSORS:
                r = by[(name, level, s)]
                cells += [f"{100 * r['within_10pct']:.1f}", f"{100 * r['bin_accuracy']:.1f}"]
            out.append(f"| {level:g} | " + " | ".join(cells) + " |")
        out += ["", "Fusion rules, within 10 % (%):", ""]
        out += ["| level | " + " | ".join(RULES) + " | better single cue |",
                "|---" * (2 + len(RULES)) + "|"]  # fmt: skip
        for level in _sorted_levels(rows, name):
            best = max(by[(name, level, s)]["within_10pct"] for s in ("stereo", "flow"))
            cells = [f"{100 * rules[(name, level, r)]['within_10pct']:.1f}" for r in RULES]
            out.append(f"| {level:g} | " + " | ".join(cells) + f" | {100 * best:.1f} |")
            fused = by[(name, level, "fused")]["within_10pct"]
            both = all(by[(name, level, s)]["within_10pct"] < clean.get(s, 0.0) - 0.01
                       for s in ("stereo", "flow"))  # fmt: skip
            if fused < best - 0.005 or (both and best >= 0.005 and fused <= best):
                note = " (both cues degrade)" if both else ""
                worst.append(f"{name} = {level:g}: fused {100 * fused:.1f} % against "
                             f"{100 * best:.1f} %{note}")  # fmt: skip
    out += ["", "## Fused against the better single cue (within 10 %)", "",
            "The target: at least the better cue's share less 0.5 points, and strictly "
            "above it where both cues are more than a point under their level-0 share.",
            ""]  # fmt: skip
    out += [f"- {w}" for w in worst] or ["- met at every level"]
    return "\n".join(out) + "\n"


def study_figure(result: RobustnessResult) -> Any:
    """``robustness.png``: one column per perturbation; within-10 % share (top) and bin
    accuracy (bottom) against the level, one line per sensor."""
    import matplotlib.pyplot as plt

    rows = result.rows
    perturbations = list(dict.fromkeys(r["perturbation"] for r in rows))
    by = _table(rows, "sensor", SENSORS)
    fig, axes = plt.subplots(2, len(perturbations), figsize=(3.2 * len(perturbations), 6.0),
                             squeeze=False, sharey=True)  # fmt: skip
    styles = {"gt": ("k", ":"), "stereo": ("tab:blue", "-"), "flow": ("tab:orange", "-"),
              "fused": ("tab:green", "--")}  # fmt: skip
    for j, name in enumerate(perturbations):
        levels = _sorted_levels(rows, name)
        for i, key in enumerate(("within_10pct", "bin_accuracy")):
            ax = axes[i, j]
            for s in SENSORS:
                color, ls = styles[s]
                ys = [100 * by[(name, lv, s)][key] for lv in levels]
                ax.plot(levels, ys, ls, color=color, marker="o", ms=3, label=s)
            ax.set_ylim(0, 102)
            ax.grid(alpha=0.3)
            if i == 1:
                ax.set_xlabel(f"{name} ({UNITS.get(name, '')})")
            if j == 0:
                ax.set_ylabel("within 10 % (%)" if i == 0 else "right state bin (%)")
    axes[0, 0].legend(loc="lower left", fontsize=8)
    fig.suptitle(f"Sensor accuracy under perturbations ({result.scene}, {result.poses} poses)")
    fig.tight_layout()
    return fig
