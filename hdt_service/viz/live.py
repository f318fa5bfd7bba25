"""``hdt viz``: subscribe to the twin's streams and log them to Rerun (a file, a loopback web viewer, or both).

``--save run.rrd`` streams the recording to a file; ``--serve`` starts the
Rerun web viewer bound to 127.0.0.1 (the ``rerun`` binary shipped with
rerun-sdk: ``rerun --serve-web --bind 127.0.0.1``) and streams to it over gRPC.
Messages are validated by the bus like everywhere else; the Rerun calls run on
the subscription's worker thread, never on Zenoh's. The Rerun CLI keeps an
analytics config under ``$XDG_CONFIG_HOME/rerun``; ``rerun analytics disable``
turns it off.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import rerun as rr

from hdt_service.config import Settings
from hdt_service.twin.bus import Bus, Delivery
from hdt_service.viz.rerun_log import TwinLogger

log = logging.getLogger("hdt.viz")


@dataclass(frozen=True)
class VizOptions:
    """What ``hdt viz`` does: ``save`` an .rrd file and/or ``serve`` the web viewer on loopback ports."""

    save: Path | None = None
    serve: bool = False
    web_port: int = 9090
    grpc_port: int = 9877
    mesh_dir: Path | None = None
    duration_s: float = 0.0  # 0: until SIGINT / SIGTERM
    bind: str = "127.0.0.1"  # 0.0.0.0 only inside a container whose ports are published


def rerun_binary() -> str:
    """The native ``rerun`` executable shipped in rerun-sdk's ``rerun_cli`` package, else ``rerun`` on PATH.

    The native one, not the ``bin/rerun`` Python wrapper: terminating the wrapper would leave the viewer running.
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        native = Path(spec.origin).with_name("rerun")
        if native.exists():
            return str(native)
    found = shutil.which("rerun")
    if not found:
        raise FileNotFoundError("the rerun executable (from rerun-sdk) is not installed")
    return found


def start_web_viewer(web_port: int, grpc_port: int, bind: str = "127.0.0.1") -> tuple[subprocess.Popen, str, str]:
    """Start ``rerun --serve-web`` on ``bind`` in its own process group; return (process, gRPC URL, browser URL)."""
    proc = subprocess.Popen(
        [rerun_binary(), "--serve-web", "--bind", bind, "--web-viewer-port", str(web_port),
         "--port", str(grpc_port)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    grpc_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    return proc, grpc_url, f"http://127.0.0.1:{web_port}/?url={quote(grpc_url, safe='')}"


def stop_web_viewer(proc: subprocess.Popen) -> None:
    """Terminate the viewer's process group (and kill it if it does not exit within 10 s)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)


def run(
    settings: Settings, opts: VizOptions, stop: threading.Event, on_ready: Callable[[Bus], None] | None = None
) -> int:
    """Log every valid message of ``hdt/<cell>/**`` until ``stop`` (or ``opts.duration_s``); return the count."""
    if not opts.save and not opts.serve:
        raise ValueError("nothing to do: pass --save FILE and/or --serve")
    rec = rr.RecordingStream("hdt", recording_id=f"hdt-{settings.cell}-{time.time_ns()}")
    sinks = []
    viewer = None
    if opts.save:
        opts.save.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(opts.save)))
    if opts.serve:
        viewer, grpc_url, browser_url = start_web_viewer(opts.web_port, opts.grpc_port, opts.bind)
        time.sleep(1.0)  # the viewer binds its ports; the gRPC sink also retries on its own
        sinks.append(rr.GrpcSink(grpc_url))
        log.info("web viewer: %s", browser_url)
    rec.set_sinks(*sinks)
    logger = TwinLogger(rec, opts.mesh_dir)

    def on_message(d: Delivery) -> None:
        logger.log(d.message)

    try:
        with Bus(settings, service="viz") as bus:
            bus.declare_alive("viz")
            sub = bus.subscribe(bus.keys.everything, on_message, name="viz")
            if on_ready:
                on_ready(bus)
            deadline = time.monotonic() + opts.duration_s if opts.duration_s > 0 else float("inf")
            while time.monotonic() < deadline and not stop.wait(min(0.5, max(0.0, deadline - time.monotonic()))):
                continue  # the subscription logs; this thread only waits for the stop or the deadline
            sub.close()
            log.info("viz: logged %d messages; bus %s", logger.logged, sub.stats())
    finally:
        rec.flush()
        rec.disconnect()
        if viewer is not None:
            stop_web_viewer(viewer)
    return logger.logged
