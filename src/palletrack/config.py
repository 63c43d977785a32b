"""The validated configuration tree.

One pydantic model per subsystem, every model ``extra="forbid"``; loaded from YAML by
:func:`load_config`, which layers a user file and ``key.path=value`` overrides on the
built-in defaults (``palletrack/configs/default.yaml``) and turns any validation
failure into one :class:`ConfigError` whose lines name the key path and the reason.

YAML keys carry their unit (``_m``, ``_deg``, ``_hz``, ``_kg``, ``_s``); the models expose
radian values through properties (``truck.tilt_range``) so code stays SI/radians.
"""

from __future__ import annotations

import copy
import re
import math
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Literal, Mapping

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

__all__ = [
    "ConfigError",
    "Config",
    "TruckConfig",
    "CameraConfig",
    "PalletConfig",
    "TrackerConfig",
    "ControllerConfig",
    "SimConfig",
    "load_config",
    "default_config_path",
    "apply_overrides",
    "config_to_yaml",
]


class ConfigError(ValueError):
    """A configuration that cannot be used. ``str(err)`` lists ``key.path: reason`` lines."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("invalid configuration:\n  " + "\n  ".join(self.problems))


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


Range = tuple[float, float]


def _ordered(value: Range) -> Range:
    lo, hi = value
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError("bounds must be finite")
    if not lo < hi:
        raise ValueError("lower bound must be < upper bound")
    return value


PosFloat = Field(gt=0.0, allow_inf_nan=False)
NonNegFloat = Field(ge=0.0, allow_inf_nan=False)


class MastConfig(_Model):
    """Inner-mast height as a two-segment piecewise-linear function of fork height."""

    breakpoint_m: float = Field(ge=0.0, allow_inf_nan=False)
    slopes: tuple[float, float]

    @field_validator("slopes")
    @classmethod
    def _slopes(cls, v: tuple[float, float]) -> tuple[float, float]:
        if any(not math.isfinite(s) or s < 0.0 or s > 1.0 for s in v):
            raise ValueError("each slope must lie in [0, 1] (the inner mast never outruns the fork)")
        if v[0] == v[1] == 0.0:
            raise ValueError("at least one slope must be > 0")
        return v


class CameraMountConfig(_Model):
    xyz_m: tuple[float, float, float]
    pitch_down_deg: float = Field(ge=0.0, le=90.0)
    roll_deg: float = Field(default=0.0, ge=-45.0, le=45.0)
    yaw_deg: float = Field(default=0.0, ge=-45.0, le=45.0)


class TineConfig(_Model):
    length_m: float = PosFloat
    width_m: float = PosFloat
    thickness_m: float = PosFloat
    spacing_m: float = PosFloat

    @model_validator(mode="after")
    def _no_overlap(self) -> "TineConfig":
        if self.spacing_m <= self.width_m:
            raise ValueError("spacing_m: must exceed width_m (the two tines would overlap)")
        return self


class TruckConfig(_Model):
    reach_base_x_m: float
    reach_range_m: Range
    fork_height_range_m: Range
    tilt_range_deg: Range
    heel_x_m: float
    tilt_axis_from_heel_m: tuple[float, float]
    mast: MastConfig
    camera_mount: CameraMountConfig
    tines: TineConfig

    @field_validator("reach_range_m", "fork_height_range_m", "tilt_range_deg")
    @classmethod
    def _ranges(cls, v: Range) -> Range:
        return _ordered(v)

    @field_validator("tilt_range_deg")
    @classmethod
    def _tilt_sane(cls, v: Range) -> Range:
        if v[0] < -30.0 or v[1] > 30.0:
            raise ValueError("fork tilt beyond +-30 deg is not a forklift")
        return v

    @property
    def tilt_range(self) -> Range:
        """Tilt range in radians."""
        return (math.radians(self.tilt_range_deg[0]), math.radians(self.tilt_range_deg[1]))


class CameraConfig(_Model):
    width_px: int = Field(gt=0)
    height_px: int = Field(gt=0)
    hfov_deg: float = Field(gt=0.0, lt=180.0)
    vfov_deg: float = Field(gt=0.0, lt=180.0)
    depth_range_m: Range
    rate_hz: float = Field(gt=0.0, le=30.0)

    @field_validator("depth_range_m")
    @classmethod
    def _positive(cls, v: Range) -> Range:
        _ordered(v)
        if v[0] <= 0.0:
            raise ValueError("minimum depth must be > 0")
        return v


class PalletConfig(_Model):
    length_m: float = PosFloat
    width_m: float = PosFloat
    height_m: float = PosFloat
    deck_thickness_m: float = PosFloat
    fork_opening_m: float = PosFloat
    mass_kg: float = PosFloat
    heel_gap_m: float = NonNegFloat

    @model_validator(mode="after")
    def _stack(self) -> "PalletConfig":
        stack = 2 * self.deck_thickness_m + self.fork_opening_m
        if abs(stack - self.height_m) > 1e-3:
            raise ValueError(
                f"height_m: {self.height_m} must equal two decks plus the fork opening ({stack:.4f})"
            )
        return self


class TrackerConfig(_Model):
    num_points: int = Field(gt=0)
    min_points: int = Field(gt=0)
    seed: int = 0
    crop_above_top_m: float = PosFloat
    crop_below_top_m: float = NonNegFloat
    crop_margin_m: float = NonNegFloat
    num_threads: int = Field(ge=1, le=64)
    num_measured_points: int = Field(gt=0)
    track_margin_m: float = NonNegFloat
    denoise_jump_m: float = NonNegFloat
    denoise_min_support: int = Field(ge=1, le=9)
    registration_type: Literal["GICP", "PLANE_ICP"]
    locked_dofs: tuple[Literal["roll", "pitch", "yaw", "x", "y", "z"], ...]
    coarse_max_correspondence_m: float = PosFloat
    fine_max_correspondence_m: float = PosFloat
    robust_scale_m: float = PosFloat
    coarse_num_points: int = Field(ge=0)
    max_iterations: int = Field(ge=1, le=1000)
    rotation_epsilon_deg: float = PosFloat
    translation_epsilon_m: float = PosFloat
    num_neighbors: int = Field(ge=5, le=100)
    min_fitness: float = Field(ge=0.0, le=1.0)
    max_correction_m: float = PosFloat
    max_correction_deg: float = Field(gt=0.0, le=90.0)
    warm_start: bool

    @model_validator(mode="after")
    def _min_le_num(self) -> "TrackerConfig":
        if self.min_points > self.num_points:
            raise ValueError("min_points: must be <= num_points")
        if self.min_points > self.num_measured_points:
            raise ValueError("min_points: must be <= num_measured_points")
        if self.fine_max_correspondence_m > self.coarse_max_correspondence_m:
            raise ValueError("fine_max_correspondence_m: must be <= coarse_max_correspondence_m")
        if self.locked_dofs and self.registration_type != "PLANE_ICP":
            raise ValueError("locked_dofs: only the PLANE_ICP solver can lock degrees of freedom; use [] with GICP")
        if len(set(self.locked_dofs)) >= 6:
            raise ValueError("locked_dofs: at least one degree of freedom must stay free")
        return self

    @property
    def rotation_epsilon(self) -> float:
        return math.radians(self.rotation_epsilon_deg)

    @property
    def max_correction(self) -> float:
        return math.radians(self.max_correction_deg)


class ControllerConfig(_Model):
    tilt_threshold_deg: float = Field(gt=0.0, le=5.0)
    lower_speed_m_s: float = PosFloat
    withdraw_speed_m_s: float = PosFloat
    withdraw_kp: float = PosFloat
    clear_margin_m: float = NonNegFloat
    release_extra_descent_m: float = NonNegFloat
    max_descent_m: float = PosFloat
    stall_timeout_s: float = PosFloat
    stall_min_motion_m: float = PosFloat
    alternate_tilt_and_height: bool = False
    tilt_settle_deg: float = PosFloat
    aligned_frames_required: int = Field(ge=1)
    max_invalid_frames: int = Field(ge=1)
    stale_timeout_s: float = PosFloat
    camera_timeout_s: float = PosFloat
    max_roll_deg: float = PosFloat
    witness_height_m: float = PosFloat
    witness_release_m: float = PosFloat
    witness_timeout_s: float = PosFloat
    timeout_s: float = PosFloat

    @property
    def tilt_threshold(self) -> float:
        return math.radians(self.tilt_threshold_deg)

    @property
    def max_roll(self) -> float:
        return math.radians(self.max_roll_deg)

    @property
    def tilt_settle(self) -> float:
        return math.radians(self.tilt_settle_deg)


class LiftActuatorConfig(_Model):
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


class TiltActuatorConfig(_Model):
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


class ReachActuatorConfig(_Model):
    """Reach carriage: a PD servo holding the reach where the scenario put it."""

    kp_n_per_m: float = PosFloat
    kv_n_s_per_m: float = PosFloat
    max_force_n: float = PosFloat
    mass_kg: float = PosFloat


class DriveActuatorConfig(_Model):
    """Chassis drive: a velocity servo on the chassis slide (force = kv * (v_ref - v))."""

    kv_n_s_per_m: float = PosFloat
    time_constant_s: float = PosFloat
    max_force_n: float = PosFloat
    max_speed_m_s: float = PosFloat
    chassis_mass_kg: float = PosFloat


class LimitSwitchConfig(_Model):
    """The load switch at the heel of the fork: a touch zone on the tines' top surface."""

    zone_length_m: float = PosFloat  # from the heel along the tines
    threshold_n: float = PosFloat  # summed normal force on both zones that turns it on


