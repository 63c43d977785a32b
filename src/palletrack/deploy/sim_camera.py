"""The truck-sim's depth camera: frames rendered from a copy of the physics state in a worker
thread and published over zenoh (``sensor_msgs/Image`` + ``CameraInfo``, CDR, rmw_zenoh keys),
so the rendering never holds up the 50 Hz loop."""

from __future__ import annotations

import threading
from typing import Callable

import numpy as np

from .clock import ScaledClock
from .ros_msgs import CAMERA_INFO_TYPE, IMAGE_TYPE, CameraInfo, Stamp, depth_image, encode_camera_info, encode_image, topic_key

__all__ = ["CameraPublisher", "make_publishers"]


class CameraPublisher:
    """Renders depth frames from a copy of the physics state in a worker thread and
    publishes them (``sensor_msgs/Image`` + ``CameraInfo``, CDR) over a zenoh session.

    ``capture(data, stamp_ns)`` copies ``data`` and returns at once; if the worker is
    still busy with the previous frame, the frame is skipped and counted."""

    def __init__(self, model, intrinsics, cam_cfg, seed: int, session, domain_id: int, image_topic: str,
                 info_topic: str, encoding: str, clock: ScaledClock, frame_id: str = "camera_depth_optical_frame",
                 camera: str = "rgbd", sensor: str = "camera", rate_hz: float = 5.0, stream: int = 0):
        import mujoco

        from ..sim import DepthCamera

        self._mujoco = mujoco
        self.model = model
        self.intrinsics = intrinsics
        self.encoding = encoding
        self.frame_id = frame_id
        self.clock = clock
        self.sensor = sensor  # the configured sensor's name (the MJCF camera ``camera``)
        self.image_topic = image_topic
        self.period = 1.0 / rate_hz
        self._snap = mujoco.MjData(model)
        self._pub_image = session.declare_publisher(topic_key(domain_id, image_topic, IMAGE_TYPE))
        self._pub_info = session.declare_publisher(topic_key(domain_id, info_topic, CAMERA_INFO_TYPE))
        i = intrinsics
        self._info = (i.height, i.width, (i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0))
        self._rng = np.random.default_rng([seed, 7] + ([stream] if stream else []))  # stream: the sensor's index
        self._cv = threading.Condition()
        self._job: int | None = None
        self._closed = False
        self._error: BaseException | None = None
        self.published = 0
        self.skipped = 0
        self.latency_s: list[float] = []  # capture to published, on the scaled clock
        self.backend: str | None = None
        self.fallback_reason: str | None = None
        self._ready = threading.Event()
        make = lambda: DepthCamera(model, self._snap, intrinsics, backend=cam_cfg.backend,  # noqa: E731
                                   noise_sigma_m=cam_cfg.noise_sigma_m, noise_sigma_fraction=cam_cfg.noise_sigma_fraction,
                                   invalid_fraction=cam_cfg.invalid_fraction, raycast_threads=cam_cfg.raycast_threads,
                                   name=camera)
        self._thread = threading.Thread(target=self._work, args=(make,), name=f"truck-sim-{sensor}", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise RuntimeError("the depth camera could not start") from self._error

    def _work(self, make: Callable) -> None:
        try:
            cam = make()  # a GL context belongs to the thread that made it
        except BaseException as exc:
            self._error = exc
            self._ready.set()
            return
        self.backend, self.fallback_reason = cam.backend, cam.fallback_reason
        self._ready.set()
        try:
            while True:
                with self._cv:
                    while self._job is None and not self._closed:
                        self._cv.wait()
                    if self._closed:
                        return
                    stamp_ns = self._job
                z = cam.cloud(self._rng)[..., 2]
                stamp = Stamp.from_ns(stamp_ns)
                h, w, k = self._info
                info = CameraInfo(stamp, self.frame_id, h, w, "plumb_bob", (0.0,) * 5, k)
                self._pub_info.put(encode_camera_info(info))
                self._pub_image.put(encode_image(depth_image(stamp, self.frame_id, z, self.encoding)))
                self.latency_s.append(self.clock.now() - stamp_ns * 1e-9)
                self.published += 1
                with self._cv:
                    self._job = None
        except BaseException as exc:  # re-raised in the loop's thread by check()
            self._error = exc
        finally:
            cam.close()

    def check(self) -> None:
        if self._error is not None:
            raise RuntimeError("the depth camera thread failed") from self._error

    def capture(self, data, stamp_ns: int) -> bool:
        self.check()
        with self._cv:
            if self._job is not None:
                self.skipped += 1
                return False
            self._mujoco.mj_copyData(self._snap, self.model, data)
            self._job = stamp_ns
            self._cv.notify()
        return True

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout=5.0)
        self._pub_image.undeclare()
        self._pub_info.undeclare()


def make_publishers(env, session, encoding: str, clock: ScaledClock) -> list[CameraPublisher]:
    """A publisher per depth camera of the environment's config: the mast camera alone on
    ``link.image_topic``, or every sensor of ``sensors:`` on its topic (its MJCF camera,
    intrinsics and rate; :func:`~palletrack.config.sensors.sensor_topics`). A LiDAR is
    refused (``ValueError``): no PointCloud2 publisher yet."""
    cfg = env.cfg
    lidars = [s.name for s in cfg.sensors if s.kind == "lidar"]
    if lidars:
        raise ValueError(f"sensors {', '.join(lidars)}: truck-sim cannot publish a LiDAR yet (no PointCloud2); "
                         "list depth cameras only")
    from ..config.sensors import sensor_topics
    from ..kinematics import make_sensors
    from ..sim.mjcf import sensor_site

    physics, sim_cam, link = env.physics, cfg.sim.camera, cfg.link
    if not cfg.sensors:
        return [CameraPublisher(physics.model, env.intrinsics, sim_cam, env.seed, session, link.domain_id, link.image_topic,
                                link.info_topic, encoding, clock, rate_hz=cfg.camera.rate_hz)]
    topics = sensor_topics(cfg)
    out: list[CameraPublisher] = []
    try:
        for k, s in enumerate(make_sensors(cfg)):
            image, info = topics[s.name]
            out.append(CameraPublisher(physics.model, s.camera, sim_cam, env.seed, session, link.domain_id, image, info,
                                       encoding, clock, frame_id=f"{s.name}_depth_optical_frame",
                                       camera=sensor_site(s.name), sensor=s.name, rate_hz=s.rate_hz, stream=k))
    except BaseException:
        for p in out:
            p.close()
        raise
    return out
