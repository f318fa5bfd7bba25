"""2D keypoint sources: what real detectors write, read as one stream of timestamped frames.

Every source yields :class:`SourceFrame` objects: ``people (P, 17, 3)`` H36M-17 pixels and
confidence of one camera image (a missing joint is ``(0, 0, 0)``, the OpenPose/COCO convention),
the camera id, the frame index (file order) and, where the source has one, a timestamp.

* :class:`OpenPoseFolder` - an OpenPose ``--write_json`` folder: one ``*_keypoints.json`` per
  image, ``people[].pose_keypoints_2d`` (x, y, c) * 25 (BODY_25) or * 18 (COCO-18; the layout is
  told apart by the keypoint count), frames in the files' natural name order (``img_2`` before
  ``img_10``).
* :class:`CocoResults` - a COCO keypoint results file (mmpose, rtmlib, ultralytics, detectron2
  write it): ``[{"image_id", "category_id", "keypoints": [x, y, v] * 17, "score"}, ...]``; the
  image ids, sorted (numerically when all are numbers), are the frames; several people per image.
  ``v`` is the keypoint score of a result file; a file of 0/1/2 visibility flags (ground-truth
  style) is read as confidence 0 for flag 0 and 1 otherwise.
* :class:`H36M2DClip` - one camera of one clip of a Human3.6M-format 2D npz
  (``positions_2d[subject][action][camera]``, ground truth or detections; NaN = undetected).
* :class:`ProjectedSource` - world skeletons (a simulated worker) projected through a calibrated
  camera, passed through the detector-noise model of :mod:`hdt_service.data.detections`.

Bad input: a file that cannot be a source at all (no such folder, no keypoint files, a COCO file
that is not a JSON list) raises :class:`SourceError` naming the file and what is wrong. A bad
*frame* inside a good source (an OpenPose file with broken JSON, a wrong keypoint count, NaN; a
COCO entry with 50 numbers) is skipped, counted in ``source.skipped`` by reason and logged once
with the file name: it never ends the stream.

File sources carry no time; the service stamps each frame when it paces it (:func:`paced`).
"""

from __future__ import annotations

import json
import logging
import math
import re
import threading
import time
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hdt_service.data.detections import DetectorNoise, FalseDetections, add_false_detections, detect
from hdt_service.skeleton.camera import Camera
from hdt_service.skeleton.convert import to_h36m
from hdt_service.skeleton.layouts import H36M17

log = logging.getLogger("hdt.perception.sources")
NS = 1_000_000_000
H36M17_INDEX = {n: i for i, n in enumerate(H36M17.joints)}
OPENPOSE_LAYOUTS = {25: "body25", 18: "coco18"}
"""OpenPose keypoint count -> layout name (``hdt_service.skeleton.layouts``)."""


class SourceError(ValueError):
    """A 2D source cannot be read at all; the message names the file and what is wrong."""


@dataclass(frozen=True)
class SourceFrame:
    """One camera image's detections.

    Attributes:
        index: frame index in the source, from 0 (file order / sorted image ids / clip frame).
        camera: id of the camera that took it (the cameras file's ``id``).
        people: ``(P, 17, 3)`` float64 H36M-17 pixels (u, v) and confidence in [0, 1]; a missing
            joint is ``(0, 0, 0)``. ``P`` may be 0 (nobody detected).
        t_ns: the frame's own time (integer ns since the epoch) where the source has one; None for
            files (:func:`paced` stamps them).
        name: what the frame came from (file name, image id), for messages and depth matching.
    """

    index: int
    camera: str
    people: np.ndarray
    t_ns: int | None = None
    name: str = ""


def natural_key(text: str) -> list[object]:
    """Sort key putting ``frame_2`` before ``frame_10`` (digit runs compare as numbers)."""
    return [int(c) if c.isdigit() else c.lower() for c in re.split(r"(\d+)", text)]


