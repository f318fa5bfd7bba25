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

