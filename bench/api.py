"""Benchmark of the API: many websocket clients of the live twin, and the task API at a fixed request rate.

``python bench/api.py [--quick] [--json PATH]`` prints a table; the full run writes
``docs/benchmarks/api.md``.

Three processes, as in use: this one is the cell (a hub bus publishing a worker skeleton, the robot
state, the plan, the safety state and the scene at 30 Hz, as perception, the simulation twin and the
planner would), ``hdt serve api`` is the server (its own process, the store on disk), and a load
process (this script with ``--role ws`` / ``--role tasks``) is the clients.

* websockets: N clients of ``/ws/twin?rate=30`` for S seconds (full: 50 clients, 60 s); a frame's
  age = the client's wall clock on receipt minus the frame's ``t_ns`` (when the server built the
  snapshot), so it holds the server's queueing and sending and the client's own delay. Run twice:
  without and with one more client that connects and never reads (a stalled client); the second run
  must not raise the others' age. Targets: no client starved, p99 age <= 100 ms.
* task API: requests at a fixed rate (200/s; 50 % assignments, 30 % reads of one task, 10 % lists,
  10 % cancellations), sent on schedule whether or not earlier ones came back (open loop) by a minimal
  keep-alive HTTP/1.1 client (httpx costs the load process more CPU than the server spends); latency is
  from the scheduled send to the response. Once with ``synchronous=normal`` (the default), once with
  ``full`` (an fsync per commit), each on a fresh server and store. Target: p99 <= 20 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import REPO, machine_info, markdown_table, parse_args, write_outputs
from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import free_tcp_port, hub_settings

TOKEN = "bench-token"
TARGET_AGE_P99_MS = 100.0
TARGET_TASK_P99_MS = 20.0
T_NS = re.compile(r'"t_ns":(\d+)')


# ------------------------------------------------------------------ load side --
async def _ws_client(url: str, seconds: float, ages: list[float], counts: list[int], i: int) -> None:
    import websockets

    async with websockets.connect(url, max_size=16 << 20) as ws:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                frame = await asyncio.wait_for(ws.recv(), left)
            except TimeoutError:
                break
            m = T_NS.search(frame, 0, 120)
            ages.append((time.time_ns() - int(m.group(1))) / 1e6)
            counts[i] += 1


async def _stalled(url: str, seconds: float) -> None:
    import websockets

    ws = await websockets.connect(url, max_queue=1, close_timeout=0.1)  # never reads
    await asyncio.sleep(seconds + 1.0)
    ws.transport.abort()


async def ws_load(base: str, clients: int, rate: float, seconds: float, stall: bool) -> dict[str, Any]:
    url = f"{base.replace('http://', 'ws://')}/ws/twin?rate={rate}"
    ages: list[float] = []
    counts = [0] * clients
    jobs = [_ws_client(url, seconds, ages, counts, i) for i in range(clients)]
    if stall:
        jobs.append(_stalled(url, seconds))
    await asyncio.gather(*jobs)
    return {"ages_ms": ages, "counts": counts}


class _Http:
    """A minimal HTTP/1.1 keep-alive client (asyncio streams, pre-built requests): a load generator cheap
    enough that, on a shared 2-core machine, it measures the server rather than itself (httpx costs about
    a millisecond of CPU per request, more than the server spends)."""

    def __init__(self, host: str, port: int, size: int) -> None:
        self.host, self.port, self.size = host, port, size
        self.pool: asyncio.Queue = asyncio.Queue()

    async def open(self) -> None:
        for _ in range(self.size):
            reader, writer = await asyncio.open_connection(self.host, self.port)
            writer.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.pool.put_nowait((reader, writer))

    async def request(self, method: str, path: str, body: bytes = b"", token: str | None = None) -> tuple[int, bytes]:
        reader, writer = await self.pool.get()
        try:
            head = f"{method} {path} HTTP/1.1\r\nHost: {self.host}\r\nContent-Length: {len(body)}\r\n"
            if body:
                head += "Content-Type: application/json\r\n"
            if token:
                head += f"Authorization: Bearer {token}\r\n"
            writer.write(head.encode() + b"\r\n" + body)
            status = int((await reader.readline()).split()[1])
            length = 0
            while (line := await reader.readline()) not in (b"\r\n", b""):
                if line[:15].lower() == b"content-length:":
                    length = int(line[15:])
            return status, await reader.readexactly(length)
        finally:
            self.pool.put_nowait((reader, writer))

    async def close(self) -> None:
        while not self.pool.empty():
            _, writer = self.pool.get_nowait()
            writer.close()


async def task_load(base: str, rps: float, seconds: float, seed: int = 0) -> dict[str, Any]:
    rng = random.Random(seed)
    host, port = base.removeprefix("http://").rsplit(":", 1)
    http = _Http(host, int(port), 64)
    await http.open()
    ids: list[str] = []
    lat: dict[str, list[float]] = {"assign": [], "get": [], "list": [], "cancel": []}
    late: list[float] = []
    errors: dict[str, int] = {}
    new_id = re.compile(rb'"id":"(t[0-9a-f]+)"')
    for _ in range(20):  # warm-up, and tasks to read
        ids.append(new_id.search((await http.request("POST", "/api/v1/tasks", b'{"kind":"pick_place"}', TOKEN))[1])
                   .group(1).decode())  # fmt: skip

    async def one(op: str, due: float) -> None:
        await asyncio.sleep(max(0.0, due - time.perf_counter()))
        late.append((time.perf_counter() - due) * 1e3)
        if op == "assign":
            body = json.dumps({"kind": rng.choice(["pick_place", "drawer_open"]), "priority": rng.randrange(10)})
            status, data = await http.request("POST", "/api/v1/tasks", body.encode(), TOKEN)
            if status == 201:
                ids.append(new_id.search(data).group(1).decode())
        elif op == "get":
            status, _ = await http.request("GET", f"/api/v1/tasks/{rng.choice(ids)}")
        elif op == "list":
            status, _ = await http.request("GET", "/api/v1/tasks?limit=20&state=queued")
        else:
            status, _ = await http.request("POST", f"/api/v1/tasks/{rng.choice(ids)}/cancel", token=TOKEN)
        lat[op].append((time.perf_counter() - due) * 1e3)
        if status >= 400 and not (op == "cancel" and status == 409):
            errors[f"{op} {status}"] = errors.get(f"{op} {status}", 0) + 1

    t0 = time.perf_counter() + 0.2
    n = int(rps * seconds)
    ops = rng.choices(["assign", "get", "list", "cancel"], weights=[50, 30, 10, 10], k=n)
    await asyncio.gather(*(one(op, t0 + i / rps) for i, op in enumerate(ops)))
    await http.close()
    return {"latency_ms": lat, "late_ms": late, "errors": errors, "requests": n}


def load_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--role", choices=["ws", "tasks"], required=True)
    ap.add_argument("--url", required=True)
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--stall", action="store_true")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    if a.role == "ws":
        res = asyncio.run(ws_load(a.url, a.clients, a.rate, a.seconds, a.stall))
    else:
        res = asyncio.run(task_load(a.url, a.rate, a.seconds))
    a.out.write_text(json.dumps(res))
    return 0


# ------------------------------------------------------------------ cell side --
class Cell:
    """The cell's publishers at 30 Hz on the hub (a walking worker, robot, plan, safety, scene)."""

    def __init__(self, hub: Bus, rate: float = 30.0) -> None:
        self.hub, self.rate, self.stop = hub, rate, threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        seq = 0
        while not self.stop.wait(1.0 / self.rate):
            t = time.time_ns()
            for msg in samples.every_message(t, seq):
                if isinstance(msg, s.Skeleton):
                    msg = samples.skeleton(t, seq, offset=(1.0 + 0.2 * np.sin(seq / 30), 0.0, 0.0))
                if not isinstance(msg, s.Task | s.TaskProgress | s.Keypoints2D | s.RobotCommand):
                    self.hub.publish(msg)
            seq += 1


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _run_load(url: str, out: Path, *args: str) -> tuple[dict, float, float]:
    cmd = [sys.executable, __file__, "--url", url, "--out", str(out), *args]
    t0 = time.monotonic()
    subprocess.run(cmd, check=True, timeout=600)
    return json.loads(out.read_text()), t0, time.monotonic()


