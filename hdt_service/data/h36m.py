"""Human3.6M-format files (the VideoPose3D npz convention): read, validate, write.

* ``data_3d_h36m.npz``: ``positions_3d`` = pickled ``{subject: {action: (T, 32|17, 3)}}``
  float32, world metres.
* ``data_2d_h36m_*.npz``: ``positions_2d`` = ``{subject: {action: [n_cams x (T, 17, 2|3)]}}``
  pixels (a third channel is detector confidence) and ``metadata`` =
  ``{layout_name, num_joints, keypoints_symmetry}``.
* predictions (``hdt eval h36m --predictions``): ``positions_3d`` like the 3D file.

Every validation error is a :class:`H36MFormatError` whose message names the
file, the subject, the action (and camera) and what is wrong.

The format stores pickled dicts; they are read with :func:`hdt_service.data.npz.open_npz`,
whose restricted unpickler admits only arrays, dicts, lists, strings and numbers, so a
crafted file is refused instead of running code.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hdt_service.data.npz import NpzError, open_npz
from hdt_service.skeleton.convert import h36m17_to_32, h36m32_to_17
from hdt_service.skeleton.layouts import H36M17

Positions3D = dict[str, dict[str, np.ndarray]]
"""``{subject: {action: (T, 17, 3) float32 metres, world}}``."""
Positions2D = dict[str, dict[str, list[np.ndarray]]]
"""``{subject: {action: [n_cams x (T, 17, 2 or 3)]}}`` pixels (+ confidence)."""

DEFAULT_METADATA: dict[str, Any] = {
    "layout_name": "h36m",
    "num_joints": 17,
    "keypoints_symmetry": [list(H36M17.left), list(H36M17.right)],
}


class H36MFormatError(ValueError):
    """A Human3.6M-format file is malformed; the message says where and what."""


@dataclass
class Dataset2D:
    """2D keypoints of a file: positions per subject/action/camera plus metadata."""

    positions: Positions2D
    metadata: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_METADATA))

    @property
    def has_confidence(self) -> bool:
        for acts in self.positions.values():
            for views in acts.values():
                return views[0].shape[-1] == 3
        return False


# ------------------------------------------------------------------ read --


def _load_npz_key(path: Path, key: str) -> Any:
    try:
        with open_npz(path) as z:
            if key not in z.files:
                raise H36MFormatError(f"{path}: missing key {key!r} (has {sorted(z.files)})")
            value = z[key]
    except NpzError as e:
        raise H36MFormatError(str(e)) from None
    if value.dtype == object and value.shape == ():
        value = value.item()
    return value


def _as_nested(obj: Any, path: Path, key: str) -> dict[str, dict[str, Any]]:
    if not isinstance(obj, dict):
        kind = type(obj).__name__
        raise H36MFormatError(f"{path}: {key!r} must be a dict {{subject: {{action: array}}}}, got {kind}")
    for subject, actions in obj.items():
        if not isinstance(actions, dict):
            kind = type(actions).__name__
            raise H36MFormatError(f"{path}: subject {subject}: expected a dict of actions, got {kind}")
    return obj


def _check_3d(arr: Any, where: str, allow_nan: bool = False) -> np.ndarray:
    a = np.asarray(arr)
    if a.dtype == object or not np.issubdtype(a.dtype, np.number):
        raise H36MFormatError(f"{where}: expected a numeric array, got dtype {a.dtype}")
    if a.ndim != 3 or a.shape[1] not in (17, 32) or a.shape[2] != 3:
        raise H36MFormatError(f"{where}: expected shape (T, 17 or 32, 3), got {a.shape}")
    if a.shape[0] == 0:
        raise H36MFormatError(f"{where}: no frames")
    # float64 input stays float64 (a predictions file at full precision); the rest becomes float32.
    a = h36m32_to_17(a if a.dtype == np.float64 else a.astype(np.float32))
    if not allow_nan and not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise H36MFormatError(f"{where}: NaN or infinity at frame {bad[0]}, joint {H36M17.joints[bad[1]]}")
    return a


def load_3d(path: str | Path, key: str = "positions_3d", subjects: list[str] | None = None) -> Positions3D:
    """Read a 3D file (or a predictions file) as 17-joint arrays in metres (float32, or float64 if stored so).

    With ``subjects``, only those subjects are read and validated (others are
    skipped, so a predictions file may also hold training subjects); one the file
    lacks is an error naming the subjects it has.
    """
    path = Path(path)
    obj = _as_nested(_load_npz_key(path, key), path, key)
    if not obj:
        raise H36MFormatError(f"{path}: {key!r} holds no subjects")
    missing = [s for s in subjects or [] if s not in {str(k) for k in obj}]
    if missing:
        raise H36MFormatError(f"{path}: subject {missing[0]} missing (has {sorted(str(k) for k in obj)})")
    out: Positions3D = {}
    for subject, actions in obj.items():
        if subjects is not None and str(subject) not in subjects:
            continue
        out[str(subject)] = {
            str(action): _check_3d(arr, f"{path}: subject {subject}, action {action!r}")
            for action, arr in actions.items()
        }
    return out


def _check_2d(arr: Any, where: str) -> np.ndarray:
    a = np.asarray(arr)
    if a.dtype == object or not np.issubdtype(a.dtype, np.number):
        raise H36MFormatError(f"{where}: expected a numeric array, got dtype {a.dtype}")
    if a.ndim != 3 or a.shape[1] != 17 or a.shape[2] not in (2, 3):
        raise H36MFormatError(f"{where}: expected shape (T, 17, 2 or 3), got {a.shape}")
    if a.shape[0] == 0:
        raise H36MFormatError(f"{where}: no frames")
    a = a.astype(np.float32)
    if not np.isfinite(a[..., :2]).all():
        # Detections files may carry NaN for undetected joints only with a
        # confidence channel that says so.
        bad = ~np.isfinite(a[..., :2]).all(axis=-1)
        if a.shape[2] != 3 or (np.nan_to_num(a[..., 2])[bad] > 0).any():
            f, j = np.argwhere(bad)[0]
            raise H36MFormatError(f"{where}: NaN or infinity at frame {f}, joint {H36M17.joints[j]}")
    if a.shape[2] == 3:
        c = a[..., 2]
        if not np.isfinite(c).all() or (c < 0).any() or (c > 1.0 + 1e-6).any():
            raise H36MFormatError(f"{where}: confidence channel must be finite and in [0, 1]")
    return a


def load_2d(path: str | Path) -> Dataset2D:
    """Read a 2D file (ground truth or detections)."""
    path = Path(path)
    obj = _as_nested(_load_npz_key(path, "positions_2d"), path, "positions_2d")
    try:
        meta = _load_npz_key(path, "metadata")
    except H36MFormatError as e:
        if "missing key" not in str(e):
            raise
        meta = dict(DEFAULT_METADATA)
    if not isinstance(meta, dict):
        raise H36MFormatError(f"{path}: 'metadata' must be a dict, got {type(meta).__name__}")
    nj = meta.get("num_joints", 17)
    if nj != 17:
        raise H36MFormatError(f"{path}: metadata num_joints is {nj}; hdt reads 17-joint H36M 2D files")
    out: Positions2D = {}
    for subject, actions in obj.items():
        out[str(subject)] = {}
        for action, views in actions.items():
            where = f"{path}: subject {subject}, action {action!r}"
            if not isinstance(views, list | tuple) or not views:
                raise H36MFormatError(f"{where}: expected a list of per-camera arrays, got {type(views).__name__}")
            arrs = [_check_2d(v, f"{where}, camera {i}") for i, v in enumerate(views)]
            if len({a.shape[0] for a in arrs}) > 1:
                raise H36MFormatError(f"{where}: cameras disagree on frame count {[a.shape[0] for a in arrs]}")
            if len({a.shape[2] for a in arrs}) > 1:
                raise H36MFormatError(f"{where}: cameras disagree on channel count")
            out[str(subject)][str(action)] = arrs
    if not out:
        raise H36MFormatError(f"{path}: 'positions_2d' holds no subjects")
    return Dataset2D(positions=out, metadata={**DEFAULT_METADATA, **meta})


# ----------------------------------------------------------------- write --


def _object_array(d: Any) -> np.ndarray:
    a = np.empty((), dtype=object)
    a[()] = d
    return a


def save_3d(path: str | Path, positions: Positions3D, joints: int = 32, key: str = "positions_3d") -> None:
    """Write a 3D file. ``joints=32`` (the Human3.6M convention) or 17."""
    if joints not in (17, 32):
        raise ValueError(f"joints must be 17 or 32, got {joints}")
    data: dict[str, dict[str, np.ndarray]] = {}
    for s, acts in positions.items():
        data[s] = {}
        for a, arr in acts.items():
            arr17 = _check_3d(arr, f"{path}: subject {s}, action {a!r}", allow_nan=False)
            data[s][a] = (h36m17_to_32(arr17) if joints == 32 else arr17).astype(np.float32)
    np.savez_compressed(path, **{key: _object_array(data)})


def save_2d(path: str | Path, dataset: Dataset2D) -> None:
    """Write a 2D file (``positions_2d`` + ``metadata``)."""
    data = {
        s: {a: [np.asarray(v, dtype=np.float32) for v in views] for a, views in acts.items()}
        for s, acts in dataset.positions.items()
    }
    np.savez_compressed(path, positions_2d=_object_array(data), metadata=_object_array(dict(dataset.metadata)))


# -------------------------------------------------------------- helpers --


def iter_clips(positions: Positions3D, subjects: list[str] | None = None) -> Iterator[tuple[str, str, np.ndarray]]:
    """``(subject, action, (T, 17, 3))`` in sorted order, optionally only ``subjects``."""
    for s in sorted(positions) if subjects is None else subjects:
        for a in sorted(positions[s]):
            yield s, a, positions[s][a]


def check_pairing(data3d: Positions3D, data2d: Dataset2D, subjects: list[str], path3d: str, path2d: str) -> None:
    """Both files have every selected subject and the same actions with equal frame counts."""
    for s in subjects:
        if s not in data3d:
            raise H36MFormatError(f"{path3d}: subject {s} not found (has {sorted(data3d)})")
        if s not in data2d.positions:
            raise H36MFormatError(f"{path2d}: subject {s} not found (has {sorted(data2d.positions)})")
        for a, arr in data3d[s].items():
            if a not in data2d.positions[s]:
                raise H36MFormatError(f"{path2d}: subject {s}: action {a!r} is in {path3d} but has no 2D")
            t2 = data2d.positions[s][a][0].shape[0]
            # VideoPose3D's 2D files may be a few frames longer (video vs mocap); never shorter.
            if t2 < arr.shape[0]:
                raise H36MFormatError(
                    f"{path2d}: subject {s}, action {a!r}: {t2} 2D frames but {arr.shape[0]} 3D frames"
                )


WORLD_TORSO_RANGE_M = (0.25, 1.5)
"""Plausible pelvis-to-head distances of a person, metres (adults measure about 0.55-0.75; the range is wide
so that children, squats and lifter output pass, and millimetres, centimetres or a stray scale do not)."""
WORLD_UP_FRACTION = 0.3
"""The z share of the median pelvis-to-head vector below which a world motion file is refused (72.5 degrees
from vertical; CMU's climbing clip, the most bent-over in the shared data, leans 51 degrees)."""


def load_world_motion(path: str | Path) -> Positions3D:
    """:func:`load_3d` of a person's motion in world coordinates (metres, z up), with its units and axes checked.

    A worker's motion (``hdt adapt --motions``, ``hdt eval planner --human mocap:FILE``) is placed in the
    cell as it is, so a file in millimetres or with y up would give a worker a thousand times too big or
    lying on the floor, and every number measured on it would be wrong without a sign. Over all frames of
    the file, the median pelvis-to-head vector must be :data:`WORLD_TORSO_RANGE_M` long and point up: its
    z component at least :data:`WORLD_UP_FRACTION` of its length (a file of climbing or bending clips
    leans, one with y up lies flat). The file as a whole, not each clip: one crawling clip is a person's
    motion too.

    Raises:
        H36MFormatError: naming the file, what was found, and what is expected.
    """
    positions = load_3d(path)
    head, pelvis = H36M17.joints.index("head"), H36M17.joints.index("pelvis")
    torsos = [c[:, head] - c[:, pelvis] for _, _, c in iter_clips(positions)]
    if not torsos:
        raise H36MFormatError(f"{path}: no clips (its subjects {sorted(positions)} hold no actions)")
    torso = np.concatenate(torsos)
    up = np.median(torso.astype(np.float64), axis=0)
    length = float(np.linalg.norm(up))
    lo, hi = WORLD_TORSO_RANGE_M
    if not lo <= length <= hi:
        unit = " (millimetres? the file must be in metres)" if 250 <= length <= 1500 else \
            " (centimetres? the file must be in metres)" if 25 <= length <= 150 else ""
        raise H36MFormatError(f"{path}: the median pelvis-to-head distance is {length:.3g}, expected {lo}-{hi} m "
                              f"for a person{unit}")
    if up[2] < WORLD_UP_FRACTION * length:
        k = int(np.argmax(np.abs(up)))
        raise H36MFormatError(f"{path}: the head is not above the pelvis along z (the median pelvis-to-head vector "
                              f"{np.round(up, 3).tolist()} m points along {'-' if up[k] < 0 else '+'}{'xyz'[k]}): "
                              "world coordinates must have z up")
    return positions
