"""The ``hdt`` command.

Each subsystem owns its commands in its own module (``<subsystem>/cli.py``);
this file only mounts them. Heavy imports (torch, mujoco, zenoh) happen inside
the commands, so ``hdt --help`` stays fast.
"""

from __future__ import annotations

import sys
from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from hdt_service.data.cli import app as data_app
from hdt_service.eval.cli import app as eval_app

USAGE_EXIT = 2
"""Exit status of a usage error (a bad flag or value), as click's ``UsageError``; other failures exit 1."""


def error_line(e: typer.TyperException) -> str:
    """The one line ``hdt`` prints for ``e``: ``error: <what is wrong>`` (plus where the help is, for usage errors)."""
    if isinstance(e, typer.BadParameter) and e.param is None and e.param_hint is None:
        text = e.message  # raised by a command body: its message says which option
    else:
        text = e.format_message()
    line = f"error: {' '.join(text.split())}"
    ctx = getattr(e, "ctx", None)
    if e.exit_code == USAGE_EXIT and ctx is not None:
        line += f" (see {ctx.command_path} --help)"
    return line


class HdtGroup(TyperGroup):
    """The root group: every error of every command is one line on stderr, never a traceback or a box.

    Usage errors (a bad flag, :class:`typer.BadParameter` from a command) exit 2; the other
    errors (click's ``ClickException``, as typer vendors it: a service that cannot start) exit 1.
    """

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        try:
            rv = super().main(*args, standalone_mode=False, **kwargs)
        except typer.TyperException as e:  # click's exceptions, as typer vendors them
            if type(e).__name__ == "NoArgsIsHelpError":  # `hdt serve`: the group's help, as click prints it
                e.show()  # type: ignore[attr-defined]
            else:
                typer.echo(error_line(e), err=True)
            sys.exit(e.exit_code)
        except typer.Abort:
            typer.echo("error: aborted", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) and not isinstance(rv, bool) else 0)


app = typer.Typer(
    name="hdt",
    cls=HdtGroup,
    help="hdt: perception-first human digital twin for human-robot collaboration.",
    epilog="Logging: HDT_LOG_LEVEL (DEBUG, INFO (default), WARNING, ERROR). Settings: HDT_* variables and the "
    "TOML file named by HDT_CONFIG (docs/conventions.md).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode=None,  # plain click help: flags shown as flags (rich help prints `--loop <bool>`)
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _print_version(value: bool) -> None:
    if value:
        from hdt_service import version_line

        typer.echo(version_line())
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", is_eager=True, callback=_print_version, help="print the version (and the "
                           "git commit in a checkout) and exit")
    ] = False,
) -> None:
    """hdt: perception-first human digital twin for human-robot collaboration."""


app.add_typer(data_app, name="data", help="Make Human3.6M-format data: synth, from-recording (a bus recording's "
              "skeletons).")  # fmt: skip
app.add_typer(eval_app, name="eval", help="Evaluate: h36m, planner (3D poses: a lifter or predictions on "
              "Human3.6M-format data; controllers over seeded simulated HRC episodes).")  # fmt: skip

train_app = typer.Typer(help="Train models: lifter, ship-lifter (a trained candidate to models/), pose-prior (the "
                        "2D prior that fills joints a detector missed), worker-hmm (the simulated worker's arm "
                        "motion), policy (PPO), viewpoint-encoder (object pose).",
                        no_args_is_help=True)  # fmt: skip
app.add_typer(train_app, name="train")
serve_app = typer.Typer(help="Run one service of the twin: twin, perception, objects, simtwin, planner, api, router.",
                        no_args_is_help=True)  # fmt: skip
app.add_typer(serve_app, name="serve")

# -- commands registered by subsystems (one line each) ----------------------
# lifter:
from hdt_service.perception.lifter.cli import (  # noqa: E402
    ship_lifter_command,
    train_lifter_command,
    train_pose_prior_command,
)

train_app.command("lifter")(train_lifter_command)
train_app.command("ship-lifter")(ship_lifter_command)
train_app.command("pose-prior")(train_pose_prior_command)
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
# planning:
from hdt_service.eval.policy_cli import train_policy_command  # noqa: E402

train_app.command("policy")(train_policy_command)
from hdt_service.eval.adapt_cli import adapt_command  # noqa: E402

app.command("adapt")(adapt_command)
# perception:
from hdt_service.services.perception_cli import serve_perception  # noqa: E402

serve_app.command("perception")(serve_perception)
from hdt_service.perception.calibrate_cli import calibrate as calibrate_command  # noqa: E402

app.command("calibrate")(calibrate_command)
# objects (6D pose from depth):
from hdt_service.perception.objects.cli import app as objects_app  # noqa: E402
from hdt_service.perception.objects.cli import train_viewpoint_encoder_command  # noqa: E402

app.add_typer(objects_app, name="objects")
train_app.command("viewpoint-encoder")(train_viewpoint_encoder_command)
from hdt_service.services.objects_cli import serve_objects  # noqa: E402

serve_app.command("objects")(serve_objects)
from hdt_service.services.planner_cli import serve_planner  # noqa: E402

serve_app.command("planner")(serve_planner)
# api:
from hdt_service.services.api_cli import serve_api  # noqa: E402

serve_app.command("api")(serve_api)
# demo:
from hdt_service.services.demo_cli import demo as demo_command  # noqa: E402

app.command("demo")(demo_command)
# up, router, health:
from hdt_service.services.up_cli import health as health_command  # noqa: E402
from hdt_service.services.up_cli import serve_router  # noqa: E402
from hdt_service.services.up_cli import up as up_command  # noqa: E402

app.command("up")(up_command)
serve_app.command("router")(serve_router)
app.command("health")(health_command)
# warm-up:
from hdt_service.services.warm_up_cli import warm_up_command  # noqa: E402

app.command("warm-up")(warm_up_command)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
