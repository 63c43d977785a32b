"""The deployment's expected failures: reported on one line by the CLI, not as tracebacks."""

__all__ = ["SetupError"]


class SetupError(Exception):
    """A process could not start: an address it cannot use, no truck, no camera, a camera
    that does not match the config."""
