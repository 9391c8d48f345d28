"""The rig: the geometry the template models assume, read from one place.

The camera (grid, ``f``, ``hcam = camera.mount_height``), eq. 1's baseline
``stereo.baseline``, eq. 3's arm ``flow.offset`` and the visual directions
``env.directions_deg`` (``(+60, 0, -60)`` deg, positive to the right) are each a field of
one configuration object; :class:`Rig` is the one view of them that the sensors, the fusion
and the environment read.

Example:
    >>> rig = Rig()
    >>> rig.height, rig.baseline, rig.arm, rig.directions_deg
    (10.0, 10.0, 10.0, (60.0, 0.0, -60.0))
    >>> [round(c, 3) for c in rig.cos_beta().tolist()]
    [0.5, 1.0, 0.5]
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor

from layers import DEFAULT_DIRECTIONS_DEG, FlowParams, StereoParams
from layers.checks import ConfigError
from torchnav.camera import Camera

__all__ = ["DIRECTIONS_DEG", "Rig"]

#: The paper's visual directions ``beta`` in degrees, positive to the camera's right
#: (``d1, d2, d3``): the template models' own default (``layers``).
DIRECTIONS_DEG: tuple[float, float, float] = tuple(float(d) for d in DEFAULT_DIRECTIONS_DEG)  # type: ignore[assignment]


@dataclass(frozen=True)
class Rig:
    """The camera, the two cues' parameter objects and the visual directions, as one.

    Args:
        camera: The camera (its grid, focal length and mount height).
        stereo: The stereo template parameters (their ``baseline``).
        flow: The flow template parameters (their arm ``offset``).
        directions_deg: The visual directions, deg, positive to the right.

    Raises:
        ConfigError: a direction that is not a finite number, or none at all.
    """

    camera: Camera = field(default_factory=Camera)
    stereo: StereoParams = field(default_factory=StereoParams)
    flow: FlowParams = field(default_factory=FlowParams)
    directions_deg: tuple[float, ...] = DIRECTIONS_DEG

    def __post_init__(self) -> None:
        try:
            dirs = tuple(float(d) for d in self.directions_deg)
        except (TypeError, ValueError):
            raise ConfigError(
                f"directions_deg: expected numbers, got {self.directions_deg!r}"
            ) from None
        if not dirs or not all(math.isfinite(d) for d in dirs):
            raise ConfigError(f"directions_deg: expected finite numbers, got {dirs!r}")
        object.__setattr__(self, "directions_deg", dirs)

    @classmethod
    def of(
        cls,
        camera: Camera | None = None,
        stereo: StereoParams | None = None,
        flow: FlowParams | None = None,
        directions_deg: Sequence[float] | None = None,
    ) -> Rig:
        """The rig of these parts, each left out taking its default (Table 1's)."""
        return cls(
            camera or Camera(),
            stereo or StereoParams(),
            flow or FlowParams(),
            DIRECTIONS_DEG if directions_deg is None else tuple(directions_deg),
        )

    @property
    def height(self) -> float:
        """Mount height ``hcam`` in cm that the templates assume (``camera.mount_height``)."""
        return self.camera.mount_height

    @property
    def baseline(self) -> float:
        """Stereo baseline ``b`` in cm (eq. 1, ``stereo.baseline``)."""
        return self.stereo.baseline

    @property
    def arm(self) -> float:
        """Flow arm ``a`` in cm (eq. 3, ``flow.offset``)."""
        return self.flow.offset

    @property
    def fb(self) -> float:
        """``f b`` in cm^2: eq. 1's disparity is ``f b / Z``."""
        return self.camera.focal_length * self.stereo.baseline

    def beta(self, dtype: torch.dtype = torch.float64) -> Tensor:
        """The visual directions in radians, ``(L,)``."""
        return torch.tensor([math.radians(d) for d in self.directions_deg], dtype=dtype)

    def cos_beta(self, dtype: torch.dtype = torch.float64) -> Tensor:
        """``cos beta`` of the visual directions, ``(L,)``."""
        return torch.cos(torch.deg2rad(torch.tensor(self.directions_deg, dtype=dtype)))
