#!/usr/bin/env python3
"""Query the twin's snapshot (hdt/<cell>/twin) and print it (standalone: needs only eclipse-zenoh).

The reply is one hdt.twin_snapshot/1 JSON message (docs/schemas/twin_snapshot.schema.json):
every stream's latest message with its age and staleness, and the twin's
counters of received / valid / dropped messages. Prints a table, or the raw
JSON with --json.

    python snapshot.py --connect tcp/127.0.0.1:7447 [--cell cell0] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys

import zenoh


def open_session(connect: str, mode: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps([e for e in connect.split(",") if e]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if mode == "peer":
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    return zenoh.open(conf)


def table(snap: dict) -> str:
    rows = [f"twin of cell {snap['cell']}: received {snap['received']}, valid {snap['valid']}, "
            f"dropped {snap['drops'] or 'none'}, alive {', '.join(snap['alive']) or '-'}"]  # fmt: skip
    rows.append(f"{'key':<40} {'schema':<22} {'seq':>8} {'age s':>9} {'stale':>6} {'count':>7}")
    for key, e in sorted(snap["streams"].items()):
        m = e["message"]
        rows.append(f"{key:<40} {m['schema']:<22} {m['seq']:>8} {e['age_s']:>9.3f} {e['stale']!s:>6} {e['count']:>7}")
    return "\n".join(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447", help="Zenoh endpoint(s), comma-separated")
    ap.add_argument("--mode", choices=["peer", "client"], default="peer", help="client: through a zenoh router")
    ap.add_argument("--cell", default="cell0", help="the twin's cell name")
    ap.add_argument("--json", action="store_true", help="print the raw JSON reply")
    ap.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the reply")
    args = ap.parse_args()
    with open_session(args.connect, args.mode) as session:
        replies = list(session.get(f"hdt/{args.cell}/twin", timeout=args.timeout))
    if not replies:
        print(f"no twin answered on hdt/{args.cell}/twin (is `hdt serve twin` running?)", file=sys.stderr)
        return 1
    reply = replies[0]
    if reply.ok is None:
        print(f"the twin replied with an error: {reply.err.payload.to_string()}", file=sys.stderr)
        return 1
    snap = json.loads(reply.ok.payload.to_bytes())
    print(json.dumps(snap, indent=2) if args.json else table(snap))
    return 0


if __name__ == "__main__":
    sys.exit(main())
