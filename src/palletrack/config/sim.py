"""Schemas of the simulator (``sim:``): actuators, contacts, scene, sensors, faults.

Pure pydantic, no MuJoCo import. These schemas sit in ``palletrack.config`` and not in
``palletrack.sim`` because the core install (no simulator) must still validate whole
config files, ``sim:`` included: a truck computer loads the same YAML files as the
simulator does. Checks that span sections (the camera's rate against the physics step,
speeds against the actuators) are in :mod:`palletrack.config.tree`.
"""

from __future__ import annotations

import math

from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from .base import ConfigModel, NonNegFloat, PosFloat, Size3, Window, window
from .errors import ConfigError

__all__ = [
    "steps_per_period",
    "LiftActuatorConfig",
    "TiltActuatorConfig",
    "ReachActuatorConfig",
    "DriveActuatorConfig",
    "LimitSwitchConfig",
    "ContactConfig",
    "PalletModelConfig",
    "CartonConfig",
    "CageConfig",
    "LoadConfig",
    "SurfaceConfig",
    "FloorConfig",
    "BedConfig",
    "CameraSimConfig",
    "TruckSensorConfig",
    "InitialStateConfig",
    "FaultConfig",
    "SimConfig",
]


def steps_per_period(physics_hz: float, rate_hz: float, key: str) -> int:
    """Physics steps in one period of ``rate_hz``; raises :class:`ConfigError` naming
    ``key`` unless the period is a whole number (>= 1) of physics steps.

    The one rate check: the config runs it on every rate when it is loaded and the
    simulator's time loop takes its step counts from it.
    """
    ratio = physics_hz / rate_hz
    n = int(round(ratio))
    if n < 1 or abs(ratio - n) > 1e-9 * ratio:
        raise ConfigError([
            f"{key}: period {1e3 / rate_hz:.4g} ms is not a whole number of physics steps of "
            f"{1e3 / physics_hz:.4g} ms (sim.physics_hz / rate = {ratio:.6g})"
        ])
    return n


class LiftActuatorConfig(ConfigModel):
    """Fork lift: a PD position servo on the carriage slide acting through a chain.

    The chain can pull the carriage up (``max_pull_n``) but can push it down by at most
    ``max_push_n`` (0: only gravity lowers the fork). The commanded lift velocity is
    integrated into the servo's reference, which reaches the servo through a first-order
    lag (``time_constant_s``), like a hydraulic valve.
    """

    kp_n_per_m: float = PosFloat
    kv_n_s_per_m: float = PosFloat
    time_constant_s: float = PosFloat
    max_pull_n: float = PosFloat
    max_push_n: float = NonNegFloat
    max_speed_m_s: float = PosFloat
    deadband_m_s: float = NonNegFloat  # |lift velocity command| below this: no motion
    carriage_mass_kg: float = PosFloat  # carriage plate and backrest (the tines come from steel density)


class TiltActuatorConfig(ConfigModel):
    """Fork tilt: a PD position servo on the tilt hinge with torque limits and a lag.

    Hydraulic imprecision: the reference moves at most ``max_rate_deg_s`` and ignores
    changes smaller than ``deadband_deg``.
    """

    kp_nm_per_rad: float = PosFloat
    kv_nm_s_per_rad: float = NonNegFloat  # D of the servo (subject to the torque limit)
    joint_damping_nm_s_per_rad: float = NonNegFloat  # hydraulic flow resistance, always on
    armature_kg_m2: float = NonNegFloat  # reflected inertia of cylinder and oil
    time_constant_s: float = PosFloat
    max_torque_nm: float = PosFloat
    max_rate_deg_s: float = PosFloat
    deadband_deg: float = NonNegFloat


class ReachActuatorConfig(ConfigModel):
    """Reach carriage: a PD servo holding the reach where the scenario put it."""

    kp_n_per_m: float = PosFloat
    kv_n_s_per_m: float = PosFloat
    max_force_n: float = PosFloat
    mass_kg: float = PosFloat


