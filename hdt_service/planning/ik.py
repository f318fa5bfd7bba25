"""Inverse kinematics to joint angles, and cubic-spline joint interpolation between decisions.

* :func:`solve_ik` - the TCP pose to joint angles: Pinocchio damped least squares with joint limits
  (iterated :meth:`~hdt_service.sim.robot.UR3.ik_step`), or the co-evolution paper's cyclic
  coordinate descent (``method="ccd"``: one joint at a time, each turned to best align the TCP
  with the target about its own axis, within its limits).
* :class:`JointSpline` - the paper's "cubic-spline interpolation" between control decisions: a
  robot driver running faster than the planner (e.g. 500 Hz against 10-50 Hz) samples joint
  targets from a clamped cubic spline through the decided joint waypoints, so velocity is
  continuous across decisions.

Units: metres, radians, seconds; world frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicSpline

from hdt_service.sim.robot import UR3


@dataclass(frozen=True)
class IKResult:
    """Joint angles ``q`` (6,) radians, the remaining position / rotation error (m, rad), iterations used."""

    q: np.ndarray
    position_error_m: float
    rotation_error_rad: float
    iterations: int

    @property
    def converged(self) -> bool:
        return self.position_error_m < 1e-4 and self.rotation_error_rad < 1e-3


def _errors(robot: UR3, q: np.ndarray, p: np.ndarray, R: np.ndarray | None) -> tuple[float, float]:
    robot.forward(q)
    e_p = float(np.linalg.norm(p - robot.tcp_pos))
    e_r = 0.0 if R is None else float(np.linalg.norm(pin.log3(R @ robot.tcp_rot.T)))
    return e_p, e_r


def solve_ik(robot: UR3, q0: np.ndarray, p_target: np.ndarray, R_target: np.ndarray | None = None, *,
             method: str = "dls", iterations: int = 200, damping: float = 1e-3) -> IKResult:
    """Joint angles that put the TCP at ``p_target`` (and ``R_target``, tool->world) from ``q0``, within limits.

    ``method`` is ``dls`` (damped least squares, default) or ``ccd`` (cyclic coordinate descent on
    position, then DLS steps for the orientation when one is asked for).
    """
    p = np.asarray(p_target, dtype=np.float64)
    q = np.clip(np.asarray(q0, dtype=np.float64), robot.q_lower, robot.q_upper)
    if method not in ("dls", "ccd"):
        raise ValueError(f"method must be 'dls' or 'ccd', got {method!r}")
    used = 0
    if method == "ccd":
        q, used = _ccd(robot, q, p, iterations)
    for k in range(iterations - used):
        e_p, e_r = _errors(robot, q, p, R_target)
        if e_p < 1e-5 and e_r < 1e-4:
            used += k
            break
        q = robot.ik_step(q, p, R_target, damping=damping)
    else:
        used = iterations
    e_p, e_r = _errors(robot, q, p, R_target)
    return IKResult(q, e_p, e_r, used)


def _ccd(robot: UR3, q: np.ndarray, p: np.ndarray, sweeps: int) -> tuple[np.ndarray, int]:
    """Cyclic coordinate descent on the TCP position: each joint in turn rotated about its axis towards ``p``."""
    model, data = robot.model, robot.data
    for sweep in range(sweeps):
        for j in reversed(range(6)):  # from the wrist to the base, as CCD does
            pin.forwardKinematics(model, data, q)
            pin.updateFramePlacements(model, data)
            joint = data.oMi[j + 1]
            axis = joint.rotation @ np.asarray(data.joints[j + 1].S).reshape(6, -1)[3:, 0]
            tcp = data.oMf[robot.tcp_frame].translation
            a, b = tcp - joint.translation, p - joint.translation
            a -= axis * (a @ axis)  # project onto the plane normal to the joint axis
            b -= axis * (b @ axis)
            if np.linalg.norm(a) < 1e-9 or np.linalg.norm(b) < 1e-9:
                continue
            angle = np.arctan2(axis @ np.cross(a, b), a @ b)
            q[j] = np.clip(q[j] + angle, robot.q_lower[j], robot.q_upper[j])
        robot.forward(q)
        if np.linalg.norm(p - robot.tcp_pos) < 1e-5:
            return q, sweep + 1
    return q, sweeps


class JointSpline:
    """A clamped cubic spline through joint waypoints ``(K, 6)`` radians at times ``(K,)`` seconds.

    The ends are clamped to the given start / end joint velocities (zero by default: the arm
    starts and ends at rest); between waypoints position, velocity and acceleration are continuous.
    """

    def __init__(self, times_s: np.ndarray, q: np.ndarray, v_start: np.ndarray | None = None,
                 v_end: np.ndarray | None = None) -> None:
        t = np.asarray(times_s, dtype=np.float64)
        w = np.asarray(q, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != 6 or len(t) != len(w) or len(t) < 2:
            raise ValueError(f"a joint spline needs K >= 2 times and (K, 6) waypoints, got {t.shape} and {w.shape}")
        if np.any(np.diff(t) <= 0):
            raise ValueError("waypoint times must increase strictly")
        v0 = np.zeros(6) if v_start is None else np.asarray(v_start, dtype=np.float64)
        v1 = np.zeros(6) if v_end is None else np.asarray(v_end, dtype=np.float64)
        self._spline = CubicSpline(t, w, bc_type=((1, v0), (1, v1)))
        self.t0, self.t1 = float(t[0]), float(t[-1])

    def __call__(self, t: float | np.ndarray, derivative: int = 0) -> np.ndarray:
        """Joint angles (or their ``derivative``-th time derivative) at ``t`` seconds, held at the ends."""
        return self._spline(np.clip(t, self.t0, self.t1), derivative)
