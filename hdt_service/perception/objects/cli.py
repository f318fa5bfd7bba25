"""``hdt objects estimate`` and ``hdt train viewpoint-encoder`` (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(help="Object 6D pose from depth (OVE6D-style): estimate.", no_args_is_help=True)


@app.command("estimate")
def estimate_command(
    mesh: Annotated[Path, typer.Option(help="the object's 3D model: .ply, .obj or .stl, in metres")],
    depth: Annotated[Path, typer.Option(help="depth image: .npy float metres, or 16-bit .png millimetres; "
                                        "0 = missing")],
    intrinsics: Annotated[Path, typer.Option(help='camera JSON {"fx", "fy", "cx", "cy", "width", "height"}')],
    out: Annotated[Path, typer.Option(help='result JSON {"R": 3x3, "t": [x, y, z] metres, "score", "ms"}: '
                                      "model to camera (x right, y down, z forward)")],
    mask: Annotated[Path | None, typer.Option(help=".png, non-zero = object (default: plane removal and "
                                              "clustering find it)")] = None,
    symmetric: Annotated[bool, typer.Option("--symmetric", help="the object has symmetries (candidates "
                                            "are told apart by ADD-S)")] = False,
    encoder: Annotated[str, typer.Option(help="viewpoint descriptor: auto (learned if its card measured "
                                         "better), learned, classical, or a .pt file")] = "auto",
    views: Annotated[int, typer.Option(min=50, max=50000, help="codebook viewpoints on the sphere")] = 2000,
    cache_dir: Annotated[Path | None, typer.Option(help="codebook cache (default $HDT_OBJECTS_CACHE or "
                                                   "~/.cache/hdt/objects)")] = None,
    icp: Annotated[bool, typer.Option(help="refine with point-to-plane ICP")] = True,
) -> None:
    """Estimate one object's 6D pose in one depth frame and write it as JSON."""
    import json

    from hdt_service.perception.objects.codebook import get_codebook
    from hdt_service.perception.objects.encoder import EncoderError, load_encoder
    from hdt_service.perception.objects.estimate import EstimationError, Estimator, EstimatorConfig
    from hdt_service.perception.objects.io import InputError, read_depth, read_intrinsics, read_mask, write_result
    from hdt_service.perception.objects.model import MeshError, load_mesh

    try:
        model = load_mesh(mesh)
        K = read_intrinsics(intrinsics)
        d = read_depth(depth)
        m = read_mask(mask) if mask is not None else None
        enc = load_encoder(encoder)
    except (MeshError, InputError, EncoderError) as e:
        raise typer.BadParameter(str(e)) from None
    if d.shape != (K.height, K.width):
        raise typer.BadParameter(f"{depth}: depth image is {d.shape[1]}x{d.shape[0]}, {intrinsics} says "
                                 f"{K.width}x{K.height}")
    if m is not None and m.shape != d.shape:
        raise typer.BadParameter(f"{mask}: mask is {m.shape[1]}x{m.shape[0]}, the depth {d.shape[1]}x{d.shape[0]}")
    if out.exists() and out.is_dir():
        raise typer.BadParameter(f"--out {out} is a directory")
    cb = get_codebook(model, enc, views, directory=cache_dir, progress=True)
    est = Estimator(model, cb, enc, EstimatorConfig(icp=icp), symmetric=symmetric)
    try:
        result = est.estimate(d, K, m)
    except EstimationError as e:
        raise typer.TyperException(f"no pose: {e}") from None
    try:
        write_result(out, result.to_json())
    except OSError as e:
        raise typer.TyperException(f"--out {out}: {e}") from None
    typer.echo(json.dumps({"out": str(out), "score": round(result.score, 4), "ms": round(result.ms, 1)}))


def train_viewpoint_encoder_command(
    meshes: Annotated[int, typer.Option(min=4, help="procedural training meshes")] = 300,
    views: Annotated[int, typer.Option(min=4, help="directions per training mesh (two renders each)")] = 12,
    steps: Annotated[int, typer.Option(min=1, help="optimiser steps (at most)")] = 1500,
    max_minutes: Annotated[float, typer.Option(min=0.1, help="wall-time budget of the optimisation")] = 5.0,
    threads: Annotated[int, typer.Option(min=1, help="torch threads (1 on a shared machine)")] = 1,
    seed: Annotated[int, typer.Option(min=0, help="seed of meshes, views, noise and initialisation")] = 0,
    out: Annotated[Path, typer.Option(help="weights file (its .json, .md card and .curve.png go beside it)")] = Path(
        "models/viewpoint_encoder/viewpoint_encoder.pt"),
) -> None:
    """Train the OVE6D-style viewpoint encoder on renders of procedurally generated meshes (CPU)."""
    from hdt_service.logs import setup_logging
    from hdt_service.perception.objects.train import TrainConfig, train

    setup_logging("objects.train")
    if out.suffix != ".pt":
        raise typer.BadParameter(f"--out {out}: the weights file must end in .pt")
    cfg = TrainConfig(n_meshes=meshes, n_views=views, steps=steps, max_minutes=max_minutes, threads=threads,
                      seed=seed, out=str(out))
    info = train(cfg)
    typer.echo(f"wrote {out} (+ .json, .md, .curve.png): retrieval top-1 within 15 deg "
               f"{info['retrieval_top1_within_15deg']}")
