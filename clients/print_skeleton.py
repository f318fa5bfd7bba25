#!/usr/bin/env python3
"""Print the live skeletons of an hdt twin (standalone: needs only `pip install eclipse-zenoh`).

Subscribes to hdt/<cell>/human/*/skeleton and prints one line per message:
track, sequence number, age (now - t_ns), pelvis and head positions (metres,
world frame, z up) and the mean joint confidence. Messages are JSON
(docs/schemas/skeleton.schema.json); anything else is reported and skipped.

    python print_skeleton.py --connect tcp/127.0.0.1:7447 [--cell cell0] [--count 10]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import queue
import sys
import time

import zenoh

PELVIS, HEAD = 0, 10  # H36M-17 joint indices


def open_session(connect: str, mode: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps([e for e in connect.split(",") if e]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if mode == "peer":
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    return zenoh.open(conf)


def describe(payload: bytes, now_ns: int) -> str:
    """One line about a skeleton payload (raises ValueError if it is not one)."""
    msg = json.loads(payload)
    if not isinstance(msg, dict) or msg.get("schema") != "hdt.skeleton/1":
        raise ValueError(f"not a hdt.skeleton/1 message: schema={msg.get('schema') if isinstance(msg, dict) else None}")
    joints, conf = msg["joints"], msg["confidence"]
    if len(joints) != 17 or not all(math.isfinite(c) for j in joints for c in j):
        raise ValueError("a skeleton needs 17 finite joints")
    p, h = joints[PELVIS], joints[HEAD]
    age_ms = (now_ns - msg["t_ns"]) / 1e6
    return (
        f"track {msg['track']:>4}  seq {msg['seq']:>7}  age {age_ms:8.1f} ms  "
        f"pelvis ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f})  head ({h[0]:+.3f}, {h[1]:+.3f}, {h[2]:+.3f})  "
        f"conf {sum(conf) / len(conf):.2f}  camera {msg.get('camera')}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447", help="Zenoh endpoint(s), comma-separated")
    ap.add_argument("--mode", choices=["peer", "client"], default="peer", help="client: through a zenoh router")
    ap.add_argument("--cell", default="cell0", help="the twin's cell name")
    ap.add_argument("--count", type=int, default=0, help="exit after this many skeletons (0: run until Ctrl-C)")
    args = ap.parse_args()

    inbox: queue.Queue[bytes] = queue.Queue(maxsize=1000)

    def on_sample(sample: zenoh.Sample) -> None:  # runs on a Zenoh thread: hand over, never block
        with contextlib.suppress(queue.Full):
            inbox.put_nowait(sample.payload.to_bytes())

    shown = 0
    with open_session(args.connect, args.mode) as session:
        session.declare_subscriber(f"hdt/{args.cell}/human/*/skeleton", on_sample)
        try:
            while args.count == 0 or shown < args.count:
                try:
                    payload = inbox.get(timeout=1.0)
                except queue.Empty:
                    continue
                try:
                    print(describe(payload, time.time_ns()), flush=True)
                    shown += 1
                except (ValueError, KeyError, TypeError) as e:
                    print(f"skipped a malformed message: {e}", file=sys.stderr)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
