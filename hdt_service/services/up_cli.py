"""``hdt up``, ``hdt serve router`` and ``hdt health`` (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

from typing import Annotated

import typer

from hdt_service.services.cli_options import Connect, Listen, endpoint_fields


def up(
    services: Annotated[
        str | None, typer.Option(metavar="LIST", help="comma-separated: twin, perception, planner, simtwin, api, "
                                 "objects, camera (the bundled clip's keypoints as a camera would publish them) "
                                 "[default: twin,perception,planner,simtwin,api, and objects where it exists]")
    ] = None,
    port: Annotated[int, typer.Option(min=1, max=65535, help="loopback port of the Zenoh router")] = 7447,
    api_port: Annotated[int, typer.Option(min=1, max=65535, help="HTTP port of the API and dashboard")] = 8000,
    cell: Annotated[str | None, typer.Option(help="the cell (HDT_CELL) of every service [default: HDT_CELL or "
                                             "cell0]")] = None,
) -> None:
    """Run the services as separate processes around a Zenoh router (hdt serve router), each a Zenoh client of
    it: restarted when it dies, logs prefixed by service, Ctrl-C (SIGINT / SIGTERM) stops all.

    The same topology as docker/compose.yaml without containers. Settings reach every service through the
    environment (HDT_*); the API token is HDT_API_TOKEN, else one generated for the whole run and printed
    with the dashboard link.
    """
    import threading

    from hdt_service.config import Settings
    from hdt_service.lifecycle import install_stop_signals
    from hdt_service.logs import setup_logging
    from hdt_service.services import up as u
    from hdt_service.twin.ports import port_free

    setup_logging("up")
    try:
        names = u.parse_services(services)
        if cell is not None:
            Settings(cell=cell)  # validated: one key chunk
    except ValueError as e:
        raise typer.BadParameter(str(e).splitlines()[-1] if "validation error" in str(e) else str(e)) from None
    if not port_free(port):
        raise typer.BadParameter(f"--port: tcp/127.0.0.1:{port} is taken (is a router, zenohd or `hdt serve "
                                 "twin` running?); pass a free --port")  # fmt: skip
    if "api" in names and not port_free(api_port):
        raise typer.BadParameter(f"--api-port: 127.0.0.1:{api_port} is taken; pass a free --api-port")
    stop = threading.Event()
    install_stop_signals(stop)
    u.run(names, port, stop, cell=cell, api_port=api_port)


def serve_router(listen: Listen = None, connect: Connect = None) -> None:
    """Run a Zenoh router (the zenohd of hosts without one): every hdt service connects to it as a client.

    Listens on HDT_ZENOH_LISTEN or --listen (default tcp/127.0.0.1:7447); --connect / HDT_ZENOH_CONNECT name
    other routers to mesh with. Multicast scouting off unless HDT_ZENOH_MULTICAST_SCOUTING=true.
    """
    from hdt_service.config import Settings, validation_message
    from hdt_service.services import router

    try:
        settings = Settings(**endpoint_fields(listen, connect))
    except ValueError as e:
        raise typer.BadParameter(validation_message(e)) from None
    try:
        router.run(settings)
    except Exception as e:  # zenoh.ZError: e.g. the port is taken
        raise typer.TyperException(f"hdt serve router: {type(e).__name__}: {e}") from None


def health(
    service: Annotated[str, typer.Argument(help="twin, simtwin, perception, planner, replay, viz, ... (its "
                                           "liveliness token), api (its /readyz) or router")],
    timeout: Annotated[float, typer.Option(min=0.1, help="seconds to wait for the answer")] = 3.0,
) -> None:
    """Exit 0 when SERVICE is up, 1 otherwise (the containers' health check).

    A bus service is up while its liveliness token hdt/<cell>/alive/<service> is on the bus (through the
    router of HDT_ZENOH_CONNECT); the router when a client session reaches it; the API when its /readyz
    (http://127.0.0.1:HDT_API__PORT) answers 200.
    """
    from hdt_service.services import up as u

    ok, detail = u.check_health(service, timeout)
    typer.echo(f"{service}: {'healthy' if ok else 'unhealthy'} ({detail})")
    raise typer.Exit(0 if ok else 1)
