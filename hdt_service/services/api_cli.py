"""``hdt serve api`` (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hdt_service.services.cli_options import Connect, Listen, endpoint_fields

HOST_HELP = "address to listen on (default 127.0.0.1; any other needs a token)"
TOKEN_HELP = "bearer token of the mutating endpoints (default: HDT_API_TOKEN, else one generated and printed once)"


def serve_api(
    host: Annotated[str | None, typer.Option(metavar="HOST", help=HOST_HELP)] = None,
    port: Annotated[int | None, typer.Option(metavar="PORT", help="HTTP port (default 8000)")] = None,
    db: Annotated[Path | None, typer.Option(metavar="PATH", help="SQLite task store (default runs/api/hdt.db)")] = None,
    token: Annotated[str | None, typer.Option(metavar="TOKEN", help=TOKEN_HELP)] = None,
    listen: Listen = None,
    connect: Connect = None,
) -> None:
    """Run the REST / websocket API and the dashboard: tasks, status, twin, plan, safety, history, adaptation.

    Configured by HDT_API__HOST, HDT_API__PORT, HDT_API__DB (or the flags), HDT_API_TOKEN (or --token),
    HDT_CELL and the Zenoh settings (HDT_ZENOH_CONNECT, default tcp/127.0.0.1:7447; or --connect).
    Dashboard at http://HOST:PORT/, OpenAPI at /docs.
    """
    from pydantic import SecretStr

    from hdt_service.api.config import ApiConfig, ApiSettings, InsecureHostError, resolve_token
    from hdt_service.api.store import StoreError
    from hdt_service.config import validation_message
    from hdt_service.services import api

    flags = {k: v for k, v in (("host", host), ("port", port), ("db", db)) if v is not None}
    try:
        settings = ApiSettings(**endpoint_fields(listen, connect))
        section = ApiConfig.model_validate({**settings.api.model_dump(), **flags})
        secret, generated = resolve_token(section, token if token is not None else settings.api_token)
    except InsecureHostError as e:
        raise typer.BadParameter(str(e)) from None
    except ValueError as e:  # pydantic's ValidationError included
        raise typer.BadParameter(validation_message(e)) from None
    settings = settings.model_copy(update={"api": section, "api_token": SecretStr(secret)})
    if generated:
        typer.echo(f"hdt serve api: generated API token (shown once): {secret}\n"
                   f"  dashboard: http://{section.host}:{section.port}/#token={secret}", err=True)  # fmt: skip
    try:
        api.run(settings)
    except StoreError as e:
        raise typer.TyperException(f"hdt serve api: {e}") from None
    except Exception as e:  # a taken port, zenoh.ZError and the like: say what failed, exit non-zero
        raise typer.TyperException(f"hdt serve api: {type(e).__name__}: {e}") from None
