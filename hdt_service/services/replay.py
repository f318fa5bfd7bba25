"""``hdt replay``: publish a Human3.6M-format clip or a bus recording, paced by its original timestamps.

* ``h36m:FILE``: frames of ``positions_3d[subject][action]`` (metres, in
  Human3.6M's world frame: z up, origin at the capture volume's centre; move it
  into the cell with ``--offset x,y,z``) become ``hdt.skeleton/1`` messages on ``hdt/<cell>/human/<track>/skeleton``
  (track ``0`` by default), one every ``1 / rate`` seconds (Human3.6M is 50 Hz),
  stamped with the wall clock at publication. The skeleton stays in the world
  frame and says ``source="replay"``: recorded ground truth, never mistaken for a
  lifted pose (``source="perception"``) on the same key. With ``--camera N`` (index
  into the subject's cameras: ``--cameras-file``, default the built-in Human3.6M
  calibration) the skeleton's ``camera`` names that camera and the 2D keypoints
  that camera would see (its calibrated projection) are published alongside on
  ``hdt/<cell>/human/<track>/keypoints2d`` in the ``camera:<id>`` frame, as a
  perception front-end would. ``--keypoints-only`` publishes the 2D keypoints and
  no skeleton: the camera side of the live loop, for ``hdt serve perception`` (with
  the same cameras file) to lift.
* ``rec:FILE``: a recording made by ``clients/record.py`` (JSON lines); each
  payload goes back on its key at the recorded receive times. Valid messages
  are re-stamped (their ``t_ns`` shifted by the same offset as the clock) so
  the twin sees them as live; ``--raw`` publishes every byte as recorded.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
import zenoh

from hdt_service.data.h36m import load_world_motion
from hdt_service.skeleton.camera import Camera, cameras_for, load_cameras
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.recording import read_recording

log = logging.getLogger("hdt.replay")
NS = 1_000_000_000


class ReplayError(ValueError):
    """A replay source or option is wrong; the message says which and why."""


@dataclass(frozen=True)
class Source:
    kind: str  # "h36m" or "rec"
    path: Path


def parse_source(text: str) -> Source:
    """``h36m:FILE`` or ``rec:FILE``."""
    kind, sep, path = text.partition(":")
    if not sep or kind not in ("h36m", "rec") or not path:
        raise ReplayError(f"source must be h36m:FILE or rec:FILE, got {text!r}")
    if not Path(path).is_file():
        raise ReplayError(f"{kind} source {path}: no such file")
    return Source(kind, Path(path))


def load_clip(path: Path, subject: str, action: str) -> np.ndarray:
    """``(T, 17, 3)`` world metres of one clip; :class:`ReplayError` lists what the file has."""
    data = load_world_motion(path)
    if subject not in data:
        raise ReplayError(f"{path}: no subject {subject!r} (has {sorted(data)})")
    if action not in data[subject]:
        raise ReplayError(f"{path}: subject {subject} has no action {action!r} (has {sorted(data[subject])})")
    return data[subject][action]


def pace(n: int, period_s: float, stop: threading.Event) -> Iterator[int]:
    """Yield 0..n-1, the k-th at ``start + k * period_s`` (late frames go at once, never skipped)."""
    start = time.perf_counter()
    for k in range(n):
        delay = start + k * period_s - time.perf_counter()
        if delay > 0 and stop.wait(delay):
            return
        if stop.is_set():
            return
        yield k


def keypoints_message(
    cam: Camera, joints_world: np.ndarray, *, track: str, t_ns: int, seq: int
) -> s.Keypoints2D | None:
    """The 2D keypoints ``cam`` sees of ``joints_world: (17, 3)``; None if a joint is behind the camera."""
    uv = cam.project_world(joints_world)
    if not np.isfinite(uv).all():
        return None
    return s.Keypoints2D(
        t_ns=t_ns, seq=seq, frame=f"camera:{cam.id}", track=track, camera=cam.id,
        keypoints=tuple(tuple(p) for p in uv.tolist()), confidence=(1.0,) * s.NUM_JOINTS,
        res_w=int(cam.res_w), res_h=int(cam.res_h),
    )  # fmt: skip


def source_camera(subject: str, camera: int | None, cameras_file: Path | None = None) -> Camera | None:
    """Camera ``camera`` (an index) of ``subject`` in ``cameras_file`` (default: built-in Human3.6M), or None."""
    if camera is None:
        return None
    cams = cameras_for(subject, load_cameras(cameras_file) if cameras_file is not None else None)
    if not 0 <= camera < len(cams):
        raise ReplayError(f"--camera must be 0..{len(cams) - 1} for {subject}, got {camera}")
    return cams[camera]


def replay_h36m(
    bus: Bus,
    path: Path,
    subject: str,
    action: str,
    *,
    camera: int | None = None,
    rate: float = 50.0,
    loop: bool = False,
    track: str = "0",
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
    keypoints_only: bool = False,
    cameras_file: Path | None = None,
    stop: threading.Event | None = None,
) -> int:
    """Publish a clip (see the module docstring); return the number of frames sent."""
    if not rate > 0:
        raise ReplayError(f"--rate must be > 0 Hz, got {rate}")
    if keypoints_only and camera is None:
        raise ReplayError("--keypoints-only needs --camera N (the camera whose 2D keypoints are published)")
    clip = load_clip(path, subject, action) + np.asarray(offset, dtype=np.float32)
    cam = source_camera(subject, camera, cameras_file)
    stop = stop or threading.Event()
    skel_pub = None if keypoints_only else bus.publisher(bus.keys.skeleton(track))
    kp_pub = bus.publisher(bus.keys.keypoints2d(track)) if cam is not None else None
    log.info("replaying %s %s/%s: %d frames at %.1f Hz%s%s", path, subject, action, len(clip), rate,
             f", camera {cam.id}" if cam else "", ", 2D keypoints only" if keypoints_only else "")  # fmt: skip
    seq = 0
    while not stop.is_set():
        for k in pace(len(clip), 1.0 / rate, stop):
            t_ns = time.time_ns()
            if skel_pub is not None:
                skel = s.skeleton_from_array(clip[k], track=track, t_ns=t_ns, seq=seq, camera=cam.id if cam else None)
                skel_pub.put(msgspec.structs.replace(skel, source="replay"))
            if kp_pub is not None and (kp := keypoints_message(cam, clip[k], track=track, t_ns=t_ns, seq=seq)):
                kp_pub.put(kp)
            seq += 1
        if not loop:
            break
    return seq


def restamp(payload: bytes, shift_ns: int) -> bytes:
    """``payload`` with its message's ``t_ns`` moved by ``shift_ns``; unchanged if it is not a valid message."""
    try:
        msg = s.decode(payload)
    except s.MessageError:
        return payload
    return s.encode(msgspec.structs.replace(msg, t_ns=max(0, msg.t_ns + shift_ns)))


