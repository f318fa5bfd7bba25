"""Pictures of a demo run (``hdt demo --screenshots DIR``): the dashboard live, the Rerun view of the recording.

Both in a headless browser: Playwright driving Debian's Chromium (``/usr/bin/chromium``; never a browser
Playwright downloads), as the dashboard's tests do. The Rerun web viewer (``rerun --serve-web`` of the
recording) renders with WebGL on Chromium's software rasteriser (SwiftShader), so no GPU is needed.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

log = logging.getLogger("hdt.demo")
CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run", "--disable-quic", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist"]  # fmt: skip


class ShotError(RuntimeError):
    """A picture could not be taken (no Chromium, the page did not load); the message says which."""


def _browser(pw):
    if not CHROMIUM.exists():
        raise ShotError(f"no Chromium at {CHROMIUM} (Debian's chromium package; make test installs it)")
    return pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)


def dashboard(url: str, path: Path, settle_s: float = 3.0) -> Path:
    """Open the dashboard at ``url`` (with ``#token=``), wait until its link says live, save a PNG."""
    from playwright.sync_api import expect, sync_playwright

    with sync_playwright() as pw:
        browser = _browser(pw)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.goto(url)
            expect(page.locator("#link")).to_have_text("live", timeout=20_000)
            time.sleep(settle_s)  # a few frames of the websocket, the views drawn
            path.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(path), full_page=True)
        finally:
            browser.close()
    return path


def rerun_view(rrd: Path, path: Path, load_s: float = 30.0) -> Path:
    """Serve ``rrd`` with ``rerun --serve-web`` on free loopback ports, open the viewer, save a PNG."""
    from playwright.sync_api import sync_playwright

    from hdt_service.twin.ports import free_tcp_port

    if not rrd.is_file():
        raise ShotError(f"no recording at {rrd}")
    rerun = Path(sys.executable).with_name("rerun")
    web, grpc = free_tcp_port(), free_tcp_port()
    with tempfile.TemporaryDirectory(prefix="hdt-rerun-") as home:
        # The rerun CLI writes analytics settings under the XDG folders: keep them in a folder of its own.
        env = {**os.environ, "XDG_CONFIG_HOME": home, "XDG_DATA_HOME": home, "XDG_CACHE_HOME": home}
        subprocess.run([str(rerun), "analytics", "disable"], env=env, capture_output=True, check=False)
        server = subprocess.Popen([str(rerun), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(web),
                                   "--port", str(grpc), str(rrd)], env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)  # fmt: skip
        try:
            from hdt_service.services.up import wait_listening

            if not wait_listening(web, 30):
                raise ShotError("rerun --serve-web did not listen within 30 s")
            with sync_playwright() as pw:
                browser = _browser(pw)
                try:
                    page = browser.new_page(viewport={"width": 1400, "height": 900})
                    page.goto(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp://127.0.0.1:{grpc}/proxy")
                    time.sleep(load_s)  # the viewer streams the whole recording in before it settles
                    path.parent.mkdir(parents=True, exist_ok=True)
                    page.screenshot(path=str(path))
                finally:
                    browser.close()
        finally:
            server.terminate()
            server.wait(10)
    return path
