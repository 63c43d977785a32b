"""The validated configuration tree.

One pydantic model per subsystem, every model frozen, ``extra="forbid"`` and finite
floats only; loaded from YAML by :func:`load_config`, which layers a user file and
``key.path=value`` overrides on the built-in defaults and reports every problem as one
``key.path: reason`` line in a :class:`ConfigError`.

- :mod:`.errors`: :class:`ConfigError` and the formatting of validation errors;
- :mod:`.base`: the model base and shared field types;
- :mod:`.core`: truck, camera, pallet, tracker and controller schemas;
- :mod:`.sensors`: the ``sensors:`` list (depth cameras and LiDARs anywhere on the truck);
- :mod:`.sim`: the simulator's schemas (pure pydantic, no MuJoCo), the rate check;
- :mod:`.tree`: the root :class:`Config` and the checks spanning sections;
- :mod:`.loader`: :func:`load_config`, overrides, YAML in and out.
"""

from . import core, loader, sensors, sim
from .core import *  # noqa: F401,F403 (the schemas of the core)
from .errors import ConfigError
from .loader import *  # noqa: F401,F403
from .sensors import *  # noqa: F401,F403 (sensors:)
from .sim import *  # noqa: F401,F403 (the simulator's schemas and the rate check)
from .tree import Config

__all__ = ["ConfigError", "Config", *core.__all__, *sensors.__all__, *sim.__all__, *loader.__all__]