class ContactConfig(_Model):
    """Solver and contact settings. Friction coefficients are per material pair: MuJoCo
    takes the friction of the geom with the higher priority (tines and surfaces win over
    the pallet)."""

    integrator: Literal["implicitfast", "implicit", "discrete", "Euler", "RK4"]
    cone: Literal["elliptic", "pyramidal"]
    impratio: float = Field(ge=1.0, allow_inf_nan=False)
    solver: Literal["Newton", "CG", "PGS"]
    solver_iterations: int = Field(ge=1, le=1000)
    solver_tolerance: float = Field(gt=0.0, lt=1e-3)
    solref_time_s: float = PosFloat  # contact stiffness: time constant of the soft contact
    tine_solref_time_s: float = PosFloat  # softer for tine contacts (the tines have priority)
    tine_friction: float = PosFloat  # steel tine on the pallet's wood
    surface_friction: float = PosFloat  # pallet (and anything else) on the target surface
    load_friction: float = PosFloat  # cabbages among themselves and on the cage
    ground_friction: float = PosFloat


class PalletModelConfig(_Model):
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


class CartonConfig(_Model):
    size_m: tuple[float, float, float]  # x (along the tines), y, z
    mass_kg: float = PosFloat

    @field_validator("size_m")
    @classmethod
    def _positive(cls, v):
        if any(not math.isfinite(s) or s <= 0 for s in v):
            raise ValueError("sizes must be finite and > 0")
        return v


