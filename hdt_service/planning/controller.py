"""The one controller contract: ``reset(seed)``, ``act(state) -> Action``; ``Action.to_command()`` is the bus message.

Every decision maker of hdt - the scripted reference policy, MPC, PPO, the A-IPPO switcher, the
hybrid - is a :class:`Controller`. It sees one :class:`~hdt_service.sim.state.HRCState` (the same
in the gymnasium env, in ``hdt eval`` and on the live bus) and answers one :class:`Action`: the
co-evolution paper's eq 15 action, (dx, dy, dz, dRx, dRy, dRz, gripper) in [-1, 1], which the env
scales by its step factor beta, and which :meth:`Action.to_command` turns into the
``hdt.robot_command/1`` message a robot (the simulation twin or a driver) executes.

Usage::

    ctrl = ScriptedController(env.cfg)          # hdt_service.planning.reference
    ctrl.reset(seed=0)
    action = ctrl.act(env.state)
    env.step(action.to_array())
    bus.publish(action.to_command(t_ns=time.time_ns(), seq=1))
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from hdt_service.sim.env import EnvConfig
from hdt_service.sim.state import HRCState
from hdt_service.twin import schema as s

ACTION_SIZE = 7
"""Length of :meth:`Action.to_array`: (dx, dy, dz, dRx, dRy, dRz, gripper)."""
_DEFAULT_BETA = (EnvConfig.beta_pos_m, EnvConfig.beta_rot_rad)


class ActionError(ValueError):
    """An action of the wrong shape or with non-finite values (the message says which)."""


@dataclass(frozen=True)
class Action:
    """One decision: eq 15's normalised TCP step and gripper, or a protective stop.

    Attributes:
        delta: ``(6,)`` in [-1, 1]: translation (dx, dy, dz) and rotation (dRx, dRy, dRz) about the
            world axes, as fractions of the step factor beta (``beta_pos_m``, ``beta_rot_rad``).
        gripper: > 0 closes the gripper, <= 0 opens it.
        speed_scale: the speed-and-separation scaling already applied to ``delta``, in [0, 1].
        stop: a protective stop (hold where you are); ``delta`` is then zero.
        controller: who decided (``scripted``, ``mpc``, ``ppo`` ...), carried onto the bus.
    """

    delta: np.ndarray
    gripper: float = -1.0
    speed_scale: float = 1.0
    stop: bool = False
    controller: str = ""

    def __post_init__(self) -> None:
        d = np.asarray(self.delta, dtype=np.float64)
        if d.shape != (6,):
            raise ActionError(f"action delta must have shape (6,) = (dx, dy, dz, dRx, dRy, dRz), got {d.shape}")
        if not (np.isfinite(d).all() and np.isfinite(self.gripper) and np.isfinite(self.speed_scale)):
            raise ActionError(f"action must be finite, got delta {d.tolist()}, gripper {self.gripper}, "
                              f"speed_scale {self.speed_scale}")
        object.__setattr__(self, "delta", np.clip(d, -1.0, 1.0))
        object.__setattr__(self, "speed_scale", float(min(max(self.speed_scale, 0.0), 1.0)))

    @property
    def closes(self) -> bool:
        """The gripper is commanded closed."""
        return self.gripper > 0.0

    @classmethod
    def from_array(cls, a: np.ndarray, controller: str = "") -> Action:
        """An action from eq 15's 7-vector (what a gymnasium policy outputs); raises :class:`ActionError`."""
        v = np.asarray(a, dtype=np.float64)
        if v.shape != (ACTION_SIZE,):
            raise ActionError(f"action must have shape ({ACTION_SIZE},) = (dx, dy, dz, dRx, dRy, dRz, gripper), "
                              f"got {v.shape}")
        return cls(v[:6], float(v[6]), controller=controller)

    @classmethod
    def hold(cls, controller: str = "", *, closed: bool = False) -> Action:
        """A protective stop: no motion, gripper kept as it is (``closed``)."""
        return cls(np.zeros(6), 1.0 if closed else -1.0, speed_scale=0.0, stop=True, controller=controller)

    def to_array(self) -> np.ndarray:
        """Eq 15's ``(7,)`` float32 vector for the env (a stop is a zero step)."""
        a = np.empty(ACTION_SIZE, dtype=np.float32)
        a[:6] = 0.0 if self.stop else self.delta
        a[6] = 1.0 if self.closes else -1.0
        return a

    def to_command(self, t_ns: int, seq: int, *, beta_pos_m: float = _DEFAULT_BETA[0],
                   beta_rot_rad: float = _DEFAULT_BETA[1]) -> s.RobotCommand:
        """The ``hdt.robot_command/1`` message: an ``ee_delta`` of beta x delta (metres, radians, world), or ``stop``.

        The gripper opening fraction is 0 (closed) or 1 (open), as the executor reads it.
        """
        gripper = 0.0 if self.closes else 1.0
        if self.stop:
            return s.RobotCommand(t_ns=t_ns, seq=seq, mode="stop", gripper=gripper, speed_scale=0.0,
                                  controller=self.controller)
        d = self.delta
        step = (*(float(beta_pos_m * v) for v in d[:3]), *(float(beta_rot_rad * v) for v in d[3:]))
        return s.RobotCommand(t_ns=t_ns, seq=seq, mode="ee_delta", ee_delta=step, gripper=gripper,
                              speed_scale=self.speed_scale, controller=self.controller)


@runtime_checkable
class Controller(Protocol):
    """What every decision maker implements (see the module docstring).

    Attributes:
        name: short name, carried in :attr:`Action.controller` and in evaluation tables.
    """

    name: str

    def reset(self, seed: int | None = None) -> None:
        """Forget the last episode; ``seed`` seeds any randomness of the controller."""
        ...

    def act(self, state: HRCState) -> Action:
        """The decision for ``state``."""
        ...
