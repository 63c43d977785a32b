"""Loading the config tree: built-in defaults, a YAML file on top, ``key.path=value`` overrides.

:func:`load_config` layers a user file and overrides on the built-in defaults
(``palletrack/configs/default.yaml``) and turns any validation failure into one
:class:`ConfigError` whose lines name the key path and the reason.
"""

from __future__ import annotations

import copy
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml
from pydantic import ValidationError

from .errors import ConfigError, format_validation_error
from .tree import Config

__all__ = ["load_config", "apply_overrides", "config_from_tree", "config_to_yaml", "default_config_path"]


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


def config_from_tree(tree: Mapping[str, Any]) -> Config:
    """Validate a raw (already merged) tree into a :class:`Config`."""
    try:
        return Config.model_validate(tree)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc)) from None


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
