"""Reports of an evaluation: ``results.json``, ``results.csv``, ``per_action.png``, a rich table; a chart of models."""

from __future__ import annotations

import csv
import hashlib
import json
from pathlib import Path

from rich.table import Table

from hdt_service.data.outputs import output_folder
from hdt_service.eval.h36m import METRICS, EvalResult

_LABELS = {"p1_mm": "P1 MPJPE", "p2_mm": "P2 P-MPJPE", "n_mpjpe_mm": "N-MPJPE", "mpjve_mm": "MPJVE"}


def sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_json(result: EvalResult, path: Path) -> None:
    path.write_text(json.dumps(result.to_dict(), indent=1, allow_nan=True))


def write_csv(result: EvalResult, path: Path) -> None:
    """One row per action, then the ``mean`` row (frames = total frames)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["action", *METRICS, "frames"])
        for a, s in result.per_action.items():
            w.writerow([a, *(f"{getattr(s, m):.4f}" for m in METRICS), s.frames])
        total = sum(s.frames for s in result.per_action.values())
        w.writerow(["mean", *(f"{result.mean[m]:.4f}" for m in METRICS), total])


def _per_action_and_mean(result: EvalResult, metric: str) -> list[float]:
    """``metric`` (mm) of every action of ``result``, then its mean over actions: one bar group each."""
    return [getattr(s, metric) for s in result.per_action.values()] + [result.mean[metric]]


def _top(values_mm) -> float:
    """A y-axis top (mm) above every value, with head room for the legend."""
    return 1.25 * max([1e-3, *values_mm])


def axis_top_mm(results: list[EvalResult]) -> float:
    """A y-axis top (mm) that fits P1 and P2 of every action of every result (one scale for a comparison)."""
    return _top(v for r in results for m in ("p1_mm", "p2_mm") for v in _per_action_and_mean(r, m))


def _bar_chart(names: list[str], series: dict[str, list[float]], path: Path, title: str, ymax: float) -> None:
    """Grouped bars: one group per name, one bar per series (label -> values in mm), y from 0 to ``ymax``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    x = np.arange(len(names))
    width = 0.8 / max(len(series), 1)
    fig, ax = plt.subplots(figsize=(max(6.0, (0.35 + 0.2 * len(series)) * len(names) + 2), 4))
    for i, (label, values) in enumerate(series.items()):
        ax.bar(x + (i - (len(series) - 1) / 2) * width, values, width, label=label)
    ax.set_xticks(x, names, rotation=45, ha="right")
    ax.set_ylabel("error (mm)")
    ax.set_title(title, fontsize=10)
    ax.set_ylim(0, ymax)
    ax.legend(loc="upper right", ncol=min(len(series), 4), fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_per_action(result: EvalResult, path: Path, title: str = "", ymax: float | None = None) -> None:
    """Grouped bar chart of P1 and P2 per action (and the mean), millimetres.

    ``ymax``: top of the y axis in mm, the same for every model of a comparison (:func:`axis_top_mm`
    of all of them); default: fitted to this result.
    """
    p1, p2 = _per_action_and_mean(result, "p1_mm"), _per_action_and_mean(result, "p2_mm")
    series = {"P1 (MPJPE)": p1, "P2 (P-MPJPE)": p2}
    _bar_chart([*result.per_action, "mean"], series, path, title or "per-action error",
               ymax if ymax is not None else axis_top_mm([result]))  # fmt: skip


def plot_models(results: dict[str, EvalResult], path: Path, metric: str = "p1_mm", title: str = "") -> None:
    """One chart across models: ``metric`` (mm) per action (and the mean), one bar per model.

    Actions are those of the first result; every result must have the same actions.
    """
    first = next(iter(results.values()))
    names = [*first.per_action, "mean"]
    if any(list(r.per_action) != list(first.per_action) for r in results.values()):
        raise ValueError(f"plot_models: the models' results cover different actions: {sorted(results)}")
    series = {model: _per_action_and_mean(r, metric) for model, r in results.items()}
    _bar_chart(names, series, path, title or f"{_LABELS[metric]} per action, by model",
               _top(v for vs in series.values() for v in vs))  # fmt: skip


def write_report(result: EvalResult, out_dir: str | Path, title: str = "", ymax: float | None = None) -> list[Path]:
    """``results.json``, ``results.csv`` and ``per_action.png`` (y axis up to ``ymax`` mm) into ``out_dir``."""
    out = output_folder(out_dir)  # a file there: OutputFolderError naming it
    paths = [out / "results.json", out / "results.csv", out / "per_action.png"]
    write_json(result, paths[0])
    write_csv(result, paths[1])
    plot_per_action(result, paths[2], title, ymax)
    return paths


def table(result: EvalResult, title: str = "hdt eval h36m") -> Table:
    """The results as a rich table (mm)."""
    t = Table(title=title)
    t.add_column("action")
    for m in METRICS:
        t.add_column(f"{_LABELS[m]} mm", justify="right")
    t.add_column("frames", justify="right")
    for a, s in result.per_action.items():
        t.add_row(a, *(f"{getattr(s, m):.2f}" for m in METRICS), str(s.frames))
    total = sum(s.frames for s in result.per_action.values())
    t.add_row("[bold]mean[/bold]", *(f"[bold]{result.mean[m]:.2f}[/bold]" for m in METRICS), str(total))
    return t
