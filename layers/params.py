"""The template models' parameters: one frozen object per model family (Table 1's values),
and the geometry the models assume by default.

:class:`SegmentationParams` (eqs. 4–7), :class:`StereoParams` (eqs. 1, 8), :class:`FlowParams`
(eqs. 3, 9–12); banks are :class:`layers.tuning.Bank` values. Each field is declared once,
with its unit; the objects validate themselves when built (:class:`ConfigError` naming the
field) and are ``torchnav``'s ``[stereo]`` and ``[flow]`` configuration sections. The
camera's grid, focal length and mount height are arguments of the functions and modules.

Example:
    >>> FlowParams(sigma_speed=0.2).speed_bank
    Bank(low=0.01, high=100.0, count=180, spacing='signed_log')
    >>> SegmentationParams(eta=-1)
    Traceback (most recent call last):
    ...
    layers.checks.ConfigError: eta: expected a finite positive number, got -1
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from layers.checks import ConfigError, InputError, check_choice, check_int, check_positive
from layers.tuning import Bank

__all__ = [
    "CALIBRATIONS", "DEFAULT_DIRECTIONS_DEG", "DEFAULT_MOUNT_HEIGHT", "NO_GROUND_RULES", "SD_FLOW",
    "FlowParams", "SegmentationParams", "StereoParams",
]  # fmt: skip

#: The paper's visual directions ``beta = (+60, 0, -60)`` deg, positive to the camera's right.
DEFAULT_DIRECTIONS_DEG: tuple[float, float, float] = (60.0, 0.0, -60.0)

#: The camera's mount height ``hcam`` in cm that the flow models assume by default (Table 1):
#: the default of every ``hcam`` argument, and of ``torchnav``'s camera.
DEFAULT_MOUNT_HEIGHT: float = 10.0

#: The camera calibrations (:attr:`StereoParams.calibration`, :attr:`FlowParams.calibration`):
#: ``none`` (the paper's level camera at ``hcam``) or ``ground-plane`` (stereo: the pitch from
#: the ground's disparity; flow: the mount height from the ground's flow of a known motion;
#: :mod:`layers.calibration`).
CALIBRATIONS: tuple[str, ...] = ("none", "ground-plane")

#: What eq. 12 reports for a frame without ground pixels (:attr:`FlowParams.no_ground`).
NO_GROUND_RULES: tuple[str, ...] = ("bound", "far")

#: Width of the flow distance tuning of eq. 12, ``sqrt(log 2)`` (Table 1).
SD_FLOW: float = math.sqrt(math.log(2.0))


def _validate(
    obj: object, positive: tuple[str, ...], ints: tuple[str, ...] = (),
    banks: dict[str, str] | None = None, nonnegative: tuple[str, ...] = (),
) -> None:  # fmt: skip
    """Raise :class:`ConfigError` naming the first field that is not as its group says:
    positive, non-negative, a non-negative integer, a :class:`Bank` of the given spacing
    (name -> spacing), a :class:`SegmentationParams` (``segmentation``)."""
    try:
        for name in positive:
            check_positive(name, getattr(obj, name))
        for name in nonnegative:
            check_positive(name, getattr(obj, name), allow_zero=True)
        for name in ints:
            check_int(name, getattr(obj, name))
    except InputError as err:
        raise ConfigError(str(err)) from None
    for name, spacing in (banks or {}).items():
        bank = getattr(obj, name)
        if not isinstance(bank, Bank):
            raise ConfigError(f"{name}: expected a Bank, got {bank!r}")
        if bank.spacing != spacing:
            raise ConfigError(f"{name}: expected a bank with spacing {spacing!r}, got {bank!r}")
    seg = getattr(obj, "segmentation", None)
    if seg is not None and not isinstance(seg, SegmentationParams):
        raise ConfigError(f"segmentation: expected a SegmentationParams, got {seg!r}")


@dataclass(frozen=True)
class SegmentationParams:
    """Ground/wall segmentation of a disparity or ``|V|`` map (eqs. 4–7,
    :mod:`layers.segmentation`)."""

    sigma_x: float = 0.01
    """Width of the ground tuning of the horizontal gradient (eq. 5), in the map's units
    per pixel (cm for disparity, 1/frame for ``|V|``)."""
    sigma_y: float = 0.1
    """Width of the wall tuning of the vertical gradient (eq. 6), same units."""
    eta: float = 0.4
    """Threshold on the winning tuning (eq. 7). Table 1 gives it for disparity; the same
    value for ``|V|`` is this library's assumption."""

    def __post_init__(self) -> None:
        _validate(self, ("sigma_x", "sigma_y", "eta"))


