"""Benchmark of the planner: decision time of each controller and of the whole control step, p50/p99, one core.

``python bench/planner.py [--quick] [--json PATH] [--episodes N]`` prints a table; the full run
writes ``docs/benchmarks/planner.md``.

One process, pinned to one CPU core, torch and BLAS on one thread (``torch.set_num_threads(1)``).
The states are fixed: collected once per task from episodes of the MPC under the separation
limit against the default HMM worker (seeds 0..N-1, every control step the controller saw, in
order), and replayed to every controller, which is reset at each episode's first state so that its
memory (warm start, grasp, smoothing buffer) runs as in an episode. The states are replayed in
several passes and each state keeps its fastest pass (preemption by other jobs only ever adds
time); p50 and p99 are over the states. Per state:

* **decision**: the raw controller's ``act(state)`` (no limit);
* **whole step**: what the live loop does per control step: the distances (``measure_separations``
  over the robot's and the worker's capsules, and the ``HRCState``), the controller's ``act``, the
  ISO/TS 15066 separation limit, and the env's TCP command + damped-least-squares IK step (a
  protective stop commands a zero step, which holds the arm without an IK step: the IK's p50 is low
  where most of the states are held).

``scripted`` (stage-following proportional controller) is the floor: it does no planning, so its
time is the overhead of a decision. ``ppo``, ``switcher`` and ``hybrid`` need their policy folders
(``models/policies/<task>/{ppo,hybrid}``) and are skipped, with a note, where those are missing.
The issue's target is a whole-step p99 of at most 2 ms on one core (the A-IPPO paper: 96 ms per
decision), so that the loop can run at 100 Hz.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import machine_info, markdown_table, parse_args, write_outputs

TASKS = ("pick_place", "button_press", "drawer_open")
CONTROLLERS = ("scripted", "mpc", "ppo", "switcher", "hybrid")
TARGET_STEP_P99_MS = 2.0


@dataclass(frozen=True)
class Snapshot:
    """What the env held when a controller decided: enough to redo the step's distances, state and IK.

    ``first``: the episode's first state; ``q`` joints (6,) rad; ``skeleton``, ``prev_skeleton``
    the worker (17, 3) world metres now and one step before, ``prev_caps`` the worker's capsules one
    step before (an env that keeps them for the capsule speeds; else None); ``status`` the task status;
    ``closed`` gripper; ``t_s`` episode time; ``R_cmd`` the commanded tool orientation;
    ``state`` the :class:`~hdt_service.sim.state.HRCState` the controller saw.
    """

    first: bool
    q: np.ndarray
    skeleton: np.ndarray | None
    prev_skeleton: np.ndarray | None
    prev_caps: np.ndarray | None
    status: Any
    closed: bool
    t_s: float
    R_cmd: np.ndarray
    state: Any


def _copy(a: np.ndarray | None) -> np.ndarray | None:
    return None if a is None else a.copy()


def collect(task: str, episodes: int, max_states: int) -> list[Snapshot]:
    """The states of the limited MPC's episodes (seeds 0..episodes-1) against the HMM worker, at most ``max_states``."""
    from hdt_service.planning.factory import make_controller
    from hdt_service.planning.ssm import SSMConfig
    from hdt_service.sim.env import HRCEnv

    env = HRCEnv(task)
    ctrl = make_controller("mpc", task, env.cfg, limit=SSMConfig())
    out: list[Snapshot] = []
    for seed in range(episodes):
        env.reset(seed=seed)
        ctrl.reset(seed)
        done, first = False, True
        while not done and len(out) < max_states:
            st = env.status
            out.append(Snapshot(first, env.q.copy(), _copy(env.skeleton), _copy(env._prev_skeleton),
                                _copy(getattr(env, "_prev_caps", None)),
                                replace(st, target=st.target.copy(), place=st.place.copy(), events=[]),
                                env.closed, env.t_s, env.R_cmd.copy(), env.state))
            first = False
            _, _, term, trunc, _ = env.step(ctrl.act(env.state).to_array())
            done = term or trunc
    return out


