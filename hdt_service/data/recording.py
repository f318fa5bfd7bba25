"""Bus recordings -> Human3.6M-format 3D files (``hdt data from-recording``).

A recording (JSON lines, :mod:`hdt_service.twin.recording`, as ``clients/record.py`` writes it)
holds every message of the cell. Its ``hdt.skeleton/1`` messages in the ``world`` frame are the
workers' 3D skeletons; they become ``positions_3d[subject][action]`` of the VideoPose3D
convention (metres, world, z up; written with 32 joints):

* one **subject per track** (``track-<id>``; ``track-<id>-<source>`` when one track carries
  skeletons of several sources, e.g. lifted and replayed, which are never mixed);
* one **action per continuous interval** of that track (``Recording 00``, ``Recording 01``, ...):
  a gap of more than ``max_gap_s`` between two skeletons ends an interval;
* frames **resampled to 50 Hz** (the format's rate, what the simulator replays) on each skeleton's
  own ``t_ns`` (when it was measured, not when it was received), linearly between skeletons.

Only the interval ``[start_ns, end_ns]`` of skeleton times is read when given. Messages that are
not skeletons, malformed payloads and skeletons in another frame are counted, never an error.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hdt_service.data.h36m import Positions3D
from hdt_service.twin import schema as s
from hdt_service.twin.recording import RecordLine, read_recording

FPS = 50.0
"""Frame rate of the written clips, Hz (the Human3.6M format's)."""
MAX_GAP_S = 0.5
"""A longer gap between two skeletons of a track ends a continuous interval, seconds."""
MIN_SECONDS = 1.0
"""Intervals shorter than this are left out (a worker glimpsed, not a motion), seconds."""
NS = 1_000_000_000


class RecordingConversionError(ValueError):
    """A recording that yields no clip (or a bad option): the message says why."""


@dataclass(frozen=True)
class ClipInfo:
    """One written clip: where it came from and when.

    Attributes:
        subject, action: its name in the file.
        track, source: the skeleton stream it came from.
        t_start_ns, t_end_ns: the first and last skeleton's ``t_ns``.
        skeletons: skeleton messages in it; frames: frames written (at :data:`FPS`).
    """

    subject: str
    action: str
    track: str
    source: str
    t_start_ns: int
    t_end_ns: int
    skeletons: int
    frames: int


@dataclass
class Conversion:
    """What :func:`convert` made: the clips and the count of what it left out, by reason."""

    positions: Positions3D
    clips: list[ClipInfo]
    skipped: dict[str, int] = field(default_factory=dict)


def resample(t_ns: np.ndarray, joints: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Skeletons ``joints (N, 17, 3)`` at increasing times ``t_ns (N,)`` -> ``(T, 17, 3)`` at ``fps``, linearly.

    Frame ``k`` is at ``t_ns[0] + k / fps``; the last frame is the last one at or before ``t_ns[-1]``.
    """
    t = (t_ns - t_ns[0]) / NS
    grid = np.arange(int(np.floor(t[-1] * fps + 1e-9)) + 1) / fps
    i = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, max(len(t) - 2, 0))
    if len(t) == 1:
        return joints[:1].astype(np.float32)
    span = np.maximum(t[i + 1] - t[i], 1e-12)
    w = np.clip((grid - t[i]) / span, 0.0, 1.0)[:, None, None]
    return ((1 - w) * joints[i] + w * joints[i + 1]).astype(np.float32)


def _streams(lines: Iterable[RecordLine], start_ns: int | None, end_ns: int | None,
             skipped: dict[str, int]) -> dict[tuple[str, str], dict[int, np.ndarray]]:  # fmt: skip
    """World skeletons per (track, source), keyed by ``t_ns`` (a repeated time keeps the last)."""
    out: dict[tuple[str, str], dict[int, np.ndarray]] = {}

    def skip(reason: str) -> None:
        skipped[reason] = skipped.get(reason, 0) + 1

    for line in lines:
        if not line.key.endswith("/skeleton"):
            skip("other messages")
            continue
        try:
            msg = s.decode(line.payload_bytes(), s.Skeleton)
        except s.MessageError:
            skip("malformed skeletons")
            continue
        if msg.frame != "world":
            skip(f"skeletons in frame {msg.frame!r}")
            continue
        if (start_ns is not None and msg.t_ns < start_ns) or (end_ns is not None and msg.t_ns > end_ns):
            skip("skeletons outside the interval")
            continue
        out.setdefault((msg.track, msg.source), {})[msg.t_ns] = msg.joints_array()
    return out


def convert(lines: Iterable[RecordLine], *, start_ns: int | None = None, end_ns: int | None = None,
            max_gap_s: float = MAX_GAP_S, min_seconds: float = MIN_SECONDS, fps: float = FPS) -> Conversion:
    """The clips of a recording's lines (see the module docstring)."""
    if not max_gap_s > 0 or min_seconds < 0 or not fps > 0:
        raise RecordingConversionError(f"max_gap_s and fps must be > 0 and min_seconds >= 0, got {max_gap_s}, "
                                       f"{fps}, {min_seconds}")
    if start_ns is not None and end_ns is not None and end_ns <= start_ns:
        raise RecordingConversionError(f"the interval ends ({end_ns}) before it starts ({start_ns})")
    skipped: dict[str, int] = {}
    streams = _streams(lines, start_ns, end_ns, skipped)
    tracks: dict[str, int] = {}
    for track, _source in streams:
        tracks[track] = tracks.get(track, 0) + 1
    positions: Positions3D = {}
    clips: list[ClipInfo] = []
    for (track, source), by_time in sorted(streams.items()):
        subject = f"track-{track}" if tracks[track] == 1 else f"track-{track}-{source}"
        t_ns = np.array(sorted(by_time), dtype=np.int64)
        joints = np.stack([by_time[t] for t in t_ns])
        cuts = np.flatnonzero(np.diff(t_ns) > max_gap_s * NS) + 1
        for lo, hi in zip([0, *cuts], [*cuts, len(t_ns)], strict=True):
            if (t_ns[hi - 1] - t_ns[lo]) / NS < max(min_seconds, 1.0 / fps) or hi - lo < 2:
                skipped["intervals shorter than min_seconds"] = skipped.get("intervals shorter than min_seconds", 0) + 1
                continue
            action = f"Recording {len(positions.get(subject, {})):02d}"
            clip = resample(t_ns[lo:hi], joints[lo:hi], fps)
            positions.setdefault(subject, {})[action] = clip
            clips.append(ClipInfo(subject, action, track, source, int(t_ns[lo]), int(t_ns[hi - 1]), hi - lo,
                                  len(clip)))
    return Conversion(positions, clips, skipped)


def convert_file(path: str | Path, **kw) -> Conversion:
    """:func:`convert` on a recording file; :class:`RecordingConversionError` when it yields no clip.

    A malformed recording is the recording reader's :class:`~hdt_service.twin.recording.RecordingError`.
    """
    conv = convert(read_recording(path), **kw)
    if not conv.clips:
        left = ", ".join(f"{n} {why}" for why, n in sorted(conv.skipped.items())) or "nothing"
        raise RecordingConversionError(f"{path}: no world skeleton interval of at least "
                                       f"{kw.get('min_seconds', MIN_SECONDS)} s in it (left out: {left})")
    return conv
