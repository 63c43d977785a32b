"""palletrack.sweep's spec and draws: what a spec may say, the errors it gets, what a run
draws, the override values, the feasibility rule (no simulation)."""

import shlex
from pathlib import Path

import pytest
import yaml

from palletrack.config import load_config
from palletrack.sweep.errors import SpecError
from palletrack.sweep.feasibility import feasibility
from palletrack.sweep.sampling import WORKER_OVERRIDES, draw_run, format_value, rerun_command
from palletrack.sweep.spec import load_spec, parse_spec

from test_sweep import MINI, mini


@pytest.fixture(scope="module")
def default_spec():
    return load_spec()


# --- spec --------------------------------------------------------------------------------


def test_default_spec_covers_the_issue_factors(default_spec):
    keys = {p.key for p in default_spec.parameters}
    for key in ["sim.surface.kind", "sim.surface.direction", "sim.floor.angle_deg", "sim.bed.angle_with_loads_deg",
                "sim.bed.angle_with_pallet_deg", "sim.load.kind", "sim.load.carton.mass_kg",
                "sim.contact.tine_friction", "sim.contact.surface_friction", "sim.initial.pallet_clearance_m",
                "camera.rate_hz", "sim.camera.noise_sigma_m", "sim.sensors.tilt_noise_deg",
                "sim.sensors.odometry_noise_fraction"]:
        assert key in keys
    fault_keys = {p.key for f in default_spec.faults for p in f.parameters}
    for key in ["odometry_freeze_at_s", "odometry_scale", "limit_switch_stuck", "camera_dropout_s", "camera_freeze_s",
                "camera_latency_s", "state_dropout_s", "state_clock_offset_s", "tilt_sensor_bias_deg",
                "camera_pitch_error_deg", "camera_xyz_error_m", "mast_slope_error", "pallet_offset_m",
                "pallet_yaw_deg"]:
        assert f"sim.faults.{key}" in fault_keys
    assert {"proposed", "none"} <= set(default_spec.controller.values)
    assert default_spec.runs >= 500


@pytest.mark.parametrize(
    "change, message",
    [
        ({"parameters": {"sim.floor.angel_deg": {"uniform": [0, 1]}}}, "parameters.sim.floor.angel_deg: not a config key"),
        ({"parameters": {"sim.floor": {"fixed": 1}}}, "parameters.sim.floor: not a config key"),
        ({"faults": {"x": {"probability": 0.1, "set": {"sim.faults.nope": {"fixed": 1}}}}},
         "faults.x.set.sim.faults.nope: not a config key"),
        ({"parameters": {"sim.floor.angle_deg": {"uniform": [3, 1]}}}, "parameters.sim.floor.angle_deg.uniform: lo 3 > hi 1"),
        ({"parameters": {"sim.floor.angle_deg": {"uniform": [0, 1], "fixed": 2}}}, "needs exactly one of"),
        ({"parameters": {"sim.load.kind": {"choice": ["none", "carton"], "weights": [1]}}},
         "parameters.sim.load.kind.weights: must be 2 numbers"),
        ({"parameters": {"sim.floor.angle_deg": {"uniform": [0, 1], "when": {"sim.load.kind": "carton"}}}},
         "when: sim.load.kind is not an earlier parameter"),
        ({"parameters": {"camera.rate_hz": {"uniform": [5, 30], "snap": "physics_period", "digits": 1}}},
         "digits would undo the snap"),
        ({"parameters": {"sim.floor.angle_deg": {"uniform": [0, 1], "rounding": 2}}},
         "parameters.sim.floor.angle_deg.rounding: unknown option"),
        ({"controller": {"choice": ["proposed", "pid"]}}, "controller: 'pid' is not a controller kind"),
        ({"faults": {"a": {"probability": 0.7, "set": {"sim.faults.odometry_scale": {"fixed": 2.0}}},
                     "b": {"probability": 0.5, "set": {"sim.faults.tilt_sensor_bias_deg": {"fixed": 1.0}}}}},
         "faults: probabilities add up to 1.2 > 1"),
        ({"runs": 0}, "runs: must be an integer >= 1"),
        ({"sede": 1}, "sede: unknown key"),
    ],
)
def test_spec_errors_name_the_key(change, message):
    data = yaml.safe_load(MINI)
    data.update(change)
    with pytest.raises(SpecError) as err:
        parse_spec(yaml.safe_dump(data))
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_spec_hash_ignores_runs_but_not_seed_or_values():
    a = parse_spec(MINI)
    assert parse_spec(MINI.replace("runs: 6", "runs: 600")).hash == a.hash
    assert a.with_seed(4).hash != a.hash
    assert parse_spec(MINI.replace("[0.0, 6.0]", "[0.0, 5.0]")).hash != a.hash


