"""The viewpoint codebook of one object model: templates rendered from views all around it, encoded, cached.

Views: ``n_views`` unit directions spread uniformly on the sphere (a Fibonacci lattice). For each, a
camera on that direction at ``DISTANCE_FACTOR x diameter`` from the model's centre looks at the
centre (:func:`.render.look_at`: no in-plane rotation); the object's depth is rendered, cropped and
normalised (:func:`.crops.make_crop`), resampled to polar form, and encoded by an :class:`.encoder.Encoder`.

Per view the codebook keeps the template's rotation (model to template camera), the offset from
the model centre to the crop's 3D point (template camera frame, metres), the polar image (for the
in-plane search) and the descriptor. It is written to ``<cache dir>/<mesh sha256>-<encoder>-...npz``
and read back when the same mesh, encoder weights and settings come again. The cache directory is
``$HDT_OBJECTS_CACHE`` if set, else ``~/.cache/hdt/objects``.
"""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hdt_service.perception.objects.crops import CROP_SIZE, MARGIN, CropError, make_crop, polar, polar_spectrum
from hdt_service.perception.objects.encoder import Encoder
from hdt_service.perception.objects.model import ObjectModel
from hdt_service.perception.objects.render import Intrinsics, look_at, render_depth

log = logging.getLogger("hdt.objects")
VERSION = 1
"""Bumped when the template layout changes: older cache files are rebuilt."""
DISTANCE_FACTOR = 6.0
TEMPLATE_PX = 128
"""The crop window of a template spans about this many rendered pixels (the crop is area-averaged to 64)."""


def fibonacci_sphere(n: int) -> np.ndarray:
    """``(n, 3)`` unit vectors spread uniformly on the sphere (the Fibonacci lattice)."""
    if n < 1:
        raise ValueError(f"n_views must be >= 1, got {n}")
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def cache_dir() -> Path:
    """``$HDT_OBJECTS_CACHE`` or ``~/.cache/hdt/objects``."""
    env = os.environ.get("HDT_OBJECTS_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "hdt" / "objects"


def template_camera(model: ObjectModel) -> tuple[Intrinsics, float]:
    """The templates' camera and distance (metres) for ``model``."""
    d0 = DISTANCE_FACTOR * model.diameter
    f = TEMPLATE_PX * d0 / (MARGIN * model.diameter)
    size = int(TEMPLATE_PX * 1.6)
    return Intrinsics(f, f, (size - 1) / 2.0, (size - 1) / 2.0, size, size), d0


@dataclass
class Codebook:
    """Templates of one model (see the module docstring); arrays indexed by view.

    Attributes:
        rotations: ``(V, 3, 3)`` model-to-template-camera rotations.
        offsets: ``(V, 3)`` crop point minus model centre, template camera frame, metres.
        polars: ``(V, C, A, R)`` float16 polar images of the template crops.
        descriptors: ``(V, D)`` float32 unit rows.
        directions: ``(V, 3)`` view directions (model frame, from the centre towards the camera).
    """

    rotations: np.ndarray
    offsets: np.ndarray
    polars: np.ndarray
    descriptors: np.ndarray
    directions: np.ndarray
    encoder: str
    mesh_digest: str

    def __len__(self) -> int:
        return len(self.rotations)

    def spectra(self, idx: np.ndarray) -> np.ndarray:
        """Polar spectra of the templates ``idx``: ``(K, C, A, R)`` complex64."""
        return polar_spectrum(self.polars[idx].astype(np.float32))

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
        os.close(fd)
        try:
            with open(tmp, "wb") as fh:
                np.savez(fh, rotations=self.rotations, offsets=self.offsets, polars=self.polars,
                         descriptors=self.descriptors, directions=self.directions,
                         meta=np.array([self.encoder, self.mesh_digest, str(VERSION)]))
            os.replace(tmp, path)  # atomic: a reader never sees half a file
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)

    @classmethod
    def load(cls, path: Path) -> Codebook:
        with np.load(path, allow_pickle=False) as z:
            enc, digest, version = (str(v) for v in z["meta"])
            if int(version) != VERSION:
                raise ValueError(f"{path}: codebook version {version}, expected {VERSION}")
            return cls(z["rotations"], z["offsets"], z["polars"], z["descriptors"], z["directions"], enc, digest)


def render_template(model: ObjectModel, R: np.ndarray, K: Intrinsics, d0: float):
    """One template: its crop (or None if nothing is seen) and the crop point's offset from the model centre."""
    t = np.array([0.0, 0.0, d0]) - R @ model.centre
    depth = render_depth(model.vertices, model.faces, R, t, K)
    try:
        crop = make_crop(depth, depth > 0, K.fx, K.fy, K.cx, K.cy, model.diameter)
    except CropError:
        return None, None
    return crop, crop.point - np.array([0.0, 0.0, d0])


def build_codebook(model: ObjectModel, encoder: Encoder, n_views: int = 2000, progress: bool = False) -> Codebook:
    """Render, crop and encode ``n_views`` templates of ``model`` (no caching; see :func:`get_codebook`)."""
    K, d0 = template_camera(model)
    dirs = fibonacci_sphere(n_views)
    rots, offs, images, polars, keep = [], [], [], [], []
    it = range(n_views)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"codebook {model.name}", unit="view", leave=False)
    for i in it:
        R = look_at(dirs[i])
        crop, off = render_template(model, R, K, d0)
        if crop is None:
            continue
        rots.append(R)
        offs.append(off)
        images.append(crop.image)
        polars.append(polar(crop.image))
        keep.append(i)
    if not rots:
        raise ValueError(f"{model.name}: no view of the mesh rendered anything")
    images_a = np.stack(images)
    polars_a = np.stack(polars)
    desc = encoder.encode(images_a, polar_spectrum(polars_a))
    return Codebook(np.stack(rots).astype(np.float32), np.stack(offs).astype(np.float32),
                    polars_a.astype(np.float16), desc.astype(np.float32), dirs[keep].astype(np.float32),
                    encoder.name, model.digest)


def codebook_path(model: ObjectModel, encoder: Encoder, n_views: int, directory: Path | None = None) -> Path:
    """Where the codebook of this mesh, encoder and view count is cached."""
    d = directory or cache_dir()
    return d / f"{model.digest[:24]}-{encoder.name}-{encoder.digest[:12]}-n{n_views}-s{CROP_SIZE}-v{VERSION}.npz"


def get_codebook(model: ObjectModel, encoder: Encoder, n_views: int = 2000, directory: Path | None = None,
                 cache: bool = True, progress: bool = False) -> Codebook:
    """The cached codebook if there is a readable one, else a new one (written to the cache when ``cache``)."""
    path = codebook_path(model, encoder, n_views, directory)
    if cache and path.is_file():
        try:
            cb = Codebook.load(path)
            if cb.mesh_digest == model.digest:
                return cb
        except Exception as e:  # a damaged cache file is rebuilt, not fatal
            log.warning("codebook cache %s unreadable (%s); rebuilding", path, e)
    cb = build_codebook(model, encoder, n_views, progress=progress)
    if cache:
        try:
            cb.save(path)
        except OSError as e:  # a read-only cache directory costs time, not correctness
            log.warning("codebook cache %s not written: %s", path, e)
    return cb
