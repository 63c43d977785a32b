"""The load check (tracking.pallet_layer): a load that leans on its pallet during the descent.

The scene of tests/test_track_multi.py (mast camera + chassis camera, issue 14's descent
from a fork height of 0.3 m, simulator-like noise), with the load a body of its own that
leans back about its near bottom edge by ``lean * k / 7`` deg at frame k: the pallet does
what the descent says, the load does not ride it rigidly.
"""

import math

import numpy as np
import pytest
import yaml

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
from palletrack.tracking import MultiSensorTracker, SensorFrame, pallet_layer_params, tracker_kwargs
from palletrack.tracking.pallet_layer import LoadCheckUnavailable, LoadFootprint

from test_track_multi import CHASSIS, MAST, PRESETS

#: a depth camera high on the chassis at the pallet's side (configs/mast-guard.yaml)
GUARD = yaml.safe_load((PRESETS / "mast-guard.yaml").read_text())["sensors"][1]
LIMIT_DEG = 0.2  # tracker.load_check_min_shift_deg


@pytest.fixture(scope="module")
def rig():
    cfg = load_config(overrides={"sensors": [MAST, CHASSIS, GUARD]})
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


def _track(rig, frames, clouds, names, use=None, **changes):
    cfg, kin, sensors = rig
    tracker = MultiSensorTracker(kin, [s for n in names for s in sensors if s.name == n], **{**tracker_kwargs(cfg), **changes})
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


@pytest.mark.parametrize("start_height", [pytest.param(0.3, marks=pytest.mark.slow), pytest.param(0.8, marks=pytest.mark.slow), 1.4])
def test_with_the_guard_camera_a_leaning_load_is_tracked_on_the_pallets_own_surfaces_within_a_tenth_degree(rig, start_height):
    frames, clouds, leans = _leaning(rig, "box", 1.0, start_height=start_height, size=(1.0, 1.0, 1.2))
    # the mast camera alone: its view of the pallet cannot pin the pallet's pitch apart from the
    # load, so by default it does not start on this tall a load; let start, it is wrong
    with pytest.raises(LoadCheckUnavailable, match="pin its pitch"):
        _track(rig, frames, clouds, ["mast"])
    mast, alone = _track(rig, frames, clouds, ["mast"], tall_load=None)
    assert mast.pallet_layer.reference is None and "pin its pitch" in mast.pallet_layer.reason
    assert max(abs(_tilt_error_deg(e, f)) for e, f in zip(alone, frames[1:]) if e.valid) > 0.9
    # with the camera high on the chassis: once the joint fit leans off the pallet's own
    # surfaces, the estimate is their fit, within the tracker's 0.1 deg
    _, est = _track(rig, frames, clouds, ["mast", "guard"])
    valid = [(e, f, a) for e, f, a in zip(est, frames[1:], leans[1:]) if e.valid]
    # the leaning box hides some of the deck's strip from the guard camera (most of it at 1.4 m, at the end)
    assert len(valid) >= (6 if start_height < 1.0 else 4), [e.reason for e in est]
    assert max(abs(_tilt_error_deg(e, f)) for e, f, _ in valid) < 0.10
    for e, _, a in valid:  # load_shift is the lean, seen on the pallet's own surfaces
        assert abs(e.load_shift + a) < math.radians(0.1), (math.degrees(e.load_shift), math.degrees(a))
        assert (e.surfaces == "pallet") == (abs(e.load_shift) > math.radians(0.05)), (e.surfaces, math.degrees(e.load_shift))
    assert valid[-1][0].surfaces == "pallet" and "the load has moved on the pallet" in valid[-1][0].integrity.checks[0].note
    for e in est:  # a frame whose strip of deck is too hidden: said, not guessed
        assert e.valid or "too imprecise" in e.reason or "integrity check failed" in e.reason, e.reason
    # the same load riding its pallet: every estimate valid, checked, accurate, mostly a fit of
    # pallet and load (the layer's scatter crosses the 0.05 deg takeover now and then)
    frames, clouds, _ = _leaning(rig, "box", 0.0, start_height=start_height, size=(1.0, 1.0, 1.2))
    _, est = _track(rig, frames, clouds, ["mast", "guard"])
    assert all(e.valid and np.isfinite(e.load_shift) for e in est), [e.reason for e in est]
    assert sum(e.surfaces == "pallet and load" for e in est) >= 5
    assert max(abs(math.degrees(e.load_shift)) for e in est) < 0.1
    assert max(abs(_tilt_error_deg(e, f)) for e, f in zip(est, frames[1:])) < 0.10


