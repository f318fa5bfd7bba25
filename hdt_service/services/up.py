"""``hdt up``: the services of one cell as separate processes, from one command, kept running.

The topology of ``docker/compose.yaml`` without containers: a Zenoh router (``hdt serve router``, the
one process that listens: ``tcp/127.0.0.1:<port>``) and every service a Zenoh client of it
(``HDT_ZENOH_MODE=client``, ``HDT_ZENOH_CONNECT``), each ``hdt serve <service>`` as its own process.

* **Restarts**: a child that exits while ``hdt up`` runs is started again after a back-off that doubles
  from :attr:`Supervisor.backoff_s` to :attr:`Supervisor.backoff_max_s` and goes back to the start once a
  child has stayed up :attr:`Supervisor.stable_s`; the router is one of them (the clients reconnect).
* **Logs**: every line a child writes (stdout and stderr) is printed as ``<service> | <line>``.
* **Stop**: SIGINT / SIGTERM (Ctrl-C) stop the services first (SIGTERM, their clean shutdown), the router
  last; a child still running after :attr:`Supervisor.kill_after_s` is killed.
* **The API token**: one for the whole run (``HDT_API_TOKEN``, else generated here and printed with the
  dashboard link), so a restarted API keeps the token its users hold.

:class:`Supervisor` is the process manager (no Zenoh, no hdt imports: tests drive it with any command);
:func:`plan` turns the service names into :class:`Child` specs.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TextIO

log = logging.getLogger("hdt.up")
REPO = Path(__file__).resolve().parents[2]
DEMO_CLIP = REPO / "pose_data" / "demo"
SERVICES = ("twin", "perception", "planner", "simtwin", "api", "objects", "camera")
"""What ``--services`` accepts. ``camera`` publishes the bundled clip's 2D keypoints as a camera would
(``hdt replay ... --keypoints-only --loop``), for perception to lift when no camera of your own does."""
OBJECTS_RATE_HZ = 10.0
"""Depth frames per second of the object estimator under ``hdt up`` and ``hdt demo`` (each a MuJoCo render
plus an estimate or tracking update). Six demo runs each, measured as docs/objects.md says: at 5 Hz the
task's target lagged the moving cube by 10.5-13.0 mm (median per run), at 10 Hz by 7.3-8.6 mm, with the
summaries' keypoints-to-command p99 no worse (30-99 ms against 46-133 ms)."""
DEFAULT_SERVICES = ("twin", "perception", "planner", "simtwin", "api")
"""What ``hdt up`` runs without ``--services`` (plus ``objects`` where ``hdt serve objects`` exists)."""


class UpError(ValueError):
    """``hdt up`` cannot start as asked; the message says why (a bad service name, ...)."""


@dataclass
class Child:
    """One supervised process: ``argv`` run with ``env`` (added to this process's environment).

    Attributes:
        name: the log prefix and the name in messages.
        argv: the full command line.
        env: variables set for the child on top of ``os.environ``.
        last: stopped after every other child (the router).
        nice: added to the child's niceness (a recorder that must not take CPU from the real-time loop).
    """

    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    last: bool = False
    nice: int = 0
    proc: subprocess.Popen | None = None
    started: float = 0.0
    restarts: int = 0
    backoff: float = 0.0
    next_start: float = 0.0


