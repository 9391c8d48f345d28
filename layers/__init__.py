"""layers: the paper's template models as fixed-weight PyTorch modules (pure torch).

Raudies et al. 2014, §2.4 and Tables 3–4, as restated in ``PAPER.md`` §3: Gaussian tuning
over fixed banks (registered buffers, never parameters) and the argmax-neighbourhood
read-out; ground/wall segmentation (eqs. 4–7); stereo wall distance (eq. 8); yaw rate,
per-pixel ``|V|``, translational speed and wall distance from optic flow (eqs. 9–12); and the
two pipelines :class:`StereoPerception` and :class:`FlowPerception`.

Every model is a function (the math) with a thin ``nn.Module`` twin holding its
configuration. Inputs are batched ``(B, H, W)`` maps or ``(B, 2, H, W)`` flow in float32 or
float64 on any device, with an optional ``bool`` validity mask; outputs follow the input's
dtype and device. Distances are in cm along ``beta = (+60, 0, -60)`` deg (positive to the
camera's right), yaw rates in rad/frame, speeds in cm/frame. Nothing here imports
``torchnav`` or ``training``.
"""

from layers._checks import DTypeError, ShapeError
from layers.flow import (
    SD_FLOW,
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
)
from layers.perception import (
    FlowPerception,
    FlowResult,
    StereoPerception,
    StereoResult,
    flow_perception,
    stereo_perception,
)
from layers.segmentation import Segmentation, SegmentationResult, segment
from layers.stereo import (
    DEFAULT_DIRECTIONS_DEG,
    DistanceEstimate,
    StereoDistance,
    direction_columns,
    stereo_distance,
)
from layers.tuning import (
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
    "DEFAULT_DIRECTIONS_DEG",
    "SD_FLOW",
    "DTypeError",
    "DistanceEstimate",
    "FlowPerception",
    "FlowResult",
    "FlowWallDistance",
    "GaussianReadout",
    "GaussianTuning",
    "Readout",
    "ReciprocalDepth",
    "ReciprocalDepthMap",
    "Segmentation",
    "SegmentationResult",
    "ShapeError",
    "SpeedEstimate",
    "StereoDistance",
    "StereoPerception",
    "StereoResult",
    "TranslationalSpeed",
    "TuningCurve",
    "TuningReadout",
    "YawRate",
    "YawRateEstimate",
    "direction_columns",
    "flow_perception",
    "flow_wall_distance",
    "gaussian_readout",
    "gaussian_tuning",
    "linear_bank",
    "log_bank",
    "reciprocal_depth",
    "rotational_flow",
    "segment",
    "signed_log_bank",
    "signed_tuning_readout",
    "stereo_distance",
    "stereo_perception",
    "translational_flow",
    "translational_speed",
    "tuning_curve",
    "tuning_readout",
    "yaw_rate",
]
