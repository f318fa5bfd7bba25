"""``hdt serve perception`` (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hdt_service.services.cli_options import Connect, Listen, endpoint_fields


def serve_perception(
    cameras_file: Annotated[Path, typer.Option(help="cameras JSON (the `hdt eval h36m --cameras-file` format)")],
    subject: Annotated[
        str | None, typer.Option(help="which entry of the cameras file is this cell's rig (default: the only one)")
    ] = None,
    model: Annotated[str, typer.Option(help="lifter name (ac-hpe, ac-hpe-full, tcn, mlp) or .pt path")] = "ac-hpe",
    lookahead: Annotated[
        int, typer.Option(min=0, help="frames of delay of the streaming lifter (0 = causal, with cached "
                          "keys/values for a causally trained DSTformer; >0: a DSTformer recomputes its window "
                          "and serves lookahead+1 frames per forward pass)")
    ] = 0,
    placement: Annotated[str, typer.Option(help="world placement: reprojection or ground")] = "reprojection",
    floor_z: Annotated[float, typer.Option(help="ground placement: world height of the floor, metres")] = 0.0,
    flush_after: Annotated[float, typer.Option(min=0.001, help="seconds of silence after which a stream "
                                               "publishes the poses it still owes and ends")] = 0.25,
    threads: Annotated[int, typer.Option(min=1, help="torch intra-op threads (1 is fastest for the causal "
                                         "per-frame stream)")] = 1,
    status_interval: Annotated[float, typer.Option(help="seconds between status log lines")] = 10.0,
    listen: Listen = None,
    connect: Connect = None,
) -> None:
    """Lift 2D keypoints from the bus to 3D world skeletons (streaming; reprojection or ground placement).

    The options make the ``perception`` section of the service's settings, printed at start;
    the bus comes from HDT_CELL, HDT_ZENOH_MODE, HDT_ZENOH_CONNECT (default tcp/127.0.0.1:7447; or
    --connect) and HDT_ZENOH_LISTEN (or --listen).
    """
    from hdt_service.config import validation_message
    from hdt_service.perception.lifter.lifter import LifterError
    from hdt_service.perception.lifter.registry import load_lifter
    from hdt_service.services import perception
    from hdt_service.skeleton.camera import CameraFileError

    try:
        section = perception.PerceptionConfig(
            model=model, cameras_file=cameras_file, subject=subject, lookahead=lookahead, placement=placement,
            floor_z=floor_z, flush_after_s=flush_after, torch_threads=threads, status_interval_s=status_interval)
        settings = perception.PerceptionSettings(perception=section, **endpoint_fields(listen, connect))
        cameras = perception.load_rig(section)
        lifter = load_lifter(model)
    except (CameraFileError, LifterError, ValueError) as e:  # pydantic's ValidationError is a ValueError
        raise typer.BadParameter(validation_message(e)) from None

    def build(settings, bus):
        return perception.PerceptionService(settings, bus, lifter=lifter, cameras=cameras)

    perception.serve(build, settings, name=perception.SERVICE)

