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
    """One run: sent / received / lost, send and receive rates, latencies in µs after the warm-up."""
    k = sink.count
    t = sink.t_ns[:k]
    return {
        "sent": pub_info["sent"],
        "received": k,
        "lost": pub_info["sent"] - k,
        "send_rate": pub_info["sent"] / pub_info["send_s"],
        "recv_rate": (k - 1) / ((t[-1] - t[0]) / 1e9) if k > 1 and t[-1] > t[0] else float("nan"),
        "drops": sub_stats.get("drops", {}),
        "lat_us": sink.lat_ns[:k][sink.seq[:k] >= WARMUP] / 1e3,
    }


def pool(name: str, runs: list[dict]) -> dict:
    """Rounds of one case pooled: totals, percentiles over every message, and each round's p99 and rate."""
    lat = np.concatenate([r["lat_us"] for r in runs])
    drops: dict[str, int] = {}
    for r in runs:
        for k, v in r["drops"].items():
            drops[k] = drops.get(k, 0) + v
    out = {
        "name": name,
        "rounds": len(runs),
        "sent": sum(r["sent"] for r in runs),
        "received": sum(r["received"] for r in runs),
        "lost": sum(r["lost"] for r in runs),
        "send_rate": float(np.mean([r["send_rate"] for r in runs])),
        "recv_rate": float(np.mean([r["recv_rate"] for r in runs])),
        "round_recv_rates": [r["recv_rate"] for r in runs],
        "round_p99": [float(np.percentile(r["lat_us"], 99)) for r in runs if r["lat_us"].size],
        "drops": drops,
        "lat_us": lat,
    }
    if lat.size:
        out.update({f"p{q}": float(np.percentile(lat, q)) for q in (50, 90, 99, 99.9)})
        out["max"] = float(lat.max())
    return out


# --------------------------------------------------------------------- main --
def cases(quick: bool) -> tuple[int, list[dict[str, Any]]]:
    """(rounds, cases): every round runs every case once, so a busy spell on a shared machine hits all alike."""
    rounds, n_lat, n_thr = (1, 2_000, 20_000) if quick else (4, 5_000, 50_000)
    lat = {"n": n_lat, "rate": 1000.0, "congestion": "drop"}
    thr = {"n": n_thr, "rate": 0.0, "express": False}
    return rounds, [
        {"name": "latency hdt 1 kHz", **lat, "stack": "hdt", "express": False},
        {"name": "latency hdt 1 kHz express", **lat, "stack": "hdt", "express": True},
        {"name": "latency raw zenoh 1 kHz", **lat, "stack": "raw", "express": False},
        {"name": "throughput hdt block", **thr, "stack": "hdt", "congestion": "block"},
        {"name": "throughput hdt drop", **thr, "stack": "hdt", "congestion": "drop"},
        {"name": "throughput raw zenoh block", **thr, "stack": "raw", "congestion": "block"},
    ]


def cpu_costs(n: int = 20_000) -> dict[str, float]:
    """Per-message CPU time in this process, µs: what the hdt stack adds to raw Zenoh on each side."""
    from hdt_service.twin.keys import Keys, check_message_key, parse_key

    msg = samples.skeleton(time.time_ns())
    payload, key = s.encode(msg), Keys(CELL).skeleton("0")

    def timed(fn) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        return (time.perf_counter() - t0) / n * 1e6

    return {
        "encode_us": timed(lambda: s.encode(msg)),
        "encode_validate_us": timed(lambda: s.encode_checked(msg)),
        "decode_validate_us": timed(lambda: check_message_key(parse_key(key), s.decode(payload))),
    }


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, tail) = plt.subplots(1, 2, figsize=(11, 4))
    for r in results:
        if r["name"].startswith("latency") and r["lat_us"].size:
            x = np.sort(r["lat_us"])
            frac = np.arange(1, x.size + 1) / x.size
            ax.plot(x, frac, label=r["name"])
            tail.plot(x, 1.0 - frac + 1.0 / x.size, label=r["name"])
    for a in (ax, tail):
        a.axvline(TARGET_P99_US, color="k", ls="--", lw=1, label="target p99 1 ms")
        a.set_xscale("log")
        a.set_xlabel("one-way latency, µs (log)")
    ax.axhline(0.99, color="grey", ls=":", lw=1)
    ax.set_ylabel("fraction of messages <= latency")
    ax.set_title("CDF, 1 kHz")
    tail.axhline(0.01, color="grey", ls=":", lw=1)
    tail.set_yscale("log")
    tail.set_ylabel("fraction of messages > latency (log)")
    tail.set_title("tail")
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
    rounds, plan = cases(args.quick)
    runs: dict[str, list[dict]] = {c["name"]: [] for c in plan}
    with Bus(settings, service="bench-sub", hub=True) as bus:
        for k in range(rounds):
            for c in plan:
                r = run_case(port, bus, **{key: v for key, v in c.items() if key != "name"})
                runs[c["name"]].append(r)
                p99 = float(np.percentile(r["lat_us"], 99)) if r["lat_us"].size else float("nan")
                print(f"round {k + 1}/{rounds} {c['name']}: received {r['received']}/{r['sent']}, "
                      f"p99 {p99:.0f} µs, {r['recv_rate']:,.0f} msg/s", flush=True)  # fmt: skip
    results = [pool(name, rs) for name, rs in runs.items()]
    load_after = os.getloadavg()
    costs = cpu_costs(2_000 if args.quick else 20_000)
    payload_bytes = len(s.encode(samples.skeleton(time.time_ns())))
    body = report(results, costs, payload_bytes, load_before, load_after, args.quick)
    print(body)
    plain = [{k: v for k, v in r.items() if k != "lat_us"} for r in results]
    out = {"results": plain, "cpu_costs_us": costs, "payload_bytes": payload_bytes, "loadavg_before": load_before,
           "loadavg_after": load_after}  # fmt: skip
    if not args.quick:
        plot(results, DOCS / "bus.png")
    write_outputs("bus", args, out, body, machine)
    return 0


