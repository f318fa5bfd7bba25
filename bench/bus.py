"""Benchmark of the twin bus: skeleton messages between two processes over Zenoh on loopback, peer mode.

``python bench/bus.py [--quick] [--json PATH]`` prints a table; the full run
writes ``docs/benchmarks/bus.md`` and ``docs/benchmarks/bus.png``.

This process is the subscriber (and the listening peer); a child process
(this script with ``--role pub``) publishes ``hdt.skeleton/1`` messages on
``hdt/bench/human/0/skeleton``. Each message carries ``t_ns`` = the wall clock
just before it is built, encoded and validated; the subscriber takes the wall
clock again when its handler runs, after Zenoh, the drop-oldest queue, decoding
and validation. Both processes read the same clock, so that difference is the
one-way latency of the whole typed stack.

* latency: a fixed rate (1 kHz), hdt's bus with and without Zenoh's ``express``
  (no batching), and raw Zenoh (pre-encoded bytes, no validation on either
  side, latency taken in the Zenoh callback) as the floor;
* throughput: flat out, messages per second at the subscriber's handler, with
  ``congestion="block"`` (lossless: the publisher waits) and with Zenoh's
  default ``drop`` (messages lost on the way are counted, not hidden).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import DOCS, machine_info, markdown_table, parse_args, write_outputs
from hdt_service.config import Settings
from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus, Delivery
from hdt_service.twin.testing import endpoint, free_tcp_port

CELL = "bench"
WARMUP = 200
TARGET_P99_US = 1000.0
TARGET_RATE = 10_000.0


# ---------------------------------------------------------------- publisher --
def publisher_main(argv: list[str]) -> int:
    """The child process: publish ``--n`` skeletons at ``--rate`` Hz (0: flat out) once the subscriber matches."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--role")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--n", type=int, required=True)
    ap.add_argument("--rate", type=float, default=0.0)
    ap.add_argument("--stack", choices=["hdt", "raw"], default="hdt")
    ap.add_argument("--express", type=int, default=0)
    ap.add_argument("--congestion", choices=["drop", "block"], default="drop")
    a = ap.parse_args(argv)
    settings = Settings(cell=CELL, zenoh_connect=[endpoint(a.port)], zenoh_listen=[], zenoh_multicast_scouting=False)
    proto = samples.skeleton(0)
    with Bus(settings, service="bench-pub") as bus:
        pub = bus.publisher(bus.keys.skeleton("0"), congestion=a.congestion, express=bool(a.express))
        if not pub.wait_matched(20.0):
            sys.stderr.write("no subscriber matched\n")
            return 1
        time.sleep(0.2)
        # raw Zenoh: a plain publisher with the same options, bytes only, no validation
        cc = zenoh.CongestionControl.BLOCK if a.congestion == "block" else zenoh.CongestionControl.DROP
        raw_put = bus.session.declare_publisher(pub.key, congestion_control=cc, express=bool(a.express)).put
        period = 1.0 / a.rate if a.rate > 0 else 0.0
        start = time.perf_counter()
        for i in range(a.n):
            if period:
                wait = start + i * period - time.perf_counter()
                if wait > 0.0002:
                    time.sleep(wait - 0.0001)
                while time.perf_counter() < start + i * period:  # spin the last 100 µs: sleep overshoots
                    pass
            msg = s.Skeleton(
                t_ns=time.time_ns(), seq=i, track="0", joints=proto.joints, confidence=proto.confidence,
                camera=proto.camera,
            )  # fmt: skip
            if a.stack == "hdt":
                pub.put(msg)
            else:
                raw_put(s.encode(msg))
        elapsed = time.perf_counter() - start
        time.sleep(0.5)  # let the tail leave before the session closes
    sys.stdout.write(json.dumps({"sent": a.n, "send_s": elapsed}) + "\n")
    return 0


