"""The API's live side on a real bus: status, twin, plan, safety and incidents, history, websockets, metrics."""

from __future__ import annotations

import asyncio
import json
import socket
import time

import pytest
import websockets
from api_server import in_process, wait_until

from hdt_service.api.app import create_app
from hdt_service.api.config import ApiConfig, ApiSettings
from hdt_service.api.context import AdaptationBusyError
from hdt_service.api.fanout import Channel
from hdt_service.api.streams import RateError, parse_rate
from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import free_tcp_port, node_settings

pytest_plugins = ("api_fixtures",)  # the fixtures api (a running server) and http


def _publish_cell(api, t_ns: int | None = None) -> None:
    """One of every cell message, published where its owner would (after the API's subscription matches)."""
    for msg in samples.every_message(t_ns or time.time_ns()):
        if isinstance(msg, s.TaskProgress | s.Task):
            continue
        pub = api.hub.publisher(api.hub.keys.for_message(msg))
        assert pub.wait_matched(10)
        pub.put(msg)


def _safety(alert: str, stop: bool = False, d_rh: float = 0.5) -> s.SafetyState:
    return s.SafetyState(t_ns=time.time_ns(), d_rh=d_rh, d_ro=0.3, separation_limit=0.4, alert=alert,
                         protective_stop=stop, speed_scale=0.0 if stop else 1.0)  # fmt: skip


def test_status_shows_robot_worker_services_and_current_task(api, http) -> None:
    token = api.hub.declare_alive("planner")
    try:
        _publish_cell(api)
        assert wait_until(lambda: http.get("/api/v1/status").json()["robot"]["state"] is not None)
        assert wait_until(lambda: http.get("/api/v1/status").json()["services"]["planner"])
        st = http.get("/api/v1/status").json()
        robot = st["robot"]
        assert robot["state"]["joint_names"][0] == "shoulder_pan" and robot["state"]["gripper"] == 1.0
        assert robot["controller"] == "mpc" and robot["speed_scale"] == 1.0
        assert st["humans"][0]["track"] == "0" and st["humans"][0]["source"] == "perception"
        assert st["services"]["simtwin"] is False
    finally:
        token.undeclare()
    assert wait_until(lambda: not http.get("/api/v1/status").json()["services"]["planner"])


def test_twin_is_the_snapshot_message_and_plan_the_planned_path(api, http) -> None:
    _publish_cell(api)
    assert wait_until(lambda: http.get("/api/v1/plan").json()["plan"] is not None)
    snap = s.decode(http.get("/api/v1/twin").content, s.TwinSnapshot)
    assert snap.cell == "cell0" and api.hub.keys.robot_state in snap.streams
    plan = http.get("/api/v1/plan").json()
    assert plan["plan"]["controller"] == "mpc" and len(plan["plan"]["waypoints"]) == 10


def test_safety_alerts_become_incidents_and_reach_alert_clients(api, http) -> None:
    pub = api.hub.publisher(api.hub.keys.safety)
    assert pub.wait_matched(10)

    async def follow() -> list[dict]:
        async with websockets.connect(f"{api.ws_url}/ws/alerts") as ws:
            await asyncio.sleep(0.3)
            for msg in (_safety("clear"), _safety("warning", d_rh=0.35), _safety("stop", True, 0.12),
                        _safety("stop", True, 0.10), _safety("clear", d_rh=0.8)):  # fmt: skip
                pub.put(msg)
                await asyncio.sleep(0.05)
            got: list[dict] = []
            while not (got and got[-1]["alert"] == "clear" and any(a["alert"] == "stop" for a in got)):
                got.append(json.loads(await asyncio.wait_for(ws.recv(), 5)))
            return got

    alerts = asyncio.run(follow())
    assert [(a["alert"], a["protective_stop"]) for a in alerts][-3:] == [("warning", False), ("stop", True),
                                                                         ("clear", False)]  # fmt: skip
    safety = http.get("/api/v1/safety").json()
    assert safety["current"]["alert"] == "clear"
    inc = safety["incidents"][0]
    assert (inc["alert"], inc["protective_stop"], inc["min_d_rh"]) == ("stop", True, 0.10)
    assert inc["duration_s"] is not None and safety["protective_stops"] >= 1
    history = http.get("/api/v1/history").json()["items"]
    assert any(h["type"] == "incident" and "protective stop" in h["summary"] for h in history)


