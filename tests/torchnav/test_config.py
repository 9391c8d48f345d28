"""Configuration dataclasses and their TOML round trip (torchnav.config)."""

import dataclasses

import pytest

from layers import Bank, FlowParams, SegmentationParams, StereoParams
from torchnav.camera import Camera
from torchnav.config import (
    ConfigError,
    EnvConfig,
    FlowConfig,
    StereoConfig,
    apply_overrides,
    from_dict,
    load_toml,
    save_toml,
    to_dict,
)


@dataclasses.dataclass(frozen=True)
class _Nested:
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    camera: Camera = dataclasses.field(default_factory=Camera)
    flow: FlowConfig = dataclasses.field(default_factory=FlowConfig)


def test_paper_defaults():
    env, stereo, flow = EnvConfig(), StereoConfig(), FlowConfig()
    assert (env.step_cm, env.turn_deg, env.max_steps) == (2.0, 30.0, 10_000)
    assert (env.collision_reward, env.turn_reward) == (-100.0, -5.0)
    seg = stereo.segmentation
    assert (seg.sigma_x, seg.sigma_y, seg.eta, stereo.baseline) == (0.01, 0.1, 0.4, 10.0)
    assert stereo.distance_bank == Bank(1.0, 100.0, 99, "log")
    assert flow.reciprocal_depth_bank == Bank(1e-5, 1e2, 245) and flow.yaw_bank_deg.count == 101
    assert flow.speed_bank == Bank(1e-2, 1e2, 180, "signed_log")
    assert flow.sigma_distance == pytest.approx(0.8326, abs=1e-4)
    # the configuration's classes are layers' parameter objects, not copies of them
    assert StereoConfig is StereoParams and FlowConfig is FlowParams


def test_toml_round_trip(tmp_path):
    cfg = _Nested(env=EnvConfig(step_cm=10.0, mounted_camera=True), camera=Camera(width=30))
    path = tmp_path / "c.toml"
    save_toml(cfg, path)
    assert load_toml(_Nested, path) == cfg
    assert from_dict(_Nested, to_dict(cfg)) == cfg


@pytest.mark.parametrize(
    "cls,kwargs,match",
    [
        (EnvConfig, {"step_cm": -2.0}, "step_cm"),
        (EnvConfig, {"max_steps": 0}, "max_steps"),
        (EnvConfig, {"bin_edges": (20.0, 10.0, 40.0)}, "bin_edges"),
        (SegmentationParams, {"sigma_x": 0.0}, "sigma_x"),
        (StereoConfig, {"distance_bank": (100.0, 1.0, 99)}, "distance_bank"),
        (Bank, {"low": 100.0, "high": 1.0, "count": 99}, "high"),
        (FlowConfig, {"offset": float("nan")}, "offset"),
    ],
)
def test_exceptions(cls, kwargs, match):
    with pytest.raises(ConfigError, match=match):
        cls(**kwargs)


def test_errors_name_the_dotted_key():
    with pytest.raises(ConfigError, match=r"^flow\.segmentation\.eta: expected a finite positive"):
        from_dict(_Nested, {"flow": {"segmentation": {"eta": -1.0}}})
    with pytest.raises(ConfigError, match=r"^flow\.speed_bank\.count: a signed_log bank needs"):
        from_dict(_Nested, {"flow": {"speed_bank": {"low": 0.01, "high": 100.0, "count": 181,
                                                    "spacing": "signed_log"}}})  # fmt: skip
    with pytest.raises(ConfigError, match=r"^env\.step: unknown key"):
        from_dict(_Nested, {"env": {"step": 2.0}})


def test_config_files_of_earlier_versions_load():
    """[stereo]/[flow] tables as main wrote them before the parameter objects."""
    legacy = {
        "sigma_x": 0.02, "sigma_y": 0.1, "eta": 0.4, "sigma_yaw_deg": 0.573,
        "yaw_bank_deg": [-100.0, 100.0, 101], "reciprocal_depth_bank": [1e-5, 100.0, 245],
        "speed_bank": [0.01, 100.0, 90], "distance_bank": [1.0, 100.0, 99], "neighbours": 2,
        "offset": 10.0, "sigma_reciprocal_depth": 1.0, "sigma_speed": 0.1,
        "sigma_distance": 0.8325546111576977,
    }  # fmt: skip
    got = from_dict(FlowParams, legacy)
    assert got == FlowParams(segmentation=SegmentationParams(sigma_x=0.02), neighbors=2)
    legacy_stereo = {
        "baseline": 10.0,
        "sigma_x": 0.01,
        "sigma_y": 0.1,
        "eta": 0.4,
        "sigma_distance": 0.1,
        "distance_bank": [1.0, 100.0, 99],
        "neighbours": 1,
    }
    stereo = from_dict(StereoParams, legacy_stereo)
    assert stereo == StereoParams()


def test_unknown_key_and_bad_file(tmp_path):
    with pytest.raises(ConfigError, match="step: unknown key"):
        from_dict(EnvConfig, {"step": 2.0})
    bad = tmp_path / "bad.toml"
    bad.write_text("step_cm = [")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_toml(EnvConfig, bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_toml(EnvConfig, tmp_path / "missing.toml")


def test_dotted_key_overrides():
    cfg = _Nested()
    new = apply_overrides(cfg, ["env.turn_deg=20", "flow.segmentation.eta=0.5",
                                "flow.no_ground=far", "camera.width=30"])  # fmt: skip
    assert new.env.turn_deg == 20.0 and new.flow.segmentation.eta == 0.5
    assert new.flow.no_ground == "far" and new.camera.width == 30
    assert cfg.env.turn_deg == 30.0  # the original is unchanged
    assert apply_overrides(cfg, []) == cfg


@pytest.mark.parametrize(
    "assignment,match",
    [
        ("env.turn=20", r"^env\.turn: unknown key; expected one of \[.*'turn_deg'"),
        ("envs.turn_deg=20", r"^envs: unknown key"),
        ("env.turn_deg=abc", r"^env\.turn_deg: expected a number like 30\.0, got abc"),
        ("env.turn_deg=-5", r"^env\.turn_deg: expected a positive number"),
        ("env.max_steps=1.5", r"^env\.max_steps: expected an integer like 10000"),
        ("env.mounted_camera=1", r"^env\.mounted_camera: expected true or false"),
        ("flow.segmentation=1", r"^flow\.segmentation: is a table"),
        ("env.turn_deg.x=1", r"^env\.turn_deg: is a value, not a table"),
        ("flow.no_ground=maybe", r"^flow\.no_ground: unknown 'maybe'; expected one of"),
        ("env.turn_deg", r"expected KEY=VALUE"),
        ("=3", r"expected KEY=VALUE"),
    ],
)
def test_dotted_key_override_errors_name_the_key(assignment, match):
    with pytest.raises(ConfigError, match=match):
        apply_overrides(_Nested(), [assignment])


def test_sensing_config_sections_and_its_view():
    """The six sections, in ``config.toml``'s order; ``sensing`` of one is itself."""
    from torchnav.config import SensingConfig

    names = [f.name for f in dataclasses.fields(SensingConfig)]
    assert names == ["env", "camera", "stereo", "flow", "perturb", "images"]
    cfg = SensingConfig()
    assert cfg.sensing is cfg
    assert from_dict(SensingConfig, to_dict(cfg)) == cfg