# --------------------------------------------------------------- subscriber --
class Sink:
    """Collects (seq, latency ns, handler time ns) of every skeleton; ``done`` once ``n`` arrived."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.seq = np.full(n, -1, dtype=np.int64)
        self.lat_ns = np.zeros(n, dtype=np.int64)
        self.t_ns = np.zeros(n, dtype=np.int64)
        self.count = 0
        self.done = threading.Event()

    def add(self, seq: int, t_sent: int, now: int) -> None:
        i = self.count
        if i < self.n:
            self.seq[i], self.lat_ns[i], self.t_ns[i] = seq, now - t_sent, now
            self.count = i + 1
            if self.count == self.n:
                self.done.set()


def run_case(port: int, bus: Bus, *, n: int, rate: float, stack: str, express: bool, congestion: str) -> dict:
    """One publisher child against this process's subscriber; returns latency / rate statistics."""
    sink = Sink(n)
    if stack == "hdt":

        def on_message(d: Delivery) -> None:
            sink.add(d.message.seq, d.message.t_ns, time.time_ns())

        sub = bus.subscribe(bus.keys.skeleton("0"), on_message, expected=s.Skeleton, queue_size=1 << 16)
        close = sub.close
        stats = sub.stats
    else:
        raw: list[tuple[int, bytes]] = []

        def on_sample(sample) -> None:  # raw Zenoh: time and keep the bytes, decode after the run
            raw.append((time.time_ns(), sample.payload.to_bytes()))
            if len(raw) == n:
                sink.done.set()

        zsub = bus.session.declare_subscriber(bus.keys.skeleton("0"), on_sample)
        close = zsub.undeclare
        stats = dict
    cmd = [sys.executable, __file__, "--role", "pub", "--port", str(port), "--n", str(n), "--rate", str(rate),
           "--stack", stack, "--express", str(int(express)), "--congestion", congestion]  # fmt: skip
    child = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if child.returncode != 0:
        raise RuntimeError(f"publisher failed: {child.stderr[-2000:]}")
    pub_info = json.loads(child.stdout.strip().splitlines()[-1])
    sink.done.wait(5.0)
    close()
    if stack == "raw":
        for t_recv, payload in raw:
            m = s.decode(payload, s.Skeleton)
            sink.add(m.seq, m.t_ns, t_recv)
    return summarize(sink, pub_info, stats())


def summarize(sink: Sink, pub_info: dict, sub_stats: dict) -> dict:
    k = sink.count
    keep = sink.seq[:k] >= WARMUP
    lat_us = sink.lat_ns[:k][keep] / 1e3
    t = sink.t_ns[:k]
    rate = (k - 1) / ((t[-1] - t[0]) / 1e9) if k > 1 and t[-1] > t[0] else float("nan")
    out = {
        "sent": pub_info["sent"],
        "received": k,
        "lost": pub_info["sent"] - k,
        "send_rate": pub_info["sent"] / pub_info["send_s"],
        "recv_rate": rate,
        "drops": sub_stats.get("drops", {}),
        "lat_us": lat_us,
    }
    if lat_us.size:
        out.update({f"p{q}": float(np.percentile(lat_us, q)) for q in (50, 90, 99, 99.9)})
        out["max"] = float(lat_us.max())
        out["mean"] = float(lat_us.mean())
    return out


