"""Perturbations between the simulator and the template models (``docs/robustness.md``).

The paper's model sees perfect analytic signals from a camera whose optical axis is level
at the height the templates assume. :class:`PerturbConfig` (the ``[perturb]`` section of a
run's ``config.toml``; every level 0 by default, which is exactly the unperturbed model)
departs from that in six ways:

- **signals** (:func:`perturb_disparity`, :func:`perturb_flow`): additive Gaussian noise on
  the disparity and on each flow component, quantisation of the disparity to steps (as a
  block matcher gives), and a share of pixels whose measurement is missing (invalid);
- **geometry** (applied by the sensors when they render): a pitched optical axis and a
  mount height other than the ``hcam`` the templates assume.

Pixel units are the template grid's: one pixel is ``camera.plane_size / camera.width`` cm
of the image plane (0.02 cm for Table 1's camera).

**Random streams.** Each frame's noise comes from its own :class:`torch.Generator`, one per
cue (``stereo`` draws the disparity's, ``flow`` the flow's), so that a frame's noise does not
depend on the batch it is sensed in, nor on which other sensor runs. The environment gives
robot ``k`` the streams :func:`stream_generator` ``(seed_k, cue, perturb.seed)`` and keeps
them in its checkpoints; :func:`frame_streams` gives the ``n`` frames of a batch of poses the
streams ``0 .. n - 1`` (``torchnav estimate``, ``torchnav robustness``). A frame draws its
noise for the whole image, whatever columns a sensor reads (the stereo sensor renders only
:attr:`layers.StereoPerception.columns`), in a fixed order: the Gaussian noise (``H W``
numbers for disparity, ``2 H W`` for flow) where its sigma is positive, then ``H W``
uniform numbers where ``dropout`` is positive.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch
from torch import Tensor

from layers.checks import ConfigError, InputError
from torchnav.camera import Camera
from torchnav.rng import make_generator

__all__ = [
    "CUES", "MAX_PITCH_DEG", "Dropout", "GaussianNoise", "PerturbConfig", "PerturbStreams",
    "Quantise", "SignalTransform", "apply_transforms", "frame_streams", "perturb_disparity",
    "perturb_flow", "render_camera", "signal_transforms", "stream_generator"
]  # fmt: skip

#: The cues with their own random streams.
CUES: tuple[str, ...] = ("stereo", "flow")

#: The largest ``|pitch_deg|`` accepted: beyond it the bottom rows of Table 1's 140 deg
#: field of view look backward, and the top rows see over every wall.
MAX_PITCH_DEG = 30.0


def _level(name: str, value: object, *, low: float = 0.0, high: float = math.inf,
           open_high: bool = False, signed: bool = False) -> None:  # fmt: skip
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{name}: expected a finite number, got {value!r}")
    if signed:
        if not -high <= value <= high:
            raise ConfigError(f"{name}: expected a value in [{-high:g}, {high:g}], got {value!r}")
        return
    if value < low or value > high or (open_high and value >= high):
        bracket = ")" if open_high else "]"
        raise ConfigError(f"{name}: expected a value in [{low:g}, {high:g}{bracket}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class PerturbConfig:
    """The perturbations of a run (``[perturb]``); all 0 by default: none.

    Example:
        >>> PerturbConfig(flow_sigma_px=0.2).active, PerturbConfig().active
        (True, False)
        >>> PerturbConfig(dropout=1.0)
        Traceback (most recent call last):
        ...
        layers.checks.ConfigError: dropout: expected a value in [0, 1), got 1.0
    """

    disparity_sigma_px: float = 0.0
    """Standard deviation of the additive Gaussian noise on the disparity, template-grid
    pixels (``>= 0``)."""
    disparity_step_px: float = 0.0
    """Quantisation step of the disparity, pixels (``>= 0``; 0: none): the noisy disparity
    is rounded to the nearest multiple, as a block matcher's integer search gives."""
    flow_sigma_px: float = 0.0
    """Standard deviation of the additive Gaussian noise on each flow component,
    pixels/frame (``>= 0``)."""
    dropout: float = 0.0
    """Share of the pixels whose measurement is missing (invalid), in ``[0, 1)``; drawn
    independently per pixel, frame and cue."""
    pitch_deg: float = 0.0
    """Tilt of the optical axis from the horizontal, degrees, down ``+`` and up ``-``
    (``|pitch_deg| <=`` :data:`MAX_PITCH_DEG`); rendered and in eq. 2's flow, while the
    templates assume a level camera."""
    height_error_cm: float = 0.0
    """The true mount height minus the ``hcam`` the templates assume, cm: the camera renders
    at ``camera.mount_height + height_error_cm`` (which must stay above the floor)."""
    seed: int = 0
    """Mixed into every stream of the perturbations (a non-negative integer): the same run
    with another ``seed`` sees other noise."""

    def __post_init__(self) -> None:
        for name in ("disparity_sigma_px", "disparity_step_px", "flow_sigma_px"):
            _level(name, getattr(self, name))
        _level("dropout", self.dropout, high=1.0, open_high=True)
        _level("pitch_deg", self.pitch_deg, high=MAX_PITCH_DEG, signed=True)
        _level("height_error_cm", self.height_error_cm, high=math.inf, signed=True)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed: expected a non-negative integer, got {self.seed!r}")

    @property
    def active(self) -> bool:
        """Whether any perturbation is on."""
        return self.signal_noise or self.pitch_deg != 0 or self.height_error_cm != 0

    @property
    def signal_noise(self) -> bool:
        """Whether a signal perturbation (noise, quantisation, dropout) is on."""
        return self.stereo_noise or self.flow_noise

    @property
    def stereo_noise(self) -> bool:
        """Whether the disparity is perturbed (noise, quantisation or dropout)."""
        return self.disparity_sigma_px > 0 or self.disparity_step_px > 0 or self.dropout > 0

    @property
    def flow_noise(self) -> bool:
        """Whether the flow is perturbed (noise or dropout)."""
        return self.flow_sigma_px > 0 or self.dropout > 0

    @property
    def exact_flow(self) -> bool:
        """Whether the flow the sensor sees is still exactly eq. 3's (no signal noise on it,
        no pitch): the condition of eq. 9 by rows (:meth:`layers.FlowPerception.distances`)."""
        return not self.flow_noise and self.pitch_deg == 0

    def check_camera(self, camera: Camera, key: str = "perturb") -> None:
        """Raise :class:`ConfigError` where ``height_error_cm`` puts ``camera`` at or below
        the floor."""
        if camera.mount_height + self.height_error_cm <= 0:
            raise ConfigError(
                f"{key}.height_error_cm: expected more than {-camera.mount_height:g} cm "
                f"(the camera's mount height is {camera.mount_height:g} cm), "
                f"got {self.height_error_cm!r}"
            )


