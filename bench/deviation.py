"""Where the planner's deviation from the reference path comes from, with and without the MPC's path pull.

``python bench/deviation.py [--quick] [--json PATH] [--task button_press] [--controller mpc]
[--episodes 100] [--seed 7000]`` prints a table; the full run writes ``docs/benchmarks/deviation.md``.

The issue's ``deviation_m`` is the mean distance of the TCP from the stage's straight reference path
(:class:`~hdt_service.sim.tasks.EpisodeMetrics`). This runs the controller under the ISO/TS 15066
separation limit against the default HMM worker (the episodes of ``hdt eval planner``, seeds S..S+N-1)
and splits every step's share of that sum (``env.metrics``' running sum before and after the step) by
the task's stage, by what the limit did (held: a protective stop; slowed: speed scale < 1; free) and by
the true gap to the worker. Each row: the fraction of all steps, the mean deviation of those steps (m)
and their contribution (their deviation summed over all steps, m: the rows of one split add up to the
per-step mean). It runs the MPC as shipped (``MPCConfig()``) and with ``w_path = 0``, the MPC before its
pull to the stage's path, side by side on the same seeds.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import machine_info, markdown_table, parse_args, write_outputs

GAPS_M = ((-np.inf, 0.1), (0.1, 0.2), (0.2, 0.3), (0.3, np.inf))
"""Bins of the true robot-worker gap, metres (below 0: the worker touching the held robot)."""


def run(task: str, controller: str, seeds: range, mpc: Any) -> tuple[np.ndarray, np.ndarray]:
    """Per step ``(stage, held, slowed, d_rh, deviation)`` and per episode ``(deviation_m, steps, success)``."""
    from hdt_service.planning.factory import make_controller
    from hdt_service.planning.ssm import SSMConfig
    from hdt_service.sim.env import HRCEnv

    env = HRCEnv(task)
    ctrl = make_controller(controller, task, env.cfg, limit=SSMConfig(), mpc=mpc)
    steps, episodes = [], []
    for seed in seeds:
        env.reset(seed=seed)
        ctrl.reset(seed)
        done, info = False, {}
        while not done:
            action = ctrl.act(env.state)
            before = env.metrics._dev_sum
            _, _, terminated, truncated, info = env.step(action.to_array())
            steps.append((env.status.stage, action.stop, not action.stop and action.speed_scale < 1.0, env.d_rh,
                          env.metrics._dev_sum - before))
            done = terminated or truncated
        episodes.append((info["trajectory_deviation_m"], info["steps"], info["success"]))
    return np.asarray(steps, dtype=np.float64), np.asarray(episodes, dtype=np.float64)


def split(steps: np.ndarray) -> list[dict[str, Any]]:
    """The rows of the module docstring for one run."""
    from hdt_service.sim.tasks import STAGES

    n = len(steps)
    held, slowed = steps[:, 1] > 0, steps[:, 2] > 0
    groups = [("limit", "held", held), ("limit", "slowed", slowed), ("limit", "free", ~held & ~slowed)]
    groups += [("stage", STAGES[int(s)], steps[:, 0] == s) for s in np.unique(steps[:, 0])]
    groups += [("gap to worker", f"< {hi:.1f} m" if not np.isfinite(lo) else f">= {lo:.1f} m" if not np.isfinite(hi)
                else f"{lo:.1f}-{hi:.1f} m", (steps[:, 3] >= lo) & (steps[:, 3] < hi)) for lo, hi in GAPS_M]
    rows = []
    for kind, name, m in groups:
        if not m.any():
            continue
        rows.append({"split": kind, "steps": name, "share": round(float(m.mean()), 3),
                     "mean_dev_m": round(float(steps[m, 4].mean()), 4),
                     "contribution_m": round(float(steps[m, 4].sum() / n), 4)})
    return rows


def main(argv: list[str] | None = None) -> int:
    extra = argparse.ArgumentParser(add_help=False)
    extra.add_argument("--task", default="button_press", choices=("pick_place", "button_press", "drawer_open"))
    extra.add_argument("--controller", default="mpc", choices=("mpc", "switcher", "hybrid"))
    extra.add_argument("--episodes", type=int, default=None)
    extra.add_argument("--seed", type=int, default=7000)
    known, rest = extra.parse_known_args(argv)
    args = parse_args(__doc__.splitlines()[0], rest)
    from hdt_service.planning.mpc import MPCConfig

    episodes = known.episodes or (10 if args.quick else 100)
    seeds = range(known.seed, known.seed + episodes)
    variants = {"shipped": MPCConfig(), "w_path=0": replace(MPCConfig(), w_path=0.0)}
    summary, rows = [], []
    for label, cfg in variants.items():
        steps, eps = run(known.task, known.controller, seeds, cfg)
        summary.append({"mpc": label, "w_path": cfg.w_path, "episodes": episodes,
                        "success": round(float(eps[:, 2].mean()), 3), "mean_steps": round(float(eps[:, 1].mean()), 1),
                        "deviation_m": round(float(eps[:, 0].mean()), 4),
                        "per_step_deviation_m": round(float(steps[:, 4].mean()), 4)})
        rows += [{"mpc": label, **r} for r in split(steps)]
    head = markdown_table(summary)
    body = markdown_table(rows, ["mpc", "split", "steps", "share", "mean_dev_m", "contribution_m"])
    print(head)
    print(body)
    md = (f"Task `{known.task}`, controller `{known.controller}` under the separation limit, the default HMM "
          f"worker, seeds {seeds.start}-{seeds.stop - 1}; `deviation_m` is the mean over episodes (what "
          "`hdt eval planner` reports), `per_step_deviation_m` the mean over all steps (what the splits add up "
          f"to). See the module docstring of `bench/deviation.py`.\n\n{head}\n\n{body}\n")
    write_outputs("deviation", args, {"task": known.task, "controller": known.controller, "seeds": [seeds.start,
                  seeds.stop], "summary": summary, "rows": rows}, md, machine_info(("numpy", "pin", "daqp")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
