"""System identification core (numpy/scipy only, no rclpy): PRBS, LS, SRIV, YIC, data."""

from .prbs import PRBSSpec, prbs
from .sriv import (
                   ConvergenceWarning,
                   Estimate,
                   IdentificationError,
                   SearchEntry,
                   Structure,
                   best_controller_ready,
                   least_squares,
                   search,
                   sriv,
)

__all__ = ['ConvergenceWarning', 'Estimate', 'IdentificationError', 'PRBSSpec', 'SearchEntry',
           'Structure', 'best_controller_ready', 'least_squares', 'prbs', 'search', 'sriv']
