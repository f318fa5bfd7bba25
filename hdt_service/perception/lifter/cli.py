"""``hdt train lifter --config FILE``."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import typer


def train_lifter_command(
    config: Path = typer.Option(..., "--config", help="training config, TOML or JSON (see lifter/config.py)"),
    out_dir: str = typer.Option(None, "--out-dir", help="override the config's out_dir"),
    models_dir: str = typer.Option(None, "--models-dir", help="override where shipped models are written"),
    steps: int = typer.Option(None, "--steps", help="override the number of steps"),
    max_minutes: float = typer.Option(None, "--max-minutes", help="override the wall-time budget"),
    seed: int = typer.Option(None, "--seed", min=0, help="override the seed (batches, augmentation, "
                             "initialisation)"),
) -> None:
    """Train a lifter (AC-HPE DSTformer, TCN or MLP) and ship the models the config names."""
    from rich.console import Console

    from hdt_service.logs import setup_logging
    from hdt_service.perception.lifter.config import ConfigError, load_config
    from hdt_service.perception.lifter.train import train

    setup_logging("lifter.train")
    console = Console()
    try:
        cfg = load_config(config)
    except ConfigError as e:
        raise typer.BadParameter(str(e)) from None
    changes = {k: v for k, v in {"out_dir": out_dir, "models_dir": models_dir, "steps": steps,
                                 "max_minutes": max_minutes, "seed": seed}.items() if v is not None}
    cmd = "hdt " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    cfg = cfg.model_copy(update={**changes, "command": cmd})
    try:
        state = train(cfg)
    except (FileNotFoundError, ValueError) as e:
        raise typer.TyperException(str(e)) from None
    console.print(f"trained {state['steps_done']} steps in {state['train_seconds'] / 60:.1f} min -> {cfg.out_dir}")
    for name, m in state["shipped"].items():
        acc = ", ".join(f"{k}: P1 {v['p1_mm']:.1f} mm, P2 {v['p2_mm']:.1f} mm" for k, v in m["heldout"].items())
        console.print(f"shipped {name}: {acc}")


def ship_lifter_command(
    run_dir: Path = typer.Argument(..., help="a finished `hdt train lifter` run (its out_dir: config.json, "
                                   "metrics.json)"),
    name: str = typer.Option(..., "--name", help="the shipped model of that run (a [[ship]] name)"),
    models_dir: Path = typer.Option(Path("models"), "--models-dir", help="where to ship it"),
) -> None:
    """Ship a trained lifter: copy its weights and metrics to --models-dir and write its card for that place."""
    from hdt_service.perception.lifter.cards import rerender_card

    try:
        path = rerender_card(run_dir, name, models_dir)
    except (FileNotFoundError, ValueError) as e:
        raise typer.BadParameter(str(e)) from None
    typer.echo(f"shipped {name} -> {path.parent / name}.pt (card {path})")



DEFAULT_PRIOR_DATA = ("../shared/data/mocap_h36m:T01,T02,T04", "../shared/data/mocap_h36m_more/hdm05:T06,T09,T10")
"""The lifters' real training subjects with ground-truth 2D (``configs/issue15/ac_hpe_long.toml``)."""
HELD_OUT_SUBJECTS = frozenset({"T03", "T05", "T07", "T08"})
"""The lifters' validation (T05, T08) and test (T03, T07) subjects in that config: a prior fitted on them would
leak into the numbers that choose and report the lifters."""


def train_pose_prior_command(
    data: list[str] = typer.Option(list(DEFAULT_PRIOR_DATA), "--data", help="FOLDER:SUBJECT,SUBJECT... of a "
                                   "Human3.6M-format folder (data_3d_h36m.npz, data_2d_h36m_gt.npz, cameras.json); "
                                   "repeatable"),
    every: int = typer.Option(5, "--every", min=1, help="use one in N frames of each camera view"),
    out: Path = typer.Option(Path("models/pose_prior.npz"), "--out", help="the prior file; its card beside it (.md)"),
) -> None:
    """Fit the 2D pose prior that fills joints a detector missed for longer than the hold (pose_prior.py)."""
    import numpy as np

    from hdt_service.perception.lifter.cards import HDM05_ACK, acknowledgements_for, sha256
    from hdt_service.perception.lifter.data import load_sequences
    from hdt_service.perception.lifter.pose_prior import fit_pose_prior

    frames, used, folders, subjects = [], [], [], set()
    for spec in data:
        folder, _, names = spec.rpartition(":")
        if not folder or not names:
            raise typer.BadParameter(f"--data {spec!r}: expected FOLDER:SUBJECT[,SUBJECT...]")
        try:
            seqs = load_sequences(folder, names.split(","))
        except (FileNotFoundError, KeyError, ValueError) as e:
            raise typer.BadParameter(f"--data {spec!r}: {e}") from None
        frames += [s.inputs[::every] for s in seqs]
        used.append(f"`{folder}` subjects {names} ({len(seqs)} camera views)")
        folders.append(folder)
        subjects |= set(names.split(","))
    try:
        prior = fit_pose_prior(np.concatenate(frames))
        out.parent.mkdir(parents=True, exist_ok=True)
        prior.save(out)
    except ValueError as e:
        raise typer.TyperException(str(e)) from None
    except OSError as e:
        raise typer.TyperException(f"--out {out}: {e}") from None
    held = ", ".join(sorted(subjects & HELD_OUT_SUBJECTS))
    acks = acknowledgements_for(folders)
    licence = (["- Licence: fitted on HDM05 clips (CC BY-SA 3.0); if you treat this fit as an adaptation of the "
                "data, share it under CC BY-SA 3.0 with the attribution under Data.\n"] if HDM05_ACK in acks else [])
    cmd = "hdt " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    card = out.with_suffix(".md")
    card.write_text(
        f"# 2D pose prior `{out.name}`\n\n"
        "A Gaussian over normalised 2D poses (H36M-17, the lifters' normalised screen x, y; each pose centred on "
        "its joint centroid and divided by its RMS radius): `mean (34,)`, `cov (34, 34)`. The perception service "
        "shows a lifter its conditional mean for a joint the detector has missed for longer than the hold "
        "(`hdt_service/perception/lifter/pose_prior.py`, whose docstring has the method and the validation "
        "numbers; `docs/benchmarks/perception.md` measures it in the service's path).\n\n"
        f"- command: `{cmd}`\n"
        f"- fitted on {prior.frames:,} complete frames (one in {every} of each view's frames, ground-truth 2D through "
        "the Human3.6M camera rigs) of:\n" + "".join(f"  - {u}\n" for u in used) +
        f"- the lifters' validation and test subjects ({', '.join(sorted(HELD_OUT_SUBJECTS))}) in it: "
        f"{held or 'none'}\n"
        f"- file: sha256 `{sha256(out)}`\n" + "".join(licence) +
        "\n## Data\n\n" + "\n\n".join(acks) + "\n")  # fmt: skip
    typer.echo(f"pose prior from {prior.frames} frames -> {out} (card {card})")
