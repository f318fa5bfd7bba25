"""A cell of hdt services as real processes around a router, for the fault, cells and whole-loop tests.

The topology of ``hdt up`` and ``docker/compose.yaml``: ``hdt serve router`` listens on a free loopback port
and every service (twin, simtwin, perception, planner, API, a camera replaying a clip's 2D keypoints) is its
own process, a Zenoh client of it, with its log in a file. The tester is a client too: :class:`Recorder`
keeps what it hears per stream with the receive time.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np

from hdt_service.config import Settings
from hdt_service.data.h36m import save_3d
from hdt_service.sim.human import standing_skeleton
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import free_tcp_port, wait_for

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "pose_data" / "demo"
CAMERAS = DEMO / "cameras.json"
TOKEN = "whole-loop-token"
WORKER_HZ = 50


def write_standing_worker(path: Path, seconds: float = 2.0) -> None:
    """A worker standing at the bench swaying 1 cm at 0.5 Hz (loops without a jump), subject W04 (the rig of
    :data:`CAMERAS`) action Stand."""
    t = np.arange(int(seconds * WORKER_HZ)) / WORKER_HZ
    sway = 0.01 * np.sin(2 * np.pi * 0.5 * t)
    frames = standing_skeleton()[None] + np.stack([0 * t, sway, 0 * t], axis=1)[:, None, :]
    save_3d(path, {"W04": {"Stand": frames.astype(np.float32)}}, joints=17)


def hdt(*args: str) -> list[str]:
    return [sys.executable, "-m", "hdt_service.cli", *args]


class Recorder:
    """What an outside subscriber of one cell hears: (receive time ns, message) per stream."""

    STREAMS = (("command", "robot_command", s.RobotCommand), ("skeleton", "skeletons", s.Skeleton),
               ("state", "robot_state", s.RobotState), ("safety", "safety", s.SafetyState),
               ("scene", "scene", s.SceneState), ("progress", "task_progresses", s.TaskProgress),
               ("plan", "plan", s.Plan), ("task", "tasks", s.Task))  # fmt: skip

    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.streams: dict[str, list[tuple[int, s.Message]]] = {}
        keys = [(name, getattr(bus.keys, attr), cls) for name, attr, cls in self.STREAMS]
        keys.append(("keypoints", f"{bus.keys.root}/human/*/keypoints2d", s.Keypoints2D))
        for name, key, cls in keys:
            self.streams[name] = []
            bus.subscribe(key, self._keep(name), expected=cls, name=f"test {name}")

    def _keep(self, name: str):
        def handler(d) -> None:
            with self.lock:
                self.streams[name].append((d.t_recv_ns, d.message))
        return handler

    def __getitem__(self, name: str) -> list[tuple[int, s.Message]]:
        with self.lock:
            return list(self.streams[name])

    def count(self, name: str) -> int:
        with self.lock:
            return len(self.streams[name])

    def last(self, name: str) -> s.Message | None:
        with self.lock:
            items = self.streams[name]
            return items[-1][1] if items else None

    def events(self, task: str | None = None) -> list[str]:
        return [m.event for _, m in self["progress"] if task is None or m.id == task]


class Cell:
    """The processes of one cell (``HDT_CELL=cell``) around a router on ``port``; see the module docstring.

    Args:
        tmp: folder for logs and the API's store.
        port: the router's port (one router for several cells: pass the same port, ``router=False``).
        cell: the cell name.
        clip: a Human3.6M-format 3D clip the camera replays as 2D keypoints through :data:`CAMERAS`
            (``subject``, ``action``) for perception to lift, or None for no camera; with ``lift=False`` the
            clip's skeletons themselves (moved by ``offset``, "x,y,z" metres), without perception.
        planner: extra ``hdt serve planner`` options.
    """

    def __init__(self, tmp: Path, port: int, *, cell: str = "cell0", router: bool = True,
                 clip: Path | None = None, subject: str = "W04", action: str = "Stand",
                 planner: tuple[str, ...] = ("--controller", "mpc"), api: bool = True,
                 simtwin_seed: int = 0, lift: bool = True, offset: str = "0,0,0") -> None:  # fmt: skip
        self.tmp, self.port, self.cell = tmp, port, cell
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.api_port = free_tcp_port() if api else None
        self.env = {**os.environ, "HDT_CELL": cell, "HDT_ZENOH_MULTICAST_SCOUTING": "false",
                    "HDT_ZENOH_MODE": "client", "HDT_ZENOH_CONNECT": self.endpoint, "HDT_ZENOH_LISTEN": "",
                    "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}  # fmt: skip
        self.argv: dict[str, list[str]] = {}
        if router:
            self.argv["router"] = hdt("serve", "router", "--listen", self.endpoint)
        self.argv["twin"] = hdt("serve", "twin")
        self.argv["simtwin"] = hdt("serve", "simtwin", "--command-timeout", "0.3", "--seed", str(simtwin_seed))
        self.argv["planner"] = hdt("serve", "planner", "--rate", "50", *planner)
        if clip is not None and lift:
            self.argv["perception"] = hdt("serve", "perception", "--cameras-file", str(CAMERAS))
            self.argv["camera"] = hdt("replay", f"h36m:{clip}", "--subject", subject, "--action", action,
                                      "--camera", "0", "--keypoints-only", "--cameras-file", str(CAMERAS),
                                      "--rate", str(WORKER_HZ), "--loop", "--wait", "60")  # fmt: skip
        elif clip is not None:  # the recorded skeletons themselves (source "replay"), without perception
            self.argv["camera"] = hdt("replay", f"h36m:{clip}", "--subject", subject, "--action", action,
                                      "--rate", str(WORKER_HZ), "--loop", "--wait", "60", "--offset", offset)
        if api:
            self.argv["api"] = hdt("serve", "api", "--port", str(self.api_port), "--db", str(tmp / f"{cell}.db"),
                                   "--token", TOKEN)  # fmt: skip
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.bus: Bus | None = None
        self.rec: Recorder | None = None

    # -- processes ---------------------------------------------------------
    def start(self, name: str) -> subprocess.Popen:
        log = self.logs.setdefault(name, self.tmp / f"{self.cell}-{name}.log")
        with open(log, "a") as f:
            env = self.env
            if name == "router":
                env = {**env, "HDT_ZENOH_MODE": "peer", "HDT_ZENOH_CONNECT": ""}
            self.procs[name] = subprocess.Popen(self.argv[name], env=env, stdout=f, stderr=subprocess.STDOUT,
                                                stdin=subprocess.DEVNULL)  # fmt: skip
        return self.procs[name]

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        p = self.procs[name]
        if p.poll() is None:
            p.send_signal(sig)
        p.wait(20)

    def up(self, timeout: float = 180.0) -> None:
        """Start the router (if this cell owns one), then every service and the tester; wait for every token."""
        if "router" in self.argv and ("router" not in self.procs or self.procs["router"].poll() is not None):
            self.start("router")
            assert wait_listening(self.port, 30), self.log("router")
        for name in self.argv:
            if name != "router":
                self.start(name)
        self.bus = Bus(self.settings(), service="tester")
        self.rec = Recorder(self.bus)
        self.watcher = self.bus.watch_alive()
        want = {"replay" if n == "camera" else n for n in self.argv if n != "router"}
        ok = wait_for(lambda: want <= set(self.watcher.services()) or self.dead() is not None, timeout)
        dead = self.dead()
        assert ok and dead is None, f"up: {self.watcher.services()}, dead: {dead}\n{self.log(dead)}"

    def settings(self) -> Settings:
        return Settings(cell=self.cell, zenoh_mode="client", zenoh_connect=[self.endpoint], zenoh_listen=[])

    def dead(self) -> str | None:
        """The name of a process that exited, if any."""
        return next((n for n, p in self.procs.items() if p.poll() is not None), None)

    def log(self, name: str | None) -> str:
        if name is None or name not in self.logs:
            return ""
        return self.logs[name].read_text(errors="replace")[-3000:]

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
        order = [n for n in self.procs if n != "router"] + (["router"] if "router" in self.procs else [])
        for name in order:
            p = self.procs[name]
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for name in order:
            try:
                self.procs[name].wait(20)
            except subprocess.TimeoutExpired:
                self.procs[name].kill()
                self.procs[name].wait()

    # -- the API -----------------------------------------------------------
    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.api_port}"

    def http(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10.0)

    def api_ready(self) -> bool:
        try:
            return httpx.get(f"{self.url}/readyz", timeout=2.0).status_code == 200
        except httpx.HTTPError:
            return False

    def assign(self, kind: str = "pick_place") -> str:
        with self.http() as c:
            r = c.post("/api/v1/tasks", json={"kind": kind})
            assert r.status_code in (200, 201), r.text
            return r.json()["id"]

    def task(self, task_id: str) -> dict:
        with self.http() as c:
            r = c.get(f"/api/v1/tasks/{task_id}")
            assert r.status_code == 200, r.text
            return r.json()

    # -- what the robot does ----------------------------------------------
    def moving(self) -> bool:
        cmd = self.rec.last("command")
        return cmd is not None and cmd.mode != "stop"


def wait_listening(port: int, timeout: float, host: str = "127.0.0.1") -> bool:
    import socket

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as sock:
            sock.settimeout(0.2)
            if sock.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.02)
    return False