def render_camera(camera: Camera, perturb: PerturbConfig) -> Camera:
    """The camera that renders: ``camera`` at ``mount_height + height_error_cm``.

    Raises:
        ConfigError: where that height is not above the floor.
    """
    if perturb.height_error_cm == 0:
        return camera
    perturb.check_camera(camera)
    return dataclasses.replace(camera, mount_height=camera.mount_height + perturb.height_error_cm)


def stream_generator(seed: int, cue: str, perturb_seed: int = 0) -> torch.Generator:
    """The perturbation stream of cue ``cue`` for the robot (or frame) with seed ``seed``.

    Example:
        >>> a, b = stream_generator(3, "flow"), stream_generator(3, "flow")
        >>> torch.equal(torch.rand(2, generator=a), torch.rand(2, generator=b))
        True
    """
    if cue not in CUES:
        raise InputError(f"cue: expected one of {list(CUES)}, got {cue!r}")
    return make_generator(int(seed), f"perturb-{cue}-{int(perturb_seed)}")


class PerturbStreams:
    """One random stream per frame (robot) and cue.

    Args:
        seeds: One seed per frame.
        perturb_seed: :attr:`PerturbConfig.seed`.

    Attributes:
        generators: ``{cue: [generator per frame]}``.
    """

    def __init__(self, seeds: Iterable[int], perturb_seed: int = 0) -> None:
        self.seeds = [int(s) for s in seeds]
        self.perturb_seed = int(perturb_seed)
        self.generators: dict[str, list[torch.Generator]] = {
            cue: [stream_generator(s, cue, self.perturb_seed) for s in self.seeds] for cue in CUES
        }

    def __len__(self) -> int:
        return len(self.seeds)

    def select(self, index: Sequence[int] | slice | Tensor) -> PerturbStreams:
        """The streams of frames ``index`` (the same generator objects, not copies)."""
        if isinstance(index, Tensor):
            index = (
                torch.nonzero(index).flatten().tolist()
                if index.dtype == torch.bool
                else index.tolist()
            )
        rows = range(len(self))[index] if isinstance(index, slice) else list(index)
        out = PerturbStreams.__new__(PerturbStreams)
        out.seeds = [self.seeds[k] for k in rows]
        out.perturb_seed = self.perturb_seed
        out.generators = {cue: [g[k] for k in rows] for cue, g in self.generators.items()}
        return out

    def state_dict(self) -> dict[str, Any]:
        """The seeds and every generator's state (for checkpoints)."""
        return {
            "seeds": list(self.seeds),
            "perturb_seed": self.perturb_seed,
            "generators": {
                cue: [g.get_state() for g in gens] for cue, gens in self.generators.items()
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (the same seeds)."""
        if list(state["seeds"]) != self.seeds or int(state["perturb_seed"]) != self.perturb_seed:
            raise InputError(
                f"state: expected perturbation streams of seeds {self.seeds} "
                f"(perturb.seed {self.perturb_seed}), got {list(state['seeds'])} "
                f"(perturb.seed {state['perturb_seed']})"
            )
        for cue, gens in self.generators.items():
            for g, s in zip(gens, state["generators"][cue], strict=True):
                g.set_state(s)


def frame_streams(n: int, perturb_seed: int = 0, start: int = 0) -> PerturbStreams:
    """The streams of frames ``start .. start + n - 1`` of a batch of poses."""
    return PerturbStreams(range(start, start + n), perturb_seed)


def _pixel(camera: Camera) -> float:
    """One template-grid pixel in image-plane cm."""
    return camera.plane_size / camera.width


class SignalTransform:
    """One perturbation of a cue's signal maps, composable (in the style of TorchRL's
    transforms): ``transform(signal, valid, generators, columns)`` gives the perturbed
    ``(signal, valid)``, float64, invalid pixels reading 0; one that draws takes each
    frame's numbers for the whole image (module docstring, "Random streams").

    Attributes:
        cue: The cue whose maps it perturbs (:data:`CUES`), and whose streams it draws.
        draws: Whether it draws random numbers.
    """

    cue: str = "stereo"
    draws: bool = False
    #: The constructor's arguments that :func:`repr` shows.
    args: tuple[str, ...] = ()

    def __call__(
        self, signal: Tensor, valid: Tensor, generators: Sequence[torch.Generator] = (),
        columns: Sequence[int] | None = None,
    ) -> tuple[Tensor, Tensor]:  # fmt: skip
        raise NotImplementedError

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={getattr(self, k)!r}" for k in self.args)
        return f"{type(self).__name__}({fields})"


def _image_draws(
    gens: Sequence[torch.Generator], n: int, shape: tuple[int, ...], columns: Sequence[int] | None,
    draw: Any,
) -> Tensor:  # fmt: skip
    """Each frame's ``draw(shape, generator)`` from its own generator, stacked ``(B, *shape)``,
    keeping ``columns`` of the last axis (default all)."""
    if len(gens) != n:
        raise InputError(f"streams: expected one per frame ({n}), got {len(gens)}")
    out = torch.stack([draw(shape, generator=g, dtype=torch.float64) for g in gens])
    if columns is not None:
        out = out.index_select(-1, torch.as_tensor(list(columns), dtype=torch.long))
    return out


class GaussianNoise(SignalTransform):
    """Additive Gaussian noise of ``sigma_px`` template-grid pixels on each component of the
    signal (disparity: ``(B, H, W)``; flow: ``(B, 2, H, W)``) where it is valid.

    Args:
        cue: ``"stereo"`` (the disparity) or ``"flow"``.
        sigma_px: The standard deviation in pixels (``> 0``).
        camera: The template grid (its pixel size and image shape).
    """

    draws = True
    args = ("cue", "sigma_px")

    def __init__(self, cue: str, sigma_px: float, camera: Camera) -> None:
        self.cue, self.sigma_px = cue, float(sigma_px)
        self.scale = self.sigma_px * _pixel(camera)
        self.shape = camera.shape if cue == "stereo" else (2, *camera.shape)

    def __call__(self, signal, valid, generators=(), columns=None):
        """The noisy signal and ``valid`` (``signal`` ``(B, ...)``, ``generators``: ``B``)."""
        noise = _image_draws(generators, signal.shape[0], self.shape, columns, torch.randn)
        out = signal.to(torch.float64) + self.scale * noise
        return torch.where(_maps(valid, out), out, 0.0), valid


class Quantise(SignalTransform):
    """The disparity rounded to the nearest multiple of ``step_px`` pixels (as a block
    matcher's integer search gives); draws nothing.

    Args:
        step_px: The step in pixels (``> 0``).
        camera: The template grid.
    """

    args = ("step_px",)

    def __init__(self, step_px: float, camera: Camera) -> None:
        self.step_px = float(step_px)
        self.step = self.step_px * _pixel(camera)

    def __call__(self, signal, valid, generators=(), columns=None):
        """The rounded signal and ``valid``."""
        out = torch.round(signal.to(torch.float64) / self.step) * self.step
        return torch.where(_maps(valid, out), out, 0.0), valid


class Dropout(SignalTransform):
    """Each valid pixel kept with probability ``1 - rate``, drawn per pixel and frame; the
    dropped pixels become invalid and read 0.

    Args:
        cue: The cue whose streams it draws.
        rate: The share dropped, in ``(0, 1)``.
        camera: The template grid (its image shape).
    """

    draws = True
    args = ("cue", "rate")

    def __init__(self, cue: str, rate: float, camera: Camera) -> None:
        self.cue, self.rate = cue, float(rate)
        self.shape = camera.shape

    def __call__(self, signal, valid, generators=(), columns=None):
        """``signal`` where kept (0 elsewhere) and the kept pixels."""
        keep = _image_draws(generators, signal.shape[0], self.shape, columns, torch.rand)
        ok = valid & (keep >= self.rate)
        return torch.where(_maps(ok, signal), signal.to(torch.float64), 0.0), ok


def _maps(valid: Tensor, signal: Tensor) -> Tensor:
    """``valid`` ``(B, H, W)`` broadcast to a signal's shape (flow's ``(B, 2, H, W)``)."""
    return valid if valid.dim() == signal.dim() else valid.unsqueeze(1)


def signal_transforms(perturb: PerturbConfig, cue: str, camera: Camera) -> list[SignalTransform]:
    """The transforms of ``cue``'s maps under ``perturb``, in order: noise, then (disparity)
    quantisation, then dropout; each only where its level is positive (none: ``[]``).

    Example:
        >>> signal_transforms(PerturbConfig(dropout=0.1, flow_sigma_px=0.2), "flow", Camera())
        [GaussianNoise(cue='flow', sigma_px=0.2), Dropout(cue='flow', rate=0.1)]
    """
    if cue not in CUES:
        raise InputError(f"cue: expected one of {list(CUES)}, got {cue!r}")
    sigma = perturb.disparity_sigma_px if cue == "stereo" else perturb.flow_sigma_px
    out: list[SignalTransform] = []
    if sigma > 0:
        out.append(GaussianNoise(cue, sigma, camera))
    if cue == "stereo" and perturb.disparity_step_px > 0:
        out.append(Quantise(perturb.disparity_step_px, camera))
    if perturb.dropout > 0:
        out.append(Dropout(cue, perturb.dropout, camera))
    return out


def apply_transforms(
    transforms: Sequence[SignalTransform], signal: Tensor, valid: Tensor,
    generators: Mapping[str, Sequence[torch.Generator]] | None,
    columns: Sequence[int] | None = None,
) -> tuple[Tensor, Tensor]:  # fmt: skip
    """``transforms`` applied in order; each draws from its cue's per-frame generators
    (``{cue: [generator per frame]}``, e.g. :attr:`PerturbStreams.generators`).

    Raises:
        InputError: a drawing transform without generators, or not one per frame.
    """
    for t in transforms:
        gens: Sequence[torch.Generator] = ()
        if t.draws:
            if generators is None or t.cue not in generators:
                raise InputError(f"streams: {t!r} draws from per-frame streams; got none")
            gens = generators[t.cue]
        signal, valid = t(signal, valid, gens, columns)
    return signal, valid


def perturb_disparity(
    disparity: Tensor,
    valid: Tensor,
    perturb: PerturbConfig,
    camera: Camera,
    generators: Sequence[torch.Generator],
    columns: Sequence[int] | None = None,
) -> tuple[Tensor, Tensor]:
    """The disparity a noisy matcher reports: noise, then quantisation, then dropout.

    Where ``valid``: ``d + disparity_sigma_px * n`` (``n`` standard normal, in pixels of
    ``camera``'s grid), rounded to the nearest multiple of ``disparity_step_px`` (where
    positive); a pixel then stays valid with probability ``1 - dropout``. Invalid pixels
    read 0. Without a signal perturbation the inputs are returned as they are.

    Args:
        disparity: Disparity in image-plane cm.
        valid: Pixels with a signal.
        perturb: The levels.
        camera: The template grid (its pixel size and shape).
        generators: One per frame (:attr:`PerturbStreams.generators` ``["stereo"]``).
        columns: The image columns ``disparity`` holds (default all): the noise is drawn for
            the whole ``(H, W)`` image and these columns are kept.

    Returns:
        ``(disparity, valid)``, new tensors, float64.

    Shape:
        - disparity, valid: ``(B, H, C)``; generators: ``B``

    Example:
        >>> cam = Camera(width=4, height=4)
        >>> d = torch.full((1, 4, 4), 0.05, dtype=torch.float64)
        >>> ok = torch.ones(1, 4, 4, dtype=torch.bool)
        >>> step = PerturbConfig(disparity_step_px=1.0)
        >>> q, _ = perturb_disparity(d, ok, step, cam, [stream_generator(0, "stereo")])
        >>> float(q[0, 0, 0])  # 0.05 cm is 0.2 pixels of 0.25 cm: rounds to 0
        0.0
    """
    chain = signal_transforms(perturb, "stereo", camera)
    return apply_transforms(chain, disparity, valid, {"stereo": generators}, columns)


def perturb_flow(
    flow: Tensor,
    valid: Tensor,
    perturb: PerturbConfig,
    camera: Camera,
    generators: Sequence[torch.Generator],
) -> tuple[Tensor, Tensor]:
    """The flow a noisy estimator reports: noise on each component, then dropout.

    Where ``valid``: each component plus ``flow_sigma_px * n`` pixels/frame (``n`` standard
    normal); a pixel stays valid with probability ``1 - dropout``; invalid pixels read 0.
    Without a flow perturbation the inputs are returned as they are.

    Args and returns as :func:`perturb_disparity`'s (``flow``: ``(xdot, ydot)`` in
    image-plane cm/frame; ``generators``: the ``["flow"]`` streams; no ``columns``).

    Shape:
        - flow: ``(B, 2, H, W)``; valid: ``(B, H, W)``; generators: ``B``
    """
    chain = signal_transforms(perturb, "flow", camera)
    return apply_transforms(chain, flow, valid, {"flow": generators})