def replay_recording(
    bus: Bus,
    path: Path,
    *,
    loop: bool = False,
    raw: bool = False,
    speed: float = 1.0,
    stop: threading.Event | None = None,
) -> int:
    """Publish every recorded sample on its key at the recorded times (divided by ``speed``); return the count."""
    if not speed > 0:
        raise ReplayError(f"--speed must be > 0, got {speed}")
    lines = read_recording(path)
    if not lines:
        raise ReplayError(f"{path}: empty recording")
    stop = stop or threading.Event()
    pubs: dict[str, zenoh.Publisher] = {}
    t0 = lines[0].t_ns
    sent = 0
    log.info("replaying %s: %d samples over %.2f s", path, len(lines), (lines[-1].t_ns - t0) / NS)
    while not stop.is_set():
        start_wall, start = time.time_ns(), time.perf_counter()
        for line in lines:
            delay = start + (line.t_ns - t0) / NS / speed - time.perf_counter()
            if delay > 0 and stop.wait(delay):
                break
            payload = line.payload_bytes()
            if not raw:
                payload = restamp(payload, start_wall - t0)
            if line.key not in pubs:
                try:
                    pubs[line.key] = bus.session.declare_publisher(line.key, encoding=zenoh.Encoding.APPLICATION_JSON)
                except zenoh.ZError as e:
                    raise ReplayError(f"{path}: {line.key!r} is not a valid key expression ({e})") from None
            pubs[line.key].put(payload)
            sent += 1
        if not loop:
            break
    for p in pubs.values():
        p.undeclare()
    return sent
