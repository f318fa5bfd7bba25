"""``hdt serve api`` as a user runs it: the generated token, the loopback rule, and kill -9 durability."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from typer.testing import CliRunner

from hdt_service.cli import app
from hdt_service.twin.testing import free_tcp_port, wait_for

REPO = Path(__file__).resolve().parents[1]


def test_a_non_loopback_host_without_a_token_is_refused_in_one_line(monkeypatch) -> None:
    monkeypatch.delenv("HDT_API_TOKEN", raising=False)
    res = CliRunner().invoke(app, ["serve", "api", "--host", "0.0.0.0"])
    assert res.exit_code == 2
    assert res.output.startswith("error: refusing to listen on 0.0.0.0 without a token") and res.output.count("\n") == 1


@pytest.mark.parametrize(("args", "words"), [(["--port", "70000"], "port: Input should be less than or equal to 65535"),
                                             (["--host", "example.org"], "without a token")])  # fmt: skip
def test_bad_flags_are_one_error_line(monkeypatch, args, words) -> None:
    monkeypatch.delenv("HDT_API_TOKEN", raising=False)
    res = CliRunner().invoke(app, ["serve", "api", *args])
    assert res.exit_code == 2 and words in res.output and res.output.startswith("error: ")


def _start(db: Path, port: int, log: Path, env_token: str | None = None) -> subprocess.Popen:
    env = {**os.environ, "HDT_ZENOH_MULTICAST_SCOUTING": "false", "PYTHONPATH": str(REPO)}
    env.pop("HDT_API_TOKEN", None)
    if env_token:
        env["HDT_API_TOKEN"] = env_token
    zenoh_port = free_tcp_port()  # nobody listens: the API runs, /readyz says the bus is missing
    with log.open("w") as out:
        return subprocess.Popen([sys.executable, "-m", "hdt_service.cli", "serve", "api", "--port", str(port), "--db",
                                 str(db), "--connect", f"tcp/127.0.0.1:{zenoh_port}"], env=env, stdout=out,
                                stderr=subprocess.STDOUT, cwd=REPO)  # fmt: skip


def _up(url: str) -> bool:
    try:
        return httpx.get(f"{url}/healthz", timeout=1).status_code == 200
    except httpx.HTTPError:
        return False


@pytest.mark.slow
def test_acknowledged_writes_survive_kill_9_and_a_restart_on_the_same_file(tmp_path) -> None:
    db, port = tmp_path / "store" / "hdt.db", free_tcp_port()
    url = f"http://127.0.0.1:{port}"
    first = _start(db, port, tmp_path / "first.log")
    try:
        assert wait_for(lambda: _up(url) or first.poll() is not None, 60, 0.05) and first.poll() is None, \
            (tmp_path / "first.log").read_text()  # fmt: skip
        lines = [ln for ln in (tmp_path / "first.log").read_text().splitlines() if "generated API token" in ln]
        assert len(lines) == 1, "the generated token is printed exactly once"
        token = lines[0].rsplit(": ", 1)[1].strip()
        auth = {"Authorization": f"Bearer {token}"}
        with httpx.Client(base_url=url, timeout=10) as c:
            ids = [c.post("/api/v1/tasks", json={"kind": k, "priority": i}, headers=auth).json()["id"]
                   for i, k in enumerate(["pick_place", "drawer_open", "hand_over"])]  # fmt: skip
            assert c.post(f"/api/v1/tasks/{ids[1]}/cancel", headers=auth).status_code == 200
            last = c.post("/api/v1/tasks", json={"kind": "fetch_tool"}, headers=auth)
            assert last.status_code == 201  # acknowledged ...
        first.send_signal(signal.SIGKILL)  # ... and killed at once, no shutdown of any kind
        first.wait(10)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == -signal.SIGKILL
    second = _start(db, port, tmp_path / "second.log", env_token="chosen-token")
    try:
        assert wait_for(lambda: _up(url) or second.poll() is not None, 60, 0.05) and second.poll() is None, \
            (tmp_path / "second.log").read_text()  # fmt: skip
        assert "generated API token" not in (tmp_path / "second.log").read_text()
        with httpx.Client(base_url=url, timeout=10) as c:
            states = {t["id"]: t["state"] for t in c.get("/api/v1/tasks").json()["tasks"]}
            assert states == {ids[0]: "queued", ids[1]: "cancelled", ids[2]: "queued", last.json()["id"]: "queued"}
            assert [e["event"] for e in c.get(f"/api/v1/tasks/{ids[1]}/events").json()] == ["assigned", "cancelled"]
            assert c.post("/api/v1/tasks", json={"kind": "pick_place"},
                          headers={"Authorization": f"Bearer {token}"}).status_code == 403  # the old token is gone
            assert c.post("/api/v1/tasks", json={"kind": "pick_place"},
                          headers={"Authorization": "Bearer chosen-token"}).status_code == 201  # fmt: skip
    finally:
        second.send_signal(signal.SIGTERM)
        try:
            second.wait(15)
        except subprocess.TimeoutExpired:
            second.kill()
    assert second.returncode == 0, (tmp_path / "second.log").read_text()[-2000:]