class CageConfig(_Model):
    """A thin-walled mesh cage strapped to the pallet, holding free cabbages."""

    size_m: tuple[float, float, float]  # outer size: x, y, z
    wall_thickness_m: float = PosFloat
    mass_kg: float = PosFloat
    cabbages: int = Field(ge=1, le=200)
    cabbage_semi_axes_m: tuple[float, float, float]  # ellipsoid semi-axes before jitter
    cabbage_mass_kg: float = PosFloat
    size_jitter: float = Field(ge=0.0, le=0.3)  # relative, uniform, per cabbage (seeded)

    @field_validator("size_m", "cabbage_semi_axes_m")
    @classmethod
    def _positive(cls, v):
        if any(not math.isfinite(s) or s <= 0 for s in v):
            raise ValueError("sizes must be finite and > 0")
        return v


class LoadConfig(_Model):
    kind: Literal["none", "carton", "cabbage_cage"]
    carton: CartonConfig
    cage: CageConfig


class SurfaceConfig(_Model):
    """The target surface in front of the truck.

    ``direction``: ``up`` means the surface rises away from the truck (its pitch in o is
    negative, the fork needs a negative tilt to lie parallel); ``down`` means it falls away
    (positive pitch, positive tilt).
    """

    kind: Literal["floor", "bed"]
    direction: Literal["up", "down"]
    near_edge_x_m: float  # x of the surface's near edge, in o at the start with chassis_x_m = 0


