"""Evaluation: error metrics, tables, figures and reports."""

from .metrics import DEFAULT_HORIZONS, ErrorCurve, ErrorStats, error_at_horizons, error_curve
from .tables import format_error_table

__all__ = [
    "DEFAULT_HORIZONS",
    "ErrorCurve",
    "ErrorStats",
    "error_at_horizons",
    "error_curve",
    "format_error_table",
]
