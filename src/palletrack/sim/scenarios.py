"""Named unloading scenarios: overrides on the config tree, a seed, the paper's controller.

Every scenario is a set of ``key.path -> value`` overrides on the config tree (surface,
load, suspension, noise, initial state under ``sim.initial``), so any of them can be
varied from the command line (``--set sim.floor.angle_deg=3``). Precedence, lowest first:
built-in defaults, a config file, the scenario's overrides, the user's overrides
(:func:`scenario_config`).

The registry is explicit (:func:`register`); tests run over :func:`scenario_names`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable, Literal, Mapping

from ..config import Config, ConfigError, apply_overrides, config_from_tree

__all__ = ["Scenario", "SCENARIOS", "register", "get_scenario", "scenario_names", "scenario_config"]


@dataclass(frozen=True)
class Scenario:
    """A named unloading situation.

    - ``overrides``: ``{"key.path": value}`` on the config tree; the initial state lives in
      ``sim.initial.*`` (pallet clearance above the surface, fork tilt, reach, chassis x);
    - ``seed``: default RNG seed (cabbage layout, sensor noise);
    - ``controller``: what the paper ran here: ``"proposed"`` or ``"none"`` (fork tilt not
      controlled);
    - ``max_duration_s``: episode time limit;
    - ``paper``: where it comes from (e.g. "Table I, case 1"), ``paper_outcome``: what the
      paper reports (for comparison only -- nothing here enforces it).
    """

    name: str
    description: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 0
    controller: Literal["proposed", "none"] = "proposed"
    max_duration_s: float = 90.0
    paper: str = ""
    paper_outcome: str = ""

    def initial_state(self, cfg: Config) -> dict[str, float]:
        """The initial state this scenario yields on ``cfg`` (``sim.initial.*`` as a dict)."""
        return scenario_config(cfg, self).sim.initial.model_dump()


SCENARIOS: dict[str, Scenario] = {}


def register(scenario: Scenario) -> Scenario:
    if scenario.name in SCENARIOS:
        raise ValueError(f"scenario {scenario.name!r} registered twice")
    if scenario.controller not in ("proposed", "none"):
        raise ValueError(f"scenario {scenario.name!r}: controller must be 'proposed' or 'none'")
    SCENARIOS[scenario.name] = scenario
    return scenario


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise KeyError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None


def scenario_names() -> list[str]:
    return list(SCENARIOS)


def scenario_config(
    base_cfg: Config,
    scenario: Scenario | str | None,
    extra_overrides: Iterable[str] | Mapping[str, Any] = (),
) -> Config:
    """``base_cfg`` with the scenario's overrides and then ``extra_overrides`` applied,
    validated like a config file (raises :class:`ConfigError` naming the keys)."""
    if isinstance(scenario, str):
        scenario = get_scenario(scenario)
    tree = base_cfg.model_dump(mode="json")
    if scenario is not None:
        try:
            tree = apply_overrides(tree, dict(scenario.overrides))
        except ConfigError as exc:
            raise ConfigError([f"scenario {scenario.name}: {p}" for p in exc.problems]) from None
    tree = apply_overrides(tree, extra_overrides)
    return config_from_tree(tree)


# --------------------------------------------------------------------------------------
# the paper's cases
# --------------------------------------------------------------------------------------
# The paper's tracking ran with point clouds at 5 Hz (simulation and real truck).
_PAPER_COMMON = {
    "camera.rate_hz": 5.0,
    # the initial state: pallet 0.15 m above the surface, fork level, reach out 0.1 m, chassis
    # where the surface layout expects it
    "sim.initial.pallet_clearance_m": 0.15,
    "sim.initial.tilt_deg": 0.0,
    "sim.initial.reach_m": 0.1,
    "sim.initial.chassis_x_m": 0.0,
}
_BED_UP_CARTON = {
    **_PAPER_COMMON,
    "sim.surface.kind": "bed",
    "sim.surface.direction": "up",
    "sim.bed.angle_with_loads_deg": 3.0,
    "sim.bed.angle_with_pallet_deg": 4.0,
    "sim.load.kind": "carton",
}
_DOWN_CAGE = {
    **_PAPER_COMMON,
    "sim.surface.kind": "floor",
    "sim.surface.direction": "down",
    "sim.floor.angle_deg": 2.0,
    "sim.load.kind": "cabbage_cage",
}
# The real truck's hydraulics are less precise than the simulated one's (the paper
# alternates tilt and height moves there): a coarser tilt deadband and slower valves.
_REAL_TRUCK = {**_PAPER_COMMON, "sim.surface.kind": "floor", "sim.tilt.deadband_deg": 0.1,
               "sim.tilt.time_constant_s": 0.5, "sim.lift.time_constant_s": 0.5}

register(Scenario(
    "paper-sim-1",
    "carton box (500 kg) onto a truck bed on its suspension that leans 3 deg 'up' under three loads "
    "and sinks to 4 deg under ours; proposed controller",
    _BED_UP_CARTON, seed=1, controller="proposed", paper="Table I, case 1",
    paper_outcome="completes without drag; fork tilt ends near -4 deg",
))
register(Scenario(
    "paper-sim-2",
    "as paper-sim-1 with the fork tilt not controlled",
    _BED_UP_CARTON, seed=2, controller="none", paper="Table I, case 2",
    paper_outcome="halts: the limit switch never turns off (fork wedged in the pallet)",
))
register(Scenario(
    "paper-sim-3",
    "cage of cabbages onto a fixed surface inclined 2 deg 'down' (falls away from the truck); proposed controller",
    _DOWN_CAGE, seed=3, controller="proposed", paper="Table I, case 3",
    paper_outcome="completes without drag; fork tilt ends near +2 deg",
))
register(Scenario(
    "paper-sim-4",
    "as paper-sim-3 with the fork tilt not controlled",
    _DOWN_CAGE, seed=4, controller="none", paper="Table I, case 4",
    paper_outcome="switch turns off while the cage still bears on the tips; the cage is dragged",
))
for case, (load, direction, angle) in enumerate(
    [("none", "up", 4.0), ("none", "down", 2.0), ("carton", "up", 4.0), ("carton", "down", 2.0)], start=1
):
    register(Scenario(
        f"paper-truck-{case}",
        f"real-truck condition {case}: {'empty' if load == 'none' else 'loaded (500 kg carton)'} pallet onto a "
        f"mock storage area inclined {angle:g} deg '{direction}'; proposed controller",
        {**_REAL_TRUCK, "sim.load.kind": load, "sim.surface.direction": direction, "sim.floor.angle_deg": angle},
        seed=10 + case, controller="proposed", paper=f"Table II, case {case}",
        paper_outcome="completes without drag; estimate converges below 0.25 deg",
    ))

# --- a few variants beyond the paper -------------------------------------------------------
register(Scenario(
    "flat-carton",
    "carton box onto a level floor (control case: nothing to align)",
    {**_PAPER_COMMON, "sim.surface.kind": "floor", "sim.floor.angle_deg": 0.0, "sim.load.kind": "carton"},
    seed=21,
))
register(Scenario(
    "up-5deg-carton",
    "carton box onto a floor inclined 5 deg 'up', close to the tilt range",
    {**_PAPER_COMMON, "sim.surface.kind": "floor", "sim.surface.direction": "up", "sim.floor.angle_deg": 5.0,
     "sim.load.kind": "carton"},
    seed=22,
))
register(Scenario(
    "bed-down-cage",
    "cage of cabbages onto a truck bed whose loads stand beyond its hinge, so it leans 'down' 2 deg and sinks "
    "to 3 deg under ours",
    {**_PAPER_COMMON, "sim.surface.kind": "bed", "sim.surface.direction": "down",
     "sim.bed.angle_with_loads_deg": 2.0, "sim.bed.angle_with_pallet_deg": 3.0, "sim.load.kind": "cabbage_cage"},
    seed=23,
))

# --- tall loads (issue 14): carton stacks of 1.2, 1.5 and 1.8 m -----------------------------
# The mast camera alone: by default it does not start on loads this tall (a lean would go
# unseen: tracker.load_check_required_above_m); with --config src/palletrack/configs/mast-guard.yaml
# the mast camera and a guard camera that can check the load (docs/tracker.md, "The load
# check") both feed the closed loop (sim.rig.RigFeed -> MultiSensorTracker).
for height in (1.2, 1.5, 1.8):
    register(Scenario(
        f"tall-carton-{height:g}",
        f"a {height:g} m carton stack (500 kg) onto a floor inclined 3 deg 'up'; mast camera; proposed controller",
        {**_PAPER_COMMON, "sim.surface.kind": "floor", "sim.surface.direction": "up", "sim.floor.angle_deg": 3.0,
         "sim.load.kind": "carton", "sim.load.carton.size_m": [1.0, 1.0, height]},
        seed=30 + int(10 * height),
    ))
# A 1.5 m carton that leans back 1 deg on its pallet while the fork lowers (2-4 s): the fit of
# pallet and load follows the load; the load check (a sensor that sees the deck beside the
# load, configs/mast-guard.yaml) stops tracking (docs/tracker.md, "The load check").
register(Scenario(
    "tall-carton-lean",
    "a 1.5 m carton stack (500 kg) that leans back 1 deg on its pallet while the fork lowers, onto a floor inclined "
    "3 deg 'up'; proposed controller",
    {**_PAPER_COMMON, "sim.surface.kind": "floor", "sim.surface.direction": "up", "sim.floor.angle_deg": 3.0,
     "sim.load.kind": "carton", "sim.load.carton.size_m": [1.0, 1.0, 1.5], "sim.load.carton.lean_deg": 1.0,
     "sim.load.carton.lean_start_s": 2.0, "sim.load.carton.lean_duration_s": 2.0},
    seed=47,
))
