#!/usr/bin/env python3
"""Record everything published under hdt/** to a JSON-lines file (standalone: needs only eclipse-zenoh).

Each line is {"key": ..., "t_ns": <receive time, integer ns since the epoch>,
"payload": "<the payload as UTF-8 text>"}; a payload that is not UTF-8 is
stored as "payload_b64" (base64) instead, so every byte on the bus is kept.
Replay the file with replay.py (or `hdt replay rec:FILE`).

    python record.py --connect tcp/127.0.0.1:7447 --out run.jsonl [--duration 60] [--count 1000]
"""

from __future__ import annotations

import argparse
import base64
import json
import queue
import signal
import sys
import threading
import time

import zenoh


def open_session(connect: str, mode: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps([e for e in connect.split(",") if e]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if mode == "peer":
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    return zenoh.open(conf)


def record_line(key: str, t_ns: int, payload: bytes) -> str:
    line: dict = {"key": key, "t_ns": t_ns}
    try:
        line["payload"] = payload.decode("utf-8")
    except UnicodeDecodeError:
        line["payload_b64"] = base64.b64encode(payload).decode("ascii")
    return json.dumps(line, ensure_ascii=False) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447", help="Zenoh endpoint(s), comma-separated")
    ap.add_argument("--mode", choices=["peer", "client"], default="peer", help="client: through a zenoh router")
    ap.add_argument("--out", required=True, help="JSON-lines file to write")
    ap.add_argument("--key", default="hdt/**", help="key expression to record")
    ap.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: until Ctrl-C)")
    ap.add_argument("--count", type=int, default=0, help="stop after this many samples (0: no limit)")
    args = ap.parse_args()

    # Unbounded on purpose: a recorder keeps every sample; the main loop drains it at disk speed.
    samples: queue.SimpleQueue = queue.SimpleQueue()
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    def on_sample(sample: zenoh.Sample) -> None:  # Zenoh thread: timestamp and hand over only
        if sample.kind == zenoh.SampleKind.PUT:
            samples.put((str(sample.key_expr), time.time_ns(), sample.payload.to_bytes()))

    written = 0
    deadline = time.monotonic() + args.duration if args.duration > 0 else float("inf")
    with open(args.out, "w", encoding="utf-8") as out, open_session(args.connect, args.mode) as session:
        session.declare_subscriber(args.key, on_sample)
        print(f"recording {args.key} to {args.out}", file=sys.stderr, flush=True)
        while not stop.is_set() and time.monotonic() < deadline and (args.count == 0 or written < args.count):
            try:
                key, t_ns, payload = samples.get(timeout=0.1)
            except queue.Empty:
                continue
            out.write(record_line(key, t_ns, payload))
            written += 1
            if written % 100 == 0:
                out.flush()
    print(f"recorded {written} samples to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