class FrameSource(ABC):
    """Base of every source: iterate it for :class:`SourceFrame` objects, in frame order.

    Attributes:
        camera: the camera id its frames carry.
        skipped: bad frames (or entries) skipped so far, by reason.
        finite: True for files (the stream ends), False for live/simulated sources.
        derived_joints: H36M-17 joints the source's layout has no point for and the conversion builds
            from others (OpenPose and COCO: the spine, the midpoint of hips and neck or shoulders); a
            lifter may be shown a better estimate of them (the perception service's pose prior).
    """

    camera: str = ""
    finite: bool = True
    derived_joints: tuple[int, ...] = ()

    def __init__(self) -> None:
        self.skipped: Counter[str] = Counter()

    @abstractmethod
    def __iter__(self) -> Iterator[SourceFrame]:
        """The source's frames, in order (a file source ends; a live one does not)."""

    def describe(self) -> str:
        """One line for the start-up log."""
        return type(self).__name__

    def _skip(self, reason: str, detail: str) -> None:
        if not self.skipped[reason]:  # once per reason; the counts are in ``skipped``
            log.warning("skipping bad frames (%s): %s", reason, detail)
        self.skipped[reason] += 1


def _finite_array(values: object, n: int) -> np.ndarray | None:
    """``values`` as a float64 array of exactly ``n`` finite numbers, else None."""
    if not isinstance(values, list) or len(values) != n:
        return None
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return a if a.shape == (n,) and np.isfinite(a).all() else None


def _h36m(points: np.ndarray, layout: str) -> np.ndarray:
    """``(P, J, 3)`` x, y, confidence of ``layout`` -> ``(P, 17, 3)`` H36M-17 (missing joints 0, 0, 0)."""
    if len(points) == 0:
        return np.zeros((0, 17, 3))
    pts = points.copy()
    pts[..., 2] = np.clip(pts[..., 2], 0.0, 1.0)
    conv = to_h36m(pts, layout)
    return np.concatenate([conv.points, conv.confidence[..., None]], axis=-1)


# ------------------------------------------------------------------ OpenPose --
class OpenPoseFolder(FrameSource):
    """An OpenPose JSON output folder (see the module docstring).

    Args:
        folder: the ``--write_json`` folder.
        camera: camera id the frames carry.

    Raises:
        SourceError: the folder does not exist or holds no ``*_keypoints.json`` file.
    """

    derived_joints = (H36M17_INDEX["spine"],)  # BODY_25 and COCO-18 have no spine

    def __init__(self, folder: str | Path, camera: str) -> None:
        super().__init__()
        self.folder, self.camera = Path(folder), camera
        if not self.folder.is_dir():
            raise SourceError(f"openpose source {self.folder}: no such folder")
        self.files = sorted(self.folder.glob("*_keypoints.json"), key=lambda p: natural_key(p.name))
        if not self.files:
            raise SourceError(f"openpose source {self.folder}: no *_keypoints.json files (OpenPose --write_json)")
        self.layout: str | None = None  # told by the first person found

    def describe(self) -> str:
        return f"OpenPose folder {self.folder} ({len(self.files)} files, layout {self.layout or 'auto'})"

    def __iter__(self) -> Iterator[SourceFrame]:
        for i, path in enumerate(self.files):
            people = self._read(path)
            if people is not None:
                yield SourceFrame(index=i, camera=self.camera, people=people, name=path.name)

    def _read(self, path: Path) -> np.ndarray | None:
        """``(P, 17, 3)`` of one file, or None (skipped and counted) if it is not an OpenPose frame."""
        try:
            doc = json.loads(path.read_bytes())
        except (OSError, ValueError) as e:  # UnicodeDecodeError is a ValueError
            self._skip("bad_json", f"{path}: not JSON ({e})")
            return None
        people = doc.get("people") if isinstance(doc, dict) else None
        if not isinstance(people, list):
            self._skip("no_people_list", f"{path}: no 'people' list (not an OpenPose keypoints file)")
            return None
        rows = []
        for k, person in enumerate(people):
            flat = person.get("pose_keypoints_2d") if isinstance(person, dict) else None
            n = len(flat) // 3 if isinstance(flat, list) and len(flat) % 3 == 0 else 0
            layout = OPENPOSE_LAYOUTS.get(n)
            arr = _finite_array(flat, 3 * n) if layout else None
            if arr is None:
                got = len(flat) if isinstance(flat, list) else type(flat).__name__
                self._skip("bad_keypoints", f"{path}: person {k}: pose_keypoints_2d must be 75 (BODY_25) or "
                                            f"54 (COCO-18) finite numbers, got {got}")  # fmt: skip
                return None
            if self.layout is None:
                self.layout = layout
                log.info("%s: OpenPose layout %s (%d keypoints)", self.folder, layout, n)
            elif layout != self.layout:
                self._skip("layout_mismatch", f"{path}: person {k} has {n} keypoints, the folder is {self.layout}")
                return None
            rows.append(arr.reshape(n, 3))
        if not rows:
            return np.zeros((0, 17, 3))
        return _h36m(np.stack(rows), self.layout or "body25")


