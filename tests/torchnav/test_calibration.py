"""The calibrated sensors (``stereo.calibration``, ``flow.calibration = "ground-plane"``) in
the simulator.

- The pitch estimate follows a pitch that changes from frame to frame (a drift, a step).
- In the environment each robot keeps its last estimate (``SensorMemory``), which holds in
  frames without ground, is forgotten when the robot restarts, and is saved in
  ``state_dict``; the fused sensor shares its stereo cue's memory.
- The per-step distances (the whole image levelled) equal the reference path's.
- Near walls at +-5 deg of pitch the calibrated sensor reads the near bin (the audit), and
  with a level camera its distances are today's to within half a point of accuracy.
- The calibrated flow keeps 90 % of its distances within 10 % at +-1 cm of height error and
  today's accuracy at the right height; a robot's running estimate converges to the true
  ratio, and the fused sensor keeps both cues' estimates.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from layers import FlowParams, InputError, StereoParams
from torchnav.audit import near_wall_audit
from torchnav.camera import Camera
from torchnav.envs.navigation import NavigationEnv
from torchnav.kinematics import sample_free_poses
from torchnav.perturb import PerturbConfig
from torchnav.scene import get_scene
from torchnav.sensors import FlowSensor, FusedSensor, GroundTruthSensor, SensorMemory, StereoSensor

CALIBRATED = StereoParams(calibration="ground-plane")
CAL_FLOW = FlowParams(calibration="ground-plane")
DIRS = (60.0, 0.0, -60.0)


def _sensor(pitch_deg: float, params: StereoParams = CALIBRATED) -> StereoSensor:
    return StereoSensor(get_scene("simple"), Camera(), DIRS, params,
                        perturb=PerturbConfig(pitch_deg=pitch_deg))  # fmt: skip


def test_the_estimate_follows_a_drift_and_a_step():
    pose = torch.tensor([[0.0, -5.0, 0.0]], dtype=torch.float64)  # 20 cm from a wall
    truth = [0.5 * k for k in range(11)] + [-3.0] * 3  # a drift to 5 deg, then a step to -3
    memory = SensorMemory(1)
    got = []
    for pitch in truth:
        _sensor(pitch)(pose, memory=memory)
        got.append(math.degrees(float(memory.get()[0])))
    assert got == pytest.approx(truth, abs=1e-6)


def test_a_robot_s_estimate_follows_the_drift_and_step_along_its_run():
    from torchnav.audit import DRIFT_AND_STEP_DEG, pitch_trace

    schedule = DRIFT_AND_STEP_DEG[::2]  # a faster drift: 0.1 deg per frame
    trace = pitch_trace("complex", schedule, seed=3)
    err = [abs(e - p) for e, p in zip(trace["estimate"], trace["truth"], strict=True)]
    # a frame without ground keeps the last estimate (a short lag); one frame of the 130
    # can misread (a wall face fitted as floor: 3.2 deg at -4 on one run), the next is right
    assert sum(e > 0.5 for e in err) <= 0.02 * len(err)
    assert sum(e < 1e-6 for e in err) >= 0.9 * len(err)
    assert err[-1] < 1e-6
    assert sum(trace["restart"]) > 0  # collisions: the memory was forgotten and refilled
    with pytest.raises(InputError, match="pitch_deg: expected at least one frame"):
        pitch_trace("simple", [])


def test_without_ground_the_robot_s_last_estimate_holds():
    sensor = _sensor(5.0)
    memory = SensorMemory(2)
    far = torch.tensor([[0.0, -5.0, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    sensor(far, memory=memory)
    assert [math.degrees(v) for v in memory.get().tolist()] == pytest.approx([5.0, 5.0])
    touching = torch.tensor([[0.0, 14.5, 0.0]], dtype=torch.float64)  # 0.5 cm from the wall
    one = memory.select([1])
    sensor(touching, memory=one)  # no ground in view: the estimate holds
    assert math.degrees(float(memory.get()[1])) == pytest.approx(5.0)
    fresh = SensorMemory(1)
    d_fresh = sensor(touching, memory=fresh)  # none yet: a level camera, and "far" ahead
    assert math.isnan(float(fresh.get()[0]))  # and still none
    d_held = sensor(touching, memory=one)
    assert float(d_held[0, 1]) < 2.0 < float(d_fresh[0, 1])


def test_a_memory_state_names_its_fields_and_a_pitch_only_state_still_loads():
    memory = SensorMemory(2, ("pitch", "height"))
    memory.set(torch.tensor([0.1, 0.2], dtype=torch.float64), "height")
    twin = SensorMemory(2, ("pitch", "height"))
    twin.load_state_dict(memory.state_dict())
    assert twin.get("height").tolist() == [0.1, 0.2] and torch.isnan(twin.get("pitch")).all()
    legacy = SensorMemory(2)
    legacy.load_state_dict({"values": torch.tensor([0.05, math.nan], dtype=torch.float64)})
    assert legacy.get("pitch")[0] == 0.05
    with pytest.raises(InputError, match=r"expected a sensor memory of \['pitch'\] for 2 "):
        SensorMemory(2).load_state_dict(SensorMemory(2, ("height",)).state_dict())
    with pytest.raises(InputError, match="fields: expected a sequence of field names"):
        SensorMemory(2, "height")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="field: unknown 'height'"):
        SensorMemory(2).get("height")


@pytest.mark.parametrize("name", ["stereo", "fused"])
def test_the_environment_keeps_forgets_and_saves_each_robot_s_estimate(name, monkeypatch):
    perturb = PerturbConfig(pitch_deg=5.0)
    env = NavigationEnv("simple", name, num_envs=4, seed=3, stereo=CALIBRATED, perturb=perturb)
    env.reset()
    actions = torch.zeros(4, dtype=torch.long)
    for _ in range(5):
        env.step(actions)
    state = env.state_dict()
    values = state["sensor_memory"]["values"]
    seen = ~torch.isnan(values)
    assert seen.any() and torch.allclose(torch.rad2deg(values[seen]), torch.tensor(5.0).double())
    twin = NavigationEnv("simple", name, num_envs=4, seed=3, stereo=CALIBRATED, perturb=perturb)
    twin.load_state_dict(state)
    torch.testing.assert_close(
        twin.state_dict()["sensor_memory"]["values"], values, rtol=0, atol=0, equal_nan=True
    )
    forgotten: list[int] = []
    forget = SensorMemory.forget

    def watched(self, rows):
        forgotten.extend(int(r) for r in rows)
        forget(self, rows)

    monkeypatch.setattr(SensorMemory, "forget", watched)
    restarted = []
    for _ in range(40):  # bumps into walls: robots restart, forget and re-estimate
        a, b = env.step(actions), twin.step(actions)
        assert torch.equal(a.observation.distances, b.observation.distances)
        restarted += [int(k) for k in torch.nonzero(a.terminated).flatten()] * 2  # env and twin
    assert restarted and sorted(forgotten) == sorted(restarted)
    uncalibrated = NavigationEnv("simple", name, num_envs=2, perturb=perturb)
    uncalibrated.reset()
    assert "sensor_memory" not in uncalibrated.state_dict()


@pytest.mark.parametrize("pitch_deg", [5.0, -5.0])
def test_near_walls_at_a_pitch_the_calibrated_sensor_reads_the_near_bin(pitch_deg):
    perturb = PerturbConfig(pitch_deg=pitch_deg)
    kw = {"steps": 300, "num_envs": 16, "perturb": perturb}
    calibrated = near_wall_audit("simple", "stereo", stereo=CALIBRATED, **kw)
    assert calibrated["near_bin"] >= 0.97 and calibrated["far"] <= 0.01
    level = near_wall_audit("simple", "stereo", **kw)
    assert level["far"] > 0.05  # the uncalibrated sensor's failure that calibration mends


def test_with_a_level_camera_the_distances_keep_their_accuracy():
    scene, camera = get_scene("complex"), Camera()
    poses = sample_free_poses(scene, 300, 0)
    truth = GroundTruthSensor(scene, camera, DIRS)(poses)

    def within(params: StereoParams) -> float:
        got = StereoSensor(scene, camera, DIRS, params)(poses)
        inside = (truth >= 1) & (truth <= 100)
        return float(((got - truth).abs() <= 0.1 * truth)[inside].double().mean())

    assert (
        abs(within(CALIBRATED) - within(dataclasses.replace(CALIBRATED, calibration="none")))
        <= 0.005
    )


@pytest.mark.parametrize("pitch_deg", [0.0, 5.0, -8.0])
def test_the_per_step_distances_equal_the_reference_path_s(pitch_deg):
    sensor = _sensor(pitch_deg)
    poses = sample_free_poses(get_scene("simple"), 48, 1)
    torch.testing.assert_close(sensor(poses), sensor.estimate(poses).distances, rtol=1e-9,
                               atol=1e-9)  # fmt: skip


def _flow_within(scene_name: str, params: FlowParams, height_error_cm: float) -> float:
    """The share of flow distances within 10 % at 200 free poses after a forward step or a
    turn (a third each)."""
    scene, camera = get_scene(scene_name), Camera()
    poses = sample_free_poses(scene, 200, 0)
    kind = torch.arange(200) % 3
    v = torch.where(kind == 0, 2.0, 0.0).double()
    turn = math.radians(30.0)  # the task's turn, on the yaw bank
    om = torch.where(kind == 1, turn, torch.where(kind == 2, -turn, 0.0)).double()
    truth = GroundTruthSensor(scene, camera, DIRS)(poses)
    sensor = FlowSensor(scene, camera, DIRS, params,
                        perturb=PerturbConfig(height_error_cm=height_error_cm))  # fmt: skip
    got = sensor(poses, v, om)
    inside = (truth >= 1) & (truth <= 100)
    return float(((got - truth).abs() <= 0.1 * truth)[inside].double().mean())


@pytest.mark.parametrize("scene_name", ["simple", "complex"])
@pytest.mark.parametrize("error_cm", [1.0, -1.0])
def test_at_a_height_error_the_calibrated_flow_keeps_its_distances(scene_name, error_cm):
    assert _flow_within(scene_name, CAL_FLOW, error_cm) >= 0.90
    assert _flow_within(scene_name, FlowParams(), error_cm) < 0.75  # the failure it mends


def test_at_the_right_height_the_calibrated_flow_keeps_its_accuracy():
    for scene_name in ("simple", "complex"):
        cal = _flow_within(scene_name, CAL_FLOW, 0.0)
        raw = _flow_within(scene_name, FlowParams(), 0.0)
        # no worse by half a point; up to a point better (it removes eq. 11's bank bias)
        assert raw - 0.005 <= cal <= raw + 0.01, scene_name


@pytest.mark.parametrize(("pitch_deg", "error_cm"), [(0.0, 0.0), (0.0, 1.5), (4.0, -1.0)])
def test_the_calibrated_flow_per_step_equals_the_reference_path(pitch_deg, error_cm):
    scene = get_scene("simple")
    perturb = PerturbConfig(pitch_deg=pitch_deg, height_error_cm=error_cm)
    sensor = FlowSensor(scene, Camera(), DIRS, CAL_FLOW, perturb=perturb)
    poses = sample_free_poses(scene, 24, 2)
    v = torch.where(torch.arange(24) % 2 == 0, 2.0, 0.0).double()
    om = torch.where(torch.arange(24) % 2 == 0, 0.0, math.radians(30.0)).double()
    torch.testing.assert_close(sensor(poses, v, om), sensor.estimate(poses, v, om).distances,
                               rtol=1e-9, atol=1e-9)  # fmt: skip


def test_a_robot_s_height_estimate_converges_and_the_fused_sensor_keeps_both():
    perturb = PerturbConfig(height_error_cm=1.5, pitch_deg=3.0, seed=2)
    env = NavigationEnv("simple", "fused", num_envs=3, seed=1, stereo=CALIBRATED,
                        flow=dataclasses.replace(CAL_FLOW, calibration_rate=0.5),
                        perturb=perturb)  # fmt: skip
    env.reset()
    for _ in range(6):
        env.step(torch.zeros(3, dtype=torch.long))
    memory = env.state_dict()["sensor_memory"]["values"]
    assert memory.shape == (3, 2)  # pitch, height
    assert torch.rad2deg(memory[:, 0]).tolist() == pytest.approx([3.0] * 3, abs=0.05)
    # eq. 11 is biased by its bank (0.7 % at the right height) and by the pitch
    assert memory[:, 1].tolist() == pytest.approx([1.15] * 3, rel=0.05)
    assert not torch.equal(memory[:, 1], memory[0, 1].expand(3))  # each robot its own
    alone = FlowSensor(get_scene("simple"), Camera(), DIRS, CAL_FLOW)
    assert (
        alone.memory_fields == ("height",)
        and not FlowSensor(get_scene("simple"), Camera(), DIRS).stateful
    )
    fused = FusedSensor(get_scene("simple"), Camera(), DIRS, None, CAL_FLOW)
    assert fused.memory_fields == ("height",)


def test_the_image_sensors_refuse_the_calibration():
    pytest.importorskip("cv2")
    from torchnav.sensors import make_sensor

    with pytest.raises(
        InputError, match=r"stereo\.calibration: 'ground-plane' levels the analytic"
    ):
        make_sensor("stereo-image", get_scene("simple"), Camera(), DIRS, CALIBRATED)
    with pytest.raises(InputError, match=r"flow\.calibration: 'ground-plane' calibrates the"):
        make_sensor("flow-image", get_scene("simple"), Camera(), DIRS, None, CAL_FLOW)
