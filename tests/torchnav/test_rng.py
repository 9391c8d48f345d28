"""Independent random streams (torchnav.rng)."""

import pytest
import torch

from layers.checks import InputError
from torchnav.rng import UniformStreams, derive_seed, make_generator


def test_derive_seed_known_properties():
    assert derive_seed(3, "env") == derive_seed(3, "env")
    assert derive_seed(3, "env") != derive_seed(4, "env")
    assert derive_seed(3, "env") != derive_seed(3, "agent")
    assert 0 <= derive_seed(2**40, "x") < 2**63


@pytest.mark.parametrize("bad", [-1, 1.5, True, "3"])
def test_derive_seed_exceptions(bad):
    with pytest.raises(InputError, match="seed"):
        derive_seed(bad, "env")


def test_streams_batched_equals_single():
    many = UniformStreams([5, 6, 7], "agent", block=16)
    single = UniformStreams([6], "agent", block=16)
    a = torch.cat([many.draw(5) for _ in range(9)], dim=1)  # crosses block refills
    b = torch.cat([single.draw(5) for _ in range(9)], dim=1)
    assert torch.equal(a[1], b[0])
    # and the values are the generator's own sequence
    g = make_generator(6, "agent")
    assert torch.equal(b[0], torch.rand(45, generator=g, dtype=torch.float64))


def test_streams_state_dict_round_trip():
    s = UniformStreams([0, 1], "agent", block=8)
    s.draw(3)
    state = s.state_dict()
    expected = torch.cat([s.draw(3) for _ in range(5)], dim=1)
    t = UniformStreams([0, 1], "agent", block=8)
    t.load_state_dict(state)
    got = torch.cat([t.draw(3) for _ in range(5)], dim=1)
    assert torch.equal(expected, got)


def test_streams_exceptions():
    with pytest.raises(InputError, match="seeds"):
        UniformStreams([], "agent")
    with pytest.raises(InputError, match="n: expected at most"):
        UniformStreams([0], "agent", block=4).draw(5)
