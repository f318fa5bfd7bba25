"""Helpers for tests and benchmarks that run real Zenoh sessions between processes on loopback.

Each test picks its own free port and keeps multicast scouting off, so parallel
tests (and other people's sessions on a shared machine) never meet.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from hdt_service.config import Settings
from hdt_service.twin.ports import free_tcp_port

__all__ = ["child_env", "endpoint", "free_tcp_port", "hub_settings", "node_settings", "spawn", "wait_for"]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def hub_settings(port: int, **kw: object) -> Settings:
    """Settings of the process that listens (the twin service) on ``port``."""
    return Settings(zenoh_listen=[endpoint(port)], zenoh_connect=[], zenoh_multicast_scouting=False, **kw)


def node_settings(port: int, **kw: object) -> Settings:
    """Settings of a process that connects to the hub on ``port``."""
    return Settings(zenoh_listen=[], zenoh_connect=[endpoint(port)], zenoh_multicast_scouting=False, **kw)


def child_env(port: int, *, listen: bool, extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment of a child hdt process: ``HDT_ZENOH_*`` for ``port``, no multicast, repo on the path."""
    env = dict(os.environ)
    repo = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = repo + os.pathsep + env.get("PYTHONPATH", "")
    env["HDT_ZENOH_MULTICAST_SCOUTING"] = "false"
    env["HDT_ZENOH_MODE"] = "peer"
    env["HDT_ZENOH_LISTEN" if listen else "HDT_ZENOH_CONNECT"] = endpoint(port)
    env.pop("HDT_ZENOH_CONNECT" if listen else "HDT_ZENOH_LISTEN", None)
    env.update(extra or {})
    return env


def spawn(args: Sequence[str], env: dict[str, str], **kw: object) -> subprocess.Popen:
    """Start ``python <args>`` with this interpreter; stdout/stderr piped as text."""
    return subprocess.Popen(
        [sys.executable, *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw
    )


def wait_for(predicate: Callable[[], bool], timeout: float = 10.0, interval: float = 0.005) -> bool:
    """Poll ``predicate`` every ``interval`` seconds until it is true (True) or ``timeout`` seconds pass (False).

    Tests wait on a condition with this, never on a fixed ``time.sleep``.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())
