"""Several sensors on the truck (``sensors:``): one live source per sensor, bundled.

``palletrack run`` with ``sensors:`` listed subscribes to every sensor's depth image over
zenoh (its topic: ``sensors.topic``, or by default the first sensor ``link.image_topic``
and every other ``/<name>/depth/image_raw``, each with its ``camera_info`` beside it:
:func:`~palletrack.config.sensors.sensor_topics`), each checked against that sensor's own
intrinsics, each stamped as the single camera's are (``--frame-stamp``). :class:`BundledSources`
waits for every sensor's frame of an instant (at most half a period), then hands the
controller one :class:`~palletrack.tracking.Frame` with the other sensors' newest in
``others``, by the rule the simulator's rig uses (:class:`~palletrack.tracking.frame.FrameBundler`),
holding each for 1.5 of its measured periods (receive stamps jitter); the controller pairs
each with the truck state at its own stamp, as in the simulator.

Refused with a reason (``SetupError``): a LiDAR in the list (no PointCloud2 reader yet),
``--camera azure-kinect`` or ``zenoh:/TOPIC`` (the topics are the sensors'). ``--record``
writes every sensor's frames, each on its own topics.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ..config.sensors import configured_sensors, sensor_topics
from ..kinematics import make_sensors
from ..tracking import Frame
from ..tracking.frame import FrameBundler
from .errors import SetupError

__all__ = ["BundledSources", "check_sensor_sources", "open_sensor_sources", "HOLD_PERIODS", "WAIT_PERIODS"]

#: How long another sensor's newest frame rides with the main frames, in its periods.
HOLD_PERIODS = 1.5
#: How long a frame waits for the other sensors' frames of its instant, in the shortest period.
WAIT_PERIODS = 0.5
#: Stamp intervals a sensor's period is measured over.
_PERIOD_SAMPLES = 10


class BundledSources:
    """Every sensor's live source (by name, ``sensors:`` order) as one ``DepthSource``.

    On a truck each camera's frames arrive on their own, the frames of one instant tens of
    milliseconds apart. A frame is therefore held until every sensor has sent its frame of
    that instant (a stamp within half its period of the newest) or ``wait`` of the
    shortest period has passed since it arrived, then the held frames go to the
    :class:`~palletrack.tracking.frame.FrameBundler` together: one bundle per instant, with
    every sensor that kept up. Without that, the first sensor's frame would be tracked
    alone (a load check that cannot judge it) and its partner would follow as a frame of
    its own. Each sensor's period is measured from its stamps (the median of its last
    intervals; the config's rate until two frames are in), since the truck's cameras may
    not run at the configured rate.

    ``latest()`` delivers nothing until every sensor has sent a frame (so the controller
    starts its reference with all of them). A source whose camera does not match the config
    raises :class:`~palletrack.deploy.camera.CameraMismatch` from ``latest()``, as alone."""

    def __init__(self, sources: dict, periods: dict[str, float], clock, hold: float = HOLD_PERIODS, wait: float = WAIT_PERIODS):
        if list(sources) != list(periods):
            raise ValueError("BundledSources: one period per source, in the same order")
        self.sources = sources
        self.reference = next(iter(sources.values()))
        self.name = " + ".join(f"{n} ({s.name})" for n, s in sources.items())
        self.clock = clock
        self.wait = wait
        self._bundler = FrameBundler(periods, hold)
        self._configured = dict(periods)
        self._stamps: dict[str, deque] = {n: deque(maxlen=_PERIOD_SAMPLES + 1) for n in sources}
        self._held: list[Frame] = []
        self._held_since: float | None = None
        self.bundles = 0
        self.incomplete = 0  # bundles handed over without some sensor's frame of that instant

    @property
    def intrinsics(self):
        """The reference (first) sensor's intrinsics, as its source reports them."""
        return self.reference.intrinsics

    @property
    def waiting_for(self) -> list[str]:
        """The sensors that have not sent a frame yet."""
        return [n for n, st in self._stamps.items() if not st]

    def period(self, name: str) -> float:
        """Sensor ``name``'s frame period (s): measured from its stamps, else the config's."""
        st = self._stamps[name]
        gaps = np.diff(np.asarray(st)) if len(st) >= 2 else np.empty(0)
        gaps = gaps[gaps > 0]
        return float(np.median(gaps)) if gaps.size else self._configured[name]

    def latest(self) -> Frame | None:
        now = self.clock()
        for name, src in self.sources.items():
            f = src.latest()
            if f is not None:
                self._stamps[name].append(f.stamp)
                self._held.append(f)
                self._held_since = now if self._held_since is None else self._held_since
        if not self._held or self.waiting_for:
            if self._held and self.waiting_for:
                self._keep_newest()
            return None
        newest = max(f.stamp for f in self._held)
        # every sensor has a frame of this instant (held now or handed over already: a slower
        # sensor's last frame still rides along) within half its period
        complete = all(self._stamps[n][-1] >= newest - 0.5 * self.period(n) for n in self.sources)
        if not complete and now - self._held_since < self.wait * min(self.period(n) for n in self.sources):
            return None
        self._bundler.use_periods({name: self.period(name) for name in self.sources})
        bundle = self._bundler.add(self._held)
        self._held, self._held_since = [], None
        if bundle is not None:
            self.bundles += 1
            self.incomplete += not complete
        return bundle

    def _keep_newest(self) -> None:
        """Before every sensor has spoken: hold only each sensor's newest frame."""
        newest = {}
        for f in self._held:
            newest[f.sensor] = f
        self._held = list(newest.values())

    def stats(self) -> dict[str, object]:
        out: dict[str, object] = {name: {**src.stats(), "period_ms": round(1000.0 * self.period(name), 1)}
                                  for name, src in self.sources.items()}
        out["bundles"] = self.bundles
        out["incomplete_bundles"] = self.incomplete
        return out

    def close(self) -> None:
        for src in self.sources.values():
            src.close()


def check_sensor_sources(cfg, camera_spec: str) -> None:
    """Raise :class:`SetupError` naming every reason the sensors of ``cfg.sensors`` cannot
    come over the link this way (before anything connects)."""
    problems = []
    if camera_spec != "zenoh":
        problems.append(f"--camera {camera_spec}: with several sensors (sensors:) every frame comes over zenoh "
                        "on its sensor's topic (sensors.topic); use --camera zenoh")
    lidars = [s.name for s in configured_sensors(cfg) if s.kind == "lidar"]
    if lidars:
        problems.append(f"sensors {', '.join(lidars)}: a LiDAR cannot come over the link yet (no PointCloud2 "
                        "reader); list depth cameras only")
    try:
        sensor_topics(cfg)
    except ValueError as exc:
        problems.append(str(exc))
    if problems:
        raise SetupError("; ".join(problems))


def open_sensor_sources(cfg, session, make_source, clock) -> BundledSources:
    """The sources of every sensor of ``cfg.sensors`` on ``session`` (checked first by
    :func:`check_sensor_sources`); ``make_source(session, image_topic, info_topic,
    intrinsics, sensor)`` makes one (a :class:`~palletrack.deploy.camera.ZenohDepthSource`)."""
    topics = sensor_topics(cfg)
    sources, periods = {}, {}
    try:
        for s in make_sensors(cfg):
            image, info = topics[s.name]
            sources[s.name] = make_source(session, image, info, s.camera, s.name)
            periods[s.name] = 1.0 / s.rate_hz
    except BaseException:
        for src in sources.values():
            src.close()
        raise
    return BundledSources(sources, periods, clock)
