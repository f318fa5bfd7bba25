"""A burst of malformed payloads through real Zenoh into a running ``hdt serve twin``: all counted, twin alive.

The one cross-process smoke test of the drop path; the decoder and the
subscription's handler path are fuzzed in-process in ``test_twin_dispatch.py``.
"""

from __future__ import annotations

import json
import random
import signal
import time

import zenoh

from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import child_env, free_tcp_port, node_settings, spawn, wait_for

MAX_PAYLOAD = 4096
T0 = 1_700_000_000_000_000_000
SKELETON_KEY = "hdt/cell0/human/0/skeleton"
RANDOM_BYTES = 200


def malformed() -> list[tuple[str, bytes]]:
    """(key, payload) pairs, each dropped by the twin for a known reason, plus random bytes.

    The reasons, in order: bad_json, oversize, unknown_key, invalid, joint_count, non_finite (a NaN
    literal), unknown_schema, key_mismatch.
    """
    skeleton = json.loads(s.encode(samples.skeleton(T0)))
    pairs = [
        (SKELETON_KEY, b"{not json"),
        (SKELETON_KEY, b"[" + b"1," * MAX_PAYLOAD + b"1]"),
        ("hdt/cell0/zzz", s.encode(samples.skeleton(T0))),
        (SKELETON_KEY, json.dumps({**skeleton, "seq": "x"}).encode()),
        (SKELETON_KEY, json.dumps({**skeleton, "joints": skeleton["joints"][:3]}).encode()),
        (SKELETON_KEY, json.dumps({**skeleton, "joints": [[float("nan"), 0, 0], *skeleton["joints"][1:]]}).encode()),
        (SKELETON_KEY, json.dumps({**skeleton, "schema": "hdt.skeleton/9"}).encode()),
        ("hdt/cell0/human/1/skeleton", s.encode(samples.skeleton(T0))),
    ] * 25
    rng = random.Random(4)
    pairs += [(SKELETON_KEY, rng.randbytes(rng.randint(0, 300))) for _ in range(RANDOM_BYTES)]
    return pairs


def test_a_burst_of_malformed_payloads_is_all_counted_and_the_twin_keeps_running() -> None:
    port = free_tcp_port()
    env = child_env(port, listen=True, extra={"HDT_MAX_PAYLOAD_BYTES": str(MAX_PAYLOAD), "HDT_LOG_LEVEL": "WARNING"})
    proc = spawn(["-m", "hdt_service.cli", "serve", "twin"], env)
    burst = malformed()
    try:
        with Bus(node_settings(port)) as bus:
            watcher = bus.watch_alive()
            assert wait_for(lambda: "twin" in watcher.services(), 15)
            for key, payload in burst:
                bus.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

            def all_accounted_for() -> bool:  # received is counted on arrival, the rest once handled
                snap = bus.snapshot()
                return snap.received >= len(burst) and snap.received == snap.valid + sum(snap.drops.values())

            assert wait_for(all_accounted_for, 30, interval=0.05), bus.snapshot()
            snap = bus.snapshot()
            assert snap.received == len(burst)
            assert snap.valid == 0
            assert "internal_error" not in snap.drops, snap.drops
            assert {"bad_json", "oversize", "unknown_key", "invalid", "joint_count", "non_finite", "unknown_schema",
                    "key_mismatch"} <= set(snap.drops)  # fmt: skip
            assert proc.poll() is None, "the twin died"

            probe = samples.skeleton(time.time_ns(), track="probe")
            bus.publish(probe)
            assert wait_for(lambda: bus.keys.skeleton("probe") in bus.snapshot().streams, 10)
            assert bus.snapshot().streams[bus.keys.skeleton("probe")].message == probe
    finally:
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=15)
    assert proc.returncode == 0, err[-2000:]
