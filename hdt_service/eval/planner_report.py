"""Reports of ``hdt eval planner``: ``results.json``, ``episodes.csv``, ``comparison.png`` and a rich table."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from rich.table import Table

from hdt_service.data.outputs import output_folder
from hdt_service.eval.episodes import EpisodeResult

_RATES = {"success_rate": "success", "collision_rate": "collision",
          "contact_while_stopped_rate": "contact (stopped)", "overtime_rate": "overtime"}
"""The outcome rates the chart shows, with their labels."""


def _json_safe(value: Any) -> Any:
    """NaN and infinities as ``null`` (strict JSON), recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def write_episodes_csv(results: dict[str, list[EpisodeResult]], path: Path) -> None:
    """One row per controller and episode: every scalar field of :class:`EpisodeResult`."""
    rows = [r.as_dict() for rs in results.values() for r in rs]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def plot_comparison(summary: dict[str, Any], path: Path) -> None:
    """Two panels: outcome rates (%) per controller; mean smallest separation and deviation (cm) per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(summary["controllers"])
    per = summary["controllers"]
    x = np.arange(len(names))
    fig, (ax_rate, ax_dist) = plt.subplots(1, 2, figsize=(max(8.0, 2.2 * len(names) + 4), 4.6))
    width = 0.8 / len(_RATES)
    for i, (key, label) in enumerate(_RATES.items()):
        ax_rate.bar(x + (i - (len(_RATES) - 1) / 2) * width, [100 * per[n][key] for n in names], width, label=label)
    ax_rate.set_ylabel("episodes (%)")
    ax_rate.set_ylim(0, 100)
    ax_rate.set_title("outcomes", fontsize=10)
    dist = {"min_separation_m": "mean smallest separation", "deviation_m": "deviation from reference path"}
    width = 0.8 / len(dist)
    for i, (key, label) in enumerate(dist.items()):
        ax_dist.bar(x + (i - (len(dist) - 1) / 2) * width, [100 * per[n][key] for n in names], width, label=label)
    ax_dist.axhline(0.0, color="black", lw=0.6)
    ax_dist.set_ylabel("cm")
    ax_dist.set_title("distances (means over episodes)", fontsize=10)
    for ax in (ax_rate, ax_dist):
        ax.set_xticks(x, names)
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, frameon=False)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"hdt eval planner: {summary['task']}, {summary['episodes']} episodes from seed {summary['seed']}, "
                 f"worker {summary['human']}, SSM {'on' if summary['ssm'] else 'off'}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(summary: dict[str, Any], results: dict[str, list[EpisodeResult]], out: str | Path) -> list[Path]:
    """``results.json`` (NaN as ``null``), ``episodes.csv`` and ``comparison.png`` in the folder ``out``."""
    folder = output_folder(out)
    paths = [folder / "results.json", folder / "episodes.csv", folder / "comparison.png"]
    paths[0].write_text(json.dumps(_json_safe(summary), indent=1, allow_nan=False))
    write_episodes_csv(results, paths[1])
    plot_comparison(summary, paths[2])
    return paths


_ROWS = (("success %", "success_rate"), ("collision %", "collision_rate"),
         ("contact with stopped robot %", "contact_while_stopped_rate"), ("overtime %", "overtime_rate"),
         ("protective stop % of steps", "protective_stop_rate"), ("mean steps", "mean_steps"),
         ("completion time s", "completion_time_s"), ("deviation m", "deviation_m"),
         ("min separation m", "min_separation_m"), ("switches / episode", "switches_per_episode"),
         ("decision p50 ms", "decision_ms_p50"), ("decision p99 ms", "decision_ms_p99"))
"""The table's rows: label, ``results.json`` key."""


def _cell(key: str, value: float) -> str:
    if key.endswith("_rate"):
        return f"{100 * value:.1f}"
    return f"{value:.4f}" if key.endswith("_m") else f"{value:.2f}"


def table(summary: dict[str, Any]) -> Table:
    """The table the command prints: one row per metric, one column per controller (rates in %)."""
    t = Table(title=f"hdt eval planner: {summary['task']}, {summary['episodes']} episodes (seeds {summary['seed']}.."
                    f"{summary['seed'] + summary['episodes'] - 1}), worker {summary['human']}, "
                    f"SSM {'on' if summary['ssm'] else 'off'}")
    per = summary["controllers"]
    t.add_column("metric")
    for name in per:
        t.add_column(name, justify="right")
    for label, key in _ROWS:
        t.add_row(label, *(_cell(key, m[key]) for m in per.values()))
    return t
