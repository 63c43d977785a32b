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
is not is an error naming it, before anything is drawn. A fault of one of ``sensors:``,
``sim.faults.sensors.<name>.dropout_s`` (``freeze_s``, ``xyz_error_m``, ``rpy_error_deg``),
is a key too; the config loader checks the name when the run is drawn.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import yaml

from .distributions import (
    DIST_KINDS,
    Choice,
    Distribution,
    Fixed,
    TimeWindow,
    Uniform,
    distribution_json,
    freeze,
    is_number,
    parse_distribution,
    plain,
    possible_values,
)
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
#: A fault of one sensor of ``sensors:`` (``sim.faults.sensors.<name>.<field>``): keys the
#: default tree cannot list (it has no sensors); the draw's validation checks the name.
_SENSOR_FAULT_KEY = re.compile(r"^sim\.faults\.sensors\.[A-Za-z][A-Za-z0-9_]*\.(dropout_s|freeze_s|xyz_error_m|rpy_error_deg)$")
_TOP_KEYS = {"version", "seed", "runs", "run_time_limit_s", "scenario", "controller", "parameters", "faults"}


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
    if not is_number(limit) or not limit > 0:
        problems.append(f"run_time_limit_s: must be a number of seconds > 0, not {limit!r}")
        limit = 1.0
    scenario = parse_distribution(data.get("scenario", {"fixed": "flat-carton"}), "scenario", problems, scalar_only=True)
    controller = parse_distribution(data.get("controller", {"fixed": "proposed"}), "controller", problems, scalar_only=True)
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
        if not is_number(prob) or not 0.0 <= prob <= 1.0:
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
        "scenario": distribution_json(scenario),
        "controller": distribution_json(controller),
        "parameters": [_param_json(p) for p in params],
        "faults": [{"name": f.name, "probability": f.probability, "set": [_param_json(p) for p in f.parameters]}
                   for f in faults],
    }
    return SweepSpec(
        seed, runs, float(limit), scenario, controller, tuple(params), tuple(faults), source, text, normalized
    )


# --- parsing helpers ---------------------------------------------------------------------


def _int(v: Any, where: str, problems: list[str], lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        problems.append(f"{where}: must be an integer >= {lo}, not {v!r}")
        return lo
    return v


_PARAM_OPTIONS = {"when", "plus", "snap", "digits", "weights", *DIST_KINDS}


def _parameter(
    key: str, raw: Any, where: str, keys: frozenset[str], earlier: Mapping[str, Parameter], problems: list[str]
) -> Parameter | None:
    n0 = len(problems)
    if key not in keys and not _SENSOR_FAULT_KEY.match(key):
        problems.append(f"{where}: not a config key (see `palletrack config`)")
        return None
    if isinstance(raw, dict):
        for opt in raw:
            if opt not in _PARAM_OPTIONS:
                problems.append(f"{where}.{opt}: unknown option (expected {', '.join(sorted(_PARAM_OPTIONS))})")
    dist = parse_distribution(raw, where, problems)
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


def _param_json(p: Parameter) -> dict:
    return {"key": p.key, **distribution_json(p.dist), "when": {k: plain(v) for k, v in p.when.items()},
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
