"""``hdt calibrate``: a cameras file from chessboard images (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

Images = Annotated[Path, typer.Option("--images", metavar="DIR", help="folder of chessboard images from one camera")]
BoardSpec = Annotated[
    str, typer.Option("--board", metavar="COLSxROWS", help="inner corners, columns x rows (10x7 squares: 9x6)")
]
Square = Annotated[float, typer.Option("--square", metavar="METRES", help="side of one square, metres")]
Out = Annotated[
    Path,
    typer.Option("--out", metavar="CAMS.json",
                 help="cameras file to write; an existing one keeps its other cameras (same id: replaced)"),
]  # fmt: skip
CameraId = Annotated[
    str, typer.Option("--id", help="the camera's id (hdt-detect --camera-id, the keypoints' camera field)")
]
Subject = Annotated[str, typer.Option("--subject", help="the rig's name in the file (hdt serve perception --subject)")]
WorldImage = Annotated[
    Path | None,
    typer.Option("--world-image", metavar="IMAGE",
                 help="an image (in DIR or elsewhere) of the board lying face up where it defines the world: its "
                 "origin corner at --board-origin, x along its rows, z up; default: the camera frame is the world"),
]  # fmt: skip
BoardOrigin = Annotated[
    str, typer.Option("--board-origin", metavar="X,Y,Z", help="world position (metres) of the world board's origin")
]
FitK3 = Annotated[bool, typer.Option("--fit-k3", help="fit the third radial term too (wide-angle lenses)")]


def calibrate(
    images: Images,
    board: BoardSpec = "9x6",
    square: Square = 0.025,
    out: Out = Path("cameras.json"),
    camera_id: CameraId = "cam0",
    subject: Subject = "rig",
    world_image: WorldImage = None,
    board_origin: BoardOrigin = "0,0,0",
    fit_k3: FitK3 = False,
) -> None:
    """Calibrate one camera with OpenCV from chessboard images and write it to a cameras file."""
    from hdt_service.perception.calibrate import Board, CalibrationError, calibrate, draw_world_axes, write_calibration
    from hdt_service.twin.keys import KeySpaceError, check_chunk

    try:
        check_chunk(camera_id, "--id")
        check_chunk(subject, "--subject")
    except KeySpaceError as e:
        raise typer.BadParameter(str(e)) from None
    try:
        origin = tuple(float(v) for v in board_origin.split(","))
    except ValueError:
        origin = ()
    if len(origin) != 3 or not all(abs(v) < 1e4 for v in origin):
        raise typer.BadParameter(f"--board-origin must be X,Y,Z metres, got {board_origin!r}")
    try:
        spec = Board.parse(board, square)
    except CalibrationError as e:
        raise typer.BadParameter(f"--board/--square: {e}") from None
    if out.suffix.lower() != ".json":
        raise typer.BadParameter(f"--out must name a .json cameras file, got {out}")
    try:
        result = calibrate(images, spec, camera_id=camera_id, fit_k3=fit_k3, world_image=world_image,
                           board_origin=origin)  # fmt: skip
        out.parent.mkdir(parents=True, exist_ok=True)
        write_calibration(out, result, subject=subject)
        preview = None
        if world_image is not None:
            src = world_image if world_image.is_file() else images / world_image
            preview = out.with_suffix(".world.png")
            draw_world_axes(src, result.camera, preview, 3 * spec.square_m)
    except CalibrationError as e:
        raise typer.TyperException(f"hdt calibrate: {e}") from None
    cam = result.camera
    typer.echo(f"calibrated {cam.id} from {len(result.views)} of {len(result.views) + len(result.skipped)} images"
               + (f" (no board in: {', '.join(result.skipped)})" if result.skipped else ""))  # fmt: skip
    typer.echo(f"  {cam.res_w}x{cam.res_h} px, fx {cam.focal_length[0]:.2f} fy {cam.focal_length[1]:.2f} "
               f"cx {cam.center[0]:.2f} cy {cam.center[1]:.2f} px, k1 {cam.radial[0]:.4f} k2 {cam.radial[1]:.4f} "
               f"k3 {cam.radial[2]:.4f}; RMS reprojection {result.rms_px:.3f} px")  # fmt: skip
    if result.world_image is not None:
        c = cam.translation
        typer.echo(f"  world from {result.world_image} (RMS {result.world_rms_px:.3f} px): camera centre "
                   f"({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m; axes drawn in {preview}")  # fmt: skip
    else:
        typer.echo("  extrinsics: the camera frame is the world (no --world-image)")
    typer.echo(f"wrote {out} (subject {subject})")
