"""``palletrack run --record FILE``: the live run as a ROS 2 bag, as the truck side received it.

The topics and messages are :mod:`palletrack.record.bag`'s (see docs/record.md), written by
its :class:`~palletrack.record.bag.BagRecorder` without a simulator: no ``/sim/truth`` and no
true poses in ``/tf``. What goes in, each stamped as ``run`` stamped it:

- ``/truck/state``: every valid state received, stamped on receipt (``truck_stamp``: the
  truck's sender time);
- the depth frame (``image_raw`` 16UC1, ``image_float`` 32FC1, ``camera_info``): every new
  frame the loop took, stamped as the controller saw it (``--frame-stamp``);
- ``/palletrack/command`` every step, ``/palletrack/phase`` on a change or an event,
  ``/palletrack/estimate`` (+ ``pallet_points``) every tracker call, ``/tf`` (o -> fork,
  camera from the newest state; o -> pallet_estimate), the effective config once.

Stamps are seconds of the controller's monotonic clock (``ScaledClock``), as in its log; the
bag's log time of a message is the loop tick that wrote it. Serializing and compressing run
in a writer thread, so the 50 Hz loop only queues (a frame is a 4.4 MB cloud).
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path
from types import SimpleNamespace

from ..record.bag import BagRecorder

__all__ = ["RunRecorder"]


class _LiveBag(BagRecorder):
    """The simulator's recorder with the truth left out; tracker calls taken as they come
    from the tracking thread (appended there, taken here)."""

    def step(self, t: float, states: list, frame, command, events: list[str]) -> None:
        bag, m = self.bag, self.m
        for s in states:
            self._state = s
            bag.write("/truck/state", t, m.truck_state(s))
        if frame is not None:
            self._write_frame(t, frame)
        bag.write("/palletrack/command", t, m.command(t, command))
        if command.phase.value != self._phase or events:
            bag.write("/palletrack/phase", t, m.phase(t, command.phase.value, command.halt_reason, "; ".join(events)))
            self._phase = command.phase.value
        if self._calls is not None:
            calls = self._calls.calls
            n = len(calls)  # the tracking thread may append meanwhile: take what is there
            for call in calls[:n]:
                self._write_call(t, call)
            del calls[:n]
        out = []
        if self._state is not None:
            out.append(m.transform(t, "o", "fork", self.kin.T_o_fork(self._state)))
            out.append(m.transform(t, "o", "camera", self.kin.T_o_rgbd(self._state)))
        if self._est_tf is not None:
            out.append(m.transform(self._est_tf[0], "o", "pallet_estimate", self._est_tf[1]))
        if out:
            bag.write("/tf", t, m.tf(out))


class RunRecorder:
    """Queues what the loop saw each tick; a writer thread writes the bag at ``path``.

    ``controller``: the running controller (its ``runner.tracker`` is wrapped to see the
    calls); ``t``: now, on the loop's clock (the config message's stamp)."""

    def __init__(self, path: Path | str, cfg, controller, kinematics, intrinsics, t: float):
        self.path = Path(path)
        self._bag = _LiveBag(self.path, controller)
        self._bag.on_reset(SimpleNamespace(cfg=cfg, kin=kinematics, intrinsics=intrinsics), SimpleNamespace(t=t))
        self._ctl = controller
        self._n_events = len(controller.events)
        self._last_frame = None
        self._q: queue.Queue = queue.Queue()
        self.written = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="run-record", daemon=True)
        self._thread.start()

    def use_intrinsics(self, intrinsics) -> None:
        """The camera's own intrinsics for ``camera_info`` (known once it has sent them)."""
        self._q.put(("intrinsics", intrinsics))

    def tick(self, t: float, states: list, frame, command) -> None:
        """One loop tick: the states read (``ForkState``, receive-stamped), the frame taken
        (recorded when it is new), the command sent."""
        if frame is self._last_frame:
            frame = None
        else:
            self._last_frame = frame
        events = self._ctl.events
        texts = [e for _, e in events[self._n_events:]]
        self._n_events = len(events)
        self._q.put((t, list(states), frame, command, texts))

    def _work(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            if self.error is not None:
                continue  # keep draining; the run goes on, the error is reported at close
            try:
                if item[0] == "intrinsics":
                    self._bag.intr = item[1]
                    continue
                self._bag.step(*item)
                self.written += 1
            except BaseException as exc:
                self.error = exc

    def close(self) -> None:
        """Write what is queued and close the bag (raises what the writer thread hit)."""
        self._q.put(None)
        self._thread.join()
        self._bag.close()
        if self.error is not None:
            raise RuntimeError(f"recording {self.path} failed") from self.error
