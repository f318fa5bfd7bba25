"""An object's 3D model as estimation uses it: mesh arrays, hash, diameter, centre, surface samples with normals.

Units: metres, the mesh's own (model) frame. Mesh files: ``.ply``, ``.obj``, ``.stl`` (trimesh reads them).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

MESH_SUFFIXES = (".ply", ".obj", ".stl")
MAX_DIAMETER_M = 5.0
"""Meshes larger than this are taken to be in millimetres (or wrong): refused with a message."""


class MeshError(ValueError):
    """A mesh file or array that cannot be an object model; the message names the file and the problem."""


@dataclass
class ObjectModel:
    """A triangle mesh in metres with what estimation needs of it.

    Attributes:
        vertices: ``(V, 3)`` float64 metres, model frame; faces: ``(F, 3)`` int64.
        name: a label (the file's stem).
        samples, normals: ``(N, 3)`` surface points and their outward unit normals (ICP, ADD).
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "object"
    n_samples: int = 2000
    seed: int = 0
    samples: np.ndarray = field(init=False, repr=False)
    normals: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        import trimesh

        v = np.asarray(self.vertices, dtype=np.float64)
        f = np.asarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3 or not np.isfinite(v).all():
            raise MeshError(f"{self.name}: vertices must be a finite (V >= 3, 3) array, got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
            raise MeshError(f"{self.name}: faces must be (F >= 1, 3) indices into {len(v)} vertices")
        mesh = trimesh.Trimesh(v, f, process=False)
        if mesh.area <= 0:
            raise MeshError(f"{self.name}: the mesh has no surface area")
        self.vertices, self.faces, self.mesh = v, f, mesh
        pts, fi = trimesh.sample.sample_surface(mesh, self.n_samples, seed=self.seed)
        self.samples = np.asarray(pts, dtype=np.float64)
        self.normals = np.asarray(mesh.face_normals[fi], dtype=np.float64)
        if self.diameter > MAX_DIAMETER_M:
            raise MeshError(f"{self.name}: diameter {self.diameter:.3g} m > {MAX_DIAMETER_M} m: "
                            "mesh files must be in metres")
        if self.diameter < 1e-3:
            raise MeshError(f"{self.name}: diameter {self.diameter:.3g} m: too small to see (mesh files are metres)")

    @cached_property
    def diameter(self) -> float:
        """Largest distance between two vertices of the convex hull (metres)."""
        from hdt_service.perception.objects.geometry import point_diameter

        return point_diameter(self.vertices)

    @cached_property
    def centre(self) -> np.ndarray:
        """Centre of the axis-aligned bounding box (metres, model frame): what the codebook's views look at."""
        return (self.vertices.min(0) + self.vertices.max(0)) / 2.0

    @cached_property
    def digest(self) -> str:
        """sha256 of the vertex and face arrays (the codebook cache key)."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.vertices, dtype="<f8").tobytes())
        h.update(np.ascontiguousarray(self.faces, dtype="<i8").tobytes())
        return h.hexdigest()

    @cached_property
    def tree(self):
        """A cKDTree of :attr:`samples` (model frame)."""
        from scipy.spatial import cKDTree

        return cKDTree(self.samples)

    @classmethod
    def from_trimesh(cls, mesh, name: str = "object", **kw) -> ObjectModel:
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces), name=name, **kw)


def load_mesh(path: str | Path, **kw) -> ObjectModel:
    """Read a ``.ply`` / ``.obj`` / ``.stl`` file (metres) as an :class:`ObjectModel` (else :class:`MeshError`)."""
    import trimesh

    p = Path(path)
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{p}: mesh files must be .ply, .obj or .stl, got {p.suffix or 'no suffix'!r}")
    if not p.is_file():
        raise MeshError(f"{p}: no such file")
    try:
        loaded = trimesh.load(p, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for a malformed file
        raise MeshError(f"{p}: not a readable mesh ({type(e).__name__}: {e})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(f"{p}: no triangles in the file")
    return ObjectModel(np.asarray(loaded.vertices), np.asarray(loaded.faces), name=p.stem, **kw)
