"""The API's adaptation resource (a recorded interval -> ``hdt data from-recording`` -> ``hdt adapt`` in the
background, its progress and result in the store) and ``/docs`` served without a network."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
from api_server import in_process

from hdt_service.api.adaptation_runner import SubprocessAdaptation
from hdt_service.api.app import create_app
from hdt_service.api.config import ApiConfig, ApiSettings
from hdt_service.api.docs import ASSETS, FILES, assets_dir
from hdt_service.sim.human import reach_clip
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.recording import RecordLine, encode_line
from hdt_service.twin.testing import free_tcp_port, node_settings

TOKEN = "adapt-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
NS = 1_000_000_000


def _settings(tmp_path: Path) -> ApiSettings:
    return node_settings(free_tcp_port()).extend(ApiSettings, api=ApiConfig(db=tmp_path / "a.db"), api_token=TOKEN)


def _app(tmp_path: Path, runner=None, requests=None):
    settings = _settings(tmp_path)
    with Bus(settings, service="api") as bus:
        return in_process(create_app(settings, bus, adaptation_runner=runner), requests)


def _recording(path: Path, t0: int, clips: int = 3) -> tuple[int, int]:
    """A recording of one worker's ``clips`` reaching motions on track 0 (50 Hz, 2 s apart), as clients/record.py
    writes it; returns the interval of skeleton times it covers."""
    rng = np.random.default_rng(0)
    lines, t, seq = [], t0, 0
    for i in range(clips):
        targets = np.stack([rng.uniform(0.25, 0.45, 2), rng.uniform(-0.2, 0.2, 2), rng.uniform(0.85, 1.0, 2)], axis=1)
        for frame in reach_clip(targets, hand="r" if i % 2 else "l", seconds_per_move=0.6, hold_s=0.2):
            msg = s.skeleton_from_array(frame, track="0", t_ns=t, seq=seq)
            lines.append(RecordLine.of("hdt/cell0/human/0/skeleton", t + 2_000_000, s.encode(msg)))
            t, seq = t + NS // 50, seq + 1
        t += 2 * NS
    path.write_bytes(b"".join(encode_line(ln) for ln in lines))
    return t0, t


# -- /docs ---------------------------------------------------------------------

def test_docs_and_its_swagger_ui_files_are_served_by_the_app(tmp_path: Path) -> None:
    async def get(c):
        return [await c.get("/docs"), *[await c.get(f"{ASSETS}/{f}") for f in FILES],
                await c.get("/docs/oauth2-redirect"), await c.get("/openapi.json")]

    page, *assets, redirect, spec = _app(tmp_path, requests=get)
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    html = page.text
    for f in FILES:
        assert f'"{ASSETS}/{f}"' in html
    assert "http://" not in html and "https://" not in html  # nothing from a CDN
    for f, r in zip(FILES, assets, strict=True):
        assert r.status_code == 200 and r.content == (assets_dir() / f).read_bytes(), f
    assert assets[0].headers["content-type"].startswith(("application/javascript", "text/javascript"))
    assert b"SwaggerUIBundle" in assets[0].content and b'PACKAGE_VERSION:"5.' in assets[0].content  # OpenAPI 3.1
    assert redirect.status_code == 200 and spec.json()["openapi"].startswith("3.1")


# -- requests that do not run ----------------------------------------------------

def test_without_a_runner_a_request_is_recorded_and_answered_501(tmp_path: Path) -> None:
    async def post(c):
        r = await c.post("/api/v1/adaptation", json={"t_start_ns": 10, "t_end_ns": 20}, headers=AUTH)
        return r, await c.get(f"/api/v1/adaptation/{r.json()['id']}")

    r, got = _app(tmp_path, requests=post)
    assert r.status_code == 501 and "without an adaptation runner" in r.json()["detail"]
    assert got.json()["state"] == "unavailable"


def test_starting_an_adaptation_needs_the_token(tmp_path: Path) -> None:
    async def post(c):
        body = {"t_start_ns": 10, "t_end_ns": 20}
        return (await c.post("/api/v1/adaptation", json=body),
                await c.post("/api/v1/adaptation", json=body, headers={"Authorization": "Bearer wrong"}))

    anonymous, wrong = _app(tmp_path, SubprocessAdaptation(tmp_path / "runs"), post)
    assert (anonymous.status_code, wrong.status_code) == (401, 403)


def test_an_interval_no_recording_covers_is_404_and_stored_as_failed(tmp_path: Path) -> None:
    rec = tmp_path / "r.jsonl"
    t0, t1 = _recording(rec, 100 * NS, clips=1)

    async def post(c):
        await c.post("/api/v1/history/recordings", json={"path": str(rec), "t_start_ns": t0, "t_end_ns": t1},
                     headers=AUTH)  # fmt: skip
        outside = await c.post("/api/v1/adaptation", json={"t_start_ns": t1 + 1, "t_end_ns": t1 + NS}, headers=AUTH)
        unknown = await c.post("/api/v1/adaptation", json={"t_start_ns": t0, "t_end_ns": t1, "recording": 99},
                               headers=AUTH)  # fmt: skip
        await c.post("/api/v1/history/recordings", json={"path": str(tmp_path / "gone.jsonl"), "t_start_ns": t0,
                                                         "t_end_ns": t1}, headers=AUTH)  # fmt: skip
        missing = await c.post("/api/v1/adaptation", json={"t_start_ns": t0, "t_end_ns": t1}, headers=AUTH)
        return outside, unknown, missing, await c.get("/api/v1/adaptation")

    runner = SubprocessAdaptation(tmp_path / "runs")
    outside, unknown, missing, listed = _app(tmp_path, runner, post)
    assert outside.status_code == 404 and "no indexed recording covers" in outside.json()["detail"]
    assert unknown.status_code == 404 and "no indexed recording 99" in unknown.json()["detail"]
    assert missing.status_code == 422 and "does not exist" in missing.json()["detail"]
    assert [r["state"] for r in listed.json()] == ["failed"] * 3
    assert runner.running is None and not (tmp_path / "runs").exists()  # nothing started


# -- a whole (tiny) run ----------------------------------------------------------

@pytest.mark.slow
def test_an_adaptation_on_a_recorded_interval_runs_and_shows_its_progress_and_result(tmp_path: Path) -> None:
    rec = tmp_path / "worker.jsonl"
    t0, t1 = _recording(rec, 1_700_000_000 * NS)
    runner = SubprocessAdaptation(tmp_path / "runs", adapt_args=("--envs", "1", "--workers", "1"))

    async def run(c):
        await c.post("/api/v1/history/recordings", json={"path": str(rec), "t_start_ns": t0, "t_end_ns": t1},
                     headers=AUTH)  # fmt: skip
        body = {"t_start_ns": t0, "t_end_ns": t1, "task": "drawer_open", "steps": 1, "episodes": 1}
        started = await c.post("/api/v1/adaptation", json=body, headers=AUTH)
        busy = await c.post("/api/v1/adaptation", json=body, headers=AUTH)
        seen = []
        for _ in range(3000):  # at most 5 minutes on a loaded machine
            got = (await c.get(f"/api/v1/adaptation/{started.json()['id']}")).json()
            seen.append(got["detail"])
            if got["state"] != "running":
                return started, busy, got, seen
            await asyncio.sleep(0.1)
        raise AssertionError(f"the adaptation did not finish: {seen[-5:]}")

    started, busy, done, seen = _app(tmp_path, runner, run)
    assert started.status_code == 202 and started.json()["state"] == "running"
    assert busy.status_code == 409
    assert done["state"] == "succeeded", done
    assert any(d.startswith("finetune (") for d in seen), sorted(set(seen))  # progress from progress.json
    results = done["result"]["results"]
    assert set(results["before"]) == set(results["after"]) == {"task", "episodes", "seed", "human", "ssm",
                                                                "controllers"}  # fmt: skip
    assert results["split"]["heldout"] == ["track-0/Recording 02"]
    assert results["before"]["human"].startswith("recorded:")  # the cell's own skeletons stay where they were
    assert results["adaptation"]["finetune"]["stand_x_m"] is None
    assert Path(done["result"]["policy"]).is_file() and "success" in done["detail"]


def test_a_run_a_killed_server_left_running_is_stored_as_failed_at_the_next_start(tmp_path: Path) -> None:
    from hdt_service.api.store import Store

    store = Store(tmp_path / "k.db")
    try:
        row = store.add_adaptation({"t_start_ns": 1, "t_end_ns": 2}, "running", "finetune (40%)")
        done = store.add_adaptation({"t_start_ns": 1, "t_end_ns": 2}, "succeeded", "ok")
        assert SubprocessAdaptation(tmp_path / "runs").recover(store) == 1
        assert store.adaptation(row.id).state == "failed" and "interrupted" in store.adaptation(row.id).detail
        assert store.adaptation(done.id).state == "succeeded"
    finally:
        store.close()
