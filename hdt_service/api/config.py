"""The API's settings: the ``api`` section (``HDT_API__*``, TOML ``[api]``) and the token (``HDT_API_TOKEN``).

The token sits beside the section, not in it, so its variable is ``HDT_API_TOKEN``; it is a
:class:`~pydantic.SecretStr`, so the start-up banner prints stars, never the token.
"""

from __future__ import annotations

import ipaddress
import secrets
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field, SecretStr

from hdt_service.config import Settings

MIB = 1 << 20


class ApiConfig(BaseModel):
    """The API service's section.

    Attributes:
        host: address the HTTP server binds (loopback by default; any other needs a token).
        port: TCP port of the HTTP server (0: the OS picks one, for tests and benchmarks).
        db: the SQLite task store (created with its folder on first use; WAL mode).
        synchronous: ``normal``: an acknowledged write survives the server being killed (``kill -9``);
            ``full``: it survives an operating-system crash or power cut too (an fsync per write).
        cors_origins: origins allowed to call the API from a browser; empty (the default): CORS off.
        max_body_bytes: larger request bodies are refused with 413.
        ws_queue: frames a ``/ws/twin`` client may have waiting; a slower client loses its oldest ones.
        alert_queue: alerts a ``/ws/alerts`` client may have waiting (drop-oldest as well).
        ws_max_clients: websocket clients at once, both streams together; more are refused (close 1013).
        task_republish_s: seconds between republishing the assignments that are not finished, so a
            planner that starts later hears them (the bus keeps no last value).
    """

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    db: Path = Path("runs/api/hdt.db")
    synchronous: Literal["normal", "full"] = "normal"
    cors_origins: list[str] = Field(default_factory=list)
    max_body_bytes: int = Field(MIB, ge=1024, le=64 * MIB)
    ws_queue: int = Field(4, ge=1, le=1024)
    alert_queue: int = Field(64, ge=1, le=10_000)
    ws_max_clients: int = Field(256, ge=1, le=10_000)
    task_republish_s: float = Field(1.0, gt=0.0, le=3600.0)


class ApiSettings(Settings):
    """Bus settings, the ``api`` section and the bearer token of the mutating endpoints (``HDT_API_TOKEN``)."""

    api: ApiConfig = Field(default_factory=ApiConfig)
    api_token: SecretStr | None = None


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (``127.0.0.0/8``, ``::1``): nobody else can connect."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class InsecureHostError(ValueError):
    """A non-loopback host without a token of the user's own (a generated one is for loopback only)."""


def resolve_token(config: ApiConfig, token: SecretStr | str | None) -> tuple[str, bool]:
    """The bearer token and whether it was generated here (shown once by the caller).

    Without a token the server makes one up, but only on a loopback host: anyone on the network
    could otherwise reach an endpoint whose token nobody chose. :class:`InsecureHostError` then.
    """
    if isinstance(token, SecretStr):
        token = token.get_secret_value()
    if token:
        return token, False
    if not is_loopback(config.host):
        raise InsecureHostError(f"refusing to listen on {config.host} without a token: pass --token TOKEN or set "
                                "HDT_API_TOKEN (a generated token is only for a loopback host)")  # fmt: skip
    return secrets.token_urlsafe(24), True
