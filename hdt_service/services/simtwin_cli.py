"""Commands of the simulation: ``hdt serve simtwin`` and ``hdt train worker-hmm`` (mounted by ``hdt_service/cli.py``).

Only typer is imported here; MuJoCo, Pinocchio and hmmlearn load inside the commands.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from hdt_service.services.cli_options import Connect, Listen, endpoint_fields


def serve_simtwin(
    task: Annotated[str | None, typer.Option(help="fixture on the board: pick_place, button_press, drawer_open or "
                                             "none [default: pick_place]")] = None,
    rate: Annotated[float | None, typer.Option(help="tick rate, Hz (execution, mirroring, robot state) "
                                               "[default: 50]")] = None,
    command_timeout: Annotated[float | None, typer.Option(help="seconds after which a command is stale: hold "
                                                          "[default: 0.5]")] = None,
    physics: Annotated[bool | None, typer.Option("--physics", help="MuJoCo dynamics instead of kinematic "
                                                 "mirroring")] = None,
    seed: Annotated[int | None, typer.Option(min=0, help="seed of the task fixture (board start and speed) "
                                             "[default: 0]")] = None,
    objects: Annotated[str | None, typer.Option(help="truth (object poses on the bus move the sim's objects) or "
                                                "estimated (they set the scene's target; the sim keeps its own) "
                                                "[default: truth]")] = None,
    listen: Listen = None,
    connect: Connect = None,
) -> None:
    """Run the MuJoCo twin: mirror humans, objects and robot commands from the bus, publish robot state and scene.

    Configured by HDT_CELL, HDT_ZENOH_MODE, HDT_ZENOH_CONNECT (default tcp/127.0.0.1:7447; or --connect),
    HDT_ZENOH_LISTEN (or --listen) and HDT_SKELETON_STALE_S. Renders on the queryable
    hdt/<cell>/sim/render?camera=overview;depth=0.
    """
    from hdt_service.config import validation_message
    from hdt_service.services import simtwin

    given = {"rate_hz": rate, "command_timeout_s": command_timeout, "physics": physics, "seed": seed,
             "objects": objects}
    try:
        # options given override the environment's HDT_SIMTWIN__* settings, which override the defaults
        settings = simtwin.SimTwinSettings(**endpoint_fields(listen, connect))
        section = {**settings.simtwin.model_dump(), **{k: v for k, v in given.items() if v is not None}}
        if task is not None:
            section["task"] = None if task == "none" else task
        settings = settings.model_copy(update={"simtwin": simtwin.SimTwinConfig.model_validate(section)})
    except ValueError as e:  # pydantic's ValidationError included
        raise typer.BadParameter(validation_message(e)) from None
    try:
        simtwin.run(settings)
    except Exception as e:  # zenoh.ZError and the like: say what failed, exit non-zero
        raise typer.TyperException(f"hdt serve simtwin: {type(e).__name__}: {e}") from None


def train_worker_hmm(
    data: Annotated[Path, typer.Option(help="Human3.6M-format 3D npz, e.g. the recorded HRC motions")],
    out: Annotated[Path, typer.Option(help="where to write the model (.npz); a .json summary and .png go next to it")],
    states: Annotated[int, typer.Option(help="hidden states")] = 8,
    subjects: Annotated[str | None, typer.Option(help="comma-separated subjects to use (default: all)")] = None,
    holdout: Annotated[
        str | None, typer.Option(help="comma-separated subjects left out of the fit and scored (log-likelihood)")
    ] = None,
    iterations: Annotated[int, typer.Option(help="EM iterations")] = 50,
    seed: Annotated[int, typer.Option(min=0, help="random seed")] = 0,
) -> None:
    """Fit the worker-arm HMM (hand positions relative to the pelvis) on recorded clips, for the sim's worker."""
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from hdt_service.data.h36m import H36MFormatError, iter_clips, load_world_motion
    from hdt_service.sim.human import HumanModelError, WorkerHMM

    if states < 2:
        raise typer.BadParameter("--states must be at least 2")
    try:
        positions = load_world_motion(data)
    except H36MFormatError as e:
        raise typer.BadParameter(str(e)) from None
    held = [x.strip() for x in holdout.split(",")] if holdout else []
    chosen = [x.strip() for x in subjects.split(",")] if subjects else sorted(set(positions) - set(held))
    missing = sorted((set(chosen) | set(held)) - set(positions))
    if missing:
        raise typer.BadParameter(f"subjects {missing} not in {data} (has {sorted(positions)})")
    if set(chosen) & set(held):
        raise typer.BadParameter(f"subjects {sorted(set(chosen) & set(held))} are both fitted and held out")
    clips = [c for _, _, c in iter_clips(positions, chosen)]
    with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn()) as progress:
        progress.add_task(f"fitting {states}-state HMM on {len(clips)} clips", total=None)
        try:
            hmm = WorkerHMM.fit(clips, n_states=states, n_iter=iterations, seed=seed)
        except HumanModelError as e:
            raise typer.BadParameter(str(e)) from None
    out.parent.mkdir(parents=True, exist_ok=True)
    hmm.save(out)
    summary = {"data": str(data), "subjects": chosen, "clips": len(clips), "states": states,
               "iterations": iterations, "seed": seed, **hmm.meta,
               "train_log_likelihood_per_frame": hmm.log_likelihood_per_frame(clips),
               "mean_dwell_s": [round(float(v), 3) for v in hmm.mean_dwell_s()],
               "state_means_m": hmm.means.round(4).tolist()}
    if held:
        held_clips = [c for _, _, c in iter_clips(positions, held)]
        summary["holdout"] = held
        summary["holdout_log_likelihood_per_frame"] = hmm.log_likelihood_per_frame(held_clips)
    out.with_suffix(".json").write_text(json.dumps(summary, indent=1))
    _plot_states(hmm, out.with_suffix(".png"))
    scores = f"log-likelihood/frame {summary['train_log_likelihood_per_frame']:.2f} (fit)"
    if held:
        scores += f", {summary['holdout_log_likelihood_per_frame']:.2f} (held out: {','.join(held)})"
    typer.echo(f"wrote {out} ({hmm.n_states} states kept of {states}; {hmm.meta['frames']} frames; {scores}), "
               f"{out.with_suffix('.json')}, {out.with_suffix('.png')}")


def _plot_states(hmm, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for ax, (i, j, xl, yl) in zip(axes, [(0, 1, "front (m)", "left (m)"), (0, 2, "front (m)", "up (m)")],
                                  strict=True):
        for hand, off, colour in (("left", 0, "tab:blue"), ("right", 3, "tab:orange")):
            ax.scatter(hmm.means[:, off + i], hmm.means[:, off + j], s=40 + 400 * hmm.mean_dwell_s() /
                       max(hmm.mean_dwell_s().max(), 1e-9), c=colour, alpha=0.7, label=f"{hand} wrist")
        ax.scatter([0], [0], marker="+", c="k", label="pelvis")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_aspect("equal")
    axes[0].legend(fontsize=7)
    fig.suptitle("worker HMM: state means of the wrists, body frame (size ~ mean dwell)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
