"""``palletrack run --record BAG``: the live run as a ROS 2 bag, as the truck side received it.

The topics and messages are :mod:`palletrack.record.bag`'s (see docs/record.md), written by
its :class:`~palletrack.record.bag.BagRecorder` without a simulator: no ``/sim/truth``, no
true poses in ``/tf`` and no ``pallet_points`` (cropping needs the tracker's reference, which
lives in the tracking worker). What goes in, each stamped as ``run`` stamped it:

- ``/truck/state``: every valid state received, stamped on receipt (``truck_stamp``: the
  truck's sender time);
- the depth frame (``image_raw`` 16UC1, ``image_float`` 32FC1, ``camera_info``): every new
  frame the loop took, stamped as the controller saw it (``--frame-stamp``); with
  ``sensors:`` every sensor's, each on its own topics (:mod:`palletrack.record.bag`);
- ``/palletrack/command`` every step, ``/palletrack/phase`` on a change or an event,
  ``/palletrack/estimate`` every tracker call, ``/tf`` (o -> fork and camera from the newest
  state, o -> pallet_estimate), the effective config once.

Stamps are seconds of the controller's monotonic clock (``ScaledClock``), as in its log; the
bag's log time of a message is the loop tick that wrote it. The bag is written by a worker
process started with ``spawn``: the loop only puts each tick's inputs on a queue. If ``run``
is killed, the writer notices within 0.5 s and closes the bag with what it has. (A writer
*thread* held the GIL long enough, at load 7, to stretch a loop period to 364 ms and trip the
truck's watchdog.)
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

from ..record.bag import BagRecorder, TrackerCallLog
from .tracking_process import start_deaf_to_ctrl_c

__all__ = ["RunRecorder"]


class _LiveBag(BagRecorder):
    """The simulator's recorder with the truth left out, fed one tick at a time."""

    def step(self, t: float, states: list, frame, command, events: list[str], calls: list) -> None:
        bag, m = self.bag, self.m
        for s in states:
            self.write_state(t, s)
        if frame:  # [(sensor, points, stamp)]: the frame the loop took, then those riding with it
            parts = [SimpleNamespace(sensor=n, points_C=p, stamp=s) for n, p, s in frame]
            self.write_frames(t, SimpleNamespace(**vars(parts[0]), others=tuple(parts[1:])))
        bag.write("/palletrack/command", t, m.command(t, command))
        self.write_phase(t, command, events)
        for call in calls:
            self.write_call(t, call)
        out = self.pose_transforms(t)
        if out:
            bag.write("/tf", t, m.tf(out))


def _write(path: str, cfg, t0: float, q) -> None:
    """The writer process: the bag at ``path`` from the ticks on ``q`` until ``None``."""
    from ..kinematics import make_camera, make_kinematics

    bag = _LiveBag(path, SimpleNamespace(runner=None, events=[]))
    bag.on_reset(SimpleNamespace(cfg=cfg, kin=make_kinematics(cfg), intrinsics=make_camera(cfg)), SimpleNamespace(t=t0))
    parent = os.getppid()
    try:
        while True:
            try:
                item = q.get(timeout=0.5)
            except queue.Empty:
                if os.getppid() != parent:  # `run` was killed: close what we have
                    return
                continue
            if item is None:
                return
            if item[0] == "intrinsics":
                bag.intr = item[1]
            else:
                bag.step(*item[1:])
    finally:
        bag.close()


class RunRecorder:
    """Puts what the loop saw each tick on a queue; a spawn-started process writes the bag.

    ``controller``: the running controller (its ``runner.tracker`` is wrapped in a
    :class:`~palletrack.record.bag.TrackerCallLog` to see the tracker calls); ``t``: now, on
    the loop's clock (the config message's stamp)."""

    def __init__(self, path: Path | str, cfg, controller, t: float):
        self.path = Path(path)
        self._ctl = controller
        runner = controller.runner
        self._calls = None
        if runner is not None:
            if not isinstance(runner.tracker, TrackerCallLog):
                runner.tracker = TrackerCallLog(runner.tracker)
            self._calls = runner.tracker.calls
        self._n_events = len(controller.events)
        self._last_frame = None
        self.ticks = 0
        ctx = mp.get_context("spawn")
        self._q = ctx.Queue()
        self._proc = ctx.Process(target=_write, args=(str(self.path), cfg, t, self._q), name="palletrack-record",
                                 daemon=True)
        start_deaf_to_ctrl_c(self._proc)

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
        calls = []
        if self._calls is not None:
            n = len(self._calls)  # the tracking side may append meanwhile: take what is there
            calls = [replace(c, points_C=None) for c in self._calls[:n]]
            del self._calls[:n]
        f = None if frame is None else [(x.sensor, x.points_C, x.stamp) for x in (frame, *frame.others)]
        self._q.put(("tick", t, list(states), f, command, texts, calls))
        self.ticks += 1

    def close(self, timeout_s: float = 120.0) -> None:
        """Write what is queued and close the bag (raises if the writer failed)."""
        self._q.put(None)
        self._q.close()
        if not self._proc.is_alive():  # nobody reads the pipe: do not wait to flush it
            self._q.cancel_join_thread()
        self._q.join_thread()
        self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.kill()
            raise RuntimeError(f"recording {self.path}: the writer did not finish within {timeout_s:.0f} s")
        if self._proc.exitcode != 0:
            raise RuntimeError(f"recording {self.path} failed: the writer exited with {self._proc.exitcode}")
