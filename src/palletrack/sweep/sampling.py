"""Drawing the runs of a sweep: run i = base scenario + ``--set`` overrides + seed.

Reproducibility: every value of run ``i`` comes from its own generator,
``default_rng([sweep seed, i, attempt, id(name)])`` with ``id`` a stable hash of the
parameter's key. So run i's draw depends only on (sweep seed, i) — not on how many runs
there are, on which ran before, or on the order the workers finish — and adding a
parameter to a spec leaves the values the other parameters draw unchanged.

Every draw is validated with the config loader (the scenario's overrides, then the run's,
exactly as ``palletrack simulate`` applies them). A draw the config refuses (a cross-field
check, a rate whose period is not a whole number of physics steps) is drawn again with
``attempt + 1``, at most :data:`MAX_ATTEMPTS` times; the row records ``attempts``.
"""

from __future__ import annotations

import hashlib
import json
import shlex
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import numpy as np
import yaml

from .errors import SpecError
from .feasibility import Feasibility, feasibility, surface_angle_deg
from .spec import WORKER_OVERRIDES, Parameter, SweepSpec, freeze

__all__ = [
    "MAX_ATTEMPTS",
    "WORKER_OVERRIDES",
    "RENDER_ENV",
    "RunTask",
    "DrawnRun",
    "draw_run",
    "draw_runs",
    "format_value",
    "rerun_command",
    "run_factors",
]

MAX_ATTEMPTS = 20

#: The environment the renderer needs (set by the backends, and in front of the re-run command).
RENDER_ENV: Mapping[str, str] = {"MUJOCO_GL": "egl"}


@dataclass(frozen=True)
class RunTask:
    """What a worker needs to run one simulation (small and picklable)."""

    index: int
    scenario: str
    controller: str
    seed: int
    overrides: tuple[str, ...]


@dataclass(frozen=True)
class DrawnRun:
    task: RunTask
    values: dict[str, Any]  # drawn value per spec key (keys not drawn in this run are absent)
    fault: str  # "none" or the fault's name
    attempts: int
    factors: dict[str, Any]  # what the report groups by, read from the run's effective config
    feasibility: Feasibility
    command: str  # the shell command that re-runs it alone


_ABSENT = object()


def _name_id(name: str) -> int:
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little")


def _rng(seed: int, index: int, attempt: int, name: str) -> np.random.Generator:
    return np.random.default_rng([seed, index, attempt, _name_id(name)])


def _draw_params(
    params: Iterable[Parameter], values: dict[str, Any], ctx: dict[str, Any], key_rng, prefix: str
) -> None:
    for p in params:
        if any(freeze({**ctx, **values}.get(k, _ABSENT)) not in allowed for k, allowed in p.when.items()):
            continue
        v = p.dist.draw(key_rng(prefix + p.key))
        if p.plus is not None:
            if p.plus not in values:
                raise SpecError([f"{prefix}{p.key}.plus: {p.plus} was not drawn in this run (check its when)"])
            v = v + values[p.plus]
            if p.dist.digits is not None:
                v = round(v, p.dist.digits)
        values[p.key] = v



def _snap_rates(spec: SweepSpec, values: dict[str, Any], tree: Mapping[str, Any]) -> None:
    physics_hz = float(tree["sim"]["physics_hz"])
    for p in [*spec.parameters, *(q for f in spec.faults for q in f.parameters)]:
        if p.snap == "physics_period" and p.key in values:
            steps = max(1, round(physics_hz / float(values[p.key])))
            values[p.key] = physics_hz / steps


def format_value(v: Any) -> str:
    """A value as the YAML text of a ``--set key=value`` that parses back to exactly it."""
    if isinstance(v, bool) or v is None:
        text = json.dumps(v)
    elif isinstance(v, float):
        text = repr(v)
        if "e" in text and "." not in text:  # PyYAML reads 1e-05 as a string, 1.0e-05 as a float
            text = text.replace("e", ".0e")
    elif isinstance(v, int):
        text = str(v)
    elif isinstance(v, str):
        text = v if _yaml_reads(v) == v else json.dumps(v)
    elif isinstance(v, (list, tuple)):
        text = "[" + ", ".join(format_value(x) for x in v) + "]"
    elif isinstance(v, dict) and all(isinstance(k, str) and _yaml_reads(k) == k for k in v):
        text = "{" + ", ".join(f"{k}: {format_value(x)}" for k, x in v.items()) + "}"  # e.g. a sensor of sensors:
    else:
        raise TypeError(f"cannot write {type(v).__name__} {v!r} as an override value")
    back = _yaml_reads(text)
    if freeze(back) != freeze(v if not isinstance(v, tuple) else list(v)):
        raise ValueError(f"override value {v!r} does not survive YAML as {text!r} (read back {back!r})")
    return text


