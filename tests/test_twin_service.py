"""``hdt serve twin`` as a real process: snapshot query, staleness, drop counters, liveliness, clean stop."""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Iterator

import jsonschema
import pytest

from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.schema_export import DEFAULT_OUT
from hdt_service.twin.testing import child_env, free_tcp_port, node_settings, spawn, wait_for

NS = 1_000_000_000


@pytest.fixture
def twin() -> Iterator[tuple[int, object]]:
    """A running ``hdt serve twin`` on a free port; stopped with SIGTERM at the end."""
    port = free_tcp_port()
    env = child_env(port, listen=True, extra={"HDT_SKELETON_STALE_S": "0.5", "HDT_STALE_S": "30"})
    proc = spawn(["-m", "hdt_service.cli", "serve", "twin", "--status-interval", "0.5"], env)
    yield port, proc
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=10)


def _wait_alive(bus: Bus, name: str = "twin"):
    watcher = bus.watch_alive()
    assert wait_for(lambda: name in watcher.services(), 15), "the twin's liveliness token never appeared"
    return watcher


def _snapshot_when(bus: Bus, predicate, timeout: float = 10.0) -> s.TwinSnapshot:
    snap = None

    def ok() -> bool:
        nonlocal snap
        snap = bus.snapshot(timeout=2.0)
        return predicate(snap)

    assert wait_for(ok, timeout, interval=0.1), f"snapshot never satisfied the condition: {snap}"
    return snap


def test_snapshot_holds_every_stream_with_age_and_staleness(twin) -> None:
    port, _ = twin
    with Bus(node_settings(port), service="tester") as bus:
        bus.declare_alive()
        _wait_alive(bus)
        now = time.time_ns()
        msgs = samples.every_message(now)
        old_skeleton = samples.skeleton(now - 5 * NS, track="old")
        for msg in [*msgs, old_skeleton]:
            bus.publisher(bus.keys.for_message(msg), congestion="block").put(msg)
        snap = _snapshot_when(bus, lambda sn: len(sn.streams) == len(msgs) + 1 and "tester" in sn.alive)
    for msg in msgs:
        entry = snap.streams[bus.keys.for_message(msg)]
        assert entry.message == msg
        assert entry.count == 1
        assert 0 <= entry.age_s < 5
    assert snap.streams[bus.keys.skeleton("old")].stale
    assert snap.streams[bus.keys.skeleton("old")].stale_limit_s == 0.5
    assert not snap.streams[bus.keys.robot_state].stale
    assert snap.cell == "cell0" and snap.valid == len(msgs) + 1 and snap.drops == {}
    assert "twin" in snap.alive and "tester" in snap.alive


def test_snapshot_json_matches_the_exported_schema_and_counts_drops(twin) -> None:
    port, _ = twin
    with Bus(node_settings(port)) as bus:
        _wait_alive(bus)
        bus.publish(samples.skeleton(time.time_ns()))
        bus.session.put(bus.keys.skeleton("0"), b'{"schema": "hdt.skeleton/1", "t_ns": NaN}')
        bus.session.put(bus.keys.plan, s.encode(samples.skeleton(time.time_ns())))
        bus.session.put("hdt/cell0/robot/arm", b"{}")
        # received counts a sample on arrival, before its check: wait until all four are also judged
        _snapshot_when(bus, lambda sn: sn.received == 4 and sn.valid + sum(sn.drops.values()) == 4)
        raw = bus.query(bus.keys.twin)[0]
    obj = json.loads(raw)
    schema = json.loads((DEFAULT_OUT / "twin_snapshot.schema.json").read_text())
    jsonschema.Draft202012Validator(schema).validate(obj)
    assert obj["drops"] == {"non_finite": 1, "wrong_schema": 1, "unknown_key": 1}
    assert obj["received"] == obj["valid"] + sum(obj["drops"].values())


def test_liveliness_disappears_and_the_process_exits_cleanly_on_sigterm(twin) -> None:
    port, proc = twin
    with Bus(node_settings(port)) as bus:
        watcher = _wait_alive(bus)
        proc.send_signal(signal.SIGTERM)
        assert wait_for(lambda: "twin" not in watcher.services(), 15), "token still up after SIGTERM"
        _out, err = proc.communicate(timeout=15)
    assert proc.returncode == 0, err
    assert "effective config" in err and "twin stopped" in err


def test_a_key_flood_and_a_nested_payload_are_counted_drops_and_the_table_stays_bounded() -> None:
    port = free_tcp_port()
    env = child_env(port, listen=True, extra={"HDT_SKELETON_STALE_S": "30", "HDT_TWIN_MAX_STREAMS": "20"})
    proc = spawn(["-m", "hdt_service.cli", "serve", "twin", "--status-interval", "0.5"], env)
    try:
        with Bus(node_settings(port)) as bus:
            _wait_alive(bus)
            pub_t = time.time_ns()
            for i in range(100):
                bus.session.put(bus.keys.skeleton(f"t{i}"), s.encode(samples.skeleton(pub_t, track=f"t{i}")))
            bus.session.put(bus.keys.skeleton("deep"), b"[" * 5000)
            snap = _snapshot_when(bus, lambda sn: sn.valid + sum(sn.drops.values()) == 101)
    finally:
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=15)
    assert len(snap.streams) == 20
    assert snap.drops == {"stream_limit": 80, "too_deep": 1}
    assert "Traceback" not in err and "RecursionError" not in err


@pytest.mark.parametrize(("args", "extra"), [(["--status-interval", "0"], {}),
                                             ([], {"HDT_TWIN__STATUS_INTERVAL_S": "0"})], ids=["flag", "env"])
def test_a_zero_status_interval_is_one_line_and_exit_2_not_a_busy_loop(args, extra) -> None:
    env = child_env(free_tcp_port(), listen=True, extra=extra)
    proc = spawn(["-m", "hdt_service.cli", "serve", "twin", *args], env)
    _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert err.strip().count("\n") == 0 and err.startswith("error: ") and "status_interval_s" in err
