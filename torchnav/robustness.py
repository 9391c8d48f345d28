"""The robustness study: each sensor's accuracy as each perturbation grows (``torchnav
robustness``, ``docs/robustness.md``).

For every perturbation a sweep of levels (:data:`LEVELS`) runs from none to where the
sensors fail; a perturbation is a :class:`PerturbConfig` field, or a combination of fields
set to the same level at once (:data:`COMBINED`: ``noise_both``, the disparity's and the
flow's noise together). At each level every sensor reads the same seeded random poses and
actions on the environment's per-step paths, pose ``k``'s noise from its own stream
(:func:`torchnav.perturb.frame_streams`). The poses come in two sets (:data:`POSE_SETS`),
each scored on its own: ``free``, at least ``EnvConfig.clearance`` (2 cm) from every wall
(:func:`torchnav.kinematics.sample_free_poses`), and ``near``, whose nearest wall is closer
than that (:func:`torchnav.kinematics.sample_near_wall_poses`), where the learner's
collisions are decided. Two numbers per level, pose set and sensor:

- ``within_10pct`` — the share of distances within 10 % of the true range, over the
  directions whose true range lies in the distance bank (1 to 100 cm);
- ``bin_accuracy`` — the share of distances whose state bin (``(0, 10]``, ``(10, 20]``,
  beyond; ``docs/model.md`` §5) is the true range's, over all directions.

Every rule of :data:`torchnav.fusion.RULES` is scored on the same readings (the fusion-rule
comparison). The calibrated sensors (``stereo-cal``, ``flow-cal``, ``fused-cal``: both cues
with ``calibration = "ground-plane"``, ``docs/model.md`` §3.11) read the same poses, each
frame on its own (its own pitch and height estimate).

Seeds: free pose ``k`` of seed ``s`` comes from stream ``s + k`` of ``robustness-pose``, near
pose ``k`` from stream ``s + k`` of ``robustness-near-pose``; each set has its own motions'
stream, and the near poses' noise takes the frame streams after the free poses', so adding
the near set leaves every free number as it was.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from layers import FlowParams, StereoParams, checks
from torchnav.camera import Camera
from torchnav.config import EnvConfig
from torchnav.envs.navigation import distance_bins
from torchnav.fusion import DEFAULT_RULE, RULES
from torchnav.kinematics import sample_free_poses, sample_near_wall_poses
from torchnav.perturb import PerturbConfig, frame_streams
from torchnav.rng import make_generator
from torchnav.scene import Scene, load_scene
from torchnav.sensors import FlowSensor, GroundTruthSensor, StereoSensor, fuse_estimates

__all__ = [
    "COLUMNS", "COMBINED", "LEVELS", "PERTURBATIONS", "POSE_SETS", "QUICK_LEVELS", "RULE_COLUMNS",
    "SENSORS", "UNITS", "RobustnessResult", "perturbation_config", "robustness_markdown",
    "robustness_study", "study_figure"
]  # fmt: skip

#: The sensors of the study, in the order of the outputs: today's and the calibrated ones.
SENSORS: tuple[str, ...] = ("gt", "stereo", "flow", "fused", "stereo-cal", "flow-cal", "fused-cal")

#: The pose sets, in the order of the outputs: free (at least ``EnvConfig.clearance`` from
#: every wall) and near (the nearest wall closer than that).
POSE_SETS: tuple[str, ...] = ("free", "near")

#: Columns of ``robustness.csv``.
COLUMNS: tuple[str, ...] = (
    "perturbation", "level", "poses", "sensor", "within_10pct", "bin_accuracy"
)  # fmt: skip

#: Columns of ``fusion_rules.csv``.
RULE_COLUMNS: tuple[str, ...] = (
    "perturbation", "level", "poses", "rule", "within_10pct", "bin_accuracy"
)  # fmt: skip

#: Combined perturbations: each name sets these :class:`PerturbConfig` fields to its level.
COMBINED: dict[str, tuple[str, ...]] = {
    "noise_both": ("disparity_sigma_px", "flow_sigma_px"),
}

#: Every perturbation the study knows: the :class:`PerturbConfig` fields (but ``seed``),
#: then :data:`COMBINED`'s names.
PERTURBATIONS: tuple[str, ...] = (
    *(f.name for f in dataclasses.fields(PerturbConfig) if f.name != "seed"), *COMBINED
)  # fmt: skip

#: The sweep of each perturbation (:data:`PERTURBATIONS`; units in :data:`UNITS`), none first.
LEVELS: dict[str, tuple[float, ...]] = {
    "disparity_sigma_px": (0.0, 0.1, 0.2, 0.5, 1.0, 2.0, 4.0),
    "disparity_step_px": (0.0, 0.25, 0.5, 1.0, 2.0, 4.0),
    "flow_sigma_px": (0.0, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0),
    "noise_both": (0.0, 0.1, 0.2, 0.5, 1.0, 2.0),
    "dropout": (0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.6),
    "pitch_deg": (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, -1.0, -2.0, -5.0, -10.0, -20.0),
    "height_error_cm": (0.0, 0.5, 1.0, 2.0, 5.0, -0.5, -1.0, -2.0, -5.0),
}

#: ``--quick``'s sweep: fewer levels.
QUICK_LEVELS: dict[str, tuple[float, ...]] = {
    "disparity_sigma_px": (0.0, 0.2, 1.0, 4.0),
    "disparity_step_px": (0.0, 0.5, 1.0, 4.0),
    "flow_sigma_px": (0.0, 0.05, 0.2, 1.0),
    "noise_both": (0.0, 0.5, 1.0),
    "dropout": (0.0, 0.1, 0.4, 0.8),
    "pitch_deg": (0.0, 2.0, 10.0, -2.0, -10.0),
    "height_error_cm": (0.0, 1.0, 5.0, -1.0, -5.0),
}

#: Units of the levels, for the outputs.
UNITS: dict[str, str] = {
    "disparity_sigma_px": "px",
    "disparity_step_px": "px",
    "flow_sigma_px": "px/frame",
    "noise_both": "px and px/frame",
    "dropout": "share",
    "pitch_deg": "deg",
    "height_error_cm": "cm",
}

#: The calibrated sensors' parameters (the ``-cal`` sensors of :data:`SENSORS`).
_CAL_STEREO = StereoParams(calibration="ground-plane")
_CAL_FLOW = FlowParams(calibration="ground-plane")

#: Each pose set's random streams: its poses' and its motions'.
_STREAMS = {"free": ("robustness-pose", "robustness-motion"),
            "near": ("robustness-near-pose", "robustness-near-motion")}  # fmt: skip


@dataclass
class RobustnessResult:
    """What :func:`robustness_study` returns.

    Attributes:
        rows: One dictionary per perturbation, level, pose set and sensor (:data:`COLUMNS`).
        rules: The same for every fusion rule (:data:`RULE_COLUMNS`).
        scene: The scene's name.
        poses: Free poses per level.
        seed: The seed of the poses, motions and noise.
        near_poses: Near-wall poses per level (0: none).
        clearance: The distance in cm that separates the two sets.
    """

    rows: list[dict[str, Any]]
    rules: list[dict[str, Any]]
    scene: str
    poses: int
    seed: int
    near_poses: int = 0
    clearance: float = 2.0


@dataclass
class _PoseSet:
    """One pose set's poses, motions, true ranges and first frame stream."""

    name: str
    poses: Tensor
    v: Tensor
    om: Tensor
    gt: Tensor
    in_bank: Tensor
    start: int


