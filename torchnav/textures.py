"""Seeded procedural textures of the scenes' surfaces, and their mip-mapped look-up.

The image sensors (:mod:`torchnav.images`) shade every surface point with the intensity of
its material's texture. A material is the floor, the walls, or one wall of a scene's wall
list (``wall0``, ``wall1``, ...: 0-based indices into ``walls``); a wall without a texture
of its own takes the walls' texture, shifted by an offset drawn from its index, so that no
two walls look alike. Textures are :class:`Texture` values:

``kind = "noise"`` (the default) is a periodic tile of seeded band-limited ``1/k`` noise,
``mean + contrast * noise`` clipped to ``[0, 1]``; ``kind = "plain"`` the uniform ``mean``,
nothing to match on (``docs/images.md``). A TOML scene names textures in an optional
``[textures]`` table (``walls``, ``floor``, ``wallN``; omitted fields take the material's
defaults, :data:`DEFAULT_TEXTURES`). :class:`TextureBank` samples each material's mip
pyramid trilinearly at the level of a point's footprint, with wrap-around addressing.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace

import torch
from torch import Tensor

from layers.checks import InputError

__all__ = [
    "DEFAULT_TEXTURES", "TEXEL_CM", "TEXTURE_KINDS", "TILE_TEXELS", "Texture", "TextureBank",
    "TextureError", "parse_textures", "texture_tile"
]  # fmt: skip

#: Side of one texel of a noise tile in cm.
TEXEL_CM = 0.25
#: Texels along each side of a noise tile (a power of two).
TILE_TEXELS = 1024
#: The texture kinds.
TEXTURE_KINDS: tuple[str, ...] = ("noise", "plain")


class TextureError(InputError):
    """A texture or a ``[textures]`` table is invalid (an :class:`~layers.checks.InputError`,
    hence a :class:`ValueError`)."""


@dataclass(frozen=True)
class Texture:
    """One material's texture (module docstring).

    Attributes:
        kind: ``"noise"`` (band-limited ``1/k`` noise) or ``"plain"`` (uniform, no texture).
        seed: Seed of the noise (a non-negative integer).
        mean: Mean intensity in ``[0, 1]``.
        contrast: Standard deviation of the intensity before clipping, ``>= 0``.
        feature_cm: Wavelength of the largest features in cm, ``> 0.5``.

    Example:
        >>> Texture(seed=3).kind, Texture(kind="plain").contrast
        ('noise', 0.2)
        >>> Texture(mean=2.0)
        Traceback (most recent call last):
        ...
        torchnav.textures.TextureError: mean: expected a number in [0, 1], got 2.0
    """

    kind: str = "noise"
    seed: int = 0
    mean: float = 0.5
    contrast: float = 0.2
    feature_cm: float = 16.0

    def __post_init__(self) -> None:
        if self.kind not in TEXTURE_KINDS:
            raise TextureError(f"kind: expected one of {list(TEXTURE_KINDS)}, got {self.kind!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise TextureError(f"seed: expected a non-negative integer, got {self.seed!r}")
        for name, low, high in (("mean", 0.0, 1.0), ("contrast", 0.0, math.inf)):
            value = getattr(self, name)
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            if not ok or not math.isfinite(value) or not low <= value <= high:
                span = f"[{low:g}, {high:g}]" if math.isfinite(high) else f">= {low:g}"
                raise TextureError(f"{name}: expected a number in {span}, got {value!r}")
        value = self.feature_cm
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not ok or not math.isfinite(value) or not value > 2 * TEXEL_CM:
            raise TextureError(
                f"feature_cm: expected a number of cm above {2 * TEXEL_CM:g}, got {value!r}"
            )


#: The materials' default textures.
DEFAULT_TEXTURES: dict[str, Texture] = {
    "walls": Texture("noise", seed=1, mean=0.5, contrast=0.2),
    "floor": Texture("noise", seed=2, mean=0.35, contrast=0.15),
}

_WALL_KEY = re.compile(r"^wall(0|[1-9][0-9]*)$")


def parse_textures(data: object, num_walls: int) -> dict[str, Texture]:
    """The ``[textures]`` table of a scene file as materials -> :class:`Texture`.

    Args:
        data: The parsed table: keys ``walls``, ``floor`` or ``wallN`` (``N`` a 0-based wall
            index below ``num_walls``), each a table of :class:`Texture` fields.
        num_walls: Number of walls of the scene.

    Returns:
        The textures given, each completed with its material's defaults.

    Raises:
        TextureError: a message naming the entry: an unknown material or field, a wall
            index out of range, or a bad value.

    Example:
        >>> t = parse_textures({"wall1": {"kind": "plain"}, "floor": {"seed": 5}}, 4)
        >>> t["wall1"].kind, t["floor"].seed, t["floor"].mean
        ('plain', 5, 0.35)
    """
    if not isinstance(data, Mapping):
        raise TextureError(
            f"textures: expected a table of materials, got {type(data).__name__} {data!r}"
        )
    names = {f.name for f in fields(Texture)}
    out: dict[str, Texture] = {}
    for key, spec in data.items():
        match = _WALL_KEY.match(str(key))
        if key not in DEFAULT_TEXTURES and match is None:
            raise TextureError(
                f"textures: unknown material {key!r}; expected walls, floor or wallN "
                f"(N = 0 .. {num_walls - 1})"
            )
        if match is not None and int(match.group(1)) >= num_walls:
            raise TextureError(
                f"textures.{key}: the scene has {num_walls} walls; expected wall0 .. "
                f"wall{num_walls - 1}"
            )
        if not isinstance(spec, Mapping):
            raise TextureError(
                f"textures.{key}: expected a table of {', '.join(sorted(names))}, "
                f"got {type(spec).__name__} {spec!r}"
            )
        unknown = sorted(set(spec) - names)
        if unknown:
            raise TextureError(
                f"textures.{key}: unknown field {unknown[0]!r}; expected only "
                f"{', '.join(f.name for f in fields(Texture))}"
            )
        base = DEFAULT_TEXTURES.get(key, DEFAULT_TEXTURES["walls"])
        try:
            out[key] = replace(base, **dict(spec))
        except TextureError as err:
            raise TextureError(f"textures.{key}.{err}") from None
    return out


def texture_tile(texture: Texture, texels: int = TILE_TEXELS) -> Tensor:
    """The periodic intensity tile of ``texture``: ``(texels, texels)`` float32 in [0, 1].

    A ``noise`` tile is white noise from ``texture.seed`` filtered in the Fourier domain to
    the amplitude spectrum ``1 / sqrt(k^2 + k0^2)`` (``k0 = 1 / feature_cm``) up to the
    tile's Nyquist frequency (two texels), scaled to unit standard deviation, then to
    ``mean + contrast * noise`` and clipped. A ``plain`` tile is ``(1, 1)``: ``mean``.
    The same texture always gives the same tile, to the bit.

    Example:
        >>> tile = texture_tile(Texture(seed=1), texels=64)
        >>> tuple(tile.shape), bool(torch.equal(tile, texture_tile(Texture(seed=1), 64)))
        ((64, 64), True)
    """
    if texture.kind == "plain" or texture.contrast == 0:
        return torch.full((1, 1), float(texture.mean), dtype=torch.float32)
    gen = torch.Generator().manual_seed(int(texture.seed))
    white = torch.randn((texels, texels), generator=gen, dtype=torch.float64)
    k = torch.fft.fftfreq(texels, d=TEXEL_CM, dtype=torch.float64)  # cycles per cm
    kr = torch.fft.rfftfreq(texels, d=TEXEL_CM, dtype=torch.float64)
    radius = torch.sqrt(k[:, None] ** 2 + kr[None, :] ** 2)
    k0 = 1.0 / float(texture.feature_cm)
    amplitude = 1.0 / torch.sqrt(radius**2 + k0**2)
    amplitude[0, 0] = 0.0  # zero mean
    noise = torch.fft.irfft2(torch.fft.rfft2(white) * amplitude, s=(texels, texels))
    noise = (noise - noise.mean()) / noise.std()
    tile = texture.mean + texture.contrast * noise
    return tile.clamp_(0.0, 1.0).to(torch.float32)


def _pyramid(tile: Tensor) -> list[Tensor]:
    """Mip levels of a square power-of-two tile: 2 x 2 box averages down to 1 x 1."""
    levels = [tile]
    while levels[-1].shape[0] > 1:
        t = levels[-1]
        n = t.shape[0] // 2
        levels.append(t.reshape(n, 2, n, 2).mean(dim=(1, 3)))
    return levels


class TextureBank:
    """Mip pyramids of a list of textures, sampled trilinearly with wrap-around addressing.

    Args:
        textures: The materials' textures, indexed by material id.
        texels: Side of each noise tile (a power of two; :data:`TILE_TEXELS`).

    Example:
        >>> bank = TextureBank([Texture(kind="plain", mean=0.25), Texture(seed=4)], texels=64)
        >>> u = torch.tensor([0.3, 7.1]); v = torch.tensor([1.0, 2.0])
        >>> out = bank.sample(torch.tensor([0, 1]), u, v, torch.tensor([0.1, 1e3]))
        >>> out[0].item(), round(out[1].item(), 3)   # plain; fully filtered: the tile's mean
        (0.25, 0.5...)
    """

    def __init__(self, textures: Sequence[Texture], texels: int = TILE_TEXELS) -> None:
        if texels < 1 or texels & (texels - 1):
            raise TextureError(f"texels: expected a power of two, got {texels!r}")
        self.textures = tuple(textures)
        flat: list[Tensor] = []
        offsets: list[list[int]] = []
        sizes: list[list[int]] = []
        start = 0
        depth = 0
        for tex in self.textures:
            levels = _pyramid(texture_tile(tex, texels))
            offsets.append([])
            sizes.append([])
            for level in levels:
                offsets[-1].append(start)
                sizes[-1].append(level.shape[0])
                flat.append(level.reshape(-1))
                start += level.numel()
            depth = max(depth, len(levels))
        # Pad each material's table to ``depth`` levels by repeating its last one.
        for off, size in zip(offsets, sizes, strict=True):
            while len(off) < depth:
                off.append(off[-1])
                size.append(size[-1])
        self.data = torch.cat(flat) if flat else torch.zeros(1)
        self.offsets = torch.tensor(offsets, dtype=torch.long).reshape(len(self.textures), depth)
        self.sizes = torch.tensor(sizes, dtype=torch.long).reshape(len(self.textures), depth)
        self.depth = depth
        self._offsets_flat = self.offsets.reshape(-1)
        self._masks_flat = (self.sizes - 1).reshape(-1)

    def sample(self, material: Tensor, u: Tensor, v: Tensor, footprint: Tensor) -> Tensor:
        """Intensities of points ``(u, v)`` (cm) of ``material`` seen at ``footprint`` cm.

        The mip level is ``log2(footprint / TEXEL_CM)`` clamped to the pyramid; the two
        levels around it are each sampled bilinearly (texel centres at ``(i + 1/2)``
        texels, wrapping around the tile) and blended linearly in the level.

        Shape:
            - material (long), u, v, footprint (float32): any one shape; output: that shape,
              float32
        """
        top = self.depth - 1
        level = torch.log2(footprint.clamp(min=TEXEL_CM) * (1.0 / TEXEL_CM)).clamp_(0, top)
        l0 = level.floor()
        frac = level - l0
        i0 = l0.long()
        i1 = (i0 + 1).clamp_(max=top)
        base = material * self.depth
        lo = self._bilinear(base + i0, torch.exp2(-l0) * (1.0 / TEXEL_CM), u, v)
        hi = self._bilinear(base + i1, torch.exp2(-i1.to(u.dtype)) * (1.0 / TEXEL_CM), u, v)
        return torch.lerp(lo, hi, frac)

    def _bilinear(self, slot: Tensor, scale: Tensor, u: Tensor, v: Tensor) -> Tensor:
        """Bilinear samples of the levels ``slot = material * depth + level`` at ``(u, v)``
        cm, ``scale`` texels per cm (the sizes are powers of two: ``& (n - 1)`` wraps)."""
        off = self._offsets_flat[slot]
        mask = self._masks_flat[slot]
        n = mask + 1
        su = u * scale - 0.5
        sv = v * scale - 0.5
        fu = su.floor()
        fv = sv.floor()
        wu = su - fu
        wv = sv - fv
        iu = fu.long()
        iv = fv.long()
        c0 = iu & mask
        c1 = (iu + 1) & mask
        r0 = (iv & mask) * n + off
        r1 = ((iv + 1) & mask) * n + off
        d = self.data
        top = torch.lerp(torch.take(d, r0 + c0), torch.take(d, r0 + c1), wu)
        bottom = torch.lerp(torch.take(d, r1 + c0), torch.take(d, r1 + c1), wu)
        return torch.lerp(top, bottom, wv)
