"""The base every config model shares, and the field types they reuse.

Every model is frozen, rejects unknown keys and accepts only finite floats: NaN and
infinity are refused by this one setting (``allow_inf_nan=False``) in every float field,
including the items of tuples and lists and ``float | None`` fields.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

__all__ = ["ConfigModel", "Range", "Window", "Size3", "ordered", "positive_range", "SensorRange", "window", "PosFloat", "NonNegFloat"]


class ConfigModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


Range = tuple[float, float]
#: A time window ``[start, end]`` in simulated seconds from the run's start.
Window = tuple[float, float]

PosFloat = Field(gt=0.0)
NonNegFloat = Field(ge=0.0)
#: Three sizes (x, y, z), each > 0.
Size3 = tuple[Annotated[float, Field(gt=0.0)], Annotated[float, Field(gt=0.0)], Annotated[float, Field(gt=0.0)]]


def ordered(value: Range) -> Range:
    """A range whose lower bound is below its upper bound."""
    lo, hi = value
    if not lo < hi:
        raise ValueError("lower bound must be < upper bound")
    return value


def positive_range(value: Range) -> Range:
    """An ordered range of distances whose lower bound is > 0 (a sensor's range)."""
    ordered(value)
    if value[0] <= 0.0:
        raise ValueError("minimum range must be > 0")
    return value


#: A sensor's range of distances ``[min, max]`` in metres, checked by :func:`positive_range`.
SensorRange = Annotated[Range, AfterValidator(positive_range)]


def window(value: Window | None) -> Window | None:
    """A time window that starts at or after the run's start and does not end before it starts."""
    if value is None:
        return None
    start, end = value
    if start < 0.0:
        raise ValueError(f"window [{start:g}, {end:g}] starts before the run (start must be >= 0)")
    if end < start:
        raise ValueError(f"window [{start:g}, {end:g}] ends before it starts")
    return value