def perturbation_config(name: str, level: float, seed: int = 0) -> PerturbConfig:
    """The perturbations of one level of the study: ``name`` (one of :data:`PERTURBATIONS`)
    at ``level``, every other field 0.

    Args:
        name: A :class:`PerturbConfig` field or a name of :data:`COMBINED` (each of its
            fields set to ``level``).
        level: The level, in the perturbation's unit (:data:`UNITS`).
        seed: The perturbations' seed (``PerturbConfig.seed``).

    Returns:
        A :class:`PerturbConfig`.

    Raises:
        InputError: an unknown name (the valid ones listed).
        ConfigError: a level :class:`PerturbConfig` refuses.

    Example:
        >>> cfg = perturbation_config("noise_both", 0.5)
        >>> cfg.disparity_sigma_px, cfg.flow_sigma_px, cfg.dropout
        (0.5, 0.5, 0.0)
    """
    checks.check_choice("perturbation", name, PERTURBATIONS)
    fields = COMBINED.get(name, (name,))
    return PerturbConfig(**{f: float(level) for f in fields}, seed=seed)


def _scores(
    est: Tensor, gt: Tensor, in_bank: Tensor, edges: Sequence[float]
) -> tuple[float, float]:
    within = ((est - gt).abs() <= 0.1 * gt)[in_bank].double().mean()
    bins = (distance_bins(est, edges) == distance_bins(gt, edges)).double().mean()
    return float(within), float(bins)


