"""``hdt data ...`` commands."""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(no_args_is_help=True)


def _split(value: str | None) -> list[str] | None:
    return [v.strip() for v in value.split(",") if v.strip()] if value else None


@app.command("synth")
def synth(
    out: Path = typer.Option(..., "--out", help="Output folder (created if missing)."),
    subjects: str = typer.Option("S1,S5,S6,S7,S8,S9,S11", "--subjects", help="Comma-separated subjects."),
    seed: int = typer.Option(0, "--seed", min=0, help="Random seed (same seed, same data)."),
    seconds_per_action: float = typer.Option(10.0, "--seconds-per-action", help="Length of each take, seconds."),
    detections: bool = typer.Option(False, "--detections", help="Also write data_2d_h36m_det.npz (detector noise)."),
    actions: str | None = typer.Option(None, "--actions", help="Comma-separated action groups (default: all)."),
    takes: int = typer.Option(2, "--takes", help="Takes per action ('Walk', 'Walk 1', ...)."),
    preview: bool = typer.Option(True, "--preview/--no-preview", help="Write preview.png."),
    cameras_file: Path | None = typer.Option(None, "--cameras-file", help="Cameras JSON (default: built-in H36M)."),
) -> None:
    """Generate a synthetic Human3.6M-format set (50 Hz, 4 Human3.6M cameras) into OUT.

    Writes data_3d_h36m.npz (32 joints, world metres, z-up), data_2d_h36m_gt.npz (exact
    projections with distortion), cameras.json, preview.png and with --detections
    data_2d_h36m_det.npz (pixels + confidence).
    """
    from rich.console import Console
    from rich.table import Table

    from hdt_service.data import synth as sy
    from hdt_service.data.actions import ACTIONS
    from hdt_service.data.outputs import output_folder
    from hdt_service.data.synth import describe, synthesize
    from hdt_service.skeleton.camera import CameraFileError, load_cameras

    console = Console()
    try:
        output_folder(out)  # before the work: an existing file there is one error line now, not after it
        rig = load_cameras(cameras_file) if cameras_file is not None else None
        result = synthesize(
            subjects=_split(subjects) or [], seed=seed, seconds_per_action=seconds_per_action,
            actions=_split(actions), takes=takes, detections=detections, rig=rig, progress=True,
        )
    except (ValueError, CameraFileError, sy.PlacementError) as e:
        raise typer.BadParameter(str(e)) from None
    paths = result.write(out, preview=preview)
    info = describe(result)
    table = Table(title=f"hdt data synth -> {out}")
    for col in ("subject", "height m", "takes", "frames"):
        table.add_column(col)
    for s, acts in result.positions_3d.items():
        table.add_row(s, f"{result.bodies[s].height:.3f}", str(len(acts)), str(sum(len(a) for a in acts.values())))
    console.print(table)
    console.print(f"{info['takes']} takes, {info['frames']} frames ({info['seconds']:.0f} s at 50 Hz); "
                  f"actions: {', '.join(_split(actions) or list(ACTIONS))}")
    for p in paths:
        console.print(f"  wrote {p}")
