"""The navigation environment and its TorchRL and Gymnasium adapters."""

from __future__ import annotations

import math

import pytest
import torch

from torchnav.config import EnvConfig
from torchnav.envs import NavigationEnv, distance_bins, state_index
from torchnav.scene import scene_from_walls


def test_state_index_known_values():
    near, middle = [5.0, 5.0, 5.0], [15.0, 15.0, 15.0]  # all near; all middle
    d = torch.tensor([near, middle, [40.0, 10.0, 10.0], [10.0, 10.0, 40.0], [1e9, 0.0, 20.0]])
    assert state_index(d).tolist() == [0, 13, 18, 2, 9 * 2 + 0 + 1]
    assert distance_bins(torch.tensor([10.0, 10.0001, 20.0, 20.0001])).tolist() == [0, 1, 1, 2]


def test_rewards_collision_and_reset():
    # Robot 0 faces the wall at x = 30 from 3 cm away; robot 1 is in the open.
    env = NavigationEnv("simple", "gt", num_envs=2, seed=0)
    env.reset()
    env._robot_state.poses = torch.tensor(
        [[27.0, 0.0, math.pi / 2], [0.0, 0.0, 0.0]], dtype=torch.float64
    )
    out = env.step(torch.tensor([1, 2]))  # two turns in place: -5 each, no move
    assert out.reward.tolist() == [-5.0, -5.0] and not out.terminated.any()
    env._robot_state.poses = torch.tensor(
        [[27.0, 0.0, math.pi / 2], [0.0, 0.0, 0.0]], dtype=torch.float64
    )
    start = env.poses.clone()
    out = env.step(torch.tensor([0, 0]))  # 27 -> 29 cm: clear; 0 -> 2 cm: clear
    assert out.reward.tolist() == [0.0, 0.0]
    expected = torch.tensor([[29.0, 0.0], [0.0, 2.0]], dtype=torch.float64)
    assert torch.allclose(env.poses[:, :2], expected, atol=1e-12)
    out = env.step(torch.tensor([0, 0]))  # 29 -> 31 crosses the wall at x = 30
    assert out.terminated.tolist() == [True, False]
    assert out.reward.tolist() == [-100.0, 0.0]
    assert out.path_length.tolist() == [2.0, 4.0]  # the colliding step is not counted
    assert out.steps.tolist() == [3, 3]
    assert int(env.epochs[0]) == 1 and int(env.epochs[1]) == 0
    # robot 0 was reset (auto-reset) to a fresh start pose, robot 1 kept going
    assert not torch.equal(env.poses[0], start[0])
    assert float(env._robot_state.odometer[0]) == 0.0


def test_truncation_at_step_limit():
    env = NavigationEnv("simple", "gt", num_envs=1, seed=0, config=EnvConfig(max_steps=3))
    env.reset()
    outs = [env.step(torch.tensor([1])) for _ in range(3)]  # turning never collides
    assert [bool(o.truncated[0]) for o in outs] == [False, False, True]
    assert not any(bool(o.terminated[0]) for o in outs)


def test_mounted_camera_turn_can_collide():
    # 3 cm from the wall on the robot's left... a right turn swings the nodal point
    # backwards by 5 cm, into the wall behind it.
    cfg = EnvConfig(mounted_camera=True)
    env = NavigationEnv("simple", "gt", num_envs=1, seed=0, config=cfg)
    env.reset()
    env._robot_state.poses = torch.tensor([[0.0, -13.0, 0.0]], dtype=torch.float64)
    out = env.step(torch.tensor([1]))
    assert bool(out.terminated[0]) and float(out.reward[0]) == -105.0


def test_robot_alone_equals_among_others():
    many = NavigationEnv("complex", "gt", num_envs=3, seed=4)
    one = NavigationEnv("complex", "gt", num_envs=1, seed=5)
    a, b = many.reset(), one.reset()
    assert torch.equal(a.distances[1], b.distances[0])
    gen = torch.Generator().manual_seed(0)
    for _ in range(300):
        act = torch.randint(0, 3, (3,), generator=gen)
        a_out, b_out = many.step(act), one.step(act[1:2])
        assert torch.equal(a_out.observation.distances[1], b_out.observation.distances[0])
        assert bool(a_out.terminated[1]) == bool(b_out.terminated[0])
    assert int(many.epochs[1]) == int(one.epochs[0]) > 0