def _motions(n: int, seed: int, config: EnvConfig, stream: str) -> tuple[Tensor, Tensor]:
    """Random actions' motions: forward, or a turn to either side, each a third."""
    action = torch.randint(0, 3, (n,), generator=make_generator(seed, stream))
    turn = math.radians(config.turn_deg)
    v = torch.where(action == 0, config.step_cm, 0.0).to(torch.float64)
    om = torch.where(action == 1, turn, torch.where(action == 2, -turn, 0.0)).to(torch.float64)
    return v, om


def _pose_set(
    name: str, n: int, start: int, sc: Scene, seed: int, config: EnvConfig,
    truth: Callable[[Tensor], Tensor],
) -> _PoseSet:  # fmt: skip
    """Pose set ``name``: ``n`` poses of their own streams, with motions and true ranges."""
    pose_stream, motion_stream = _STREAMS[name]
    gens = [make_generator(seed + k, pose_stream) for k in range(n)]
    if name == "free":
        p = sample_free_poses(sc, n, gens, clearance=config.clearance)
    else:
        p = sample_near_wall_poses(sc, n, gens, config.clearance)
    v, om = _motions(n, seed, config, motion_stream)
    gt = truth(p)
    return _PoseSet(name, p, v, om, gt, (gt >= 1.0) & (gt <= 100.0), start)


def _cues(
    ps: _PoseSet, stereo: StereoSensor, flow: FlowSensor, perturb: PerturbConfig,
) -> tuple[Any, ...]:  # fmt: skip
    """Both cues' distances, confidences and measured variances at the pose set, each
    pose's own noise: ``(ds, cs, df, cf, (vs, vf))``."""
    streams = frame_streams(ps.poses.shape[0], perturb.seed, ps.start)
    with checks.disabled():
        ds, cs, vs = stereo(ps.poses, streams=streams, confidence=True, variance=True)
        df, cf, vf = flow(ps.poses, ps.v, ps.om, streams=streams, confidence=True, variance=True)
    return ds, cs, df, cf, (vs, vf)


