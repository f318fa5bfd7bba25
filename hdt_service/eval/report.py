"""Reports of an evaluation: ``results.json``, ``results.csv``, ``per_action.png`` and a rich table."""

from __future__ import annotations

import csv
import hashlib
import json
from pathlib import Path

from rich.table import Table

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


def plot_per_action(result: EvalResult, path: Path, title: str = "") -> None:
    """Grouped bar chart of P1 and P2 per action (and the mean), millimetres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [*result.per_action, "mean"]
    p1 = [s.p1_mm for s in result.per_action.values()] + [result.mean["p1_mm"]]
    p2 = [s.p2_mm for s in result.per_action.values()] + [result.mean["p2_mm"]]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.7 * len(names) + 2), 4))
    ax.bar(x - 0.2, p1, 0.4, label="P1 (MPJPE)")
    ax.bar(x + 0.2, p2, 0.4, label="P2 (P-MPJPE)")
    ax.set_xticks(x, names, rotation=45, ha="right")
    ax.set_ylabel("error (mm)")
    ax.set_title(title or "per-action error", fontsize=10)
    ax.set_ylim(0, 1.25 * max([*p1, *p2, 1e-3]))  # head room for the legend
    ax.legend(loc="upper right", ncol=2)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(result: EvalResult, out_dir: str | Path, title: str = "") -> list[Path]:
    """``results.json``, ``results.csv`` and ``per_action.png`` into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "results.json", out / "results.csv", out / "per_action.png"]
    write_json(result, paths[0])
    write_csv(result, paths[1])
    plot_per_action(result, paths[2], title)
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
