"""The outcomes a sweep row can have, in the order tables and bars list them.

``completed | halted | timeout | dragged | unsafe`` come from the run's physics
(``palletrack.experiments``' ``classify``); ``error`` is the sweep's own: the run raised,
hung past the per-run time limit, or its process died.
"""

from __future__ import annotations

from typing import Mapping

__all__ = ["OUTCOMES", "ordered_outcomes", "counts_text"]

OUTCOMES = ("completed", "halted", "timeout", "dragged", "unsafe", "error")


def ordered_outcomes(seen) -> list[str]:
    """The known outcomes, then any others seen, sorted."""
    return list(OUTCOMES) + sorted(set(seen) - set(OUTCOMES))


def counts_text(counts: Mapping[str, int]) -> str:
    """``completed=12 halted=3`` (outcomes with a count only)."""
    return " ".join(f"{k}={counts[k]}" for k in ordered_outcomes(counts) if counts.get(k))
