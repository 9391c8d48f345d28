"""layers: the paper's template models as fixed-weight PyTorch modules.

Raudies et al. 2014, §2.4 and Tables 3–4 (restated in ``docs/model.md``): Gaussian tuning
over fixed banks (registered buffers, never parameters) and the argmax-neighbourhood
read-out; ground/wall segmentation; stereo wall distance; yaw rate, per-pixel ``|V|``,
translational speed and wall distance from optic flow; and the two pipelines
:class:`StereoPerception` and :class:`FlowPerception`.

Every model is a checked function (the math, around an unchecked kernel) with a thin
``nn.Module`` twin; the parameters of each model family are one frozen object
(:class:`StereoParams`, :class:`FlowParams`, :class:`SegmentationParams`, banks as
:class:`Bank`) with Table 1's values. Inputs are batched ``(B, H, W)`` maps or
``(B, 2, H, W)`` flow in float32 or float64 on any device, with an optional ``bool``
validity mask; outputs follow the input's dtype and device. Distances are in cm along
``beta = (+60, 0, -60)`` deg (positive to the camera's right), yaw rates in rad/frame,
speeds in cm/frame. Distance-only inference runs on a named backend (:mod:`layers.backends`:
``reference``, ``torch``, ``native``, ``auto``). Nothing here imports ``torchnav`` or
``training``; every error raised derives from :class:`TorchnavError` (:mod:`layers.checks`).

Equation -> function:

====================================  =========================================================
eqs. 4–7, segmentation                :func:`segment`, :class:`Segmentation` (:func:`sobel`)
eq. 8, stereo wall distance           :func:`stereo_distance`, :class:`StereoDistance`
eq. 9, yaw rate                       :func:`yaw_rate`, :class:`YawRate` (:func:`yaw_rate_curve`)
eq. 10, per-pixel ``|V|``             :func:`translational_flow`, :func:`reciprocal_depth`,
                                      :class:`ReciprocalDepth`
eq. 11, translational speed           :func:`translational_speed`, :class:`TranslationalSpeed`
eq. 12, flow wall distance            :func:`flow_wall_distance`, :class:`FlowWallDistance`
tunings and read-outs (all)           :func:`gaussian_tuning`, :func:`tuning_curve`,
                                      :func:`tuning_readout`, :func:`signed_tuning_readout`,
                                      :func:`gaussian_readout`
pipelines                             :func:`stereo_perception`, :class:`StereoPerception`,
                                      :func:`flow_perception`, :class:`FlowPerception`
                                      (one composition each: ``stereo_pipeline``,
                                      ``flow_pipeline`` in :mod:`layers.perception`)
====================================  =========================================================

Each model has one plan (:class:`layers.stereo.StereoPlan`, :class:`layers.flow.FlowPlan`),
built once from its parameter object and the camera, which the functions, the modules (their
buffers), the distance-only backends and the C code all read; each pipeline is one
composition (:func:`layers.perception.stereo_pipeline`,
:func:`~layers.perception.flow_pipeline`). The function of each equation, in torch and C:
``docs/model.md`` §3.10. Eqs. 1–3 (disparity and optic flow from depth) belong to the
simulator: ``torchnav.signals``.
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
from layers.stereo import (
    DEFAULT_DIRECTIONS_DEG,
    DistanceEstimate,
    StereoDistance,
    direction_columns,
    stereo_distance,
)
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
    "BACKENDS",
    "DEFAULT_DIRECTIONS_DEG",
    "NO_GROUND_RULES",
    "SD_FLOW",
    "Bank",
    "ConfigError",
    "DTypeError",
    "DistanceEstimate",
    "FlowDistanceEstimate",
    "FlowParams",
    "FlowPerception",
    "FlowResult",
    "FlowWallDistance",
    "GaussianReadout",
    "GaussianTuning",
    "InputError",
    "InputTypeError",
    "Readout",
    "ReciprocalDepth",
    "ReciprocalDepthMap",
    "Segmentation",
    "SegmentationParams",
    "SegmentationResult",
    "ShapeError",
    "SpeedEstimate",
    "StereoDistance",
    "StereoParams",
    "StereoPerception",
    "StereoResult",
    "TorchnavError",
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
    "sobel",
    "stereo_distance",
    "stereo_perception",
    "translational_flow",
    "translational_speed",
    "tuning_curve",
    "tuning_readout",
    "yaw_rate",
    "yaw_rate_curve",
]
