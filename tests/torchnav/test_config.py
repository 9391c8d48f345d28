"""Configuration dataclasses and their TOML round trip (torchnav.config)."""

import dataclasses

import pytest

from torchnav.camera import Camera
from torchnav.config import (
    ConfigError,
    EnvConfig,
    FlowConfig,
    StereoConfig,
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
    assert (stereo.sigma_x, stereo.sigma_y, stereo.eta, stereo.baseline) == (0.01, 0.1, 0.4, 10.0)
    assert stereo.distance_bank == (1.0, 100.0, 99)
    assert flow.reciprocal_depth_bank == (1e-5, 1e2, 245) and flow.yaw_bank_deg[2] == 101
    assert flow.sigma_distance == pytest.approx(0.8326, abs=1e-4)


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
        (StereoConfig, {"sigma_x": 0.0}, "sigma_x"),
        (StereoConfig, {"distance_bank": (100.0, 1.0, 99)}, "distance_bank"),
        (FlowConfig, {"offset": float("nan")}, "offset"),
    ],
)
def test_exceptions(cls, kwargs, match):
    with pytest.raises(ConfigError, match=match):
        cls(**kwargs)


def test_unknown_key_and_bad_file(tmp_path):
    with pytest.raises(ConfigError, match="unknown keys"):
        from_dict(EnvConfig, {"step": 2.0})
    bad = tmp_path / "bad.toml"
    bad.write_text("step_cm = [")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_toml(EnvConfig, bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_toml(EnvConfig, tmp_path / "missing.toml")