# ---------------------------------------------------------------------- COCO --
class CocoResults(FrameSource):
    """A COCO-format keypoint results file (see the module docstring).

    Args:
        path: the JSON file.
        camera: camera id the frames carry.
        min_score: results with a lower ``score`` are left out (a detector writes many weak ones).

    Raises:
        SourceError: the file is missing, not JSON, not a list of objects, or holds no usable result.
    """

    derived_joints = (H36M17_INDEX["spine"],)  # COCO-17 has no spine

    def __init__(self, path: str | Path, camera: str, min_score: float = 0.0) -> None:
        super().__init__()
        self.path, self.camera = Path(path), camera
        if not self.path.is_file():
            raise SourceError(f"coco source {self.path}: no such file")
        try:
            doc = json.loads(self.path.read_bytes())
        except (OSError, ValueError) as e:
            raise SourceError(f"coco source {self.path}: not JSON ({e})") from None
        if isinstance(doc, dict) and "annotations" in doc:
            doc = doc["annotations"]  # a ground-truth-style file: the same entries inside
        if not isinstance(doc, list):
            raise SourceError(f"coco source {self.path}: expected a list of keypoint results, got {type(doc).__name__}")
        by_image: dict[object, list[np.ndarray]] = {}
        flags = True  # every v a 0/1/2 visibility flag?
        for k, entry in enumerate(doc):
            if not isinstance(entry, dict) or "image_id" not in entry:
                self._skip("bad_entry", f"{self.path}: entry {k} is not an object with an image_id")
                continue
            image = entry["image_id"]
            if not isinstance(image, int | str) or isinstance(image, bool):
                self._skip("bad_entry", f"{self.path}: entry {k}: image_id must be a number or a string")
                continue
            if entry.get("category_id", 1) != 1:
                self.skipped["not_person"] += 1
                continue
            kp = _finite_array(entry.get("keypoints"), 51)
            if kp is None:
                got = entry.get("keypoints")
                got = len(got) if isinstance(got, list) else repr(got)
                self._skip("bad_keypoints", f"{self.path}: entry {k} (image {image!r}): keypoints must be 51 "
                                            f"finite numbers [x, y, v] * 17, got {got}")  # fmt: skip
                by_image.setdefault(image, [])
                continue
            score = entry.get("score", 1.0)
            if isinstance(score, int | float) and math.isfinite(score) and score < min_score:
                self.skipped["low_score"] += 1
                by_image.setdefault(image, [])
                continue
            kp = kp.reshape(17, 3)
            flags &= bool(np.isin(kp[:, 2], (0.0, 1.0, 2.0)).all() and (kp[:, 2] == 2.0).any())
            by_image.setdefault(image, []).append(kp)
        if not by_image:
            raise SourceError(f"coco source {self.path}: no usable keypoint result (of {len(doc)} entries)")
        numeric = all(isinstance(i, int) for i in by_image)
        self.images = sorted(by_image, key=(lambda i: i) if numeric else (lambda i: natural_key(str(i))))
        self._people = by_image
        self.visibility_flags = flags
        if flags:
            log.info("%s: keypoint v values are visibility flags 0/1/2: read as confidence 0 / 1", self.path)

    def describe(self) -> str:
        return f"COCO results {self.path} ({len(self.images)} images)"

    def __iter__(self) -> Iterator[SourceFrame]:
        for i, image in enumerate(self.images):
            rows = self._people[image]
            pts = np.stack(rows) if rows else np.zeros((0, 17, 3))
            if self.visibility_flags and len(pts):
                pts[..., 2] = (pts[..., 2] > 0).astype(np.float64)
            yield SourceFrame(index=i, camera=self.camera, people=_h36m(pts, "coco17"), name=str(image))


