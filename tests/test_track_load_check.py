"""The load check (tracking.pallet_layer): a load that leans on its pallet during the descent.

The scene of tests/test_track_multi.py (mast camera + chassis camera, issue 14's descent
from a fork height of 0.3 m, simulator-like noise), with the load a body of its own that
leans back about its near bottom edge by ``lean * k / 7`` deg at frame k: the pallet does
what the descent says, the load does not ride it rigidly.
"""

import math

import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.kinematics import make_kinematics, make_sensors, se3
from palletrack.synthetic import (
    DepthNoise,
    leaning_load,
    make_synthetic_camera,
    make_synthetic_sensor,
    pallet_model,
    sensor_clouds,
    tall_load_descent,
)
from palletrack.synthetic.scene import load_model
from palletrack.tracking import MultiSensorTracker, SensorFrame, tracker_kwargs
from palletrack.tracking.pallet_layer import LoadFootprint

from test_track_multi import CHASSIS, MAST

LIMIT_DEG = 0.4  # tracker.load_check_min_shift_deg


@pytest.fixture(scope="module")
def rig():
    cfg = load_config(overrides={"sensors": [MAST, CHASSIS]})
    return cfg, make_kinematics(cfg), make_sensors(cfg)


def _leaning(rig, load, lean_deg, start_height=0.3, n=8, size=(1.0, 1.0, 1.0), full_at=None):
    """Frames of the descent, every sensor's cloud, and the lean at each frame (rad): the load
    leaning back by up to ``lean_deg``, reached at frame ``full_at`` (default the last)."""
    cfg, kin, sensors = rig
    p = cfg.pallet
    noise = DepthNoise.like_simulator(cfg)
    pallet = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="none")
    frames = list(tall_load_descent(kin, make_synthetic_camera(cfg, noise, seed=1), pallet, p.height_m, start_height, n, "pivot"))
    casters = {s.name: make_synthetic_sensor(s, noise, seed=k + 3) for k, s in enumerate(sensors)}
    bodies = leaning_load(load_model(p.length_m, p.width_m, load, size), math.radians(lean_deg), n, full_at)
    leans = [-se3.pitch(b[0][1]) for b in bodies]
    return frames, sensor_clouds(kin, sensors, casters, pallet, frames, bodies), leans


def _track(rig, frames, clouds, names, use=None):
    cfg, kin, sensors = rig
    tracker = MultiSensorTracker(kin, [s for n in names for s in sensors if s.name == n], **tracker_kwargs(cfg))
    tracker.start_frames([SensorFrame(n, clouds[0][n], frames[0].state) for n in names])
    out = []
    for k in range(1, len(frames)):
        now = use(k) if use else names
        out.append(tracker.update_frames([SensorFrame(n, clouds[k][n], frames[k].state) for n in now]))
    return tracker, out


def _tilt_error_deg(e, frame):
    return math.degrees(e.relative_tilt - frame.truth.relative_tilt)


def test_the_load_footprint_drops_what_stands_on_the_deck_and_keeps_the_deck_around_it():
    rng = np.random.default_rng(0)
    deck = np.column_stack([rng.uniform(-0.55, 0.55, 4000), rng.uniform(-0.55, 0.55, 4000), np.zeros(4000)])
    load = np.column_stack([rng.uniform(-0.3, 0.3, 4000), rng.uniform(-0.2, 0.2, 4000), rng.uniform(0.05, 1.0, 4000)])
    fp = LoadFootprint.of(np.concatenate([deck, load]), above=0.02, cell=0.01, clearance=0.03)
    keep = fp.clear(deck)
    x, y = np.abs(deck[:, 0]), np.abs(deck[:, 1])
    assert not keep[(x < 0.3) & (y < 0.2)].any()  # under the load
    assert keep[(x > 0.35) | (y > 0.25)].all()  # clear of it by more than the clearance (and a cell)
    assert not fp.clear(load).any()
    assert LoadFootprint.of(deck, above=0.02, cell=0.01, clearance=0.03).clear(load).all()  # no load: nothing to drop


def test_a_load_leaning_on_its_pallet_is_caught_with_the_chassis_camera_and_missed_by_the_mast_alone(rig):
    frames, clouds, leans = _leaning(rig, "carton", 1.0)
    # the mast camera alone: its view of the pallet cannot pin the pallet's pitch apart from the load
    mast, alone = _track(rig, frames, clouds, ["mast"])
    assert mast.pallet_layer.reference is None and "pin its pitch" in mast.pallet_layer.reason
    assert max(abs(_tilt_error_deg(e, f)) for e, f in zip(alone, frames[1:]) if e.valid) > LIMIT_DEG + 0.1
    # with the chassis camera: the lean is measured while it grows, then the estimates stop
    both, est = _track(rig, frames, clouds, ["mast", "chassis"])
    assert both.pallet_layer.reference is not None
    valid = [(e, f, a) for e, f, a in zip(est, frames[1:], leans[1:]) if e.valid]
    assert valid and max(abs(_tilt_error_deg(e, f)) for e, f, _ in valid) < LIMIT_DEG + 0.05
    for e, _, a in valid:  # the joint fit leans with the load: load_shift is that lean, seen on the pallet's own surfaces
        assert abs(e.load_shift + a) < math.radians(0.15), (math.degrees(e.load_shift), math.degrees(a))
    first = next(k for k, e in enumerate(est) if not e.valid)
    assert "load: " in est[first].reason and "moved on the pallet" in est[first].reason
    assert not any(e.valid for e in est[first:])  # and nothing after it passes


def test_once_the_load_moved_a_frame_that_cannot_check_it_is_not_used(rig):
    # a 1.2 m box leans 0.7 deg by frame 3 and stays so; the chassis camera stops sending after
    # frame 4, and the mast camera alone sees too little of the pallet to check the load
    frames, clouds, _ = _leaning(rig, "box", 0.7, size=(1.0, 1.0, 1.2), full_at=3)
    _, est = _track(rig, frames, clouds, ["mast", "chassis"], use=lambda k: ["mast", "chassis"] if k <= 4 else ["mast"])
    caught = [k for k, e in enumerate(est[:4]) if not e.valid and "load: " in e.reason]
    assert caught, [e.reason for e in est]
    assert not any(e.valid for e in est[caught[0]:])
    for e in est[4:]:
        assert e.reason.startswith("the load moved on the pallet") and "no frame from chassis" in e.reason, e.reason


def test_a_rigid_tall_load_raises_no_load_alarm(rig):
    frames, clouds, _ = _leaning(rig, "box", 0.0, size=(1.0, 1.0, 1.5))
    _, est = _track(rig, frames, clouds, ["mast", "chassis"])
    assert all(e.valid for e in est), [e.reason for e in est if not e.valid]
    judged = [e for e in est if np.isfinite(e.load_shift)]
    assert len(judged) >= len(est) // 2
    assert max(abs(math.degrees(e.load_shift)) for e in judged) < 0.15
    assert max(abs(_tilt_error_deg(e, f)) for e, f in zip(est, frames[1:])) < 0.10
