"""The sweep spec: what to vary, how, and how often each fault appears.

A spec is a YAML file (the default is ``palletrack/configs/sweep.yaml``)::

    version: 1
    seed: 0                     # the sweep's seed: run i's draw depends on (seed, i) only
    runs: 500                   # how many runs (``--n`` overrides)
    run_time_limit_s: 900       # wall clock per run; beyond it the run is killed -> outcome "error"
    scenario: {fixed: flat-carton}          # the base scenario (its overrides come first)
    controller: {choice: [proposed, none], weights: [3, 1]}
    parameters:                 # config key -> distribution, drawn in this order
      sim.surface.kind: {choice: [floor, bed]}
      sim.floor.angle_deg: {uniform: [0, 6], digits: 2, when: {sim.surface.kind: floor}}
      sim.bed.angle_with_pallet_deg: {uniform: [0.3, 1.5], plus: sim.bed.angle_with_loads_deg}
      camera.rate_hz: {uniform: [5, 30], snap: physics_period}
      ...
    faults:                     # at most one per run; probability = share of runs with it
      odometry_freeze:
        probability: 0.03
        set: {sim.faults.odometry_freeze_at_s: {uniform: [0, 20]}}

Distributions: ``uniform: [lo, hi]`` (lo and hi may be equal-length lists: drawn per
component), ``choice: [...]`` with optional ``weights``, ``fixed: value``, and
``window: {start: [lo, hi], length: [lo, hi]}`` for ``[start, end]`` time windows.
Options of a parameter: ``digits`` (round uniform draws to this many decimals, so that the
re-run command is readable), ``when: {earlier.key: value or [values]}`` (draw only when an
earlier parameter, or ``controller``, drew one of these values), ``plus: earlier.key`` (add
that parameter's value), ``snap: physics_period`` (a rate is moved to the nearest one whose
period is a whole number of physics steps, ``sim.physics_hz / round(sim.physics_hz / rate)``).

Every key must be a key of the config tree (``palletrack config`` prints them): a key that
is not is an error naming it, before anything is drawn.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from .errors import SpecError

__all__ = [
    "Uniform",
    "Choice",
    "Fixed",
    "TimeWindow",
    "Distribution",
    "Parameter",
    "Fault",
    "SweepSpec",
    "parse_spec",
    "load_spec",
    "default_spec_path",
    "config_keys",
    "WORKER_OVERRIDES",
    "possible_values",
    "describe_parameter",
    "freeze",
]

SPEC_VERSION = 1

#: Appended to every run unless the spec sets the key itself, and part of the run's
#: overrides, so the re-run command reproduces the run exactly (and of the spec's hash):
#: - one tracker thread and one ray-casting thread per worker (the workers fill the cores);
#: - the OpenGL depth renderer, pinned: with ``auto`` the camera falls back to ray casting
#:   where no GL context can be made (a cluster node without EGL, a process that imported
#:   mujoco before ``MUJOCO_GL=egl`` was set), and the two images differ enough to change an
#:   estimate's last digits; ray casting also costs about 7x the CPU time (the camera is
#:   most of a run's cost). Pinned, a node without GL fails loudly (error rows, and ten in a
#:   row stop the sweep); a spec for such nodes sets ``sim.camera.backend: {fixed: raycast}``.
WORKER_OVERRIDES: Mapping[str, Any] = {
    "tracker.num_threads": 1,
    "sim.camera.raycast_threads": 1,
    "sim.camera.backend": "renderer",
}
SNAP_MODES = ("physics_period",)
_TOP_KEYS = {"version", "seed", "runs", "run_time_limit_s", "scenario", "controller", "parameters", "faults"}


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
        return _plain(self.values[int(rng.choice(len(self.values), p=p))])


@dataclass(frozen=True)
class Fixed:
    value: Any

    def draw(self, rng: np.random.Generator) -> Any:
        return _plain(self.value)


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


@dataclass(frozen=True)
class Parameter:
    key: str
    dist: Distribution
    when: Mapping[str, tuple[Any, ...]] = field(default_factory=dict)
    plus: str | None = None
    snap: str | None = None


@dataclass(frozen=True)
class Fault:
    name: str
    probability: float
    parameters: tuple[Parameter, ...]


@dataclass(frozen=True)
class SweepSpec:
    seed: int
    runs: int
    run_time_limit_s: float
    scenario: Distribution
    controller: Distribution
    parameters: tuple[Parameter, ...]
    faults: tuple[Fault, ...]
    source: str = "<string>"  # where it was read from (not part of the hash)
    text: str = field(default="", compare=False, repr=False)  # the YAML as given
    normalized: Mapping[str, Any] = field(default_factory=dict, compare=False)

    @property
    def hash(self) -> str:
        """Hash of everything that decides the runs (all but ``runs`` and ``source``): a
        resumed sweep must have the same one."""
        return spec_hash(self.normalized, self.seed)

    def with_seed(self, seed: int) -> "SweepSpec":
        from dataclasses import replace

        return replace(self, seed=int(seed))


def spec_hash(normalized: Mapping[str, Any], seed: int) -> str:
    body = {k: v for k, v in normalized.items() if k not in ("runs", "seed")}
    body["seed"] = int(seed)
    body["worker_overrides"] = dict(WORKER_OVERRIDES)
    text = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def default_spec_path() -> Path:
    return Path(str(resources.files("palletrack") / "configs" / "sweep.yaml"))


def load_spec(path: str | Path | None = None) -> SweepSpec:
    """Read and validate a spec file (None: the built-in default)."""
    path = Path(path) if path is not None else default_spec_path()
    try:
        text = path.read_text()
    except OSError as exc:
        raise SpecError([f"{path}: cannot read sweep spec: {exc.strerror or exc}"]) from None
    return parse_spec(text, source=str(path))


def config_keys() -> frozenset[str]:
    """Every leaf key path of the config tree (``sim.floor.angle_deg``, ...)."""
    from ..config import load_config

    out: set[str] = set()

    def walk(node: Mapping[str, Any], prefix: str) -> None:
        for k, v in node.items():
            path = f"{prefix}{k}"
            if isinstance(v, Mapping):
                walk(v, path + ".")
            else:
                out.add(path)

    walk(load_config().model_dump(mode="json"), "")
    return frozenset(out)


def parse_spec(text: str, source: str = "<string>") -> SweepSpec:
    """Parse and validate a spec; raises :class:`SpecError` listing every problem."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SpecError([f"{source}: not valid YAML: {exc}"]) from None
    if not isinstance(data, dict):
        raise SpecError([f"{source}: top level must be a mapping"])
    problems: list[str] = []
    for k in data:
        if k not in _TOP_KEYS:
            problems.append(f"{k}: unknown key (expected one of {', '.join(sorted(_TOP_KEYS))})")
    if data.get("version", SPEC_VERSION) != SPEC_VERSION:
        problems.append(f"version: {data.get('version')!r} is not supported (expected {SPEC_VERSION})")
    seed = _int(data.get("seed", 0), "seed", problems, lo=0)
    runs = _int(data.get("runs", 100), "runs", problems, lo=1)
    limit = data.get("run_time_limit_s", 900.0)
    if not _is_number(limit) or not limit > 0:
        problems.append(f"run_time_limit_s: must be a number of seconds > 0, not {limit!r}")
        limit = 1.0
    scenario = _dist(data.get("scenario", {"fixed": "flat-carton"}), "scenario", problems, scalar_only=True)
    controller = _dist(data.get("controller", {"fixed": "proposed"}), "controller", problems, scalar_only=True)
    if controller is not None:
        for v in possible_values(controller):
            if v not in ("proposed", "none"):
                problems.append(f"controller: {v!r} is not a controller kind (proposed | none)")

    keys = config_keys()
    seen: dict[str, Parameter] = {}
    raw_params = data.get("parameters") or {}
    params: list[Parameter] = []
    if not isinstance(raw_params, dict):
        problems.append("parameters: must be a mapping of config keys to distributions")
        raw_params = {}
    for key, raw in raw_params.items():
        p = _parameter(str(key), raw, f"parameters.{key}", keys, seen, problems)
        if p is not None:
            params.append(p)
            seen[p.key] = p

    faults: list[Fault] = []
    raw_faults = data.get("faults") or {}
    if not isinstance(raw_faults, dict):
        problems.append("faults: must be a mapping of fault names to {probability, set}")
        raw_faults = {}
    total = 0.0
    for name, raw in raw_faults.items():
        where = f"faults.{name}"
        if not isinstance(raw, dict) or set(raw) - {"probability", "set"}:
            problems.append(f"{where}: must be a mapping with keys probability and set")
            continue
        prob = raw.get("probability")
        if not _is_number(prob) or not 0.0 <= prob <= 1.0:
            problems.append(f"{where}.probability: must be a number in [0, 1], not {prob!r}")
            continue
        total += prob
        sets = raw.get("set") or {}
        if not isinstance(sets, dict) or not sets:
            problems.append(f"{where}.set: must map at least one config key to a distribution")
            continue
        fparams = []
        for key, rawp in sets.items():
            if str(key) in seen:
                problems.append(f"{where}.set.{key}: already a parameter (a fault must not redraw it)")
                continue
            p = _parameter(str(key), rawp, f"{where}.set.{key}", keys, {**seen, **{q.key: q for q in fparams}},
                           problems)
            if p is not None:
                fparams.append(p)
        faults.append(Fault(str(name), float(prob), tuple(fparams)))
    if total > 1.0 + 1e-12:
        problems.append(f"faults: probabilities add up to {total:g} > 1 (a run has at most one fault)")
    if problems:
        raise SpecError(problems)

    normalized = {
        "version": SPEC_VERSION,
        "seed": seed,
        "runs": runs,
        "run_time_limit_s": float(limit),
        "scenario": _dist_json(scenario),
        "controller": _dist_json(controller),
        "parameters": [_param_json(p) for p in params],
        "faults": [{"name": f.name, "probability": f.probability, "set": [_param_json(p) for p in f.parameters]}
                   for f in faults],
    }
    return SweepSpec(
        seed, runs, float(limit), scenario, controller, tuple(params), tuple(faults), source, text, normalized
    )


