"""``hdt viz``: the Rerun view of the live twin (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def viz(
    save: Annotated[Path | None, typer.Option(help="write the Rerun recording to this .rrd file")] = None,
    serve: Annotated[bool, typer.Option("--serve", help="serve the Rerun web viewer (see --bind)")] = False,
    web_port: Annotated[int, typer.Option(help="--serve: HTTP port of the web viewer")] = 9090,
    grpc_port: Annotated[int, typer.Option(help="--serve: gRPC port the viewer reads the stream from")] = 9877,
    mesh_dir: Annotated[
        Path | None, typer.Option(help="folder of object meshes named <model>.glb/.obj/.stl, drawn at their poses")
    ] = None,
    duration: Annotated[float, typer.Option(min=0.0, help="stop after this many seconds (0: until Ctrl-C)")] = 0.0,
    bind: Annotated[
        str, typer.Option(help="--serve: address the viewer listens on (0.0.0.0 only inside a container)")
    ] = "127.0.0.1",
) -> None:
    """Subscribe to the twin (hdt/<cell>/**) and log skeletons, objects, robot, plan and safety to Rerun."""
    import threading

    from hdt_service.config import Settings
    from hdt_service.lifecycle import install_stop_signals
    from hdt_service.logs import setup_logging
    from hdt_service.viz.live import VizOptions, run

    log = setup_logging("viz")
    if save is None and not serve:
        raise typer.BadParameter("pass --save FILE and/or --serve")
    if save is not None and save.suffix != ".rrd":
        raise typer.BadParameter(f"--save must name an .rrd file, got {save}")
    if mesh_dir is not None and not mesh_dir.is_dir():
        raise typer.BadParameter(f"--mesh-dir {mesh_dir}: no such folder")
    settings = Settings()
    log.info("effective config:\n%s", settings.describe())
    stop = threading.Event()
    install_stop_signals(stop)
    opts = VizOptions(save=save, serve=serve, web_port=web_port, grpc_port=grpc_port, mesh_dir=mesh_dir,
                      duration_s=duration, bind=bind)  # fmt: skip
    try:
        n = run(settings, opts, stop)
    except (FileNotFoundError, ValueError) as e:
        raise typer.BadParameter(str(e)) from None
    typer.echo(f"logged {n} messages" + (f" to {save}" if save else ""))
