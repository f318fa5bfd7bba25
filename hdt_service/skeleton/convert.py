"""Conversion of 2D/3D keypoints from other layouts to H36M-17.

Each H36M-17 joint is the mean of one or more source joints. Choices (the same
as MotionBERT's ``coco2h36m`` where the layouts overlap):

=========== ===================== ======================= =====================
H36M-17     from COCO-17          from BODY_25            from COCO-18
=========== ===================== ======================= =====================
pelvis      mid(l_hip, r_hip)     mid_hip                 mid(l_hip, r_hip)
thorax      mid(l_sho, r_sho)     neck                    neck
spine       mid(pelvis, thorax)   mid(mid_hip, neck)      mid(pelvis, neck)
neck/nose   nose                  nose                    nose
head        mid(l_eye, r_eye)     mid(l_eye, r_eye)       mid(l_eye, r_eye)
limbs       same-named joints     same-named joints       same-named joints
=========== ===================== ======================= =====================

OpenPose's "neck" sits between the shoulders, which is where Human3.6M's
thorax is; Human3.6M's "neck/nose" joint is near the nose, and its "head" is
the top of the head, which no 2D detector gives: the eye midpoint is the
nearest point all three layouts have, so a lifter trained on H36M sees a
systematic few-centimetre offset there (documented, not hidden).

Confidence of a derived joint is the *minimum* of its sources' confidences
(a mean of a good and a missing point is not a good point). A joint is
*missing* when any source is missing: NaN coordinates or confidence at or
below ``min_conf``. Missing joints get coordinates 0, confidence 0 and
``valid = False``; callers decide whether to drop the frame or let the
lifter see zero confidence (it is trained with dropped joints).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdt_service.skeleton.layouts import BODY25, COCO17, COCO18, H36M17, H36M32_TO_17, LAYOUTS, Layout


@dataclass(frozen=True)
class Converted:
    """Result of a layout conversion.

    Attributes:
        points: ``(..., 17, D)`` coordinates in the source units (pixels or metres).
        confidence: ``(..., 17)`` in [0, 1].
        valid: ``(..., 17)`` bool, False where the joint could not be produced.
    """

    points: np.ndarray
    confidence: np.ndarray
    valid: np.ndarray


def _sources(layout: Layout, spec: dict[str, tuple[str, ...]]) -> list[tuple[int, ...]]:
    out = []
    for name in H36M17.joints:
        out.append(tuple(layout.index(s) for s in spec.get(name, (name,))))
    return out


_COCO_LIKE = {
    "pelvis": ("l_hip", "r_hip"),
    "thorax": ("l_shoulder", "r_shoulder"),
    "spine": ("l_hip", "r_hip", "l_shoulder", "r_shoulder"),
    "neck": ("nose",),
    "head": ("l_eye", "r_eye"),
}
_OPENPOSE_BODY25 = {
    "pelvis": ("mid_hip",),
    "thorax": ("neck",),
    "spine": ("mid_hip", "neck"),
    "neck": ("nose",),
    "head": ("l_eye", "r_eye"),
}
# COCO-18 has no mid-hip: spine = mid(mid(l_hip, r_hip), neck), written with
# weights so the pelvis half and the neck half count equally.
_OPENPOSE_COCO18 = {
    "pelvis": ("l_hip", "r_hip"),
    "thorax": ("neck",),
    "spine": ("l_hip", "r_hip", "neck", "neck"),
    "neck": ("nose",),
    "head": ("l_eye", "r_eye"),
}

SOURCES: dict[str, list[tuple[int, ...]]] = {
    "coco17": _sources(COCO17, _COCO_LIKE),
    "body25": _sources(BODY25, _OPENPOSE_BODY25),
    "coco18": _sources(COCO18, _OPENPOSE_COCO18),
    "h36m": [(i,) for i in range(17)],
    "h36m32": [(i,) for i in H36M32_TO_17],
}
"""For each source layout, the source indices averaged into each H36M-17 joint."""


def to_h36m(
    points: np.ndarray,
    layout: str,
    confidence: np.ndarray | None = None,
    min_conf: float = 0.0,
) -> Converted:
    """Convert keypoints of ``layout`` to H36M-17.

    Args:
        points: ``(..., J, D)`` with J the source layout's joint count; D = 2 or
            3 coordinates, or D+1 with a trailing confidence channel when
            ``confidence`` is None and the layout is 2D (pass D=3 arrays of 3D
            points with ``confidence`` given to keep them as coordinates).
        layout: source layout name (``coco17``, ``body25``, ``coco18``, ``h36m``, ``h36m32``).
        confidence: ``(..., J)`` optional per-joint confidence; default 1 where finite.
        min_conf: confidences at or below this mark the source joint missing.

    Returns:
        :class:`Converted` with ``(..., 17, D)`` points.
    """
    if layout not in SOURCES:
        raise KeyError(f"cannot convert layout {layout!r} to h36m; known: {sorted(SOURCES)}")
    src = SOURCES[layout]
    pts = np.asarray(points, dtype=np.float64)
    n_src = LAYOUTS[layout].num_joints
    if pts.ndim < 2 or pts.shape[-2] != n_src:
        raise ValueError(f"{layout}: expected (..., {n_src}, D) keypoints, got shape {pts.shape}")
    if confidence is None and pts.shape[-1] == 3 and layout in ("coco17", "body25", "coco18"):
        confidence = pts[..., 2]
        pts = pts[..., :2]
    if confidence is None:
        conf = np.ones(pts.shape[:-1])
    else:
        conf = np.asarray(confidence, dtype=np.float64)
        if conf.shape != pts.shape[:-1]:
            raise ValueError(f"{layout}: confidence shape {conf.shape} does not match points {pts.shape[:-1]}")
    missing = ~np.isfinite(pts).all(axis=-1) | ~np.isfinite(conf) | (conf <= min_conf)
    conf = np.where(missing, 0.0, conf)
    pts = np.where(missing[..., None], 0.0, pts)

    out_p = np.empty(pts.shape[:-2] + (17, pts.shape[-1]))
    out_c = np.empty(pts.shape[:-2] + (17,))
    out_v = np.empty(pts.shape[:-2] + (17,), dtype=bool)
    for j, idx in enumerate(src):
        idx_l = list(idx)
        out_p[..., j, :] = pts[..., idx_l, :].mean(axis=-2)
        out_c[..., j] = conf[..., idx_l].min(axis=-1)
        out_v[..., j] = ~missing[..., idx_l].any(axis=-1)
    out_p[~out_v] = 0.0
    out_c[~out_v] = 0.0
    return Converted(points=out_p, confidence=out_c, valid=out_v)


def h36m32_to_17(positions: np.ndarray) -> np.ndarray:
    """``(..., 32, 3)`` raw Human3.6M joints -> ``(..., 17, 3)``; 17-joint input passes through."""
    arr = np.asarray(positions)
    if arr.shape[-2] == 17:
        return arr
    if arr.shape[-2] != 32:
        raise ValueError(f"expected 17 or 32 joints, got shape {arr.shape}")
    return arr[..., list(H36M32_TO_17), :]


def h36m17_to_32(positions: np.ndarray) -> np.ndarray:
    """``(..., 17, 3)`` -> ``(..., 32, 3)`` with each static joint a copy of its nearest kept joint.

    This is how the real-capture files in this project are written (toes copy
    ankles, hand sites copy wrists), so files we write read like theirs.
    """
    arr = np.asarray(positions)
    if arr.shape[-2] != 17:
        raise ValueError(f"expected 17 joints, got shape {arr.shape}")
    out = np.empty(arr.shape[:-2] + (32, arr.shape[-1]), dtype=arr.dtype)
    out[..., list(H36M32_TO_17), :] = arr
    copy_from = {4: 3, 5: 3, 9: 8, 10: 8, 11: 0, 16: 13, 20: 19, 21: 19, 22: 19, 23: 19,
                 24: 13, 28: 27, 29: 27, 30: 27, 31: 27}
    for dst, src in copy_from.items():
        out[..., dst, :] = out[..., src, :]
    return out


__all__ = ["SOURCES", "Converted", "h36m17_to_32", "h36m32_to_17", "to_h36m"]