def report(results: list[dict], costs: dict, payload_bytes: int, load_before, load_after, quick: bool) -> str:
    lat_rows = [
        {"case": r["name"], "messages": r["received"], "lost": r["lost"], "p50 µs": r["p50"], "p90 µs": r["p90"],
         "p99 µs": r["p99"], "p99.9 µs": r["p99.9"], "max µs": r["max"],
         "p99 per round µs": " / ".join(f"{v:.0f}" for v in r["round_p99"]), "p99 / target": r["p99"] / TARGET_P99_US}
        for r in results if r["name"].startswith("latency")
    ]  # fmt: skip
    thr_rows = [
        {"case": r["name"], "sent": r["sent"], "received": r["received"], "lost": r["lost"],
         "publisher msg/s": r["send_rate"], "subscriber msg/s": r["recv_rate"],
         "per round msg/s": " / ".join(f"{v:,.0f}" for v in r["round_recv_rates"]),
         "subscriber / target": r["recv_rate"] / TARGET_RATE, "subscriber drops": r["drops"] or "none"}
        for r in results if r["name"].startswith("throughput")
    ]  # fmt: skip
    shared = max(load_before[0], load_after[0]) > 0.5
    by = {r["name"]: r for r in results}
    hdt, raw = by["latency hdt 1 kHz"], by["latency raw zenoh 1 kHz"]
    reading = (
        f"hdt / raw Zenoh at 1 kHz: p50 {hdt['p50'] / raw['p50']:.2f}x (+{hdt['p50'] - raw['p50']:.0f} µs), "
        f"p99 {hdt['p99'] / raw['p99']:.2f}x. CPU per message in one process: encode "
        f"{costs['encode_us']:.1f} µs, encode + validate (publisher) {costs['encode_validate_us']:.1f} µs, "
        f"decode + validate + key check (subscriber) {costs['decode_validate_us']:.1f} µs; the rest of the "
        "median difference is the hand-off from Zenoh's callback thread to the subscriber's worker thread "
        "(one more thread wake-up, which a loaded machine delays). Throughput: hdt's subscriber is bounded by "
        "its single validating worker; raw Zenoh does no validation.\n\n"
    )
    return (
        f"Skeleton messages (`hdt.skeleton/1`, {payload_bytes} bytes of JSON) from a publisher process to a "
        "subscriber process over Zenoh on loopback (`tcp/127.0.0.1`, peer mode, multicast scouting off). "
        "Latency = subscriber wall clock in the handler (after Zenoh, the queue, decoding and validation) minus "
        "`t_ns` set by the publisher before building, encoding and validating the message; the first "
        f"{WARMUP} messages of each run are warm-up. The cases run in {results[0]['rounds']} interleaved round(s); "
        "percentiles pool every message of a case. Targets: p99 <= 1 ms, >= 10,000 msg/s.\n\n"
        "## Latency at a fixed rate\n\n" + markdown_table(lat_rows) + "\n"
        "## Throughput flat out\n\n" + markdown_table(thr_rows) + "\n"
        "`block`: the publisher waits when Zenoh's queue is full, nothing is lost; `drop` (Zenoh's default, "
        "what latest-value streams use): samples the link cannot take are dropped and counted in `lost`.\n\n"
        "## Reading the numbers\n\n"
        + reading
        + f"Load average (1 min) before / after: {load_before[0]:.2f} / {load_after[0]:.2f}"
        + (" - the machine was shared with other work during this run, so tails are pessimistic." if shared else ".")
        + ("\n\n![latency CDF](bus.png)\n" if not quick else "\n")
    )


if __name__ == "__main__":
    raise SystemExit(main())