# ------------------------------------------------------------ Human3.6M npz --
@dataclass(frozen=True)
class H36M2DSpec:
    """``h36m2d:FILE:SUBJECT:ACTION:CAMERA`` parsed; ``camera`` is an index into the subject's cameras."""

    path: Path
    subject: str
    action: str
    camera: int

    @classmethod
    def parse(cls, text: str) -> H36M2DSpec:
        """Parse ``FILE:SUBJECT:ACTION:CAMERA`` (the part after ``h36m2d:``; FILE may itself hold colons)."""
        parts = text.rsplit(":", 3)
        if len(parts) != 4 or not all(parts):
            raise SourceError(f"h36m2d source must be h36m2d:FILE:SUBJECT:ACTION:CAMERA, got 'h36m2d:{text}'")
        path, subject, action, camera = parts
        try:
            cam = int(camera)
        except ValueError:
            raise SourceError(f"h36m2d source: CAMERA must be a camera index (0, 1, ...), got {camera!r}") from None
        return cls(Path(path), subject, action, cam)


class H36M2DClip(FrameSource):
    """One camera view of one clip of a Human3.6M-format 2D file (one person per frame).

    Args:
        spec: file, subject, action, camera index.
        camera: camera id the frames carry (the calibration of view ``spec.camera``).

    Raises:
        SourceError: the file, subject, action or camera is not there, or the file is malformed.
    """

    def __init__(self, spec: H36M2DSpec, camera: str) -> None:
        from hdt_service.data.h36m import H36MFormatError, load_2d

        super().__init__()
        self.spec, self.camera = spec, camera
        if not spec.path.is_file():
            raise SourceError(f"h36m2d source {spec.path}: no such file")
        try:
            data = load_2d(spec.path)
        except (H36MFormatError, OSError, ValueError) as e:
            raise SourceError(f"h36m2d source {spec.path}: {e}") from None
        acts = data.positions.get(spec.subject)
        if acts is None:
            raise SourceError(f"h36m2d source {spec.path}: no subject {spec.subject!r} (has {sorted(data.positions)})")
        views = acts.get(spec.action)
        if views is None:
            raise SourceError(f"h36m2d source {spec.path}: subject {spec.subject} has no action {spec.action!r} "
                              f"(has {sorted(acts)})")  # fmt: skip
        if not 0 <= spec.camera < len(views):
            raise SourceError(f"h36m2d source {spec.path}: camera must be 0..{len(views) - 1}, got {spec.camera}")
        px = np.asarray(views[spec.camera], dtype=np.float64)
        conf = px[..., 2] if px.shape[-1] == 3 else np.ones(px.shape[:2])
        missing = ~np.isfinite(px[..., :2]).all(-1) | ~np.isfinite(conf) | (conf <= 0)
        frames = np.concatenate([px[..., :2], np.clip(conf, 0, 1)[..., None]], -1)
        self.frames = np.where(missing[..., None], 0.0, frames)

    def describe(self) -> str:
        s = self.spec
        return f"Human3.6M 2D {s.path} {s.subject}/{s.action} camera {s.camera} ({len(self.frames)} frames)"

    def __iter__(self) -> Iterator[SourceFrame]:
        for i, f in enumerate(self.frames):
            yield SourceFrame(index=i, camera=self.camera, people=f[None].copy(), name=str(i))