class Supervisor:
    """Start every child, restart those that die (with back-off), stop all on :meth:`stop`.

    Args:
        children: the processes, started in order (the router first).
        out: where the prefixed log lines go (default ``sys.stdout``).
        backoff_s, backoff_max_s: the first and the longest wait before a restart, seconds.
        stable_s: a child up this long has its back-off reset.
        kill_after_s: how long a stopping child gets before SIGKILL, seconds.
        before_start: called with each child's name before it is started (the first time only), e.g. to
            wait for the router to listen.
    """

    def __init__(self, children: Sequence[Child], out: TextIO | None = None, *, backoff_s: float = 0.5,
                 backoff_max_s: float = 10.0, stable_s: float = 30.0, kill_after_s: float = 10.0,
                 before_start: Callable[[str], None] | None = None) -> None:  # fmt: skip
        names = [c.name for c in children]
        if len(set(names)) != len(names):
            raise UpError(f"service names must be unique, got {names}")
        self.children = list(children)
        self.out = out if out is not None else sys.stdout
        self.backoff_s, self.backoff_max_s = backoff_s, backoff_max_s
        self.stable_s, self.kill_after_s = stable_s, kill_after_s
        self.before_start = before_start
        self.width = max((len(n) for n in names), default=1)
        self._out_lock = threading.Lock()
        self._pumps: list[threading.Thread] = []
        self.stopping = threading.Event()

    # -- output -------------------------------------------------------------
    def say(self, name: str, line: str) -> None:
        """Print ``line`` as ``<name> | <line>`` (one writer at a time)."""
        with self._out_lock:
            self.out.write(f"{name:<{self.width}} | {line.rstrip()}\n")
            self.out.flush()

    def _pump(self, name: str, stream: IO[str]) -> None:
        with contextlib.suppress(ValueError, OSError):  # the pipe closes with the child
            for line in stream:
                self.say(name, line)

    # -- processes ----------------------------------------------------------
    def _start(self, child: Child) -> None:
        env = {**os.environ, **child.env}
        # Its own session: a Ctrl-C in the terminal reaches `hdt up` only, which stops the children in order.
        child.proc = subprocess.Popen(child.argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, text=True, bufsize=1, start_new_session=True,
                                      preexec_fn=(lambda n=child.nice: os.nice(n)) if child.nice else None)  # fmt: skip
        child.started = time.monotonic()
        pump = threading.Thread(target=self._pump, args=(child.name, child.proc.stdout), daemon=True,
                                name=f"hdt-up {child.name}")  # fmt: skip
        pump.start()
        self._pumps.append(pump)
        log.debug("started %s (pid %d): %s", child.name, child.proc.pid, " ".join(child.argv))

    def start(self) -> None:
        """Start every child in order."""
        for child in self.children:
            if self.stopping.is_set():
                return
            if self.before_start is not None:
                self.before_start(child.name)
            self._start(child)
            self.say("up", f"started {child.name} (pid {child.proc.pid})")

    def poll(self) -> None:
        """Restart the children that died, each after its back-off (call it periodically)."""
        now = time.monotonic()
        for child in self.children:
            if self.stopping.is_set():
                return
            p = child.proc
            if p is not None and p.poll() is None:
                if now - child.started >= self.stable_s:
                    child.backoff = 0.0
                continue
            if p is not None:  # just died: schedule the restart
                code = p.returncode
                child.proc = None
                child.backoff = self.backoff_s if child.backoff == 0 else min(2 * child.backoff, self.backoff_max_s)
                child.next_start = now + child.backoff
                self.say("up", f"{child.name} exited with status {code}; restarting in {child.backoff:.1f} s")
            elif now >= child.next_start:
                child.restarts += 1
                self._start(child)
                self.say("up", f"restarted {child.name} (pid {child.proc.pid}, restart {child.restarts})")

    def pid(self, name: str) -> int | None:
        """The pid of child ``name`` now (None while it is down)."""
        for c in self.children:
            if c.name == name and c.proc is not None and c.proc.poll() is None:
                return c.proc.pid
        return None

    def run(self, stop: threading.Event, interval_s: float = 0.1) -> None:
        """Start all, keep them running until ``stop`` is set, then stop all."""
        try:
            self.start()
            while not stop.wait(interval_s):
                self.poll()
        finally:
            self.stop()

    def stop(self) -> None:
        """SIGTERM the services (then the ``last`` ones: the router), wait, SIGKILL what is left."""
        self.stopping.set()
        for group in ([c for c in self.children if not c.last], [c for c in self.children if c.last]):
            running = [c for c in group if c.proc is not None and c.proc.poll() is None]
            for c in running:
                with contextlib.suppress(ProcessLookupError):
                    c.proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + self.kill_after_s
            for c in running:
                try:
                    c.proc.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    self.say("up", f"{c.name} did not stop within {self.kill_after_s:.0f} s: killed")
                    c.proc.kill()
                    c.proc.wait()
                self.say("up", f"stopped {c.name} (status {c.proc.returncode})")
        for pump in self._pumps:
            pump.join(timeout=2.0)


# ----------------------------------------------------------------- plan ---


def hdt_argv(*args: str) -> list[str]:
    """``hdt <args>`` run by this interpreter (works in a venv that is not on PATH)."""
    return [sys.executable, "-m", "hdt_service.cli", *args]


def objects_available() -> bool:
    """Whether this build has ``hdt serve objects`` (the object estimator's service module)."""
    from importlib.util import find_spec

    return find_spec("hdt_service.services.objects") is not None


