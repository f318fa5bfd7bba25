"""Pinhole cameras with Human3.6M's distortion model, and the cameras-file format.

Conventions (DESIGN.md): ``X_cam = R_world_to_cam (X_world - t)`` with ``t``
the camera centre in world metres; camera axes x right, y down, z forward.
Projection is VideoPose3D's ``project_to_2d``::

    u = x/z, v = y/z, r2 = u^2 + v^2
    radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3,  tan = p1 u + p2 v
    (u, v) <- (u, v)(radial + tan) + (p1, p2) r2
    pixel = f * (u, v) + c

A cameras file is JSON ``{"subjects": {S: {"cameras": [entry, ...]}}}`` with
entries ``{"id", "res_w", "res_h", "focal_length_px", "center_px",
"radial_distortion", "tangential_distortion", "R_world_to_cam",
"translation_m"}``; unknown keys are ignored.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

CAMERA_KEYS = (
    "id", "res_w", "res_h", "focal_length_px", "center_px",
    "radial_distortion", "tangential_distortion", "R_world_to_cam", "translation_m",
)


class CameraFileError(ValueError):
    """A cameras file or entry is malformed; the message names the file and field."""


@dataclass(frozen=True)
class Camera:
    """One calibrated camera.

    Attributes:
        id: camera identifier (Human3.6M serial, e.g. ``"54138969"``).
        res_w, res_h: image size in pixels.
        focal_length: ``(2,)`` fx, fy in pixels.
        center: ``(2,)`` cx, cy in pixels.
        radial: ``(3,)`` k1, k2, k3.
        tangential: ``(2,)`` p1, p2.
        R_world_to_cam: ``(3, 3)`` rotation world -> camera.
        translation: ``(3,)`` camera centre in world metres.
    """

    id: str
    res_w: int
    res_h: int
    focal_length: np.ndarray
    center: np.ndarray
    radial: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tangential: np.ndarray = field(default_factory=lambda: np.zeros(2))
    R_world_to_cam: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))

    # -- frames ---------------------------------------------------------
    def world_to_camera(self, X_world: np.ndarray) -> np.ndarray:
        """``(..., 3)`` world metres -> ``(..., 3)`` camera-frame metres."""
        return (np.asarray(X_world) - self.translation) @ self.R_world_to_cam.T

    def camera_to_world(self, X_cam: np.ndarray) -> np.ndarray:
        """``(..., 3)`` camera-frame metres -> ``(..., 3)`` world metres."""
        return np.asarray(X_cam) @ self.R_world_to_cam + self.translation

    # -- projection -----------------------------------------------------
    def project(self, X_cam: np.ndarray) -> np.ndarray:
        """``(..., 3)`` camera-frame metres -> ``(..., 2)`` distorted pixels.

        Points at or behind the image plane (z <= 0) give NaN rather than a
        mirrored pixel.
        """
        X = np.asarray(X_cam, dtype=np.float64)
        z = X[..., 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.where(z > 0, X[..., :2] / z, np.nan)
        k, p = self.radial, self.tangential
        r2 = np.sum(uv**2, axis=-1, keepdims=True)
        radial = 1 + k[0] * r2 + k[1] * r2**2 + k[2] * r2**3
        tan = uv @ p[:, None]
        uv = uv * (radial + tan) + p * r2
        return uv * self.focal_length + self.center

    def project_world(self, X_world: np.ndarray) -> np.ndarray:
        """``(..., 3)`` world metres -> ``(..., 2)`` distorted pixels."""
        return self.project(self.world_to_camera(X_world))

    def normalize(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels -> lifter screen coordinates (see :func:`normalize_screen`)."""
        return normalize_screen(pixels, self.res_w, self.res_h)

    # -- (de)serialisation ----------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Cameras-file entry."""
        return {
            "id": self.id,
            "res_w": int(self.res_w),
            "res_h": int(self.res_h),
            "focal_length_px": self.focal_length.tolist(),
            "center_px": self.center.tolist(),
            "radial_distortion": self.radial.tolist(),
            "tangential_distortion": self.tangential.tolist(),
            "R_world_to_cam": self.R_world_to_cam.tolist(),
            "translation_m": self.translation.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "camera") -> Camera:
        """Build from a cameras-file entry; unknown keys are ignored."""
        if not isinstance(d, dict):
            raise CameraFileError(f"{where}: expected an object, got {type(d).__name__}")
        missing = [k for k in CAMERA_KEYS if k not in d]
        if missing:
            raise CameraFileError(f"{where}: missing key(s) {missing}")

        def arr(key: str, shape: tuple[int, ...]) -> np.ndarray:
            try:
                a = np.asarray(d[key], dtype=np.float64)
            except (TypeError, ValueError):
                raise CameraFileError(f"{where}: {key} is not numeric: {d[key]!r}") from None
            if a.shape != shape:
                raise CameraFileError(f"{where}: {key} must have shape {shape}, got {a.shape}")
            if not np.isfinite(a).all():
                raise CameraFileError(f"{where}: {key} contains NaN or infinity")
            return a

        R = arr("R_world_to_cam", (3, 3))
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
            raise CameraFileError(f"{where}: R_world_to_cam is not a rotation matrix")
        try:
            res_w, res_h = int(d["res_w"]), int(d["res_h"])
        except (TypeError, ValueError):
            raise CameraFileError(f"{where}: res_w/res_h must be integers") from None
        if res_w <= 0 or res_h <= 0:
            raise CameraFileError(f"{where}: resolution must be positive, got {res_w}x{res_h}")
        f = arr("focal_length_px", (2,))
        if (f <= 0).any():
            raise CameraFileError(f"{where}: focal_length_px must be positive, got {f.tolist()}")
        return cls(
            id=str(d["id"]),
            res_w=res_w,
            res_h=res_h,
            focal_length=f,
            center=arr("center_px", (2,)),
            radial=arr("radial_distortion", (3,)),
            tangential=arr("tangential_distortion", (2,)),
            R_world_to_cam=R,
            translation=arr("translation_m", (3,)),
        )


