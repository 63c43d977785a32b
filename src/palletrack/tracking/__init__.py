"""ICP pallet tracking (pure core: arrays in, dataclasses out)."""

from .estimate import TrackingEstimate

__all__ = ["TrackingEstimate"]
