"""The ``hdt`` command.

Each subsystem owns its commands in its own module (``<subsystem>/cli.py``);
this file only mounts them. Heavy imports (torch, mujoco, zenoh) happen inside
the commands, so ``hdt --help`` stays fast.
"""

from __future__ import annotations

import typer

from hdt_service.data.cli import app as data_app
from hdt_service.eval.cli import app as eval_app

app = typer.Typer(
    name="hdt",
    help="hdt: perception-first human digital twin for human-robot collaboration.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.add_typer(data_app, name="data", help="Generate and inspect Human3.6M-format data.")
app.add_typer(eval_app, name="eval", help="Evaluate lifters and planners.")

train_app = typer.Typer(help="Train models (lifters, policies).", no_args_is_help=True)
app.add_typer(train_app, name="train")
serve_app = typer.Typer(help="Run one service of the twin.", no_args_is_help=True)
app.add_typer(serve_app, name="serve")

# -- commands registered by subsystems (one line each) ----------------------
# lifter:
from hdt_service.perception.lifter.cli import train_lifter_command  # noqa: E402

train_app.command("lifter")(train_lifter_command)
# twin bus:
from hdt_service.services.twin_cli import replay as replay_command  # noqa: E402
from hdt_service.services.twin_cli import serve_twin as serve_twin_command  # noqa: E402

serve_app.command("twin")(serve_twin_command)
app.command("replay")(replay_command)
from hdt_service.viz.cli import viz as viz_command  # noqa: E402

app.command("viz")(viz_command)
# sim:
from hdt_service.services.simtwin_cli import serve_simtwin as serve_simtwin_command  # noqa: E402
from hdt_service.services.simtwin_cli import train_worker_hmm as train_worker_hmm_command  # noqa: E402

serve_app.command("simtwin")(serve_simtwin_command)
train_app.command("worker-hmm")(train_worker_hmm_command)
# perception:
from hdt_service.services.perception_cli import serve_perception  # noqa: E402

serve_app.command("perception")(serve_perception)
# demo:
from hdt_service.services.demo_cli import demo as demo_command  # noqa: E402

app.command("demo")(demo_command)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
