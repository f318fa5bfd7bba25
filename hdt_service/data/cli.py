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


@app.command("from-recording")
def from_recording(
    rec: Path = typer.Argument(..., help="A bus recording (JSON lines, clients/record.py)."),
    out: Path = typer.Option(..., "--out", help="Human3.6M-format 3D npz to write (positions_3d, 32 joints)."),
    start_ns: int | None = typer.Option(None, "--start-ns", help="Only skeletons with t_ns >= this."),
    end_ns: int | None = typer.Option(None, "--end-ns", help="Only skeletons with t_ns <= this."),
    max_gap: float = typer.Option(0.5, "--max-gap", help="A longer gap between skeletons ends a clip, seconds."),
    min_seconds: float = typer.Option(1.0, "--min-seconds", help="Shorter intervals are left out, seconds."),
) -> None:
    """Convert a bus recording's world skeletons to a Human3.6M-format 3D file (50 Hz, metres, z up).

    One subject per track (track-<id>), one action per continuous interval (Recording NN), resampled
    to 50 Hz on the skeletons' own times. The file is what hdt adapt --motions and hdt eval planner
    --human mocap:FILE.npz read.
    """
    from rich.console import Console
    from rich.table import Table

    from hdt_service.data.h36m import save_3d
    from hdt_service.data.recording import RecordingConversionError, convert_file
    from hdt_service.twin.recording import RecordingError

    if out.is_dir():
        raise typer.BadParameter(f"--out {out} is a folder: name the .npz file to write")
    if not out.parent.is_dir():
        raise typer.BadParameter(f"--out {out}: the folder {out.parent} does not exist")
    try:
        conv = convert_file(rec, start_ns=start_ns, end_ns=end_ns, max_gap_s=max_gap, min_seconds=min_seconds)
    except (RecordingError, RecordingConversionError) as e:
        raise typer.BadParameter(str(e)) from None
    try:
        save_3d(out, conv.positions)
    except OSError as e:
        raise typer.BadParameter(f"--out {out}: cannot write ({e.strerror or e})") from None
    table = Table(title=f"hdt data from-recording {rec} -> {out}")
    for col in ("subject", "action", "source", "skeletons", "frames @ 50 Hz", "seconds", "t_start_ns"):
        table.add_column(col)
    for c in conv.clips:
        table.add_row(c.subject, c.action, c.source, str(c.skeletons), str(c.frames), f"{(c.frames - 1) / 50:.2f}",
                      str(c.t_start_ns))
    console = Console(stderr=True)
    console.print(table)
    if conv.skipped:
        console.print("left out: " + ", ".join(f"{n} {why}" for why, n in sorted(conv.skipped.items())))
    typer.echo(f"wrote {out}: {len(conv.clips)} clip(s), {sum(c.frames for c in conv.clips)} frames")
