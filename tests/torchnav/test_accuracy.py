"""Tests of the accuracy study of the image sensors (torchnav.accuracy).

Run with ``-s`` to see the accuracy table of the small study.
"""

from __future__ import annotations

import pytest

pytest.importorskip("cv2")

from torchnav.accuracy import accuracy_study, format_accuracy
from torchnav.scene import get_scene


def test_small_accuracy_study(capsys):
    """Seeded poses in ``simple``: the image sensors come close to the analytic ones. The
    targets (0.9 and 0.8 of the analytic shares) are measured over 200 poses per room in
    ``docs/images.md``; 12 poses leave room for chance."""
    r = accuracy_study(get_scene("simple"), 12, seed=0)
    with capsys.disabled():
        print("\n" + format_accuracy([r]))
    assert r["stereo"]["within10"] >= 0.8
    assert r["stereo-image"]["within10"] >= 0.6 * r["stereo"]["within10"]
    assert r["flow-image"]["within10"] >= 0.5 * r["flow"]["within10"]
    assert r["fused-image"]["within10"] >= 0.5 * r["fused"]["within10"]
    assert r["ratio"]["fused-image"] == r["fused-image"]["within10"] / r["fused"]["within10"]
    assert r["pixels"]["disparity_cm"]["median_rel"] < 0.05
    assert r["pixels"]["flow_cm_per_step"]["median_rel"] < 0.1
    assert 0.5 < r["pixels"]["disparity_cm"]["coverage"] <= 1.0
