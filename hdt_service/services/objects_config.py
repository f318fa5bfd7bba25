"""The ``OBJECTS.toml`` of ``hdt serve objects``: the cell's objects and its depth camera (see :mod:`.objects`)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hdt_service.twin.keys import check_chunk


class ObjectsFileError(ValueError):
    """An OBJECTS.toml that cannot be used (the message names the file and the entry)."""


@dataclass(frozen=True)
class ObjectSpec:
    """One object of the cell: its key id, mesh file, whether it is symmetric, and where it can be.

    ``region``: ``((x, y, z) min, (x, y, z) max)``, an axis-aligned world box (metres) that holds the
    object's centre and every depth pixel of it (the bench area it is found in), or None (anywhere).
    The estimator sees only the depth pixels inside it, and a pose whose centre lies outside is not
    published: a worker's hand or the robot's links, which come in the object's size too, are not
    taken for it.
    """

    id: str
    mesh: Path
    symmetric: bool = False
    region: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None

    def in_region(self, depth: np.ndarray, camera: CameraSpec) -> np.ndarray:
        """``depth`` with the pixels whose world point lies outside :attr:`region` set to 0 (missing)."""
        if self.region is None:
            return depth
        K = camera.intrinsics
        h, w = depth.shape
        x = (np.arange(w, dtype=np.float32) - K.cx) / K.fx
        y = (np.arange(h, dtype=np.float32) - K.cy) / K.fy
        R, t = camera.R_world_to_cam.astype(np.float32), camera.translation.astype(np.float32)
        inside = depth > 0
        # world = R^T x_cam + t, one world axis at a time over the whole image (float32, no (H, W, 3)
        # temporaries): 1.6 ms for 640x480, against 32 ms through pixels_in_world's float64 points
        for axis in range(3):
            a, b, c = R[0, axis], R[1, axis], R[2, axis]
            world = depth * (a * x[None, :] + b * y[:, None] + c) + t[axis]
            inside &= (world >= self.region[0][axis]) & (world <= self.region[1][axis])
        return np.where(inside, depth, 0.0).astype(depth.dtype, copy=False)

    def contains(self, position: np.ndarray) -> bool:
        """Whether the world point ``position`` is in :attr:`region` (always, without one)."""
        if self.region is None:
            return True
        p = np.asarray(position, dtype=np.float64)
        return bool(np.all(p >= self.region[0]) and np.all(p <= self.region[1]))


@dataclass(frozen=True)
class CameraSpec:
    """A depth camera: intrinsics (pixels) and pose (``X_cam = R_world_to_cam (X_world - translation)``)."""

    intrinsics: object
    R_world_to_cam: np.ndarray
    translation: np.ndarray

    def to_world(self, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A model-to-camera pose as model-to-world."""
        Rt = self.R_world_to_cam.T
        return Rt @ R, Rt @ t + self.translation


