"""Independent, checkpointable random streams, one per robot or per learning run.

Every robot ``k`` of a batched environment (and every seed of a batched learner) draws its
random numbers from its own :class:`torch.Generator`, so that its trajectory is the same
whether it runs alone or among others. :class:`UniformStreams` serves uniform numbers from
such generators in blocks, so that drawing a few numbers per step for ``K`` streams costs a
gather rather than ``K`` generator calls.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from layers.checks import InputError

__all__ = ["UniformStreams", "derive_seed", "make_generator"]


def derive_seed(seed: int, purpose: str) -> int:
    """A 63-bit seed for ``purpose`` (e.g. ``"env"``, ``"agent"``) derived from ``seed``.

    Uses :class:`numpy.random.SeedSequence`, so streams for different purposes are
    statistically independent and the mapping is stable across platforms.

    Raises:
        InputError: ``seed`` is not a non-negative integer.

    >>> derive_seed(0, "env") == derive_seed(0, "env") != derive_seed(0, "agent")
    True
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InputError(f"seed: expected a non-negative integer, got {seed!r}")
    words = [int(seed)] + [ord(c) for c in purpose]
    state = np.random.SeedSequence(words).generate_state(2, dtype=np.uint32)
    return int((int(state[0]) << 31) ^ int(state[1])) & ((1 << 63) - 1)


def make_generator(seed: int, purpose: str) -> torch.Generator:
    """A CPU :class:`torch.Generator` seeded with :func:`derive_seed`."""
    return torch.Generator().manual_seed(derive_seed(seed, purpose))


class UniformStreams:
    """``K`` independent streams of uniform ``[0, 1)`` float64 numbers, served in blocks.

    Args:
        seeds: One seed per stream.
        purpose: Label mixed into each seed (see :func:`derive_seed`).
        block: Numbers drawn from a generator at a time.

    Example:
        >>> a = UniformStreams([0, 1], "agent")
        >>> b = UniformStreams([1], "agent")
        >>> torch.equal(a.draw(3)[1], b.draw(3)[0])  # stream 1 is the same alone
        True
    """

    def __init__(self, seeds: Sequence[int], purpose: str, block: int = 4096) -> None:
        if len(seeds) == 0:
            raise InputError("seeds: expected at least one seed, got none")
        self.generators = [make_generator(int(s), purpose) for s in seeds]
        self.block = int(block)
        self.buffer = torch.empty(len(seeds), self.block, dtype=torch.float64)
        self.pointer = torch.full((len(seeds),), self.block, dtype=torch.long)
        self._rows = np.arange(len(seeds))[:, None]

    def __len__(self) -> int:
        return len(self.generators)

    def _refill(self, k: int) -> None:
        rest = self.buffer[k, int(self.pointer[k]) :].clone()
        fresh = torch.rand(
            self.block - rest.numel(), generator=self.generators[k], dtype=torch.float64
        )
        self.buffer[k] = torch.cat([rest, fresh])
        self.pointer[k] = 0

    def draw(self, n: int) -> Tensor:
        """Draw ``n`` numbers from every stream. Returns ``(K, n)``."""
        if n > self.block:
            raise InputError(f"n: expected at most {self.block} numbers per draw, got {n}")
        pointer = self.pointer.numpy()  # views: a few numbers a step cost less in numpy
        for k in np.flatnonzero(pointer + n > self.block).tolist():
            self._refill(k)
        idx = pointer[:, None] + np.arange(n)
        out = self.buffer.numpy()[self._rows, idx]
        pointer += n
        return torch.from_numpy(out)

    def state_dict(self) -> dict:
        """Generator states, buffer and pointers, for checkpoints."""
        return {
            "generators": [g.get_state() for g in self.generators],
            "buffer": self.buffer.clone(),
            "pointer": self.pointer.clone(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        if len(state["generators"]) != len(self.generators):
            raise InputError(
                f"state: expected {len(self.generators)} streams, got {len(state['generators'])}"
            )
        for g, s in zip(self.generators, state["generators"], strict=True):
            g.set_state(s)
        self.buffer = state["buffer"].clone()
        self.pointer = state["pointer"].clone()
