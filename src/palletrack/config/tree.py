"""The whole config tree and the checks that span its sections.

A check here names the key to change first (``controller.lower_speed_m_s: ...``) and the
keys it was compared with in its reason. They run whenever a tree is validated, so a
config the simulator cannot build, or whose controller contradicts its sensors and
actuators, is refused when it is loaded and not half-way through a run.
"""

from __future__ import annotations

import math

from pydantic import model_validator

from .base import ConfigModel
from .core import CameraConfig, ControllerConfig, LinkConfig, PalletConfig, TrackerConfig, TruckConfig
from .errors import ConfigError
from .sensors import SensorConfig, sensor_problems
from .sim import SimConfig, steps_per_period

__all__ = ["Config"]


class Config(ConfigModel):
    truck: TruckConfig
    camera: CameraConfig
    pallet: PalletConfig
    tracker: TrackerConfig
    controller: ControllerConfig
    sim: SimConfig
    link: LinkConfig  # deployment (palletrack.deploy)
    sensors: tuple[SensorConfig, ...] = ()  # empty: the mast camera of camera: (config.sensors)

    @model_validator(mode="after")
    def _cross(self) -> "Config":
        problems = (
            _geometry_problems(self)
            + _controller_problems(self)
            + _sim_scene_problems(self)
            + _fault_problems(self)
            + sensor_problems(self.sensors)
        )
        if problems:
            raise ConfigError(problems)
        return self


def _geometry_problems(cfg: Config) -> list[str]:
    problems = []
    t, p = cfg.truck.tines, cfg.pallet
    if t.thickness_m >= p.fork_opening_m:
        problems.append(
            "truck.tines.thickness_m: tines must be thinner than pallet.fork_opening_m "
            f"({t.thickness_m} >= {p.fork_opening_m})"
        )
    if t.spacing_m + t.width_m > p.width_m:
        problems.append("truck.tines.spacing_m: the tines stick out of the pallet's width")
    return problems


def _controller_problems(cfg: Config) -> list[str]:
    problems = []
    c, s = cfg.controller, cfg.sim
    period = 1.0 / cfg.camera.rate_hz
    if c.lower_speed_m_s <= s.lift.deadband_m_s:
        problems.append(
            f"controller.lower_speed_m_s: {c.lower_speed_m_s:g} m/s must exceed sim.lift.deadband_m_s "
            f"({s.lift.deadband_m_s:g} m/s): the lift would not move at all"
        )
    if c.withdraw_speed_m_s > s.drive.max_speed_m_s:
        problems.append(
            f"controller.withdraw_speed_m_s: {c.withdraw_speed_m_s:g} m/s exceeds sim.drive.max_speed_m_s "
            f"({s.drive.max_speed_m_s:g} m/s)"
        )
    if c.fast.withdraw_speed_m_s > s.drive.max_speed_m_s:
        problems.append(
            f"controller.fast.withdraw_speed_m_s: {c.fast.withdraw_speed_m_s:g} m/s exceeds sim.drive.max_speed_m_s "
            f"({s.drive.max_speed_m_s:g} m/s)"
        )
    if c.fast.lower_speed_m_s > s.lift.max_speed_m_s:
        problems.append(
            f"controller.fast.lower_speed_m_s: {c.fast.lower_speed_m_s:g} m/s exceeds sim.lift.max_speed_m_s "
            f"({s.lift.max_speed_m_s:g} m/s)"
        )
    if c.camera_timeout_s <= 2.0 * period:
        problems.append(
            f"controller.camera_timeout_s: {c.camera_timeout_s:g} s must exceed two camera periods "
            f"(2 / camera.rate_hz = {2.0 * period:.4g} s)"
        )
    if c.max_frame_age_s <= period:
        problems.append(
            f"controller.max_frame_age_s: {c.max_frame_age_s:g} s must exceed one camera period "
            f"(1 / camera.rate_hz = {period:.4g} s)"
        )
    if c.state_history_s < c.max_frame_age_s:
        problems.append(
            f"controller.state_history_s: {c.state_history_s:g} s must reach back at least "
            f"controller.max_frame_age_s ({c.max_frame_age_s:g} s), the age of the oldest frame used"
        )
    return problems


