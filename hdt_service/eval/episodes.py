"""One episode loop for every controller: ``run_episode(env, controller, seed) -> EpisodeResult``.

``hdt demo``, ``bench/sim_policies.py``, the planner evaluation and the tests all run episodes
through this function, so a controller is measured the same way everywhere: the controller
sees the env's :class:`~hdt_service.sim.state.HRCState` (never a wrapped observation), its
decision time is measured per step, and the episode's metrics come from the env's ``info``.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field

import gymnasium as gym
import numpy as np

from hdt_service.planning.controller import Controller
from hdt_service.sim.env import HRCEnv


@dataclass(frozen=True)
class EpisodeResult:
    """What one episode measured (the env's :class:`~hdt_service.sim.tasks.EpisodeMetrics` and timing).

    Attributes:
        task, controller, seed: what ran.
        success, collision, collision_human, collision_obstacle, overtime: outcome flags (a collision is a
            contact with a moving robot).
        contact_while_stopped: the worker touched the robot while it stood still.
        steps: control steps; completion_time_s: seconds to success (elapsed time otherwise).
        deviation_m: mean distance of the TCP from the stage's straight reference path, metres.
        min_separation_m, min_d_rh_m, min_d_ro_m: smallest true gaps over the episode, metres.
        decision_ms_p50, decision_ms_p99: the controller's ``act`` time per step, milliseconds.
        total_reward: sum of the env's rewards.
        protective_stop_steps: control steps the separation limit held the robot (0 without a limit).
        switches: controller hand-overs of a switcher (0 for others).
        decision_ms: ``(steps,)`` float32, every step's ``act`` time, milliseconds (for percentiles pooled
            over episodes); left out of :meth:`as_dict` and of comparisons.
    """

    task: str
    controller: str
    seed: int
    success: bool
    collision: bool
    collision_human: bool
    collision_obstacle: bool
    contact_while_stopped: bool
    overtime: bool
    steps: int
    completion_time_s: float
    deviation_m: float
    min_separation_m: float
    min_d_rh_m: float
    min_d_ro_m: float
    decision_ms_p50: float
    decision_ms_p99: float
    total_reward: float
    protective_stop_steps: int = 0
    switches: int = 0
    decision_ms: np.ndarray | None = field(default=None, repr=False, compare=False)

    def as_dict(self) -> dict:
        """The scalar fields (every field but :attr:`decision_ms`)."""
        out = asdict(self)
        del out["decision_ms"]
        return out


def run_episode(env: gym.Env | HRCEnv, controller: Controller, seed: int) -> EpisodeResult:
    """Run one episode of ``env`` (an :class:`~hdt_service.sim.env.HRCEnv`, wrapped or not) under ``controller``.

    The env and the controller are both reset with ``seed``; the controller acts on the env's
    :attr:`~hdt_service.sim.env.HRCEnv.state` and the env steps with the action's eq-15 vector.
    """
    base: HRCEnv = env.unwrapped  # type: ignore[assignment]
    if not isinstance(base, HRCEnv):
        raise TypeError(f"run_episode needs an HRCEnv (wrapped or not), got {type(base).__name__}")
    _, info = env.reset(seed=seed)
    controller.reset(seed)
    decision_ns: list[int] = []
    total = 0.0
    stops = 0
    done = False
    while not done:
        t0 = time.perf_counter_ns()
        action = controller.act(base.state)
        decision_ns.append(time.perf_counter_ns() - t0)
        stops += bool(action.stop)
        _, reward, terminated, truncated, info = env.step(action.to_array())
        total += float(reward)
        done = terminated or truncated
    ms = np.asarray(decision_ns, dtype=np.float64) / 1e6
    return EpisodeResult(
        task=base.task_name, controller=getattr(controller, "name", type(controller).__name__), seed=int(seed),
        success=bool(info["success"]), collision=bool(info["collision"]),
        collision_human=bool(info["collision_human"]), collision_obstacle=bool(info["collision_obstacle"]),
        contact_while_stopped=bool(info["contact_while_stopped"]), overtime=bool(info["overtime"]),
        steps=int(info["steps"]), completion_time_s=float(info["completion_time_s"]),
        deviation_m=float(info["trajectory_deviation_m"]), min_separation_m=float(info["min_separation_m"]),
        min_d_rh_m=float(info["min_d_rh"]), min_d_ro_m=float(info["min_d_ro"]),
        decision_ms_p50=float(np.percentile(ms, 50)), decision_ms_p99=float(np.percentile(ms, 99)),
        total_reward=total, protective_stop_steps=stops, switches=int(_switches(controller)),
        decision_ms=ms.astype(np.float32))


def _switches(controller: Controller) -> int:
    """Hand-overs of a switcher, also through a wrapper (the separation limit) around it."""
    while True:
        if hasattr(controller, "switches"):
            return int(controller.switches)
        inner = getattr(controller, "controller", None)
        if inner is None:
            return 0
        controller = inner


def run_episodes(env: gym.Env | HRCEnv, controller: Controller, seeds: Iterable[int]) -> list[EpisodeResult]:
    """:func:`run_episode` for every seed, in order."""
    return [run_episode(env, controller, seed) for seed in seeds]


def summarise(results: Sequence[EpisodeResult]) -> dict[str, float]:
    """Rates (fractions) and means over episodes; completion time over the successful ones (NaN if none)."""
    if not results:
        raise ValueError("summarise needs at least one episode")
    won = [r.completion_time_s for r in results if r.success]

    def rate(key: str) -> float:
        return float(np.mean([getattr(r, key) for r in results]))

    return {
        "episodes": len(results),
        "success_rate": rate("success"), "collision_rate": rate("collision"),
        "collision_human_rate": rate("collision_human"), "overtime_rate": rate("overtime"),
        "mean_steps": rate("steps"), "completion_time_s": float(np.mean(won)) if won else float("nan"),
        "deviation_m": rate("deviation_m"), "min_separation_m": rate("min_separation_m"),
        "min_d_rh_m": float(min(r.min_d_rh_m for r in results)),
    }
