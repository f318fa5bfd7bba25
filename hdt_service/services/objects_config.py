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
    """One object of the cell: its key id, mesh file and whether it is symmetric."""

    id: str
    mesh: Path
    symmetric: bool = False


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
        if not isinstance(e, dict) or not {"id", "mesh"} <= set(e) or set(e) - {"id", "mesh", "symmetric"}:
            raise ObjectsFileError(f"{p}: object {i} must have id, mesh and optionally symmetric, got "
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
        objects.append(ObjectSpec(ident, mesh if mesh.is_absolute() else p.parent / mesh, e.get("symmetric", False)))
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
    path.write_text('[[object]]\nid = "board"\nmesh = "board.stl"\nsymmetric = true\n\n'
                    '[[object]]\nid = "pick_cube"\nmesh = "pick_cube.stl"\nsymmetric = true\n')
    return path
