"""Bus load of one cell: messages/s and bytes/s per key family, with every service running as in `hdt up`.

``python bench/cell_load.py [--quick] [--json PATH] [--seconds S]`` prints a table; the full run writes
``docs/benchmarks/cell_load.md`` (docs/deployment.md quotes it).

What runs: ``hdt serve router`` and, each a Zenoh client of it, the twin, the simulation twin, perception
(ac-hpe) lifting the bundled recorded worker's 2D keypoints (``pose_data/demo``, published at 50 Hz as the
camera would), the planner (switcher) and the API: the supervisor of ``hdt up``. A pick-and-place task is
assigned through the API, so task traffic is counted too. A raw Zenoh subscriber on ``hdt/<cell>/**``
counts every sample and its payload bytes per key family (the key with its track / object / task id as
``*``) over the measurement window, which starts 5 s after the task is assigned. Queries (the
twin snapshot, the simulation twin's render) and liveliness are not publications and are not counted.
"""

from __future__ import annotations

import io
import os
import re
import secrets
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import httpx

from bench.common import machine_info, markdown_table, parse_args, write_outputs
from hdt_service.config import Settings
from hdt_service.services import up as u
from hdt_service.twin.bus import Bus
from hdt_service.twin.ports import free_tcp_port

ID_CHUNK = re.compile(r"^(hdt/[^/]+/(?:human|object|task))/[^/]+(/.*)?$")


def family(key: str) -> str:
    """``hdt/cell0/human/3/skeleton`` -> ``hdt/<cell>/human/*/skeleton``."""
    m = ID_CHUNK.match(key)
    fam = f"{m[1]}/*{m[2] or ''}" if m else key
    return re.sub(r"^hdt/[^/]+/", "hdt/<cell>/", fam)


def measure(seconds: float, warmup_s: float = 5.0) -> dict:
    port, api_port = free_tcp_port(), free_tcp_port()
    token = secrets.token_urlsafe(16)
    db = Path(os.environ.get("TMPDIR", "/tmp")) / f"hdt-cell-load-{os.getpid()}.db"
    children = u.plan(["twin", "simtwin", "perception", "planner", "api", "camera"], port, api_token=token,
                      extra_env={"HDT_API__PORT": str(api_port), "HDT_API__DB": str(db)})  # fmt: skip
    sup = u.Supervisor(children, io.StringIO())
    sup.before_start = lambda name: None if name == "router" else u.wait_listening(port)
    stop = threading.Event()
    runner = threading.Thread(target=sup.run, args=(stop,), daemon=True)
    runner.start()
    counts: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    lock = threading.Lock()
    counting = threading.Event()

    def on_sample(sample) -> None:
        if counting.is_set():
            fam = family(str(sample.key_expr))
            with lock:
                c = counts[fam]
                c[0] += 1
                c[1] += len(sample.payload.to_bytes())

    settings = Settings(zenoh_mode="client", zenoh_connect=[f"tcp/127.0.0.1:{port}"], zenoh_listen=[])
    try:
        time.sleep(1.0)
        with Bus(settings, service="bench") as bus:
            sub = bus.session.declare_subscriber(bus.keys.everything, on_sample)
            watcher = bus.watch_alive()
            want = {"twin", "simtwin", "perception", "planner", "api", "replay"}
            deadline = time.monotonic() + 180
            while not want <= set(watcher.services()):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"services not up: {watcher.services()}")
                time.sleep(0.2)
            with httpx.Client(base_url=f"http://127.0.0.1:{api_port}",
                              headers={"Authorization": f"Bearer {token}"}) as http:  # fmt: skip
                http.post("/api/v1/tasks", json={"kind": "pick_place"}).raise_for_status()
            time.sleep(warmup_s)
            counting.set()
            t0 = time.monotonic()
            time.sleep(seconds)
            counting.clear()
            dt = time.monotonic() - t0
            sub.undeclare()
    finally:
        stop.set()
        runner.join(60)
        db.unlink(missing_ok=True)
    rows = [{"key family": fam, "messages/s": n / dt, "bytes/s": b / dt, "bytes/message": b / max(n, 1)}
            for fam, (n, b) in sorted(counts.items())]  # fmt: skip
    total = {"key family": "total", "messages/s": sum(r["messages/s"] for r in rows),
             "bytes/s": sum(r["bytes/s"] for r in rows)}  # fmt: skip
    total["bytes/message"] = total["bytes/s"] / max(total["messages/s"], 1e-9)
    return {"seconds": dt, "rows": [*rows, total]}


def main() -> None:
    import argparse

    extra = argparse.ArgumentParser(add_help=False)
    extra.add_argument("--seconds", type=float, default=None)
    known, rest = extra.parse_known_args()
    args = parse_args(__doc__.splitlines()[0], rest)
    seconds = known.seconds or (10.0 if args.quick else 30.0)
    res = measure(seconds)
    table = markdown_table(res["rows"], ["key family", "messages/s", "bytes/s", "bytes/message"])
    print(table)
    body = (f"{__doc__.split(chr(10), 2)[2]}\nMeasured over {res['seconds']:.1f} s while the task ran.\n\n"
            f"{table}")  # fmt: skip
    path = write_outputs("cell_load", args, res, body, machine_info(("eclipse-zenoh",)))
    if path:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