class DriveActuatorConfig(ConfigModel):
    """Chassis drive: a velocity servo on the chassis slide (force = kv * (v_ref - v))."""

    kv_n_s_per_m: float = PosFloat
    time_constant_s: float = PosFloat
    max_force_n: float = PosFloat
    max_speed_m_s: float = PosFloat
    chassis_mass_kg: float = PosFloat


class LimitSwitchConfig(ConfigModel):
    """The load switch at the heel of the fork: a touch zone on the tines' top surface."""

    zone_length_m: float = PosFloat  # from the heel along the tines
    threshold_n: float = PosFloat  # summed normal force on both zones that turns it on


class ContactConfig(ConfigModel):
    """Solver and contact settings. Friction coefficients are per material pair: MuJoCo
    takes the friction of the geom with the higher priority (tines and surfaces win over
    the pallet)."""

    integrator: Literal["implicitfast", "implicit", "discrete", "Euler", "RK4"]
    cone: Literal["elliptic", "pyramidal"]
    impratio: float = Field(ge=1.0)
    solver: Literal["Newton", "CG", "PGS"]
    solver_iterations: int = Field(ge=1, le=1000)
    solver_tolerance: float = Field(gt=0.0, lt=1e-3)
    solref_time_s: float = PosFloat  # contact stiffness: time constant of the soft contact
    tine_solref_time_s: float = PosFloat  # softer for tine contacts (the tines have priority)
    tine_friction: float = PosFloat  # steel tine on the pallet's wood
    surface_friction: float = PosFloat  # pallet (and anything else) on the target surface
    load_friction: float = PosFloat  # cabbages among themselves and on the cage
    ground_friction: float = PosFloat


class PalletModelConfig(ConfigModel):
    """How the JIS T11 pallet (sizes from ``pallet``) is cut into box geoms.

    Top deck: ``top_boards`` boards across the tines, evenly spaced, end boards flush
    with the pallet's faces; three stringers along the tines (between them the pockets);
    bottom deck: ``bottom_boards`` boards across the tines, end boards flush.
    """

    top_boards: int = Field(ge=2, le=20)
    top_board_width_m: float = PosFloat
    bottom_boards: int = Field(ge=2, le=10)
    bottom_board_width_m: float = PosFloat
    stringer_width_m: float = PosFloat


class CartonConfig(ConfigModel):
    size_m: Size3  # x (along the tines), y, z
    mass_kg: float = PosFloat
    # a carton that leans back on its pallet (about its near bottom edge, its far edge lifting)
    # by lean_deg, at a constant rate from lean_start_s (simulated time) over lean_duration_s
    lean_deg: float = Field(default=0.0, ge=-5.0, le=5.0)
    lean_start_s: float = Field(default=0.0, ge=0.0)
    lean_duration_s: float = Field(default=1.0, gt=0.0)

    def lean_at(self, t: float) -> float:
        """The lean (rad) at simulated time ``t``."""
        f = min(max((t - self.lean_start_s) / self.lean_duration_s, 0.0), 1.0)
        return math.radians(self.lean_deg) * f


class CageConfig(ConfigModel):
    """A thin-walled mesh cage strapped to the pallet, holding free cabbages."""

    size_m: Size3  # outer size: x, y, z
    wall_thickness_m: float = PosFloat
    mass_kg: float = PosFloat
    cabbages: int = Field(ge=1, le=200)
    cabbage_semi_axes_m: Size3  # ellipsoid semi-axes before jitter
    cabbage_mass_kg: float = PosFloat
    size_jitter: float = Field(ge=0.0, le=0.3)  # relative, uniform, per cabbage (seeded)


class LoadConfig(ConfigModel):
    kind: Literal["none", "carton", "cabbage_cage"]
    carton: CartonConfig
    cage: CageConfig


