#!/usr/bin/env python3
"""Replay a recording made by record.py onto the bus at its original timing (standalone: needs only eclipse-zenoh).

Every line's payload is published on its key; the gaps between lines follow
the recorded receive times (divided by --speed). With --restamp, payloads that
are JSON objects with an integer "t_ns" get it shifted by the replay's clock
offset, so a live twin sees them as fresh rather than as old as the recording.

    python replay.py run.jsonl --connect tcp/127.0.0.1:7447 [--speed 1] [--loop] [--restamp]
"""

from __future__ import annotations

import argparse
import base64
import json
import sys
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


def read_lines(path: str) -> list[tuple[str, int, bytes]]:
    """``(key, t_ns, payload)`` of every line; exits with the line number on a malformed line."""
    out = []
    with open(path, encoding="utf-8") as f:
        for n, text in enumerate(f, start=1):
            if not text.strip():
                continue
            try:
                line = json.loads(text)
                payload = (
                    line["payload"].encode("utf-8") if "payload" in line else base64.b64decode(line["payload_b64"])
                )
                out.append((str(line["key"]), int(line["t_ns"]), payload))
            except (ValueError, KeyError, TypeError, AttributeError) as e:
                sys.exit(f"{path}:{n}: not a recording line ({e!r})")
    if not out:
        sys.exit(f"{path}: empty recording")
    return out


def restamp(payload: bytes, shift_ns: int) -> bytes:
    try:
        msg = json.loads(payload)
    except ValueError:
        return payload
    if not isinstance(msg, dict) or not isinstance(msg.get("t_ns"), int):
        return payload
    msg["t_ns"] += shift_ns
    return json.dumps(msg, separators=(",", ":")).encode()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", help="JSON-lines file written by record.py")
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447", help="Zenoh endpoint(s), comma-separated")
    ap.add_argument("--mode", choices=["peer", "client"], default="peer", help="client: through a zenoh router")
    ap.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    ap.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    ap.add_argument("--restamp", action="store_true", help="shift each message's t_ns to the replay clock")
    ap.add_argument("--wait", type=float, default=5.0, help="seconds to wait for a peer before starting")
    args = ap.parse_args()
    if args.speed <= 0:
        sys.exit("--speed must be > 0")
    lines = read_lines(args.recording)
    t0 = lines[0][1]
    sent = 0
    with open_session(args.connect, args.mode) as session:
        deadline = time.monotonic() + args.wait
        while not (session.info.peers_zid() or session.info.routers_zid()) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.5)  # connected: give the subscribers' declarations a moment to arrive
        publishers: dict[str, zenoh.Publisher] = {}
        try:
            while True:
                start_wall, start = time.time_ns(), time.perf_counter()
                for key, t_ns, payload in lines:
                    delay = start + (t_ns - t0) / 1e9 / args.speed - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                    if args.restamp:
                        payload = restamp(payload, start_wall - t0)
                    if key not in publishers:
                        publishers[key] = session.declare_publisher(key)
                    publishers[key].put(payload)
                    sent += 1
                if not args.loop:
                    break
        except KeyboardInterrupt:
            pass
        time.sleep(0.2)  # let the last samples leave before the session closes
    print(f"replayed {sent} samples from {args.recording}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
