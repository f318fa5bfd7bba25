"""The twin's state store: latest values, age, per-stream staleness, history, snapshot."""

from __future__ import annotations

import pytest

from hdt_service.config import Settings
from hdt_service.twin import samples
from hdt_service.twin.keys import Keys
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