def _score_set(
    ps: _PoseSet, sensors: Sequence[tuple[StereoSensor, FlowSensor]], perturb: PerturbConfig,
    camera: Camera, cos_b: Tensor, edges: Sequence[float],
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:  # fmt: skip
    """Every sensor's and every fusion rule's scores on one pose set (without the keys of
    the perturbation and level); ``sensors``: today's cues, then the calibrated ones."""
    (stereo, flow), (stereo_cal, flow_cal) = sensors
    ds, cs, df, cf, measured = _cues(ps, stereo, flow, perturb)
    est = {"gt": ps.gt, "stereo": ds, "flow": df}
    rules: list[dict[str, Any]] = []
    for rule in RULES:
        fused = fuse_estimates(ds, cs, df, cf, rule, perturb, camera, stereo.params, cos_b,
                               measured=measured)[0]  # fmt: skip
        if rule == DEFAULT_RULE:
            est["fused"] = fused
        w, b = _scores(fused, ps.gt, ps.in_bank, edges)
        rules.append({"rule": rule, "within_10pct": w, "bin_accuracy": b})
    ds, cs, df, cf, measured = _cues(ps, stereo_cal, flow_cal, perturb)
    est["stereo-cal"], est["flow-cal"] = ds, df
    est["fused-cal"] = fuse_estimates(ds, cs, df, cf, DEFAULT_RULE, perturb, camera,
                                      stereo_cal.params, cos_b, flow_params=flow_cal.params,
                                      measured=measured)[0]  # fmt: skip
    rows: list[dict[str, Any]] = []
    for sensor in SENSORS:
        w, b = _scores(est[sensor], ps.gt, ps.in_bank, edges)
        rows.append({"sensor": sensor, "within_10pct": w, "bin_accuracy": b})
    return rows, rules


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
    near_poses: int | None = None,
) -> RobustnessResult:
    """Each sensor's accuracy at each level of each perturbation (module docstring).

    Args:
        scene: The scene (a name, a file or a :class:`Scene`).
        poses: Random free poses per level (the same at every level).
        levels: ``{perturbation: levels}`` (default :data:`LEVELS`; the names of
            :data:`PERTURBATIONS`).
        seed: Seed of the poses, the motions and the perturbations' noise.
        camera, config, backend: The camera, the task and the sensors' backend.
        progress: Called with 1 after each level (a progress bar's ``update``).
        near_poses: Random near-wall poses per level, the nearest wall under
            ``config.clearance`` (default ``None``: as many as ``poses``; 0: no near set).

    Returns:
        A :class:`RobustnessResult`: the free set's rows, then the near set's, per level.

    Raises:
        InputError: an unknown perturbation (:func:`layers.checks.check_choice`), a bad
            count, or a level :class:`PerturbConfig` refuses.

    Example:
        >>> res = robustness_study("simple", poses=8, levels={"dropout": [0.0, 0.5]})
        >>> sorted({r["sensor"] for r in res.rows}), sorted({r["poses"] for r in res.rows})
        (['flow', 'flow-cal', 'fused', 'fused-cal', 'gt', 'stereo', 'stereo-cal'], ['free', 'near'])
        >>> len(res.rows)
        28
    """
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    camera = camera or Camera()
    config = config or EnvConfig()
    levels = dict(LEVELS if levels is None else levels)
    for name in levels:
        checks.check_choice("perturbation", name, PERTURBATIONS)
    near = checks.check_int("near_poses", poses if near_poses is None else near_poses)
    dirs = config.directions_deg
    truth = GroundTruthSensor(sc, camera, dirs, None if backend in ("auto", "native") else False)
    sets = [_pose_set("free", poses, 0, sc, seed, config, truth)]
    if near > 0:
        sets.append(_pose_set("near", near, poses, sc, seed, config, truth))
    cos_b = torch.cos(torch.deg2rad(torch.tensor(list(dirs), dtype=torch.float64)))
    rows: list[dict[str, Any]] = []
    rules: list[dict[str, Any]] = []
    for name, values in levels.items():
        for level in values:
            perturb = perturbation_config(name, float(level), seed)
            sensors = [
                (StereoSensor(sc, camera, dirs, sp, backend=backend, perturb=perturb),
                 FlowSensor(sc, camera, dirs, fp, backend=backend, perturb=perturb))
                for sp, fp in ((None, None), (_CAL_STEREO, _CAL_FLOW))
            ]  # fmt: skip
            for ps in sets:
                key = {"perturbation": name, "level": float(level), "poses": ps.name}
                got, by_rule = _score_set(ps, sensors, perturb, camera, cos_b,
                                          config.bin_edges)  # fmt: skip
                rows += [{**key, **r} for r in got]
                rules += [{**key, **r} for r in by_rule]
            if progress is not None:
                progress(1)
    return RobustnessResult(rows, rules, sc.name, poses, seed, near, config.clearance)