class SurfaceConfig(ConfigModel):
    """The target surface in front of the truck.

    ``direction``: ``up`` means the surface rises away from the truck (its pitch in o is
    negative, the fork needs a negative tilt to lie parallel); ``down`` means it falls away
    (positive pitch, positive tilt).
    """

    kind: Literal["floor", "bed"]
    direction: Literal["up", "down"]
    near_edge_x_m: float  # x of the surface's near edge, in o at the start with chassis_x_m = 0


class FloorConfig(ConfigModel):
    """A fixed slab (mock storage area) inclined by ``angle_deg`` in ``surface.direction``."""

    angle_deg: float = Field(ge=0.0, le=15.0)
    height_m: float = NonNegFloat  # height of the surface at its near edge
    length_m: float = PosFloat  # along x
    width_m: float = PosFloat  # along y
    thickness_m: float = PosFloat


class BedConfig(ConfigModel):
    """A truck bed on its suspension: a slab on a hinge (axis along y, below the bed) with a
    torsional spring and damper. The spring is computed so that the bed leans
    ``angle_with_loads_deg`` (in ``surface.direction``) with the loads listed here standing on
    it, and ``angle_with_pallet_deg`` once our pallet with its load rests at its landing spot.
    """

    height_m: float = PosFloat  # height of the bed surface above the ground when level
    width_m: float = PosFloat  # along x (across the truck)
    length_m: float = PosFloat  # along y
    thickness_m: float = PosFloat
    mass_kg: float = PosFloat
    hinge_offset_m: float = PosFloat  # horizontal distance from the pallet's landing centre to the hinge
    hinge_depth_m: float = PosFloat  # hinge below the bed's surface
    angle_with_loads_deg: float = Field(ge=0.0, le=10.0)
    angle_with_pallet_deg: float = Field(ge=0.0, le=10.0)
    load_mass_kg: float = PosFloat
    load_size_m: Size3
    load_y_m: tuple[float, ...]  # y of each load already on the bed (our pallet lands at y = 0)
    calibration_mass_kg: float | None = Field(default=None, gt=0.0)  # None: our pallet + load
    damping_ratio: float = Field(gt=0.0, le=5.0)
    range_deg: float = Field(gt=0.0, le=20.0)

    @model_validator(mode="after")
    def _angles(self) -> "BedConfig":
        if self.angle_with_pallet_deg <= self.angle_with_loads_deg:
            raise ValueError("angle_with_pallet_deg: must exceed angle_with_loads_deg (the bed sinks under our pallet)")
        if self.angle_with_pallet_deg >= self.range_deg:
            raise ValueError("range_deg: must exceed angle_with_pallet_deg")
        return self


class CameraSimConfig(ConfigModel):
    """Simulated depth camera: backend and Azure-Kinect-like noise.

    Depth noise is Gaussian along the ray with sigma = ``noise_sigma_m`` +
    ``noise_sigma_fraction`` * depth; ``invalid_fraction`` of the pixels are dropped at
    random; pixels outside ``camera.depth_range_m`` or hitting nothing are invalid (NaN);
    ``nfov_mask``: pixels outside the Azure Kinect's hexagonal NFOV illumination are invalid
    too (:data:`palletrack.sim.camera.NFOV_HEXAGON`). ``configs/k4a-noise.yaml`` is the preset
    measured on a real recording (docs/record.md).
    ``backend``: ``renderer`` (OpenGL depth, EGL headless), ``raycast`` (mj_multiRay, no GL)
    or ``auto`` (renderer, falling back to ray casting when no GL context can be made).
    """

    backend: Literal["auto", "renderer", "raycast"]
    raycast_threads: int = Field(ge=1, le=64)  # mj_multiRay releases the GIL: rays split across threads
    noise_sigma_m: float = NonNegFloat
    noise_sigma_fraction: float = NonNegFloat
    invalid_fraction: float = Field(ge=0.0, lt=1.0)
    nfov_mask: bool