def normalize_screen(pixels: np.ndarray, res_w: int, res_h: int) -> np.ndarray:
    """Pixels -> ``x / res_w * 2 - [1, res_h / res_w]`` (VideoPose3D / MotionBERT).

    x spans [-1, 1]; y keeps the aspect ratio. Extra trailing channels (a
    confidence column) pass through unchanged.
    """
    px = np.asarray(pixels, dtype=np.float64)
    out = px.copy()
    out[..., :2] = px[..., :2] / res_w * 2 - np.array([1.0, res_h / res_w])
    return out


def denormalize_screen(coords: np.ndarray, res_w: int, res_h: int) -> np.ndarray:
    """Inverse of :func:`normalize_screen`."""
    c = np.asarray(coords, dtype=np.float64)
    out = c.copy()
    out[..., :2] = (c[..., :2] + np.array([1.0, res_h / res_w])) * res_w / 2
    return out


CameraRig = dict[str, list[Camera]]
"""Cameras per subject, in file order."""


class _RigFrom(dict):
    """A :data:`CameraRig` that remembers where it was read (``source``), for error messages."""

    source: str = "the cameras file"


def parse_cameras(obj: Any, source: str = "cameras file") -> CameraRig:
    """Parse the JSON object of a cameras file into ``{subject: [Camera, ...]}``."""
    if not isinstance(obj, dict) or not isinstance(obj.get("subjects"), dict):
        raise CameraFileError(f"{source}: expected a top-level object with a 'subjects' object")
    rig = _RigFrom()
    rig.source = source
    for subject, entry in obj["subjects"].items():
        cams = entry.get("cameras") if isinstance(entry, dict) else None
        if not isinstance(cams, list) or not cams:
            raise CameraFileError(f"{source}: subject {subject}: 'cameras' must be a non-empty list")
        rig[subject] = [
            Camera.from_dict(c, where=f"{source}: subject {subject} camera {i}") for i, c in enumerate(cams)
        ]
    return rig


def load_cameras(path: str | Path) -> CameraRig:
    """Read a cameras file; errors name the file and the field."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CameraFileError(f"{path}: no such cameras file") from None
    except UnicodeDecodeError as e:
        raise CameraFileError(f"{path}: not a JSON text file (byte {e.start} is not UTF-8)") from None
    except OSError as e:
        raise CameraFileError(f"{path}: cannot read the cameras file ({e.strerror or e})") from None
    except json.JSONDecodeError as e:
        raise CameraFileError(f"{path}: not valid JSON ({e})") from None
    return parse_cameras(obj, source=str(path))


def save_cameras(path: str | Path, rig: CameraRig, extra: dict[str, Any] | None = None) -> None:
    """Write ``rig`` as a cameras file (``extra`` keys go to the top level)."""
    obj: dict[str, Any] = dict(extra or {})
    obj["subjects"] = {s: {"cameras": [c.to_dict() for c in cams]} for s, cams in rig.items()}
    Path(path).write_text(json.dumps(obj, indent=1))


@cache
def _builtin() -> CameraRig:
    text = resources.files("hdt_service.skeleton").joinpath("h36m_cameras.json").read_text()
    return parse_cameras(json.loads(text), source="built-in Human3.6M calibration")


def h36m_cameras() -> CameraRig:
    """The published Human3.6M calibration: subjects S1, S5-S9, S11, 4 cameras each."""
    return dict(_builtin())


def cameras_for(subject: str, rig: CameraRig | None = None) -> list[Camera]:
    """Cameras of ``subject`` from ``rig`` (default: built-in Human3.6M); an error naming the rig's file if absent."""
    source = rig if rig is not None else _builtin()
    if subject not in source:
        where = getattr(source, "source", "the cameras file")
        hint = "add its calibration to that file" if rig is not None else "pass --cameras-file with its calibration"
        raise CameraFileError(f"subject {subject!r} has no cameras in {where} (has: {sorted(source)}); {hint}")
    return source[subject]
