"""``hdt demo`` (mounted by ``hdt_service/cli.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def demo(
    out: Annotated[Path, typer.Option(help="folder for every result of the run")] = Path("runs/demo"),
    episodes: Annotated[int, typer.Option(min=1, help="simulated episodes per task")] = 5,
    port: Annotated[
        int | None, typer.Option(help="loopback port of the twin hub (default: HDT_ZENOH_LISTEN or 7447)")
    ] = None,
) -> None:
    """The whole loop on this machine: lifters on the bundled sample, the live twin over Zenoh, the simulation."""
    from rich.console import Console
    from rich.markdown import Markdown

    from hdt_service.logs import setup_logging
    from hdt_service.services import demo as d

    setup_logging("demo")
    res = d.run(out, episodes=episodes, port=port)
    Console().print(Markdown(d.summary_markdown(res)))
    typer.echo(f"\nresults in {out}/ (summary.md, summary.json, eval/<model>/, live.rrd, twin_snapshot.json)")
