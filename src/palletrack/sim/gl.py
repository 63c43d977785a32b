"""The OpenGL platform MuJoCo renders with.

MuJoCo reads ``MUJOCO_GL`` once, when it is first imported. Importing :mod:`palletrack.sim`
selects headless EGL (``MUJOCO_GL=egl``) unless the environment says otherwise, but that
only takes effect if MuJoCo was not imported before: :data:`MUJOCO_GL` is the value MuJoCo
really got, and :func:`platform_note` says so when a renderer cannot be made.
"""

from __future__ import annotations

import os
import sys

__all__ = ["MUJOCO_GL", "MUJOCO_IMPORTED_FIRST", "platform_note"]

_preset = os.environ.get("MUJOCO_GL")
#: True if mujoco was imported before palletrack.sim could choose its platform
MUJOCO_IMPORTED_FIRST = "mujoco" in sys.modules
os.environ.setdefault("MUJOCO_GL", "egl")
#: The MUJOCO_GL value MuJoCo was imported with (None: unset, MuJoCo's default GLFW)
MUJOCO_GL: str | None = _preset if (MUJOCO_IMPORTED_FIRST or _preset is not None) else "egl"


def platform_note() -> str:
    """``MUJOCO_GL=...`` as MuJoCo saw it, with a hint when it was imported too early."""
    if MUJOCO_GL is None:
        return ("MUJOCO_GL unset when mujoco was first imported, before palletrack.sim, so MuJoCo uses GLFW, "
                "which needs a display; set MUJOCO_GL=egl before importing mujoco")
    note = f"MUJOCO_GL={MUJOCO_GL}"
    return note + (" (mujoco was imported before palletrack.sim)" if MUJOCO_IMPORTED_FIRST else "")
