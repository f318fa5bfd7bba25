"""``hdt serve perception``: 2D keypoints on the bus -> lifted 3D world skeletons on the bus.

Subscribes to ``hdt/<cell>/human/*/keypoints2d``. Each (track, camera) stream
gets its own :class:`~hdt_service.perception.lifter.streaming.StreamingLifter`
(one 3D pose out per 2D frame in, ``lookahead`` frames late). The default,
``lookahead = 0``, is causal: the shipped DSTformer runs with cached
keys/values, one frame's work per frame (~4 ms on one core), no look-ahead
latency. With ``lookahead > 0`` a DSTformer recomputes its window and serves
``lookahead + 1`` frames per forward pass (see ``docs/benchmarks/lifter.md``). The
root-relative camera-frame pose is placed in the world with that camera's
calibration (:mod:`hdt_service.perception.placement`: reprojection by default,
or the ground plane) and published as ``hdt/<cell>/human/<track>/skeleton``
with the source frame's ``t_ns`` and the 2D confidences.

What it refuses, counted per reason (``stats()``) and logged, never raised:
keypoints from a camera it has no calibration for, frames whose pelvis is
undetected (no placement without it), and placements the floor constraint
cannot satisfy. A stream silent for ``flush_after_s`` gets the poses it still
owes (the last ``lookahead`` frames, lifted with the newest frame repeated as
their future) and ends; its next frame starts a fresh stream, so a person who
leaves and comes back is not mixed with their old frames.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
import torch
from pydantic import BaseModel, Field

from hdt_service.config import Settings
from hdt_service.perception.lifter.lifter import Lifter
from hdt_service.perception.lifter.streaming import StreamingLifter
from hdt_service.perception.placement import PlacementError, place_by_reprojection, place_on_ground
from hdt_service.services.base import serve
from hdt_service.skeleton.camera import Camera, normalize_screen
from hdt_service.skeleton.layouts import H36M17
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus, Delivery

SERVICE = "perception"
log = logging.getLogger(f"hdt.{SERVICE}")
PELVIS = H36M17.index("pelvis")


class PerceptionConfig(BaseModel):
    """The perception service's section (``HDT_PERCEPTION__*``, TOML ``[perception]``).

    Attributes:
        model: lifter name (``ac-hpe``, ``ac-hpe-full``, ``tcn``, ``mlp``) or a ``.pt`` path.
        cameras_file: cameras JSON (the ``hdt eval h36m --cameras-file`` format) with this cell's rig.
        subject: which entry of the cameras file is the rig (default: the only one).
        lookahead: frames of delay of the streaming lifter (0 = causal).
        placement: ``reprojection`` (default) or ``ground`` (see :mod:`~hdt_service.perception.placement`).
        floor_z: world height of the floor, metres (``ground``).
        ankle_height_m: ankle joint height above the floor when standing, metres (``ground``).
        flush_after_s: a stream silent this long publishes the poses it still owes and ends
            (its next frame starts afresh).
        torch_threads: torch intra-op threads of this process (``torch.set_num_threads``). 1 by
            default: the per-frame stream is hundreds of small ops, and with 2 threads their OpenMP
            workers fought the service's own threads (a one-off harness calling ``demo.live_twin``: p50
            latency 258 ms with 2, 8.5 ms with 1; ``make demo`` prints its own p50).
        status_interval_s: seconds between status log lines.
    """

    model: str = "ac-hpe"
    cameras_file: Path | None = None
    subject: str | None = None
    lookahead: int = Field(0, ge=0)
    placement: Literal["reprojection", "ground"] = "reprojection"
    floor_z: float = 0.0
    ankle_height_m: float = 0.07
    flush_after_s: float = Field(0.25, gt=0.0)
    torch_threads: int = Field(1, ge=1)
    status_interval_s: float = Field(10.0, gt=0.0)


class PerceptionSettings(Settings):
    """Bus settings plus the perception service's section."""

    perception: PerceptionConfig = Field(default_factory=PerceptionConfig)


