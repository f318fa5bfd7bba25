"""Fuzzing every endpoint's input (hypothesis) over real HTTP: never a 500, every 4xx says what was wrong."""

from __future__ import annotations

import asyncio
import json
from urllib.parse import quote

import websockets
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

pytest_plugins = ("api_fixtures",)  # the fixtures api (a running server) and http


def fuzz(n: int):
    return settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck), database=None)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-(2**70), max_value=2**70) | st.floats() | st.text(max_size=30),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=12), inner, max_size=4),
    max_leaves=12,
)  # fmt: skip
TASK_KEYS = ["kind", "target", "priority", "assignee", "description", "position", "object", "reason", "path",
             "t_start_ns", "t_end_ns", "note", "task", "steps", "recording"]  # fmt: skip
near_valid = st.dictionaries(st.sampled_from(TASK_KEYS), json_values | st.sampled_from(
    ["pick_place", "robot", "human", 3, [0.1, 0.2, 0.3], {"position": [0, 0, 0]}, 10**20, -1]), max_size=6)  # fmt: skip
bodies = json_values | near_valid
raw_bodies = st.binary(max_size=200) | st.text(max_size=200).map(str.encode)
segments = st.text(max_size=40)
query_values = st.one_of(st.text(max_size=20), st.integers(min_value=-(2**70), max_value=2**70).map(str),
                         st.sampled_from(["queued", "running", "pick_place", "robot", "nan", "1e400", ""]))  # fmt: skip
QUERY_KEYS = ["state", "kind", "assignee", "since_ns", "until_ns", "limit", "offset", "rate", "x"]
queries = st.lists(st.tuples(st.sampled_from(QUERY_KEYS), query_values), max_size=5)

POSTS = ["/api/v1/tasks", "/api/v1/adaptation", "/api/v1/history/recordings", "/api/v1/tasks/{id}/cancel"]
GETS = ["/api/v1/tasks", "/api/v1/tasks/{id}", "/api/v1/tasks/{id}/events", "/api/v1/status", "/api/v1/twin",
        "/api/v1/plan", "/api/v1/safety", "/api/v1/safety/incidents", "/api/v1/history", "/api/v1/history/recordings",
        "/api/v1/adaptation", "/api/v1/adaptation/{id}", "/healthz", "/readyz", "/metrics"]  # fmt: skip



def _check(r) -> None:
    assert r.status_code < 500, (r.request.method, str(r.request.url)[:200], r.status_code, r.text[:300])
    if 400 <= r.status_code < 500 and r.status_code != 405:
        assert r.json()["detail"], r.text


@fuzz(150)
@given(path=st.sampled_from(POSTS), body=bodies, ident=segments, authed=st.booleans())
def test_json_bodies_never_cause_a_500(api, http, path, body, ident, authed) -> None:
    headers = {"content-type": "application/json", **(api.auth if authed else {})}
    raw = json.dumps(body, allow_nan=True)  # NaN and Infinity too, as Python's parser reads them
    _check(http.post(path.format(id=quote(ident, safe="")), content=raw, headers=headers))


@fuzz(60)
@given(path=st.sampled_from(POSTS), raw=raw_bodies,
       content_type=st.sampled_from(["application/json", "text/plain", "", "application/x-www-form-urlencoded",
                                     "multipart/form-data"]))  # fmt: skip
def test_raw_bodies_never_cause_a_500(api, http, path, raw, content_type) -> None:
    headers = {**api.auth, "content-type": content_type} if content_type else api.auth
    _check(http.post(path.format(id="x"), content=raw, headers=headers))


@fuzz(200)
@given(path=st.sampled_from(GETS), params=queries, ident=segments)
def test_query_strings_and_path_segments_never_cause_a_500(api, http, path, params, ident) -> None:
    _check(http.get(path.format(id=quote(ident, safe="")), params=params))


@fuzz(40)
@given(header=st.text(max_size=60))
def test_authorization_headers_never_cause_a_500(api, http, header) -> None:
    raw = bytes(b for b in header.encode("utf-8") if b == 9 or (b >= 32 and b != 127)).strip()  # a legal field value
    r = http.post("/api/v1/tasks", json={"kind": "pick_place"}, headers={"Authorization": raw})
    assert r.status_code in (201, 401, 403), (header, r.status_code)


@fuzz(15)
@example(rate="é" * 40)  # a refusal's reason must fit a close frame (123 bytes of UTF-8)
@given(rate=query_values | st.floats(allow_nan=True, allow_infinity=True).map(str))
def test_websocket_rates_are_streamed_or_refused_with_1008(api, rate) -> None:
    async def one() -> None:
        async with websockets.connect(f"{api.ws_url}/ws/twin?rate={quote(rate, safe='')}", close_timeout=1) as ws:
            try:
                frame = await asyncio.wait_for(ws.recv(), 5)
            except websockets.ConnectionClosed as e:
                assert e.rcvd is not None and e.rcvd.code == 1008 and e.rcvd.reason, rate
                return
            assert json.loads(frame)["schema"] == "hdt.twin_snapshot/1"

    asyncio.run(one())
