"""``hdt demo`` (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def demo(
    headless: Annotated[bool, typer.Option("--headless", help="no Rerun web viewer (for CI); the dashboard, the "
                                           "recording and the summary as always")] = False,
    live: Annotated[bool, typer.Option("--live", help="keep the loop running after the task, until Ctrl-C")] = False,
    out: Annotated[Path, typer.Option(help="folder for every result of the run")] = Path("runs/demo"),
    port: Annotated[
        int | None, typer.Option(min=1, max=65535, help="loopback port of the Zenoh router, checked first (default: "
                                 "HDT_ZENOH_LISTEN, else 7447 or a free port if 7447 is taken)")
    ] = None,
    api_port: Annotated[int | None, typer.Option(min=1, max=65535, help="port of the API and dashboard (default "
                                                 "8000, or a free one if 8000 is taken)")] = None,
    screenshots: Annotated[Path | None, typer.Option(metavar="DIR", help="write dashboard.png (taken during the "
                                                     "task, the worker close) and rerun.png (the recording) "
                                                     "here, with headless Chromium")] = None,
    objects: Annotated[bool, typer.Option("--objects/--no-objects", help="run the object estimator (hdt serve "
                                          "objects) on the simulation twin's depth camera, and take the task's "
                                          "target from its estimate (--no-objects: from the simulation)")] = True,
    lifters: Annotated[bool, typer.Option("--lifters", help="also score every shipped lifter on the bundled "
                                          "synthetic sample, offline (eval/ in --out)")] = False,
) -> None:
    """The whole loop on this machine, each service its own process around a Zenoh router on loopback.

    Perception lifts the bundled recorded clip of a worker at a bench (pose_data/demo) while the robot does a
    pick-and-place task assigned through the HTTP API; the planner, the MuJoCo twin, the object estimator
    (the cube's pose from the twin's depth camera sets the task's target) and the API with its dashboard
    run beside it. Prints the dashboard URL and token; writes OUT/summary.json (task result,
    collisions, minimum separation, controller switches, protective stops, latencies), a Rerun recording
    (OUT/live.rrd) and the services' logs. Stops after the task and one pass of the clip, or on Ctrl-C.
    """
    import logging
    import threading

    from rich.console import Console
    from rich.markdown import Markdown

    from hdt_service.lifecycle import install_stop_signals
    from hdt_service.logs import setup_logging
    from hdt_service.services import demo as d

    setup_logging("demo")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per poll of the task otherwise
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        res = d.run(out, port=port, api_port=api_port, lifters=lifters, headless=headless, live=live, stop=stop,
                    screenshots=screenshots, objects=objects,
                    say=lambda line: typer.echo(f"hdt demo: {line}", err=True))  # fmt: skip
    except d.DemoError as e:
        raise typer.BadParameter(str(e)) from None
    except RuntimeError as e:  # a service did not come up
        raise typer.TyperException(f"hdt demo: {e}") from None
    Console().print(Markdown(d.summary_markdown(res)))
    typer.echo(f"\nresults in {out}/ (summary.json, summary.md, live.rrd, services.log, twin_snapshot.json)")