def pixels_in_world(depth: np.ndarray, camera: CameraSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows ``v``, columns ``u`` and world points ``(N, 3)`` (metres) of the pixels of ``depth`` with a depth."""
    from hdt_service.perception.objects.geometry import backproject

    K = camera.intrinsics
    v, u = np.nonzero(depth > 0)
    cam = backproject(depth, depth > 0, K.fx, K.fy, K.cx, K.cy)  # the same pixels, in the same order
    return v, u, cam @ camera.R_world_to_cam + camera.translation  # R^T x + t, row by row


def clear_of_capsules(depth: np.ndarray, camera: CameraSpec, segments: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """``depth`` with the pixels whose world point lies inside any capsule set to 0 (missing).

    ``segments``: ``(S, 2, 3)`` capsule end points and ``radii`` ``(S,)``, world metres (a worker's body,
    :func:`hdt_service.sim.human.body.skeleton_capsules`). Only pixels with depth are tested, and per
    capsule only those in its bounding box (most of a frame is far from the worker).
    """
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 3)
    if len(seg) == 0 or not (depth > 0).any():
        return depth
    v, u, world = pixels_in_world(depth, camera)
    hit = np.zeros(len(v), dtype=bool)
    for (a, b), r in zip(seg, np.asarray(radii, dtype=np.float64), strict=True):
        near = np.flatnonzero(((world >= np.minimum(a, b) - r) & (world <= np.maximum(a, b) + r)).all(axis=1))
        if not len(near):
            continue
        ab, rel = b - a, world[near] - a
        t = np.clip(rel @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        hit[near[np.linalg.norm(rel - t[:, None] * ab, axis=1) < r]] = True
    if not hit.any():
        return depth
    out = depth.copy()
    out[v[hit], u[hit]] = 0
    return out


def load_objects_file(path: str | Path) -> tuple[list[ObjectSpec], CameraSpec | None]:
    """Read ``OBJECTS.toml`` (see the module docstring); mesh paths resolved against its folder."""
    from hdt_service.perception.objects.render import Intrinsics, RenderError

    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ObjectsFileError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ObjectsFileError(f"{p}: not a TOML file ({e})") from None
    unknown = set(data) - {"object", "camera"}
    if unknown:
        raise ObjectsFileError(f"{p}: unknown table(s) {sorted(unknown)} (known: object, camera)")
    entries = data.get("object")
    if not isinstance(entries, list) or not entries:
        raise ObjectsFileError(f"{p}: no [[object]] entries")
    objects, seen = [], set()
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or not {"id", "mesh"} <= set(e) or set(e) - {"id", "mesh", "symmetric", "region"}:
            raise ObjectsFileError(f"{p}: object {i} must have id, mesh and optionally symmetric and region, got "
                                   f"{sorted(e) if isinstance(e, dict) else e!r}")
        try:
            ident = check_chunk(e["id"], "object id")
        except ValueError as err:
            raise ObjectsFileError(f"{p}: object {i}: {err}") from None
        if ident in seen:
            raise ObjectsFileError(f"{p}: object id {ident!r} appears twice")
        seen.add(ident)
        if not isinstance(e.get("symmetric", False), bool):
            raise ObjectsFileError(f"{p}: object {ident}: symmetric must be true or false")
        mesh = Path(e["mesh"])
        objects.append(ObjectSpec(ident, mesh if mesh.is_absolute() else p.parent / mesh, e.get("symmetric", False),
                                  _region(e.get("region"), f"{p}: object {ident}")))
    camera = None
    if "camera" in data:
        c = data["camera"]
        try:
            K = Intrinsics(**{k: c[k] for k in ("fx", "fy", "cx", "cy", "width", "height")})
            R = np.asarray(c["R_world_to_cam"], dtype=np.float64)
            t = np.asarray(c["translation_m"], dtype=np.float64)
        except (KeyError, TypeError, ValueError, RenderError) as err:
            raise ObjectsFileError(f"{p}: [camera] needs fx, fy, cx, cy, width, height, R_world_to_cam, "
                                   f"translation_m ({type(err).__name__}: {err})") from None
        if R.shape != (3, 3) or t.shape != (3,) or np.abs(R @ R.T - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0:
            raise ObjectsFileError(f"{p}: [camera] R_world_to_cam must be a 3x3 rotation, translation_m a 3-vector")
        camera = CameraSpec(K, R, t)
    return objects, camera


def _region(value, where: str) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
    """An object's ``region = [[x, y, z], [x, y, z]]`` (world min and max corners, metres), checked."""
    if value is None:
        return None
    try:
        box = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        box = np.zeros(0)
    if box.shape != (2, 3) or not np.isfinite(box).all() or not (box[0] < box[1]).all():
        raise ObjectsFileError(f"{where}: region must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] in world metres, "
                               f"min < max on every axis; got {value!r}")
    lo, hi = (tuple(float(v) for v in row) for row in box)
    return lo, hi


def sim_cell_objects_file(directory: Path | None = None) -> Path:
    """An OBJECTS.toml of the simulated cell's objects (``board``, ``pick_cube``), meshes made from the sim's sizes.

    Written once to ``directory`` (default: the codebook cache directory) and reused: what ``hdt serve
    objects`` estimates when no ``--objects`` is given (``hdt up`` runs it so, on the simtwin's camera).
    """
    import trimesh

    from hdt_service.perception.objects.codebook import cache_dir
    from hdt_service.sim.tasks import BOARD_TOP_Z, PickPlace

    d = (directory or cache_dir()) / "sim_cell"
    d.mkdir(parents=True, exist_ok=True)
    h = PickPlace.cube_half_m
    trimesh.creation.box((0.2, 0.2, BOARD_TOP_Z)).export(d / "board.stl")
    trimesh.creation.box((2 * h, 2 * h, 2 * h)).export(d / "pick_cube.stl")
    path = d / "objects.toml"
    # the regions: above the board's track; the board's top face (z BOARD_TOP_Z) without the bench top
    # (z 0) beneath it, the cube above the board's top
    path.write_text('[[object]]\nid = "board"\nmesh = "board.stl"\nsymmetric = true\n'
                    f'region = [[0.2, -0.23, 0.005], [0.46, 0.23, {BOARD_TOP_Z + 0.005}]]\n\n'
                    '[[object]]\nid = "pick_cube"\nmesh = "pick_cube.stl"\nsymmetric = true\n'
                    f'region = [[0.2, -0.23, {BOARD_TOP_Z + 0.005}], [0.46, 0.23, 0.08]]\n')
    return path
