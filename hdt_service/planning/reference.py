"""Reference controllers: what the env's metrics, and every planner, are sanity-checked against.

All are :class:`~hdt_service.planning.controller.Controller`\\ s:

* :class:`StandingController` - zero action: the robot holds its home pose;
* :class:`RandomController` - uniform actions from its own generator;
* :class:`ScriptedController` - a proportional controller through the task stages (approach P_t,
  close, go to P_p, open), with a transit height over obstacles; it ignores the worker (a
  baseline, not a safe planner);
* :class:`RecklessController` - drives the gripper straight at the nearest hazard point P_o
  (the worker, if nearer than any obstacle).
"""

from __future__ import annotations

import numpy as np

from hdt_service.planning.controller import Action, Controller
from hdt_service.sim.env import EnvConfig
from hdt_service.sim.state import HRCState

TRANSIT_Z_M = 0.30
"""TCP height for moves between distant points (clears the pillar), metres."""
TRANSIT_DIST_M = 0.12
"""Horizontal distance beyond which a move goes over :data:`TRANSIT_Z_M` (the drawer pull, 0.10 m, stays low)."""
GRASP_FRACTION = 0.4
"""The scripted controller closes (and releases) within this fraction of the env's approach tolerance."""
REGRASP_FRACTION = 2.0
"""A held target further than this many approach tolerances away means the grasp was lost."""
TRANSIT_CLIMB_MARGIN_M = 0.03
"""Below ``TRANSIT_Z_M`` minus this the scripted controller climbs before it travels, metres."""


def toward(p_from: np.ndarray, goal: np.ndarray, beta_m: float) -> np.ndarray:
    """The normalised translation ``(3,)`` in [-1, 1] that moves ``p_from`` to ``goal`` with step factor ``beta_m``."""
    return np.clip((goal - p_from) / beta_m, -1.0, 1.0)


def _translate(v: np.ndarray, gripper: float, name: str) -> Action:
    delta = np.zeros(6)
    delta[:3] = v
    return Action(delta, gripper, controller=name)


class StandingController:
    """Holds the home pose with the gripper open."""

    name = "standing"

    def reset(self, seed: int | None = None) -> None:
        """Nothing to forget: the controller keeps no state between steps."""

    def act(self, state: HRCState) -> Action:
        return Action(np.zeros(6), -1.0, controller=self.name)


class RandomController:
    """Uniform actions in [-1, 1]^7 from its own generator (reseeded by ``reset(seed)``)."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, state: HRCState) -> Action:
        return Action.from_array(self.rng.uniform(-1.0, 1.0, 7), controller=self.name)


class ScriptedController:
    """Stage-following proportional controller (see the module docstring).

    Args:
        config: the env's config (step factor beta, approach tolerance).
    """

    name = "scripted"

    def __init__(self, config: EnvConfig | None = None) -> None:
        self.cfg = config or EnvConfig()
        self.closed = False

    def reset(self, seed: int | None = None) -> None:
        self.closed = False

    def act(self, state: HRCState) -> Action:
        p_g = state.p_gripper
        tol = self.cfg.approach_tol_m
        if self.closed and state.d_gt > REGRASP_FRACTION * tol:  # grasp lost (or the object dropped): start over
            self.closed = False
        if not self.closed:
            goal = state.p_target.copy()
            if state.d_gt < GRASP_FRACTION * tol:
                self.closed = True
        else:
            goal = state.p_place.copy()
            if state.d_gp < GRASP_FRACTION * tol:
                self.closed = False  # release (pick-and-place); button and drawer succeed before this
        far = np.hypot(*(goal[:2] - p_g[:2]))
        if far > TRANSIT_DIST_M:  # far away: climb, travel high, descend at the goal
            goal[2] = max(goal[2], TRANSIT_Z_M)
            if p_g[2] < TRANSIT_Z_M - TRANSIT_CLIMB_MARGIN_M:
                goal[:2] = p_g[:2]
        return _translate(toward(p_g, goal, self.cfg.beta_pos_m), 1.0 if self.closed else -1.0, self.name)


class RecklessController:
    """Drives the TCP straight at P_o, the nearest hazard point (the worker when it is nearest)."""

    name = "reckless"

    def __init__(self, config: EnvConfig | None = None) -> None:
        self.cfg = config or EnvConfig()

    def reset(self, seed: int | None = None) -> None:
        """Nothing to forget: the controller keeps no state between steps."""

    def act(self, state: HRCState) -> Action:
        return _translate(toward(state.p_gripper, state.p_hazard, self.cfg.beta_pos_m), -1.0, self.name)


REFERENCE = ("standing", "random", "scripted", "reckless")
"""Names of the reference controllers, for :func:`make_reference`."""


def make_reference(name: str, config: EnvConfig | None = None, seed: int = 0) -> Controller:
    """The reference controller called ``name`` (one of :data:`REFERENCE`) for an env with ``config``."""
    if name == "standing":
        return StandingController()
    if name == "random":
        return RandomController(seed)
    if name == "scripted":
        return ScriptedController(config)
    if name == "reckless":
        return RecklessController(config)
    raise ValueError(f"controller must be one of {', '.join(REFERENCE)}; got {name!r}")
