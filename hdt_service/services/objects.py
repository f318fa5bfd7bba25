"""``hdt serve objects``: 6D poses of the cell's objects from depth frames, on ``hdt/<cell>/object/<id>/pose``.

Objects come from an ``OBJECTS.toml``::

    [[object]]
    id = "board"              # key chunk: the pose goes to hdt/<cell>/object/board/pose
    mesh = "board.stl"        # .ply / .obj / .stl in metres, relative to the TOML file
    symmetric = true          # optional (default false)
    region = [[0.1, -0.4, 0.0], [0.6, 0.4, 0.3]]   # optional: world box (metres) the object stays in

    [camera]                  # the depth camera (folder and OpenCV sources; the simtwin source
    fx = 600.0                # takes the scene camera's own)
    fy = 600.0
    cx = 319.5
    cy = 239.5
    width = 640
    height = 480
    R_world_to_cam = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]   # X_cam = R (X_world - t)
    translation_m = [0.3, 0.0, 1.0]                         # t: the camera centre in the world

Depth frames (:mod:`hdt_service.services.objects_sources`): ``folder:DIR`` (``.npy`` metres / 16-bit
``.png`` millimetres, in name order), ``opencv:N`` (an OpenNI2 depth camera through OpenCV), or
``simtwin:CAMERA`` (the simulation twin's MuJoCo depth render of a scene camera, by its
``hdt/<cell>/sim/render`` queryable).

Per frame and object: a tracked object is refined from its last pose (projective ICP, verified by
rendering); an object never seen, or whose update scored below ``lost_score``, gets a full
estimation (plane removal and clustering, viewpoint retrieval, in-plane rotation, verification,
ICP). With a ``region``, both see only the depth pixels whose world point lies in it, and a pose
centred outside it counts as lost (a worker's hand or a robot link is not taken for the object).
Before the service declares itself up, each estimator runs once on a render of its own model
(:meth:`~hdt_service.perception.objects.estimate.Estimator.warm_up`): on a fresh install numba
compiles then, not on the first live frames. Every published
:class:`~hdt_service.twin.schema.ObjectPose` is in the world frame with the estimator's verified
agreement as ``confidence``; a pose under ``min_confidence`` is not published (the object is
counted as lost).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import BaseModel, Field

from hdt_service.config import Settings
from hdt_service.services.base import serve
from hdt_service.services.objects_config import (
    CameraSpec,
    ObjectsFileError,
    ObjectSpec,
    clear_of_capsules,
    load_objects_file,
)
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus

__all__ = ["CameraSpec", "ObjectSpec", "ObjectsConfig", "ObjectsFileError", "ObjectsService", "ObjectsSettings",
           "load_objects_file", "make_tracks", "run"]

SERVICE = "objects"
log = logging.getLogger(f"hdt.{SERVICE}")


class ObjectsConfig(BaseModel):
    """The object estimator's section (``HDT_OBJECTS__*``, TOML ``[objects]``).

    Attributes:
        objects_file: the OBJECTS.toml. source: ``folder:DIR``, ``opencv:N`` or ``simtwin:CAMERA``.
        rate_hz: frames per second at most (folder and simtwin sources; a camera gives its own).
        loop: a folder source starts over at its end.
        encoder: viewpoint descriptor (auto, learned, classical, or a .pt file); views: codebook size.
        lost_score: a tracking update below this triggers a full estimation.
        min_confidence: poses below this are not published.
        worker_clearance_m: depth pixels within this distance of a worker's body (the planner's capsules
            on each skeleton of ``hdt/<cell>/human/*/skeleton`` at most ``worker_stale_s`` from the
            frame) are left out, so a hand over the bench is not taken for an object; None: no masking.
        status_interval_s: seconds between status log lines.
    """

    objects_file: Path
    source: str = "simtwin:bench"
    rate_hz: float = Field(15.0, gt=0.0, le=1000.0)
    loop: bool = True
    encoder: str = "auto"
    views: int = Field(2000, ge=50, le=50000)
    lost_score: float = Field(0.5, ge=0.0, le=1.0)
    min_confidence: float = Field(0.3, ge=0.0, le=1.0)
    worker_clearance_m: float | None = Field(0.03, ge=0.0, le=1.0)
    worker_stale_s: float = Field(0.5, gt=0.0)
    status_interval_s: float = Field(10.0, gt=0.0)


class ObjectsSettings(Settings):
    """Bus settings plus the object estimator's section."""

    objects: ObjectsConfig


@dataclass
class _Track:
    """One object's estimator and tracking state (camera-frame pose of the last good frame)."""

    spec: ObjectSpec
    estimator: object
    name: str
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    seq: int = 0
    full: int = 0
    tracked: int = 0
    lost: int = 0
    last_ms: float = 0.0


def make_tracks(cfg: ObjectsConfig) -> tuple[list[_Track], CameraSpec | None]:
    """One estimator per object of ``cfg.objects_file`` (its codebook from the cache, or built and cached),
    each warmed up (:meth:`~hdt_service.perception.objects.estimate.Estimator.warm_up`); and the file's camera.

    Raises:
        ObjectsFileError: the objects file (or a mesh it names) is unusable.
    """
    from hdt_service.perception.objects.codebook import get_codebook
    from hdt_service.perception.objects.encoder import load_encoder
    from hdt_service.perception.objects.estimate import Estimator, EstimatorConfig
    from hdt_service.perception.objects.model import load_mesh

    specs, camera = load_objects_file(cfg.objects_file)
    encoder = load_encoder(cfg.encoder)
    tracks: list[_Track] = []
    for spec in specs:
        model = load_mesh(spec.mesh)
        cb = get_codebook(model, encoder, cfg.views, progress=False)
        est = Estimator(model, cb, encoder, EstimatorConfig(lost_score=cfg.lost_score), symmetric=spec.symmetric)
        tracks.append(_Track(spec, est, model.name))
        log.info("object %s: mesh %s (diameter %.3f m), codebook of %d views, %s descriptor; warmed up in "
                 "%.1f s", spec.id, spec.mesh, model.diameter, len(cb), encoder.name, est.warm_up())
    return tracks, camera


class ObjectsService:
    """Estimates and publishes object poses from a depth source (see the module docstring)."""

    name: ClassVar[str] = SERVICE
    hub: ClassVar[bool] = False

    def __init__(self, settings: ObjectsSettings, bus: Bus, source=None) -> None:
        from hdt_service.services.objects_sources import open_source

        self.cfg = settings.objects
        self.bus = bus
        self.tracks, camera = make_tracks(self.cfg)
        self.source = source or open_source(self.cfg.source, bus, camera, self.cfg.rate_hz, self.cfg.loop)
        self.frames = 0
        self.masked_pixels = 0
        self._pubs = {tr.spec.id: bus.publisher(bus.keys.object_pose(tr.spec.id)) for tr in self.tracks}
        self._workers: dict[str, s.Skeleton] = {}
        self._lock = threading.Lock()
        if self.cfg.worker_clearance_m is not None:
            bus.subscribe(bus.keys.skeletons, self._on_skeleton, expected=s.Skeleton, name="objects skeletons")

    def _on_skeleton(self, d) -> None:
        msg: s.Skeleton = d.message
        if msg.frame != "world":
            return
        with self._lock:
            self._workers[msg.track] = msg

    def worker_capsules(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """The body capsules ``(S, 2, 3)`` and radii (+ clearance) ``(S,)`` of every worker seen near ``t_ns``."""
        from hdt_service.sim.human.body import HUMAN_RADII, skeleton_capsules

        window = self.cfg.worker_stale_s * 1e9
        with self._lock:
            near = [m for m in self._workers.values() if abs(t_ns - m.t_ns) <= window]
            for track in [k for k, m in self._workers.items() if t_ns - m.t_ns > 10 * window]:
                del self._workers[track]  # a track perception ended: its last skeleton is forgotten
        segs = [skeleton_capsules(j) for j in (m.joints_array() for m in near) if np.isfinite(j).all()]
        if not segs:
            return np.zeros((0, 2, 3)), np.zeros(0)
        radii = np.tile(HUMAN_RADII + (self.cfg.worker_clearance_m or 0.0), len(segs))
        return np.concatenate(segs), radii

    def process(self, depth: np.ndarray, t_ns: int) -> list[s.ObjectPose]:
        """Estimate (or track) every object in one frame; publish and return the poses that passed."""
        from hdt_service.perception.objects.estimate import EstimationError
        from hdt_service.skeleton.rotations import matrix_to_quat

        cam = self.source.camera
        K = cam.intrinsics
        out = []
        self.frames += 1
        segs, radii = self.worker_capsules(t_ns) if self.cfg.worker_clearance_m is not None else ((), ())
        for tr in self.tracks:
            est = None
            seen = tr.spec.in_region(depth, cam)  # only the pixels where this object can be
            if len(segs):  # and none of a worker's body (a hand has an object's size)
                cleared = clear_of_capsules(seen, cam, segs, radii)
                self.masked_pixels += int((seen > 0).sum() - (cleared > 0).sum())
                seen = cleared
            try:
                if tr.R is not None:
                    est = tr.estimator.track(seen, K, tr.R, tr.t)
                    tr.tracked += 1
                if est is None or est.score < self.cfg.lost_score or not self._inside(tr, est):
                    est = tr.estimator.estimate(seen, K, None)
                    tr.full += 1
            except EstimationError as e:
                log.debug("object %s not found: %s", tr.spec.id, e)
                est = None
            if est is None or est.score < self.cfg.min_confidence or not self._inside(tr, est):
                tr.R = tr.t = None
                tr.lost += 1
                continue
            tr.R, tr.t, tr.last_ms = est.R, est.t, est.ms
            Rw, tw = cam.to_world(est.R, est.t)
            q = matrix_to_quat(Rw)
            msg = s.ObjectPose(t_ns=t_ns, seq=tr.seq, frame="world", id=tr.spec.id, model=tr.name,
                               position=tuple(float(v) for v in tw), orientation=tuple(float(v) for v in q),
                               confidence=float(min(max(est.score, 0.0), 1.0)))
            tr.seq += 1
            self._pubs[tr.spec.id].put(msg)
            out.append(msg)
        return out

    def _inside(self, tr: _Track, est) -> bool:
        """Whether the estimate's model centre lies in the object's region (world frame)."""
        if tr.spec.region is None:
            return True
        _, centre = self.source.camera.to_world(est.R, est.R @ tr.estimator.model.centre + est.t)
        return tr.spec.contains(centre)

    def run(self, stop: threading.Event) -> None:
        """Process frames as the source gives them until ``stop`` is set (or a finite source ends)."""
        last_status = time.monotonic()
        while not stop.is_set():
            frame = self.source.next(stop)
            if frame is None:
                if self.source.finished:
                    log.info("source %s ended after %d frames", self.cfg.source, self.frames)
                    return
                continue
            depth, t_ns = frame
            try:
                self.process(depth, t_ns)
            except Exception as e:  # one bad frame never stops the service
                log.warning("frame dropped: %s: %s", type(e).__name__, e)
            if time.monotonic() - last_status > self.cfg.status_interval_s:
                last_status = time.monotonic()
                log.info("frames %d, worker pixels left out %d; %s", self.frames, self.masked_pixels, "; ".join(
                    f"{tr.spec.id}: full {tr.full} tracked {tr.tracked} lost {tr.lost} last {tr.last_ms:.1f} ms"
                    for tr in self.tracks))

    def close(self) -> None:
        self.source.close()


def run(settings: ObjectsSettings, stop: threading.Event | None = None, on_ready=None) -> None:
    """Run the object estimator until ``stop`` is set (SIGINT / SIGTERM when None)."""
    serve(ObjectsService, settings, name=SERVICE, stop=stop, on_ready=on_ready, blas_threads=1)
