"""Timestamped colour frames from a video file or a camera (OpenCV).

A video file is paced like a camera: frame ``i`` is due ``i / fps`` seconds
after the first (``fps`` from the file, or given), and carries that instant as
its ``t_ns`` (wall clock at the start plus ``i / fps``), so timestamps grow
strictly even when detection falls behind. A camera frame carries the wall
clock at its grab, nudged forward by 1 ns if the clock did not move.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

DEFAULT_FPS = 30.0
"""The pace of a video file that does not say its frame rate."""


class FrameSourceError(RuntimeError):
    """A video or camera cannot be opened or read; the message names it."""


@dataclass(frozen=True)
class Frame:
    """One colour image: ``image`` ``(H, W, 3)`` uint8 BGR, ``index`` from 0, ``t_ns`` wall-clock nanoseconds."""

    image: np.ndarray
    index: int
    t_ns: int


def open_capture(video: Path | None = None, camera: int | None = None) -> cv2.VideoCapture:
    """An opened ``cv2.VideoCapture`` of ``video`` (a file) or ``camera`` (a device index); exactly one is given."""
    if (video is None) == (camera is None):
        raise ValueError("give exactly one of video and camera")
    if video is not None:
        if not Path(video).is_file():
            raise FrameSourceError(f"{video}: no such video file")
        cap = cv2.VideoCapture(str(video))
        what = str(video)
    else:
        cap = cv2.VideoCapture(int(camera))
        what = f"camera {camera}"
    if not cap.isOpened():
        cap.release()
        raise FrameSourceError(f"{what}: cannot open it as a video")
    return cap


def frames(
    cap: cv2.VideoCapture,
    *,
    live: bool,
    fps: float | None = None,
    max_frames: int | None = None,
    stop: threading.Event | None = None,
    what: str = "video",
) -> Iterator[Frame]:
    """Frames of an opened capture until it ends, ``max_frames`` were read, or ``stop`` is set.

    Args:
        cap: from :func:`open_capture`.
        live: a camera (timestamps at grab, no pacing) rather than a file (paced at ``fps``).
        fps: a file's pace (default: its own frame rate, else :data:`DEFAULT_FPS`); 0 = as fast as possible.
        max_frames: stop after this many frames.
        stop: set to end early.
        what: the source's name, for errors.

    Raises:
        FrameSourceError: if not even the first frame can be read.
    """
    if fps is None and not live:
        own = cap.get(cv2.CAP_PROP_FPS)
        fps = own if own and np.isfinite(own) and 0 < own < 1000 else DEFAULT_FPS
    t0_ns, t0 = time.time_ns(), time.monotonic()
    last_ns = 0
    index = 0
    while (max_frames is None or index < max_frames) and not (stop is not None and stop.is_set()):
        if not live and fps:
            wait = t0 + index / fps - time.monotonic()
            if wait > 0 and (stop.wait(wait) if stop is not None else time.sleep(wait)):
                return
        ok, image = cap.read()
        if not ok or image is None:
            if index == 0:
                raise FrameSourceError(f"{what}: no frame could be read")
            return
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        # a camera: the grab's wall clock; a paced file: the instant it was due
        t_ns = max(time.time_ns(), last_ns + 1) if live or not fps else t0_ns + round(index * 1e9 / fps)
        last_ns = t_ns
        yield Frame(image=image, index=index, t_ns=t_ns)
        index += 1
