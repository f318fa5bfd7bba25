"""Executes robot commands on the simulated UR3, fail-safe (pure computation, no I/O).

A command is the bus's :class:`~hdt_service.twin.schema.RobotCommand`. The
executor keeps the latest accepted one and moves the arm towards it each tick,
within the joint limits and the joint speed limits (scaled by the command's
``speed_scale``):

* ``joint_position``: towards the joint target (radians);
* ``joint_velocity``: at the commanded joint speeds (rad/s);
* ``ee_pose``: damped-least-squares IK towards the TCP pose (world metres, quaternion w, x, y, z);
* ``ee_delta``: the TCP pose at reception plus (dx, dy, dz, dRx, dRy, dRz), then like ``ee_pose``;
* ``stop``: protective stop, hold.

Fail-safe: a command older than ``command_timeout_s`` (the producer went quiet)
holds the arm where it is - a protective stop - until a fresh command arrives;
an invalid command (wrong joint count, targets outside the joint limits, an
``ee_pose`` / ``ee_delta`` target outside the arm's reach (:func:`reach_sphere`),
frame other than ``world``) is rejected and the arm holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from hdt_service.sim.robot import UR3
from hdt_service.skeleton.rotations import quat_to_matrix


@dataclass
class ExecutorStatus:
    """What the executor did on the last tick.

    Attributes:
        mode: the command mode being executed, or ``hold``.
        protective_stop: the arm is held for safety (stale command, ``stop``, rejected command).
        reason: why it holds (empty while executing).
        rejected: commands rejected so far.
    """

    mode: str = "hold"
    protective_stop: bool = True
    reason: str = "no command yet"
    rejected: int = 0


class CommandRejectedError(ValueError):
    """A command the robot cannot execute; the message says which field is wrong."""


def reach_sphere(robot: UR3) -> tuple[np.ndarray, float]:
    """A sphere holding every TCP position the arm can reach: ``(centre (3,) world metres, radius m)``.

    The centre is the shoulder-pan joint's origin (it never moves); the radius is the length of the chain of
    joint origins and the TCP, straightened - an upper bound (0.95 m for the UR3: 0.5 m of arm, its wrist
    and shoulder offsets and the 0.10 m TCP offset), so no reachable target is refused.
    """
    robot.forward(robot.home_q)
    pts = [robot.data.oMi[j].translation.copy() for j in range(1, robot.model.njoints)] + [robot.tcp_pos.copy()]
    return pts[0], float(sum(np.linalg.norm(b - a) for a, b in pairwise(pts)))


class CommandExecutor:
    """Moves the arm towards the latest accepted command (see the module docstring).

    Args:
        robot: the UR3 model (limits, IK).
        command_timeout_s: age beyond which a command is stale and the arm holds.
    """

    def __init__(self, robot: UR3, command_timeout_s: float = 0.5) -> None:
        self.robot = robot
        self.timeout_s = command_timeout_s
        self.q = robot.home_q.copy()
        self.qd = np.zeros(6)
        self.gripper = 1.0  # opening fraction, 1 = open
        self.status = ExecutorStatus()
        self._cmd = None
        self._cmd_t = -np.inf
        self._target: tuple[np.ndarray, np.ndarray] | None = None  # TCP target of ee modes
        self.reach_centre, self.reach_m = reach_sphere(robot)

    def accept(self, cmd, now_s: float) -> None:
        """Take a new command received at ``now_s`` (seconds, monotonic); raises :class:`CommandRejectedError`."""
        try:
            self._check(cmd)
        except CommandRejectedError as e:
            self.status.rejected += 1
            self._cmd, self._target = None, None
            self.status.mode, self.status.protective_stop, self.status.reason = "hold", True, f"rejected: {e}"
            raise
        self._cmd, self._cmd_t = cmd, now_s
        self._target = None
        if cmd.mode == "ee_pose":
            self._target = (np.asarray(cmd.ee_position, dtype=np.float64), quat_to_matrix(cmd.ee_orientation))
        elif cmd.mode == "ee_delta":
            import pinocchio as pin

            p, R = self.robot.tcp(self.q)
            d = np.asarray(cmd.ee_delta, dtype=np.float64)
            self._target = (p + d[:3], pin.exp3(d[3:]) @ R)
        if cmd.gripper is not None:
            self.gripper = float(cmd.gripper)

    def _check(self, cmd) -> None:
        if cmd.frame != "world":
            raise CommandRejectedError(f"frame must be 'world', got {cmd.frame!r}")
        r = self.robot
        if cmd.mode == "joint_position":
            q = np.asarray(cmd.joint_positions, dtype=np.float64)
            if q.shape != (6,):
                raise CommandRejectedError(f"joint_positions needs 6 values for the UR3, got {len(q)}")
            bad = np.flatnonzero((q < r.q_lower) | (q > r.q_upper))
            if len(bad):
                raise CommandRejectedError(f"joint_positions outside the joint limits at joints {bad.tolist()}")
        elif cmd.mode == "joint_velocity" and len(cmd.joint_velocities) != 6:
            raise CommandRejectedError(f"joint_velocities needs 6 values for the UR3, got {len(cmd.joint_velocities)}")
        elif cmd.mode in ("ee_pose", "ee_delta"):
            p = (np.asarray(cmd.ee_position, dtype=np.float64) if cmd.mode == "ee_pose"
                 else r.tcp(self.q)[0] + np.asarray(cmd.ee_delta[:3], dtype=np.float64))  # fmt: skip
            dist = float(np.linalg.norm(p - self.reach_centre))
            if dist > self.reach_m:
                raise CommandRejectedError(f"{cmd.mode} target {np.round(p, 3).tolist()} m is {dist:.2f} m from the "
                                           f"shoulder, outside the UR3's reach ({self.reach_m:.2f} m)")

    def tick(self, now_s: float, dt: float) -> ExecutorStatus:
        """Advance ``dt`` seconds at time ``now_s``; updates :attr:`q`, :attr:`qd` and :attr:`status`."""
        cmd, st = self._cmd, self.status
        q_prev = self.q.copy()
        if cmd is None:
            st.mode, st.protective_stop = "hold", True
            st.reason = st.reason if st.reason.startswith("rejected") else "no command yet"
        elif now_s - self._cmd_t > self.timeout_s:
            st.mode, st.protective_stop = "hold", True
            st.reason = f"command stale ({now_s - self._cmd_t:.2f} s > {self.timeout_s} s)"
        elif cmd.mode == "stop":
            st.mode, st.protective_stop, st.reason = "stop", True, "stop commanded"
        else:
            st.mode, st.protective_stop, st.reason = cmd.mode, False, ""
            self.q = self._move(cmd, dt)
        self.qd = (self.q - q_prev) / dt if dt > 0 else np.zeros(6)
        return st

    def _move(self, cmd, dt: float) -> np.ndarray:
        r = self.robot
        step_max = r.v_max * cmd.speed_scale * dt
        if cmd.mode == "joint_position":
            dq = np.clip(np.asarray(cmd.joint_positions) - self.q, -step_max, step_max)
        elif cmd.mode == "joint_velocity":
            dq = np.clip(np.asarray(cmd.joint_velocities) * dt, -step_max, step_max)
        else:  # ee_pose / ee_delta: one IK step per tick, within the same speed limit
            p, R = self._target
            q_new = r.ik_step(self.q, p, R, dt=dt * max(cmd.speed_scale, 1e-6))
            dq = q_new - self.q
        return np.minimum(np.maximum(self.q + dq, r.q_lower), r.q_upper)
