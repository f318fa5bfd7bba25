"""Benchmark of the HRC simulation: env steps per second on one core, per worker model and task.

``python bench/sim.py [--quick] [--json PATH] [--baseline-rev REV]`` prints a table; the full run
writes ``docs/benchmarks/sim.md`` and ``docs/benchmarks/sim.png``. With ``--baseline-rev`` every case
also runs on the simulation of git revision REV (its ``hdt_service`` under ``runs/sim/baseline/SHA``, stepped
by this file in a second process pinned to the same core, its runs taking turns with the case's own),
so the speed-up is measured side by side in one run.

The process pins itself to one CPU core and one BLAS thread. Each case steps
``hdt_service.sim.env.HRCEnv`` with uniform random actions (drawn beforehand),
resets included, after a warm-up (numba kernels loaded, the default worker HMM
fitted). A step is: action -> board and worker update -> task state machine ->
TCP command -> damped-least-squares IK on the TCP Jacobian -> forward kinematics of
12 robot capsules -> d_rh / d_ro over all capsule pairs -> reward, observation, info
(command to gaps in one compiled call, see ``HRCEnv.fused_step``). The target is
>= 20,000 steps/s (issue 11), so that the paper's 5 M training steps take about four
minutes of env time on one core.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import DOCS, machine_info, markdown_table, parse_args, write_outputs

REPO = Path(__file__).resolve().parents[1]
HRC_CLIPS = REPO.parent / "shared" / "data" / "hrc_motions" / "data_3d_h36m.npz"
"""Recorded HRC task motions (Human3.6M format), used when present (never in tests)."""
HRC_HMM = REPO / "models" / "worker_hmm" / "hrc_worker_hmm.npz"
"""The worker HMM fitted on them (``hdt train worker-hmm``, see its model card)."""
TARGET_STEPS_PER_S = 20000.0
TRAINING_STEPS = 5_000_000

CASES: list[dict[str, Any]] = [
    {"task": "pick_place", "human": "none"},
    {"task": "pick_place", "human": "static"},
    {"task": "pick_place", "human": "clip"},
    {"task": "pick_place", "human": "hmm", "predictability": 0.7},
    {"task": "pick_place", "human": "hmm", "predictability": 0.2, "stop_and_go": True},
    {"task": "button_press", "human": "hmm", "predictability": 0.7},
    {"task": "drawer_open", "human": "hmm", "predictability": 0.7},
    {"task": "pick_place", "human": "hmm", "predictability": 0.7, "noise_sigma_m": 0.01},
    {"task": "pick_place", "human": "hmm", "predictability": 0.7, "wrapped": True},
]


def recorded_cases() -> list[dict[str, Any]]:
    """Cases driven by the recorded HRC motions, where the data and the fitted model exist."""
    out = []
    if HRC_CLIPS.exists():
        out.append({"task": "pick_place", "human": "clip", "clip_path": str(HRC_CLIPS)})
    if HRC_HMM.exists():
        out.append({"task": "pick_place", "human": "hmm", "predictability": 0.7, "hmm_path": str(HRC_HMM)})
    return out


def _label(case: dict[str, Any]) -> str:
    parts = [case["human"] + (" (recorded HRC)" if "clip_path" in case or "hmm_path" in case else
                              " (procedural)" if case["human"] in ("clip", "hmm") else "")]
    if "predictability" in case:
        parts.append(f"p={case['predictability']}")
    if case.get("stop_and_go"):
        parts.append("stop-and-go")
    if case.get("noise_sigma_m"):
        parts.append(f"noise {case['noise_sigma_m'] * 100:.0f} cm")
    if case.get("wrapped"):
        parts.append("gymnasium.make")
    return ", ".join(parts)


def _make(case: dict[str, Any]):
    import gymnasium as gym

    import hdt_service.sim
    from hdt_service.sim.env import HRCEnv

    kwargs = {k: v for k, v in case.items() if k not in ("task", "wrapped")}
    if case.get("wrapped"):
        env_id = {v: k for k, v in hdt_service.sim.ENV_IDS.items()}[case["task"]]
        return gym.make(env_id, **kwargs)
    return HRCEnv(case["task"], **kwargs)


class Stepper:
    """One case's env with its actions drawn and its kernels warm; :meth:`run` times one pass of ``steps``."""

    def __init__(self, case: dict[str, Any], steps: int) -> None:
        self.env = _make(case)
        self.actions = np.random.default_rng(0).uniform(-1, 1, (steps, 7)).astype(np.float32)
        self.env.reset(seed=0)
        for a in self.actions[: min(2000, steps)]:  # warm-up: kernels, caches
            _, _, term, trunc, _ = self.env.step(a)
            if term or trunc:
                self.env.reset()

    def run(self, seed: int) -> tuple[float, int]:
        """``(steps per second, episodes ended)`` of one pass, resets included."""
        env, episodes = self.env, 0
        env.reset(seed=seed)
        t0 = time.perf_counter()
        for a in self.actions:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
                episodes += 1
        return len(self.actions) / (time.perf_counter() - t0), episodes

    def close(self) -> None:
        self.env.close()


