"""10,000 fuzzed payloads against a running ``hdt serve twin``: it keeps running and counts every one."""

from __future__ import annotations

import copy
import json
import random
import signal
import time

import zenoh
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import child_env, free_tcp_port, node_settings, spawn, wait_for

TOTAL = 10_000
HYPOTHESIS_EXAMPLES = 7_000
MAX_PAYLOAD = 4096
T0 = 1_700_000_000_000_000_000

BASES = [json.loads(s.encode(m)) for m in samples.every_message(T0)]
STREAM_KEYS = [f"hdt/cell0/{k}" for k in ("human/0/skeleton", "human/0/keypoints2d", "object/cup-1/pose",
               "robot/state", "robot/command", "plan", "safety", "task/pick-1")]  # fmt: skip
ODD_KEYS = ["hdt/cell0/robot/arm", "hdt/cell0/human/1/skeleton", "hdt/cell0/object/x/pose", "hdt/cell0/zzz"]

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
)
keys = st.sampled_from(STREAM_KEYS) | st.sampled_from(ODD_KEYS)


def test_ten_thousand_fuzzed_payloads_are_all_counted_and_the_twin_keeps_running() -> None:
    port = free_tcp_port()
    env = child_env(port, listen=True, extra={"HDT_MAX_PAYLOAD_BYTES": str(MAX_PAYLOAD), "HDT_LOG_LEVEL": "WARNING"})
    proc = spawn(["-m", "hdt_service.cli", "serve", "twin"], env)
    try:
        with Bus(node_settings(port)) as bus:
            watcher = bus.watch_alive()
            assert wait_for(lambda: "twin" in watcher.services(), 15)
            block = zenoh.CongestionControl.BLOCK
            sent = 0

            @settings(max_examples=HYPOTHESIS_EXAMPLES, deadline=None, database=None, derandomize=True,
                      phases=[Phase.generate], suppress_health_check=list(HealthCheck))  # fmt: skip
            @given(key=keys, payload=payloads)
            def flood(key: str, payload: bytes) -> None:
                nonlocal sent
                bus.session.put(key, payload, congestion_control=block)
                sent += 1

            flood()
            rng = random.Random(4)
            while sent < TOTAL:  # raw bytes for the rest
                bus.session.put(rng.choice(STREAM_KEYS), rng.randbytes(rng.randint(0, 300)), congestion_control=block)
                sent += 1

            def all_accounted_for() -> bool:  # received is counted on arrival, the rest once handled
                snap = bus.snapshot()
                return snap.received >= TOTAL and snap.received == snap.valid + sum(snap.drops.values())

            assert wait_for(all_accounted_for, 60, interval=0.2), bus.snapshot()
            snap = bus.snapshot()
            assert snap.received == TOTAL
            assert "internal_error" not in snap.drops, snap.drops
            assert {"bad_json", "oversize", "unknown_key", "invalid"} <= set(snap.drops)
            assert proc.poll() is None, "the twin died"

            probe = samples.skeleton(time.time_ns(), track="probe")
            bus.publish(probe)
            assert wait_for(lambda: bus.keys.skeleton("probe") in bus.snapshot().streams, 10)
            assert bus.snapshot().streams[bus.keys.skeleton("probe")].message == probe
    finally:
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=15)
    assert proc.returncode == 0, err[-2000:]
