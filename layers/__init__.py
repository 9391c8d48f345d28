"""layers: the paper's template models as fixed-weight PyTorch modules (pure torch)."""

from layers._checks import DTypeError, ShapeError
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
    "DTypeError",
    "DistanceEstimate",
    "Segmentation",
    "SegmentationResult",
    "StereoDistance",
    "direction_columns",
    "segment",
    "stereo_distance",
    "GaussianReadout",
    "GaussianTuning",
    "Readout",
    "ShapeError",
    "TuningCurve",
    "TuningReadout",
    "gaussian_readout",
    "gaussian_tuning",
    "linear_bank",
    "log_bank",
    "signed_log_bank",
    "signed_tuning_readout",
    "tuning_curve",
    "tuning_readout",
]
