"""``hdt demo`` (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def demo(
    out: Annotated[Path, typer.Option(help="folder for every result of the run")] = Path("runs/demo"),
    episodes: Annotated[int, typer.Option(min=1, help="simulated episodes per task")] = 5,
    port: Annotated[
        int | None, typer.Option(min=1, max=65535, help="loopback port of the twin hub, checked first (default: "
                                 "HDT_ZENOH_LISTEN, else 7447 or a free port if 7447 is taken)")
    ] = None,
) -> None:
    """The whole loop on this machine: lifters on the bundled sample, the live twin over Zenoh, the simulation."""
    from rich.console import Console
    from rich.markdown import Markdown

    from hdt_service.logs import setup_logging
    from hdt_service.services import demo as d

    setup_logging("demo")
    try:
        res = d.run(out, episodes=episodes, port=port)
    except d.DemoError as e:
        raise typer.BadParameter(str(e)) from None
    Console().print(Markdown(d.summary_markdown(res)))
    typer.echo(f"\nresults in {out}/ (summary.md, summary.json, eval/<model>/, eval/models.png, live.rrd, "
               "twin_snapshot.json)")
