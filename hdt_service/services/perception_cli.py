"""``hdt serve perception`` (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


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
) -> None:
    """Lift 2D keypoints from the bus to 3D world skeletons (streaming; reprojection or ground placement)."""
    import threading

    from hdt_service.config import Settings
    from hdt_service.perception.lifter.lifter import LifterError
    from hdt_service.perception.lifter.registry import load_lifter
    from hdt_service.services import perception
    from hdt_service.services.twin import install_stop_signals
    from hdt_service.skeleton.camera import CameraFileError, load_cameras

    try:
        rig = load_cameras(cameras_file)
        if subject is None:
            if len(rig) != 1:
                raise typer.BadParameter(f"{cameras_file} has rigs {sorted(rig)}: pass --subject")
            subject = next(iter(rig))
        if subject not in rig:
            raise typer.BadParameter(f"{cameras_file} has no entry {subject!r} (has {sorted(rig)})")
        cameras = {c.id: c for c in rig[subject]}
        lifter = load_lifter(model)
        settings = Settings()
    except (CameraFileError, LifterError, ValueError) as e:
        raise typer.BadParameter(str(e)) from None
    stop = threading.Event()
    install_stop_signals(stop)
    if placement not in ("reprojection", "ground"):
        raise typer.BadParameter(f"--placement must be reprojection or ground, got {placement!r}")
    kwargs = {"lifter": lifter, "cameras": cameras, "lookahead": lookahead, "placement": placement,
              "floor_z": floor_z, "flush_after_s": flush_after, "torch_threads": threads}  # fmt: skip
    perception.run(settings, kwargs, stop, status_interval_s=status_interval)
