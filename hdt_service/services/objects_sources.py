"""Depth frame sources of ``hdt serve objects``: a folder of files, an OpenCV depth camera, the simulation twin.

Each has ``camera`` (a :class:`~hdt_service.services.objects.CameraSpec`), ``next(stop) -> (depth, t_ns) |
None`` (depth ``(H, W)`` float32 metres, 0 = missing), ``finished`` and ``close()``.
"""

from __future__ import annotations

import base64
import json
import logging
import threading
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("hdt.objects")


class SourceError(ValueError):
    """A source that cannot be opened (the message says which and why)."""


class _Paced:
    """At most ``rate_hz`` frames per second."""

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self.next_t = time.monotonic()

    def wait(self, stop: threading.Event) -> bool:
        delay = self.next_t - time.monotonic()
        if delay > 0 and stop.wait(delay):
            return False
        self.next_t = max(self.next_t + self.period, time.monotonic() - self.period)
        return True


class FolderSource:
    """``folder:DIR``: the ``.npy`` / ``.png`` depth files of ``DIR`` in name order, at ``rate_hz``."""

    def __init__(self, folder: Path, camera, rate_hz: float, loop: bool) -> None:
        from hdt_service.perception.objects.io import InputError, read_depth

        if camera is None:
            raise SourceError("a folder source needs the [camera] table in the objects file")
        if not folder.is_dir():
            raise SourceError(f"folder:{folder}: no such directory")
        self.files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".npy", ".png"))
        if not self.files:
            raise SourceError(f"folder:{folder}: no .npy or .png depth files")
        self.camera, self.loop, self.finished = camera, loop, False
        self._read, self._error = read_depth, InputError
        self._i = 0
        self._pace = _Paced(rate_hz)

    def next(self, stop: threading.Event):
        if self._i >= len(self.files):
            if not self.loop:
                self.finished = True
                return None
            self._i = 0
        if not self._pace.wait(stop):
            return None
        path = self.files[self._i]
        self._i += 1
        try:
            d = self._read(path)
        except self._error as e:
            log.warning("skipped %s", e)
            return None
        K = self.camera.intrinsics
        if d.shape != (K.height, K.width):
            log.warning("skipped %s: %dx%d, the camera is %dx%d", path, d.shape[1], d.shape[0], K.width, K.height)
            return None
        return d, time.time_ns()

    def close(self) -> None:
        pass


class OpenCVSource:
    """``opencv:N``: depth maps of an OpenNI2 camera (RealSense, Kinect, Orbbec) through OpenCV, in millimetres."""

    def __init__(self, index: int, camera) -> None:
        import cv2

        if camera is None:
            raise SourceError("an opencv source needs the [camera] table in the objects file (its calibration)")
        self.cap = cv2.VideoCapture(index, cv2.CAP_OPENNI2)
        if not self.cap.isOpened():
            raise SourceError(f"opencv:{index}: no OpenNI2 depth camera (this OpenCV build may lack OpenNI2)")
        self.camera, self.finished = camera, False
        self._cv2 = cv2

    def next(self, stop: threading.Event):
        if not self.cap.grab():
            return None
        ok, depth_mm = self.cap.retrieve(flag=self._cv2.CAP_OPENNI_DEPTH_MAP)
        if not ok:
            return None
        return depth_mm.astype(np.float32) / 1000.0, time.time_ns()

    def close(self) -> None:
        self.cap.release()


class SimTwinSource:
    """``simtwin:CAMERA``: depth renders of the simulation twin's scene camera, by its render queryable.

    The camera's intrinsics and pose are the scene's own (:data:`hdt_service.sim.scene.DEFAULT_CAMERAS`);
    MuJoCo renders an undistorted pinhole image whose principal point is the image centre.
    """

    def __init__(self, bus, camera_id: str, rate_hz: float, timeout_s: float = 2.0) -> None:
        from hdt_service.perception.objects.render import Intrinsics
        from hdt_service.services.objects_config import CameraSpec
        from hdt_service.sim.scene import DEFAULT_CAMERAS

        cams = {c.id: c for c in DEFAULT_CAMERAS}
        if camera_id not in cams:
            raise SourceError(f"simtwin:{camera_id}: no such scene camera (cameras: {', '.join(sorted(cams))})")
        c = cams[camera_id]
        K = Intrinsics(float(c.focal_length[0]), float(c.focal_length[1]), float(c.center[0]) - 0.5,
                       float(c.center[1]) - 0.5, int(c.res_w), int(c.res_h))
        self.camera = CameraSpec(K, np.asarray(c.R_world_to_cam, float), np.asarray(c.translation, float))
        self.bus, self.finished, self.timeout = bus, False, timeout_s
        self.selector = f"{bus.keys.sim_render}?camera={camera_id};depth=1"
        self._pace = _Paced(rate_hz)
        self._warned = 0.0

    def next(self, stop: threading.Event):
        import cv2

        if not self._pace.wait(stop):
            return None
        t_ns = time.time_ns()
        try:
            replies = self.bus.query(self.selector, timeout=self.timeout)
        except RuntimeError as e:  # no OpenGL in the simtwin, or it refused the query
            self._warn(f"render query failed: {e}")
            return None
        if not replies:
            self._warn("no simulation twin answered the render query")
            return None
        reply = json.loads(replies[0])
        png = np.frombuffer(base64.b64decode(reply["data_b64"]), dtype=np.uint8)
        depth_mm = cv2.imdecode(png, cv2.IMREAD_UNCHANGED)
        return depth_mm.astype(np.float32) / 1000.0, t_ns

    def _warn(self, text: str) -> None:
        if time.monotonic() - self._warned > 5.0:
            self._warned = time.monotonic()
            log.warning("%s", text)

    def close(self) -> None:
        pass


def open_source(spec: str, bus, camera, rate_hz: float, loop: bool):
    """The source named by ``spec`` (``folder:DIR``, ``opencv:N``, ``simtwin:CAMERA``)."""
    kind, _, arg = spec.partition(":")
    if kind == "folder" and arg:
        return FolderSource(Path(arg), camera, rate_hz, loop)
    if kind == "opencv" and arg.isdigit():
        return OpenCVSource(int(arg), camera)
    if kind == "simtwin" and arg:
        return SimTwinSource(bus, arg, rate_hz)
    raise SourceError(f"source must be folder:DIR, opencv:N or simtwin:CAMERA, got {spec!r}")
