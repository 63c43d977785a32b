"""Which code ran a sweep's runs: every row stores it, so a sweep resumed after the code
changed says so in its report instead of mixing two controllers silently."""

from __future__ import annotations

import subprocess
from functools import lru_cache
from pathlib import Path

__all__ = ["code_version"]


@lru_cache(maxsize=1)
def code_version() -> str:
    """``git describe --always --dirty`` of the checkout palletrack is imported from, or
    ``palletrack <version>`` for an installed package outside a git checkout."""
    from .. import __version__

    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=10"],
            cwd=here, capture_output=True, text=True, timeout=10, check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return f"palletrack {__version__}"
    return out.stdout.strip() or f"palletrack {__version__}"