# --- parsing helpers ---------------------------------------------------------------------


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _int(v: Any, where: str, problems: list[str], lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        problems.append(f"{where}: must be an integer >= {lo}, not {v!r}")
        return lo
    return v


def _plain(v: Any) -> Any:
    """A YAML value as plain Python (tuples from the spec back to lists)."""
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def freeze(v: Any) -> Any:
    """A YAML value made hashable and comparable (lists to tuples, nested)."""
    if isinstance(v, list):
        return tuple(freeze(x) for x in v)
    return v


def _bounds(v: Any, where: str, problems: list[str]) -> tuple[Any, Any] | None:
    if not (isinstance(v, list) and len(v) == 2):
        problems.append(f"{where}: must be [lo, hi]")
        return None
    lo, hi = v
    if _is_number(lo) and _is_number(hi):
        if lo > hi:
            problems.append(f"{where}: lo {lo!r} > hi {hi!r}")
            return None
        return float(lo), float(hi)
    if (isinstance(lo, list) and isinstance(hi, list) and len(lo) == len(hi) and lo
            and all(_is_number(x) for x in lo + hi)):
        if any(a > b for a, b in zip(lo, hi)):
            problems.append(f"{where}: lo {lo!r} > hi {hi!r} in some component")
            return None
        return tuple(float(x) for x in lo), tuple(float(x) for x in hi)
    problems.append(f"{where}: lo and hi must be finite numbers, or lists of them of one length")
    return None


_DIST_KINDS = ("uniform", "choice", "fixed", "window")


def _dist(raw: Any, where: str, problems: list[str], scalar_only: bool = False) -> Distribution | None:
    if not isinstance(raw, dict):
        problems.append(f"{where}: must be a distribution ({{uniform: [lo, hi]}}, {{choice: [...]}}, {{fixed: v}})")
        return None
    kinds = [k for k in _DIST_KINDS if k in raw]
    if len(kinds) != 1:
        problems.append(f"{where}: needs exactly one of {', '.join(_DIST_KINDS)}")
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
                    or not all(_is_number(w) and w >= 0 for w in weights) or sum(weights) <= 0):
                problems.append(f"{where}.weights: must be {len(values)} numbers >= 0, not all zero")
                return None
            weights = tuple(float(w) for w in weights)
        return Choice(tuple(freeze(v) for v in values), weights)
    return Fixed(freeze(raw["fixed"]))