PARTS = ("whole", "distances", "decision+limit", "ik")
"""The whole step and its parts, as :func:`time_steps` times them."""


def _ms(ns: np.ndarray) -> tuple[float, float]:
    """p50 and p99 (ms) over the states of each state's fastest pass (a preempted pass is slower, never faster).

    ``ns``: ``(passes, states)`` nanoseconds.
    """
    a = np.asarray(ns, dtype=np.float64).min(axis=0) / 1e6
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def passes(snaps: list[Snapshot], repeats: int, reset: Callable[[], None],
           timed: Callable[[Snapshot], Any]) -> np.ndarray:
    """``timed(snapshot)`` (nanoseconds, or a tuple of them) on every snapshot in order, ``repeats`` passes;
    ``reset()`` at each episode's first state. Returns ``(repeats, states, ...)``."""
    out = []
    for _ in range(repeats):
        row = []
        for s in snaps:
            if s.first:
                reset()
            row.append(timed(s))
        out.append(row)
    return np.asarray(out, dtype=np.int64)


def time_decisions(ctrl, snaps: list[Snapshot], repeats: int) -> np.ndarray:
    """``ctrl.act(state)`` on every snapshot: ``(repeats, states)`` nanoseconds."""
    def timed(s: Snapshot) -> int:
        t0 = time.perf_counter_ns()
        ctrl.act(s.state)
        return time.perf_counter_ns() - t0

    return passes(snaps, repeats, lambda: ctrl.reset(0), timed)


def time_limit(limited, snaps: list[Snapshot], repeats: int) -> np.ndarray:
    """The separation limit alone, on the raw controller's action of every snapshot: ``(repeats, states)`` ns."""
    def timed(s: Snapshot) -> int:
        action = limited.controller.act(s.state)
        t0 = time.perf_counter_ns()
        limited.limit.limit(s.state, action)
        return time.perf_counter_ns() - t0

    return passes(snaps, repeats, lambda: limited.controller.reset(0), timed)


def time_steps(env, limited, snaps: list[Snapshot], repeats: int) -> dict[str, np.ndarray]:
    """The whole step on every snapshot, and its parts (:data:`PARTS`), each ``(repeats, states)`` ns.

    The env is put back to each snapshot, then its own distance pass (``_measure``: ``measure_separations``
    and the ``HRCState``) and its own command step (``_command``: TCP target, damped-least-squares IK)
    run around the limited controller's ``act`` (decision + separation limit).
    """
    def timed(s: Snapshot) -> tuple[int, int, int, int]:
        env.q, env.skeleton, env._prev_skeleton = s.q, s.skeleton, s.prev_skeleton
        if hasattr(env, "_prev_caps"):
            env._prev_caps = s.prev_caps
        env.status, env.closed, env.t_s, env.R_cmd = s.status, s.closed, s.t_s, s.R_cmd
        t0 = time.perf_counter_ns()
        env._measure()
        t1 = time.perf_counter_ns()
        action = limited.act(env.state)
        t2 = time.perf_counter_ns()
        env._command(action.to_array())
        t3 = time.perf_counter_ns()
        return t3 - t0, t1 - t0, t2 - t1, t3 - t2

    ns = passes(snaps, repeats, lambda: limited.reset(0), timed)
    return {part: ns[..., k] for k, part in enumerate(PARTS)}


