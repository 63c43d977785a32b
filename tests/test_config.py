import math

import pytest

from palletrack.config import ConfigError, config_to_yaml, load_config


def test_defaults_are_reach_truck_kinect_jis_t11():
    cfg = load_config()
    assert (cfg.camera.width_px, cfg.camera.height_px) == (640, 576)
    assert (cfg.camera.hfov_deg, cfg.camera.vfov_deg) == (75.0, 65.0)
    assert tuple(cfg.camera.depth_range_m) == (0.5, 3.86)
    assert (cfg.pallet.length_m, cfg.pallet.width_m, cfg.pallet.height_m) == (1.1, 1.1, 0.144)
    assert cfg.pallet.fork_opening_m == 0.1
    assert cfg.truck.tines.length_m == pytest.approx(1.07)
    assert cfg.truck.tines.thickness_m == pytest.approx(0.045)
    assert cfg.tracker.num_points == 7000
    # degrees at the edge, radians inside
    assert cfg.truck.tilt_range[0] == pytest.approx(math.radians(cfg.truck.tilt_range_deg[0]))
    assert cfg.controller.tilt_threshold == pytest.approx(math.radians(0.25))


@pytest.mark.parametrize(
    "override, expected",
    [
        ("truck.tilt_range_deg=[5, -5]", "truck.tilt_range_deg: lower bound must be < upper bound"),
        ("truck.bogus=1", "truck.bogus: unknown key"),
        ("camera.rate_hz=60", "camera.rate_hz:"),
        ("camera.width_px=-3", "camera.width_px:"),
        ("pallet.height_m=0.2", "pallet.height_m:"),
        ("tracker.min_points=8000", "tracker.min_points:"),
        ("truck.mast.slopes=[0.0, 1.5]", "truck.mast.slopes:"),
        ("truck.tines.thickness_m=0.12", "truck.tines.thickness_m: tines must be thinner"),
        ("controller.tilt_threshold_deg=.nan", "controller.tilt_threshold_deg:"),
    ],
)
def test_errors_name_their_key(override, expected):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert expected in str(err.value)
    assert "Traceback" not in str(err.value)


def test_several_errors_reported_at_once():
    with pytest.raises(ConfigError) as err:
        load_config(overrides={"truck.bogus": 1, "camera.hfov_deg": 0})
    assert len(err.value.problems) == 2


def test_file_layers_on_defaults(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("controller:\n  tilt_threshold_deg: 0.4\n")
    cfg = load_config(f)
    assert cfg.controller.tilt_threshold_deg == 0.4
    assert cfg.camera.width_px == 640  # untouched defaults remain
    cfg2 = load_config(f, ["controller.tilt_threshold_deg=0.3"])
    assert cfg2.controller.tilt_threshold_deg == 0.3  # overrides win over the file


def test_round_trip_through_yaml(tmp_path):
    cfg = load_config(overrides=["pallet.mass_kg=30"])
    f = tmp_path / "effective.yaml"
    f.write_text(config_to_yaml(cfg))
    assert load_config(f) == cfg


@pytest.mark.parametrize(
    "text, expected",
    [("truck: [1, 2\n", "not valid YAML"), ("- a\n- b\n", "top level must be a mapping")],
)
def test_bad_files(tmp_path, text, expected):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=expected):
        load_config(f)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml")


def test_malformed_override():
    with pytest.raises(ConfigError, match="key.path=value"):
        load_config(overrides=["truck.tilt_range_deg"])
    with pytest.raises(ConfigError, match="truck.heel_x_m: is a value"):
        load_config(overrides=["truck.heel_x_m.deeper=1"])
