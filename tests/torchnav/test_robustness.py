"""Tests of torchnav.robustness: the near-wall pose set and the combined perturbations.

- the free rows are those of a study without the near set, the near poses lie within the
  clearance of a wall;
- ``noise_both`` sets both noises: its level 0 is the unperturbed model, its stereo and
  flow at a level are those of the single noises at that level;
- unknown names raise and list every valid name; the outputs report both sets.
"""

from __future__ import annotations

import dataclasses

import pytest

from layers.checks import InputError
from torchnav.perturb import PerturbConfig
from torchnav.robustness import (
    COLUMNS,
    COMBINED,
    LEVELS,
    PERTURBATIONS,
    POSE_SETS,
    QUICK_LEVELS,
    RULE_COLUMNS,
    SENSORS,
    UNITS,
    perturbation_config,
    robustness_markdown,
    robustness_study,
    study_figure,
)

#: A tiny sweep: the combined noise, each single noise at its level, the unperturbed model.
TINY = {"noise_both": (0.0, 2.0), "disparity_sigma_px": (2.0,), "flow_sigma_px": (2.0,),
        "dropout": (0.0,)}  # fmt: skip


def _scores(rows, perturbation, level, pose_set="free"):
    """``{sensor: (within 10 %, bins)}`` of one perturbation, level and pose set."""
    key = (perturbation, level, pose_set)
    return {r["sensor"]: (r["within_10pct"], r["bin_accuracy"]) for r in rows
            if (r["perturbation"], r["level"], r["poses"]) == key}  # fmt: skip


@pytest.fixture(scope="module")
def study():
    return robustness_study("simple", poses=5, near_poses=4, levels=TINY, seed=2)


def test_tables_name_every_perturbation_with_a_unit():
    names = [f.name for f in dataclasses.fields(PerturbConfig) if f.name != "seed"]
    assert PERTURBATIONS == (*names, *COMBINED)
    for fields in COMBINED.values():
        assert len(fields) > 1 and set(fields) <= set(names)
    for table in (LEVELS, QUICK_LEVELS):
        assert set(table) <= set(PERTURBATIONS) and set(table) <= set(UNITS)
        assert all(levels[0] == 0.0 for levels in table.values())
    assert LEVELS["noise_both"] == (0.0, 0.1, 0.2, 0.5, 1.0, 2.0)
    assert QUICK_LEVELS["noise_both"] == (0.0, 0.5, 1.0)
    assert COLUMNS[:3] == RULE_COLUMNS[:3] == ("perturbation", "level", "poses")


def test_perturbation_config_sets_the_fields_of_a_name():
    both = perturbation_config("noise_both", 0.5, seed=3)
    assert both == PerturbConfig(disparity_sigma_px=0.5, flow_sigma_px=0.5, seed=3)
    assert perturbation_config("dropout", 0.1) == PerturbConfig(dropout=0.1)
    assert perturbation_config("noise_both", 0.0) == PerturbConfig()


def test_unknown_perturbations_raise_listing_the_valid_names():
    with pytest.raises(InputError, match=r"perturbation: unknown 'noise_all'.*'noise_both'"):
        robustness_study("simple", poses=1, levels={"noise_all": [0.0]})
    with pytest.raises(InputError, match=r"unknown 'seed'.*'height_error_cm', 'noise_both'\]"):
        perturbation_config("seed", 1.0)
    with pytest.raises(InputError, match="near_poses: expected an integer >= 0"):
        robustness_study("simple", poses=1, levels={"dropout": [0.0]}, near_poses=-1)


def test_free_rows_are_unchanged_by_the_near_set(study):
    alone = robustness_study("simple", poses=5, near_poses=0, levels=TINY, seed=2)
    assert {r["poses"] for r in alone.rows} == {"free"} and alone.near_poses == 0
    assert [r for r in study.rows if r["poses"] == "free"] == alone.rows
    assert [r for r in study.rules if r["poses"] == "free"] == alone.rules
    levels = sum(len(v) for v in TINY.values())
    assert len(study.rows) == levels * len(POSE_SETS) * len(SENSORS)
    assert all(list(r) == list(COLUMNS) for r in study.rows)
    assert all(list(r) == list(RULE_COLUMNS) for r in study.rules)
    assert (study.poses, study.near_poses, study.clearance) == (5, 4, 2.0)


