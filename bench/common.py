"""Shared plumbing for ``bench/*.py``: machine description, argument parsing, report writing.

Every benchmark runs as ``python bench/NAME.py [--quick] [--json PATH]``: it
prints a table; the full run (not ``--quick``) writes ``docs/benchmarks/NAME.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import sys
from collections.abc import Callable
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs" / "benchmarks"


def parse_args(description: str, argv: list[str] | None = None,
               extra: Callable[[argparse.ArgumentParser], None] | None = None) -> argparse.Namespace:
    """The two standard flags, and those ``extra`` adds to the parser (a benchmark's own)."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="spot check, finishes within a minute; writes no docs")
    p.add_argument("--json", type=Path, default=None, help="also write the raw results as JSON here")
    if extra is not None:
        extra(p)
    return p.parse_args(argv)


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info(packages: tuple[str, ...] = ()) -> dict[str, Any]:
    """CPU, core count, memory, OS, Python and the versions of ``packages``."""
    mem_gib = None
    try:
        pages = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        mem_gib = round(pages / 2**30, 1)
    except (ValueError, OSError):
        pass
    versions = {}
    for name in packages:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "memory_gib": mem_gib,
        "os": platform.platform(),
        "python": platform.python_version(),
        "packages": versions,
        "date_utc": datetime.now(UTC).strftime("%Y-%m-%d %H:%M"),
    }


def command_line() -> str:
    """The command that ran this benchmark, as a user would type it."""
    script = Path(sys.argv[0])
    with contextlib.suppress(ValueError):
        script = script.resolve().relative_to(REPO)
    return " ".join(["python", str(script), *sys.argv[1:]])


def cover_in_bursts(rng: np.random.Generator, n: int, fraction: float, mean_len: float) -> np.ndarray:
    """``(n,)`` bool: bursts of geometric length (mean ``mean_len`` frames) at random starts until about
    ``fraction`` of the ``n`` frames are covered (a joint hidden for a while, feet behind a bench)."""
    hidden = np.zeros(n, dtype=bool)
    while hidden.mean() < fraction:
        s = int(rng.integers(0, n))
        hidden[s : s + int(rng.geometric(1.0 / mean_len))] = True
    return hidden


def markdown_table(rows: list[dict[str, Any]], columns: list[str] | None = None) -> str:
    """GitHub-flavoured table of ``rows`` (floats with 3 significant decimals)."""
    if not rows:
        return "(no rows)\n"
    cols = columns or list(rows[0])

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.3g}" if abs(v) < 1000 else f"{v:,.0f}"
        return str(v)

    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(fmt(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(out) + "\n"


def write_outputs(
    name: str,
    args: argparse.Namespace,
    results: dict[str, Any],
    body_markdown: str,
    machine: dict[str, Any],
) -> Path | None:
    """Write ``--json`` (always, if asked) and ``docs/benchmarks/NAME.md`` (full runs only)."""
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": machine, "command": command_line(), **results}, indent=1))
    if args.quick:
        return None
    DOCS.mkdir(parents=True, exist_ok=True)
    pkgs = ", ".join(f"{k} {v}" for k, v in machine["packages"].items())
    header = (
        f"# Benchmark: {name}\n\n"
        f"Command: `{command_line()}`\n\n"
        f"Machine: {machine['cpu']}, {machine['cores']} cores, {machine['memory_gib']} GiB, "
        f"{machine['os']}, Python {machine['python']}; {pkgs}. Run {machine['date_utc']} UTC.\n\n"
    )
    path = DOCS / f"{name}.md"
    path.write_text(header + body_markdown)
    return path
