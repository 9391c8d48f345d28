"""layers: the paper's template models as fixed-weight PyTorch modules.

Raudies et al. 2014, §2.4 and Tables 3–4 (``docs/model.md``): Gaussian tuning over fixed
banks (buffers, never parameters) and the argmax-neighbourhood read-out
(:mod:`layers.tuning`); ground/wall segmentation (:mod:`layers.segmentation`, eqs. 4–7);
stereo wall distance (:mod:`layers.stereo`, eq. 8); yaw rate, ``|V|``, translational speed
and wall distance from optic flow (:mod:`layers.flow`, eqs. 9–12); the pipelines
:class:`StereoPerception` and :class:`FlowPerception` (:mod:`layers.perception`), whose
distance-only inference runs on a backend of :mod:`layers.backends`; each reading's measured
variance (:mod:`layers.reliability`, eqs. R1–R5) and the calibrations from the ground plane
(:mod:`layers.calibration`), beyond the paper.

Each model is a checked function around an unchecked kernel, with a thin ``nn.Module`` twin;
each model family has one frozen parameter object (:mod:`layers.params`) and one plan built
from it and the camera. Inputs are batched ``(B, H, W)`` maps or ``(B, 2, H, W)`` flow in
float32 or float64 on any device; distances are in cm along ``beta`` (default
:data:`DEFAULT_DIRECTIONS_DEG`), yaw rates in rad/frame, speeds in cm/frame. Where each
equation is computed: ``docs/model.md`` §3.10. Nothing here imports ``torchnav``; every error
derives from :class:`TorchnavError` (:mod:`layers.checks`).
"""

from layers.backends import BACKENDS
from layers.checks import (
    ConfigError,
    DTypeError,
    InputError,
    InputTypeError,
    ShapeError,
    TorchnavError,
)
from layers.flow import (
    FlowDistanceEstimate,
    FlowWallDistance,
    ReciprocalDepth,
    ReciprocalDepthMap,
    SpeedEstimate,
    TranslationalSpeed,
    YawRate,
    YawRateEstimate,
    flow_wall_distance,
    reciprocal_depth,
    rotational_flow,
    translational_flow,
    translational_speed,
    yaw_rate,
    yaw_rate_curve,
)
from layers.params import (
    DEFAULT_DIRECTIONS_DEG,
    DEFAULT_MOUNT_HEIGHT,
    NO_GROUND_RULES,
    SD_FLOW,
    FlowParams,
    SegmentationParams,
    StereoParams,
)
from layers.perception import (
    FlowPerception,
    FlowResult,
    StereoPerception,
    StereoResult,
    flow_perception,
    stereo_perception,
)
from layers.segmentation import Segmentation, SegmentationResult, segment, sobel
from layers.stereo import DistanceEstimate, StereoDistance, direction_columns, stereo_distance
from layers.tuning import (
    Bank,
    GaussianReadout,
    GaussianTuning,
    Readout,
    TuningCurve,
    TuningReadout,
    gaussian_readout,
    gaussian_tuning,
    linear_bank,
    log_bank,
    signed_log_bank,
    signed_tuning_readout,
    tuning_curve,
    tuning_readout,
)

__all__ = [
    "BACKENDS", "DEFAULT_DIRECTIONS_DEG", "DEFAULT_MOUNT_HEIGHT", "NO_GROUND_RULES", "SD_FLOW",
    "Bank", "ConfigError", "DTypeError", "DistanceEstimate", "FlowDistanceEstimate",
    "FlowParams", "FlowPerception", "FlowResult", "FlowWallDistance", "GaussianReadout",
    "GaussianTuning", "InputError", "InputTypeError", "Readout", "ReciprocalDepth",
    "ReciprocalDepthMap", "Segmentation", "SegmentationParams", "SegmentationResult",
    "ShapeError", "SpeedEstimate", "StereoDistance", "StereoParams", "StereoPerception",
    "StereoResult", "TorchnavError", "TranslationalSpeed", "TuningCurve", "TuningReadout",
    "YawRate", "YawRateEstimate", "direction_columns", "flow_perception", "flow_wall_distance",
    "gaussian_readout", "gaussian_tuning", "linear_bank", "log_bank", "reciprocal_depth",
    "rotational_flow", "segment", "signed_log_bank", "signed_tuning_readout", "sobel",
    "stereo_distance", "stereo_perception", "translational_flow", "translational_speed",
    "tuning_curve", "tuning_readout", "yaw_rate", "yaw_rate_curve",
]  # fmt: skip
