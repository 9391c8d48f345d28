"""Tests of torchnav.robustness: the near-wall pose set.

- the free rows are those of a study without the near set;
- the outputs report both sets.
"""

from __future__ import annotations

import pytest

from layers.checks import InputError
from torchnav.robustness import (
    COLUMNS,
    POSE_SETS,
    RULE_COLUMNS,
    SENSORS,
    robustness_markdown,
    robustness_study,
    study_figure,
)

#: A tiny sweep: each single noise at its level, the unperturbed model.
TINY = {"disparity_sigma_px": (2.0,), "flow_sigma_px": (2.0,), "dropout": (0.0,)}


@pytest.fixture(scope="module")
def study():
    return robustness_study("simple", poses=5, near_poses=4, levels=TINY, seed=2)


def test_near_poses_are_checked():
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


def test_outputs_report_both_pose_sets(study):
    text = robustness_markdown(study)
    section = text.split("## flow_sigma_px (px/frame)")[1].split("\n## ")[0]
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
