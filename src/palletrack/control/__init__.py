"""Unloading control (pure core)."""

from .command import ForkCommand, Phase

__all__ = ["ForkCommand", "Phase"]
