"""``hdt serve perception`` (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hdt_service.services.cli_options import Connect, Listen, endpoint_fields


def serve_perception(
    source: Annotated[str, typer.Option(help="2D source: bus (keypoints2d on the bus), openpose:DIR (OpenPose "
                                        "--write_json folder), coco:FILE (COCO keypoint results), "
                                        "h36m2d:FILE:SUBJECT:ACTION:CAMERA (Human3.6M-format 2D npz) or sim "
                                        "(the simulated worker seen by --camera, with detector noise)")] = "bus",
    cameras_file: Annotated[
        Path | None, typer.Option(help="cameras JSON (the `hdt eval h36m --cameras-file` format); h36m2d "
                                  "without it: the built-in Human3.6M calibration")] = None,
    subject: Annotated[
        str | None, typer.Option(help="which entry of the cameras file is this cell's rig (default: the only one)")
    ] = None,
    camera: Annotated[str | None, typer.Option(help="file and sim sources: the camera (id or index into the rig) "
                                               "that saw the frames (default: the rig's only camera)")] = None,
    fps: Annotated[float, typer.Option(min=0.001, help="file sources are paced at this rate, like a camera; "
                                       "the sim camera's rate (Hz)")] = 50.0,
    depth: Annotated[Path | None, typer.Option(help="folder of depth images aligned with the colour camera "
                                               "(16-bit PNG mm or float .npy m), matched to frames by name stem, "
                                               "else sorted order: the root comes from the torso's depth")] = None,
    model: Annotated[str, typer.Option(help="lifter name (ac-hpe, ac-hpe-full, tcn, mlp) or .pt path")] = "ac-hpe",
    lookahead: Annotated[
        int, typer.Option(min=0, help="frames of delay of the streaming lifter (0 = causal, with cached "
                          "keys/values for a causally trained DSTformer; >0: a DSTformer recomputes its window "
                          "and serves lookahead+1 frames per forward pass)")
    ] = 0,
    placement: Annotated[str, typer.Option(help="world placement without depth: reprojection, floor-scale "
                                           "(reprojection of the pose scaled per track so that it stands on "
                                           "the floor at --floor-z) or ground")] = "reprojection",
    floor_z: Annotated[float, typer.Option(help="ground / floor-scale placement: world height of the floor, "
                                           "metres")] = 0.0,
    fill_limit: Annotated[float, typer.Option(min=0.0, help="seconds a missing joint is held at its last position "
                                              "before it is reported missing (0: never held)")] = 0.1,
    pose_prior: Annotated[str, typer.Option(help="2D pose prior that shows the lifter a joint reported missing at "
                                            "its most likely place (a name in models/ or an .npz path; 'none': "
                                            "masked)")] = "pose_prior",
    gate: Annotated[float, typer.Option(min=0.001, help="tracking gate: largest mean joint distance between a "
                                        "track and a detection, as a fraction of the person's image size")] = 0.5,
    birth_frames: Annotated[int, typer.Option(min=1, help="frames a new person must be seen in a row before "
                                              "they get a track")] = 3,
    lost_after: Annotated[float, typer.Option(min=0.001, help="seconds without a match after which a track "
                                              "ends (the person returns as a new track)")] = 1.0,
    min_joints: Annotated[int, typer.Option(min=1, max=17, help="detections with fewer detected joints are "
                                            "ignored")] = 6,
    min_score: Annotated[float, typer.Option(min=0.0, help="coco: results with a lower score are left out")] = 0.0,
    sim_noise: Annotated[bool, typer.Option(help="sim: detector-noise model (jitter, dropped joints, swaps, "
                                            "false detections)")] = True,
    seed: Annotated[int, typer.Option(help="sim: random seed")] = 0,
    flush_after: Annotated[float, typer.Option(min=0.001, help="seconds of silence after which a bus stream "
                                               "publishes the poses it still owes and ends")] = 0.25,
    threads: Annotated[int, typer.Option(min=1, help="torch intra-op threads (1 is fastest for the causal "
                                         "per-frame stream)")] = 1,
    status_interval: Annotated[float, typer.Option(help="seconds between status log lines")] = 10.0,
    listen: Listen = None,
    connect: Connect = None,
) -> None:
    """Lift 2D keypoints (bus, OpenPose, COCO, Human3.6M npz, simulated camera) to tracked 3D world skeletons.

    Publishes hdt/<cell>/human/<track>/skeleton (and, for file and sim sources, the tracked
    keypoints2d) with the source frame's time, its index and the latency; a file source ends the
    service when it is done. The options make the ``perception`` section of the service's settings,
    printed at start; the bus comes from HDT_CELL, HDT_ZENOH_MODE, HDT_ZENOH_CONNECT (default
    tcp/127.0.0.1:7447; or --connect) and HDT_ZENOH_LISTEN (or --listen). See docs/perception.md.
    """
    from hdt_service.config import validation_message
    from hdt_service.perception.lifter.lifter import LifterError
    from hdt_service.perception.lifter.pose_prior import load_pose_prior
    from hdt_service.perception.lifter.registry import load_lifter
    from hdt_service.services import perception
    from hdt_service.skeleton.camera import CameraFileError

    try:
        section = perception.PerceptionConfig(
            source=source, model=model, cameras_file=cameras_file, subject=subject, camera=camera, fps=fps,
            depth_dir=depth, lookahead=lookahead, placement=placement, floor_z=floor_z, fill_limit_s=fill_limit,
            pose_prior=pose_prior,
            gate=gate, birth_frames=birth_frames, lost_after_s=lost_after, min_joints=min_joints,
            min_score=min_score, sim_noise=sim_noise, sim_seed=seed, flush_after_s=flush_after,
            torch_threads=threads, status_interval_s=status_interval)  # fmt: skip
        section.source_kind()
        settings = perception.PerceptionSettings(perception=section, **endpoint_fields(listen, connect))
        cameras = perception.load_rig(section)
        frames = perception.build_source(section, cameras)
        if depth is not None:
            perception.DepthFrames(depth)  # a missing or empty folder fails here, before the bus opens
        lifter = load_lifter(model)
        load_pose_prior(section.pose_prior)  # a missing or broken prior fails here, before the bus opens
    except (CameraFileError, LifterError, ValueError) as e:  # pydantic's ValidationError, SourceError, DepthError
        raise typer.BadParameter(validation_message(e)) from None

    def build(settings, bus):
        return perception.PerceptionService(settings, bus, lifter=lifter, cameras=cameras, source=frames)

    perception.serve(build, settings, name=perception.SERVICE)