class FloorConfig(_Model):
    """A fixed slab (mock storage area) inclined by ``angle_deg`` in ``surface.direction``."""

    angle_deg: float = Field(ge=0.0, le=15.0)
    height_m: float = NonNegFloat  # height of the surface at its near edge
    length_m: float = PosFloat  # along x
    width_m: float = PosFloat  # along y
    thickness_m: float = PosFloat


class BedConfig(_Model):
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
    load_size_m: tuple[float, float, float]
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


class CameraSimConfig(_Model):
    """Simulated depth camera: backend and Azure-Kinect-like noise.

    Depth noise is Gaussian along the ray with sigma = ``noise_sigma_m`` +
    ``noise_sigma_fraction`` * depth; ``invalid_fraction`` of the pixels are dropped at
    random; pixels outside ``camera.depth_range_m`` or hitting nothing are invalid (NaN).
    ``backend``: ``renderer`` (OpenGL depth, EGL headless), ``raycast`` (mj_multiRay, no GL)
    or ``auto`` (renderer, falling back to ray casting when no GL context can be made).
    """

    backend: Literal["auto", "renderer", "raycast"]
    raycast_threads: int = Field(ge=1, le=64)  # mj_multiRay releases the GIL: rays split across threads
    noise_sigma_m: float = NonNegFloat
    noise_sigma_fraction: float = NonNegFloat
    invalid_fraction: float = Field(ge=0.0, lt=1.0)


class TruckSensorConfig(_Model):
    """Noise of the truck state the truck reports (Gaussian, per sample)."""

    fork_height_noise_m: float = NonNegFloat
    reach_noise_m: float = NonNegFloat
    tilt_noise_deg: float = NonNegFloat
    odometry_noise_fraction: float = NonNegFloat  # sigma of each increment, relative to the travel
    odometry_slip_fraction: float = Field(ge=-0.5, le=0.5)  # systematic: reported = true * (1 - slip)


class InitialStateConfig(_Model):
    """Where an episode starts: pallet raised above the surface, ready to unload."""

    pallet_clearance_m: float = Field(gt=0.0, le=1.5)  # lowest point of the pallet's bottom above the surface
    tilt_deg: float
    reach_m: float = NonNegFloat
    chassis_x_m: float  # chassis offset along x of the world (the surface stays put)