def test_state_dict_round_trip():
    env = NavigationEnv("simple", "stereo", num_envs=2, seed=0)
    env.reset()
    for _ in range(20):
        env.step(torch.tensor([0, 1]))
    state = env.state_dict()
    acts = torch.randint(0, 3, (40, 2), generator=torch.Generator().manual_seed(1))
    ref = [env.step(a).observation.distances for a in acts]
    other = NavigationEnv("simple", "stereo", num_envs=2, seed=0)
    other.load_state_dict(state)
    got = [other.step(a).observation.distances for a in acts]
    assert all(torch.equal(x, y) for x, y in zip(ref, got, strict=True))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"num_envs": 0}, "num_envs"),
        ({"seed": -1}, "seed"),
        ({"sensor": "sonar"}, "sensor"),
        ({"scene": "nowhere"}, "scene"),
    ],
)
def test_exceptions(kwargs, match):
    with pytest.raises(ValueError, match=match):
        NavigationEnv(**kwargs)
    env = NavigationEnv("simple", "gt", num_envs=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(torch.tensor([0, 0]))
    env.reset()
    with pytest.raises(ValueError, match="actions"):
        env.step(torch.tensor([0, 3]))
    with pytest.raises(ValueError, match="actions"):
        env.step(torch.tensor([0.0, 1.0]))


def test_torchrl_env_passes_check_env_specs():
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    from torchnav.envs import TorchRLNavigationEnv

    for sensor in ("gt", "stereo", "flow"):
        env = TorchRLNavigationEnv(scene="simple", sensor=sensor, num_envs=3)
        assert tuple(env.batch_size) == (3,)
        check_env_specs(env)
    env = TorchRLNavigationEnv(scene="simple", sensor="gt", num_envs=2, seed=0)
    td = env.rollout(200, break_when_any_done=False)
    assert td["next", "state"].max() < 27 and td["next", "done"].any()


def test_torchrl_env_robot_k_is_the_single_robot_env_of_seed_plus_k():
    pytest.importorskip("torchrl")
    from torchnav.envs import TorchRLNavigationEnv

    many = TorchRLNavigationEnv(scene="simple", sensor="gt", num_envs=3, seed=4)
    ones = [
        TorchRLNavigationEnv(scene="simple", sensor="gt", num_envs=1, seed=4 + k) for k in range(3)
    ]
    td, tds = many.reset(), [e.reset() for e in ones]
    acts = torch.randint(0, 3, (120, 3), generator=torch.Generator().manual_seed(1))
    acts[:, 0] = 0  # robot 0 runs into walls: partial resets while the others go on
    ended = 0
    for a in acts:
        td["action"] = a
        out, td = many.step_and_maybe_reset(td)
        ended += int(out["next", "done"].sum())
        for k, env in enumerate(ones):
            tds[k]["action"] = a[k : k + 1]
            one, tds[k] = env.step_and_maybe_reset(tds[k])
            for key in ("distances", "state", "path_length", "steps", "reward", "done"):
                assert torch.equal(out["next", key][k], one["next", key][0]), key
    assert ended >= 2


def test_gymnasium_env_passes_check_env():
    gym = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    import torchnav.envs  # noqa: F401  registers torchnav/Navigation-v0

    for sensor in ("gt", "stereo"):
        env = gym.make("torchnav/Navigation-v0", scene="simple", sensor=sensor)
        check_env(env.unwrapped, skip_render_check=True)
    env = gym.make("torchnav/Navigation-v0", scene="simple", sensor="gt")
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    assert (a["distances"] == b["distances"]).all()


def test_toml_like_scene_object():
    scene = scene_from_walls(
        [[-10, -10, 10, -10], [10, -10, 10, 10], [10, 10, -10, 10], [-10, 10, -10, -10]],
        name="small",
    )
    env = NavigationEnv(scene, "gt", num_envs=2, seed=0)
    obs = env.reset()
    assert (obs.true_distances > 0).all() and (obs.true_distances < 30).all()


def test_env_takes_one_sensing_configuration():
    """``sensing=`` gives the trajectories of the same sections passed one by one; a
    section keyword replaces that section; wrong arguments are refused by name."""
    from layers import StereoParams
    from layers.checks import InputTypeError
    from torchnav.config import SensingConfig
    from torchnav.perturb import PerturbConfig

    sensing = SensingConfig(
        env=EnvConfig(turn_deg=20.0), stereo=StereoParams(sigma_distance=0.2),
        perturb=PerturbConfig(disparity_sigma_px=0.4, dropout=0.05),
    )  # fmt: skip
    one = NavigationEnv("simple", "stereo", num_envs=3, seed=2, sensing=sensing)
    apart = NavigationEnv("simple", "stereo", num_envs=3, seed=2, config=sensing.env,
                          stereo=sensing.stereo, perturb=sensing.perturb)  # fmt: skip
    assert one.sensing == apart.sensing and one.config.turn_deg == 20.0
    a, b = one.reset(), apart.reset()
    g = torch.Generator().manual_seed(0)
    for _ in range(30):
        act = torch.randint(0, 3, (3,), generator=g)
        a, b = one.step(act).observation, apart.step(act).observation
        assert torch.equal(a.distances, b.distances) and torch.equal(a.state, b.state)
    assert NavigationEnv("simple", sensing=sensing, env=EnvConfig()).config == EnvConfig()
    with pytest.raises(InputTypeError, match="unexpected keyword 'camra'"):
        NavigationEnv("simple", camra=None)
    with pytest.raises(InputTypeError, match=r"sensing: expected a torchnav\.config\.Sensing"):
        NavigationEnv("simple", "gt", 1, 0, None, EnvConfig())