def possible_values(dist: Distribution) -> list[Any]:
    """The values a choice or fixed distribution can take (empty for ranges)."""
    if isinstance(dist, Choice):
        return [_plain(v) for v in dist.values]
    if isinstance(dist, Fixed):
        return [_plain(dist.value)]
    return []


_PARAM_OPTIONS = {"when", "plus", "snap", "digits", "weights", *_DIST_KINDS}


def _parameter(
    key: str, raw: Any, where: str, keys: frozenset[str], earlier: Mapping[str, Parameter], problems: list[str]
) -> Parameter | None:
    n0 = len(problems)
    if key not in keys:
        problems.append(f"{where}: not a config key (see `palletrack config`)")
        return None
    if isinstance(raw, dict):
        for opt in raw:
            if opt not in _PARAM_OPTIONS:
                problems.append(f"{where}.{opt}: unknown option (expected {', '.join(sorted(_PARAM_OPTIONS))})")
    dist = _dist(raw, where, problems)
    if dist is None:
        return None
    raw = dict(raw)
    when: dict[str, tuple[Any, ...]] = {}
    for k, v in (raw.get("when") or {}).items():
        if k != "controller" and k not in earlier:
            problems.append(f"{where}.when: {k} is not an earlier parameter (or controller)")
        when[str(k)] = tuple(freeze(x) for x in v) if isinstance(v, list) else (freeze(v),)
    plus = raw.get("plus")
    if plus is not None:
        if plus not in earlier:
            problems.append(f"{where}.plus: {plus} is not an earlier parameter")
        if not isinstance(dist, Uniform) or isinstance(dist.lo, tuple):
            problems.append(f"{where}.plus: only with a scalar uniform")
    snap = raw.get("snap")
    if snap is not None:
        if snap not in SNAP_MODES:
            problems.append(f"{where}.snap: {snap!r} unknown (expected {', '.join(SNAP_MODES)})")
        if not isinstance(dist, (Uniform, Choice, Fixed)) or isinstance(getattr(dist, "lo", 0.0), tuple):
            problems.append(f"{where}.snap: only with a scalar distribution")
        if getattr(dist, "digits", None) is not None:
            problems.append(f"{where}.snap: digits would undo the snap; leave digits out")
    if len(problems) > n0:
        return None
    return Parameter(key, dist, when, plus, snap)


