"""``hdt-detect --video FILE | --camera N``: MediaPipe Pose -> ``hdt/<cell>/human/<track>/keypoints2d``.

Runs in ``.venv-detector`` (``make detector``), as its own process beside the
services. Each frame with a person becomes one
:class:`~hdt_service.twin.schema.Keypoints2D` (H36M-17 pixels, MediaPipe's
visibility as confidence, ``frame = camera:<id>``, the frame's ``t_ns``), the
message ``hdt serve perception --source bus`` lifts; frames without a person
publish nothing. ``--camera-id`` must name the camera in the perception
service's cameras file. A video file is paced at its frame rate (``--fps``
overrides, 0 = as fast as possible) and the process ends cleanly at its end;
a camera runs until SIGINT / SIGTERM. Zenoh settings are the services' own
(``HDT_CELL``, ``HDT_ZENOH_*``, ``--connect`` / ``--listen``).
"""

from __future__ import annotations

import argparse
import re
import sys
import threading
import time
from pathlib import Path
from typing import NoReturn

import numpy as np

from hdt_service.config import Settings
from hdt_service.lifecycle import install_stop_signals
from hdt_service.logs import setup_logging
from hdt_service.perception.detector.frames import FrameSourceError, frames, open_capture
from hdt_service.twin import schema as s
from hdt_service.twin.keys import KeySpaceError, check_chunk

SERVICE = "detector"
ENDPOINT = re.compile(r"[a-z][a-z0-9+-]*/\S+")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, like every hdt command
        sys.stderr.write(f"error: {message} (see hdt-detect --help)\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hdt-detect", description=__doc__.split("\n\n")[0].strip("`"))
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", type=Path, metavar="FILE", help="a video file (ends at its end)")
    src.add_argument("--camera", type=int, metavar="N", help="a camera device index (e.g. 0 for /dev/video0)")
    p.add_argument("--camera-id", default="cam0", metavar="ID",
                   help="the camera's id in the perception service's cameras file (default cam0)")
    p.add_argument("--track", default="0", metavar="ID", help="track id of the person (default 0)")
    p.add_argument("--fps", type=float, default=None, metavar="F",
                   help="pace of a video file (default: its own frame rate; 0 = as fast as possible)")
    p.add_argument("--max-frames", type=int, default=None, metavar="N", help="stop after N frames")
    p.add_argument("--min-detection", type=float, default=0.5, metavar="P", help="MediaPipe detection threshold")
    p.add_argument("--min-tracking", type=float, default=0.5, metavar="P", help="MediaPipe tracking threshold")
    p.add_argument("--wait", type=float, default=5.0, metavar="S",
                   help="wait up to S seconds for a subscriber of the keypoints key before the first frame "
                        "(a video's first frames would otherwise go to nobody; default 5)")  # fmt: skip
    p.add_argument("--connect", metavar="ENDPOINTS", help="comma-separated Zenoh endpoints to connect to")
    p.add_argument("--listen", metavar="ENDPOINTS", help="comma-separated Zenoh endpoints to listen on")
    return p


def _check(args: argparse.Namespace, parser: argparse.ArgumentParser) -> dict[str, str]:
    try:
        check_chunk(args.camera_id, "--camera-id")
        check_chunk(args.track, "--track")
    except KeySpaceError as e:
        parser.error(str(e))
    if args.fps is not None and not (np.isfinite(args.fps) and args.fps >= 0):
        parser.error(f"--fps must be >= 0, got {args.fps}")
    if args.max_frames is not None and args.max_frames < 1:
        parser.error(f"--max-frames must be >= 1, got {args.max_frames}")
    for flag in ("min_detection", "min_tracking"):
        if not 0.0 <= getattr(args, flag) <= 1.0:
            parser.error(f"--{flag.replace('_', '-')} must be in [0, 1], got {getattr(args, flag)}")
    if not (np.isfinite(args.wait) and args.wait >= 0):
        parser.error(f"--wait must be >= 0, got {args.wait}")
    fields = {}
    for flag, field in (("connect", "zenoh_connect"), ("listen", "zenoh_listen")):
        value = getattr(args, flag)
        if value is None:
            continue
        bad = [e for e in (e.strip() for e in value.split(",")) if e and not ENDPOINT.fullmatch(e)]
        if bad:
            parser.error(f"--{flag}: {bad[0]!r} is not a Zenoh endpoint (<protocol>/<address>, "
                         "e.g. tcp/127.0.0.1:7447)")  # fmt: skip
        fields[field] = value
    return fields


