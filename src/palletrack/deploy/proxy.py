"""A fault-injecting UDP proxy for the truck link, for tests on one machine.

The controller sends to the proxy's ``listen`` address; the proxy forwards to ``target``
(the truck) from its own socket, so the truck answers the proxy, which forwards the answers
to the controller's address (the source of its latest datagram). Both directions suffer the
same faults, each drawn per datagram from a seeded RNG:

- ``drop``: lost; ``duplicate``: sent twice; ``reorder``: held back and sent after the next
  datagram of its direction; ``delay_s`` +- ``jitter_s`` (uniform) before it goes out;
- :meth:`UdpProxy.outage` (seconds): nothing is forwarded for that long, either way.

Runs in a thread of the calling process (``start()``/``close()``); counts what it did.
Command line: ``python -m palletrack.deploy.proxy LISTEN TARGET [--drop P ...]``.
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import selectors
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from ..link import parse_address

__all__ = ["Faults", "UdpProxy"]


@dataclass(frozen=True)
class Faults:
    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "reorder"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1]")
        if self.delay_s < 0 or self.jitter_s < 0 or self.jitter_s > self.delay_s:
            raise ValueError("need 0 <= jitter_s <= delay_s")


class UdpProxy:
    def __init__(self, listen: str, target: str, faults: Faults = Faults(), seed: int = 0):
        self.target = parse_address(target)
        self.faults = faults
        self.rng = np.random.default_rng(seed)
        self.down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the controller's side
        self.down.bind(parse_address(listen))
        self.up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the truck's side
        self.up.bind((self.down.getsockname()[0], 0))
        for s in (self.down, self.up):
            s.setblocking(False)
        self.client: tuple[str, int] | None = None
        self.counts: Counter[str] = Counter()
        self._outage_until = 0.0
        self._held: dict[str, tuple] = {}  # direction -> a datagram held back for reordering
        self._queue: list = []  # (due, n, sock, data, addr)
        self._n = itertools.count()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-proxy", daemon=True)

    @property
    def address(self) -> tuple[str, int]:
        return self.down.getsockname()[:2]

    def start(self) -> "UdpProxy":
        self._thread.start()
        return self

    def outage(self, seconds: float) -> None:
        """Forward nothing, either way, for ``seconds`` from now."""
        self._outage_until = time.monotonic() + seconds
        self.counts["outages"] += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.down.close()
        self.up.close()

    def _schedule(self, direction: str, sock, data: bytes, addr, now: float) -> None:
        f, rng = self.faults, self.rng
        self.counts[f"{direction}_in"] += 1
        if now < self._outage_until:
            self.counts[f"{direction}_outage"] += 1
            return
        if rng.random() < f.drop:
            self.counts[f"{direction}_dropped"] += 1
            return
        copies = 2 if rng.random() < f.duplicate else 1
        if copies == 2:
            self.counts[f"{direction}_duplicated"] += 1
        item = (sock, data, addr, copies)
        if direction not in self._held and rng.random() < f.reorder:
            self._held[direction] = item  # goes out right after the next one
            self.counts[f"{direction}_reordered"] += 1
            return
        out = [item]
        if direction in self._held:
            out.append(self._held.pop(direction))
        base = now + f.delay_s
        for sock_, data_, addr_, n in out:
            for _ in range(n):
                due = base + (rng.uniform(-f.jitter_s, f.jitter_s) if f.jitter_s else 0.0)
                heapq.heappush(self._queue, (max(due, now), next(self._n), sock_, data_, addr_))

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.down, selectors.EVENT_READ, "to_truck")
        sel.register(self.up, selectors.EVENT_READ, "to_controller")
        while not self._stop.is_set():
            now = time.monotonic()
            while self._queue and self._queue[0][0] <= now:
                _, _, sock, data, addr = heapq.heappop(self._queue)
                if addr is not None:
                    sock.sendto(data, addr)
            timeout = min(0.05, max(0.0, self._queue[0][0] - now)) if self._queue else 0.05
            for key, _ in sel.select(timeout):
                while True:
                    try:
                        data, src = key.fileobj.recvfrom(2048)
                    except BlockingIOError:
                        break
                    now = time.monotonic()
                    if key.data == "to_truck":
                        self.client = src[:2]
                        self._schedule("to_truck", self.up, data, self.target, now)
                    else:
                        self._schedule("to_controller", self.down, data, self.client, now)
        sel.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m palletrack.deploy.proxy", description=__doc__.splitlines()[0])
    p.add_argument("listen", help="HOST:PORT the controller sends to")
    p.add_argument("target", help="HOST:PORT of the truck")
    p.add_argument("--drop", type=float, default=0.0)
    p.add_argument("--duplicate", type=float, default=0.0)
    p.add_argument("--reorder", type=float, default=0.0)
    p.add_argument("--delay-ms", type=float, default=0.0)
    p.add_argument("--jitter-ms", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    faults = Faults(a.drop, a.duplicate, a.reorder, a.delay_ms / 1000.0, a.jitter_ms / 1000.0)
    proxy = UdpProxy(a.listen, a.target, faults, a.seed).start()
    print(f"proxy udp/{proxy.address[0]}:{proxy.address[1]} -> {a.target}, {faults}", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        proxy.close()
        print(dict(proxy.counts), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
