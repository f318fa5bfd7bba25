"""The task API over real HTTP (httpx) on a temporary store: assign, list, filter, cancel, events, security."""

from __future__ import annotations

import threading
import time

import pytest
from api_server import wait_until

from hdt_service.api.tasks import TaskManager, next_state
from hdt_service.twin import schema as s

pytest_plugins = ("api_fixtures",)  # the fixtures api (a running server) and http


def _create(http, api, **body):
    r = http.post("/api/v1/tasks", json={"kind": "pick_place", **body}, headers=api.auth)
    assert r.status_code == 201, r.text
    return r.json()


def test_an_assignment_is_answered_201_with_its_id_and_published_on_the_bus(api, http) -> None:
    got: list[s.Task] = []
    lock = threading.Lock()

    def on_task(d):
        with lock:
            got.append(d.message)

    sub = api.hub.subscribe(api.hub.keys.tasks, on_task, expected=s.Task)
    try:
        task = _create(http, api, target={"position": [0.3, -0.1, 0.05], "object": "cube"}, priority=7,
                       assignee="human")  # fmt: skip
        assert task["state"] == "queued" and task["bus_status"] == "pending" and task["id"]
        assert wait_until(lambda: any(m.id == task["id"] for m in got))
        msg = next(m for m in got if m.id == task["id"])
        assert (msg.kind, msg.status, msg.assignee, msg.target) == ("pick_place", "pending", "human", (0.3, -0.1, 0.05))
        assert "object cube" in msg.description and "priority 7" in msg.description
    finally:
        sub.close()


def test_list_filters_by_state_kind_assignee_and_time(api, http) -> None:
    a = _create(http, api, kind="drawer_open")
    b = _create(http, api, kind="hand_over", assignee="human")
    http.post(f"/api/v1/tasks/{a['id']}/cancel", headers=api.auth)
    ids = lambda **q: [t["id"] for t in http.get("/api/v1/tasks", params=q).json()["tasks"]]  # noqa: E731
    assert a["id"] in ids(state="cancelled") and b["id"] not in ids(state="cancelled")
    assert b["id"] in ids(kind="hand_over", assignee="human") and a["id"] not in ids(kind="hand_over")
    assert ids(since_ns=b["created_ns"])[0] == b["id"] and a["id"] not in ids(since_ns=b["created_ns"])
    assert b["id"] not in ids(until_ns=b["created_ns"])
    both = http.get("/api/v1/tasks", params=[("state", "cancelled"), ("state", "queued")]).json()["tasks"]
    assert {a["id"], b["id"]} <= {t["id"] for t in both}


def test_a_task_its_events_and_its_cancellation(api, http) -> None:
    t = _create(http, api)
    assert http.get(f"/api/v1/tasks/{t['id']}").json()["state"] == "queued"
    r = http.post(f"/api/v1/tasks/{t['id']}/cancel", json={"reason": "wrong part"}, headers=api.auth)
    assert r.status_code == 200 and r.json()["state"] == "cancelled" and r.json()["reason"] == "wrong part"
    again = http.post(f"/api/v1/tasks/{t['id']}/cancel", headers=api.auth)
    assert again.status_code == 409 and "already cancelled" in again.json()["detail"]
    events = http.get(f"/api/v1/tasks/{t['id']}/events").json()
    assert [(e["event"], e["state"]) for e in events] == [("assigned", "queued"), ("cancelled", "cancelled")]


def test_an_unknown_task_is_404_with_a_message(api, http) -> None:
    for path in ("/api/v1/tasks/nope", "/api/v1/tasks/nope/events"):
        r = http.get(path)
        assert r.status_code == 404 and "no task 'nope'" in r.json()["detail"]
    assert http.post("/api/v1/tasks/nope/cancel", headers=api.auth).status_code == 404


@pytest.mark.parametrize("path", ["/api/v1/tasks", "/api/v1/tasks/x/cancel", "/api/v1/adaptation",
                                  "/api/v1/history/recordings"])  # fmt: skip
