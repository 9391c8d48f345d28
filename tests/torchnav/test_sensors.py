"""The stereo and flow sensors on rendered frames: accuracy, batch independence, Fig. 3."""

from __future__ import annotations

import math

import pytest
import torch

from torchnav import Camera, get_scene
from torchnav.config import FlowConfig, StereoConfig
from torchnav.kinematics import sample_free_poses
from torchnav.sensors import FlowSensor, GroundTruthSensor, StereoSensor, estimate_poses

CAM = Camera()
DIRS = (60.0, 0.0, -60.0)


def _action_motions(n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Cycle through the three learning actions: forward 2 cm, cw 30 deg, ccw 30 deg."""
    acts = torch.arange(n) % 3
    v = torch.where(acts == 0, 2.0, 0.0).double()
    turn = math.radians(30.0)
    w = torch.where(acts == 1, turn, torch.where(acts == 2, -turn, 0.0)).double()
    return acts, v, w


def _bracketing_directions() -> tuple[list[float], list[float]]:
    """Directions of the two pixel columns each distance column is interpolated between."""
    f = CAM.focal_length
    lo, hi = [], []
    for beta in DIRS:
        j = math.floor(CAM.column_of(beta))
        x0 = -0.5 + (j + 0.5) / CAM.width
        lo.append(math.degrees(math.atan(x0 / f)))
        hi.append(math.degrees(math.atan((x0 + 1.0 / CAM.width) / f)))
    return lo, hi


@pytest.mark.parametrize("scene_name", ["simple", "complex"])
def test_accuracy_over_random_poses(scene_name):
    """>= 95 % of stereo and >= 90 % of flow distances within 10 % of ground truth.

    Accuracy is judged where the true range lies in the bank (1-100 cm). In ``complex`` a
    wall end can fall between the two pixel columns a distance is read from; there the
    sensor cannot resolve which wall the ray meets, so the thresholds are checked on the
    directions whose ground truth is the same (within 10 %) along both bracketing pixel
    columns, and the share over all directions is printed beside it.
    """
    scene = get_scene(scene_name)
    n = 240
    poses = sample_free_poses(scene, n, torch.Generator().manual_seed(1))
    _, v, w = _action_motions(n)
    gt = GroundTruthSensor(scene, CAM, DIRS)(poses)
    stereo = StereoSensor(scene, CAM, DIRS, StereoConfig())(poses)
    flow = FlowSensor(scene, CAM, DIRS, FlowConfig())(poses, v, w)
    assert torch.isfinite(stereo).all() and torch.isfinite(flow).all()
    lo, hi = _bracketing_directions()
    gt_lo = GroundTruthSensor(scene, CAM, lo)(poses)
    gt_hi = GroundTruthSensor(scene, CAM, hi)(poses)
    in_bank = (gt >= 1) & (gt <= 100)
    resolvable = in_bank & ((gt_lo - gt).abs() <= 0.1 * gt) & ((gt_hi - gt).abs() <= 0.1 * gt)

    def share(est: torch.Tensor, mask: torch.Tensor) -> float:
        return float(((est - gt).abs() <= 0.1 * gt)[mask].double().mean())

    print(
        f"\n{scene_name}: {n} poses x 3 directions; within 10 % of ground truth — "
        f"all in bank ({int(in_bank.sum())}): stereo {share(stereo, in_bank):.1%}, "
        f"flow {share(flow, in_bank):.1%}; resolvable ({int(resolvable.sum())}): "
        f"stereo {share(stereo, resolvable):.1%}, flow {share(flow, resolvable):.1%}"
    )
    mask = in_bank if scene_name == "simple" else resolvable
    assert int(mask.sum()) >= 600  # at least 200 poses' worth of directions are judged
    assert share(stereo, mask) >= 0.95
    assert share(flow, mask) >= 0.90


@pytest.mark.parametrize("sensor", ["stereo", "flow"])
def test_batched_equals_single_bitwise(sensor):
    """A frame's estimates do not depend on the batch it is in (bit for bit)."""
    scene = get_scene("complex")
    poses = sample_free_poses(scene, 7, torch.Generator().manual_seed(3))
    _, v, w = _action_motions(7)
    if sensor == "stereo":
        s = StereoSensor(scene, CAM, DIRS, StereoConfig())
        batch = s.read(poses)
        singles = [s.read(poses[k : k + 1]) for k in range(7)]
        fields = ("distances", "confidence", "ground", "wall")
    else:
        s = FlowSensor(scene, CAM, DIRS, FlowConfig())
        batch = s.read(poses, v, w)
        singles = [s.read(poses[k : k + 1], v[k : k + 1], w[k : k + 1]) for k in range(7)]
        fields = ("distances", "confidence", "yaw_rate", "v_trans", "v", "ground", "wall")
    for k, one in enumerate(singles):
        for name in fields:
            assert torch.equal(getattr(batch, name)[k], getattr(one, name)[0]), (k, name)


def test_fig3_estimates():
    (res,) = estimate_poses(get_scene("fig3"), [[10.0, 5.0, 30.0]], [[0.0, 30.0]])
    assert res["ground_truth"] == pytest.approx([20.0, 11.547005, 11.547005], abs=1e-6)
    assert res["stereo"]["distances"] == pytest.approx([20.0, 11.547, 11.547], abs=1.0)
    assert res["flow"]["distances"] == pytest.approx([20.0, 11.547, 11.547], abs=1.0)
    assert res["flow"]["omega_deg"] == pytest.approx(30.0, abs=1.0)
    assert abs(res["flow"]["v_trans"]) == pytest.approx(5.24, abs=0.4)


@pytest.mark.parametrize(
    "pose,match",
    [
        ([100.0, 0.0, 0.0], "outside the room"),
        ([30.0, 0.0, 0.0], "on a wall"),
        ([float("nan"), 0.0, 0.0], "finite"),
    ],
)
def test_estimate_bad_poses(pose, match):
    with pytest.raises(ValueError, match=match):
        estimate_poses(get_scene("simple"), [pose], [[2.0, 0.0]], ["gt"])