# ----------------------------------------------------------- projected (sim) --
class ProjectedSource(FrameSource):
    """World skeletons seen by a calibrated camera through the detector-noise model.

    Args:
        step: returns the next frame's world skeletons ``(P, 17, 3)`` metres (a simulated worker
            advanced by one frame), or None when there are no more.
        camera: the camera that sees them.
        fps: frame rate (the noise model's time base).
        noise: the detector model (jitter, bias, dropped joints, left/right swaps); None = exact.
        false: spurious detections (ghost people); None = none.
        seed: random seed.
        chunk: frames simulated at once (the noise model's temporal correlation spans a chunk).
        finite: False for an endless simulation.
    """

    def __init__(self, step: Callable[[], np.ndarray | None], camera: Camera, fps: float = 50.0,
                 noise: DetectorNoise | None = None, false: FalseDetections | None = None, seed: int = 0,
                 chunk: int = 100, finite: bool = False) -> None:
        super().__init__()
        self.step, self.cam, self.camera = step, camera, camera.id
        self.fps, self.chunk, self.finite = fps, chunk, finite
        self.noise = None if noise is None else DetectorNoise(**{**noise.__dict__, "fps": fps})
        self.false = false
        self.rng = np.random.default_rng(seed)

    def describe(self) -> str:
        return f"projected skeletons, camera {self.camera}, noise {'on' if self.noise else 'off'}"

    def __iter__(self) -> Iterator[SourceFrame]:
        index = 0
        while True:
            worlds = []
            for _ in range(self.chunk):
                w = self.step()
                if w is None:
                    break
                worlds.append(np.asarray(w, dtype=np.float64).reshape(-1, 17, 3))
            if not worlds:
                return
            for people in self._detect(worlds):
                yield SourceFrame(index=index, camera=self.camera, people=people, name=str(index))
                index += 1
            if len(worlds) < self.chunk:
                return

    def _detect(self, worlds: list[np.ndarray]) -> list[np.ndarray]:
        """Per frame ``(P', 17, 3)`` detections of a chunk (a person stays in the same row across it)."""
        n, P = len(worlds), max(len(w) for w in worlds)
        px = np.full((n, P, 17, 2), np.nan)
        for f, w in enumerate(worlds):
            px[f, : len(w)] = self.cam.project_world(w)
        dets = np.zeros((n, P, 17, 3))
        for p in range(P):
            ok = np.isfinite(px[:, p]).all(axis=(1, 2))
            seen = px[:, p].copy()
            if self.noise is not None and ok.any():
                seen[~ok] = seen[ok][0]  # the noise model wants a full sequence; those frames are dropped below
                dets[:, p] = detect(seen, self.rng, self.noise)
            else:
                dets[:, p, :, :2], dets[:, p, :, 2] = np.nan_to_num(seen), 1.0
            dets[~ok, p] = 0.0
        inside = self._inside(dets)
        dets[~inside] = 0.0
        out = [d[(d[..., 2] > 0).any(-1)] for d in dets]  # a person not seen at all is no detection
        if self.false is not None:
            out = add_false_detections(out, self.rng, self.false, res=(self.cam.res_w, self.cam.res_h), fps=self.fps)
        return out

    def _inside(self, dets: np.ndarray) -> np.ndarray:
        """``(..., 17)`` True where the detected joint lies inside the image (a detector sees nothing outside)."""
        u, v = dets[..., 0], dets[..., 1]
        return (u >= 0) & (u < self.cam.res_w) & (v >= 0) & (v < self.cam.res_h)


# -------------------------------------------------------------------- pacing --
def paced(source: FrameSource, fps: float, stop: threading.Event) -> Iterator[tuple[int, SourceFrame]]:
    """Yield ``(t_ns, frame)`` at ``fps`` like a camera: frame index k at ``t0 + k / fps``.

    ``t_ns`` is the frame's own time when it has one, else its nominal capture time ``t0 + k / fps``
    (wall clock): a frame handed out late keeps its nominal time, so lateness shows as latency.
    Stops early when ``stop`` is set.
    """
    if not fps > 0:
        raise SourceError(f"--fps must be > 0, got {fps}")
    period_ns = NS / fps
    t0_wall, t0_mono = time.time_ns(), time.perf_counter_ns()
    for frame in source:
        k = frame.index  # a skipped file leaves its slot empty, as a camera's lost frame would
        due = t0_mono + int(k * period_ns)
        delay = (due - time.perf_counter_ns()) / NS
        if delay > 0 and stop.wait(delay):
            return
        if stop.is_set():
            return
        yield (frame.t_ns if frame.t_ns is not None else t0_wall + int(k * period_ns)), frame


