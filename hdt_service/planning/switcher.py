"""The A-IPPO switcher: a geometric planner (MPC) while the worker is far, the learned policy inside, and hysteresis.

The co-evolution paper drives the gripper with a geometric planner while d_rh and d_ro are above a
threshold and hands over to PPO inside it. Here:

* the switch looks at d_rh (and, with ``use_d_ro``, at d_ro too). By default it ignores d_ro:
  d_ro includes the bench top, which lies a centimetre under every grasp, so it would hand
  every grasp to the policy whether or not a person is near;
* hysteresis: the policy takes over below ``threshold_m`` and gives back above
  ``threshold_m + hysteresis_m``, so a worker hovering at the threshold does not make it chatter;
* a smoothing buffer (the paper's): the TCP step is the mean of the last ``smoothing`` decisions,
  so a switch does not jerk the arm; the gripper follows the newest decision. The mean passes the
  far side's obstacle check (``reclear``, the MPC's) again: each decision's step was checked, their
  mean was not.

The switcher only chooses; it re-implements neither side.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from hdt_service.planning.controller import Action, Controller
from hdt_service.sim.state import HRCState

UNKNOWN_WORKER_GAP_M = 0.0
"""The gap assumed when the worker's skeleton is stale or missing: the worker is unknown and close (DESIGN.md)."""


@dataclass(frozen=True)
class SwitchConfig:
    """Knobs of the switcher.

    Attributes:
        threshold_m: below this gap the near controller (PPO) takes over, metres.
        hysteresis_m: it hands back only above ``threshold_m + hysteresis_m``, metres.
        smoothing: decisions averaged by the smoothing buffer (1 = none).
        use_d_ro: switch on d_ro as well as d_rh (see the module docstring).
    """

    threshold_m: float = 0.20
    hysteresis_m: float = 0.05
    smoothing: int = 2
    use_d_ro: bool = False

    def __post_init__(self) -> None:
        if self.threshold_m <= 0 or self.hysteresis_m < 0 or self.smoothing < 1:
            raise ValueError(f"SwitchConfig needs threshold_m > 0, hysteresis_m >= 0, smoothing >= 1; got {self}")


class Switcher:
    """MPC far from the worker, PPO near, with hysteresis and a smoothing buffer (see the module docstring).

    Args:
        far: the controller outside the threshold (the MPC).
        near: the controller inside it (the PPO policy).
        config: :class:`SwitchConfig`.

    :attr:`switches` counts hand-overs since the last reset; :attr:`active` names the side in use.
    """

    name = "switcher"

    def __init__(self, far: Controller, near: Controller, config: SwitchConfig | None = None) -> None:
        self.far, self.near = far, near
        self.cfg = config or SwitchConfig()
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.far.reset(seed)
        if self.near is not self.far:
            self.near.reset(seed)
        self.active = "far"
        self.switches = 0
        self._buffer: deque[np.ndarray] = deque(maxlen=self.cfg.smoothing)

    def _gap(self, state: HRCState) -> float:
        """The gap the switch looks at, metres; a stale or missing worker counts as touching (the near side acts)."""
        if not state.human_fresh:
            return UNKNOWN_WORKER_GAP_M
        return min(state.d_rh, state.d_ro) if self.cfg.use_d_ro else state.d_rh

    def act(self, state: HRCState) -> Action:
        gap, cfg = self._gap(state), self.cfg
        side = self.active
        if side == "far" and gap < cfg.threshold_m:
            side = "near"
        elif side == "near" and gap > cfg.threshold_m + cfg.hysteresis_m:
            side = "far"
        if side != self.active:
            self.active = side
            self.switches += 1
        # both sides see every state, so the one not in charge keeps its memory (grasp, warm start) current;
        # a residual policy on the far controller has already asked it: its answer is reused, not recomputed
        a_near = self.near.act(state)
        shared = self.far is getattr(self.near, "base", None)
        a_far = self.near.last_base if shared and self.near.last_base is not None else self.far.act(state)
        chosen = a_near if side == "near" else a_far
        if chosen.stop:
            self._buffer.clear()
            return chosen
        self._buffer.append(chosen.delta)
        delta = np.mean(self._buffer, axis=0)
        reclear = getattr(self.far, "reclear", None)
        if reclear is not None and len(self._buffer) > 1:
            # the mean of two steps that each keep clear of the bench need not: the far side's own check
            # (one predicted IK step) passes the step actually sent; without it the demo's perceived worker
            # put a link 1 mm into the bench in 4 of 20 replayed episodes
            delta = reclear(state, delta)
        return Action(delta, chosen.gripper, speed_scale=chosen.speed_scale, controller=f"switcher:{chosen.controller}")