def _sim_scene_problems(cfg: Config) -> list[str]:
    """What the simulated scene needs of the truck, the pallet and ``sim:`` together."""
    problems = []
    s = cfg.sim
    try:
        steps_per_period(s.physics_hz, cfg.camera.rate_hz, "camera.rate_hz")
    except ConfigError as exc:
        problems.extend(exc.problems)
    p, t, pm = cfg.pallet, cfg.truck.tines, s.pallet_model
    if pm.top_boards * pm.top_board_width_m > p.length_m:
        problems.append("sim.pallet_model.top_board_width_m: the top boards do not fit in pallet.length_m")
    if pm.bottom_boards * pm.bottom_board_width_m > p.length_m:
        problems.append("sim.pallet_model.bottom_board_width_m: the bottom boards do not fit in pallet.length_m")
    pocket = (pm.stringer_width_m / 2.0, p.width_m / 2.0 - pm.stringer_width_m)
    tine = (t.spacing_m / 2.0 - t.width_m / 2.0, t.spacing_m / 2.0 + t.width_m / 2.0)
    if not (pocket[0] < tine[0] and tine[1] < pocket[1]):
        problems.append(
            f"sim.pallet_model.stringer_width_m: the tines (y {tine[0]:.3f}..{tine[1]:.3f} m) do not fit "
            f"in the pockets between the stringers (y {pocket[0]:.3f}..{pocket[1]:.3f} m)"
        )
    if t.length_m + p.heel_gap_m > p.length_m:
        problems.append("truck.tines.length_m: the tines stick out of the pallet's far face (sim needs them inside)")
    lo, hi = cfg.truck.tilt_range_deg
    if not lo <= s.initial.tilt_deg <= hi:
        problems.append(f"sim.initial.tilt_deg: {s.initial.tilt_deg} outside truck.tilt_range_deg {lo}..{hi}")
    lo, hi = cfg.truck.reach_range_m
    if not lo <= s.initial.reach_m <= hi:
        problems.append(f"sim.initial.reach_m: {s.initial.reach_m} outside truck.reach_range_m {lo}..{hi}")
    if s.load.kind == "cabbage_cage":
        c = s.load.cage
        inner = min(c.size_m[0], c.size_m[1]) - 2 * c.wall_thickness_m
        if 2 * max(c.cabbage_semi_axes_m) * (1 + c.size_jitter) > inner:
            problems.append("sim.load.cage.cabbage_semi_axes_m: a cabbage does not fit in the cage")
    if s.surface.kind == "bed":
        b = s.bed
        for y in b.load_y_m:
            if abs(y) < (p.width_m + b.load_size_m[1]) / 2.0 + 0.05:
                problems.append(f"sim.bed.load_y_m: a load at y={y} overlaps our pallet's landing spot")
        if b.hinge_depth_m <= b.thickness_m:
            problems.append("sim.bed.hinge_depth_m: must exceed sim.bed.thickness_m (the hinge sits below the slab)")
    return problems


def _fault_problems(cfg: Config) -> list[str]:
    problems = []
    f, limit = cfg.sim.faults, cfg.controller.timeout_s
    for key in ("camera_dropout_s", "camera_freeze_s", "state_dropout_s"):
        w = getattr(f, key)
        if w is not None and w[1] > limit:
            problems.append(
                f"sim.faults.{key}: window [{w[0]:g}, {w[1]:g}] ends after controller.timeout_s ({limit:g} s)"
            )
    names = [s.name for s in cfg.sensors]
    for name, sf in f.sensors.items():
        if name not in names:
            problems.append(
                f"sim.faults.sensors.{name}: no such sensor in sensors: "
                f"({', '.join(names) if names else 'sensors: is empty; the mast camera has the camera_* faults'})"
            )
        for key in ("dropout_s", "freeze_s"):
            w = getattr(sf, key)
            if w is not None and w[1] > limit:
                problems.append(f"sim.faults.sensors.{name}.{key}: window [{w[0]:g}, {w[1]:g}] ends after "
                                f"controller.timeout_s ({limit:g} s)")
    for key in ("odometry_freeze_at_s", "limit_switch_stuck_at_s"):
        at = getattr(f, key)
        if at is not None and at > limit:
            problems.append(f"sim.faults.{key}: {at:g} s is after controller.timeout_s ({limit:g} s)")
    slopes = [s * (1.0 + f.mast_slope_error) for s in cfg.truck.mast.slopes]
    if max(slopes) > 1.0:
        problems.append(
            f"sim.faults.mast_slope_error: the true inner-mast slopes {slopes} would outrun the fork (> 1)"
        )
    p, t, pm = cfg.pallet, cfg.truck.tines, cfg.sim.pallet_model
    dx, dy = f.pallet_offset_m
    if p.heel_gap_m + dx < 0.0:
        problems.append(
            f"sim.faults.pallet_offset_m: dx = {dx:g} m pushes the pallet into the backrest "
            f"(pallet.heel_gap_m = {p.heel_gap_m:g} m)"
        )
    elif f.pallet_yaw_deg != 0.0:
        yaw = math.radians(abs(f.pallet_yaw_deg))
        # the near face's corners swing towards the backrest as the pallet turns about its centre
        swing = p.width_m / 2.0 * math.sin(yaw) + p.length_m / 2.0 * (1.0 - math.cos(yaw))
        if p.heel_gap_m + dx < swing:
            problems.append(
                f"sim.faults.pallet_yaw_deg: turned {f.pallet_yaw_deg:g} deg, a near corner of the pallet would sit "
                f"{1000 * (swing - p.heel_gap_m - dx):.0f} mm inside the backrest "
                f"(give sim.faults.pallet_offset_m a dx >= {swing - p.heel_gap_m:.3f} m)"
            )
    if p.heel_gap_m + dx + p.length_m / 2.0 >= t.length_m:
        problems.append(
            f"sim.faults.pallet_offset_m: dx = {dx:g} m puts the pallet's centre beyond the tips"
        )
    if dy != 0.0:
        pocket = (pm.stringer_width_m / 2.0, p.width_m / 2.0 - pm.stringer_width_m)
        for side in (1.0, -1.0):
            centre = abs(side * t.spacing_m / 2.0 - dy)  # the tine's centre in the pallet's frame
            if not (pocket[0] < centre - t.width_m / 2.0 and centre + t.width_m / 2.0 < pocket[1]):
                problems.append(
                    f"sim.faults.pallet_offset_m: dy = {dy:g} m puts a tine outside its pocket "
                    f"(y {pocket[0]:.3f}..{pocket[1]:.3f} m from the pallet's centre line)"
                )
                break
    return problems