def parse_services(text: str | None) -> list[str]:
    """``--services a,b,c`` -> names in :data:`SERVICES` (order kept, duplicates dropped); :class:`UpError` else."""
    if text is None:
        return [*DEFAULT_SERVICES, *(["objects"] if objects_available() else [])]
    names = list(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    bad = [n for n in names if n not in SERVICES]
    if bad or not names:
        raise UpError(f"--services: {', '.join(bad) or 'nothing given'}: choose from {','.join(SERVICES)}")
    if "objects" in names and not objects_available():
        raise UpError("--services: objects: this build has no `hdt serve objects` yet")
    return names


def service_argv(name: str, clip: Path = DEMO_CLIP) -> list[str]:
    """The ``hdt`` command line of service ``name`` (perception and the camera use the bundled clip's camera, the
    object estimator the bundled cell's objects, ``<clip>/objects/objects.toml``)."""
    cams = str(clip / "cameras.json")
    if name == "perception":  # the clip's cell has its floor at FLOOR_Z: perception stands the worker on it
        from hdt_service.sim.human import FLOOR_Z

        return hdt_argv("serve", "perception", "--cameras-file", cams, "--placement", "floor-scale", "--floor-z",
                        str(FLOOR_Z))  # fmt: skip
    if name == "objects":  # the simulated cell's cube, seen in the simulation twin's bench depth camera
        return hdt_argv("serve", "objects", "--objects", str(clip / "objects" / "objects.toml"), "--source",
                        "simtwin:bench", "--rate", str(OBJECTS_RATE_HZ))  # fmt: skip
    if name == "camera":
        return hdt_argv("replay", f"h36m:{clip / 'data_3d_h36m.npz'}", "--subject", "W04", "--action",
                        "PickPlace 00", "--camera", "0", "--keypoints-only", "--cameras-file", cams, "--loop",
                        "--wait", "60")  # fmt: skip
    return hdt_argv("serve", name)


def plan(services: Sequence[str], port: int, *, cell: str | None = None, api_token: str | None = None,
         extra_env: dict[str, str] | None = None) -> list[Child]:  # fmt: skip
    """The router on ``tcp/127.0.0.1:<port>`` and each of ``services`` as its client, in start order."""
    endpoint = f"tcp/127.0.0.1:{port}"
    common = {"HDT_ZENOH_MULTICAST_SCOUTING": "false", **({"HDT_CELL": cell} if cell else {}), **(extra_env or {})}
    client = {**common, "HDT_ZENOH_MODE": "client", "HDT_ZENOH_CONNECT": endpoint, "HDT_ZENOH_LISTEN": ""}
    children = [Child("router", hdt_argv("serve", "router"),
                      {**common, "HDT_ZENOH_LISTEN": endpoint, "HDT_ZENOH_CONNECT": ""}, last=True)]  # fmt: skip
    order = [n for n in ("twin", "simtwin", "perception", "objects", "planner", "api", "camera") if n in services]
    # with the object estimator running, the task's target comes from its estimates (perception alone)
    estimated = {"simtwin": {"HDT_SIMTWIN__OBJECTS": "estimated"}, "planner": {"HDT_PLANNER__OBJECTS": "estimated"}}
    for name in order:
        env = dict(client)
        if "objects" in services:
            env.update(estimated.get(name, {}))
        if name == "api" and api_token:
            env["HDT_API_TOKEN"] = api_token
        children.append(Child(name, service_argv(name), env))
    return children


def wait_listening(port: int, timeout: float = 30.0, host: str = "127.0.0.1") -> bool:
    """Wait until something accepts TCP connections on ``host:port`` (the router is up)."""
    import socket

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            sock.settimeout(0.5)
            if sock.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.1)
    return False


def run(services: Sequence[str], port: int, stop: threading.Event, *, cell: str | None = None,
        api_port: int = 8000, out: TextIO | None = None) -> Supervisor:  # fmt: skip
    """Run ``services`` around a router on ``port`` until ``stop`` is set; returns the (stopped) supervisor."""
    token = os.environ.get("HDT_API_TOKEN") or (secrets.token_urlsafe(24) if "api" in services else None)
    extra = {"HDT_API__PORT": str(api_port)} if "api" in services else {}
    sup = Supervisor(plan(services, port, cell=cell, api_token=token, extra_env=extra), out)

    def router_first(name: str) -> None:
        if name != "router" and not wait_listening(port):
            sup.say("up", f"the router does not listen on tcp/127.0.0.1:{port} after 30 s; starting {name} anyway")

    sup.before_start = router_first
    sup.say("up", f"router tcp/127.0.0.1:{port}; services {', '.join(services)}; Ctrl-C stops all")
    if "api" in services:
        shown = token if not os.environ.get("HDT_API_TOKEN") else "<HDT_API_TOKEN>"
        sup.say("up", f"dashboard: http://127.0.0.1:{api_port}/#token={shown}")
    sup.run(stop)
    return sup


# --------------------------------------------------------------- health ---


def check_health(service: str, timeout: float = 3.0) -> tuple[bool, str]:
    """``(up, detail)`` for ``service``: its liveliness token on the bus, the router reached, or the API's /readyz.

    The bus comes from the environment's settings (``HDT_CELL``, ``HDT_ZENOH_*``), as the service's own.
    """
    if service == "api":
        import urllib.error
        import urllib.request

        url = f"http://127.0.0.1:{os.environ.get('HDT_API__PORT', '8000')}/readyz"
        try:
            with urllib.request.urlopen(url, timeout=timeout) as r:
                return r.status == 200, f"{url}: {r.status}"
        except urllib.error.HTTPError as e:
            return False, f"{url}: {e.code} {e.read()[:200].decode(errors='replace')}"
        except OSError as e:
            return False, f"{url}: {e}"
    from hdt_service.config import Settings
    from hdt_service.twin.bus import Bus

    settings = Settings()
    try:
        with Bus(settings, service="health") as bus:
            if not bus.wait_connected(timeout):
                return False, f"no Zenoh router or peer at {', '.join(settings.zenoh_connect) or 'the default'}"
            if service == "router":
                return True, "router reached"
            names = bus.alive_services(timeout=timeout)
    except Exception as e:  # zenoh.ZError: a client finds nothing listening
        return False, f"{type(e).__name__}: {e}"
    up = service in names
    return up, f"{bus.keys.alive(service)} {'is' if up else 'is not'} up (alive: {', '.join(names) or '-'})"
