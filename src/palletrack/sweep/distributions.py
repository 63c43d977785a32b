"""The distributions of a sweep spec (``uniform``, ``choice``, ``fixed``, ``window``): their
parsing with one ``key: reason`` problem each, their draws and their JSON form."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Uniform", "Choice", "Fixed", "TimeWindow", "Distribution", "DIST_KINDS", "parse_distribution",
           "possible_values", "distribution_json", "freeze", "plain", "is_number"]


@dataclass(frozen=True)
class Uniform:
    lo: float | tuple[float, ...]
    hi: float | tuple[float, ...]
    digits: int | None = None

    def draw(self, rng: np.random.Generator) -> Any:
        if isinstance(self.lo, tuple):
            return [self._round(float(rng.uniform(a, b))) for a, b in zip(self.lo, self.hi)]
        return self._round(float(rng.uniform(self.lo, self.hi)))

    def _round(self, v: float) -> float:
        return v if self.digits is None else round(v, self.digits)


@dataclass(frozen=True)
class Choice:
    values: tuple[Any, ...]
    weights: tuple[float, ...] | None = None

    def draw(self, rng: np.random.Generator) -> Any:
        p = None
        if self.weights is not None:
            w = np.asarray(self.weights, dtype=float)
            p = w / w.sum()
        return plain(self.values[int(rng.choice(len(self.values), p=p))])


@dataclass(frozen=True)
class Fixed:
    value: Any

    def draw(self, rng: np.random.Generator) -> Any:
        return plain(self.value)


@dataclass(frozen=True)
class TimeWindow:
    """``[start, start + length]`` with start and length uniform."""

    start: tuple[float, float]
    length: tuple[float, float]
    digits: int | None = None

    def draw(self, rng: np.random.Generator) -> Any:
        s = float(rng.uniform(*self.start))
        e = s + float(rng.uniform(*self.length))
        if self.digits is not None:
            s, e = round(s, self.digits), round(e, self.digits)
        return [s, e]


Distribution = Uniform | Choice | Fixed | TimeWindow


def is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class _FrozenMap(tuple):
    """A YAML mapping made hashable: its sorted (key, value) pairs."""


def plain(v: Any) -> Any:
    """A YAML value as plain Python (tuples from the spec back to lists, frozen mappings to dicts)."""
    if isinstance(v, _FrozenMap):
        return {k: plain(x) for k, x in v}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    return v


def freeze(v: Any) -> Any:
    """A YAML value made hashable and comparable (lists to tuples, nested)."""
    if isinstance(v, list):
        return tuple(freeze(x) for x in v)
    if isinstance(v, dict):
        return _FrozenMap(sorted((k, freeze(x)) for k, x in v.items()))
    return v


def _bounds(v: Any, where: str, problems: list[str]) -> tuple[Any, Any] | None:
    if not (isinstance(v, list) and len(v) == 2):
        problems.append(f"{where}: must be [lo, hi]")
        return None
    lo, hi = v
    if is_number(lo) and is_number(hi):
        if lo > hi:
            problems.append(f"{where}: lo {lo!r} > hi {hi!r}")
            return None
        return float(lo), float(hi)
    if (isinstance(lo, list) and isinstance(hi, list) and len(lo) == len(hi) and lo
            and all(is_number(x) for x in lo + hi)):
        if any(a > b for a, b in zip(lo, hi)):
            problems.append(f"{where}: lo {lo!r} > hi {hi!r} in some component")
            return None
        return tuple(float(x) for x in lo), tuple(float(x) for x in hi)
    problems.append(f"{where}: lo and hi must be finite numbers, or lists of them of one length")
    return None


DIST_KINDS = ("uniform", "choice", "fixed", "window")


def parse_distribution(raw: Any, where: str, problems: list[str], scalar_only: bool = False) -> Distribution | None:
    if not isinstance(raw, dict):
        problems.append(f"{where}: must be a distribution ({{uniform: [lo, hi]}}, {{choice: [...]}}, {{fixed: v}})")
        return None
    kinds = [k for k in DIST_KINDS if k in raw]
    if len(kinds) != 1:
        problems.append(f"{where}: needs exactly one of {', '.join(DIST_KINDS)}")
        return None
    kind = kinds[0]
    digits = raw.get("digits")
    if digits is not None and (isinstance(digits, bool) or not isinstance(digits, int) or not 0 <= digits <= 12):
        problems.append(f"{where}.digits: must be an integer 0..12")
        digits = None
    if scalar_only and kind in ("uniform", "window"):
        problems.append(f"{where}: must be a choice or fixed")
        return None
    if kind == "uniform":
        b = _bounds(raw["uniform"], f"{where}.uniform", problems)
        return None if b is None else Uniform(b[0], b[1], digits)
    if kind == "window":
        w = raw["window"]
        if not isinstance(w, dict) or set(w) != {"start", "length"}:
            problems.append(f"{where}.window: must be {{start: [lo, hi], length: [lo, hi]}}")
            return None
        s = _bounds(w["start"], f"{where}.window.start", problems)
        n = _bounds(w["length"], f"{where}.window.length", problems)
        if s is None or n is None:
            return None
        if isinstance(s[0], tuple) or isinstance(n[0], tuple):
            problems.append(f"{where}.window: start and length bounds must be numbers")
            return None
        return TimeWindow(s, n, digits)
    if kind == "choice":
        values = raw["choice"]
        if not isinstance(values, list) or not values:
            problems.append(f"{where}.choice: must be a non-empty list")
            return None
        weights = raw.get("weights")
        if weights is not None:
            if (not isinstance(weights, list) or len(weights) != len(values)
                    or not all(is_number(w) and w >= 0 for w in weights) or sum(weights) <= 0):
                problems.append(f"{where}.weights: must be {len(values)} numbers >= 0, not all zero")
                return None
            weights = tuple(float(w) for w in weights)
        return Choice(tuple(freeze(v) for v in values), weights)
    return Fixed(freeze(raw["fixed"]))


def possible_values(dist: Distribution) -> list[Any]:
    """The values a choice or fixed distribution can take (empty for ranges)."""
    if isinstance(dist, Choice):
        return [plain(v) for v in dist.values]
    if isinstance(dist, Fixed):
        return [plain(dist.value)]
    return []


def distribution_json(d: Distribution | None) -> dict:
    if isinstance(d, Uniform):
        return {"uniform": [plain(d.lo), plain(d.hi)], "digits": d.digits}
    if isinstance(d, TimeWindow):
        return {"window": {"start": list(d.start), "length": list(d.length)}, "digits": d.digits}
    if isinstance(d, Choice):
        return {"choice": plain(d.values), "weights": None if d.weights is None else list(d.weights)}
    if isinstance(d, Fixed):
        return {"fixed": plain(d.value)}
    return {}