# --- draws -------------------------------------------------------------------------------


def test_draws_depend_only_on_seed_and_index(cfg):
    spec = mini()
    forward = [draw_run(spec, cfg, i) for i in range(6)]
    backward = [draw_run(spec, cfg, i) for i in reversed(range(6))][::-1]
    assert [d.task for d in forward] == [d.task for d in backward]
    assert len({d.task.overrides for d in forward}) == 6  # not all the same draw
    assert draw_run(spec.with_seed(4), cfg, 2).task != forward[2].task
    # adding a parameter leaves what the others draw unchanged
    more = parse_spec(MINI.replace("parameters:\n", "parameters:\n  sim.contact.tine_friction: {uniform: [0.3, 0.5]}\n"))
    d0, d1 = forward[4], draw_run(more, cfg, 4)
    assert d1.values["sim.floor.angle_deg"] == d0.values["sim.floor.angle_deg"]
    assert d1.task.seed == d0.task.seed and d1.fault == d0.fault


def test_default_draws_are_valid_configs_with_rates_on_the_physics_step(cfg, default_spec):
    from palletrack.config import steps_per_period
    from palletrack.sim import scenario_config

    for i in range(40):
        d = draw_run(default_spec, cfg, i)
        c = scenario_config(cfg, d.task.scenario, d.task.overrides)  # what `simulate --set` would load
        steps_per_period(c.sim.physics_hz, c.camera.rate_hz, "camera.rate_hz")
        assert 5.0 <= c.camera.rate_hz <= 30.0
        assert c.tracker.num_threads == 1 and c.sim.tracker_latency_s is not None
        assert d.factors["camera_rate_hz"] == pytest.approx(c.camera.rate_hz, abs=1e-3)
        assert (d.fault == "none") == (c.sim.faults == cfg.sim.faults)


def test_invalid_draws_are_drawn_again_and_a_hopeless_spec_fails(cfg):
    # a bed must sink further under our pallet than under the others: half of these draws fail
    text = MINI.replace("  sim.floor.angle_deg", "  sim.surface.kind: {fixed: bed}\n"
                        "  sim.bed.angle_with_loads_deg: {uniform: [0.0, 4.0], digits: 2}\n"
                        "  sim.bed.angle_with_pallet_deg: {uniform: [0.0, 4.0], digits: 2}\n  sim.floor.angle_deg")
    draws = [draw_run(parse_spec(text), cfg, i) for i in range(8)]
    assert max(d.attempts for d in draws) > 1
    assert all(d.values["sim.bed.angle_with_pallet_deg"] > d.values["sim.bed.angle_with_loads_deg"] for d in draws)
    hopeless = MINI.replace("  sim.floor.angle_deg", "  sim.bed.angle_with_loads_deg: {fixed: 8.0}\n  sim.floor.angle_deg")
    with pytest.raises(SpecError, match="run 0: no draw the config accepts in 20 attempts; last: sim.bed"):
        draw_run(parse_spec(hopeless), cfg, 0)


@pytest.mark.parametrize("value", [1e-05, 0.1, 28.571428571428573, 3, "on", "off", "bed", None, True,
                                   [0.01, -0.02, 1e-07], [1.5, 3.0],
                                   [{"name": "guard", "mount": {"link": "o", "xyz_m": [0.45, -0.75, 1.9]}}]])
def test_override_values_survive_yaml(value):
    text = format_value(value)
    assert yaml.safe_load(text) == value


