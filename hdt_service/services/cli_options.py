"""Options every ``hdt serve <service>`` shares: its Zenoh endpoints, beside ``HDT_ZENOH_LISTEN`` / ``_CONNECT``."""

from __future__ import annotations

import re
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


ENDPOINT = re.compile(r"[a-z][a-z0-9+-]*/\S+")
"""A Zenoh endpoint, ``<protocol>/<address>`` (``tcp/127.0.0.1:7447``); Zenoh checks the rest when it opens."""


def endpoint_fields(listen: str | None, connect: str | None) -> dict[str, str]:
    """The settings fields the flags set: only those given, so the environment and TOML file fill the others.

    :class:`typer.BadParameter` names the flag when an endpoint is not ``<protocol>/<address>``.
    """
    fields = {}
    for flag, field, value in (("--listen", "zenoh_listen", listen), ("--connect", "zenoh_connect", connect)):
        if value is None:
            continue
        bad = [e for e in (e.strip() for e in value.split(",")) if e and not ENDPOINT.fullmatch(e)]
        if bad:
            raise typer.BadParameter(f"{flag}: {bad[0]!r} is not a Zenoh endpoint (<protocol>/<address>, e.g. "
                                     "tcp/127.0.0.1:7447; several: comma-separated)")  # fmt: skip
        fields[field] = value
    return fields
