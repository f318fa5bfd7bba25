"""How a missing 2D joint is shown to a lifter: one convention for training and for inference.

A detector that misses a joint (OpenPose and COCO write ``x = y = 0, confidence 0``; MediaPipe a low
visibility) must not reach the network as a point at the image corner. Every path into a lifter
(the perception service, the offline evaluation, the training augmentation) masks such joints with
:func:`mask_missing`, so the network always sees the same thing for "no joint here": the one it was
trained on.
"""

from __future__ import annotations

import numpy as np

CONF_MIN = 0.05
"""A joint whose confidence is below this (or whose x, y or confidence is not finite) is missing."""


def missing_joints(frames: np.ndarray, conf_min: float = CONF_MIN) -> np.ndarray:
    """``(..., 17) bool``: which joints of ``frames (..., 17, 3)`` (x, y, confidence, any units) are missing."""
    f = np.asarray(frames)
    if f.shape[-1] != 3:
        raise ValueError(f"expected (..., joints, 3) x, y, confidence; got shape {f.shape}")
    return ~np.isfinite(f).all(axis=-1) | (np.nan_to_num(f[..., 2], nan=0.0) < conf_min)


def mask_missing(frames: np.ndarray, missing: np.ndarray | None = None, conf_min: float = CONF_MIN) -> np.ndarray:
    """A copy of ``frames (..., 17, 3)`` (normalised screen x, y, confidence) with the missing joints masked.

    A masked joint is ``(0, 0, 0)``: the screen centre with confidence 0, which is what the lifters'
    training augmentation writes for a dropped detection (``perception.lifter.data.augment``). Apply
    this *after* :func:`hdt_service.skeleton.camera.normalize_screen`: a pixel ``(0, 0)`` normalises
    to the image corner, which is exactly what must not reach the network.

    Args:
        frames: ``(..., 17, 3)`` normalised screen coordinates and confidence.
        missing: ``(..., 17)`` bool; default :func:`missing_joints` of ``frames``.
        conf_min: the confidence threshold used when ``missing`` is not given.
    """
    out = np.array(frames, dtype=np.float32, copy=True)
    m = missing_joints(out, conf_min) if missing is None else np.asarray(missing, dtype=bool)
    if m.shape != out.shape[:-1]:
        raise ValueError(f"missing mask of shape {m.shape} does not match frames {out.shape}")
    out[m] = 0.0
    return out