def summarise(case: dict[str, Any], rates: list[float], episodes: int, repeats: int) -> dict[str, Any]:
    rate = float(np.median(rates))
    return {"task": case["task"], "worker": _label(case), "steps_per_s": rate, "us_per_step": 1e6 / rate,
            "ratio_to_target": rate / TARGET_STEPS_PER_S, "minutes_for_5M": TRAINING_STEPS / rate / 60,
            "episodes": episodes // repeats, "runs": [round(x, 1) for x in rates]}


def measure(case: dict[str, Any], steps: int, repeats: int, baseline: subprocess.Popen | None = None
            ) -> dict[str, Any]:
    """Median steps/s over ``repeats`` runs of ``steps`` random-action steps (resets included).

    With ``baseline`` (a :func:`worker_main` process holding the same case), each run here is followed by
    one run there, so both meet the same moments of a noisy host.
    """
    stepper = Stepper(case, steps)
    rates, base_rates, episodes, base_episodes = [], [], 0, 0
    for r in range(repeats):
        rate, n = stepper.run(r)
        rates.append(rate)
        episodes += n
        if baseline is not None:
            baseline.stdin.write(f"{r}\n")
            baseline.stdin.flush()
            line = baseline.stdout.readline()
            if not line:
                raise RuntimeError(f"the baseline worker stopped (exit {baseline.wait()}; its error is above)")
            got = json.loads(line)
            base_rates.append(got["rate"])
            base_episodes += got["episodes"]
    stepper.close()
    row = summarise(case, rates, episodes, repeats)
    if baseline is not None:
        base = summarise(case, base_rates, base_episodes, repeats)
        row.update(baseline_steps_per_s=base["steps_per_s"], speed_up=row["steps_per_s"] / base["steps_per_s"],
                   baseline_episodes=base["episodes"], baseline_runs=base["runs"])
    return row


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [f"{r['task']}\n{r['worker']}" for r in rows]
    fig, ax = plt.subplots(figsize=(10, 4.5))
    ax.barh(range(len(rows)), [r["steps_per_s"] for r in rows], color="#4a7bb7")
    ax.axvline(TARGET_STEPS_PER_S, color="#c0392b", ls="--", label=f"target {TARGET_STEPS_PER_S:,.0f} steps/s")
    ax.set_yticks(range(len(rows)), labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("env steps per second, one core")
    ax.legend(loc="lower right")
    ax.set_title("hdt HRC env: kinematic stepping + distance queries, worker model running")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def baseline_tree(rev: str) -> Path:
    """A checkout of git revision ``rev`` under ``runs/sim/baseline/`` (made once, reused)."""
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify", f"{rev}^{{commit}}"], check=True,
                         capture_output=True, text=True).stdout.strip()
    tree = REPO / "runs" / "sim" / "baseline" / sha[:12]
    if not (tree / "hdt_service").is_dir():
        tree.parent.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(REPO), "archive", sha, "hdt_service"], check=True,
                                 capture_output=True).stdout
        tree.mkdir(exist_ok=True)
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    return tree


