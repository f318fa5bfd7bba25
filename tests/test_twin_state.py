"""The twin's state store: latest values, age, per-stream staleness, history, snapshot."""

from __future__ import annotations

import pytest

from hdt_service.config import Settings
from hdt_service.twin import samples
from hdt_service.twin.keys import Keys
from hdt_service.twin.schema import MessageError
from hdt_service.twin.state import NS, TwinState, stale_limits_from

K = Keys("cell0")
T = 1_700_000_000_000_000_000


def _state(**kw) -> TwinState:
    return TwinState.from_settings(Settings(**kw))


def test_skeletons_use_the_skeleton_limit_and_other_streams_the_default() -> None:
    limits = stale_limits_from(Settings(skeleton_stale_s=0.5, stale_s=2.0, stale_limits={"robot_state": 0.2}))
    assert limits["skeleton"] == 0.5
    assert limits["object_pose"] == 2.0
    assert limits["robot_state"] == 0.2


def test_an_unknown_stream_in_the_limits_is_an_error() -> None:
    with pytest.raises(ValueError, match="unknown streams"):
        stale_limits_from(Settings(stale_limits={"skeletons": 1.0}))


def test_a_skeleton_goes_stale_after_its_limit() -> None:
    st = _state(skeleton_stale_s=0.5)
    key = K.skeleton("0")
    st.record(key, samples.skeleton(T), T)
    assert not st.is_stale(key, T + int(0.4 * NS))
    assert st.is_stale(key, T + int(0.6 * NS))
    assert st.age_s(key, T + int(0.6 * NS)) == pytest.approx(0.6)


def test_a_key_never_received_is_stale() -> None:
    assert _state().is_stale(K.skeleton("9"), T)


def test_age_from_a_clock_ahead_of_ours_is_zero_not_negative() -> None:
    st = _state()
    st.record(K.skeleton("0"), samples.skeleton(T + NS), T)
    assert st.age_s(K.skeleton("0"), T) == 0.0


def test_history_keeps_the_newest_messages_in_order() -> None:
    st = _state(twin_history=3)
    key = K.skeleton("0")
    for i in range(5):
        st.record(key, samples.skeleton(T + i, seq=i), T + i)
    assert [m.seq for m in st.history(key)] == [2, 3, 4]
    assert [m.seq for m in st.history(key, last=2)] == [3, 4]
    assert st.latest(key).seq == 4


def test_fresh_skeletons_leave_out_stale_tracks() -> None:
    st = _state(skeleton_stale_s=0.5)
    st.record(K.skeleton("old"), samples.skeleton(T, track="old"), T)
    st.record(K.skeleton("new"), samples.skeleton(T + NS, track="new"), T + NS)
    assert [sk.track for sk in st.fresh_skeletons(T + NS)] == ["new"]


def test_the_snapshot_has_every_stream_with_age_staleness_and_the_counters() -> None:
    st = _state(skeleton_stale_s=0.5, stale_s=2.0)
    for msg in samples.every_message(T):
        st.record(K.for_message(msg), msg, T)
    counters = {"received": 10, "valid": 8, "drops": {"bad_json": 2}}
    snap = st.snapshot(T + NS, cell="cell0", counters=counters, alive=["twin"])
    assert set(snap.streams) == {K.for_message(m) for m in samples.every_message(T)}
    sk = snap.streams[K.skeleton("0")]
    assert (sk.age_s, sk.stale, sk.stale_limit_s, sk.count) == (1.0, True, 0.5, 1)
    assert not snap.streams[K.robot_state].stale
    assert (snap.received, snap.valid, snap.drops, snap.alive) == (10, 8, {"bad_json": 2}, ("twin",))


# ------------------------------------------------------------ bounded --
def _flood(st: TwinState, n: int, t_ns: int, prefix: str = "t") -> None:
    for i in range(n):
        st.record(K.skeleton(f"{prefix}{i}"), samples.skeleton(t_ns, track=f"{prefix}{i}"), t_ns)


def test_a_new_key_past_the_limit_is_refused_while_every_stream_is_fresh() -> None:
    st = _state(twin_max_streams=3)
    _flood(st, 3, T)
    with pytest.raises(MessageError, match="3 fresh streams kept") as e:
        st.record(K.skeleton("extra"), samples.skeleton(T, track="extra"), T)
    assert e.value.reason == "stream_limit"
    assert st.keys() == sorted(K.skeleton(f"t{i}") for i in range(3))


def test_a_kept_key_is_still_updated_when_the_table_is_full() -> None:
    st = _state(twin_max_streams=2)
    _flood(st, 2, T)
    st.record(K.skeleton("t0"), samples.skeleton(T + 1, seq=1, track="t0"), T + 1)
    assert st.latest(K.skeleton("t0")).seq == 1


def test_a_new_key_evicts_the_stale_stream_silent_longest() -> None:
    st = _state(twin_max_streams=2, skeleton_stale_s=0.5)
    st.record(K.skeleton("a"), samples.skeleton(T, track="a"), T)
    st.record(K.skeleton("b"), samples.skeleton(T + 1, track="b"), T + 1)
    later = T + NS
    st.record(K.skeleton("c"), samples.skeleton(later, track="c"), later)
    assert st.keys() == [K.skeleton("b"), K.skeleton("c")]
    assert st.evicted == 1


def test_a_key_flood_keeps_the_table_at_its_limit() -> None:
    st = _state(twin_max_streams=50, skeleton_stale_s=0.5)
    refused = 0
    for burst in range(20):  # 20 bursts of 250 new keys, 1 s apart: older bursts go stale and make room
        for i in range(250):
            try:
                _flood(st, 1, T + burst * NS, prefix=f"b{burst}-{i}-")
            except MessageError:
                refused += 1
        assert len(st.keys()) <= 50
    assert refused == 20 * 200 and st.evicted == 19 * 50
    assert len(st.snapshot(T + 20 * NS, cell="cell0").streams) == 50


def test_a_stale_stream_silent_past_forget_after_leaves_the_snapshot() -> None:
    st = _state(twin_forget_after_s=10.0, stale_s=2.0, skeleton_stale_s=0.5)
    st.record(K.skeleton("0"), samples.skeleton(T), T)
    st.record(K.robot_state, samples.every_message(T + 9 * NS)[3], T + 9 * NS)
    assert set(st.snapshot(T + 9 * NS, cell="cell0").streams) == {K.skeleton("0"), K.robot_state}
    snap = st.snapshot(T + 11 * NS, cell="cell0")
    assert set(snap.streams) == {K.robot_state} and st.forgotten == 1


def test_a_stream_that_keeps_arriving_is_never_forgotten_even_if_its_clock_lags() -> None:
    st = _state(twin_forget_after_s=10.0)
    for k in range(30):  # the publisher's clock is an hour behind, so the stream is stale, but it is alive
        now = T + k * NS
        st.record(K.skeleton("0"), samples.skeleton(now - 3600 * NS, seq=k), now)
    assert K.skeleton("0") in st.snapshot(T + 30 * NS, cell="cell0").streams