class SimConfig(_Model):
    """Dynamics simulation (MuJoCo adapter) settings.

    Rates: the physics runs at ``physics_hz``; the controller at ``control_hz``; the truck
    reports its state at ``truck_state_hz``; the camera runs at ``camera.rate_hz``. Every
    period must be a whole number of physics steps.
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

    @model_validator(mode="after")
    def _rates(self) -> "SimConfig":
        problems = []
        for key in ("control_hz", "truck_state_hz"):
            ratio = self.physics_hz / getattr(self, key)
            if abs(ratio - round(ratio)) > 1e-9 * ratio:
                problems.append(
                    f"sim.{key}: period must be a whole number of physics steps "
                    f"(sim.physics_hz / {key} = {ratio:.6g})"
                )
        if self.truck_state_hz > self.control_hz:
            problems.append("sim.truck_state_hz: must not exceed sim.control_hz (states arrive at control steps)")
        if self.min_settle_s > self.settle_s:
            problems.append("sim.min_settle_s: must not exceed sim.settle_s")
        if self.physics_hz < 2 * self.control_hz:
            problems.append("sim.physics_hz: must be at least twice sim.control_hz")
        if problems:
            raise _CrossFieldError(problems)
        return self


class Config(_Model):
    truck: TruckConfig
    camera: CameraConfig
    pallet: PalletConfig
    tracker: TrackerConfig
    controller: ControllerConfig
    sim: SimConfig

    @model_validator(mode="after")
    def _cross(self) -> "Config":
        problems = []
        if self.truck.tines.thickness_m >= self.pallet.fork_opening_m:
            problems.append(
                "truck.tines.thickness_m: tines must be thinner than pallet.fork_opening_m "
                f"({self.truck.tines.thickness_m} >= {self.pallet.fork_opening_m})"
            )
        if self.truck.tines.spacing_m + self.truck.tines.width_m > self.pallet.width_m:
            problems.append("truck.tines.spacing_m: the tines stick out of the pallet's width")
        if problems:
            raise _CrossFieldError(problems)
        return self


class _CrossFieldError(ValueError):
    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("; ".join(problems))


def default_config_path() -> Path:
    return Path(str(resources.files("palletrack") / "configs" / "default.yaml"))


def _deep_merge(base: dict, top: Mapping) -> dict:
    out = copy.deepcopy(base)
    for key, value in top.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def apply_overrides(tree: dict, overrides: Iterable[str] | Mapping[str, Any]) -> dict:
    """Return a copy of a raw config tree with ``key.path=value`` overrides applied.

    Values are parsed as YAML (``--set truck.tilt_range_deg=[-5,5]``). A path whose
    intermediate key is not a section raises :class:`ConfigError`; unknown leaf keys are
    left for validation, which rejects them by name.
    """
    items: list[tuple[str, Any]] = []
    if isinstance(overrides, Mapping):
        items = list(overrides.items())
    else:
        for text in overrides:
            if "=" not in text:
                raise ConfigError([f"{text}: override must look like key.path=value"])
            key, raw = text.split("=", 1)
            try:
                items.append((key.strip(), yaml.safe_load(raw)))
            except yaml.YAMLError as exc:
                raise ConfigError([f"{key.strip()}: cannot parse value {raw!r}: {exc}"]) from None
    out = copy.deepcopy(tree)
    for key, value in items:
        parts = key.split(".")
        if not all(parts):
            raise ConfigError([f"{key}: empty key in path"])
        node = out
        for i, part in enumerate(parts[:-1]):
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            if not isinstance(nxt, dict):
                raise ConfigError([f"{'.'.join(parts[: i + 1])}: is a value, not a section"])
            node = nxt
        node[parts[-1]] = value
    return out


_FIELD_PREFIX = re.compile(r"^([a-z_][a-z0-9_]*): ")


def _format_errors(exc: ValidationError) -> list[str]:
    problems = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"] if not isinstance(p, int))
        ctx_err = (err.get("ctx") or {}).get("error")
        if isinstance(ctx_err, _CrossFieldError):
            problems.extend(ctx_err.problems)
            continue
        msg = err["msg"]
        for prefix in ("Value error, ", "Assertion failed, "):
            if msg.startswith(prefix):
                msg = msg[len(prefix):]
        # Model-level validators name their field first: "field_name: reason".
        m = _FIELD_PREFIX.match(msg)
        if m and err["type"] == "value_error":
            loc = f"{loc}.{m.group(1)}" if loc else m.group(1)
            msg = msg[m.end():]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "missing":
            msg = "missing key"
        problems.append(f"{loc or '<root>'}: {msg}")
    return problems


def config_from_tree(tree: Mapping[str, Any]) -> Config:
    """Validate a raw (already merged) tree into a :class:`Config`."""
    try:
        return Config.model_validate(tree)
    except ValidationError as exc:
        raise ConfigError(_format_errors(exc)) from None


def _read_yaml(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError([f"{path}: cannot read config file: {exc.strerror or exc}"]) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError([f"{path}: not valid YAML: {exc}"]) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError([f"{path}: top level must be a mapping of sections"])
    return data


def load_config(
    path: str | Path | None = None,
    overrides: Iterable[str] | Mapping[str, Any] = (),
) -> Config:
    """Load the config tree.

    ``path=None`` gives the built-in defaults. A file is layered on the defaults, so it
    only needs the keys it changes; ``overrides`` (``["controller.tilt_threshold_deg=0.3"]``
    or a mapping) are applied last. Raises :class:`ConfigError` naming every bad key.
    """
    tree = _read_yaml(default_config_path())
    if path is not None:
        tree = _deep_merge(tree, _read_yaml(Path(path)))
    tree = apply_overrides(tree, overrides)
    return config_from_tree(tree)


def config_to_yaml(cfg: Config) -> str:
    """The effective config as YAML (written next to every result)."""
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
