"""``hdt serve objects`` (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hdt_service.services.cli_options import Connect, Listen, endpoint_fields


def serve_objects(
    objects: Annotated[Path | None, typer.Option(help="OBJECTS.toml: [[object]] id, mesh, symmetric; [camera] "
                                                 "for folder and opencv sources (docs/objects.md) [default: the "
                                                 "simulated cell's board and cube]")] = None,
    source: Annotated[str, typer.Option(help="depth frames: folder:DIR (.npy metres / 16-bit .png mm), "
                                        "opencv:N (OpenNI2 camera) or simtwin:CAMERA (the simulation twin's "
                                        "depth render)")] = "simtwin:bench",
    rate: Annotated[float, typer.Option(help="frames per second at most (folder, simtwin)")] = 15.0,
    loop: Annotated[bool, typer.Option(help="a folder source starts over at its end")] = True,
    encoder: Annotated[str, typer.Option(help="viewpoint descriptor: auto, learned, classical or a .pt")] = "auto",
    views: Annotated[int, typer.Option(min=50, max=50000, help="codebook viewpoints per object")] = 2000,
    lost_score: Annotated[float, typer.Option(help="tracking agreement under which an object is re-detected")] = 0.5,
    min_confidence: Annotated[float, typer.Option(help="poses under this confidence are not published")] = 0.3,
    status_interval: Annotated[float, typer.Option(help="seconds between status log lines")] = 10.0,
    listen: Listen = None,
    connect: Connect = None,
) -> None:
    """Estimate and track the 6D poses of the cell's objects from depth; publish hdt/<cell>/object/<id>/pose.

    Poses are in the world frame with the estimator's confidence. The bus comes from HDT_CELL,
    HDT_ZENOH_MODE, HDT_ZENOH_CONNECT (default tcp/127.0.0.1:7447; or --connect) and HDT_ZENOH_LISTEN.
    """
    from hdt_service.config import validation_message
    from hdt_service.perception.objects.encoder import EncoderError
    from hdt_service.perception.objects.model import MeshError
    from hdt_service.services import objects as svc
    from hdt_service.services.objects_sources import SourceError

    if objects is None:
        from hdt_service.services.objects_config import sim_cell_objects_file

        objects = sim_cell_objects_file()
    try:
        section = svc.ObjectsConfig(objects_file=objects, source=source, rate_hz=rate, loop=loop, encoder=encoder,
                                    views=views, lost_score=lost_score, min_confidence=min_confidence,
                                    status_interval_s=status_interval)
        settings = svc.ObjectsSettings(objects=section, **endpoint_fields(listen, connect))
        svc.load_objects_file(objects)
    except ValueError as e:  # pydantic's ValidationError and ObjectsFileError
        raise typer.BadParameter(validation_message(e)) from None
    try:
        svc.run(settings)
    except (MeshError, EncoderError, SourceError, svc.ObjectsFileError) as e:
        raise typer.BadParameter(str(e)) from None
    except Exception as e:  # zenoh errors and the like: say what failed, exit non-zero
        raise typer.TyperException(f"hdt serve objects: {type(e).__name__}: {e}") from None
