"""MediaPipe Pose (the legacy ``solutions`` API of mediapipe 0.10.21) on BGR frames -> H36M-17 keypoints.

Only ``model_complexity=1`` works offline: it is the one pose model the wheel
ships (``pose_landmark_full``); 0 and 2 would download theirs at run time,
which hdt never does. One person per image (MediaPipe Pose's limit): the
detector publishes one track.
"""

from __future__ import annotations

import numpy as np

from hdt_service.perception.detector.mapping import landmarks_to_h36m

MODEL_COMPLEXITY = 1
"""The pose model shipped inside the mediapipe 0.10.21 wheel (``pose_landmark_full``)."""


class DetectorUnavailableError(RuntimeError):
    """mediapipe is not importable here: the detector runs in ``.venv-detector`` (``make detector``)."""


class MediaPipePose:
    """MediaPipe Pose in video mode (landmarks tracked from frame to frame). Use as a context manager.

    Args:
        min_detection_confidence: MediaPipe's person-detection threshold.
        min_tracking_confidence: below this, MediaPipe re-detects instead of tracking.
    """

    def __init__(self, min_detection_confidence: float = 0.5, min_tracking_confidence: float = 0.5) -> None:
        try:
            import mediapipe as mp
        except ImportError as e:
            raise DetectorUnavailableError(
                f"mediapipe is not installed in this environment ({e}); build the detector's own environment "
                "with `make detector` and run .venv-detector/bin/hdt-detect"
            ) from None
        self._pose = mp.solutions.pose.Pose(
            static_image_mode=False,
            model_complexity=MODEL_COMPLEXITY,
            smooth_landmarks=True,
            enable_segmentation=False,
            min_detection_confidence=min_detection_confidence,
            min_tracking_confidence=min_tracking_confidence,
        )

    def detect(self, image_bgr: np.ndarray) -> np.ndarray | None:
        """``(17, 3)`` pixels + confidence of the person in ``image_bgr`` ``(H, W, 3)`` uint8, or None if none."""
        import cv2

        h, w = image_bgr.shape[:2]
        rgb = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2RGB)
        rgb.flags.writeable = False  # MediaPipe then reads it without a copy
        result = self._pose.process(rgb)
        if result.pose_landmarks is None:
            return None
        lm = np.array([(p.x, p.y, p.visibility) for p in result.pose_landmarks.landmark], dtype=np.float64)
        return landmarks_to_h36m(lm, w, h, normalized=True)

    def close(self) -> None:
        self._pose.close()

    def __enter__(self) -> MediaPipePose:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