def _sorted_levels(rows: Sequence[dict[str, Any]], name: str) -> list[float]:
    return sorted({r["level"] for r in rows if r["perturbation"] == name})


def _keyed(rows: Sequence[dict[str, Any]], key: str) -> dict[tuple[Any, ...], dict[str, Any]]:
    """``rows`` by perturbation, level, pose set and ``key`` (the sensor or the rule)."""
    return {(r["perturbation"], r["level"], r["poses"], r[key]): r for r in rows}


def _pose_sets(result: RobustnessResult) -> list[str]:
    return [s for s in POSE_SETS if any(r["poses"] == s for r in result.rows)]


def _set_label(result: RobustnessResult, name: str) -> str:
    if name == "free":
        return f"free poses (every wall at least {result.clearance:g} cm away)"
    return f"near walls (the nearest under {result.clearance:g} cm)"


def _set_tables(
    result: RobustnessResult, name: str, pose_set: str, several: bool, worst: list[str]
) -> list[str]:
    """One pose set's tables of perturbation ``name``: the sensors' scores and the fusion
    rules'; the levels that miss the fusion target are appended to ``worst``."""
    rows, by = result.rows, _keyed(result.rows, "sensor")
    rules = _keyed(result.rules, "rule")
    # Every perturbation's level 0 is the unperturbed model; a sweep without one has none.
    clean = {r["sensor"]: r["within_10pct"] for r in rows
             if r["level"] == 0.0 and r["poses"] == pose_set}  # fmt: skip
    label = f", {_set_label(result, pose_set)}" if several else ""
    out = ["", f"Sensors{label}, within 10 % / bins (%):", ""] if several else [""]
    head = "| level | " + " | ".join(f"{s} within 10 % | {s} bins" for s in SENSORS)
    out += [head + " |", "|---" * (1 + 2 * len(SENSORS)) + "|"]
    for level in _sorted_levels(rows, name):
        cells = []
        for s in SENSORS:
            r = by[(name, level, pose_set, s)]
            cells += [f"{100 * r['within_10pct']:.1f}", f"{100 * r['bin_accuracy']:.1f}"]
        out.append(f"| {level:g} | " + " | ".join(cells) + " |")
    out += ["", f"Fusion rules{label}, within 10 % (%):", ""]
    out += ["| level | " + " | ".join(RULES) + " | better single cue |",
            "|---" * (2 + len(RULES)) + "|"]  # fmt: skip
    for level in _sorted_levels(rows, name):
        share = {s: by[(name, level, pose_set, s)]["within_10pct"] for s in SENSORS}
        best = max(share["stereo"], share["flow"])
        cells = [f"{100 * rules[(name, level, pose_set, r)]['within_10pct']:.1f}" for r in RULES]
        out.append(f"| {level:g} | " + " | ".join(cells) + f" | {100 * best:.1f} |")
        fused = share["fused"]
        both = all(share[s] < clean.get(s, 0.0) - 0.01 for s in ("stereo", "flow"))
        if fused < best - 0.005 or (both and best >= 0.005 and fused <= best):
            note = " (both cues degrade)" if both else ""
            worst.append(f"{name} = {level:g}: fused {100 * fused:.1f} % against "
                         f"{100 * best:.1f} %{note}")  # fmt: skip
    return out


