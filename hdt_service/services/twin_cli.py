"""Commands of the live twin: ``hdt serve twin`` and ``hdt replay`` (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Annotated

import typer

from hdt_service.services.cli_options import Connect, Listen, endpoint_fields


def serve_twin(
    status_interval: Annotated[
        float | None, typer.Option(help="seconds between status log lines (default 10, or HDT_TWIN__STATUS_INTERVAL_S)")
    ] = None,
    listen: Listen = None,
    connect: Connect = None,
) -> None:
    """Run the live twin: subscribe to hdt/<cell>/**, answer hdt/<cell>/twin snapshots, declare liveliness.

    Configured by HDT_CELL, HDT_ZENOH_MODE, HDT_ZENOH_LISTEN (default tcp/127.0.0.1:7447; or --listen),
    HDT_ZENOH_CONNECT (or --connect), HDT_SKELETON_STALE_S, HDT_STALE_S, HDT_STALE_LIMITS, HDT_TWIN_HISTORY.
    """
    from hdt_service.config import validation_message
    from hdt_service.services import twin

    try:
        settings = twin.TwinSettings(**endpoint_fields(listen, connect))
        if status_interval is not None:  # over the section's other fields from the env / TOML, validated
            section = {**settings.twin.model_dump(), "status_interval_s": status_interval}
            settings = settings.model_copy(update={"twin": twin.TwinConfig.model_validate(section)})
    except ValueError as e:  # pydantic's ValidationError included
        raise typer.BadParameter(validation_message(e)) from None
    try:
        twin.run(settings)
    except Exception as e:  # zenoh.ZError: e.g. the listen port is taken
        raise typer.TyperException(f"hdt serve twin: {type(e).__name__}: {e}") from None


def replay(
    source: Annotated[str, typer.Argument(help="h36m:FILE (a Human3.6M-format 3D npz) or rec:FILE (a recording)")],
    subject: Annotated[str | None, typer.Option(help="h36m: subject, e.g. S9")] = None,
    action: Annotated[str | None, typer.Option(help="h36m: action, e.g. 'Walking 1'")] = None,
    camera: Annotated[
        int | None, typer.Option(help="h36m: index of the source camera; also publishes its 2D keypoints")
    ] = None,
    keypoints_only: Annotated[
        bool, typer.Option("--keypoints-only", help="h36m: with --camera, publish only the 2D keypoints (no "
                           "ground-truth skeleton), for `hdt serve perception` to lift")
    ] = False,
    cameras_file: Annotated[
        Path | None, typer.Option(help="h36m: cameras JSON that --camera indexes (default: built-in Human3.6M); "
                                  "give perception the same file")
    ] = None,
    rate: Annotated[float, typer.Option(help="h36m: frame rate of the clip, Hz")] = 50.0,
    loop: Annotated[bool, typer.Option("--loop", help="start again at the end, until Ctrl-C")] = False,
    track: Annotated[str, typer.Option(help="h36m: track id of the published skeleton")] = "0",
    offset: Annotated[str, typer.Option(help="h36m: x,y,z metres added to every joint (place the clip)")] = "0,0,0",
    raw: Annotated[bool, typer.Option("--raw", help="rec: publish payloads as recorded, without re-stamping")] = False,
    speed: Annotated[float, typer.Option(help="rec: playback speed factor")] = 1.0,
    wait: Annotated[float, typer.Option(help="seconds to wait for a subscriber before starting")] = 5.0,
) -> None:
    """Publish a Human3.6M-format clip (skeleton messages, world frame) or a bus recording, paced by its timestamps.

    A replayed clip is ground truth: its skeletons say source "replay", never "perception". With
    --camera N --keypoints-only only the camera's 2D keypoints go out, and `hdt serve perception`
    lifts them: the live loop from the command line.
    """
    import threading

    from hdt_service.config import Settings
    from hdt_service.lifecycle import install_stop_signals
    from hdt_service.logs import setup_logging
    from hdt_service.services import replay as rp
    from hdt_service.twin.bus import Bus
    from hdt_service.twin.recording import RecordingError

    log = setup_logging("replay")
    try:
        src = rp.parse_source(source)
        try:
            xyz = tuple(float(v) for v in offset.split(","))
        except ValueError:
            xyz = ()
        if len(xyz) != 3 or not all(map(math.isfinite, xyz)):
            raise rp.ReplayError(f"--offset must be x,y,z metres, got {offset!r}")
        if src.kind == "h36m" and (subject is None or action is None):
            raise rp.ReplayError("h36m sources need --subject and --action")
        if keypoints_only and (src.kind != "h36m" or camera is None):
            raise rp.ReplayError("--keypoints-only needs an h36m: source and --camera N")
        settings = Settings()
    except (ValueError, rp.ReplayError) as e:
        raise typer.BadParameter(str(e)) from None
    log.info("effective config:\n%s", settings.describe())
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        with Bus(settings, service="replay") as bus:
            bus.declare_alive("replay")
            if src.kind == "h36m":
                key = bus.keys.keypoints2d(track) if keypoints_only else bus.keys.skeleton(track)
                if wait > 0 and not bus.publisher(key).wait_matched(wait):
                    log.warning("no subscriber on %s after %.1f s; publishing anyway", key, wait)
                n = rp.replay_h36m(bus, src.path, subject, action, camera=camera, rate=rate, loop=loop, track=track,
                                   offset=xyz, keypoints_only=keypoints_only, cameras_file=cameras_file,
                                   stop=stop)  # fmt: skip
            else:
                if wait > 0:
                    if not bus.wait_connected(wait):
                        log.warning("no Zenoh peer or router after %.1f s; publishing anyway", wait)
                    time.sleep(0.5)  # connected: give the subscribers' declarations a moment to arrive
                n = rp.replay_recording(bus, src.path, loop=loop, raw=raw, speed=speed, stop=stop)
    except (rp.ReplayError, RecordingError, ValueError) as e:  # CameraFileError is a ValueError
        raise typer.BadParameter(str(e)) from None
    log.info("replay done: %d %s", n, "frames" if src.kind == "h36m" else "messages")
    typer.echo(f"published {n} {'frames' if src.kind == 'h36m' else 'messages'}")