def test_the_combined_noise_sets_both_noises(study):
    for pose_set in POSE_SETS:
        clean = _scores(study.rows, "dropout", 0.0, pose_set)
        assert _scores(study.rows, "noise_both", 0.0, pose_set) == clean
        both = _scores(study.rows, "noise_both", 2.0, pose_set)
        assert both["stereo"] == _scores(study.rows, "disparity_sigma_px", 2.0, pose_set)["stereo"]
        assert both["flow"] == _scores(study.rows, "flow_sigma_px", 2.0, pose_set)["flow"]
        assert both["stereo"] != clean["stereo"] and both["flow"] != clean["flow"]


def test_outputs_report_both_pose_sets(study):
    text = robustness_markdown(study)
    section = text.split("## noise_both (px and px/frame)")[1].split("\n## ")[0]
    assert "disparity_sigma_px and flow_sigma_px at the level" in section
    free = section.index("Sensors, free poses (every wall at least 2 cm away)")
    near = section.index("Sensors, near walls (the nearest under 2 cm)")
    assert free < section.index("Fusion rules, free poses") < near
    assert near < section.index("Fusion rules, near walls")
    summary = text.split("## Fused against the better single cue (within 10 %)")[1]
    assert summary.index("Free poses (") < summary.index("Near walls (")
    assert "5 seeded random free poses and motions (seed 2) per level, and 4 near a wall" in text
    import matplotlib.pyplot as plt

    fig = study_figure(study)
    assert len(fig.axes) == 2 * len(POSE_SETS) * len(TINY)
    plt.close(fig)


def test_the_calibrated_sensors_mend_what_they_calibrate():
    """At 5 deg of pitch the calibrated stereo beats today's, at a 1 cm height error the
    calibrated flow does, and at level both read as today's (stereo exactly)."""
    levels = {"pitch_deg": (0.0, 5.0), "height_error_cm": (1.0,)}
    rows = robustness_study("simple", poses=60, near_poses=30, levels=levels, seed=4).rows
    for pose_set in POSE_SETS:
        level = _scores(rows, "pitch_deg", 0.0, pose_set)
        assert level["stereo-cal"] == level["stereo"]
        assert abs(level["flow-cal"][0] - level["flow"][0]) <= 0.05
        pitched = _scores(rows, "pitch_deg", 5.0, pose_set)
        assert pitched["stereo-cal"][1] > pitched["stereo"][1] + 0.02  # bins read right
        high = _scores(rows, "height_error_cm", 1.0, pose_set)
        assert high["flow-cal"][0] > high["flow"][0] + 0.2


def test_the_measured_reliability_keeps_to_the_better_cue():
    """Both noises at once (0.5 px and px/frame; stereo the better cue) and disparity noise
    alone (2 px; flow the better cue): the default rule, weighing by the variances the
    pipelines measure, reads within 2 points of the better cue in both, while ``gated``,
    which knows only the disparity noise, falls well below it under both noises."""
    levels = {"noise_both": (0.5,), "disparity_sigma_px": (2.0,)}
    res = robustness_study("simple", poses=80, near_poses=0, levels=levels, seed=7)
    for name, level in (("noise_both", 0.5), ("disparity_sigma_px", 2.0)):
        cues = _scores(res.rows, name, level)
        rules = {r["rule"]: r["within_10pct"] for r in res.rules
                 if (r["perturbation"], r["level"]) == (name, level)}  # fmt: skip
        best = max(cues["stereo"][0], cues["flow"][0])
        assert cues["fused"][0] == rules["reliability"] >= best - 0.02, (name, cues, rules)
        if name == "noise_both":
            assert rules["gated"] < best - 0.03