# ------------------------------------------------------------------- writers --
_FROM_H36M = {  # target joint -> H36M-17 joint it is written from (eyes and ears: offsets from the head)
    "nose": "neck", "neck": "thorax", "mid_hip": "pelvis",
    **{n: n for n in ("r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow", "l_wrist", "r_hip", "r_knee",
                      "r_ankle", "l_hip", "l_knee", "l_ankle")},
    **{n: "head" for n in ("r_eye", "l_eye", "r_ear", "l_ear")},
    **{n: "l_ankle" for n in ("l_big_toe", "l_small_toe", "l_heel")},
    **{n: "r_ankle" for n in ("r_big_toe", "r_small_toe", "r_heel")},
}  # fmt: skip
_SIDE = {"r_eye": -0.5, "l_eye": 0.5, "r_ear": -1.0, "l_ear": 1.0}


def h36m_to_layout(people: np.ndarray, layout: str, eye_px: float = 6.0) -> np.ndarray:
    """``(P, 17, 3)`` H36M-17 pixels + confidence -> ``(P, J, 3)`` in ``body25``, ``coco18`` or ``coco17``.

    The inverse of the reader's conversion where one exists: eyes sit ``eye_px / 2`` left and right
    of the H36M head (so their midpoint is the head again), ears ``eye_px``, toes and heels on the
    ankles; the H36M spine has no counterpart (the reader derives it from hips and neck). For writing
    test and benchmark files in the detectors' own formats; a missing joint stays ``(0, 0, 0)``.
    """
    from hdt_service.skeleton.layouts import LAYOUTS

    lay = LAYOUTS[layout]
    src = np.asarray(people, dtype=np.float64).reshape(-1, 17, 3)
    out = np.zeros((len(src), lay.num_joints, 3))
    for j, name in enumerate(lay.joints):
        out[:, j] = src[:, H36M17_INDEX[_FROM_H36M[name]]]
        if name in _SIDE:
            out[:, j, 0] += np.where(out[:, j, 2] > 0, _SIDE[name] * eye_px, 0.0)
    return out


def write_openpose_folder(folder: str | Path, frames: list[np.ndarray], layout: str = "body25") -> list[Path]:
    """Write ``frames`` (each ``(P, 17, 3)`` H36M-17 pixels + confidence) as OpenPose ``--write_json`` files.

    One ``{index:012d}_keypoints.json`` per frame (OpenPose's own naming), ``{"version": 1.3, "people":
    [{"person_id": [-1], "pose_keypoints_2d": [...], ...}]}``; returns the paths.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, people in enumerate(frames):
        pts = h36m_to_layout(people, layout)
        doc = {"version": 1.3, "people": [
            {"person_id": [-1], "pose_keypoints_2d": [round(float(v), 3) for v in p.reshape(-1)],
             "face_keypoints_2d": [], "hand_left_keypoints_2d": [], "hand_right_keypoints_2d": []}
            for p in pts]}  # fmt: skip
        paths.append(folder / f"{i:012d}_keypoints.json")
        paths[-1].write_text(json.dumps(doc))
    return paths


def write_coco_results(path: str | Path, frames: list[np.ndarray], first_image_id: int = 1) -> Path:
    """Write ``frames`` (each ``(P, 17, 3)`` H36M-17 pixels + confidence) as a COCO keypoint results file."""
    entries = []
    for i, people in enumerate(frames):
        for p in h36m_to_layout(people, "coco17"):
            score = float(p[p[:, 2] > 0, 2].mean()) if (p[:, 2] > 0).any() else 0.0
            entries.append({"image_id": first_image_id + i, "category_id": 1,
                            "keypoints": [round(float(v), 3) for v in p.reshape(-1)], "score": round(score, 4)})
    path = Path(path)
    path.write_text(json.dumps(entries))
    return path
