"""`hdt up`: the services as processes around a router; a killed child is restarted, SIGTERM stops all.

The supervisor alone on small Python children (fast, exact), then `hdt up` itself with real services
over real Zenoh: the router and the services come up as clients, a killed service comes back (its
liveliness token too), SIGTERM stops every child and `hdt up` exits 0.
"""

from __future__ import annotations

import io
import os
import re
import signal
import subprocess
import sys
import threading

import pytest

from hdt_service.config import Settings
from hdt_service.services import up as u
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import free_tcp_port, wait_for

SLEEPER = [sys.executable, "-u", "-c", "import time\nprint('hello', flush=True)\nwhile True: time.sleep(0.05)"]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_the_supervisor_prefixes_logs_restarts_a_killed_child_and_stops_all() -> None:
    out = io.StringIO()
    sup = u.Supervisor([u.Child("router", SLEEPER, last=True), u.Child("twin", SLEEPER),
                        u.Child("planner", SLEEPER)], out, backoff_s=0.2)  # fmt: skip
    stop = threading.Event()
    runner = threading.Thread(target=sup.run, args=(stop,))
    runner.start()
    try:
        assert wait_for(lambda: all(sup.pid(n) for n in ("router", "twin", "planner")), 10)
        assert wait_for(lambda: out.getvalue().count("| hello") == 3, 10), out.getvalue()
        assert re.search(r"^planner +\| hello$", out.getvalue(), re.M), out.getvalue()
        first = sup.pid("planner")
        os.kill(first, signal.SIGKILL)
        assert wait_for(lambda: sup.pid("planner") not in (None, first), 10), out.getvalue()
        assert "planner exited with status -9; restarting in 0.2 s" in out.getvalue()
        assert wait_for(lambda: out.getvalue().count("| hello") == 4, 10), out.getvalue()
        pids = [sup.pid(n) for n in ("router", "twin", "planner")]
    finally:
        stop.set()
        runner.join(30)
    assert not runner.is_alive()
    assert not any(_alive(p) for p in pids)
    lines = out.getvalue().splitlines()
    stops = [line for line in lines if "stopped " in line]
    assert stops[-1].endswith("stopped router (status -15)"), stops  # the router goes last


def test_a_child_that_keeps_dying_backs_off_longer_each_time() -> None:
    out = io.StringIO()
    dies = [sys.executable, "-c", "raise SystemExit(3)"]
    sup = u.Supervisor([u.Child("api", dies)], out, backoff_s=0.1, backoff_max_s=0.4)
    stop = threading.Event()
    runner = threading.Thread(target=sup.run, args=(stop,))
    runner.start()
    try:
        assert wait_for(lambda: out.getvalue().count("exited with status 3") >= 4, 15), out.getvalue()
    finally:
        stop.set()
        runner.join(30)
    waits = [float(w) for w in re.findall(r"restarting in ([0-9.]+) s", out.getvalue())]
    assert waits[:4] == [0.1, 0.2, 0.4, 0.4], waits


def test_bad_service_names_are_refused_naming_the_choices() -> None:
    with pytest.raises(u.UpError, match="--services: robot: choose from twin,perception"):
        u.parse_services("twin,robot")
    assert u.parse_services("planner, twin,planner") == ["planner", "twin"]


def test_the_plan_is_a_router_and_clients_of_it() -> None:
    children = u.plan(["api", "twin", "planner"], 7999, cell="cell3", api_token="t")
    assert [c.name for c in children] == ["router", "twin", "planner", "api"]
    router, *clients = children
    assert router.last and router.env["HDT_ZENOH_LISTEN"] == "tcp/127.0.0.1:7999"
    for c in clients:
        assert c.env["HDT_ZENOH_MODE"] == "client" and c.env["HDT_ZENOH_CONNECT"] == "tcp/127.0.0.1:7999"
        assert c.env["HDT_CELL"] == "cell3"
    assert clients[-1].env["HDT_API_TOKEN"] == "t"
    assert not any("HDT_PLANNER__OBJECTS" in c.env for c in clients)  # no estimator: the sim's own target


def test_with_the_object_estimator_the_target_comes_from_its_estimates() -> None:
    env = {c.name: c.env for c in u.plan(["twin", "simtwin", "objects", "planner"], 7999)}
    assert env["simtwin"]["HDT_SIMTWIN__OBJECTS"] == "estimated"
    assert env["planner"]["HDT_PLANNER__OBJECTS"] == "estimated"
    assert "simtwin:bench" in u.service_argv("objects")


@pytest.mark.slow
def test_hdt_up_runs_the_services_restarts_a_killed_one_and_stops_all_on_sigterm() -> None:
    port, api_port = free_tcp_port(), free_tcp_port()
    env = {**os.environ, "HDT_ZENOH_MULTICAST_SCOUTING": "false"}
    proc = subprocess.Popen([sys.executable, "-m", "hdt_service.cli", "up", "--services", "twin,simtwin,api",
                             "--port", str(port), "--api-port", str(api_port)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)  # fmt: skip
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    text = lambda: "".join(lines)  # noqa: E731
    bus = None
    try:
        assert wait_for(lambda: "started api" in text() or proc.poll() is not None, 30), text()
        bus = Bus(Settings(zenoh_mode="client", zenoh_connect=[f"tcp/127.0.0.1:{port}"]), service="tester")
        watcher = bus.watch_alive()
        assert wait_for(lambda: {"twin", "simtwin", "api"} <= set(watcher.services()), 60), (watcher.services(),
                                                                                               text())  # fmt: skip
        # the token can be up before the service's log line has passed through hdt up's prefixer
        assert wait_for(lambda: re.search(r"^simtwin +\| .*simtwin up: cell cell0", text(), re.M), 15), text()
        assert f"dashboard: http://127.0.0.1:{api_port}/#token=" in text()
        # the containers' health check: a service's token on the bus, the API's /readyz
        health_env = {**env, "HDT_ZENOH_MODE": "client", "HDT_ZENOH_CONNECT": f"tcp/127.0.0.1:{port}",
                      "HDT_API__PORT": str(api_port)}  # fmt: skip
        for service, code in (("twin", 0), ("router", 0), ("api", 0), ("planner", 1)):
            r = subprocess.run([sys.executable, "-m", "hdt_service.cli", "health", service], env=health_env,
                               capture_output=True, text=True, timeout=60)  # fmt: skip
            assert r.returncode == code, (service, r.stdout, r.stderr)
            assert r.stdout.startswith(f"{service}: {'healthy' if code == 0 else 'unhealthy'}"), r.stdout
        pid = int(re.search(r"started simtwin \(pid (\d+)\)", text())[1])
        os.kill(pid, signal.SIGKILL)
        assert wait_for(lambda: "simtwin" not in watcher.services(), 10)
        assert wait_for(lambda: "restarted simtwin" in text(), 10), text()
        assert wait_for(lambda: "simtwin" in watcher.services(), 60), text()
        pids = [int(p) for p in re.findall(r"(?:started|restarted) \w+ \(pid (\d+)", text())]
        bus.close()
        bus = None
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(40) == 0, text()
    finally:
        if bus is not None:
            bus.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(5)
    assert not any(_alive(p) for p in pids), text()
    for name in ("twin", "simtwin", "api", "router"):
        assert f"stopped {name} (status 0)" in text(), text()


def test_hdt_up_with_an_unknown_service_says_so_in_one_line() -> None:
    from typer.testing import CliRunner

    from hdt_service.cli import app

    res = CliRunner().invoke(app, ["up", "--services", "twin,robot"])
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [res.output.strip()] and res.output.startswith("error: --services: robot")