def _pct(v: list[float] | np.ndarray, q: float) -> float:
    return float(np.percentile(np.asarray(v), q)) if len(v) else float("nan")


def _metric(url: str, name: str) -> dict[str, float]:
    import httpx

    out = {}
    for line in httpx.get(f"{url}/metrics", timeout=10).text.splitlines():
        if line.startswith(name + "{"):
            labels, value = line[len(name):].rsplit(" ", 1)
            out[labels] = float(value)
    return out


class Server:
    """``hdt serve api`` in its own process on a fresh store under ``work`` (``synchronous``: the store's mode)."""

    def __init__(self, work: Path, hub_port: int, synchronous: str) -> None:
        self.port = free_tcp_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.db = work / f"api-{synchronous}.db"
        env = {**os.environ, "HDT_API_TOKEN": TOKEN, "HDT_ZENOH_MULTICAST_SCOUTING": "false",
               "HDT_LOG_LEVEL": "WARNING", "HDT_API__SYNCHRONOUS": synchronous}  # fmt: skip
        self.log = (work / f"server-{synchronous}.log").open("w")
        self.proc = subprocess.Popen([sys.executable, "-m", "hdt_service.cli", "serve", "api", "--port", str(self.port),
                                      "--db", str(self.db), "--connect", f"tcp/127.0.0.1:{hub_port}"], env=env,
                                     cwd=REPO, stdout=subprocess.DEVNULL, stderr=self.log)  # fmt: skip
        _wait_ready(self.url, self.proc)

    def cpu_s(self) -> float:
        return _cpu_s(self.proc.pid)

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()


