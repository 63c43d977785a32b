"""eclipse-zenoh sessions for the depth camera topics: peer to peer, no router, no multicast.

The truck side (``truck-sim``, or whatever publishes the camera) listens on a TCP endpoint;
the on-truck process connects to it. Multicast scouting and gossip are off, so nothing
leaves the configured endpoints (on one machine: loopback only).
"""

from __future__ import annotations

import importlib.util
import json

__all__ = ["require_zenoh", "open_session", "ZENOH_MISSING", "ZENOH_ERRORS"]

ZENOH_MISSING = "the zenoh camera needs eclipse-zenoh, not installed: pip install 'palletrack[live]'"


def _zenoh_errors() -> tuple[type[BaseException], ...]:
    try:
        import zenoh
    except ImportError:
        return ()
    return (zenoh.ZError,)


#: what zenoh raises when a session cannot be opened (an endpoint in use or malformed)
ZENOH_ERRORS = _zenoh_errors()


def require_zenoh():
    """The ``zenoh`` module, or ``ImportError`` saying what to install."""
    if importlib.util.find_spec("zenoh") is None:
        raise ImportError(ZENOH_MISSING)
    import zenoh

    return zenoh


def open_session(*, listen: list[str] = (), connect: list[str] = ()):
    """A zenoh peer session listening on / connecting to the given endpoints
    (``tcp/127.0.0.1:7447``)."""
    zenoh = require_zenoh()
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return zenoh.open(c)


def in_fresh_process(fn, *args, timeout_s: float = 120.0):
    """``fn(*args)`` in a new interpreter (multiprocessing "spawn"), its result or exception
    brought back. zenoh's runtime threads, once started, live as long as the process, and a
    process with threads must not be forked (a fork-based pool started later may deadlock in
    a lock one of those threads held): a test suite runs its zenoh users this way. ``fn``
    must be importable by module and name. The worker is not daemonic, so ``fn`` may start
    processes of its own (``palletrack run``'s tracking process)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
        return pool.submit(fn, *args).result(timeout_s)
