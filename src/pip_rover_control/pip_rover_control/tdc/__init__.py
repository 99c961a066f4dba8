"""True Digital Control core: numpy/scipy only, never rclpy.

Transfer-function models (eqs. 6-7, 14), the NMSS form (8-9), PIP design by LQ
(12-13), pole assignment or explicit gains, and the incremental PIP law (17).
"""

from .design import (
                     DesignError,
                     PIPDesign,
                     StepMetrics,
                     closed_loop_tf,
                     gains_design,
                     lq_design,
                     matched_design,
                     pole_design,
                     step_metrics,
)
from .estimator import SpeedKalman
from .law import ActuatorLimits, ControlOutput, PIPLaw
from .model import PAPER_MODELS, Y_UNITS_TO_RAD_S, TransferFunction
from .modelfile import load_model, save_model
from .nmss import NMSS, UncontrollableError, check_controllable, nmss

__all__ = [
    'ActuatorLimits', 'ControlOutput', 'DesignError', 'NMSS', 'PAPER_MODELS', 'PIPDesign', 'PIPLaw',
    'SpeedKalman', 'StepMetrics', 'TransferFunction', 'UncontrollableError', 'Y_UNITS_TO_RAD_S',
    'check_controllable', 'closed_loop_tf', 'gains_design', 'load_model', 'lq_design', 'matched_design',
    'nmss', 'pole_design', 'save_model', 'step_metrics',
]
