"""Options every ``hdt serve <service>`` shares: its Zenoh endpoints, beside ``HDT_ZENOH_LISTEN`` / ``_CONNECT``."""

from __future__ import annotations

from typing import Annotated

import typer

Listen = Annotated[
    str | None,
    typer.Option("--listen", metavar="ENDPOINTS", help="comma-separated Zenoh endpoints to listen on, e.g. "
                 "tcp/127.0.0.1:7447 (sets zenoh_listen; default: HDT_ZENOH_LISTEN)"),
]
Connect = Annotated[
    str | None,
    typer.Option("--connect", metavar="ENDPOINTS", help="comma-separated Zenoh endpoints to connect to, e.g. "
                 "tcp/127.0.0.1:7447 (sets zenoh_connect; default: HDT_ZENOH_CONNECT)"),
]


def endpoint_fields(listen: str | None, connect: str | None) -> dict[str, str]:
    """The settings fields the flags set: only those given, so the environment and TOML file fill the others."""
    return {k: v for k, v in (("zenoh_listen", listen), ("zenoh_connect", connect)) if v is not None}
