"""The tracker fed by several point-cloud sensors, each anywhere on the truck (issue 14, part 2).

:class:`MultiSensorTracker` is a :class:`~palletrack.tracking.PalletTracker` whose frame C
is the *first* configured sensor's frame (the reference sensor; its pose comes from the
kinematics even when it sends nothing). ``start_frames`` / ``update_frames`` take the
frames of any subset of the sensors at a time, each with its own stamp and the truck state
at that stamp (:class:`SensorFrame`):

- each sensor crops its own cloud with its own pose, model and range (the track box placed
  at the guessed pallet pose seen from that sensor), drops the tines and what it could not
  have seen at ``start`` (depth cameras: closer than their minimum range);
- its points are moved into C at the estimate's state (the latest frame's) through its
  own chain: **carried** (no prior) through the fork, ``T_C_S = T_C_fork(state) @
  inv(T_S_fork(state_S))``, so frames taken at other fork positions agree as long as the
  pallet rides the fork in between; **resting** (``prior_T_o_pallet``) through the chassis
  and the odometry, the pallet fixed in the world;
- one registration of all points onto one reference (the union of every sensor's start
  crop), one set of gates and integrity checks (the residual check's baseline is the
  present sensors' own start-frame RMSEs, weighted by their points), one estimate;
- when the sensors see enough of the pallet's own surfaces to pin its pitch (a camera on
  the chassis at its front, at low lifts), a second fit of those alone
  (:mod:`.pallet_layer`, :mod:`.load_watch`, steps in :mod:`.multi_load`): the ``"load"`` check; where the load leaned
  on the pallet the estimate is that fit's. An estimate the check must judge and cannot
  (the load seen to move, ``load_check_required``, or a tall load: ``tall_load``) is
  invalid with ``unjudged`` set; a start that must and cannot build the check raises
  :class:`~.pallet_layer.LoadCheckUnavailable`.

A sensor that sends no frame is named in ``TrackingEstimate.missing``; tracking goes on
with the others. ``start`` / ``update`` (one cloud of the reference sensor) still work.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Sequence

import numpy as np

from ..kinematics import ForkState, Sensor, TruckKinematics, se3
from .crop import measure_load_extent, seen_at_start, tracking_box
from .estimate import TrackingEstimate
from .inputs import MalformedInput, as_points, check_pose, check_state
from .integrity import Baseline, baseline_fit
from .load_watch import LoadWatch
from .multi_load import LoadCheckSteps
from .pallet_layer import LoadCheckUnavailable, PalletLayer, PalletLayerParams, tall_load
from .placement import Placement, measure_placement, nominal_placement
from .reference import build_reference
from .sensor_input import (
    SensorFrame,
    SensorKinematics,
    _Bundle,
    _crop,
    _highest,
    _imprecise,
    _Input,
    _latest,
    _numbers,
    _sample,
    _to_C,
    seen_in_image,
)
from .tracker import PalletTracker, TooFewPoints

__all__ = ["SensorFrame", "SensorKinematics", "MultiSensorTracker", "seen_in_image"]

#: A measured point counts as hidden at start when it lies more than this behind the start
#: image's depth at its pixel (m): noise, denoising, a pixel's footprint, the guess's error.
_SEEN_TOLERANCE = 0.03
#: A fit further than this from its guess is cropped (and filtered) again around the fit (m).
_RECROP_DISTANCE = 0.005
#: Fewer held-out start points than this cannot measure a sensor's baseline.
_MIN_BASELINE_POINTS = 50


class MultiSensorTracker(LoadCheckSteps, PalletTracker):
    """ICP pallet tracker on the frames of several sensors (module docstring).

    ``sensors``: every configured sensor (:func:`palletrack.kinematics.make_sensors`), the
    first being the reference sensor whose frame C the estimate's ``T_C_correction`` is in.
    Each sensor keeps ``num_points`` reference points and registers up to
    ``num_measured_points`` per frame. A fit whose own precision (information scaled by
    its residual variance) puts the pitch's std above ``max_pitch_std`` (rad; 0.05 deg:
    5 sigma = 0.25 deg) or the height's above ``max_z_std`` (m) is invalid ("too
    imprecise"). ``pallet_layer``: the pallet-layer fit's settings (:mod:`.pallet_layer`).
    The other arguments are :class:`PalletTracker`'s.
    """

    def __init__(
        self,
        kinematics: TruckKinematics,
        sensors: Sequence[Sensor],
        *,
        max_pitch_std: float = math.radians(0.05),
        max_z_std: float = 0.0006,
        pallet_layer: PalletLayerParams = PalletLayerParams(),
        **kwargs,
    ):
        if not (max_pitch_std > 0 and max_z_std > 0):
            raise ValueError("MultiSensorTracker: max_pitch_std and max_z_std must be > 0")
        self.max_pitch_std, self.max_z_std = max_pitch_std, max_z_std
        self.pallet_layer_params = pallet_layer
        sensors = tuple(sensors)
        if not sensors:
            raise ValueError("MultiSensorTracker: at least one sensor")
        names = [s.name for s in sensors]
        if len(set(names)) != len(names):
            raise ValueError(f"MultiSensorTracker: duplicate sensor names {names}")
        self.sensors = sensors
        self._by_name = {s.name: s for s in sensors}
        self.base_kinematics = kinematics
        super().__init__(SensorKinematics(kinematics, sensors[0]), sensors[0].camera, **kwargs)
        self._T_P_fork = se3.invert(self.kinematics.T_fork_pallet)

    def reset(self) -> None:
        super().reset()
        self._baselines: dict[str, Baseline] = {}
        self._T_S0_P: dict[str, np.ndarray] = {}  # each sensor's view of the pallet at start
        self._fractions: dict[str, float] = {}
        self._depth0: dict[str, np.ndarray] = {}  # each camera's start depth image (visibility)
        self._layer: PalletLayer | None = None
        self._layer_fractions: dict[str, float] = {}
        self._layer_keep: dict[str, float] = {}  # per sensor: share of its layer points off the load's footprint, learnt
        self._watch = LoadWatch(self.pallet_layer_params)  # the load check's memory over the descent
        self._required_by: str | None = None  # why the load check must judge every carried frame (None: it need not)

    @property
    def pallet_layer(self) -> PalletLayer | None:
        """The pallet's own surfaces kept at ``start`` (None before, or when switched off);
        its ``reason`` says why it cannot judge when its ``reference`` is None."""
        return self._layer

    @property
    def baselines(self) -> dict[str, Baseline]:
        """Each sensor's start-frame fit (the residual check's yardstick), by name."""
        return dict(self._baselines)

    # ------------------------------------------------------------------ API
    def start(self, points_C: np.ndarray, state: ForkState) -> Placement:
        """Start on one cloud of the reference sensor (:meth:`start_frames`)."""
        return self.start_frames([SensorFrame(self.sensors[0].name, points_C, state)])

    def update(self, points_C: np.ndarray, state: ForkState, *, prior_T_o_pallet: np.ndarray | None = None) -> TrackingEstimate:
        """Track on one cloud of the reference sensor (:meth:`update_frames`)."""
        return self.update_frames([SensorFrame(self.sensors[0].name, points_C, state)], prior_T_o_pallet=prior_T_o_pallet)

    def start_frames(self, frames: Sequence[SensorFrame]) -> Placement:
        """Keep the pallet as all these frames see it as the reference (the pallet assumed
        flat on the fork) and return where it sits on the fork: measured on the reference
        sensor's image as :meth:`PalletTracker.start` does, nominal (with the reason) when
        the reference sensor sent no depth image. Raises :class:`TooFewPoints` when all the
        sensors together see fewer than ``gates.min_points`` points of it,
        :class:`MalformedInput` for a malformed frame or an unknown or repeated sensor."""
        frames = self._check(frames)
        self.reset()
        c = self.crop_settings
        state0 = _latest(frames).state
        T_C0_fork = self.kinematics.T_C_fork(state0)
        placement = self._measure_placement(frames)
        T_C0_P = T_C0_fork @ placement.T_fork_pallet
        inputs = [self._input(f, T_C0_fork, state0, None) for f in frames]
        top, extent = c.above_top, None
        if c.adaptive or self.tall_load is not None:
            extents = []
            for i in inputs:
                box_S = self._start_box_fork.expressed_in(i.T_S_fork, "S", check=False)
                T_S_P = se3.invert(i.T_C_S) @ T_C0_P
                extents.append(measure_load_extent(_crop(i, box_S), T_S_P, self._column_height, i.sensor.camera))
            extent = _highest(extents)
        p = self.pallet_layer_params
        required_by = "tracker.load_check_required" if p.required else tall_load(extent, self.tall_load)
        if required_by is not None and not p.enabled:
            raise LoadCheckUnavailable("it is switched off (tracker.load_check: false)", required_by)
        if c.adaptive:
            top = extent.top + c.load_margin
        box_fork = self.kinematics.pallet_box_fork(top, c.below_top, c.margin)
        parts, held_out = [], {}
        for i in inputs:
            # the reference and, apart from it, the points the residual check's baseline is
            # measured on: other pixels of the start frame (a crop with fewer pixels than
            # both need is split 70/30, else the baseline would be the reference itself)
            want = self.num_points + (self.num_measured_points if self.integrity.enabled else 0)
            pts, _ = _sample(i, box_fork.expressed_in(i.T_S_fork, "S", check=False), want, self._rng, c.denoise, 4.0)
            pts = _to_C(self._off_tines(pts, i.T_S_fork), i.T_C_S)
            k = min(self.num_points, int(math.ceil(0.7 * pts.shape[0]))) if self.integrity.enabled else self.num_points
            parts.append(pts[:k])
            held_out[i.sensor.name] = pts[k:]
        points_C0 = np.concatenate(parts) if parts else np.empty((0, 3))
        if points_C0.shape[0] < self.gates.min_points:
            raise TooFewPoints(points_C0.shape[0], self.gates.min_points)
        ref = build_reference(points_C0, T_C0_P, T_C0_fork, self.registration)
        self._track_box_P = tracking_box(ref.bounds(), top, c.track_margin)
        self._load_extent = extent
        self._reference = ref
        for s in self.sensors:  # each sensor's view of the pallet at start (those absent: at state0)
            T_C0_S = next((i.T_C_S for i in inputs if i.sensor is s), None)
            if T_C0_S is None:
                T_C0_S = se3.invert(self.kinematics.T_o_rgbd(state0)) @ s.T_o_S(self.base_kinematics, state0)
            self._T_S0_P[s.name] = se3.invert(T_C0_S) @ T_C0_P
        if self.integrity.enabled:  # how well each sensor's other start pixels fit the reference at the start pose
            for i in inputs:
                b = baseline_fit(ref, held_out[i.sensor.name], self.registration.fine_max_correspondence, self.registration.num_threads)
                if i.sensor.lidar is not None and not b.num_points >= _MIN_BASELINE_POINTS:
                    # too sparse a sweep to hold points out: the yardstick is its range
                    # noise, in the reference and in the frame
                    b = Baseline(rmse=math.sqrt(2.0) * i.sensor.lidar.range_sigma, fitness=float("nan"), num_points=0)
                self._baselines[i.sensor.name] = b
        for i in inputs:  # what each camera saw at start: later points of material it did not see are dropped
            if i.sensor.camera is not None and i.frame.points.ndim == 3:
                self._depth0[i.sensor.name] = np.array(i.frame.points[..., 2], dtype=np.float32)
        if p.enabled:
            layer = self._start_layer(inputs, ref, T_C0_fork)
            if layer.reference is None and required_by is not None:
                self._reference = None  # not started
                raise LoadCheckUnavailable(layer.reason, required_by)
            self._layer = layer
        self._required_by = required_by
        self._state0 = state0
        self._placement = placement
        self._pallet_pitch0 = se3.pitch(self.kinematics.T_o_fork(state0) @ placement.T_fork_pallet)
        return placement

    def _measure_placement(self, frames: Sequence[SensorFrame]) -> Placement:
        """The pallet's placement on the fork from the reference sensor's start image (the
        fork at that frame's own state: the pallet rides the fork, so it holds for all)."""
        ref = self.sensors[0]
        f = next((f for f in frames if f.sensor == ref.name), None)
        if self.placement_params is None:
            return nominal_placement(self.kinematics, "not measured (tracker built without placement parameters)")
        if f is None or ref.camera is None or f.points.ndim != 3:
            return nominal_placement(self.kinematics, f"not measured: no depth image of the reference sensor {ref.name!r} at start")
        T_C_fork = self.kinematics.T_C_fork(f.state)
        return measure_placement(f.points, T_C_fork, self.kinematics, ref.camera,
                                 lambda p: self._off_tines(p, T_C_fork, mask=True), self.placement_params)

    def update_frames(self, frames: Sequence[SensorFrame], *, prior_T_o_pallet: np.ndarray | None = None) -> TrackingEstimate:
        """One estimate from the frames of any subset of the sensors, at the state of the
        latest frame (its fork, its frame o for ``prior_T_o_pallet``); see
        :meth:`PalletTracker.update` for the prior and what is never raised. Sensors that
        sent nothing are named in the estimate's ``missing``."""
        t0 = time.perf_counter()
        frames = self._check(frames)
        if prior_T_o_pallet is not None:
            prior_T_o_pallet = check_pose(prior_T_o_pallet, "prior_T_o_pallet")
        self.reference  # raises before start
        state = _latest(frames).state
        T_C_fork = self.kinematics.T_C_fork(state)
        bundle = _Bundle(self._input(f, T_C_fork, state, prior_T_o_pallet) for f in frames)
        estimate = self._check_load(bundle, state, prior_T_o_pallet, self._track(bundle, state, prior_T_o_pallet, t0))
        present = tuple(f.sensor for f in frames)
        absent = [s.name for s in self.sensors if s.name not in present]
        missing = None
        if absent:
            missing = f"no frame from {', '.join(absent)}: tracking on {', '.join(present)}"
        reason = estimate.reason if missing is None or estimate.valid else f"{estimate.reason} ({missing})"
        return replace(estimate, sensors=present, missing=missing, reason=reason, elapsed_s=time.perf_counter() - t0)

    # ------------------------------------------------------------------ internals
    def _judge(self, reg, state, T_C_fork, T_C_P_pred) -> TrackingEstimate:
        estimate = super()._judge(reg, state, T_C_fork, T_C_P_pred)
        if not estimate.valid:
            return estimate
        why = _imprecise(estimate, self.registration.free_indices, self.max_pitch_std, self.max_z_std)
        if why is None:
            return estimate
        return TrackingEstimate.invalid(f"too imprecise: {why}", integrity=estimate.integrity, **_numbers(estimate))

    def _recrop_distance(self) -> float:
        # the visibility and start-tines filters are placed at the guess: crop again around
        # a fit that moved more than a few mm from it, so that they follow the pallet
        return _RECROP_DISTANCE

    def _check(self, frames: Sequence[SensorFrame]) -> list[SensorFrame]:
        frames = list(frames)
        if not frames:
            raise MalformedInput("no frames: at least one sensor's frame is needed")
        seen = set()
        for f in frames:
            if not isinstance(f, SensorFrame):
                raise MalformedInput(f"expected SensorFrame, got {type(f).__name__}")
            if f.sensor not in self._by_name:
                raise MalformedInput(f"frame from unknown sensor {f.sensor!r} (configured: {', '.join(self._by_name)})")
            if f.sensor in seen:
                raise MalformedInput(f"two frames from sensor {f.sensor!r} in one update")
            seen.add(f.sensor)
            as_points(f.points, f"{f.sensor}: points")
            check_state(f.state, f"{f.sensor}: state")
        return frames

    def _input(self, f: SensorFrame, T_C_fork: np.ndarray, state: ForkState, prior: np.ndarray | None) -> _Input:
        s = self._by_name[f.sensor]
        kin = self.base_kinematics
        T_S_fork = s.T_S_fork(kin, f.state)
        if prior is None:  # the pallet rides the fork: through the fork
            T_C_S = T_C_fork @ se3.invert(T_S_fork)
        else:  # the pallet rests in the world: through the chassis and the odometry
            T_o_oS = se3.translation(f.state.odometry - state.odometry, 0.0, 0.0)
            T_C_S = se3.invert(self.kinematics.T_o_rgbd(state)) @ T_o_oS @ s.T_o_S(kin, f.state)
        return _Input(s, f, T_C_S, T_S_fork)

    def _measure(self, source, T_C_P_guess: np.ndarray, T_C_fork: np.ndarray) -> np.ndarray:
        if not isinstance(source, _Bundle):
            return super()._measure(source, T_C_P_guess, T_C_fork)
        crops = self._crops(source, T_C_P_guess, self._track_box_P, self._fractions, self.num_measured_points)
        weighted, n_total = 0.0, 0
        for name, pts in crops:
            b = self._baselines.get(name)
            if b is not None and math.isfinite(b.rmse):
                weighted += pts.shape[0] * b.rmse**2
                n_total += pts.shape[0]
        if self._baselines:  # the residual check's yardstick: these sensors' own start fits
            rmse = math.sqrt(weighted / n_total) if n_total else float("nan")
            self._baseline = Baseline(rmse=rmse, fitness=float("nan"), num_points=n_total)
        return self._shuffled([pts for _, pts in crops])

    def _shuffled(self, parts: list[np.ndarray]) -> np.ndarray:
        """The sensors' points as one cloud in random order: the registration's coarse stage
        takes the first ``coarse_num_points``, which in sensor order were the reference
        sensor's alone -- the mast camera's view of the deck's near edge, which cannot pin
        the pallet layer's pitch: its fit slid 3-6 deg and 30-60 mm off in most frames once
        the pallet rested (sweep-tall runs 9, 60; the frames dumped and registered again
        offline: every one of them right with the points shuffled)."""
        if not parts:
            return np.empty((0, 3))
        pts = np.concatenate(parts)
        return pts[self._rng.permutation(pts.shape[0])]

    def _crops(self, source: "_Bundle", T_C_P_guess: np.ndarray, box_P, fractions: dict[str, float], n: int) -> list[tuple[str, np.ndarray]]:
        """Each frame's points (into C) in ``box_P`` (pallet frame) at the guess: up to ``n``
        per sensor (``fractions``: each sensor's learnt share of in-box pixels), only what
        that sensor could have seen at start, off the tines now and where they were at start."""
        out = []
        for i in source:
            name = i.sensor.name
            T_S_P = se3.invert(i.T_C_S) @ T_C_P_guess
            oversample = float(np.clip(1.3 / max(fractions.get(name, 0.25), 1e-3), 1.5, 50.0))
            box_S = box_P.expressed_in(T_S_P, "S", check=False)
            pts, fraction = _sample(i, box_S, n, self._rng, self.crop_settings.denoise, oversample)
            if np.isfinite(fraction) and fraction > 0:
                fractions[name] = fraction
            if i.sensor.camera is not None:  # only material this camera could have seen at start
                T_S0_S = self._T_S0_P[name] @ se3.invert(T_S_P)
                pts = pts[seen_at_start(pts, T_S0_S, i.sensor.min_range + self.crop_settings.range_margin)]
                if name in self._depth0:
                    pts = pts[seen_in_image(pts, T_S0_S, i.sensor.camera, self._depth0[name], _SEEN_TOLERANCE)]
            pts = self._off_tines(pts, i.T_S_fork)
            # and off where the tines were at start, carried with the pallet: the reference
            # has no material there (the underside of the deck, seen from below once the
            # pallet rises off the tines)
            pts = self._off_tines(pts, T_S_P @ self._T_P_fork)
            out.append((name, _to_C(pts, i.T_C_S)))
        return out
