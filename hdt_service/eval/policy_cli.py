"""``hdt train policy`` (mounted by ``hdt_service/cli.py``): train (planning), then evaluate and write the card (eval).

SB3 and torch load inside the command.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

TASKS = {"pick-place": "pick_place", "button": "button_press", "drawer": "drawer_open"}
"""Task names on the command line -> env task names."""


def train_policy_command(
    task: Annotated[str, typer.Option(help="pick-place, button or drawer")],
    out: Annotated[Path, typer.Option(help="policy folder to write (policy.zip, obs_norm.npz, card.json/.md, "
                                      "curve.png, checkpoints/)")],
    steps: Annotated[int, typer.Option(min=1, help="environment steps to train (added to a resumed run's)")] = 200_000,
    envs: Annotated[int, typer.Option(min=1, help="parallel envs, one process each")] = 2,
    resume: Annotated[bool, typer.Option("--resume", help="continue the policy in --out")] = False,
    residual: Annotated[str, typer.Option(help="mpc: a residual on the MPC (the hybrid); none: plain PPO")] = "mpc",
    human: Annotated[str, typer.Option(help="training worker: hmm, static, erratic or none")] = "hmm",
    curriculum: Annotated[bool, typer.Option(help="ramp the worker's speed up over the first half")] = True,
    ssm: Annotated[bool, typer.Option(help="the separation limit in the training loop")] = True,
    seed: Annotated[int, typer.Option(min=0, help="training seed")] = 0,
    gamma_adapt: Annotated[float, typer.Option(min=0.0, help="reward weight of -1 per step held by the separation "
                                               "limit (the hybrid paper's adaptation term)")] = 0.05,
    checkpoint_every: Annotated[int, typer.Option(min=0, help="steps between checkpoints (0: none)")] = 50_000,
) -> None:
    """Train a PPO policy on the HRC env (vectorised, normalised, curriculum, limit in the loop) with a card."""
    from hdt_service.eval.policies import finish_card
    from hdt_service.logs import setup_logging
    from hdt_service.planning.ppo import PolicyConfig, PolicyError
    from hdt_service.planning.train import train_policy

    setup_logging("train.policy")
    if task not in TASKS:
        raise typer.BadParameter(f"--task must be one of {', '.join(TASKS)}, got {task!r}")
    if human not in ("hmm", "static", "erratic", "none"):
        raise typer.BadParameter(f"--human must be hmm, static, erratic or none, got {human!r}")
    if out.exists() and not out.is_dir():
        raise typer.BadParameter(f"--out {out} exists and is not a folder")
    if resume and not (out / "policy.zip").is_file():
        raise typer.BadParameter(f"--resume: no policy.zip in {out}")
    try:
        cfg = PolicyConfig(task=TASKS[task], residual=residual, human=human, curriculum=curriculum, ssm=ssm, seed=seed,
                           gamma_adapt=gamma_adapt)
    except PolicyError as e:
        raise typer.BadParameter(str(e)) from None
    card = finish_card(out, cfg, train_policy(cfg, steps, envs, out, resume=resume, checkpoint_every=checkpoint_every))
    ev = card["eval"]
    typer.echo(f"wrote {out}: {card['steps']} steps in {card['train_minutes']} min; held-out success "
               f"{ev['success_rate']:.2f}, collision {ev['collision_rate']:.2f} (card.md, curve.png)")