def main() -> int:
    if "--role" in sys.argv:
        return load_main(sys.argv[1:])
    args = parse_args(__doc__.splitlines()[0])
    machine = machine_info(("fastapi", "uvicorn", "websockets", "httpx"))
    clients, ws_s, task_s = (10, 5.0, 5.0) if args.quick else (50, 60.0, 30.0)
    work = REPO / "runs" / "bench-api" / time.strftime("%Y%m%d-%H%M%S")  # on the disk, not a tmpfs
    work.mkdir(parents=True, exist_ok=True)
    hub_port = free_tcp_port()
    load_before = os.getloadavg()
    results: dict[str, Any] = {"clients": clients, "ws_seconds": ws_s, "task_seconds": task_s}
    with Bus(hub_settings(hub_port), service="bench-cell", hub=True) as hub:
        cell = Cell(hub)
        cell.thread.start()
        try:
            for synchronous in ("normal", "full"):
                server = Server(work, hub_port, synchronous)
                try:
                    if synchronous == "normal":
                        _ws_runs(server, work, clients, ws_s, results)
                    cpu0 = server.cpu_s()
                    res, t0, t1 = _run_load(server.url, work / "tasks.json", "--role", "tasks", "--rate", "200",
                                            "--seconds", str(task_s))  # fmt: skip
                    results[f"tasks {synchronous}"] = _task_summary(res, (server.cpu_s() - cpu0) / (t1 - t0))
                    print(f"tasks ({synchronous}): {results[f'tasks {synchronous}']}", flush=True)
                finally:
                    server.stop()
        finally:
            cell.stop.set()
    results["loadavg_before"], results["loadavg_after"] = load_before, os.getloadavg()
    results["fsync_ms"] = _fsync_latency(work)
    shutil.rmtree(work, ignore_errors=True)
    body = report(results)
    print(body)
    write_outputs("api", args, results, body, machine)
    return 0


