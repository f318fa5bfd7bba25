"""A subscription's decode-validate-dispatch path, fed (key, payload bytes) in-process: no Zenoh, no threads.

Fuzzed payloads (hypothesis) go through :func:`~hdt_service.twin.schema.decode` and through a
:class:`~hdt_service.twin.dispatch.SampleDispatcher` into a :class:`~hdt_service.twin.state.TwinState`
(what ``hdt serve twin`` does); each drop reason has a test of its own.
"""

from __future__ import annotations

import copy
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hdt_service.config import Settings
from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.dispatch import Delivery, SampleDispatcher
from hdt_service.twin.keys import Keys
from hdt_service.twin.state import TwinState

MAX_PAYLOAD = 4096
T0 = 1_700_000_000_000_000_000

BASES = [json.loads(s.encode(m)) for m in samples.every_message(T0)]
STREAM_KEYS = [f"hdt/cell0/{k}" for k in ("human/0/skeleton", "human/0/keypoints2d", "object/cup-1/pose",
               "robot/state", "robot/command", "plan", "safety", "task/pick-1")]  # fmt: skip
ODD_KEYS = ["hdt/cell0/robot/arm", "hdt/cell0/human/1/skeleton", "hdt/cell0/object/x/pose", "hdt/cell0/zzz"]
SKELETON_KEY = STREAM_KEYS[0]

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


@st.composite
def mutated_message(draw) -> bytes:
    """A valid example message with one random edit (or none), as JSON text."""
    obj = copy.deepcopy(draw(st.sampled_from(BASES)))
    op = draw(st.sampled_from(["keep", "set", "delete", "add", "nan", "inf", "joints", "schema", "truncate"]))
    field = draw(st.sampled_from(sorted(obj)))
    if op == "set":
        obj[field] = draw(json_values)
    elif op == "delete":
        del obj[field]
    elif op == "add":
        obj[draw(st.text(min_size=1, max_size=8))] = draw(json_values)
    elif op == "joints" and "joints" in obj:
        obj["joints"] = obj["joints"][: draw(st.integers(0, 20))]
    elif op == "schema":
        obj["schema"] = draw(st.sampled_from([b["schema"] for b in BASES] + ["hdt.skeleton/9", "", 3]))
    text = json.dumps(obj)
    if op in ("nan", "inf"):
        text = text.replace("1.0", "NaN" if op == "nan" else "Infinity", 1).replace("0.0", "-1e999", 1)
    if op == "truncate":
        text = text[: draw(st.integers(0, len(text)))]
    return text.encode()