def test_a_chassis_camera_at_the_pallets_front_tracks_a_leaning_load_at_a_low_lift(rig):
    frames, clouds, leans = _leaning(rig, "carton", 1.0)
    both, est = _track(rig, frames, clouds, ["mast", "chassis"])
    assert both.pallet_layer.reference is not None
    # its view of the deck in front of the load is looser (std 0.005-0.02 deg)
    assert all(e.valid for e in est), [e.reason for e in est]
    assert max(abs(_tilt_error_deg(e, f)) for e, f in zip(est, frames[1:])) < 0.10
    assert est[-1].surfaces == "pallet" and abs(est[-1].load_shift + leans[-1]) < math.radians(0.2)


def test_once_the_load_moved_a_frame_that_cannot_check_it_is_not_used(rig):
    # a 1.2 m box leans 0.7 deg by frame 3 and stays so; the guard camera stops sending after
    # frame 4, and the mast camera alone sees too little of the pallet to check the load
    frames, clouds, _ = _leaning(rig, "box", 0.7, size=(1.0, 1.0, 1.2), full_at=3)
    _, est = _track(rig, frames, clouds, ["mast", "guard"], use=lambda k: ["mast", "guard"] if k <= 4 else ["mast"])
    failed = [k for k, e in enumerate(est[:4]) if any(c.name == "pallet" for c in e.integrity.checks)]
    assert len(failed) >= 2 and failed[1] == failed[0] + 1, [e.reason for e in est]  # twice in a row: the load moved
    assert all(est[k].surfaces == "pallet" for k in failed) and est[failed[0]].valid  # on the pallet's own surfaces
    for e in est[4:]:
        assert not e.valid and e.reason.startswith("the load moved on the pallet") and "no frame from guard" in e.reason, e.reason
        assert e.unjudged  # the fit passed its gates: the controller waits for a frame the check can judge


def test_once_the_load_moved_the_resting_pallet_is_tracked_on_its_own_surfaces_pitch_held(rig):
    """Withdrawal (a prior: the pallet rests) after the load moved: the estimate is the
    pallet layer's fit with pitch and roll held at the prior's, for the drag check's
    position; the joint fit (the leaning load's) is not used. Before the load moved, the
    resting estimate is the joint fit, unchecked."""
    frames, clouds, _ = _leaning(rig, "box", 0.7, size=(1.0, 1.0, 1.2), full_at=3)
    names = ["mast", "guard"]
    tracker, est = _track(rig, frames, clouds, names)
    assert tracker._watch.moved is not None and est[-1].valid and est[-1].surfaces == "pallet"
    last, k = est[-1], len(frames) - 1
    prior = np.array(last.T_o_pallet)
    prior[0, 3] += 0.002  # the prior a little off in x, as odometry leaves it: the fit finds the pallet
    prior = prior @ se3.rot_y(math.radians(0.3))  # and a little off in pitch: held there
    resting = tracker.update_frames([SensorFrame(n, clouds[k][n], frames[k].state) for n in names], prior_T_o_pallet=prior)
    assert resting.valid and resting.surfaces == "pallet", resting.reason
    assert abs(resting.T_o_pallet[0, 3] - last.T_o_pallet[0, 3]) < 0.001  # the pallet's position, not the prior's
    assert abs(se3.pitch(resting.T_o_pallet) - se3.pitch(prior)) < 1e-9  # pitch held at the prior's
    assert not any(c.name == "load" for c in resting.integrity.checks)
    # the same load riding its pallet: the resting estimate is the joint fit's
    frames, clouds, _ = _leaning(rig, "box", 0.0, size=(1.0, 1.0, 1.2), n=4)
    tracker, est = _track(rig, frames, clouds, names)
    rigid = tracker.update_frames([SensorFrame(n, clouds[3][n], frames[3].state) for n in names], prior_T_o_pallet=est[-1].T_o_pallet)
    assert rigid.valid and rigid.surfaces == "pallet and load" and not np.isfinite(rigid.load_shift)


