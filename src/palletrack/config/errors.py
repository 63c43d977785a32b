"""Config errors: one ``key.path: reason`` line per problem."""

from __future__ import annotations

import re

from pydantic import ValidationError

__all__ = ["ConfigError", "format_validation_error"]


class ConfigError(ValueError):
    """A configuration that cannot be used. ``str(err)`` lists ``key.path: reason`` lines.

    Raised inside a model validator, its problems already name their full key path
    (``controller.lower_speed_m_s: ...``): :func:`format_validation_error` passes them on
    as they are instead of prefixing the model's location.
    """

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("invalid configuration:\n  " + "\n  ".join(self.problems))


_FIELD_PREFIX = re.compile(r"^([a-z_][a-z0-9_]*): ")


def format_validation_error(exc: ValidationError) -> list[str]:
    """The problems of a pydantic error as ``key.path: reason`` lines, one per problem."""
    problems = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"] if not isinstance(p, int))
        ctx_err = (err.get("ctx") or {}).get("error")
        if isinstance(ctx_err, ConfigError):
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
        elif err["type"] == "finite_number":
            msg = f"must be a finite number, not {err['input']!r}"
        problems.append(f"{loc or '<root>'}: {msg}")
    return problems