def load_rig(config: PerceptionConfig) -> dict[str, Camera]:
    """The calibrated cameras of ``config.cameras_file`` (entry ``config.subject``) by id; raises ValueError."""
    from hdt_service.skeleton.camera import load_cameras

    if config.cameras_file is None:
        raise ValueError("perception needs a cameras file (--cameras-file or HDT_PERCEPTION__CAMERAS_FILE)")
    rig = load_cameras(config.cameras_file)
    subject = config.subject
    if subject is None:
        if len(rig) != 1:
            raise ValueError(f"{config.cameras_file} has rigs {sorted(rig)}: pass --subject")
        subject = next(iter(rig))
    if subject not in rig:
        raise ValueError(f"{config.cameras_file} has no entry {subject!r} (has {sorted(rig)})")
    return {c.id: c for c in rig[subject]}


@dataclass
class _Stream:
    """One (track, camera) stream: its lifter state and the frames still owed a pose."""

    lifter: StreamingLifter
    pending: deque = field(default_factory=deque)  # (t_ns, pixels (17, 2), confidence (17,)) per pushed frame
    last_seen: float = 0.0


class PerceptionService:
    """Lift every 2D stream of the cell and publish world skeletons.

    Args:
        settings: bus settings and the ``perception`` section (:class:`PerceptionConfig`).
        bus: an open bus (injected): the service subscribes to the humans' keys on it.
        lifter: a ready lifter (tests, the demo); default ``load_lifter(config.model)``.
        cameras: calibrated cameras by id (the id in ``Keypoints2D.camera``); default the
            config's cameras file.
    """

    name: ClassVar[str] = SERVICE
    hub: ClassVar[bool] = False

    def __init__(self, settings: Settings, bus: Bus, *, lifter: Lifter | None = None,
                 cameras: dict[str, Camera] | None = None) -> None:
        cfg = settings.perception if isinstance(settings, PerceptionSettings) else PerceptionConfig()
        if lifter is None:
            from hdt_service.perception.lifter.registry import load_lifter

            lifter = load_lifter(cfg.model)
        cameras = load_rig(cfg) if cameras is None else cameras
        if not cameras:
            raise ValueError("perception needs at least one calibrated camera")
        torch.set_num_threads(cfg.torch_threads)
        self.settings, self.config = settings, cfg
        self.lifter = lifter
        self.cameras = cameras
        self.lookahead = cfg.lookahead
        self.hop = self.lookahead + 1 if lifter.supports_window_hop else 1
        # Built once here so bad settings fail at start, not on the first frame; "cached" or "window".
        self.stream_mode = StreamingLifter(lifter, lookahead=self.lookahead, hop=self.hop).mode
        self.placement = cfg.placement
        self.floor_z = cfg.floor_z
        self.ankle_height_m = cfg.ankle_height_m
        self.flush_after_s = cfg.flush_after_s
        self.streams: dict[tuple[str, str], _Stream] = {}
        self.counts: Counter[str] = Counter()
        self._seq = 0
        self._lock = threading.Lock()
        self.bus = bus
        self.sub = self.bus.subscribe(self.bus.keys.humans, self._on_message, name=SERVICE)

    # -- per message ----------------------------------------------------
    def _on_message(self, d: Delivery) -> None:
        msg = d.message
        if not isinstance(msg, s.Keypoints2D):
            return  # skeletons share the humans key space (our own output among them)
        with self._lock:
            self.counts["keypoints"] += 1
            cam = self.cameras.get(msg.camera)
            if cam is None:
                self._refuse("unknown_camera", f"no calibration for camera {msg.camera!r}")
                return
            if (msg.res_w, msg.res_h) != (cam.res_w, cam.res_h):
                self._refuse("resolution_mismatch", f"camera {msg.camera}: {msg.res_w}x{msg.res_h} != calibration")
                return
            stream = self._stream(msg.track, msg.camera)
            kp = np.asarray(msg.keypoints, dtype=np.float64)
            conf = np.asarray(msg.confidence, dtype=np.float64)
            frame = normalize_screen(np.concatenate([kp, conf[:, None]], axis=1), cam.res_w, cam.res_h)
            stream.pending.append((msg.t_ns, kp, conf))
            pose = stream.lifter.push(frame)
            if pose is not None:
                self._publish(msg.track, msg.camera, cam, pose, *stream.pending.popleft())

    def _stream(self, track: str, camera: str) -> _Stream:
        key = (track, camera)
        st = self.streams.get(key)
        if st is None:
            st = self.streams[key] = _Stream(StreamingLifter(self.lifter, lookahead=self.lookahead, hop=self.hop))
        st.last_seen = time.monotonic()
        return st

    def flush_idle(self, now: float | None = None) -> int:
        """End every stream silent for ``flush_after_s``, publishing the poses it owes; returns how many."""
        now = time.monotonic() if now is None else now
        published = 0
        with self._lock:
            for key in [k for k, st in self.streams.items() if now - st.last_seen > self.flush_after_s]:
                st = self.streams.pop(key)
                cam = self.cameras[key[1]]
                poses = st.lifter.flush()
                for pose in poses:
                    self._publish(key[0], key[1], cam, pose, *st.pending.popleft())
                self.counts["flushed"] += len(poses)
                published += len(poses)
        return published

    def run(self, stop: threading.Event) -> None:
        """Flush idle streams every ``flush_after_s / 2`` and log a status line every ``status_interval_s``."""
        log.info("perception: %d camera(s), lifter %s, lookahead %d, hop %d, %s stream, placement %s",
                 len(self.cameras), self.lifter.name, self.lookahead, self.hop, self.stream_mode,
                 self.placement)  # fmt: skip
        next_status = time.monotonic() + self.config.status_interval_s
        while not stop.wait(self.flush_after_s / 2):
            try:
                self.flush_idle()
            except Exception:  # a bad frame must not end the loop; the message says which
                log.exception("flushing idle streams failed")
            if time.monotonic() >= next_status:
                next_status += self.config.status_interval_s
                log.info("status: %s", self.stats())

    def _publish(self, track: str, camera: str, cam: Camera, pose: np.ndarray, t_ns: int, px, conf) -> None:
        try:
            if self.placement == "ground":
                if conf[PELVIS] <= 0:
                    self._refuse("pelvis_missing", f"track {track}: pelvis not detected, frame not placed")
                    return
                world = place_on_ground(pose[None], px[None, PELVIS], cam, floor_z=self.floor_z,
                                        ankle_height_m=self.ankle_height_m)[0]  # fmt: skip
            else:
                world = place_by_reprojection(pose[None], px[None], cam, confidence=conf[None])[0]
        except PlacementError as e:
            self._refuse("placement", f"track {track}: {e}")
            return
        self._seq += 1
        msg = s.Skeleton(
            t_ns=t_ns, seq=self._seq, frame="world", track=track, camera=camera, source="perception",
            joints=[[float(v) for v in j] for j in world], confidence=[float(c) for c in np.clip(conf, 0, 1)],
        )  # fmt: skip
        self.bus.publish(msg)
        self.counts["skeletons"] += 1

    def _refuse(self, reason: str, detail: str) -> None:
        first = self.counts[reason] == 0
        self.counts[reason] += 1
        if first:  # once per reason; stats() has the running counts
            log.warning("dropping frames (%s): %s", reason, detail)

    # -- lifecycle ------------------------------------------------------
    def stats(self) -> dict[str, int]:
        """Counts: keypoints received, skeletons published, and each refusal reason."""
        with self._lock:
            return dict(self.counts)

    def close(self) -> None:
        """Undeclare the subscription (the bus stays open)."""
        self.sub.close()


def run(settings: Settings, stop: threading.Event | None = None,
        on_ready: Callable[[PerceptionService], None] | None = None) -> None:
    """Run the perception service until ``stop`` is set (SIGINT / SIGTERM set it when ``stop`` is None)."""
    serve(PerceptionService, settings, name=SERVICE, stop=stop, on_ready=on_ready)