def test_one_failed_load_check_alone_does_not_count_the_load_as_moved(rig):
    """The load sways 1 deg at one frame only: that frame's estimate is the pallet's own
    surfaces', the ones after it are fits of pallet and load again, and so is a frame the
    load check cannot judge (the guard camera silent; the check not required: the tall-load
    rule off): only failures in a row make the load count as moved."""
    cfg, kin, sensors = rig
    p = cfg.pallet
    noise = DepthNoise.like_simulator(cfg)
    pallet = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="none")
    frames = list(tall_load_descent(kin, make_synthetic_camera(cfg, noise, seed=1), pallet, p.height_m, 0.8, 8, "pivot"))
    casters = {s.name: make_synthetic_sensor(s, noise, seed=k + 3) for k, s in enumerate(sensors)}
    box = load_model(p.length_m, p.width_m, "box", (1.0, 1.0, 1.2))
    upright, swayed = leaning_load(box, 0.0, 2)[0], leaning_load(box, math.radians(1.0), 2)[1]
    clouds = sensor_clouds(kin, sensors, casters, pallet, frames, [swayed if k == 3 else upright for k in range(len(frames))])
    _, est = _track(rig, frames, clouds, ["mast", "guard"], use=lambda k: ["mast"] if k == 7 else ["mast", "guard"], tall_load=None)
    assert est[2].valid and est[2].surfaces == "pallet" and abs(_tilt_error_deg(est[2], frames[3])) < 0.10
    assert all(e.valid and e.surfaces == "pallet and load" for k, e in enumerate(est) if k != 2), [e.reason for e in est]
    assert est[6].sensors == ("mast",) and not np.isfinite(est[6].load_shift)  # not checked, and still used


def test_a_required_load_check_that_cannot_judge_a_frame_makes_it_unjudged_not_a_guess(rig):
    """With ``tracker.load_check_required``, or by default on a load over 1.0 m, a frame the
    check cannot judge (the guard camera silent: the mast camera alone cannot tell a lean
    from a tilt) is invalid and ``unjudged``; the same frame with neither is used; with the
    guard back the estimates are valid and judged again. A rigid 1.2 m box, so the mast's
    fit is right: what is tested is that nothing vouches for it."""
    from dataclasses import replace

    cfg, kin, sensors = rig
    frames, clouds, _ = _leaning(rig, "box", 0.0, start_height=0.8, n=5, size=(1.0, 1.0, 1.2))
    pick = [s for n in ("mast", "guard") for s in sensors if s.name == n]
    use = ["mast", "guard"]
    for required, changes in (("", dict(tall_load=None)), ("tracker.load_check_required", dict(tall_load=None)), ("the load reaches 1.2", {})):
        layer = replace(pallet_layer_params(cfg), required=required == "tracker.load_check_required")
        t = MultiSensorTracker(kin, pick, pallet_layer=layer, **{**tracker_kwargs(cfg), **changes})
        t.start_frames([SensorFrame(n, clouds[0][n], frames[0].state) for n in use])
        est = [t.update_frames([SensorFrame(n, clouds[k][n], frames[k].state) for n in (use if k != 2 else ["mast"])])
               for k in range(1, 5)]
        judged = [e for k, e in enumerate(est) if k != 1]
        assert all(e.valid and not e.unjudged and np.isfinite(e.load_shift) for e in judged), [e.reason for e in est]
        silent = est[1]
        if not required:
            assert silent.valid and not silent.unjudged and not np.isfinite(silent.load_shift)
            continue
        assert not silent.valid and silent.unjudged, silent.reason
        assert f"load check ({required}" in silent.reason and "cannot judge" in silent.reason and "no frame from guard" in silent.reason


