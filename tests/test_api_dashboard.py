"""The dashboard in a real headless Chromium (Debian's, via Playwright): assign a task, see it, see the worker move.

Skipped, saying why, when ``/usr/bin/chromium`` is missing (``make test`` installs it:
``.ci/system-deps.sh``). Nothing is downloaded. ``HDT_DASHBOARD_SCREENSHOT=path.png`` keeps a
screenshot of the run (how ``docs/dashboard.png`` was made).
"""

from __future__ import annotations

import math
import os
import shutil
import threading
import time
from pathlib import Path

import pytest
from api_server import running_api

from hdt_service.twin import samples
from hdt_service.twin import schema as s

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--disable-quic"]  # fmt: skip

NO_CHROMIUM = "Debian's chromium is not installed at /usr/bin/chromium (make test installs it: .ci/system-deps.sh)"
pytestmark = [pytest.mark.skipif(not CHROMIUM.exists(), reason=NO_CHROMIUM), pytest.mark.slow]


class Cell:
    """Publishes the cell at 30 Hz on the hub, as its services would; the worker moves once ``move`` is set."""

    def __init__(self, hub) -> None:
        self.hub, self.move, self.stop = hub, threading.Event(), threading.Event()
        self.hold = threading.Event()  # the planner holds the arm: a protective stop with its causes
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _messages(self, t_ns: int, seq: int, phase: float) -> list[s.Message]:
        out = [m for m in samples.every_message(t_ns, seq) if not isinstance(m, s.Skeleton | s.Task | s.TaskProgress
                                                                              | s.SafetyState)]  # fmt: skip
        if self.hold.is_set():
            out.append(s.SafetyState(t_ns=t_ns, seq=seq, d_rh=0.05, d_ro=0.3, separation_limit=0.2, alert="stop",
                                     protective_stop=True, speed_scale=0.0, reason="gap 0.050 m within S_p",
                                     stop_causes=("separation", "worker_unknown")))  # fmt: skip
        else:
            out.append(s.SafetyState(t_ns=t_ns, seq=seq, d_rh=0.41, d_ro=0.3, separation_limit=0.35, alert="warning",
                                     protective_stop=False, speed_scale=0.6, reason="worker within 0.5 m"))  # fmt: skip
        if self.move.is_set():
            offset = (0.9 + 0.25 * math.sin(phase), 0.35 * math.cos(phase), 0.0)
            out.append(samples.skeleton(t_ns, seq, offset=offset))
        return out

    def _run(self) -> None:
        seq, t0 = 0, time.monotonic()
        while not self.stop.wait(1 / 30):
            for msg in self._messages(time.time_ns(), seq, 2 * math.pi * 0.5 * (time.monotonic() - t0)):
                self.hub.publish(msg)
            seq += 1

    def __enter__(self) -> Cell:
        for key in (self.hub.keys.robot_state, self.hub.keys.plan, self.hub.keys.safety):
            assert self.hub.publisher(key).wait_matched(10)
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(5)


def _canvas(page) -> str:
    return page.evaluate("document.getElementById('top').toDataURL() + document.getElementById('side').toDataURL()")


def test_the_dashboard_assigns_a_task_lists_it_and_draws_the_worker_moving(tmp_path) -> None:
    from playwright.sync_api import expect, sync_playwright

    with running_api(tmp_path / "ui.db") as api, Cell(api.hub) as cell, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"{api.url}/#token={api.token}")
            expect(page.locator("#link")).to_have_text("live", timeout=15_000)
            expect(page.locator("#robot")).to_contain_text("ur3", timeout=10_000)

            page.select_option("#kind", "drawer_open")
            page.fill("#priority", "5")
            page.fill("#object", "pick_cube")
            page.click("#assign")
            expect(page.locator("#form-msg")).to_contain_text("assigned", timeout=10_000)
            task_id = page.locator("#form-msg").inner_text().split()[1]
            row = page.locator(f"#tasks tr[data-id='{task_id}']")
            expect(row).to_contain_text("drawer_open", timeout=10_000)
            expect(row).to_contain_text("queued")
            assert api.service.app.state.ctx.store.task(task_id).priority == 5

            time.sleep(0.5)
            still = [_canvas(page), (time.sleep(0.3), _canvas(page))[1]]
            assert still[0] == still[1], "nothing moves yet, so the views must not change"
            cell.move.set()
            expect(page.locator("#worker")).to_contain_text("track 0", timeout=10_000)
            frames = [_canvas(page)]
            for _ in range(3):
                time.sleep(0.25)
                frames.append(_canvas(page))
            assert len(set(frames)) >= 3, "the worker moves: the views change from frame to frame"
            assert frames[0] != still[0]
            expect(page.locator("#alert")).to_have_text("warning")
            expect(page.locator("#alerts li").first).to_contain_text("warning")

            shot = tmp_path / "dashboard.png"
            page.screenshot(path=str(shot), full_page=True)
            if os.environ.get("HDT_DASHBOARD_SCREENSHOT"):
                shutil.copyfile(shot, os.environ["HDT_DASHBOARD_SCREENSHOT"])
            page.set_viewport_size({"width": 820, "height": 1180})  # a tablet, portrait
            time.sleep(0.3)
            assert page.evaluate("document.documentElement.scrollWidth <= window.innerWidth + 1")
            if os.environ.get("HDT_DASHBOARD_SCREENSHOT"):
                page.screenshot(path=os.environ["HDT_DASHBOARD_SCREENSHOT"].replace(".png", "-tablet.png"))
            cell.hold.set()  # a protective stop: the panel says why the arm is held
            expect(page.locator("#alert")).to_have_text("stop", timeout=5_000)
            expect(page.locator("#safety")).to_contain_text("yes (separation, worker_unknown)")
            expect(page.locator("#alerts li").first).to_contain_text("protective stop")
            assert not errors, errors
        finally:
            browser.close()
