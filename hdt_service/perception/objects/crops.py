"""Scale-normalised object crops, their polar images, and the classical rotation-invariant descriptor.

A crop is what both the codebook's templates and a query become before they are compared, made
by the same code (:func:`make_crop`): the square window around the object mask's centroid whose
side is ``MARGIN * diameter`` at the mask's median depth, resized to ``size x size`` pixels, with
two channels: the mask (0..1) and the depth relative to the median, in units of the diameter
(clipped to [-1, 1], 0 off the object). A crop is then independent of the object's distance, and an
in-plane rotation of the camera is a rotation of the crop about its centre.

The polar image (:func:`polar`) resamples a crop on ``N_ANGLES`` angles x ``N_RADII`` radii around its
centre: an in-plane rotation by ``a`` becomes a circular shift along the angle axis, which
:func:`inplane_angle` finds by FFT correlation. The classical descriptor (:func:`classical_descriptor`)
keeps what such a shift does not change: per ring the Fourier magnitudes along the angle, and between
neighbouring rings the phase differences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CROP_SIZE = 64
MARGIN = 1.25
"""Crop side = MARGIN x the object's diameter at its median depth."""
N_ANGLES = 72
N_RADII = 16
N_HARMONICS = 8
MIN_PIXELS = 12
"""A mask with fewer valid pixels than this is not an object view."""


class CropError(ValueError):
    """Too few object pixels to make a crop."""


@dataclass(frozen=True)
class Crop:
    """A normalised crop and where it came from.

    Attributes:
        image: ``(2, size, size)`` float32: mask, relative depth (see the module docstring).
        uc, vc: the mask centroid in the source image (pixels).
        z_med: median depth of the mask (metres).
        point: the 3D point (camera frame, metres) of the centroid's ray at ``z_med``.
    """

    image: np.ndarray
    uc: float
    vc: float
    z_med: float
    point: np.ndarray