def test_mutating_endpoints_need_the_bearer_token(api, http, path) -> None:
    missing = http.post(path, json={})
    assert missing.status_code == 401 and missing.headers["www-authenticate"] == "Bearer"
    assert http.post(path, json={}, headers={"Authorization": "Bearer wrong"}).status_code == 403
    assert http.post(path, json={}, headers={"Authorization": "Basic abc"}).status_code == 401


def test_reads_need_no_token(api, http) -> None:
    for path in ("/api/v1/tasks", "/api/v1/status", "/api/v1/twin", "/api/v1/plan", "/api/v1/safety",
                 "/api/v1/history", "/api/v1/adaptation", "/healthz", "/readyz", "/metrics", "/"):  # fmt: skip
        assert http.get(path).status_code == 200, path


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ({"kind": "juggle"}, "body.kind"),
        ({"kind": "pick_place", "priority": "3"}, "body.priority"),
        ({"kind": "pick_place", "priority": 101}, "body.priority"),
        ({"kind": "pick_place", "assignee": "shared"}, "body.assignee"),
        ({"kind": "pick_place", "target": {"position": [0, 0]}}, "body.target.position"),
        ({"kind": "pick_place", "target": {"position": [0, 0, 1e6]}}, "body.target.position.2"),
        ({"kind": "pick_place", "target": {"object": "a/b"}}, "body.target.object"),
        ({"kind": "pick_place", "colour": "red"}, "body.colour"),
        ([1, 2], "body"),
    ],
)
def test_a_malformed_assignment_is_422_naming_the_field(api, http, body, words) -> None:
    r = http.post("/api/v1/tasks", json=body, headers=api.auth)
    assert r.status_code == 422, r.text
    assert words in r.json()["detail"]


def test_bad_json_and_nan_are_4xx(api, http) -> None:
    for raw in (b"{", b'{"kind": "pick_place", "target": {"position": [NaN, 0, 0]}}', b"\xff\xfe", b"[" * 5000):
        r = http.post("/api/v1/tasks", content=raw, headers={**api.auth, "content-type": "application/json"})
        assert 400 <= r.status_code < 500, (raw[:20], r.status_code, r.text)
        assert r.json()["detail"]


def test_a_body_over_one_mib_is_413(api, http) -> None:
    big = b'{"kind": "pick_place", "description": "' + b"x" * (1 << 20) + b'"}'
    r = http.post("/api/v1/tasks", content=big, headers={**api.auth, "content-type": "application/json"})
    assert r.status_code == 413 and "over 1048576 bytes" in r.json()["detail"]

    def chunks():  # no Content-Length: counted as it arrives
        for _ in range(20):
            yield b"x" * 65536

    r = http.post("/api/v1/tasks", content=chunks(), headers={**api.auth, "content-type": "application/json"})
    assert r.status_code == 413


def test_cors_is_off_by_default(api, http) -> None:
    preflight = {"Origin": "http://evil.example", "Access-Control-Request-Method": "POST"}
    r = http.options("/api/v1/tasks", headers=preflight)
    assert "access-control-allow-origin" not in r.headers
    r = http.get("/api/v1/tasks", headers={"Origin": "http://evil.example"})
    assert "access-control-allow-origin" not in r.headers


