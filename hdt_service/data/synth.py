"""Synthetic Human3.6M-format data: kinematic humans doing bench work and everyday movements.

:func:`synthesize` draws one body per subject (:mod:`hdt_service.data.body`),
generates every action take (:mod:`hdt_service.data.actions`), places it in
the Human3.6M capture volume so that every joint is inside all four images,
and projects it through the subject's cameras (with distortion). Optionally
a detector noise model (:mod:`hdt_service.data.detections`) produces a
detections file. :meth:`SynthSet.write` writes the VideoPose3D files.

Deterministic: the same seed gives the same data, and each subject's body and
each take depend only on (seed, subject, action), not on which other
subjects or actions are generated.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hdt_service.data.actions import ACTIONS
from hdt_service.data.body import Body, pose, sample_body
from hdt_service.data.detections import detect
from hdt_service.data.h36m import DEFAULT_METADATA, Dataset2D, Positions3D, save_2d, save_3d
from hdt_service.data.motion import FPS
from hdt_service.data.outputs import output_folder
from hdt_service.data.preview import write_preview
from hdt_service.skeleton.camera import Camera, CameraRig, cameras_for, save_cameras

DEFAULT_SUBJECTS = ("S1", "S5", "S6", "S7", "S8", "S9", "S11")
FILE_3D = "data_3d_h36m.npz"
FILE_2D_GT = "data_2d_h36m_gt.npz"
FILE_2D_DET = "data_2d_h36m_det.npz"
FILE_CAMERAS = "cameras.json"
FILE_PREVIEW = "preview.png"
IMAGE_MARGIN_PX = 8.0
PLACEMENT_RADIUS_M = 0.5


class PlacementError(RuntimeError):
    """A clip could not be placed so that all cameras see every joint."""


@dataclass
class SynthSet:
    """A synthetic Human3.6M-format set.

    Attributes:
        positions_3d: ``{subject: {action: (T, 17, 3) float32}}`` world metres, z-up.
        dataset_2d: exact projections ``(T, 17, 2)`` pixels per camera.
        cameras: the cameras of each subject.
        detections: simulated detector output ``(T, 17, 3)`` (pixels + confidence) or None.
        bodies: the body drawn for each subject.
        seed: the seed it was generated with.
        fps: frame rate (50 Hz).
    """

    positions_3d: Positions3D
    dataset_2d: Dataset2D
    cameras: CameraRig
    detections: Dataset2D | None = None
    bodies: dict[str, Body] = field(default_factory=dict)
    seed: int = 0
    fps: float = FPS

    def write(self, out_dir: str | Path, preview: bool = True) -> list[Path]:
        """Write the VideoPose3D files (3D with 32 joints), cameras JSON and ``preview.png``; returns the paths.

        ``out_dir`` naming a file is an :class:`~hdt_service.data.outputs.OutputFolderError`.
        """
        out = output_folder(out_dir)
        paths = [out / FILE_3D, out / FILE_2D_GT, out / FILE_CAMERAS]
        save_3d(paths[0], self.positions_3d, joints=32)
        save_2d(paths[1], self.dataset_2d)
        extra = {
            "source": f"hdt data synth, seed {self.seed}",
            "fps": self.fps,
            "bodies": {s: asdict(b) for s, b in self.bodies.items()},
        }
        save_cameras(paths[2], self.cameras, extra=extra)
        if self.detections is not None:
            paths.append(out / FILE_2D_DET)
            save_2d(paths[-1], self.detections)
        if preview:
            paths.append(out / FILE_PREVIEW)
            write_preview(self.positions_3d, self.dataset_2d.positions, self.cameras, paths[-1])
        return paths


def _seed(seed: int, *names: str) -> np.random.SeedSequence:
    return np.random.SeedSequence([seed, *(zlib.crc32(n.encode()) for n in names)])


def take_names(action: str, takes: int) -> list[str]:
    """VideoPose3D-style take names: ``"Walk"``, ``"Walk 1"``, ``"Walk 2"``, ..."""
    return [action if k == 0 else f"{action} {k}" for k in range(takes)]


def inside_images(joints: np.ndarray, cameras: Sequence[Camera], margin: float = IMAGE_MARGIN_PX) -> bool:
    """Every joint of ``joints`` ``(T, 17, 3)`` (world) in front of and inside every camera's image."""
    for cam in cameras:
        if (cam.world_to_camera(joints)[..., 2] < 0.2).any():
            return False
        px = cam.project_world(joints)
        ok = ((px[..., 0] >= margin) & (px[..., 0] <= cam.res_w - 1 - margin)
              & (px[..., 1] >= margin) & (px[..., 1] <= cam.res_h - 1 - margin))
        if not ok.all():
            return False
    return True


