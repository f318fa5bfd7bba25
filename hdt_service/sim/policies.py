"""Reference policies for the HRC env: what the env's metrics are sanity-checked with.

Every policy maps the paper's state (eq 14, see :mod:`hdt_service.sim.env`) to
the 7-D action of eq 15 through ``act(obs) -> action``; ``reset()`` clears any
memory between episodes.

* :class:`StandingPolicy` - zero action: the robot holds its home pose;
* :class:`RandomPolicy` - uniform actions;
* :class:`ScriptedPolicy` - a proportional controller through the task stages
  (approach P_t, close, go to P_p, open), with a transit height over obstacles;
  it ignores the human (a baseline, not a safe planner);
* :class:`RecklessPolicy` - drives the gripper straight at the nearest hazard point
  P_o (the human, if one is nearer than any obstacle).
"""

from __future__ import annotations

import numpy as np

from hdt_service.sim.env import EnvConfig

TRANSIT_Z_M = 0.30
"""TCP height for moves between distant points (clears the pillar), metres."""
TRANSIT_DIST_M = 0.12
"""Horizontal distance beyond which a move goes over :data:`TRANSIT_Z_M` (the drawer pull, 0.10 m, stays low)."""


def _toward(p_g: np.ndarray, goal: np.ndarray, beta: float) -> np.ndarray:
    return np.clip((goal - p_g) / beta, -1.0, 1.0)


class StandingPolicy:
    """Holds the home pose with the gripper open."""

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = np.zeros(7, dtype=np.float32)
        a[6] = -1.0
        return a


class RandomPolicy:
    """Uniform actions in [-1, 1]^7 from its own generator."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, 7).astype(np.float32)


class ScriptedPolicy:
    """Stage-following proportional controller (see the module docstring).

    Args:
        config: the env's config (for beta and the approach tolerance).
    """

    def __init__(self, config: EnvConfig | None = None) -> None:
        self.cfg = config or EnvConfig()
        self.closed = False

    def reset(self) -> None:
        self.closed = False

    def act(self, obs: np.ndarray) -> np.ndarray:
        p_g, p_t, p_p = obs[0:3], obs[3:6], obs[9:12]
        d_gt, d_gp = float(obs[14]), float(obs[15])
        tol = self.cfg.approach_tol_m
        if self.closed and d_gt > 2 * tol:  # grasp lost (or the object dropped): start over
            self.closed = False
        if not self.closed:
            goal = p_t.copy()
            if d_gt < 0.4 * tol:
                self.closed = True
        else:
            goal = p_p.copy()
            if d_gp < 0.4 * tol:
                self.closed = False  # release (pick-and-place); button and drawer succeed before this
        far = np.hypot(*(goal[:2] - p_g[:2]))
        if far > TRANSIT_DIST_M:  # far away: climb, travel high, descend at the goal
            goal[2] = max(goal[2], TRANSIT_Z_M)
            if p_g[2] < TRANSIT_Z_M - 0.03:
                goal[:2] = p_g[:2]
        a = np.zeros(7, dtype=np.float32)
        a[:3] = _toward(p_g, goal, self.cfg.beta_pos_m)
        a[6] = 1.0 if self.closed else -1.0
        return a


class RecklessPolicy:
    """Drives the TCP straight at P_o, the nearest hazard point (the worker when it is nearest)."""

    def __init__(self, config: EnvConfig | None = None) -> None:
        self.cfg = config or EnvConfig()

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = np.zeros(7, dtype=np.float32)
        a[:3] = _toward(obs[0:3], obs[6:9], self.cfg.beta_pos_m)
        return a


POLICIES = {"standing": StandingPolicy, "random": RandomPolicy, "scripted": ScriptedPolicy,
            "reckless": RecklessPolicy}