def _ws_runs(server: Server, work: Path, clients: int, seconds: float, results: dict[str, Any]) -> None:
    for name, extra in (("ws", []), ("ws + stalled", ["--stall"])):
        cpu0 = server.cpu_s()
        res, t0, t1 = _run_load(server.url, work / "ws.json", "--role", "ws", "--clients", str(clients), "--rate",
                                "30", "--seconds", str(seconds), *extra)  # fmt: skip
        results[name] = _ws_summary(res, seconds, 30.0, (server.cpu_s() - cpu0) / (t1 - t0))
        print(f"{name}: {results[name]}", flush=True)
    results["ws_dropped"] = _metric(server.url, "hdt_api_ws_dropped_total")


def _fsync_latency(work: Path, n: int = 200) -> dict[str, float]:
    """This disk's fsync of a 4 KiB append, what ``synchronous=full`` pays on every write."""
    lat = []
    with (work / "fsync.bin").open("ab") as f:
        for _ in range(n):
            f.write(b"x" * 4096)
            f.flush()
            t = time.perf_counter()
            os.fsync(f.fileno())
            lat.append((time.perf_counter() - t) * 1e3)
            time.sleep(0.005)
    return {"p50": _pct(lat, 50), "p99": _pct(lat, 99), "max": max(lat)}