_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml: the same resolver, 10x faster


def _yaml_reads(text: str) -> Any:
    try:
        return yaml.load(text, Loader=_LOADER)
    except yaml.YAMLError:
        return _ABSENT


def rerun_command(
    scenario: str, controller: str, seed: int, overrides: Iterable[str], env: Mapping[str, str] | None = None
) -> str:
    """The ``palletrack simulate`` command that runs this one run alone (``env``: variables
    set in front of it, ``MUJOCO_GL=egl`` for the renderer)."""
    parts = [f"{k}={v}" for k, v in (env or {}).items()]
    parts += ["palletrack", "simulate", scenario, "--controller", controller, "--seed", str(seed)]
    for o in overrides:
        parts += ["--set", o]
    return " ".join(shlex.quote(p) for p in parts)


def run_factors(cfg, controller: str, fault: str) -> dict[str, Any]:
    """The factors the report groups by, from a run's effective config.

    ``slope_deg`` is the surface's inclination with a sign: + rises away from the truck
    ("up", needs negative tilt), - falls away ("down").
    """
    s = cfg.sim
    angle = surface_angle_deg(cfg)
    load = s.load.kind
    if load == "carton":
        mass = s.load.carton.mass_kg
    elif load == "cabbage_cage":
        mass = s.load.cage.mass_kg + s.load.cage.cabbages * s.load.cage.cabbage_mass_kg
    else:
        mass = 0.0
    return {
        "controller": controller,
        # the proposed controller's mode (paper | fast); None for the baseline
        "controller_mode": cfg.controller.mode if controller == "proposed" else None,
        "fault": fault,
        "surface_kind": s.surface.kind,
        "surface_direction": s.surface.direction,
        "surface_angle_deg": round(angle, 4),
        "slope_deg": round(angle if s.surface.direction == "up" else -angle, 4),
        "load_kind": load,
        "load_mass_kg": round(float(mass), 2),
        "camera_rate_hz": round(float(cfg.camera.rate_hz), 4),
        "tine_friction": s.contact.tine_friction,
        "surface_friction": s.contact.surface_friction,
        "pallet_clearance_m": s.initial.pallet_clearance_m,
        "depth_noise_sigma_m": s.camera.noise_sigma_m,
        "tracker_latency_s": s.tracker_latency_s,
        "tilt_range_deg": list(cfg.truck.tilt_range_deg),
    }


def draw_run(spec: SweepSpec, base_cfg, index: int) -> DrawnRun:
    """Draw run ``index`` and validate it; raises :class:`SpecError` if no valid draw is found."""
    from ..config import ConfigError, apply_overrides
    from ..sim.scenarios import SCENARIOS, scenario_config

    last_problems: list[str] = []
    for attempt in range(MAX_ATTEMPTS):
        def key_rng(name: str, _a=attempt) -> np.random.Generator:
            return _rng(spec.seed, index, _a, name)

        scenario = spec.scenario.draw(key_rng("scenario"))
        if scenario not in SCENARIOS:
            raise SpecError([f"scenario: unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}"])
        controller = spec.controller.draw(key_rng("controller"))
        seed = int(key_rng("seed").integers(0, 1_000_000))
        values: dict[str, Any] = {}
        ctx = {"controller": controller}
        _draw_params(spec.parameters, values, ctx, key_rng, "")
        fault = "none"
        u = float(key_rng("fault").random())
        acc = 0.0
        for f in spec.faults:
            acc += f.probability
            if u < acc:
                fault = f.name
                _draw_params(f.parameters, values, ctx, key_rng, f"faults.{f.name}.")
                break
        for key, v in WORKER_OVERRIDES.items():
            values.setdefault(key, v)
        tree = apply_overrides(base_cfg.model_dump(mode="json"), dict(SCENARIOS[scenario].overrides))
        tree = apply_overrides(tree, values)
        _snap_rates(spec, values, tree)
        overrides = tuple(f"{k}={format_value(v)}" for k, v in values.items())
        try:
            cfg = scenario_config(base_cfg, scenario, overrides)
        except ConfigError as exc:
            last_problems = exc.problems
            continue
        task = RunTask(index, scenario, controller, seed, overrides)
        env = RENDER_ENV if cfg.sim.camera.backend != "raycast" else None
        command = rerun_command(scenario, controller, seed, overrides, env)
        return DrawnRun(task, values, fault, attempt + 1, run_factors(cfg, controller, fault), feasibility(cfg), command)
    raise SpecError(
        [f"run {index}: no draw the config accepts in {MAX_ATTEMPTS} attempts; last: {'; '.join(last_problems)}"]
    )


def draw_runs(spec: SweepSpec, base_cfg, indices: Iterable[int]) -> list[DrawnRun]:
    return [draw_run(spec, base_cfg, i) for i in indices]
