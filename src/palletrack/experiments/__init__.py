"""Closed-loop experiments in simulation: runs, records, tables, plots (an adapter layer)."""

from .estimates import EstimateLog
from .records import DRAG_LIMIT_M, RunRecord, classify
from .table import results_table

__all__ = ["DRAG_LIMIT_M", "EstimateLog", "RunRecord", "classify", "results_table"]
