"""layers: the paper's template models as fixed-weight PyTorch modules (pure torch)."""

from layers._checks import DTypeError, ShapeError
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
    "DTypeError",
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