def test_the_openapi_description_lists_every_resource_and_the_bearer_scheme(api, http) -> None:
    spec = http.get("/openapi.json").json()
    paths = set(spec["paths"])
    for p in ("/api/v1/tasks", "/api/v1/tasks/{task_id}", "/api/v1/tasks/{task_id}/cancel", "/api/v1/status",
              "/api/v1/twin", "/api/v1/plan", "/api/v1/safety", "/api/v1/history", "/api/v1/adaptation",
              "/healthz", "/readyz", "/metrics"):  # fmt: skip
        assert p in paths, p
    assert spec["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    assert spec["paths"]["/api/v1/tasks"]["post"]["security"] == [{"HTTPBearer": []}]
    assert "SafetyState" in spec["components"]["schemas"]  # the generated model of the bus message
    assert http.get("/docs").status_code == 200


# ---- the state machine (planner progress), on the store alone -------------------------------------
def test_progress_moves_a_task_queued_running_succeeded_and_a_finished_task_stays(tmp_path) -> None:
    from hdt_service.api import models as m
    from hdt_service.api.store import Store

    store = Store(tmp_path / "p.db")
    mgr = TaskManager(store, None)
    row = mgr.create(m.TaskCreate(kind="button_press"))
    r1 = mgr.progress(row.id, "accepted")
    assert r1.state == "running" and r1.started_ns is not None
    r2 = mgr.progress(row.id, "stage", stage="manipulate", progress=0.5)
    assert (r2.state, r2.stage, r2.progress) == ("running", "manipulate", 0.5)
    r3 = mgr.progress(row.id, "succeeded")
    assert r3.state == "succeeded" and r3.progress == 1.0 and r3.finished_ns >= r3.started_ns
    r4 = mgr.progress(row.id, "failed", reason="late")
    assert r4.state == "succeeded" and r4.reason == ""
    assert [e.event for e in store.events(row.id)] == ["assigned", "accepted", "stage", "succeeded", "failed"]
    assert store.events(row.id)[-1].detail.startswith("ignored")
    assert mgr.progress("unknown", "accepted") is None
    store.close()


def test_every_bus_status_maps_to_an_api_state_and_back() -> None:
    from hdt_service.api import models as m
    from hdt_service.api.from_msgspec import literal_values

    assert set(m.FROM_BUS) == set(literal_values(s.Task, "status"))
    assert set(m.TO_BUS.values()) <= set(m.FROM_BUS)
    assert all(m.FROM_BUS[m.TO_BUS[a]] == a for a in m.TO_BUS)
    assert next_state("queued", "failed") == "failed" and next_state("running", "bogus") == "running"


def test_the_planners_progress_on_the_bus_runs_the_task_to_success(api, http) -> None:
    t = _create(http, api)
    pub = api.hub.publisher(api.hub.keys.task_progress(t["id"]))
    assert pub.wait_matched(10)
    get = lambda: http.get(f"/api/v1/tasks/{t['id']}").json()  # noqa: E731
    for seq, (event, stage, state) in enumerate([("accepted", "approach", "running"),
                                                 ("stage", "manipulate", "running"),
                                                 ("succeeded", "done", "succeeded")]):  # fmt: skip
        pub.put(s.TaskProgress(t_ns=time.time_ns(), seq=seq, id=t["id"], kind="pick_place", event=event, stage=stage,
                               progress=0.5 if event == "stage" else 0.0, controller="mpc"))  # fmt: skip
        assert wait_until(lambda st=state, sg=stage: (get()["state"], get()["stage"]) == (st, sg)), (event, get())
    done = get()
    assert done["progress"] == 1.0 and done["duration_s"] >= 0 and done["bus_status"] == "done"
    events = [e["event"] for e in http.get(f"/api/v1/tasks/{t['id']}/events").json()]
    assert events == ["assigned", "accepted", "stage", "succeeded"]


def test_a_failure_from_the_planner_carries_its_reason(api, http) -> None:
    t = _create(http, api, kind="drawer_open")
    pub = api.hub.publisher(api.hub.keys.task_progress(t["id"]))
    assert pub.wait_matched(10)
    pub.put(s.TaskProgress(t_ns=time.time_ns(), id=t["id"], kind="drawer_open", event="failed",
                           reason="the planner runs pick_place"))  # fmt: skip
    assert wait_until(lambda: http.get(f"/api/v1/tasks/{t['id']}").json()["state"] == "failed")
    assert "the planner runs pick_place" in http.get(f"/api/v1/tasks/{t['id']}").json()["reason"]
