"""Errors of the sweep: expected failures reported on one line (no traceback)."""

from __future__ import annotations

__all__ = ["SweepError", "SpecError"]


class SweepError(Exception):
    """A sweep that cannot start or continue (a changed spec on --resume, an output directory
    that holds another sweep, a missing extra). The message is one line."""


class SpecError(SweepError):
    """A sweep spec that cannot be used; ``problems`` are ``key: reason`` lines."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("invalid sweep spec: " + "; ".join(self.problems))
