"""MuJoCo name lookups that fail loudly.

``mujoco.mj_name2id`` returns -1 for a name the model does not have, and -1 indexes the
last element of every array: a typo would read some other body's pose. Every lookup in
the simulator goes through :func:`require_id`, once, when the model is built or wrapped.
"""

from __future__ import annotations

import mujoco

__all__ = ["MissingName", "require_id"]


class MissingName(KeyError):
    """The compiled model has no object of this kind and name."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


def require_id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    """The id of ``name`` among the objects of ``kind``; raises :class:`MissingName`."""
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        label = kind.name.removeprefix("mjOBJ_").lower()
        raise MissingName(f"the MuJoCo model has no {label} named {name!r}")
    return int(i)
