"""An independent subscriber (zenoh + jsonschema + the exported files, no hdt code) validates what hdt publishes."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.schema_export import DEFAULT_OUT
from hdt_service.twin.testing import child_env, free_tcp_port, hub_settings, spawn, wait_for

T0 = 1_700_000_000_000_000_000

# Runs in its own process; importing hdt_service there would fail on purpose.
CONSUMER = textwrap.dedent("""
    import json, sys, pathlib, queue
    sys.modules["hdt_service"] = None
    import jsonschema, zenoh
    schema_dir, endpoint, expected = pathlib.Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    validators = {}
    for f in schema_dir.glob("*.schema.json"):
        doc = json.loads(f.read_text())
        validators[doc["properties"]["schema"]["enum"][0]] = jsonschema.Draft202012Validator(doc)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    inbox = queue.Queue()
    with zenoh.open(conf) as session:
        session.declare_subscriber("hdt/**", lambda smp: inbox.put((str(smp.key_expr), smp.payload.to_bytes())))
        print("ready", flush=True)
        for _ in range(expected):
            key, payload = inbox.get(timeout=30)
            msg = json.loads(payload)
            errors = [e.message for e in validators[msg["schema"]].iter_errors(msg)]
            print(json.dumps({"key": key, "schema": msg["schema"], "errors": errors}), flush=True)
""")


def test_an_outside_subscriber_validates_every_published_message_with_the_exported_schemas(tmp_path: Path) -> None:
    port = free_tcp_port()
    msgs = [m for seq in range(2) for m in samples.every_message(T0 + seq, seq=seq)]
    with Bus(hub_settings(port), hub=True) as bus:
        consumer = spawn(["-c", CONSUMER, str(DEFAULT_OUT), f"tcp/127.0.0.1:{port}", str(len(msgs))],
                         child_env(port, listen=False), cwd=tmp_path)  # fmt: skip
        assert consumer.stdout.readline().strip() == "ready"
        pubs = [bus.publisher(bus.keys.for_message(m), congestion="block") for m in msgs]
        assert wait_for(lambda: all(p.wait_matched(0.01) for p in pubs), 15)
        for pub, msg in zip(pubs, msgs, strict=True):
            pub.put(msg)
        out, err = consumer.communicate(timeout=60)
    assert consumer.returncode == 0, err
    lines = [json.loads(ln) for ln in out.splitlines()]
    assert [ln["schema"] for ln in lines] == [s.msg_schema(m) for m in msgs]
    assert [ln for ln in lines if ln["errors"]] == []