def _wait_ready(url: str, server: subprocess.Popen) -> None:
    import httpx

    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise RuntimeError(f"hdt serve api exited with {server.returncode}")
        try:
            if httpx.get(f"{url}/readyz", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise RuntimeError("hdt serve api did not become ready within 60 s")


def _ws_summary(res: dict, seconds: float, rate: float, server_cpu: float) -> dict[str, Any]:
    ages, counts = np.asarray(res["ages_ms"]), np.asarray(res["counts"])
    return {"frames": int(counts.sum()), "expected_per_client": int(seconds * rate),
            "min_per_client": int(counts.min()), "median_per_client": float(np.median(counts)),
            "p50_ms": _pct(ages, 50), "p99_ms": _pct(ages, 99),
            "max_ms": float(ages.max()) if ages.size else float("nan"), "server_cpu": server_cpu}  # fmt: skip


def _task_summary(res: dict, server_cpu: float) -> dict[str, Any]:
    every = [v for vs in res["latency_ms"].values() for v in vs]
    rows = {op: {"requests": len(v), "p50_ms": _pct(v, 50), "p99_ms": _pct(v, 99), "max_ms": max(v, default=0.0)}
            for op, v in res["latency_ms"].items()}  # fmt: skip
    return {"requests": res["requests"], "p50_ms": _pct(every, 50), "p99_ms": _pct(every, 99),
            "max_ms": max(every, default=0.0), "late_p99_ms": _pct(res["late_ms"], 99), "errors": res["errors"],
            "by_op": rows, "server_cpu": server_cpu}  # fmt: skip


def report(r: dict[str, Any]) -> str:
    ws_rows = [{"run": name, "clients": f"{r['clients']}" + (" + 1 stalled" if "stalled" in name else ""),
                "frames": v["frames"], "per client min / median / expected":
                f"{v['min_per_client']} / {v['median_per_client']:.0f} / {v['expected_per_client']}",
                "age p50 ms": v["p50_ms"], "age p99 ms": v["p99_ms"], "age max ms": v["max_ms"],
                "p99 / target": v["p99_ms"] / TARGET_AGE_P99_MS, "server CPU (cores)": v["server_cpu"]}
               for name, v in ((n, r[n]) for n in ("ws", "ws + stalled"))]  # fmt: skip
    task_rows = []
    for mode in ("normal", "full"):
        t = r[f"tasks {mode}"]
        for op, v in [*t["by_op"].items(), ("all", {"requests": t["requests"], "p50_ms": t["p50_ms"],
                                                    "p99_ms": t["p99_ms"], "max_ms": t["max_ms"]})]:  # fmt: skip
            task_rows.append({"synchronous": mode, "requests": op, "count": v["requests"], "p50 ms": v["p50_ms"],
                              "p99 ms": v["p99_ms"], "max ms": v["max_ms"],
                              "server CPU (cores)": t["server_cpu"] if op == "all" else ""})  # fmt: skip
    a, b, tn, tf = r["ws"], r["ws + stalled"], r["tasks normal"], r["tasks full"]
    worst = max(a["p99_ms"], b["p99_ms"])
    starved = min(a["min_per_client"] / a["expected_per_client"], b["min_per_client"] / b["expected_per_client"]) < 0.9
    dropped = ", ".join(f"{k} {v:.0f}" for k, v in r["ws_dropped"].items()) or "none"
    shared = max(r["loadavg_before"][0], r["loadavg_after"][0]) > 1.0
    fs = r["fsync_ms"]
    met = lambda ok: "met" if ok else "NOT met"  # noqa: E731
    verdict = (
        f"- {r['clients']} clients at 30 Hz: p99 age {a['p99_ms']:.1f} ms without and {b['p99_ms']:.1f} ms with the "
        f"stalled client (target <= {TARGET_AGE_P99_MS:.0f} ms: {met(worst <= TARGET_AGE_P99_MS)}); "
        + ("a client got under 90 % of its frames" if starved else "no client starved (each got at least 90 % of "
           "its frames)")
        + f"; frames dropped for slow clients (drop-oldest, `/metrics`): {dropped}.\n"
        f"- Task API at 200 requests/s, store on disk, `synchronous=normal` (the default: acknowledged writes "
        f"survive kill -9): p99 {tn['p99_ms']:.1f} ms (target <= {TARGET_TASK_P99_MS:.0f} ms: "
        f"{met(tn['p99_ms'] <= TARGET_TASK_P99_MS)}), errors: {tn['errors'] or 'none'}. With `synchronous=full` "
        f"(they survive a power cut too: an fsync per commit, the writes in flight sharing one; this disk's "
        f"fsync: p50 {fs['p50']:.1f} ms, p99 "
        f"{fs['p99']:.1f} ms, max {fs['max']:.1f} ms): p99 {tf['p99_ms']:.1f} ms "
        f"({met(tf['p99_ms'] <= TARGET_TASK_P99_MS)}), errors: {tf['errors'] or 'none'}. The load process "
        f"started requests up to {tn['late_p99_ms']:.1f} / {tf['late_p99_ms']:.1f} ms late (p99), counted in "
        "the latency.\n"
    )  # fmt: skip
    return (
        "`hdt serve api` in its own process, the store (SQLite, WAL) on disk; the cell published at 30 Hz on a "
        "hub bus in the benchmark's process; the clients in a third process (see the docstring of "
        "`bench/api.py`).\n\n"
        "## Websocket clients of `/ws/twin?rate=30`\n\n" + markdown_table(ws_rows) + "\n"
        "Age = client wall clock on receipt - the frame's `t_ns` (the server's snapshot time). The stalled client "
        "connects and never reads; once the socket buffers between it and the server are full, its own queue "
        "drops its oldest frames.\n\n"
        f"## Task API at 200 requests/s for {r['task_seconds']:.0f} s (open loop)\n\n" + markdown_table(task_rows)
        + "\nLatency from the scheduled send to the response; one fresh server and store per `synchronous` mode. "
        "The load process sends with a minimal keep-alive HTTP/1.1 client over 64 connections: httpx spends more "
        "CPU per request than the server does, and on this shared machine an httpx load generator measured its "
        "own backlog (seconds), not the server.\n\n"
        "## Targets\n\n" + verdict + "\n"
        + f"Load average (1 min) before / after: {r['loadavg_before'][0]:.2f} / {r['loadavg_after'][0]:.2f}"
        + (" on 2 cores - the machine was shared with other work (a PPO training among it) during this run."
           if shared else ".")
        + "\n"
    )


if __name__ == "__main__":
    sys.exit(main())