class TruckSensorConfig(ConfigModel):
    """Noise of the truck state the truck reports (Gaussian, per sample)."""

    fork_height_noise_m: float = NonNegFloat
    reach_noise_m: float = NonNegFloat
    tilt_noise_deg: float = NonNegFloat
    odometry_noise_fraction: float = NonNegFloat  # sigma of each increment, relative to the travel
    odometry_slip_fraction: float = Field(ge=-0.5, le=0.5)  # systematic: reported = true * (1 - slip)


class InitialStateConfig(ConfigModel):
    """Where an episode starts: pallet raised above the surface, ready to unload."""

    pallet_clearance_m: float = Field(gt=0.0, le=1.5)  # lowest point of the pallet's bottom above the surface
    tilt_deg: float
    reach_m: float = NonNegFloat
    chassis_x_m: float  # chassis offset along x of the world (the surface stays put)


_Offset = Annotated[float, Field(ge=-0.5, le=0.5)]  # m
_Turn = Annotated[float, Field(ge=-10.0, le=10.0)]  # deg


class SensorFaultConfig(ConfigModel):
    """Faults of one sensor of ``sensors:`` (``sim.faults.sensors.<name>``): ``dropout_s``
    (no frames in the window), ``freeze_s`` (its last cloud before the window repeated with
    new stamps), and a mount the controller does not know about: the true sensor sits
    ``xyz_error_m`` further (in its link) and is turned by ``rpy_error_deg`` more than its
    configured ``mount``."""

    dropout_s: Window | None = None
    freeze_s: Window | None = None
    xyz_error_m: tuple[_Offset, _Offset, _Offset] = (0.0, 0.0, 0.0)
    rpy_error_deg: tuple[_Turn, _Turn, _Turn] = (0.0, 0.0, 0.0)

    _windows = field_validator("dropout_s", "freeze_s")(lambda v: window(v))