def _dist_json(d: Distribution | None) -> dict:
    if isinstance(d, Uniform):
        return {"uniform": [_plain(d.lo), _plain(d.hi)], "digits": d.digits}
    if isinstance(d, TimeWindow):
        return {"window": {"start": list(d.start), "length": list(d.length)}, "digits": d.digits}
    if isinstance(d, Choice):
        return {"choice": _plain(d.values), "weights": None if d.weights is None else list(d.weights)}
    if isinstance(d, Fixed):
        return {"fixed": _plain(d.value)}
    return {}


def _param_json(p: Parameter) -> dict:
    return {"key": p.key, **_dist_json(p.dist), "when": {k: _plain(v) for k, v in p.when.items()},
            "plus": p.plus, "snap": p.snap}


def describe_parameter(p: Mapping[str, Any]) -> str:
    """Short text of a normalized parameter (``SweepSpec.normalized``) for the report."""
    if "uniform" in p:
        text = f"uniform {p['uniform'][0]}..{p['uniform'][1]}"
    elif "window" in p:
        w = p["window"]
        text = f"window start {w['start'][0]:g}..{w['start'][1]:g} s, length {w['length'][0]:g}..{w['length'][1]:g} s"
    elif "choice" in p:
        text = f"choice {p['choice']}" + ("" if p.get("weights") is None else f" weights {p['weights']}")
    else:
        text = f"fixed {p['fixed']}"
    if p.get("plus"):
        text += f" + {p['plus']}"
    if p.get("snap"):
        text += ", period snapped to whole physics steps"
    if p.get("when"):
        text += ", when " + ", ".join(f"{k} in {v}" for k, v in p["when"].items())
    return text