def start_baseline(tree: Path, case: dict[str, Any], steps: int) -> subprocess.Popen:
    """A second process on this core stepping ``case`` on the simulation in ``tree`` (see :func:`worker_main`)."""
    proc = subprocess.Popen([sys.executable, __file__, "--worker-root", str(tree), "--case", json.dumps(case),
                             "--steps", str(steps)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            cwd=REPO)
    line = proc.stdout.readline()
    if not line.startswith('{"ready"'):
        proc.kill()
        raise RuntimeError(f"the baseline worker on {tree} did not start (exit {proc.wait()}; its error is above)")
    return proc


def worker_main(argv: list[str]) -> int:
    """``--worker-root TREE --case JSON --steps N``: the case on TREE's ``hdt_service``; one timed run per seed
    read from stdin, answered as a JSON line."""
    import argparse

    from threadpoolctl import threadpool_limits

    ap = argparse.ArgumentParser()
    ap.add_argument("--worker-root", type=Path, required=True)
    ap.add_argument("--case", required=True)
    ap.add_argument("--steps", type=int, required=True)
    a = ap.parse_args(argv)
    sys.path.insert(0, str(a.worker_root.resolve()))  # before this checkout: its hdt_service is the one measured
    threadpool_limits(1)
    stepper = Stepper(json.loads(a.case), a.steps)
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        rate, episodes = stepper.run(int(line))
        print(json.dumps({"rate": rate, "episodes": episodes}), flush=True)
    stepper.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--worker-root" in argv:
        return worker_main(argv)
    args = parse_args(__doc__.splitlines()[0], argv, extra=lambda p: p.add_argument(
        "--baseline-rev", default=None, help="also run every case on the simulation of this git revision"))
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})  # the baseline's process inherits the core
    from threadpoolctl import threadpool_limits
    from tqdm import tqdm

    threadpool_limits(1)

    steps, repeats = (1500, 1) if args.quick else (20000, 5)
    cases = CASES + recorded_cases()
    tree = baseline_tree(args.baseline_rev) if args.baseline_rev else None
    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows = []
    for c in tqdm(cases, desc="cases", unit="case"):
        baseline = None if tree is None else start_baseline(tree, c, steps)
        try:
            rows.append(measure(c, steps, repeats, baseline))
        finally:
            if baseline is not None:
                baseline.stdin.close()
                baseline.wait(60)
    load_after = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cols = ["task", "worker", "steps_per_s", "us_per_step", "ratio_to_target", "minutes_for_5M", "episodes"]
    if tree is not None:
        cols += ["baseline_steps_per_s", "speed_up", "baseline_episodes"]
    table = markdown_table(rows, cols)
    print(table)
    machine = machine_info(("numpy", "numba", "pin", "mujoco", "gymnasium", "hmmlearn"))
    results = {"target_steps_per_s": TARGET_STEPS_PER_S, "steps": steps, "repeats": repeats, "rows": rows,
               "load_average_1min": [load_before, load_after], "baseline_rev": args.baseline_rev}
    baseline_note = "" if tree is None else (
        f"`baseline_*` columns: the same case on the simulation of revision `{args.baseline_rev}` "
        f"(`{tree.name}`), stepped by this benchmark in a second process on the same core, its runs taking "
        "turns with the case's own (so both meet the same moments of a noisy host); `speed_up` = steps_per_s / "
        "baseline_steps_per_s. Equal episode counts say both computed the same episodes (same seeds and "
        "actions).\n\n")
    body = (
        "Env steps per second on **one core** (the process pins itself to one CPU and one BLAS thread), "
        "uniform random actions, resets included, median of "
        f"{repeats} runs of {steps:,} steps after a warm-up. "
        "A step runs the worker model, the TCP command and damped-least-squares IK, forward kinematics of the "
        "robot's 12 capsules, the task state machine, d_rh / d_ro over every robot-worker/obstacle capsule pair, "
        "and builds the reward, observation and info (see `bench/sim.py`).\n\n"
        f"Target: >= {TARGET_STEPS_PER_S:,.0f} steps/s (ratio_to_target >= 1; issue 11), so that the paper's "
        "5 M training steps take minutes of env time (minutes_for_5M).\n\n"
        + table
        + "\nWorkers: `procedural` = fitted on / replaying the procedural reach clips of "
        "`hdt_service.sim.human.default_reach_clips` (the env's default); `recorded HRC` = replaying the 62 "
        "recorded clips of `../shared/data/hrc_motions` / the HMM fitted on them "
        "(`models/worker_hmm/hrc_worker_hmm.npz`).\n"
        + "\nThe `gymnasium.make` row adds the standard wrappers (order enforcing, passive env checker) "
        "that `gymnasium.make` and SB3's `make_vec_env` put around the env.\n\n"
        + baseline_note
        + f"The 1-minute load average (this benchmark included; other jobs raise it) was {load_before:.2f} before and "
        f"{load_after:.2f} after this run (on {os.cpu_count()} cores); the per-run rates are in the JSON "
        "(`--json`).\n\n![steps per second](sim.png)\n"
    )
    path = write_outputs("sim", args, results, body, machine)
    if path is not None:
        plot(rows, DOCS / "sim.png")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