def capture_centre(cameras: Sequence[Camera]) -> np.ndarray:
    """Floor point ``(2,)`` under the least-squares intersection of the cameras' optical axes (world metres)."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for cam in cameras:
        d = cam.R_world_to_cam[2]  # the camera's z axis (viewing direction) in world coordinates
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ cam.translation
    return np.linalg.lstsq(A, b, rcond=None)[0][:2]


def _place(joints: np.ndarray, rng: np.random.Generator, centre: np.ndarray, radius: float
           ) -> tuple[np.ndarray, np.ndarray]:
    """Random heading and offset (uniform on a disc around ``centre``) for a clip: ``(R (3, 3), t (3,))``."""
    a = rng.uniform(0, 2 * np.pi)
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    r = radius * np.sqrt(rng.random())
    phi = rng.uniform(0, 2 * np.pi)
    mean_pelvis = joints[:, 0, :2].mean(axis=0) @ R[:2, :2].T
    t = np.array([*(centre + r * np.array([np.cos(phi), np.sin(phi)]) - mean_pelvis), 0.0])
    return R, t


def generate_clip(body: Body, action: str, cameras: Sequence[Camera], seq: np.random.SeedSequence,
                  duration_s: float) -> np.ndarray:
    """One take placed in the capture volume: ``(T, 17, 3)`` world metres.

    Tries random placements, moving toward the volume centre, then shrinks
    how far the subject travels; raises :class:`PlacementError` if nothing fits.
    """
    generator = ACTIONS[action]
    motion_seq, place_seq = seq.spawn(2)
    centre = capture_centre(cameras)
    extent = 1.0
    for _ in range(4):
        local = pose(body, generator(body, np.random.default_rng(motion_seq), duration_s, extent))
        rng = np.random.default_rng(place_seq)
        for attempt in range(6):
            # Later attempts stay closer to the centre; the last one puts the mean pelvis on it.
            R, t = _place(local, rng, centre, PLACEMENT_RADIUS_M * (1 - attempt / 5))
            joints = local @ R.T + t
            if inside_images(joints, cameras):
                return joints
        extent *= 0.75
    ids = ", ".join(c.id for c in cameras)
    raise PlacementError(f"could not fit a {duration_s:.1f} s {action!r} clip into all camera views ({ids})")


def synthesize(
    subjects: Sequence[str] = DEFAULT_SUBJECTS,
    seed: int = 0,
    seconds_per_action: float = 10.0,
    actions: Sequence[str] | None = None,
    takes: int = 2,
    detections: bool = False,
    rig: CameraRig | None = None,
    progress: bool = False,
) -> SynthSet:
    """Generate a synthetic set.

    Args:
        subjects: subject names with cameras in ``rig`` (default: the built-in Human3.6M calibration).
        seed: random seed; the output is a deterministic function of the arguments.
        seconds_per_action: length of each take, seconds (at 50 Hz).
        actions: action groups (keys of :data:`~hdt_service.data.actions.ACTIONS`); default all.
        takes: takes per action and subject (``"Walk"``, ``"Walk 1"``, ...).
        detections: also simulate a detector (``SynthSet.detections``).
        rig: cameras per subject; default the built-in Human3.6M calibration.
        progress: show a tqdm progress bar over subjects x takes.
    """
    names = list(actions) if actions is not None else list(ACTIONS)
    unknown = [a for a in names if a not in ACTIONS]
    if unknown:
        raise ValueError(f"unknown action(s) {unknown}; known: {sorted(ACTIONS)}")
    if seconds_per_action <= 0.1:
        raise ValueError(f"seconds_per_action must be > 0.1, got {seconds_per_action}")
    if takes < 1:
        raise ValueError(f"takes must be >= 1, got {takes}")
    cams = {s: cameras_for(s, rig) for s in subjects}
    jobs = [(s, a, take) for s in subjects for a in names for take in take_names(a, takes)]
    bodies = {s: sample_body(np.random.default_rng(_seed(seed, s, "body"))) for s in subjects}
    positions: Positions3D = {s: {} for s in subjects}
    gt: dict[str, dict[str, list[np.ndarray]]] = {s: {} for s in subjects}
    det: dict[str, dict[str, list[np.ndarray]]] = {s: {} for s in subjects}
    for s, a, take in tqdm(jobs, desc="synth", unit="take", disable=not progress):
        seq = _seed(seed, s, take)
        joints = generate_clip(bodies[s], a, cams[s], seq, seconds_per_action)
        positions[s][take] = joints.astype(np.float32)
        gt[s][take] = [c.project_world(joints).astype(np.float32) for c in cams[s]]
        if detections:
            det_rng = np.random.default_rng(_seed(seed, s, take, "detector"))
            det[s][take] = [detect(v, det_rng) for v in gt[s][take]]
    return SynthSet(
        positions_3d=positions,
        dataset_2d=Dataset2D(positions=gt),
        cameras=cams,
        detections=Dataset2D(positions=det, metadata=_det_metadata()) if detections else None,
        bodies=bodies,
        seed=seed,
    )


def _det_metadata() -> dict:
    return {**DEFAULT_METADATA, "detector": "hdt synthetic detector noise model (hdt_service.data.detections)"}


def describe(synth: SynthSet) -> dict:
    """Counts for a summary: subjects, takes, frames, per-subject height."""
    frames = sum(a.shape[0] for acts in synth.positions_3d.values() for a in acts.values())
    return {
        "subjects": len(synth.positions_3d),
        "takes": sum(len(a) for a in synth.positions_3d.values()),
        "frames": frames,
        "seconds": frames / synth.fps,
        "heights_m": {s: round(b.height, 3) for s, b in synth.bodies.items()},
    }