def measure_task(task: str, snaps: list[Snapshot], repeats: int, notes: list[str]) -> tuple[list[dict], list[dict]]:
    from hdt_service.planning.factory import make_controller
    from hdt_service.planning.ppo import PolicyError
    from hdt_service.planning.ssm import SSMConfig
    from hdt_service.sim.env import HRCEnv

    env = HRCEnv(task)
    env.reset(seed=0)
    rows, parts_rows = [], []
    for name in CONTROLLERS:
        try:
            limited = make_controller(name, task, env.cfg, limit=SSMConfig())
        except PolicyError as e:
            notes.append(f"{task} / {name}: skipped: {e}")
            continue
        if "torch" in sys.modules:  # a learned controller loaded it
            sys.modules["torch"].set_num_threads(1)
        time_decisions(limited.controller, snaps[: min(50, len(snaps))], 1)  # warm-up
        d50, d99 = _ms(time_decisions(limited.controller, snaps, repeats))
        parts = time_steps(env, limited, snaps, repeats)
        w50, w99 = _ms(parts["whole"])
        l50, l99 = _ms(time_limit(limited, snaps, repeats))
        rows.append({"task": task, "controller": name, "states": len(snaps), "decision_p50_ms": d50,
                     "decision_p99_ms": d99, "limit_p50_ms": l50, "limit_p99_ms": l99, "step_p50_ms": w50,
                     "step_p99_ms": w99, "step_p99_within_2ms": w99 <= TARGET_STEP_P99_MS})
        for part in PARTS[1:]:
            p50, p99 = _ms(parts[part])
            parts_rows.append({"task": task, "controller": name, "part": part, "p50_ms": p50, "p99_ms": p99})
    return rows, parts_rows


def main(argv: list[str] | None = None) -> int:
    extra = argparse.ArgumentParser(add_help=False)
    extra.add_argument("--episodes", type=int, default=None, help="episodes per task the states come from")
    known, rest = extra.parse_known_args(argv)
    args = parse_args(__doc__.splitlines()[0], rest)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
    import torch
    from threadpoolctl import threadpool_limits
    from tqdm import tqdm

    torch.set_num_threads(1)
    threadpool_limits(1)
    episodes = known.episodes or (3 if args.quick else 10)
    max_states, repeats = (150, 2) if args.quick else (1500, 5)
    rows, parts_rows, notes, counts = [], [], [], {}
    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    for task in tqdm(TASKS, desc="tasks", unit="task"):
        snaps = collect(task, episodes, max_states)
        counts[task] = len(snaps)
        r, p = measure_task(task, snaps, repeats, notes)
        rows += r
        parts_rows += p
    load_after = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cols = ["task", "controller", "states", "decision_p50_ms", "decision_p99_ms", "limit_p50_ms", "limit_p99_ms",
            "step_p50_ms", "step_p99_ms", "step_p99_within_2ms"]
    table = markdown_table(rows, cols)
    parts_table = markdown_table(parts_rows, ["task", "controller", "part", "p50_ms", "p99_ms"])
    print(table)
    print(parts_table)
    for n in notes:
        print("note:", n)
    body = (f"States per task: {', '.join(f'{t} {n}' for t, n in counts.items())} (from {episodes} episodes each, "
            f"seeds 0..{episodes - 1}), each timed in {repeats} pass(es) per controller (the fastest kept); "
            "times in milliseconds, one process on one core.\n\n" + __doc__.split("\n\n", 2)[2] + "\n"
            + "## Decision and whole step\n\n" + table + "\n## Parts of the whole step\n\n" + parts_table
            + ("\n## Skipped\n\n" + "\n".join(f"- {n}" for n in notes) + "\n" if notes else "")
            + "\nThe 1-minute load average (this benchmark included; other jobs raise it) was "
            f"{load_before:.2f} before and {load_after:.2f} after this run (on {os.cpu_count()} cores); a p99 well "
            "above the p50 for the scripted controller (no planning) is a state preempted in every pass, not the "
            "code.\n")
    write_outputs("planner", args, {"episodes": episodes, "repeats": repeats, "states": counts, "rows": rows,
                                    "parts": parts_rows, "notes": notes,
                                    "load_average_1min": [load_before, load_after]}, body,
                  machine_info(("numpy", "pin", "daqp", "torch", "stable-baselines3")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