def make_crop(depth: np.ndarray, mask: np.ndarray, fx: float, fy: float, cx: float, cy: float, diameter: float,
              size: int = CROP_SIZE, u0: int = 0, v0: int = 0) -> Crop:
    """The normalised crop of the object pixels ``mask & depth > 0`` (see the module docstring).

    ``depth``: ``(H, W)`` metres, 0 = missing; ``mask``: ``(H, W)`` bool; intrinsics of the full image;
    ``u0, v0``: offset of ``depth``'s top-left pixel in that image (a window of it).
    """
    import cv2

    valid = mask & (depth > 0)
    vv, uu = np.nonzero(valid)
    if len(uu) < MIN_PIXELS:
        raise CropError(f"{len(uu)} object pixels with depth (need {MIN_PIXELS})")
    uc, vc = float(uu.mean()), float(vv.mean())
    zs = depth[vv, uu]
    z_med = float(np.median(zs[:: max(1, len(zs) // 2000)]))  # a subsample's median: as good, far cheaper
    half_u = 0.5 * MARGIN * diameter * fx / z_med
    half_v = 0.5 * MARGIN * diameter * fy / z_med
    # only the window's pixels (plus a margin for the blur) are worked on
    pad = 2
    wu0, wv0 = max(int(uc - half_u) - pad, 0), max(int(vc - half_v) - pad, 0)
    wu1, wv1 = min(int(uc + half_u) + pad + 2, depth.shape[1]), min(int(vc + half_v) + pad + 2, depth.shape[0])
    valid_w = valid[wv0:wv1, wu0:wu1]
    m = valid_w.astype(np.float32)
    dz = np.where(valid_w, (depth[wv0:wv1, wu0:wu1] - z_med) / diameter, 0.0).astype(np.float32)
    # the window [uc - half, uc + half] resampled to size x size, area-averaged (no aliasing when shrinking)
    su, sv = size / (2 * half_u), size / (2 * half_v)
    A = np.array([[su, 0.0, (half_u - uc + wu0) * su - 0.5], [0.0, sv, (half_v - vc + wv0) * sv - 0.5]])
    if su < 1.0:  # blur to the target sampling before warping: an area average, at any scale
        k = int(np.ceil(1.0 / su)) | 1
        m_s = cv2.blur(m, (k, k))
        dz_s = cv2.blur(dz, (k, k))
    else:
        m_s, dz_s = m, dz
    flags = cv2.INTER_LINEAR
    cm = cv2.warpAffine(m_s, A, (size, size), flags=flags, borderValue=0.0)
    cd = cv2.warpAffine(dz_s, A, (size, size), flags=flags, borderValue=0.0)
    d = np.where(cm > 1e-3, cd / np.maximum(cm, 1e-3), 0.0)
    img = np.stack([cm, np.clip(d, -1.0, 1.0) * (cm > 0.5)]).astype(np.float32)
    z = z_med
    point = np.array([(uc + u0 - cx) / fx * z, (vc + v0 - cy) / fy * z, z])
    return Crop(img, uc + u0, vc + v0, z_med, point)


def polar(image: np.ndarray) -> np.ndarray:
    """``(C, N_ANGLES, N_RADII)`` float32 polar resampling of a ``(C, S, S)`` crop about its centre.

    Row ``k`` is the angle ``2 pi k / N_ANGLES`` measured from +u towards +v (image x right, y down).
    """
    import cv2

    C, S, _ = image.shape
    centre = ((S - 1) / 2.0, (S - 1) / 2.0)
    out = np.empty((C, N_ANGLES, N_RADII), dtype=np.float32)
    for c in range(C):
        out[c] = cv2.warpPolar(np.ascontiguousarray(image[c]), (N_RADII, N_ANGLES), centre, S / 2.0,
                               cv2.WARP_POLAR_LINEAR | cv2.INTER_LINEAR)
    return out


def polar_spectrum(p: np.ndarray) -> np.ndarray:
    """FFT along the angle axis of polar image(s) ``(..., C, N_ANGLES, N_RADII)`` -> complex64 same shape."""
    return np.fft.fft(p, axis=-2).astype(np.complex64)


def inplane_angles(query_spec: np.ndarray, template_specs: np.ndarray, top: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """In-plane angles (radians) that best rotate each template onto the query, with their correlation.

    ``query_spec``: ``(C, A, R)`` and ``template_specs``: ``(K, C, A, R)`` from :func:`polar_spectrum`.
    Returns ``angles (K, top)`` and normalised correlation ``(K, top)``: the query looks like the template
    rotated by ``angle`` about the optical axis (``rot_z(angle)`` of :mod:`.geometry`), with sub-bin
    (parabolic) refinement.
    """
    # circular cross-correlation over the angle axis, summed over channels and radii; radius weighting
    # by r (area of the ring) keeps the large outer rings from being outvoted by the centre
    w = (np.arange(N_RADII, dtype=np.float32) + 0.5)[None, None, None, :]
    cross = np.fft.ifft((query_spec[None] * np.conj(template_specs) * w).sum(axis=(1, 3)), axis=-1).real  # (K, A)
    n = cross.shape[-1]
    order = np.argsort(-cross, axis=1)[:, :top]
    angles = np.empty(order.shape)
    scores = np.empty(order.shape)
    for k in range(cross.shape[0]):
        for j, s in enumerate(order[k]):
            ym, y0, yp = cross[k, (s - 1) % n], cross[k, s], cross[k, (s + 1) % n]
            den = ym - 2 * y0 + yp
            off = 0.5 * (ym - yp) / den if abs(den) > 1e-12 else 0.0
            angles[k, j] = 2 * np.pi * (s + np.clip(off, -0.5, 0.5)) / n
            scores[k, j] = y0
    return angles, scores


def classical_descriptor(spec: np.ndarray) -> np.ndarray:
    """Rotation-invariant descriptor of a crop's polar spectrum ``(C, A, R)``: L2-normalised float32 vector.

    Per channel: magnitudes ``|F_r(k)|`` for harmonics ``k < N_HARMONICS`` on every ring ``r``, and the
    products ``F_r(k) conj(F_{r+1}(k))`` (real and imaginary parts, k >= 1) between neighbouring rings: an
    angular shift multiplies ``F_r(k)`` by the same phase on every ring, which both cancel.
    """
    F = spec[:, :N_HARMONICS, :]  # (C, k, r)
    mag = np.abs(F)
    cross = F[:, 1:, :-1] * np.conj(F[:, 1:, 1:])
    cross = cross / np.sqrt(np.abs(cross) + 1e-6)  # compress to the magnitudes' scale
    v = np.concatenate([mag.ravel(), cross.real.ravel(), cross.imag.ravel()]).astype(np.float32)
    return v / max(float(np.linalg.norm(v)), 1e-9)
