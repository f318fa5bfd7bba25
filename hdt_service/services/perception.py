"""``hdt serve perception``: 2D keypoints (from the bus, detector files or a simulated camera) -> 3D world skeletons.

Sources (``--source``, :mod:`hdt_service.perception.sources`):

* ``bus`` (default): ``hdt/<cell>/human/*/keypoints2d`` from a detector or camera driver. Each
  (track, camera) stream is taken as tracked by its publisher (``hdt-detect``, ``hdt replay``);
  its skeleton goes out on the same track id.
* ``openpose:DIR``, ``coco:FILE``, ``h36m2d:FILE:SUBJECT:ACTION:CAMERA``: detector output on disk,
  paced at ``--fps`` like a camera (frame k stamped ``t0 + k / fps``); the service ends when the
  file is done. ``sim``: the simulation twin's worker seen by one camera of the cameras file
  through the detector-noise model, endless.

For a file or simulated source every frame goes through the multi-person :class:`~hdt_service.
perception.tracking.Tracker` (stable track ids, birth after ``birth_frames``, death after
``lost_after_s``), and each confirmed track publishes its ``keypoints2d`` (the tracked, filled
2D) and its ``skeleton``. Every published message carries the source frame's ``t_ns``, its
``frame_index`` and ``latency_s`` (frame time -> publication).

Per track: missing joints (the :mod:`~hdt_service.perception.lifter.masking` convention) are held
for up to ``fill_limit_s`` (:class:`~hdt_service.perception.tracking.JointFiller`), beyond that
reported missing (``missing`` flags, confidence 0) and shown to the lifter where the 2D pose prior
puts them (:mod:`~hdt_service.perception.lifter.pose_prior`; ``pose_prior = "none"``: masked); one
:class:`~hdt_service.perception.lifter.streaming.StreamingLifter` per track (``lookahead`` frames
late; 0 = causal, the shipped DSTformer with cached keys/values). The root-relative pose is placed
in the world with the camera's calibration: from the depth image at the pelvis and hips (``--depth DIR``,
:mod:`hdt_service.perception.depth`), else by reprojection (default), reprojection scaled per track by
the floor contact (``floor-scale``) or the ground plane (:mod:`hdt_service.perception.placement`).

What it refuses, counted per reason (``stats()``) and logged once per reason, never raised:
keypoints from a camera it has no calibration for, frames out of order or with a timestamp it
has already seen (per camera, or per bus stream), frames whose pelvis is undetected under ground
placement, placements the geometry cannot satisfy; the source's own skipped frames are counted as
``skipped_<reason>``. A bus stream silent for ``flush_after_s`` publishes the poses it still owes
and ends; a tracked person who leaves for longer than ``lost_after_s`` ends the same way and comes
back as a new track.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
import torch
from pydantic import BaseModel, Field
from threadpoolctl import threadpool_limits

from hdt_service.config import Settings
from hdt_service.perception.lifter.lifter import Lifter
from hdt_service.perception.lifter.pose_prior import lifter_input, load_pose_prior
from hdt_service.perception.lifter.streaming import StreamingLifter
from hdt_service.perception.placement import FloorScale, PlacementError, place_by_reprojection, place_on_ground
from hdt_service.perception.sources import FrameSource, SourceError, SourceFrame, paced
from hdt_service.perception.tracking import JointFiller, Tracker, TrackerConfig
from hdt_service.services.base import serve
from hdt_service.skeleton.camera import Camera, normalize_screen
from hdt_service.skeleton.layouts import H36M17
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus, Delivery

SERVICE = "perception"
log = logging.getLogger(f"hdt.{SERVICE}")
PELVIS = H36M17.index("pelvis")
NS = 1_000_000_000
SOURCE_KINDS = ("bus", "openpose", "coco", "h36m2d", "sim")


class PerceptionConfig(BaseModel):
    """The perception service's section (``HDT_PERCEPTION__*``, TOML ``[perception]``).

    Attributes:
        source: ``bus``, ``openpose:DIR``, ``coco:FILE``, ``h36m2d:FILE:SUBJECT:ACTION:CAMERA`` or ``sim``.
        model: lifter name (``ac-hpe``, ``ac-hpe-full``, ``tcn``, ``mlp``) or a ``.pt`` path.
        cameras_file: cameras JSON (the ``hdt eval h36m --cameras-file`` format) with this cell's rig
            (``h36m2d`` without one: the built-in Human3.6M calibration).
        subject: which entry of the cameras file is the rig (default: the only one; ``h36m2d``: its SUBJECT).
        camera: the camera a file or ``sim`` source sees through: an id or an index into the rig
            (default: the rig's only camera; ``h36m2d``: its CAMERA).
        fps: frame rate at which file sources are paced, and of the simulated camera, Hz.
        depth_dir: folder of depth images aligned with the colour camera (16-bit PNG millimetres or
            float ``.npy`` metres), matched to the frames by name stem, else by sorted order.
        lookahead: frames of delay of the streaming lifter (0 = causal).
        placement: ``reprojection`` (default), ``floor-scale`` (reprojection of the pose scaled per
            track by the feet's floor contact, mixed with the lifter's size: 14.8 vs 19.5 cm mean root
            error on ``bench/placement_validation.py``'s views, but only with the right ``floor_z``,
            which the default does not know: the simulation twin's floor is at -0.80 m) or ``ground``
            (see :mod:`~hdt_service.perception.placement`).
        floor_z: world height of the floor, metres (``ground``, ``floor-scale``).
        ankle_height_m: ankle joint height above the floor when standing, metres (``ground``, ``floor-scale``).
        floor_lifter_weight: ``floor-scale``'s weight of the lifter's own size against the floor's factor
            (:class:`~hdt_service.perception.placement.FloorScale`'s ``lifter_weight``); 0 trusts the floor
            alone, for a lifter whose metric size is known to be off for these people or cameras.
        fill_limit_s: a missing joint is held at its last observed position (confidence halved) for
            up to this many seconds, then reported missing (0 = never held).
        pose_prior: what the lifter is shown for a joint reported missing: the conditional mean of this
            2D pose prior (a name in the models dir, ``<name>.npz``, or a path; see
            :mod:`~hdt_service.perception.lifter.pose_prior`), or ``"none"``: masked, ``(0, 0, 0)``. The
            joint stays reported missing on the bus either way.
        gate: largest tracking cost (mean joint distance / person image size).
        birth_frames: consecutive detected frames before a new person gets a track and is published.
        lost_after_s: a track unmatched this long (source time) ends; the person comes back as a new track.
        min_joints: detections with fewer detected joints are ignored (ghosts, fragments).
        min_score: COCO results with a lower ``score`` are left out.
        sim_noise: the ``sim`` source passes its projections through the detector-noise model.
        sim_seed: random seed of the ``sim`` source (worker motion and detector noise).
        flush_after_s: a bus stream silent this long publishes the poses it still owes and ends.
        torch_threads: torch intra-op threads of this process (``torch.set_num_threads``), and BLAS's
            (the stream kernel's products of several people). 1 by default: the per-frame stream was
            hundreds of small torch ops, and with 2 threads their OpenMP workers fought the service's
            own threads (a one-off harness calling ``demo.live_twin``: p50 latency 258 ms with 2, 8.5 ms
            with 1; ``make demo`` prints its own p50).
        status_interval_s: seconds between status log lines.
        stall_after_s: bus source: keypoints frames keep arriving but no skeleton has gone out for this
            long: one warning with the counts (which refusal took them), and one line when skeletons
            flow again. A refusal reason is logged only the first time it occurs; this says when a
            stream of frames is being refused now.
        bus_queue: keypoints frames (all tracks) held between the bus and the lifter, drop-oldest.
        max_backlog_s: a bus frame that waited longer than this in that queue is dropped (counted
            ``backlog``), seconds: a process starved of CPU catches up with the camera rather than
            lifting frames the planner would only find stale (its ``stale_after_s`` is 0.1 s; this
            leaves half of it to the lift, the placement and the bus). It was 0.25 s until
            2026-12-24: on a host where the demo's ten processes kept both cores busy, perception
            lifted about 39 of the clip's 50 frames a second and settled at the limit, every skeleton
            220-245 ms old (p50), and the planner held the arm for staleness: four `hdt demo
            --headless` runs took 80 s, 124 s, 124 s (one on the code before that day's MPC change)
            and timed out at 150 s. With 0.05 s, four runs on the same host: 8-22 % of the frames
            dropped, skeletons 35-59 ms old (p50, p99 95-106 ms), the task done in 6.6-19.1 s.
    """

    source: str = "bus"
    model: str = "ac-hpe"
    cameras_file: Path | None = None
    subject: str | None = None
    camera: str | None = None
    fps: float = Field(50.0, gt=0.0, le=1000.0)
    depth_dir: Path | None = None
    lookahead: int = Field(0, ge=0)
    placement: Literal["reprojection", "ground", "floor-scale"] = "reprojection"
    floor_z: float = 0.0
    ankle_height_m: float = 0.07
    floor_lifter_weight: float = Field(0.35, ge=0.0, le=1.0)
    fill_limit_s: float = Field(0.1, ge=0.0)
    pose_prior: str = "pose_prior"
    gate: float = Field(0.5, gt=0.0)
    birth_frames: int = Field(3, ge=1)
    lost_after_s: float = Field(1.0, gt=0.0)
    min_joints: int = Field(6, ge=1, le=17)
    min_score: float = Field(0.0, ge=0.0)
    sim_noise: bool = True
    sim_seed: int = 0
    flush_after_s: float = Field(0.25, gt=0.0)
    bus_queue: int = Field(64, ge=1)
    max_backlog_s: float = Field(0.05, gt=0.0)
    torch_threads: int = Field(1, ge=1)
    status_interval_s: float = Field(10.0, gt=0.0)
    stall_after_s: float = Field(2.0, gt=0.0)

    def source_kind(self) -> str:
        """``bus``, ``openpose``, ``coco``, ``h36m2d`` or ``sim``; ValueError for anything else."""
        kind, sep, rest = self.source.partition(":")
        if kind not in SOURCE_KINDS or (kind in ("bus", "sim")) == bool(sep) or (sep and not rest):
            raise ValueError(f"--source must be bus, openpose:DIR, coco:FILE, h36m2d:FILE:SUBJECT:ACTION:CAMERA "
                             f"or sim; got {self.source!r}")  # fmt: skip
        return kind

    def tracker(self) -> TrackerConfig:
        return TrackerConfig(gate=self.gate, birth_frames=self.birth_frames, lost_after_s=self.lost_after_s,
                             min_joints=self.min_joints)  # fmt: skip


class PerceptionSettings(Settings):
    """Bus settings plus the perception service's section."""

    perception: PerceptionConfig = Field(default_factory=PerceptionConfig)


# ------------------------------------------------------------ construction --
def load_rig(config: PerceptionConfig) -> dict[str, Camera]:
    """The calibrated cameras of the config by id (an ``h36m2d`` source: its subject's); raises ValueError."""
    from hdt_service.skeleton.camera import cameras_for, load_cameras

    if config.source_kind() == "h36m2d":
        from hdt_service.perception.sources import H36M2DSpec

        spec = H36M2DSpec.parse(config.source.partition(":")[2])
        rig = load_cameras(config.cameras_file) if config.cameras_file is not None else None
        try:
            cams = cameras_for(config.subject or spec.subject, rig)
        except (KeyError, ValueError) as e:
            raise ValueError(f"no calibration for subject {config.subject or spec.subject}: {e}") from None
        return {c.id: c for c in cams}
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


def pick_camera(cameras: dict[str, Camera], which: str | None) -> Camera:
    """The camera named by id or index ``which`` (default: the only one); ValueError lists the choices."""
    ids = list(cameras)
    if which is None:
        if len(ids) != 1:
            raise ValueError(f"the rig has cameras {ids}: pass --camera (an id or an index 0..{len(ids) - 1})")
        return cameras[ids[0]]
    if which in cameras:
        return cameras[which]
    if which.isdigit() and int(which) < len(ids):
        return cameras[ids[int(which)]]
    raise ValueError(f"--camera {which!r} is neither an id nor an index of the rig's cameras {ids}")


def build_source(config: PerceptionConfig, cameras: dict[str, Camera]) -> FrameSource | None:
    """The configured 2D source (None for ``bus``); :class:`SourceError` / ValueError say what is wrong."""
    from hdt_service.perception import sources as src

    kind = config.source_kind()
    arg = config.source.partition(":")[2]
    if kind == "bus":
        return None
    if kind == "h36m2d":
        spec = src.H36M2DSpec.parse(arg)
        ids = list(cameras)
        if not 0 <= spec.camera < len(ids):
            raise SourceError(f"h36m2d source: camera must be 0..{len(ids) - 1} for {spec.subject}, got {spec.camera}")
        return src.H36M2DClip(spec, ids[spec.camera])
    cam = pick_camera(cameras, config.camera)
    if kind == "openpose":
        return src.OpenPoseFolder(arg, cam.id)
    if kind == "coco":
        return src.CocoResults(arg, cam.id, min_score=config.min_score)
    return _sim_source(config, cam)


def _sim_source(config: PerceptionConfig, cam: Camera) -> FrameSource:
    """The simulation twin's worker (the env's HMM worker) seen by ``cam`` through the detector model."""
    from hdt_service.data.detections import DetectorNoise, FalseDetections
    from hdt_service.perception.sources import ProjectedSource
    from hdt_service.sim.env import make_human

    shipped = Path(__file__).resolve().parents[2] / "models" / "worker_hmm" / "hrc_worker_hmm.npz"
    human = make_human("hmm", hmm_path=shipped if shipped.is_file() else None)
    rng = np.random.default_rng(config.sim_seed)
    first = [human.reset(rng)]
    dt = 1.0 / config.fps

    def step() -> np.ndarray:
        return first.pop() if first else human.step(dt)

    noise, false = (DetectorNoise(), FalseDetections()) if config.sim_noise else (None, None)
    return ProjectedSource(step, cam, fps=config.fps, noise=noise, false=false, seed=config.sim_seed)


class DepthFrames:
    """Depth images of a folder matched to source frames: by name stem, else by sorted order.

    :meth:`load` reads only the rows that the frame's pelvis and hip joints (all its people) fall in, plus
    ``margin_px`` (the sampling window and joints held from earlier frames): a PNG's cost is its
    decompression, which stops after the last row needed (:func:`~hdt_service.perception.depth.load_depth`).
    """

    def __init__(self, folder: str | Path, margin_px: int = 24) -> None:
        from hdt_service.perception import depth

        self._depth = depth
        self.files = depth.depth_files(folder)
        self.by_stem = {p.stem: p for p in self.files}
        self.margin_px = int(margin_px)

    def rows_for(self, frame: SourceFrame) -> tuple[int, int] | None:
        """Image rows ``(first, last)`` spanning the frame's detected pelvis and hips (+ margin); None: all rows."""
        people = np.asarray(frame.people, dtype=np.float64)
        if people.ndim != 3 or not len(people):
            return None
        torso = people[:, list(self._depth.HIPS)]  # the joints root_from_depth samples by default
        v = torso[..., 1][(torso[..., 2] > 0) & np.isfinite(torso[..., :2]).all(-1)]
        if not v.size:
            return None
        return int(np.floor(v.min())) - self.margin_px, int(np.ceil(v.max())) + self.margin_px

    def path_for(self, frame: SourceFrame) -> Path | None:
        stem = Path(frame.name).name.removesuffix(".json").removesuffix("_keypoints")
        if stem in self.by_stem:
            return self.by_stem[stem]
        return self.files[frame.index] if frame.index < len(self.files) else None

    def load(self, frame: SourceFrame) -> np.ndarray | None:
        path = self.path_for(frame)
        return None if path is None else self._depth.load_depth(path, rows=self.rows_for(frame))


def _latency(t_ns: int) -> float | None:
    """Seconds from ``t_ns`` to now (wall clock), at least 0; None when ``t_ns`` is not a recent time
    (a recording's own old stamps: beyond the schema's 1e6 s, a latency says nothing)."""
    lat = (time.time_ns() - t_ns) / NS
    return max(0.0, lat) if lat < 1e6 else None


# ------------------------------------------------------------------ streams --
@dataclass
class _Pending:
    """A frame pushed into a track's lifter, waiting for its pose."""

    t_ns: int
    keypoints: np.ndarray  # (17, 3) filled pixels + confidence
    missing: np.ndarray  # (17,) bool
    frame_index: int | None
    depth: _FrameDepth | None


class _FrameDepth:
    """One source frame's depth image, shared by the tracks of the frame: :meth:`get` waits for the
    read-ahead (or reads the file now) once, and counts a missing or bad file once per frame."""

    def __init__(self, service: PerceptionService, pending: Future | None, frame: SourceFrame) -> None:
        self._service, self._pending, self._frame = service, pending, frame
        self._done, self._image = False, None

    def get(self) -> np.ndarray | None:
        """The image (``(H, W)`` metres, 0 = missing) or None (counted as ``no_depth`` / ``bad_depth``; lock held)."""
        if not self._done:
            svc = self._service
            image, error = self._pending.result() if self._pending is not None else svc._read_depth(self._frame)
            self._done, self._image, self._pending = True, image, None
            if error is not None:
                svc._refuse("bad_depth", error)
            elif image is None:
                svc.counts["no_depth"] += 1
        return self._image


@dataclass
class _Stream:
    """One (track, camera) stream: its lifter state, joint filler and the frames still owed a pose."""

    lifter: StreamingLifter
    filler: JointFiller
    pending: deque[_Pending] = field(default_factory=deque)
    last_seen: float = 0.0
    last_t_ns: int = -1


class PerceptionService:
    """Lift every 2D stream of the cell and publish world skeletons.

    Args:
        settings: bus settings and the ``perception`` section (:class:`PerceptionConfig`).
        bus: an open bus (injected).
        lifter: a ready lifter (tests, the demo); default ``load_lifter(config.model)``.
        cameras: calibrated cameras by id (the id in ``Keypoints2D.camera``); default the config's.
        source: a ready 2D source; default :func:`build_source` of the config (None = the bus).
    """

    name: ClassVar[str] = SERVICE
    hub: ClassVar[bool] = False

    def __init__(self, settings: Settings, bus: Bus, *, lifter: Lifter | None = None,
                 cameras: dict[str, Camera] | None = None, source: FrameSource | None = None) -> None:
        cfg = settings.perception if isinstance(settings, PerceptionSettings) else PerceptionConfig()
        if lifter is None:
            from hdt_service.perception.lifter.registry import load_lifter

            lifter = load_lifter(cfg.model)
        cameras = load_rig(cfg) if cameras is None else cameras
        if not cameras:
            raise ValueError("perception needs at least one calibrated camera")
        if source is None and cfg.source_kind() != "bus":
            source = build_source(cfg, cameras)
        if cfg.depth_dir is not None and source is None:
            raise ValueError("--depth needs a file or sim source (the bus carries no frame index to match)")
        torch.set_num_threads(cfg.torch_threads)
        self.settings, self.config = settings, cfg
        self.lifter = lifter
        self.pose_prior = load_pose_prior(cfg.pose_prior)
        self.cameras = cameras
        self.source = source
        self._derived = tuple(source.derived_joints) if source is not None else ()
        self.depth = DepthFrames(cfg.depth_dir) if cfg.depth_dir is not None else None
        self.lookahead = cfg.lookahead
        self.hop = self.lookahead + 1 if lifter.supports_window_hop else 1
        # Built once here so bad settings fail at start, not on the first frame; "cached" or "window".
        probe = StreamingLifter(lifter, lookahead=self.lookahead, hop=self.hop)
        self.stream_mode = probe.mode
        if probe.mode == "cached":
            # The cached stream's kernel compiles (or loads from numba's cache) on its first frame: now, not
            # while the first person waits (seconds from an empty cache; `hdt warm-up` fills it).
            probe.push(np.zeros((17, 3), dtype=np.float32))
            # Loaded now (the kernel's products of several people call it): held to the same threads.
            threadpool_limits(cfg.torch_threads, user_api="blas")
        self.placement = cfg.placement
        self.floor_z = cfg.floor_z
        self.ankle_height_m = cfg.ankle_height_m
        self.floor_lifter_weight = cfg.floor_lifter_weight
        self.flush_after_s = cfg.flush_after_s
        self.streams: dict[tuple[str, str], _Stream] = {}
        self.trackers: dict[str, Tracker] = {}
        self.last_frame_t: dict[str, int] = {}
        self._depth_ahead: dict[int, Future] = {}  # frame index -> its depth image, loading
        self._floor: dict[tuple[str, str], FloorScale] = {}  # (track, camera) -> its size factor (floor-scale)
        self.counts: Counter[str] = Counter()
        self.latencies: deque[float] = deque(maxlen=1000)
        self._seq = 0
        self._looks: deque[tuple[float, int, int]] = deque()  # check_stall's (time, keypoints, skeletons)
        self._stalled = False
        self._lock = threading.Lock()
        self.bus = bus
        self.sub = None
        if source is None:
            # keypoints only (not the skeletons beside them, our own output among them), and a short queue:
            # a starved process drops the oldest frames and stays with the camera instead of falling behind it
            self.sub = self.bus.subscribe(self.bus.keys.all_keypoints2d, self._on_message, name=SERVICE,
                                          queue_size=self.config.bus_queue)

    # -- bus source -----------------------------------------------------
    def _on_message(self, d: Delivery) -> None:
        msg = d.message
        if not isinstance(msg, s.Keypoints2D):
            return
        with self._lock:
            self.counts["keypoints"] += 1
            waited_s = (time.time_ns() - d.t_recv_ns) / 1e9  # in our own queue: our clock only
            if waited_s > self.config.max_backlog_s:
                self._refuse("backlog", f"track {msg.track}: frame waited {waited_s:.3f} s in the queue "
                                        f"(> {self.config.max_backlog_s} s): dropped to catch up")  # fmt: skip
                return
            cam = self.cameras.get(msg.camera)
            if cam is None:
                self._refuse("unknown_camera", f"no calibration for camera {msg.camera!r}")
                return
            if (msg.res_w, msg.res_h) != (cam.res_w, cam.res_h):
                self._refuse("resolution_mismatch", f"camera {msg.camera}: {msg.res_w}x{msg.res_h} != calibration")
                return
            stream = self._stream(msg.track, msg.camera)
            if not self._in_order(stream.last_t_ns, msg.t_ns, f"track {msg.track} camera {msg.camera}"):
                return
            stream.last_t_ns = msg.t_ns
            kp = np.concatenate([np.asarray(msg.keypoints, dtype=np.float64),
                                 np.asarray(msg.confidence, dtype=np.float64)[:, None]], axis=1)  # fmt: skip
            self._push(msg.track, cam, stream, msg.t_ns, kp, msg.frame_index, None)

    def _in_order(self, last_t_ns: int, t_ns: int, where: str) -> bool:
        """False (refused and counted) for a frame not newer than the stream's newest."""
        if t_ns > last_t_ns:
            return True
        reason = "duplicate_t" if t_ns == last_t_ns else "out_of_order"
        self._refuse(reason, f"{where}: frame t_ns {t_ns} {'repeats' if t_ns == last_t_ns else 'is older than'} "
                             f"{last_t_ns}")  # fmt: skip
        return False

    def _stream(self, track: str, camera: str) -> _Stream:
        key = (track, camera)
        st = self.streams.get(key)
        if st is None:
            st = self.streams[key] = _Stream(StreamingLifter(self.lifter, lookahead=self.lookahead, hop=self.hop),
                                             JointFiller(self.config.fill_limit_s))  # fmt: skip
        st.last_seen = time.monotonic()
        return st

    def flush_idle(self, now: float | None = None) -> int:
        """End every stream silent for ``flush_after_s``, publishing the poses it owes; returns how many."""
        now = time.monotonic() if now is None else now
        with self._lock:
            return sum(self._end(k) for k, st in list(self.streams.items()) if now - st.last_seen > self.flush_after_s)

    def _end(self, key: tuple[str, str]) -> int:
        """End one stream: publish the poses it still owes (lock held); returns how many."""
        st = self.streams.pop(key)
        cam = self.cameras[key[1]]
        poses = st.lifter.flush()
        for pose in poses:
            self._publish(key[0], cam, pose, st.pending.popleft())
        self._floor.pop(key, None)
        self.counts["flushed"] += len(poses)
        return len(poses)

    # -- file and simulated sources -------------------------------------
    def process_frame(self, t_ns: int, frame: SourceFrame) -> None:
        """Track, lift and publish one source frame stamped ``t_ns`` (file / sim sources)."""
        with self._lock:
            self.counts["frames"] += 1
            cam = self.cameras.get(frame.camera)
            if cam is None:
                self._refuse("unknown_camera", f"no calibration for camera {frame.camera!r}")
                return
            if not self._in_order(self.last_frame_t.get(frame.camera, -1), t_ns, f"camera {frame.camera}"):
                return
            self.last_frame_t[frame.camera] = t_ns
            tracker = self.trackers.setdefault(frame.camera, Tracker(self.config.tracker()))
            upd = tracker.update(t_ns, frame.people)
            self.counts["detections"] += len(frame.people)
            self.counts["ignored_detections"] += upd.ignored
            self.counts["tracks_born"] += len(upd.born)
            for tr in upd.ended:
                self.counts["tracks_ended"] += 1
                if (tr.id, frame.camera) in self.streams:
                    self._end((tr.id, frame.camera))
            depth = self._depth_for(frame) if self.depth is not None else None
            # every person in view through the lifter together (one pass of its layers for all of them)
            tracks = [(tr.id, self._stream(tr.id, frame.camera)) for tr, _ in upd.matched]
            frames = [self._prepare(track, cam, st, t_ns, det, frame.index, depth, publish_2d=True)
                      for (track, st), (_, det) in zip(tracks, upd.matched, strict=True)]  # fmt: skip
            try:
                poses = StreamingLifter.push_many([st.lifter for _, st in tracks], frames)
            except Exception:  # no pose for this frame: its queued entries go, or each later pose would get
                for _, st in tracks:  # the entry of the frame before its own (time, 2D, depth)
                    st.pending.pop()
                raise
            for (track, st), pose in zip(tracks, poses, strict=True):
                if pose is not None:
                    self._publish(track, cam, pose, st.pending.popleft())

    def _read_ahead(self, source: FrameSource, ahead: int = 2) -> Iterator[SourceFrame]:
        """``source``'s frames; with ``--depth``, each frame's depth image starts loading ``ahead`` frames
        before the frame is handed out (a file source's frames are all there; a camera driver buffers
        likewise), so its decoding (10-20 ms of CPU for a 1000 x 1000 PNG) runs beside the lifting of the
        frames before it rather than in front of its own: read and lift in series would need more than
        one 30 Hz frame period."""
        if self.depth is None:
            yield from source
            return
        from concurrent.futures import ThreadPoolExecutor

        queued: deque[SourceFrame] = deque()
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="depth") as pool:
            for frame in source:
                self._depth_ahead[frame.index] = pool.submit(self._read_depth, frame)
                queued.append(frame)
                if len(queued) > ahead:
                    yield queued.popleft()
            while queued:
                yield queued.popleft()
            self._depth_ahead.clear()

    def _read_depth(self, frame: SourceFrame) -> tuple[np.ndarray | None, str | None]:
        """The frame's depth image or None, and what was wrong with its file (None if nothing); no shared state."""
        try:
            return self.depth.load(frame), None
        except (OSError, ValueError) as e:  # DepthError is a ValueError: a bad depth file loses only its depth
            return None, str(e)

    def _depth_for(self, frame: SourceFrame) -> _FrameDepth:
        """The frame's depth image, read ahead (or, for a frame not read ahead, read where it is first
        needed): the lifter does not need it, only the placement of its poses does."""
        pending = self._depth_ahead.pop(frame.index, None)
        return _FrameDepth(self, pending, frame)

    def finish(self) -> None:
        """End every stream (the source is done), publishing the poses still owed."""
        with self._lock:
            for key in list(self.streams):
                self._end(key)

    # -- per track --------------------------------------------------------
    def _push(self, track: str, cam: Camera, stream: _Stream, t_ns: int, keypoints: np.ndarray,
              frame_index: int | None, depth: _FrameDepth | None, publish_2d: bool = False) -> None:
        """Fill, mask and lift one frame of a track (lock held); publish what comes out."""
        pose = stream.lifter.push(self._prepare(track, cam, stream, t_ns, keypoints, frame_index, depth, publish_2d))
        if pose is not None:
            self._publish(track, cam, pose, stream.pending.popleft())

    def _prepare(self, track: str, cam: Camera, stream: _Stream, t_ns: int, keypoints: np.ndarray,
                 frame_index: int | None, depth: _FrameDepth | None, publish_2d: bool) -> np.ndarray:
        """Fill and mask one frame of a track and queue what its pose will need (lock held); the lifter's input."""
        filled = stream.filler.fill(t_ns, keypoints)
        self.counts["joints_held"] += int(filled.held.sum())
        self.counts["joints_missing"] += int(filled.missing.sum())
        # A joint the source's layout has no point for (OpenPose's and COCO's spine, a midpoint) is shown to the
        # lifter at the prior's estimate; the published 2D and skeleton keep the file's.
        frame = lifter_input(normalize_screen(filled.keypoints, cam.res_w, cam.res_h), filled.missing,
                             self.pose_prior, self._derived)
        entry = _Pending(t_ns, filled.keypoints, filled.missing, frame_index, depth)
        if publish_2d:
            self._publish_2d(track, cam, entry)
        stream.pending.append(entry)
        return frame

    def _place(self, track: str, cam: Camera, pose: np.ndarray, e: _Pending) -> np.ndarray | None:
        """World joints ``(17, 3)`` of a lifted root-relative camera-frame ``pose``; None if refused."""
        px, conf = e.keypoints[:, :2], np.where(e.missing, 0.0, e.keypoints[:, 2])
        depth = e.depth.get() if e.depth is not None else None
        if depth is not None:
            from hdt_service.perception.depth import root_from_depth

            try:
                root = root_from_depth(np.concatenate([px, conf[:, None]], axis=1), depth, cam, pose)
            except ValueError as err:  # e.g. a depth image of another resolution: this frame falls back
                self._refuse("bad_depth", f"track {track}: {err}")
                root = None
            if root is not None:
                self.counts["placed_by_depth"] += 1
                return cam.camera_to_world(np.asarray(root)[None, :] + pose)
            self.counts["depth_fallback"] += 1
        try:
            if self.placement == "ground":
                if conf[PELVIS] <= 0:
                    self._refuse("pelvis_missing", f"track {track}: pelvis not detected, frame not placed")
                    return None
                return place_on_ground(pose[None], px[None, PELVIS], cam, floor_z=self.floor_z,
                                       ankle_height_m=self.ankle_height_m)[0]  # fmt: skip
            if self.placement == "floor-scale":
                floor = self._floor.get((track, cam.id))
                if floor is None:
                    floor = self._floor[(track, cam.id)] = FloorScale(
                        cam, floor_z=self.floor_z, ankle_height_m=self.ankle_height_m,
                        lifter_weight=self.floor_lifter_weight)
                return floor.place(pose, px, conf)
            return place_by_reprojection(pose[None], px[None], cam, confidence=conf[None])[0]
        except PlacementError as err:
            self._refuse("placement", f"track {track}: {err}")
            return None

    def _publish(self, track: str, cam: Camera, pose: np.ndarray, e: _Pending) -> None:
        world = self._place(track, cam, pose, e)
        if world is None:
            return
        self._seq += 1
        latency = _latency(e.t_ns)
        msg = s.Skeleton(
            t_ns=e.t_ns, seq=self._seq, frame="world", track=track, camera=cam.id, source="perception",
            joints=tuple(tuple(j) for j in world.tolist()),
            confidence=tuple(np.where(e.missing, 0.0, np.clip(e.keypoints[:, 2], 0, 1)).tolist()),
            missing=tuple(bool(m) for m in e.missing), frame_index=e.frame_index, latency_s=latency,
        )  # fmt: skip
        self.bus.publish(msg)
        if latency is not None:
            self.latencies.append(latency)
        self.counts["skeletons"] += 1

    def _publish_2d(self, track: str, cam: Camera, e: _Pending) -> None:
        self._seq += 1
        msg = s.Keypoints2D(
            t_ns=e.t_ns, seq=self._seq, frame=f"camera:{cam.id}", track=track, camera=cam.id,
            keypoints=tuple(tuple(p) for p in e.keypoints[:, :2].tolist()),
            confidence=tuple(np.clip(e.keypoints[:, 2], 0, 1).tolist()), res_w=int(cam.res_w),
            res_h=int(cam.res_h), frame_index=e.frame_index, latency_s=_latency(e.t_ns),
        )  # fmt: skip
        self.bus.publish(msg)
        self.counts["keypoints2d_out"] += 1

    def _refuse(self, reason: str, detail: str) -> None:
        first = self.counts[reason] == 0
        self.counts[reason] += 1
        if first:  # once per reason; stats() has the running counts
            log.warning("dropping frames (%s): %s", reason, detail)

    # -- lifecycle ------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Bus: flush idle streams until ``stop``. File / sim: pace the source at ``fps``, then end."""
        log.info("perception: source %s, %d camera(s), lifter %s, lookahead %d, hop %d, %s stream, placement %s%s",
                 self.source.describe() if self.source else "bus", len(self.cameras), self.lifter.name,
                 self.lookahead, self.hop, self.stream_mode, self.placement,
                 ", depth " + str(self.config.depth_dir) if self.depth else "")  # fmt: skip
        if self.source is None:
            self._run_bus(stop)
            return
        next_status = time.monotonic() + self.config.status_interval_s
        for t_ns, frame in paced(self._read_ahead(self.source), self.config.fps, stop):
            try:
                self.process_frame(t_ns, frame)
            except Exception:  # a bad frame must not end the stream; the message says which
                self.counts["frame_errors"] += 1
                log.exception("frame %d (%s) failed", frame.index, frame.name)
            if time.monotonic() >= next_status:
                next_status += self.config.status_interval_s
                log.info("status: %s", self.stats())
        self.finish()
        log.info("source %s: %s; final: %s", "stopped" if stop.is_set() else "exhausted",
                 self.source.describe(), self.stats())  # fmt: skip

    def _run_bus(self, stop: threading.Event) -> None:
        next_status = time.monotonic() + self.config.status_interval_s
        while not stop.wait(self.flush_after_s / 2):
            try:
                self.flush_idle()
            except Exception:  # a bad frame must not end the loop; the message says which
                log.exception("flushing idle streams failed")
            self.check_stall()
            if time.monotonic() >= next_status:
                next_status += self.config.status_interval_s
                log.info("status: %s", self.stats())

    def check_stall(self, now: float | None = None) -> bool:
        """True when, over the last ``stall_after_s`` (monotonic seconds ``now``), keypoints frames arrived and
        no skeleton went out; logs a warning with :meth:`stats` when such a stall begins, a line when it ends."""
        now = time.monotonic() if now is None else now
        with self._lock:
            kp, sk = self.counts["keypoints"], self.counts["skeletons"]
        looks, window = self._looks, self.config.stall_after_s
        looks.append((now, kp, sk))
        while len(looks) > 1 and looks[1][0] <= now - window:
            looks.popleft()  # the first look is the newest one at least a window old
        t0, kp0, sk0 = looks[0]
        stalled = now - t0 >= window and sk == sk0 and kp - kp0 >= 2
        if stalled and not self._stalled:
            log.warning("no skeleton published for %.1f s while %d keypoints frames arrived; counts: %s",
                        now - t0, kp - kp0, self.stats())
        elif self._stalled and not stalled:
            log.warning("stall over: %s", "skeletons published again" if sk > sk0 else "no keypoints frames either")
        self._stalled = stalled
        return stalled

    def stats(self) -> dict[str, int | float]:
        """Counts (keypoints / frames in, skeletons out, tracks, each refusal reason, the source's
        skipped frames as ``skipped_<reason>``) and ``latency_p50_ms`` / ``latency_p99_ms`` of the last
        1000 skeletons (frame time -> publication)."""
        with self._lock:
            out: dict[str, int | float] = dict(self.counts)
            if self.source is not None:
                out.update({f"skipped_{k}": v for k, v in self.source.skipped.items()})
            if self.latencies:
                lat = np.asarray(self.latencies) * 1e3
                out["latency_p50_ms"] = round(float(np.percentile(lat, 50)), 2)
                out["latency_p99_ms"] = round(float(np.percentile(lat, 99)), 2)
            return out

    def close(self) -> None:
        """Undeclare the subscription, if any (the bus stays open)."""
        if self.sub is not None:
            self.sub.close()


def run(settings: Settings, stop: threading.Event | None = None,
        on_ready: Callable[[PerceptionService], None] | None = None) -> None:
    """Run the perception service until ``stop`` is set (or its file source is done)."""
    serve(PerceptionService, settings, name=SERVICE, stop=stop, on_ready=on_ready)


__all__ = ["SOURCE_KINDS", "PerceptionConfig", "PerceptionService", "PerceptionSettings", "build_source",
           "load_rig", "pick_camera", "run"]  # fmt: skip