def test_the_tall_load_sweep_runs_the_mast_guard_presets_sensors(cfg):
    """configs/sweep-tall.yaml sets ``sensors:`` (a list of mappings, fixed): each run gets
    exactly the preset's sensors and load-check setting (the preset is their home; the spec
    must not drift)."""
    from importlib import resources

    configs = resources.files("palletrack") / "configs"
    preset = load_config(Path(str(configs / "mast-guard.yaml")))
    d = draw_run(load_spec(Path(str(configs / "sweep-tall.yaml"))), cfg, 0)
    (sensors,) = [o for o in d.task.overrides if o.startswith("sensors=")]
    (required,) = [o for o in d.task.overrides if o.startswith("tracker.load_check_required=")]
    drawn = load_config(overrides=[sensors, required])
    assert drawn.sensors == preset.sensors and [s.name for s in drawn.sensors] == ["mast", "guard"]
    assert drawn.tracker.load_check_required == preset.tracker.load_check_required is True


def test_rerun_command_is_what_simulate_parses(cfg):
    from palletrack.cli import build_parser

    d = draw_run(load_spec(), cfg, 11)
    t = d.task
    words = shlex.split(d.command)
    assert words[:2] == ["MUJOCO_GL=egl", "palletrack"]  # the pinned renderer needs EGL headless
    assert d.command == rerun_command(t.scenario, t.controller, t.seed, t.overrides, {"MUJOCO_GL": "egl"})
    args = build_parser().parse_args(words[2:])
    assert (args.command, args.scenario, args.controller, args.seed) == ("simulate", t.scenario, t.controller, t.seed)
    assert tuple(args.overrides) == t.overrides
    assert all(f"{k}={v}" in t.overrides for k, v in WORKER_OVERRIDES.items())


@pytest.mark.parametrize(
    "overrides, feasible, tilt",
    [
        (["sim.surface.kind=floor", "sim.floor.angle_deg=6.0", "sim.surface.direction=up"], True, -6.0),
        # beyond the range by less than the parallelism asked for (0.25 deg): the end stop will do
        (["sim.surface.kind=bed", "sim.bed.angle_with_loads_deg=5.5", "sim.bed.angle_with_pallet_deg=6.2",
          "sim.surface.direction=up"], True, -6.2),
        (["sim.surface.kind=floor", "sim.floor.angle_deg=3.0", "sim.surface.direction=down"], True, 3.0),
        (["sim.surface.kind=bed", "sim.bed.angle_with_loads_deg=5.5", "sim.bed.angle_with_pallet_deg=6.5",
          "sim.surface.direction=up"], False, -6.5),
        (["sim.surface.kind=floor", "sim.floor.angle_deg=5.0", "truck.tilt_range_deg=[-6, 4]",
          "sim.surface.direction=down"], False, 5.0),
    ],
)
def test_feasibility_rule(overrides, feasible, tilt):
    from palletrack.config import load_config

    f = feasibility(load_config(overrides=overrides))
    assert f.feasible is feasible and f.required_tilt_deg == pytest.approx(tilt)
    assert (f.reason is None) == feasible
    if not feasible:
        assert f"{tilt:+.2f} deg" in f.reason and "truck.tilt_range_deg" in f.reason


def test_a_fault_of_one_listed_sensor_is_a_spec_key_and_its_name_is_checked_when_drawn(cfg):
    head = MINI.split("parameters:")[0]
    ok = head + ("parameters:\n  sensors: {fixed: [{name: mast, kind: depth_camera, mount: {link: inr, xyz_m: [0.05, 0.0, 2.2]}}]}\n"
                 "faults:\n  mast_dropout:\n    probability: 1.0\n"
                 "    set: {sim.faults.sensors.mast.dropout_s: {window: {start: [1, 2], length: [0.5, 1]}}}\n")
    d = draw_run(parse_spec(ok), cfg, 0)
    assert d.fault == "mast_dropout" and 1.0 <= d.values["sim.faults.sensors.mast.dropout_s"][0] <= 2.0
    with pytest.raises(SpecError, match=r"sim.faults.sensors.mast.blink_s: not a config key"):
        parse_spec(ok.replace("mast.dropout_s", "mast.blink_s"))
    with pytest.raises(SpecError, match="sim.faults.sensors.side: no such sensor"):
        draw_run(parse_spec(ok.replace("sensors.mast.dropout_s", "sensors.side.dropout_s")), cfg, 0)