@dataclass(frozen=True)
class StereoParams:
    """Stereo template models: disparity segmentation and wall distance (eqs. 1, 4–8)."""

    baseline: float = 10.0
    """Stereo baseline ``b`` in cm (eq. 1, ``d = f b / Z``; eq. 8)."""
    segmentation: SegmentationParams = field(default_factory=SegmentationParams)
    """Segmentation of the disparity map (eqs. 4–7)."""
    sigma_distance: float = 0.1
    """Width of the log-range tuning of eq. 8, natural-log units."""
    distance_bank: Bank = field(default_factory=lambda: Bank(1.0, 100.0, 99, "log"))
    """Wall distances ``d_k`` in cm (eq. 8): 99 log-spaced in ``[1, 100]``."""
    neighbors: int = 1
    """Read-out width: bank entries on each side of the argmax in the weighted mean
    (``0`` is a plain argmax)."""
    calibration: str = "none"
    """The camera's pitch before the templates (:data:`CALIBRATIONS`): ``none`` assumes a
    level camera (the paper); ``ground-plane`` estimates the pitch from the ground's
    disparity and levels the map first (:mod:`layers.calibration`, ``docs/model.md`` §3.11).
    It is a step of ``torchnav``'s analytic stereo sensor (and its fused sensor's stereo cue),
    made with :class:`layers.calibration.GroundPlaneCalibration` before the templates;
    :class:`layers.StereoPerception` itself assumes a level camera."""
    calibration_band: float = 0.5
    """Ground pixels for the pitch estimate: the vertical disparity gradient within this
    share of the level ground's ``b / hcam`` (both one-sided differences), in ``(0, 1)``."""
    calibration_max_pitch_deg: float = 20.0
    """Ground pixels for the pitch estimate: the disparity within the ground line of a pitch
    of at most this many degrees."""
    calibration_min_pixels: int = 20
    """Ground pixels a frame needs for a pitch estimate; with fewer the last one holds."""

    def __post_init__(self) -> None:
        _validate(self, ("baseline", "sigma_distance", "calibration_max_pitch_deg"),
                  ("neighbors",), {"distance_bank": "log"})  # fmt: skip
        try:
            check_int("calibration_min_pixels", self.calibration_min_pixels, minimum=2)
            check_choice("calibration", self.calibration, CALIBRATIONS)
            band = check_positive("calibration_band", self.calibration_band)
        except InputError as err:
            raise ConfigError(str(err)) from None
        if band >= 1:
            raise ConfigError(f"calibration_band: expected a share in (0, 1), got {band}")
        if self.calibration_max_pitch_deg >= 60:
            raise ConfigError("calibration_max_pitch_deg: expected degrees in (0, 60), got "
                              f"{self.calibration_max_pitch_deg}")  # fmt: skip