def test_a_required_load_check_that_cannot_be_built_stops_the_start(rig):
    """A load that covers the deck leaves the guard camera no pallet surface to check it by:
    with the check not required (the tall-load rule off) tracking starts and every estimate
    says the check cannot judge; with ``tracker.load_check_required``, or by default on this
    1.2 m load, the start fails, naming why (the controller halts)."""
    from dataclasses import replace

    from palletrack.tracking.pallet_layer import LoadCheckUnavailable

    cfg, kin, sensors = rig
    frames, clouds, _ = _leaning(rig, "box", 0.0, start_height=0.8, n=3, size=(1.1, 1.1, 1.2))
    pick = [s for n in ("mast", "guard") for s in sensors if s.name == n]
    start = [SensorFrame(n, clouds[0][n], frames[0].state) for n in ("mast", "guard")]
    lenient = MultiSensorTracker(kin, pick, **{**tracker_kwargs(cfg), "tall_load": None})
    lenient.start_frames(start)
    assert lenient.pallet_layer.reference is None and "pallet's own surfaces" in lenient.pallet_layer.reason
    e = lenient.update_frames([SensorFrame(n, clouds[1][n], frames[1].state) for n in ("mast", "guard")])
    load = next(c for c in e.integrity.checks if c.name == "load")
    assert not load.applicable and load.note == lenient.pallet_layer.reason
    strict = MultiSensorTracker(kin, pick, pallet_layer=replace(lenient.pallet_layer_params, required=True),
                                **{**tracker_kwargs(cfg), "tall_load": None})
    with pytest.raises(LoadCheckUnavailable, match=r"load check is required \(tracker.load_check_required\)") as exc:
        strict.start_frames(start)
    assert exc.value.reason == lenient.pallet_layer.reason and not strict.started
    tall = MultiSensorTracker(kin, pick, **tracker_kwargs(cfg))
    with pytest.raises(LoadCheckUnavailable, match=r"load check is required \(the load reaches 1.2\d m above the deck") as exc:
        tall.start_frames(start)
    assert exc.value.reason == lenient.pallet_layer.reason and not tall.started
    # the same view with a load that leaves the deck's side strip: the required check starts
    frames, clouds, _ = _leaning(rig, "box", 0.0, start_height=0.8, n=2, size=(1.0, 1.0, 1.2))
    strict.start_frames([SensorFrame(n, clouds[0][n], frames[0].state) for n in ("mast", "guard")])
    assert strict.started and strict.pallet_layer.reference is not None


def test_the_layer_kept_at_start_is_smoothed_as_the_updates_crops_are(rig):
    """The layer's start points go through the same edge-aware depth smoothing as every
    update's crop: a layer of raw points against smoothed ones put a rigid load's shift up
    to 0.23 deg in the simulator where 0.14 deg remain (bench/load_shift.py). On the deck's
    top the smoothed layer scatters about its plane well under the raw noise."""
    cfg, kin, sensors = rig
    frames, clouds, _ = _leaning(rig, "box", 0.0, start_height=0.8, n=2, size=(1.0, 1.0, 1.2))
    pick = [s for n in ("mast", "guard") for s in sensors if s.name == n]

    def deck_scatter(overrides):
        tracker = MultiSensorTracker(kin, pick, **tracker_kwargs(load_config(overrides={"sensors": [MAST, CHASSIS, GUARD], **overrides})))
        tracker.start_frames([SensorFrame(s.name, clouds[0][s.name], frames[0].state) for s in pick])
        z = tracker.pallet_layer.reference.points_P[:, 2]
        return float(np.std(z[np.abs(z) < 0.01]))

    raw = deck_scatter({"tracker.denoise_jump_m": 0.0})
    assert deck_scatter({}) < 0.75 * raw, raw  # 0.62 smoothed; 1.0 when the start kept raw points


