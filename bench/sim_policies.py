"""Plausibility of the HRC env's metrics: reference policies over many episodes per task and worker.

``python bench/sim_policies.py [--quick] [--json PATH] [--episodes N]`` prints a
table; the full run writes ``docs/benchmarks/sim_policies.md``.

Controllers (:mod:`hdt_service.planning.reference`, each episode run by
:func:`hdt_service.eval.episodes.run_episode`): ``standing`` (holds the home pose),
``random`` (uniform actions, reseeded per episode), ``scripted`` (stage-following proportional
controller that ignores the worker) and ``reckless`` (drives the gripper at the
nearest worker / obstacle point). What to expect: a standing robot is never hit
by the procedural worker (it does not reach that far); the reckless policy
collides in every episode; the scripted one succeeds unless the worker's hands
are in its way; random actions rarely succeed.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import machine_info, markdown_table, parse_args, write_outputs

REPO = Path(__file__).resolve().parents[1]
HRC_HMM = REPO / "models" / "worker_hmm" / "hrc_worker_hmm.npz"
TASKS = ("button_press", "drawer_open", "pick_place")


def workers() -> list[tuple[str, dict[str, Any]]]:
    out = [("hmm (procedural), p=0.7", {"human": "hmm"}), ("static", {"human": "static"})]
    if HRC_HMM.exists():
        out.append(("hmm (recorded HRC), stand 0.8 m", {"human": "hmm", "hmm_path": str(HRC_HMM), "stand_x_m": 0.8}))
    return out


def run_policy(task: str, env_kwargs: dict[str, Any], policy: str, episodes: int) -> dict[str, Any]:
    from hdt_service.eval.episodes import run_episodes, summarise
    from hdt_service.planning.reference import make_reference
    from hdt_service.sim.env import HRCEnv

    env = HRCEnv(task, **env_kwargs)
    results = run_episodes(env, make_reference(policy, env.cfg), range(episodes))
    m = summarise(results)
    return {"success": m["success_rate"], "collision": m["collision_rate"],
            "collision_human": m["collision_human_rate"], "overtime": m["overtime_rate"],
            "mean_steps": m["mean_steps"], "completion_time_s": m["completion_time_s"],
            "trajectory_deviation_m": m["deviation_m"], "min_separation_m": m["min_separation_m"]}


def main(argv: list[str] | None = None) -> int:
    import argparse

    extra = argparse.ArgumentParser(add_help=False)
    extra.add_argument("--episodes", type=int, default=None)
    known, rest = extra.parse_known_args(argv)
    args = parse_args(__doc__.splitlines()[0], rest)
    from tqdm import tqdm

    episodes = known.episodes or (10 if args.quick else 300)
    jobs = [(t, w, kw, p) for w, kw in workers() for t in TASKS for p in ("standing", "random", "scripted", "reckless")]
    rows = []
    for task, worker, kw, policy in tqdm(jobs, desc="task x worker x policy"):
        rows.append({"task": task, "worker": worker, "policy": policy, **run_policy(task, kw, policy, episodes)})
    cols = ["task", "worker", "policy", "success", "collision", "collision_human", "overtime", "mean_steps",
            "completion_time_s", "trajectory_deviation_m", "min_separation_m"]
    table = markdown_table(rows, cols)
    print(table)
    body = (f"{episodes} episodes (seeds 0..{episodes - 1}) per task, worker and policy; rates are fractions of "
            "episodes; `completion_time_s` is over the successful ones; distances in metres (true, noise-free).\n\n"
            + (__doc__.split("\n\n", 2)[2]) + "\n" + table)
    write_outputs("sim_policies", args, {"episodes": episodes, "rows": rows}, body,
                  machine_info(("numpy", "numba", "pin", "gymnasium", "hmmlearn")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