class FaultConfig(ConfigModel):
    """Faults the simulator injects (all off by default). Times are simulated seconds from
    the run's start; a window is ``[start, end]``.

    Sensor faults:

    - ``odometry_freeze_at_s``: from this time the reported odometry stops changing;
    - ``odometry_scale``: reported odometry travel = true travel * scale (on top of
      ``sim.sensors.odometry_slip_fraction``);
    - ``limit_switch_stuck`` (``"on"`` | ``"off"`` | null) from ``limit_switch_stuck_at_s``;
    - ``camera_dropout_s``: no frames in the window; ``camera_freeze_s``: the last image
      before the window repeated with new stamps; ``camera_latency_s``: a frame captured at
      t reaches the controller at t + latency, still stamped t;
    - ``state_dropout_s``: no truck state in the window; ``state_clock_offset_s``: added to
      the truck's own stamps (``ForkState.truck_stamp``) only;
    - ``tilt_sensor_bias_deg``: added to the reported tilt;
    - ``sensors``: per sensor of ``sensors:`` by name, its own dropout, freeze and mount
      error (:class:`SensorFaultConfig`); the ``camera_*`` keys above are the mast camera's
      (with ``sensors:`` set, ``camera_dropout_s`` silences the first sensor).

    Calibration errors the controller does not know about (the simulated world is built
    with them, the controller's config keeps the nominal values):

    - ``camera_pitch_error_deg`` (more pitch down), ``camera_xyz_error_m`` (in the
      inner-mast frame): the true camera mount is off by this;
    - ``mast_slope_error``: the true inner-mast slopes are ``truck.mast.slopes`` *
      (1 + this) (relative; free lift stays free);
    - ``pallet_offset_m`` ``[dx, dy]``: the pallet sits this much further out along the tines
      (dx > 0: not pushed fully on) and to the left (dy) than configured;
      ``pallet_yaw_deg``: and turned by this about z.
    """

    odometry_freeze_at_s: float | None = Field(ge=0.0)
    odometry_scale: float = Field(ge=0.0, le=10.0)
    limit_switch_stuck: Literal["on", "off"] | None
    limit_switch_stuck_at_s: float = NonNegFloat
    camera_dropout_s: Window | None
    camera_freeze_s: Window | None
    camera_latency_s: float = Field(ge=0.0, le=10.0)
    state_dropout_s: Window | None
    state_clock_offset_s: float
    tilt_sensor_bias_deg: float = Field(ge=-10.0, le=10.0)
    camera_pitch_error_deg: float = Field(ge=-10.0, le=10.0)
    camera_xyz_error_m: tuple[float, float, float]
    mast_slope_error: float = Field(ge=-0.5, le=0.5)
    pallet_offset_m: tuple[float, float]
    pallet_yaw_deg: float = Field(ge=-5.0, le=5.0)
    sensors: dict[str, SensorFaultConfig] = Field(default_factory=dict)

    @field_validator("limit_switch_stuck", mode="before")
    @classmethod
    def _yaml_on_off(cls, v):
        # YAML 1.1 reads a bare on/off as a boolean
        if v is True:
            return "on"
        if v is False:
            return "off"
        return v

    @field_validator("camera_dropout_s", "camera_freeze_s", "state_dropout_s")
    @classmethod
    def _window(cls, v: Window | None) -> Window | None:
        return window(v)

    @field_validator("camera_xyz_error_m")
    @classmethod
    def _xyz(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(abs(c) > 0.5 for c in v):
            raise ValueError("each component must lie within +-0.5 m")
        return v

    @field_validator("pallet_offset_m")
    @classmethod
    def _offset(cls, v: tuple[float, float]) -> tuple[float, float]:
        if any(abs(c) > 0.5 for c in v):
            raise ValueError("each component must lie within +-0.5 m")
        return v


class SimConfig(ConfigModel):
    """Dynamics simulation (MuJoCo adapter) settings.

    Rates: the physics runs at ``physics_hz``; the controller at ``control_hz``; the truck
    reports its state at ``truck_state_hz``; the camera runs at ``camera.rate_hz``. Every
    period must be a whole number of physics steps (:func:`steps_per_period`, the one check).

    ``tracker_latency_s``: how long after its frame an estimate becomes available to the
    controller in simulated time (None: the tracker's measured compute time).
    ``faults``: sensor and calibration faults injected by the simulator (all off by default).
    """

    physics_hz: float = Field(gt=0.0, le=10000.0)
    control_hz: float = Field(gt=0.0, le=1000.0)
    truck_state_hz: float = Field(gt=0.0, le=1000.0)
    settle_s: float = NonNegFloat  # at most this much physics before t = 0, so contacts and loads settle
    min_settle_s: float = NonNegFloat
    settle_speed_m_s: float = PosFloat  # settled: free bodies slower than this for 0.2 s
    touchdown_force_n: float = PosFloat  # pallet-surface force that counts as touching down
    contact: ContactConfig
    lift: LiftActuatorConfig
    tilt: TiltActuatorConfig
    reach: ReachActuatorConfig
    drive: DriveActuatorConfig
    limit_switch: LimitSwitchConfig
    pallet_model: PalletModelConfig
    load: LoadConfig
    surface: SurfaceConfig
    floor: FloorConfig
    bed: BedConfig
    camera: CameraSimConfig
    sensors: TruckSensorConfig
    initial: InitialStateConfig

    tracker_latency_s: float | None = Field(ge=0.0)  # None: the measured compute time
    faults: FaultConfig

    @model_validator(mode="after")
    def _rates(self) -> "SimConfig":
        problems = []
        for key in ("control_hz", "truck_state_hz"):
            try:
                steps_per_period(self.physics_hz, getattr(self, key), f"sim.{key}")
            except ConfigError as exc:
                problems.extend(exc.problems)
        if self.truck_state_hz > self.control_hz:
            problems.append("sim.truck_state_hz: must not exceed sim.control_hz (states arrive at control steps)")
        if self.min_settle_s > self.settle_s:
            problems.append("sim.min_settle_s: must not exceed sim.settle_s")
        if self.physics_hz < 2 * self.control_hz:
            problems.append("sim.physics_hz: must be at least twice sim.control_hz")
        if problems:
            raise ConfigError(problems)
        return self
