"""MediaPipe Pose's 33 landmarks -> H36M-17 pixels with confidence.

MediaPipe's left/right are the person's, as COCO's are. Its 17 landmarks that
COCO-17 also has are picked out first, and the COCO-17 -> H36M-17 conversion
of :mod:`hdt_service.skeleton.convert` does the rest, so a MediaPipe stream
derives its joints exactly as the COCO and OpenPose sources do (the lifter sees
one convention):

=========== ==========================================
H36M-17     from MediaPipe (landmark index)
=========== ==========================================
pelvis      mid(left_hip 23, right_hip 24)
thorax      mid(left_shoulder 11, right_shoulder 12)
spine       mid(pelvis, thorax)
neck/nose   nose 0
head        mid(left_eye 2, right_eye 5)
limbs       shoulders 11/12, elbows 13/14, wrists 15/16, hips 23/24, knees 25/26, ankles 27/28
=========== ==========================================

Confidence is MediaPipe's per-landmark ``visibility`` (the likelihood that the
landmark is visible, in [0, 1]); a derived joint takes the minimum of its
sources'. A landmark outside the image (MediaPipe extrapolates occluded and
out-of-frame joints) or with a non-finite value is *missing*: pixels (0, 0),
confidence 0, the convention of every hdt 2D source.
"""

from __future__ import annotations

import numpy as np

from hdt_service.skeleton.convert import to_h36m

MEDIAPIPE33 = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye", "right_eye_outer",
    "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder", "right_shoulder", "left_elbow",
    "right_elbow", "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index",
    "left_thumb", "right_thumb", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_heel", "right_heel", "left_foot_index", "right_foot_index",
)  # fmt: skip
"""MediaPipe Pose landmark names in index order."""

MEDIAPIPE_TO_COCO17 = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)
"""For each COCO-17 joint (nose, l_eye, r_eye, l_ear, r_ear, l_shoulder, ...), its MediaPipe landmark index."""


def landmarks_to_h36m(
    landmarks: np.ndarray,
    res_w: int,
    res_h: int,
    normalized: bool = True,
) -> np.ndarray:
    """``(33, >=2)`` MediaPipe landmarks + ``(33,)`` visibility -> ``(17, 3)`` H36M-17 pixels + confidence.

    Args:
        landmarks: ``(33, 3)`` rows ``(x, y, visibility)``; ``x, y`` are MediaPipe's image-normalised
            coordinates in [0, 1] (``normalized=True``) or pixels. Extra columns between y and
            visibility (MediaPipe's ``z``) are allowed: the last column is the visibility.
        res_w, res_h: image size in pixels.
        normalized: whether ``x, y`` are fractions of the image size.

    Returns:
        ``(17, 3)``: ``(u, v)`` pixels and confidence in [0, 1]; a missing joint is ``(0, 0, 0)``.
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[0] != 33 or lm.shape[1] < 3:
        raise ValueError(f"landmarks must be (33, 3) x, y, visibility (or (33, 4) with z), got shape {lm.shape}")
    if res_w <= 0 or res_h <= 0:
        raise ValueError(f"image size must be positive, got {res_w}x{res_h}")
    xy = lm[:, :2] * (np.array([res_w, res_h], dtype=np.float64) if normalized else 1.0)
    vis = np.clip(lm[:, -1], 0.0, 1.0)
    inside = (
        np.isfinite(xy).all(axis=1)
        & np.isfinite(lm[:, -1])
        & (xy[:, 0] >= 0) & (xy[:, 0] <= res_w - 1)
        & (xy[:, 1] >= 0) & (xy[:, 1] <= res_h - 1)
    )  # fmt: skip
    vis = np.where(inside, vis, 0.0)
    xy = np.where(inside[:, None], xy, np.nan)
    idx = list(MEDIAPIPE_TO_COCO17)
    conv = to_h36m(xy[idx], "coco17", confidence=vis[idx], min_conf=0.0)
    return np.concatenate([conv.points, conv.confidence[:, None]], axis=1)
