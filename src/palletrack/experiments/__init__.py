"""Closed-loop experiments in simulation: runs, records, tables, plots (an adapter layer)."""

from .records import DRAG_LIMIT_M, RunRecord, Trace, classify, drag_during
from .table import results_table

__all__ = ["DRAG_LIMIT_M", "RunRecord", "Trace", "classify", "drag_during", "results_table"]