# --------------------------------------------------------------------- main --
def cases(quick: bool) -> list[dict[str, Any]]:
    n_lat, n_thr = (2_000, 20_000) if quick else (10_000, 100_000)
    return [
        {"name": "latency hdt 1 kHz", "n": n_lat, "rate": 1000.0, "stack": "hdt", "express": False,
         "congestion": "drop"},
        {"name": "latency hdt 1 kHz express", "n": n_lat, "rate": 1000.0, "stack": "hdt", "express": True,
         "congestion": "drop"},
        {"name": "latency raw zenoh 1 kHz", "n": n_lat, "rate": 1000.0, "stack": "raw", "express": False,
         "congestion": "drop"},
        {"name": "throughput hdt block", "n": n_thr, "rate": 0.0, "stack": "hdt", "express": False,
         "congestion": "block"},
        {"name": "throughput hdt drop", "n": n_thr, "rate": 0.0, "stack": "hdt", "express": False,
         "congestion": "drop"},
        {"name": "throughput raw zenoh block", "n": n_thr, "rate": 0.0, "stack": "raw", "express": False,
         "congestion": "block"},
    ]  # fmt: skip


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for r in results:
        if r["name"].startswith("latency") and r["lat_us"].size:
            x = np.sort(r["lat_us"])
            ax.plot(x, np.arange(1, x.size + 1) / x.size, label=r["name"])
    ax.axvline(TARGET_P99_US, color="k", ls="--", lw=1, label="target p99 1 ms")
    ax.axhline(0.99, color="grey", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("one-way latency, µs (log)")
    ax.set_ylabel("fraction of messages")
    ax.set_title("hdt.skeleton/1 between two processes, loopback, 1 kHz")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> int:
    if "--role" in sys.argv:
        return publisher_main(sys.argv[1:])
    args = parse_args(__doc__.splitlines()[0])
    machine = machine_info(("eclipse-zenoh", "msgspec"))
    load_before = os.getloadavg()
    port = free_tcp_port()
    settings = Settings(cell=CELL, zenoh_listen=[endpoint(port)], zenoh_connect=[], zenoh_multicast_scouting=False)
    results = []
    with Bus(settings, service="bench-sub", hub=True) as bus:
        for c in cases(args.quick):
            r = run_case(port, bus, **{k: v for k, v in c.items() if k != "name"})
            r["name"] = c["name"]
            results.append(r)
            print(f"{c['name']}: received {r['received']}/{r['sent']}, p50 {r.get('p50', float('nan')):.0f} µs, "
                  f"p99 {r.get('p99', float('nan')):.0f} µs, {r['recv_rate']:,.0f} msg/s", flush=True)  # fmt: skip
    load_after = os.getloadavg()
    payload_bytes = len(s.encode(samples.skeleton(time.time_ns())))
    body = report(results, payload_bytes, load_before, load_after, args.quick)
    print(body)
    plain = [{k: v for k, v in r.items() if k != "lat_us"} for r in results]
    out = {"results": plain, "payload_bytes": payload_bytes, "loadavg_before": load_before, "loadavg_after": load_after}
    if not args.quick:
        plot(results, DOCS / "bus.png")
    write_outputs("bus", args, out, body, machine)
    return 0


def report(results: list[dict], payload_bytes: int, load_before, load_after, quick: bool) -> str:
    lat_rows = [
        {"case": r["name"], "messages": r["received"], "lost": r["lost"], "p50 µs": r["p50"], "p90 µs": r["p90"],
         "p99 µs": r["p99"], "p99.9 µs": r["p99.9"], "max µs": r["max"], "p99 / target": r["p99"] / TARGET_P99_US}
        for r in results if r["name"].startswith("latency")
    ]  # fmt: skip
    thr_rows = [
        {"case": r["name"], "sent": r["sent"], "received": r["received"], "lost": r["lost"],
         "publisher msg/s": r["send_rate"], "subscriber msg/s": r["recv_rate"],
         "subscriber / target": r["recv_rate"] / TARGET_RATE, "subscriber drops": r["drops"] or "none"}
        for r in results if r["name"].startswith("throughput")
    ]  # fmt: skip
    shared = max(load_before[0], load_after[0]) > 0.5
    return (
        f"Skeleton messages (`hdt.skeleton/1`, {payload_bytes} bytes of JSON) from a publisher process to a "
        "subscriber process over Zenoh on loopback (`tcp/127.0.0.1`, peer mode, multicast scouting off). "
        "Latency = subscriber wall clock in the handler (after Zenoh, the queue, decoding and validation) minus "
        "`t_ns` set by the publisher before building, encoding and validating the message; the first "
        f"{WARMUP} messages are warm-up. Targets: p99 <= 1 ms, >= 10,000 msg/s.\n\n"
        "## Latency at a fixed rate\n\n" + markdown_table(lat_rows) + "\n"
        "## Throughput flat out\n\n" + markdown_table(thr_rows) + "\n"
        "`block`: the publisher waits when Zenoh's queue is full, nothing is lost; `drop` (Zenoh's default, "
        "what latest-value streams use): samples the link cannot take are dropped and counted in `lost`.\n\n"
        f"Load average (1 min) before / after: {load_before[0]:.2f} / {load_after[0]:.2f}"
        + (" - the machine was shared with other work during this run, so tails are pessimistic." if shared else ".")
        + ("\n\n![latency CDF](bus.png)\n" if not quick else "\n")
    )


if __name__ == "__main__":
    raise SystemExit(main())
