"""The tabular Q-learner (training.qlearning)."""

import pytest
import torch

from training.qlearning import QLearningConfig, TabularQLearner


def test_update_known_values_terminal_and_bootstrap():
    agent = TabularQLearner([0, 1], QLearningConfig(alpha=0.5, gamma=0.9))
    agent.q[:, 7, :] = torch.tensor([1.0, 4.0, 2.0])
    s = torch.tensor([3, 3])
    a = torch.tensor([0, 0])
    r = torch.tensor([-5.0, -5.0])
    td = agent.update(s, a, r, torch.tensor([7, 7]), torch.tensor([False, True]))
    # run 0 bootstraps: -5 + 0.9 * 4 - 0 = -1.4; run 1 is terminal: -5
    assert td.tolist() == pytest.approx([-1.4, -5.0])
    assert agent.q[:, 3, 0].tolist() == pytest.approx([-0.7, -2.5])


def test_bootstrap_terminal_option():
    agent = TabularQLearner([0], QLearningConfig(alpha=1.0, gamma=0.5, bootstrap_terminal=True))
    agent.q[0, 1] = torch.tensor([2.0, 0.0, 0.0])
    agent.update(
        torch.tensor([0]),
        torch.tensor([1]),
        torch.tensor([-100.0]),
        torch.tensor([1]),
        torch.tensor([True]),
    )
    assert float(agent.q[0, 0, 1]) == pytest.approx(-99.0)


def test_inactive_runs_unchanged():
    agent = TabularQLearner([0, 1])
    agent.update(
        torch.tensor([0, 0]),
        torch.tensor([0, 0]),
        torch.tensor([-100.0, -100.0]),
        torch.tensor([0, 0]),
        torch.tensor([True, True]),
        active=torch.tensor([True, False]),
    )
    assert float(agent.q[0, 0, 0]) < 0 and float(agent.q[1, 0, 0]) == 0.0


def test_act_epsilon_meaning_greedy_share():
    # epsilon = 0.7 is the probability of the greedy action: with a unique best action the
    # share of it is 0.7 + 0.3 / 3 = 0.8.
    agent = TabularQLearner(list(range(200)))
    agent.q[:, 0] = torch.tensor([0.0, 1.0, 0.0])
    picks = torch.stack([agent.act(torch.zeros(200, dtype=torch.long)) for _ in range(50)])
    share = float((picks == 1).double().mean())
    assert share == pytest.approx(0.8, abs=0.02)


def test_act_ties_broken_at_random():
    agent = TabularQLearner(list(range(300)), QLearningConfig(epsilon=1.0))
    picks = agent.act(torch.zeros(300, dtype=torch.long))
    counts = torch.bincount(picks, minlength=3).double() / 300
    assert (counts > 0.25).all()


def test_batched_equals_single():
    many = TabularQLearner([4, 5, 6])
    one = TabularQLearner([5])
    gen = torch.Generator().manual_seed(0)
    for _ in range(300):
        s = torch.randint(0, 27, (3,), generator=gen)
        s2 = torch.randint(0, 27, (3,), generator=gen)
        r = -5.0 * torch.randint(0, 2, (3,), generator=gen).double()
        a_many = many.act(s)
        a_one = one.act(s[1:2])
        assert int(a_many[1]) == int(a_one[0])
        term = r < -1
        many.update(s, a_many, r, s2, term)
        one.update(s[1:2], a_one, r[1:2], s2[1:2], term[1:2])
    assert torch.equal(many.q[1], one.q[0])


def test_state_dict_round_trip():
    a = TabularQLearner([0, 1])
    a.act(torch.tensor([0, 1]))
    a.q += 1.0
    b = TabularQLearner([0, 1])
    b.load_state_dict(a.state_dict())
    s = torch.tensor([3, 4])
    assert torch.equal(a.act(s), b.act(s)) and torch.equal(a.q, b.q)
    with pytest.raises(ValueError, match="seeds"):
        TabularQLearner([2, 3]).load_state_dict(a.state_dict())


@pytest.mark.parametrize("field,value", [("alpha", 1.5), ("gamma", -0.1), ("epsilon", 2.0)])
def test_config_exceptions(field, value):
    with pytest.raises(ValueError, match=field):
        QLearningConfig(**{field: value})
