"""Typed publish/subscribe between two real processes over Zenoh on loopback."""

from __future__ import annotations

import subprocess
import textwrap
import threading
import time

import pytest

from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus, Delivery
from hdt_service.twin.testing import child_env, free_tcp_port, hub_settings, node_settings, spawn, wait_for

T0 = 1_700_000_000_000_000_000
REPEATS = 3

# The publishing process: every message type, REPEATS times, once a subscriber matches; then it keeps its
# session open until the test closes its stdin (so the last, raw put is not lost by closing at once).
PUBLISHER = textwrap.dedent(f"""
    import sys
    from hdt_service.config import Settings
    from hdt_service.twin import samples
    from hdt_service.twin.bus import Bus
    with Bus(Settings(), service="pub") as bus:
        for seq in range({REPEATS}):
            for msg in samples.every_message({T0} + seq, seq=seq):
                pub = bus.publisher(bus.keys.for_message(msg), congestion="block")
                assert pub.wait_matched(10.0), "no subscriber"
                pub.put(msg)
        bus.session.put(bus.keys.skeleton("0"), b"{{not json")
        sys.stdin.read()
""")


@pytest.fixture
def port() -> int:
    return free_tcp_port()


def test_every_message_type_round_trips_between_processes(port: int) -> None:
    got: list[Delivery] = []
    lock = threading.Lock()

    def on_message(d: Delivery) -> None:
        with lock:
            got.append(d)

    expected = [m for seq in range(REPEATS) for m in samples.every_message(T0 + seq, seq=seq)]
    with Bus(hub_settings(port), service="sub", hub=True) as bus:
        sub = bus.subscribe(bus.keys.everything, on_message)
        child = spawn(["-c", PUBLISHER], child_env(port, listen=False), stdin=subprocess.PIPE)
        arrived = wait_for(lambda: sub.stats()["received"] >= len(expected) + 1 or child.poll() is not None, 60)
        _out, err = child.communicate(input="", timeout=30)
        assert child.returncode == 0, err
        assert arrived and sub.stats()["received"] == len(expected) + 1, sub.stats()
        sub.wait_idle()
        stats = sub.stats()
    by_type = {}
    for d in got:
        by_type.setdefault(type(d.message), []).append(d.message)
    for cls in s.STREAM_MESSAGES:
        want = [m for m in expected if type(m) is cls]
        assert by_type[cls] == want, cls.__name__
    assert all(d.key == bus.keys.for_message(d.message) for d in got)
    assert stats["valid"] == len(expected)
    assert stats["drops"] == {"bad_json": 1}


def test_a_typed_subscription_drops_other_message_types_as_wrong_schema(port: int) -> None:
    got: list[Delivery] = []
    with Bus(hub_settings(port), service="sub", hub=True) as bus:
        sub = bus.subscribe(bus.keys.everything, got.append, expected=s.Skeleton, check_keys=False)
        with Bus(node_settings(port)) as b2:
            pub = b2.publisher(b2.keys.object_pose("cup-1"), congestion="block")
            assert pub.wait_matched(10.0)
            pub.put(samples.every_message(T0)[2])
            b2.publish(samples.skeleton(T0))
            assert wait_for(lambda: sub.stats()["received"] == 2)
        sub.wait_idle()
        assert sub.stats()["drops"] == {"wrong_schema": 1}
        assert [type(d.message) for d in got] == [s.Skeleton]


def test_an_inline_subscription_handles_samples_on_zenohs_thread_and_counts_them(port: int) -> None:
    threads: list[str] = []
    got: list[Delivery] = []

    def on_message(d: Delivery) -> None:
        threads.append(threading.current_thread().name)
        got.append(d)

    with Bus(hub_settings(port), service="sub", hub=True) as bus:
        sub = bus.subscribe(bus.keys.skeletons, on_message, expected=s.Skeleton, inline=True)
        with Bus(node_settings(port)) as b2:
            pub = b2.publisher(b2.keys.skeleton("0"), congestion="block")
            assert pub.wait_matched(10.0)
            for seq in range(3):
                pub.put(samples.skeleton(T0 + seq, seq=seq))
            b2.session.put(b2.keys.skeleton("0"), b"{not json")
            assert wait_for(lambda: sub.stats()["received"] == 4)
        assert sub.wait_idle()
        assert [d.message.seq for d in got] == [0, 1, 2]
        assert sub.stats()["drops"] == {"bad_json": 1} and sub.stats()["queued"] == 0
        assert threads and not any(name.startswith("hdt-sub") for name in threads)  # no worker thread in between


def test_publishing_an_invalid_message_raises_and_sends_nothing(port: int) -> None:
    with Bus(hub_settings(port), hub=True) as bus:
        pub = bus.publisher(bus.keys.skeleton("1"))
        with pytest.raises(s.MessageError) as e:
            pub.put(samples.skeleton(T0, track="0"))
        assert e.value.reason == "key_mismatch"
        assert pub.sent == 0


def test_a_mirror_keeps_the_latest_state_of_the_cell(port: int) -> None:
    with Bus(hub_settings(port, skeleton_stale_s=0.5), hub=True) as bus:
        state, sub = bus.mirror()
        with Bus(node_settings(port)) as b2:
            pub = b2.publisher(b2.keys.skeleton("0"), congestion="block")
            assert pub.wait_matched(10.0)
            now = time.time_ns()
            for seq in range(3):
                pub.put(samples.skeleton(now, seq=seq))
            assert wait_for(lambda: sub.stats()["valid"] == 3)
        assert state.latest(bus.keys.skeleton("0")).seq == 2
        assert [sk.seq for sk in state.fresh_skeletons(now)] == [2]
        assert state.fresh_skeletons(now + 10**9) == []