def test_the_layer_too_loose_to_take_over_from_a_joint_fit_it_disagrees_with_makes_neither_usable():
    """The two fits apart beyond the layer's noise: a layer precise enough is the estimate; one
    too loose to be (std over 0.75 of the check's 0.02 deg) leaves nothing usable (SUSPECT:
    the joint fit may be following a lean; sweep-tall seed 15 run 36 had it valid and
    0.36 deg off, the check 25 of that layer's sigmas wide), and does not count towards the
    scatter of the frames where they agreed."""
    from types import SimpleNamespace

    from palletrack.tracking.load_watch import AGREE, SUSPECT, TAKE_OVER, LoadWatch
    from palletrack.tracking.pallet_layer import PalletLayerParams

    D = math.radians(1.0)
    watch = LoadWatch(PalletLayerParams())
    fit = lambda shift, std: SimpleNamespace(registration=SimpleNamespace(T_C_P=np.eye(4)), load_shift=shift * D,  # noqa: E731
                                             raw_shift=shift * D, pitch_std=std * D)
    rng = np.random.default_rng(0)
    for _ in range(10):  # the fits agree: +-0.01 deg, a precise layer
        assert watch.verdict(fit(0.01 * rng.standard_normal(), 0.007), np.eye(4), np.eye(4)) == AGREE
    spread = watch.spread()
    assert 0 < spread < math.radians(0.02)
    assert watch.verdict(fit(-0.12, 0.007), np.eye(4), np.eye(4)) == TAKE_OVER
    assert watch.verdict(fit(-0.12, 0.016), np.eye(4), np.eye(4)) == SUSPECT
    assert watch.verdict(fit(-0.03, 0.016), np.eye(4), np.eye(4)) == AGREE  # within the 0.05 deg takeover
    fresh = LoadWatch(PalletLayerParams())
    for s in (0.0, 0.01, -0.01, 0.005):
        fresh.verdict(fit(s, 0.007), np.eye(4), np.eye(4))
    assert fresh.verdict(fit(-0.5, 0.016), np.eye(4), np.eye(4)) == SUSPECT
    assert fresh.spread() == 0.0 and len(fresh._agreed) == 4  # not counted as agreeing


def test_a_suspect_frame_is_unjudged_not_the_joint_fit(rig, monkeypatch):
    """The tracker's side of SUSPECT: the estimate is invalid and ``unjudged`` (the controller
    waits), naming the shift and the layer's std; the next agreeing frame is valid again."""
    from palletrack.tracking import load_watch

    frames, clouds, _ = _leaning(rig, "box", 0.0, start_height=0.8, n=4, size=(1.0, 1.0, 1.2))
    real = load_watch.LoadWatch.verdict
    calls = []

    def once_suspect(self, fit, a, b):
        out = real(self, fit, a, b)
        calls.append(out)
        return load_watch.SUSPECT if len(calls) == 2 else out

    monkeypatch.setattr(load_watch.LoadWatch, "verdict", once_suspect)
    _, est = _track(rig, frames, clouds, ["mast", "guard"])
    assert calls[1] == load_watch.AGREE  # a rigid load: only the patch makes it suspect
    e = est[1]
    assert not e.valid and e.unjudged and "beyond their noise, and their fit is too loose" in e.reason, e.reason
    assert np.isfinite(e.load_shift)
    assert est[0].valid and est[2].valid
