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
    max_invalid_frames: int = Field(ge=1)
    stale_timeout_s: float = PosFloat
    max_roll_deg: float = PosFloat
    timeout_s: float = PosFloat

    @property
    def tilt_threshold(self) -> float:
        return math.radians(self.tilt_threshold_deg)

    @property
    def max_roll(self) -> float:
        return math.radians(self.max_roll_deg)


class SimConfig(_Model):
    """Dynamics simulation (MuJoCo adapter) settings."""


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