@dataclass(frozen=True)
class FlowParams:
    """Optic-flow template models: yaw rate, ``|V|``, speed and wall distance (eqs. 3, 9–12)."""

    offset: float = 10.0
    """Mounting offset ``a`` of eq. 3 in cm, at least 0: the nodal point's distance from the
    rotation axis; the forward speed is ``v = vt + a omega``."""
    segmentation: SegmentationParams = field(default_factory=SegmentationParams)
    """Segmentation of the ``|V|`` map (eqs. 4–7)."""
    sigma_yaw_deg: float = 0.573
    """Width of eq. 9's residual tuning, deg/frame (Table 1: 0.573, about 0.01 rad)."""
    yaw_bank_deg: Bank = field(default_factory=lambda: Bank(-100.0, 100.0, 101, "linear"))
    """Yaw rates ``omega_k`` in deg/frame (eq. 9): 101 linear in ``[-100, 100]``."""
    sigma_reciprocal_depth: float = 1.0
    """Width ``s_V`` of eq. 10's per-pixel ``|V|`` tuning, natural-log units."""
    reciprocal_depth_bank: Bank = field(default_factory=lambda: Bank(1e-5, 1e2, 245, "log"))
    """Scaled reciprocal depths ``V_k`` in 1/frame (eq. 10): 245 log-spaced in
    ``[1e-5, 1e2]``."""
    depth_neighbors: int = 1
    """Read-out width of the per-pixel ``|V|`` (``0``: plain argmax)."""
    sigma_speed: float = 0.1
    """Width ``s_v`` of eq. 11's log-speed tuning, natural-log units."""
    speed_bank: Bank = field(default_factory=lambda: Bank(1e-2, 1e2, 180, "signed_log"))
    """Signed translational speeds ``vt_k`` in cm/frame (eq. 11): 90 log-spaced magnitudes
    in ``[1e-2, 1e2]`` of each sign, 180 in all."""
    sigma_distance: float = SD_FLOW
    """Width of eq. 12's distance tuning, natural-log units (``sqrt(log 2)``)."""
    distance_bank: Bank = field(default_factory=lambda: Bank(1.0, 100.0, 99, "log"))
    """Wall distances ``d_k`` in cm (eq. 12): the 99 of eq. 8."""
    neighbors: int = 1
    """Read-out width of the averaged curves (yaw rate, speed, distances)."""
    no_ground: str = "bound"
    """What eq. 12 reports for a frame without ground pixels, where eq. 11's ``vt`` and so
    every flow distance is undefined (a wall within a few cm hides the floor). ``"bound"``:
    a direction with moving wall pixels below the horizon reads the floor's visibility limit
    at its lowest one, ``f hcam / (y cos beta)`` (the wall hides the floor that pixel would
    see at depth ``f hcam / y``; about 4 cm ahead at the lowest rows), confidence 0, the
    others "far"; a floor strip of up to two rows labelled wall can put the true range up to
    ``y / (y - 2 dy)`` beyond it (1.09 on Table 1's grid). ``"far"``: every direction reads
    "far", confidence 0 (the paper's rule)."""
    calibration: str = "none"
    """The camera's mount height (:data:`CALIBRATIONS`): ``none`` assumes ``hcam`` (the
    paper); ``ground-plane`` estimates the ratio ``h / hcam`` of the true height from eq.
    11's speed and the known motion's ``vt`` (the pipeline's ``known_speed``), and eqs. 11 and
    12 then use ``h`` (:func:`layers.calibration.height_ratio`, ``docs/model.md`` §3.11)."""
    calibration_rate: float = 1.0
    """The share of a new frame in the running height estimate, in ``(0, 1]``: with less than
    1 the log ratio is a running mean over about ``1 / calibration_rate`` frames; ``1`` (the
    default, chosen by measurement, ``docs/robustness.md``) takes each frame's own ratio, so
    that ``vt`` is the known one wherever the ground is seen, and the last estimate holds
    only where it is not (a running mean carries each frame's eq. 11 error into it)."""

    def __post_init__(self) -> None:
        try:
            check_choice("no_ground", self.no_ground, NO_GROUND_RULES)
            check_choice("calibration", self.calibration, CALIBRATIONS)
            rate = check_positive("calibration_rate", self.calibration_rate)
        except InputError as err:
            raise ConfigError(str(err)) from None
        if rate > 1:
            raise ConfigError(f"calibration_rate: expected a share in (0, 1], got {rate}")

        _validate(
            self,
            ("sigma_yaw_deg", "sigma_reciprocal_depth", "sigma_speed", "sigma_distance"),
            ("depth_neighbors", "neighbors"),
            {"yaw_bank_deg": "linear", "reciprocal_depth_bank": "log",
             "speed_bank": "signed_log", "distance_bank": "log"},
            nonnegative=("offset",),
        )  # fmt: skip
