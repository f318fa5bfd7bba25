"""``hdt adapt`` (mounted by ``hdt_service/cli.py``): adapt a policy to a new worker, measured before and after.

SB3, torch and MuJoCo load inside the command.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hdt_service.eval.policy_cli import TASKS

MOTIONS_HELP = ("the new worker's motion: a Human3.6M-format 3D npz, positions_3d[subject][action] (T, 32 or 17, 3) "
                "world metres, z up (hdt data from-recording converts a bus recording); split by clip into "
                "fine-tune and held-out clips")  # fmt: skip
POLICY_HELP = "hybrid or ppo (the shipped policy of the task), or a policy folder / its policy.zip"


def adapt_command(
    motions: Annotated[Path, typer.Option(help=MOTIONS_HELP)],
    out: Annotated[Path, typer.Option(help="output folder: the adapted policy (policy.zip, card.md), results.json, "
                                      "episodes.csv, comparison.png, the split (finetune.npz, heldout.npz)")],
    task: Annotated[str, typer.Option(help="pick-place, button or drawer")] = "pick-place",
    policy: Annotated[str, typer.Option(help=POLICY_HELP)] = "hybrid",
    steps: Annotated[int, typer.Option(min=1, help="PPO fine-tuning steps")] = 20_000,
    episodes: Annotated[int, typer.Option(min=1, help="held-out evaluation episodes, before and after each")] = 30,
    seed: Annotated[int, typer.Option(min=0, help="first held-out episode seed (both sides run the same seeds)")] = 0,
    envs: Annotated[int, typer.Option(min=1, help="parallel fine-tuning envs, one process each")] = 2,
    finetune_seed: Annotated[int, typer.Option(min=0, help="seed of the fine-tuning (PPO and its envs)")] = 1,
    workers: Annotated[int, typer.Option(min=1, help="processes running the evaluation episodes")] = 2,
    new_fraction: Annotated[float, typer.Option(min=0.0, max=1.0, help="share of fine-tuning episodes that replay "
                                                "a new clip (D_new); the rest replay the policy's training worker (D)")
                            ] = 0.5,
    placement: Annotated[str, typer.Option(help="bench: each clip's working position put 0.8 m from the robot base, "
                                           "facing it (motion recorded elsewhere); recorded: the clips stay where they "
                                           "are (world skeletons of this cell, from hdt data from-recording)")
                         ] = "bench",
    ssm: Annotated[str, typer.Option(help="on: the separation limit in the fine-tuning loop and in both measurements, "
                                     "as the product runs; off: the raw policy on both sides and in training (how "
                                     "the A-IPPO paper measures adaptation: the policy itself must keep clear)")
                   ] = "on",
    progress: Annotated[bool, typer.Option(help="progress bars")] = True,
) -> None:
    """Adapt a policy to a new worker: D union D_new, fine-tune, and before / after on held-out clips.

    The motions are split by clip (every third clip, in sorted order, is held out). The fine-tune
    clips extend the worker model (the HMM refitted, the replayed clip set) and the replay set; PPO
    fine-tunes the policy on episodes of D union D_new. Before and after are measured on the held-out
    clips (with the separation limit unless --ssm off), as hdt eval planner --human mocap:OUT/heldout.npz
    measures them (recorded:OUT/heldout.npz with --placement recorded).
    """
    from hdt_service.data.outputs import OutputFolderError, output_folder
    from hdt_service.eval import adapt as ad
    from hdt_service.logs import setup_logging
    from hdt_service.planning.adapt import AdaptError, FinetuneConfig
    from hdt_service.planning.ppo import PolicyError

    setup_logging("adapt")
    if task not in TASKS:
        raise typer.BadParameter(f"--task must be one of {', '.join(TASKS)}, got {task!r}")
    if placement not in ad.PLACEMENTS:
        raise typer.BadParameter(f"--placement must be one of {', '.join(ad.PLACEMENTS)}, got {placement!r}")
    if ssm not in ("on", "off"):
        raise typer.BadParameter(f"--ssm must be on or off, got {ssm!r}")
    if not motions.is_file():
        raise typer.BadParameter(f"--motions {motions}: no such file")
    try:
        output_folder(out)
        if (out / "policy.zip").exists() and (out / "results.json").exists():
            raise typer.BadParameter(f"--out {out} already holds an adapted policy (results.json): name a new folder")
        req = ad.AdaptRequest(motions=motions, task=TASKS[task], policy=policy, out=out,
                              finetune=FinetuneConfig(steps=steps, envs=envs, new_fraction=new_fraction,
                                                       seed=finetune_seed),
                              episodes=episodes, seed=seed, workers=workers, placement=placement, ssm=ssm == "on",
                              command=ad.command_line(["adapt", "--motions", str(motions), "--task", task, "--policy",
                                                       policy, "--steps", str(steps), "--episodes", str(episodes),
                                                       "--seed", str(seed), "--envs", str(envs), "--finetune-seed",
                                                       str(finetune_seed), "--workers",
                                                       str(workers), "--new-fraction", str(new_fraction),
                                                       "--placement", placement, "--ssm", ssm, "--out",
                                                       str(out)]))  # fmt: skip
        ad.resolve_policy(req.task, policy)  # a bad --policy before anything is written
        summary = ad.adapt(req, echo=lambda line: typer.echo(line, err=True), bars=progress)
    except (AdaptError, PolicyError, OutputFolderError) as e:
        raise typer.BadParameter(str(e)) from None
    ctrl = summary["adaptation"]["controller"]
    b, a = summary["before"]["controllers"][ctrl], summary["after"]["controllers"][ctrl]
    held = ", ".join(summary["split"]["heldout"])
    typer.echo(f"{ctrl} on {summary['before']['episodes']} held-out episodes ({held}): "
               f"success {b['success_rate']:.1%} -> {a['success_rate']:.1%}, collision {b['collision_rate']:.1%} -> "
               f"{a['collision_rate']:.1%}, overtime {b['overtime_rate']:.1%} -> {a['overtime_rate']:.1%}; "
               f"{summary['adaptation']['minutes']:.1f} min; wrote {out}/results.json, {out}/policy.zip, {out}/card.md")