payloads = st.one_of(
    mutated_message(),
    st.binary(max_size=256),
    json_values.map(lambda v: json.dumps(v).encode()),
    st.integers(MAX_PAYLOAD + 1, 3 * MAX_PAYLOAD).map(lambda n: b"[" + b"1," * (n // 2) + b"1]"),
    st.integers(s.MAX_NESTING - 2, 3000).map(lambda n: b"[" * n + b"]" * n),
)
keys = st.sampled_from(STREAM_KEYS) | st.sampled_from(ODD_KEYS)
fuzz = settings(max_examples=400, deadline=None)
fuzz_batches = settings(max_examples=200, deadline=None)  # up to 20 samples each


def dispatcher(handler=None, **kw) -> tuple[SampleDispatcher, list[Delivery]]:
    got: list[Delivery] = []
    return SampleDispatcher(handler or got.append, max_payload_bytes=MAX_PAYLOAD, **kw), got


def feed(d: SampleDispatcher, key: str, payload: bytes, t_recv_ns: int = T0) -> None:
    d.receive(key, payload, t_recv_ns)
    d.drain()


def drops(d: SampleDispatcher) -> dict[str, int]:
    return d.stats()["drops"]


# ------------------------------------------------------------------- fuzz --
@fuzz
@given(payload=payloads)
def test_decode_returns_a_message_or_raises_a_message_error_with_a_known_reason(payload: bytes) -> None:
    try:
        msg = s.decode(payload)
    except s.MessageError as e:
        assert e.reason in s.DROP_REASONS
    else:
        assert isinstance(msg, s.Message)


@fuzz
@given(payload=payloads)
def test_classify_names_a_known_reason_for_any_payload_the_decoder_rejects(payload: bytes) -> None:
    try:
        s.decode(payload)
    except s.MessageError:
        pass
    else:
        return
    assert s.classify(payload, ValueError("rejected")) in s.DROP_REASONS


@fuzz_batches
@given(batch=st.lists(st.tuples(keys, payloads), max_size=20))
def test_every_fuzzed_sample_is_counted_once_and_none_as_an_internal_error(batch) -> None:
    state = TwinState.from_settings(Settings())
    d, _ = dispatcher(lambda dl: state.record(dl.key, dl.message, dl.t_recv_ns))
    for key, payload in batch:
        d.receive(key, payload, T0)
    d.drain()
    stats = d.stats()
    assert stats["received"] == len(batch)
    assert stats["valid"] + stats["dropped"] == len(batch)
    assert stats["queued"] == 0
    assert "internal_error" not in stats["drops"] and "handler_error" not in stats["drops"], stats["drops"]


@settings(max_examples=50, deadline=None)
@given(batch=st.lists(st.tuples(keys, payloads), min_size=1, max_size=20))
def test_a_valid_message_still_gets_through_after_fuzzed_ones(batch) -> None:
    d, got = dispatcher()
    for key, payload in batch:
        feed(d, key, payload)
    probe = samples.skeleton(T0, track="probe")
    feed(d, "hdt/cell0/human/probe/skeleton", s.encode(probe))
    assert got[-1].message == probe


# ------------------------------------------------------ one reason a test --
def test_a_valid_sample_is_delivered_with_its_key_time_and_size() -> None:
    d, got = dispatcher()
    payload = s.encode(samples.skeleton(T0))
    feed(d, SKELETON_KEY, payload, t_recv_ns=T0 + 5)
    assert got == [Delivery(SKELETON_KEY, samples.skeleton(T0), T0 + 5, len(payload))]
    assert d.stats() == {"received": 1, "valid": 1, "dropped": 0, "drops": {}, "queued": 0}


def test_an_oversize_payload_is_dropped_before_it_is_queued() -> None:
    d, got = dispatcher()
    d.receive(SKELETON_KEY, b"x" * (MAX_PAYLOAD + 1), T0)
    assert len(d.queue) == 0
    assert drops(d) == {"oversize": 1} and got == []


def test_a_key_outside_the_key_space_is_unknown_key() -> None:
    d, _ = dispatcher()
    feed(d, "hdt/cell0/zzz", s.encode(samples.skeleton(T0)))
    assert drops(d) == {"unknown_key": 1}


def test_without_key_checks_any_key_is_accepted() -> None:
    d, got = dispatcher(check_keys=False)
    feed(d, "hdt/cell0/zzz", s.encode(samples.skeleton(T0)))
    assert [dl.key for dl in got] == ["hdt/cell0/zzz"]


def test_a_message_whose_track_differs_from_its_key_is_key_mismatch() -> None:
    d, _ = dispatcher()
    feed(d, "hdt/cell0/human/1/skeleton", s.encode(samples.skeleton(T0, track="0")))
    assert drops(d) == {"key_mismatch": 1}


def test_a_typed_dispatcher_drops_other_message_types_as_wrong_schema() -> None:
    d, got = dispatcher(expected=s.Skeleton, check_keys=False)
    feed(d, "hdt/cell0/object/cup-1/pose", s.encode(samples.every_message(T0)[2]))
    assert drops(d) == {"wrong_schema": 1} and got == []


def test_bad_json_is_counted_with_the_decoders_reason() -> None:
    d, _ = dispatcher()
    feed(d, SKELETON_KEY, b"{not json")
    assert drops(d) == {"bad_json": 1}


@pytest.mark.parametrize("inline", [False, True], ids=["queued", "inline"])
def test_a_handler_that_raises_is_counted_and_later_samples_are_still_handled(inline: bool) -> None:
    seen: list[int] = []

    def flaky(dl: Delivery) -> None:
        if dl.message.seq == 1:
            raise RuntimeError("boom")
        seen.append(dl.message.seq)

    d, _ = dispatcher(flaky)
    for seq in range(3):
        (d.receive_inline if inline else d.receive)(SKELETON_KEY, s.encode(samples.skeleton(T0 + seq, seq=seq)), T0)
    d.drain()
    assert seen == [0, 2]
    assert drops(d) == {"handler_error": 1}


def test_a_bug_in_validation_is_an_internal_error_and_the_next_sample_is_handled(monkeypatch) -> None:
    d, got = dispatcher()
    real = s.decode
    monkeypatch.setattr(s, "decode", lambda payload, expected=None: 1 / 0 if payload == b"bug" else real(payload))
    d.receive(SKELETON_KEY, b"bug", T0)
    d.receive(SKELETON_KEY, s.encode(samples.skeleton(T0)), T0)
    d.drain()
    assert drops(d) == {"internal_error": 1}
    assert len(got) == 1


def test_a_queue_overflow_drops_the_oldest_samples_as_queue_full() -> None:
    d, got = dispatcher(queue_size=2)
    for seq in range(5):
        d.receive(SKELETON_KEY, s.encode(samples.skeleton(T0 + seq, seq=seq)), T0)
    d.drain()
    assert [dl.message.seq for dl in got] == [3, 4]
    assert drops(d) == {"queue_full": 3}
    assert d.counters.all_accounted_for()


def test_an_inline_sample_is_handled_at_once_and_nothing_is_queued() -> None:
    d, got = dispatcher()
    payload = s.encode(samples.skeleton(T0))
    d.receive_inline(SKELETON_KEY, payload, T0 + 5)
    assert got == [Delivery(SKELETON_KEY, samples.skeleton(T0), T0 + 5, len(payload))]
    assert d.stats() == {"received": 1, "valid": 1, "dropped": 0, "drops": {}, "queued": 0}


@fuzz_batches
@given(batch=st.lists(st.tuples(keys, payloads), max_size=20))
def test_inline_samples_are_counted_as_queued_ones_are_and_nothing_is_logged_on_the_callers_thread(batch) -> None:
    import logging

    queued, _ = dispatcher()
    inline, got = dispatcher()
    root = logging.getLogger()
    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append  # type: ignore[method-assign]
    root.addHandler(handler)
    try:
        for key, payload in batch:
            queued.receive(key, payload, T0)
            inline.receive_inline(key, payload, T0)
    finally:
        root.removeHandler(handler)
    queued.drain()
    assert inline.stats() == queued.stats()  # the same counts, reason by reason, and nothing left queued
    assert records == []  # drops are logged by the worker's drain, not on Zenoh's thread
    assert len(got) == inline.stats()["valid"]


def test_drain_of_an_empty_queue_handles_nothing() -> None:
    d, _ = dispatcher()
    assert d.drain(timeout=0.0) == 0


def test_a_deeply_nested_payload_is_too_deep_and_logs_no_traceback(caplog) -> None:
    d, got = dispatcher()
    with caplog.at_level("DEBUG"):
        for payload in (b"[" * 4000, b'{"a":' * 800, b'{"schema": "hdt.skeleton/1", "x": ' + b"[" * 600 + b"]" * 600):
            feed(d, SKELETON_KEY, payload)
    assert drops(d) == {"too_deep": 3} and got == []
    assert not [r for r in caplog.records if r.exc_info]


def test_brackets_inside_json_strings_do_not_count_as_nesting() -> None:
    assert s.nesting_depth(b'{"a": "' + b"[" * 100 + b'"}') == 1
    assert s.nesting_depth(b'["\\"' + b"[" * 100 + b'"]') == 1  # an escaped quote does not end the string
    assert s.nesting_depth(b'["\\\\"' + b"[" * 40 + b"]" * 40 + b"]") == 41  # an escaped backslash does


def test_every_message_and_a_snapshot_of_them_nest_within_the_limit() -> None:
    state = TwinState.from_settings(Settings())
    for m in samples.every_message(T0):
        state.record(Keys("cell0").for_message(m), m, T0)
    snap = s.encode(state.snapshot(T0, cell="cell0"))
    assert s.nesting_depth(snap) <= s.MAX_NESTING
    assert s.decode(snap, s.TwinSnapshot).streams


def test_a_new_key_past_the_twins_stream_limit_is_a_counted_drop() -> None:
    state = TwinState.from_settings(Settings(twin_max_streams=2))
    d, _ = dispatcher(lambda dl: state.record(dl.key, dl.message, dl.t_recv_ns))
    for track in ("0", "1", "2"):
        feed(d, f"hdt/cell0/human/{track}/skeleton", s.encode(samples.skeleton(T0, track=track)))
    assert drops(d) == {"stream_limit": 1} and d.stats()["valid"] == 2