def robustness_markdown(result: RobustnessResult) -> str:
    """``robustness.md``: per perturbation and pose set (free first) a table of both scores
    by level and sensor and one of the fusion rules' within-10 % shares; then, per pose set,
    the fused sensor against the better single cue."""
    sets = _pose_sets(result)
    several = len(sets) > 1
    near = (f", and {result.near_poses} near a wall (the nearest under {result.clearance:g} "
            "cm) with motions of their own" if "near" in sets else "")  # fmt: skip
    out = [
        f"# Robustness of the distance sensors ({result.scene})",
        "",
        f"{result.poses} seeded random free poses and motions (seed {result.seed}) per level"
        f"{near}; within 10 %: share of distances within 10 % of the true range (true range "
        "1-100 cm); bins: share of distances in the true range's state bin. Written by "
        "`torchnav robustness`.",
    ]
    perturbations = list(dict.fromkeys(r["perturbation"] for r in result.rows))
    worst: dict[str, list[str]] = {s: [] for s in sets}
    for name in perturbations:
        out += ["", f"## {name} ({UNITS.get(name, '')})"]
        if name in COMBINED:
            out += ["", f"Both at once: {' and '.join(COMBINED[name])} at the level."]
        for pose_set in sets:
            out += _set_tables(result, name, pose_set, several, worst[pose_set])
    out += [
        "",
        "## Fused against the better single cue (within 10 %)",
        "",
        "The target: at least the better cue's share less 0.5 points, and strictly above it "
        "where both cues are more than a point under their level-0 share.",
    ]
    for pose_set in sets:
        out += ["", f"{_set_label(result, pose_set).capitalize()}:", ""] if several else [""]
        out += [f"- {w}" for w in worst[pose_set]] or ["- met at every level"]
    return "\n".join(out) + "\n"


def study_figure(result: RobustnessResult) -> Any:
    """``robustness.png``: one column per perturbation; per pose set (free on top, then
    near) the within-10 % share and the bin accuracy against the level, one line per
    sensor."""
    import matplotlib.pyplot as plt

    rows = result.rows
    sets = _pose_sets(result)
    perturbations = list(dict.fromkeys(r["perturbation"] for r in rows))
    by = _keyed(rows, "sensor")
    nrows = 2 * len(sets)
    fig, axes = plt.subplots(nrows, len(perturbations),
                             figsize=(3.2 * len(perturbations), 3.0 * nrows),
                             squeeze=False, sharey=True)  # fmt: skip
    styles = {"gt": ("k", ":"), "stereo": ("tab:blue", "-"), "flow": ("tab:orange", "-"),
              "fused": ("tab:green", "--"), "stereo-cal": ("tab:purple", "-."),
              "flow-cal": ("tab:brown", "-."), "fused-cal": ("tab:olive", ":")}  # fmt: skip
    metrics = (("within_10pct", "within 10 % (%)"), ("bin_accuracy", "right state bin (%)"))
    for j, name in enumerate(perturbations):
        levels = _sorted_levels(rows, name)
        for k, pose_set in enumerate(sets):
            for m, (key, what) in enumerate(metrics):
                i = 2 * k + m
                ax = axes[i, j]
                for s in SENSORS:
                    color, ls = styles[s]
                    ys = [100 * by[(name, lv, pose_set, s)][key] for lv in levels]
                    ax.plot(levels, ys, ls, color=color, marker="o", ms=3, label=s)
                ax.set_ylim(0, 102)
                ax.grid(alpha=0.3)
                if i == nrows - 1:
                    ax.set_xlabel(f"{name} ({UNITS.get(name, '')})")
                if j == 0:
                    ax.set_ylabel(f"{pose_set}: {what}" if len(sets) > 1 else what)
    axes[0, 0].legend(loc="lower left", fontsize=8)
    near = f", {result.near_poses} near a wall" if "near" in sets else ""
    fig.suptitle(f"Sensor accuracy under perturbations ({result.scene}, {result.poses} "
                 f"free poses{near})")  # fmt: skip
    fig.tight_layout()
    return fig