def test_the_twin_websocket_streams_at_the_asked_rate_and_refuses_a_bad_one(api) -> None:
    async def stream(rate: float, seconds: float) -> int:
        async with websockets.connect(f"{api.ws_url}/ws/twin?rate={rate}") as ws:
            await ws.recv()  # the current state at once
            n, t_end = 0, time.monotonic() + seconds
            while time.monotonic() < t_end:
                frame = json.loads(await asyncio.wait_for(ws.recv(), 2))
                assert frame["schema"] == "hdt.twin_snapshot/1"
                n += 1
            return n

    async def refused(query: str) -> tuple[int, str]:
        async with websockets.connect(f"{api.ws_url}/ws/twin?{query}") as ws:
            with pytest.raises(websockets.ConnectionClosed) as e:
                await ws.recv()
            return e.value.rcvd.code, e.value.rcvd.reason

    n = asyncio.run(stream(20, 1.0))
    assert 14 <= n <= 22, n
    code, reason = asyncio.run(refused("rate=500"))
    assert code == 1008 and "1 to 60 Hz" in reason
    assert asyncio.run(refused("rate=fast"))[0] == 1008


def test_a_stalled_client_drops_its_own_oldest_frames_and_the_others_keep_up(api, http) -> None:
    host, port = api.url.removeprefix("http://").rsplit(":", 1)

    async def run() -> tuple[list[float], bool]:
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a small window: the server's buffers fill fast
        sock.connect((host, int(port)))
        stalled = await websockets.connect(f"{api.ws_url}/ws/twin?rate=30", sock=sock, max_queue=1, close_timeout=0.1)
        try:
            async with websockets.connect(f"{api.ws_url}/ws/twin?rate=30") as ws:
                ages, t_end = [], time.monotonic() + 2.0
                while time.monotonic() < t_end:
                    frame = json.loads(await asyncio.wait_for(ws.recv(), 2))
                    ages.append((time.time_ns() - frame["t_ns"]) / 1e9)
            # the stalled client stays connected until the server drops frames for it: how much its socket
            # absorbs first is the kernel's (TCP send-buffer autotuning, up to megabytes), not the server's
            t_end = time.monotonic() + 20.0
            while time.monotonic() < t_end:
                if _metric(http, "hdt_api_ws_dropped_total", 'stream="twin"') > before:
                    return ages, True
                await asyncio.sleep(0.2)
            return ages, False
        finally:
            stalled.transport.abort()

    before = _metric(http, "hdt_api_ws_dropped_total", 'stream="twin"')
    big = s.Plan(t_ns=time.time_ns(), controller="mpc", horizon_s=1.0,
                 waypoints=tuple(s.Waypoint(position=(0.001 * i, 0.0, 0.2)) for i in range(1000)))  # fmt: skip
    pub = api.hub.publisher(api.hub.keys.plan)
    assert pub.wait_matched(10)
    pub.put(big)  # ~60 kB frames
    def arrived() -> bool:
        entry = s.decode(http.get("/api/v1/twin").content).streams.get(api.hub.keys.plan)
        return entry is not None and len(entry.message.waypoints) == 1000

    assert wait_until(arrived)
    ages, dropped = asyncio.run(run())
    # 30 Hz for 2 s of ~60 kB frames: at least half of them (a loaded 2-core host once turned 33 of 60, both
    # ends decoding JSON); a client held up by the stalled one gets a few stale frames or none
    assert len(ages) >= 30, len(ages)
    assert sorted(ages)[len(ages) // 2] < 0.1, ages  # the median frame is fresh
    assert dropped  # the stalled client's own oldest frames went


def _metric(http, name: str, labels: str) -> float:
    for line in http.get("/metrics").text.splitlines():
        if line.startswith(f"{name}{{{labels}}}"):
            return float(line.rsplit(" ", 1)[1])
    return 0.0


def test_metrics_count_requests_bus_messages_and_latencies(api, http) -> None:
    _publish_cell(api)
    http.get("/api/v1/tasks/none")
    assert wait_until(lambda: _metric(http, "hdt_api_bus_messages_total", 'stream="robot_state"') > 0)
    text = http.get("/metrics").text
    assert 'hdt_api_requests_total{method="GET",route="/api/v1/tasks/{task_id}",status="404"}' in text
    assert "# TYPE hdt_api_request_duration_seconds histogram" in text
    assert 'hdt_api_bus_latency_seconds_count{stream="skeleton"}' in text
    assert "# TYPE hdt_api_ws_dropped_total counter" in text


def test_readyz_reports_a_missing_bus(tmp_path) -> None:
    settings = node_settings(free_tcp_port()).extend(ApiSettings, api=ApiConfig(db=tmp_path / "r.db"))
    with Bus(settings, service="api") as bus:  # connects to a port nobody listens on
        r = in_process(create_app(settings, bus), lambda c: c.get("/readyz"))
    assert r.status_code == 503 and r.json()["checks"] == {"bus": False, "store": True}
    assert "no Zenoh peer" in r.json()["detail"]


def test_adaptation_records_a_request_it_cannot_run_and_says_why(api, http) -> None:
    # the service runs hdt adapt (tests/test_api_adaptation.py); no recording covers this interval
    r = http.post("/api/v1/adaptation", json={"t_start_ns": 10, "t_end_ns": 20, "task": "drawer_open"},
                  headers=api.auth)  # fmt: skip
    assert r.status_code == 404 and "no indexed recording covers" in r.json()["detail"]
    got = http.get("/api/v1/adaptation").json()[0]
    assert got["state"] == "failed" and got["request"]["task"] == "drawer_open"
    bad = http.post("/api/v1/adaptation", json={"t_start_ns": 20, "t_end_ns": 10}, headers=api.auth)
    assert bad.status_code == 422 and "after t_start_ns" in bad.json()["detail"]


def test_a_second_adaptation_while_one_runs_is_409(tmp_path) -> None:
    class OneAtATime:
        running = False

        def start(self, ident, request, store) -> None:
            if self.running:
                raise AdaptationBusyError("request 1")
            self.running = True

    settings = node_settings(free_tcp_port()).extend(ApiSettings, api=ApiConfig(db=tmp_path / "a.db"),
                                                     api_token="tok")  # fmt: skip
    body, auth = {"t_start_ns": 1, "t_end_ns": 2}, {"Authorization": "Bearer tok"}

    async def twice(c):
        return [await c.post("/api/v1/adaptation", json=body, headers=auth) for _ in range(2)]

    with Bus(settings, service="api") as bus:
        first, again = in_process(create_app(settings, bus, adaptation_runner=OneAtATime()), twice)
    assert first.status_code == 202 and first.json()["state"] == "running"
    assert again.status_code == 409 and "already running" in again.json()["detail"]


def test_recordings_are_indexed_by_interval(api, http) -> None:
    r = http.post("/api/v1/history/recordings", json={"path": "runs/rec/a.jsonl", "t_start_ns": 100, "t_end_ns": 900},
                  headers=api.auth)  # fmt: skip
    assert r.status_code == 201
    assert http.get("/api/v1/history/recordings", params={"since_ns": 50}).json()[0]["path"] == "runs/rec/a.jsonl"


def test_a_channel_drops_the_oldest_frames_of_a_full_client_only() -> None:
    async def run() -> None:
        drops: list[int] = []
        ch = Channel("twin", 2, lambda _name, n: drops.append(n))
        slow, fast = ch.join(), ch.join()
        for i in range(5):
            ch.publish(str(i))
            assert await fast.get() == str(i)
        assert [await slow.get(), await slow.get()] == ["3", "4"]
        assert slow.dropped == 3 and fast.dropped == 0 and sum(drops) == 3

    asyncio.run(run())


@pytest.mark.parametrize("text", ["0", "61", "nan", "inf", "-3", "1e999", "x"])
def test_a_rate_outside_1_to_60_hz_is_refused(text) -> None:
    with pytest.raises(RateError):
        parse_rate(text)
    assert parse_rate("30") == 30.0 and parse_rate(None) == 10.0