def keypoints_message(kp: np.ndarray, *, t_ns: int, seq: int, track: str, camera: str, res_w: int,
                      res_h: int) -> s.Keypoints2D:  # fmt: skip
    """The bus message of one detection ``kp`` ``(17, 3)`` pixels + confidence."""
    return s.Keypoints2D(
        t_ns=t_ns, seq=seq, frame=f"camera:{camera}", track=track, camera=camera,
        keypoints=tuple((float(u), float(v)) for u, v in kp[:, :2]),
        confidence=tuple(float(c) for c in np.clip(kp[:, 2], 0.0, 1.0)),
        res_w=res_w, res_h=res_h,
    )  # fmt: skip


def run(args: argparse.Namespace, settings: Settings, stop: threading.Event) -> dict[str, float]:
    """Detect and publish until the source ends or ``stop`` is set; return the counts (and detection p50 ms)."""
    from hdt_service.perception.detector.pose import MediaPipePose
    from hdt_service.twin.bus import Bus

    log = setup_logging(SERVICE)
    cap = open_capture(video=args.video, camera=args.camera)
    what = str(args.video) if args.video is not None else f"camera {args.camera}"
    counts = {"frames": 0, "detected": 0, "published": 0}
    times: list[float] = []
    try:
        with MediaPipePose(args.min_detection, args.min_tracking) as pose, Bus(settings, service=SERVICE) as bus:
            bus.declare_alive(SERVICE)
            pub = bus.publisher(bus.keys.keypoints2d(args.track), express=True)
            log.info("%s -> %s (camera id %s)", what, pub.key, args.camera_id)
            if args.wait > 0 and not pub.wait_matched(args.wait):
                log.warning("no subscriber of %s after %.1f s: publishing anyway", pub.key, args.wait)
            for frame in frames(cap, live=args.camera is not None, fps=args.fps, max_frames=args.max_frames,
                                stop=stop, what=what):  # fmt: skip
                counts["frames"] += 1
                t = time.perf_counter()
                kp = pose.detect(frame.image)
                times.append(time.perf_counter() - t)
                if kp is None:
                    continue
                counts["detected"] += 1
                h, w = frame.image.shape[:2]
                pub.put(keypoints_message(kp, t_ns=frame.t_ns, seq=counts["published"], track=args.track,
                                          camera=args.camera_id, res_w=w, res_h=h))  # fmt: skip
                counts["published"] += 1
    finally:
        cap.release()
    p50 = float(np.median(times) * 1e3) if times else float("nan")
    log.info("%s: %d frames, %d with a person, %d published; detection p50 %.1f ms",
             what, counts["frames"], counts["detected"], counts["published"], p50)  # fmt: skip
    return {**counts, "detect_p50_ms": p50}


def main(argv: list[str] | None = None) -> int:
    """The ``hdt-detect`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    fields = _check(args, parser)
    from hdt_service.perception.detector.pose import DetectorUnavailableError

    try:
        settings = Settings(**fields)
    except ValueError as e:
        sys.stderr.write(f"error: settings: {str(e).splitlines()[0]}\n")
        return 2
    log = setup_logging(SERVICE)
    log.info("effective config:\n%s\n  detector = %r", settings.describe(),
             {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()})  # fmt: skip
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        run(args, settings, stop)
    except (FrameSourceError, DetectorUnavailableError) as e:
        sys.stderr.write(f"error: {e}\n")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
