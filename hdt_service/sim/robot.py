"""The UR3 cobot: one description loaded into Pinocchio (kinematics, Jacobians,
collision meshes) and into MuJoCo (built from the same Pinocchio model with MjSpec).

Frames: the robot base is the world origin (DESIGN.md), z up, the arm faces +x.
``tool0`` is the UR flange; the tool centre point ``tcp`` sits ``TCP_OFFSET_M``
along tool0's z axis, between the fingertips of the parallel gripper.

Why MuJoCo is built from the Pinocchio model rather than imported from the URDF:
MuJoCo's URDF importer fuses fixed links, drops ``package://`` mesh paths and
renames frames; walking Pinocchio's joint placements, axes and inertias gives
one source of truth, so both engines agree on link poses to machine precision
(checked in ``tests/test_sim_robot.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib.metadata import distribution
from pathlib import Path

import numpy as np
from numba import njit

from hdt_service.skeleton.rotations import matrix_to_quat

TCP_OFFSET_M = 0.10
"""Distance from the flange (tool0) to the tool centre point along tool0 z, metres."""
GRIPPER_STROKE_M = 0.04
"""Opening of each finger from closed to fully open, metres."""
ARM_LINKS = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")
"""Links moved by the six arm joints, in chain order."""
CAPSULES_PER_LINK = {"upper_arm_link": 3, "forearm_link": 3}
"""Bounding capsules fitted per link mesh (equal slabs along its principal axis); links not named get one."""
HOME_Q = np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0])
"""Start configuration (radians): gripper above the bench, pointing down (refined by IK in :func:`load_ur3`)."""
HOME_TCP_M = np.array([0.15, 0.0, 0.30])
"""Tool centre point of the home pose, world metres."""
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 1, 2
"""MuJoCo collision bits: robot geoms touch the scene (bit 2 set there) but never each other."""


class RobotDescriptionError(RuntimeError):
    """The UR3 URDF or its meshes are missing from example-robot-data."""


@dataclass(frozen=True)
class Capsule:
    """A capsule fixed to a robot link: segment ``a``-``b`` in the link frame (metres) and a radius."""

    link: str
    a: np.ndarray
    b: np.ndarray
    radius: float


def ur3_paths() -> tuple[Path, Path]:
    """``(urdf, package_dir)`` of example-robot-data's UR3 (``package://`` resolves under package_dir)."""
    share = Path(str(distribution("example-robot-data").locate_file("cmeel.prefix/share")))
    urdf = share / "example-robot-data/robots/ur_description/urdf/ur3_robot.urdf"
    if not urdf.exists():
        raise RobotDescriptionError(f"UR3 URDF not found at {urdf}; is example-robot-data installed?")
    return urdf, share


def fit_capsule(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Smallest-volume bounding capsule among the three principal axes of ``points`` (N, 3).

    Returns ``(a, b, radius)``: every point lies within ``radius`` of segment a-b,
    so capsule distances never over-estimate clearance. (No library fits bounding
    capsules; this is the classic principal-axis construction.)
    """
    pts = np.asarray(points, dtype=np.float64)
    c0 = pts.mean(axis=0)
    _, _, axes = np.linalg.svd(pts - c0, full_matrices=False)
    best = None
    for axis in axes:
        # centre the axis on the bounding box of the points projected on the orthogonal plane
        u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)
        pu, pv = (pts - c0) @ u, (pts - c0) @ v
        centre = c0 + u * (pu.max() + pu.min()) / 2 + v * (pv.max() + pv.min()) / 2
        rel = pts - centre
        s = rel @ axis
        rho = np.linalg.norm(rel - np.outer(s, axis), axis=1)
        r = float(rho.max())
        slack = np.sqrt(np.maximum(r * r - rho * rho, 0.0))
        lo, hi = float(np.min(s + slack)), float(np.max(s - slack))
        if lo > hi:
            lo = hi = (lo + hi) / 2
        volume = np.pi * r * r * (hi - lo) + 4 / 3 * np.pi * r**3
        if best is None or volume < best[0]:
            best = (volume, centre + lo * axis, centre + hi * axis, r)
    assert best is not None
    return best[1], best[2], best[3]


class UR3:
    """Pinocchio model of the UR3 with its tool centre point and link capsules.

    Attributes:
        model, data: Pinocchio model (nq = nv = 6, radians) and its data.
        collision_model: Pinocchio/coal collision geometry (the STL meshes).
        meshes: link name -> (vertices (N, 3) link frame metres, faces (M, 3)).
        capsules: one bounding :class:`Capsule` per link plus the gripper.
        q_lower, q_upper, v_max: joint limits (rad) and speed limits (rad/s).
        home_q: start configuration, radians.
    """

    def __init__(self) -> None:
        import pinocchio as pin
        import trimesh

        urdf, share = ur3_paths()
        self.model, self.collision_model, _ = pin.buildModelsFromUrdf(
            str(urdf), package_dirs=[str(share)], geometry_types=[pin.GeometryType.COLLISION, pin.GeometryType.VISUAL]
        )
        tool0 = self.model.getFrameId("tool0")
        f = self.model.frames[tool0]
        placement = f.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, TCP_OFFSET_M]))
        self.tcp_frame = self.model.addFrame(pin.Frame("tcp", f.parentJoint, tool0, placement, pin.FrameType.OP_FRAME))
        self.tool0_frame = tool0
        self.meshes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for g in self.collision_model.geometryObjects:
            if not g.meshPath.endswith(".stl"):
                continue
            mesh = trimesh.load(g.meshPath, force="mesh")
            R, t = g.placement.rotation, g.placement.translation
            link = self.model.frames[g.parentFrame].name
            self.meshes[link] = (np.asarray(mesh.vertices) @ (R * g.meshScale).T + t, np.asarray(mesh.faces))
        self.capsules = self._fit_capsules()
        # capsule end points in their joint's frame, so one batched transform places them all
        frames = [self.model.frames[self.model.getFrameId(c.link)] for c in self.capsules]
        self._cap_joint = np.array([f.parentJoint for f in frames])  # 0 = universe (the base)
        self._cap_local = np.array([[f.placement.act(c.a), f.placement.act(c.b)] for f, c in zip(frames, self.capsules,
                                                                                               strict=True)])
        tcp = self.model.frames[self.tcp_frame]
        self._tcp_joint = tcp.parentJoint
        self._tcp_R, self._tcp_p = tcp.placement.rotation.copy(), tcp.placement.translation.copy()
        self._q_last: np.ndarray | None = None
        self._q_bytes = b""
        self._fk_chain = _revolute_chain(self.model)
        # the same chain, the capsules, the TCP and the joints that move it: all _forward_jacobian needs
        self.kinematics = None if self._fk_chain is None else (
            *self._fk_chain, self._cap_joint, self._cap_local, self._tcp_joint, self._tcp_p, self._tcp_R,
            _on_path(self.model, self._tcp_joint))
        self.plane_capsules = self._capsules_that_reach_the_bench()
        self.capsule_radii = np.array([c.radius for c in self.capsules])
        self.data = self.model.createData()
        self.q_lower = np.maximum(self.model.lowerPositionLimit, -2 * np.pi)
        self.q_upper = np.minimum(self.model.upperPositionLimit, 2 * np.pi)
        self.v_max = np.asarray(self.model.velocityLimit, dtype=np.float64).copy()
        self._pin = pin
        self.home_q = HOME_Q.copy()
        down = np.diag([1.0, -1.0, -1.0])  # tool z pointing down (world -z), tool x along world +x
        for _ in range(200):
            self.home_q = self.ik_step(self.home_q, HOME_TCP_M, down, damping=1e-3)

    def _fit_capsules(self) -> list[Capsule]:
        import trimesh

        caps = []
        for link, (verts, faces) in self.meshes.items():
            # bound the surface, not only the vertices: a tube's vertices sit at its two end rings
            mesh = trimesh.Trimesh(verts, faces, process=False)
            pts = np.vstack([verts, trimesh.sample.sample_surface(mesh, 4000, seed=0)[0]])
            # long links with joint housings are covered far tighter by a few capsules than by one:
            # cut the link into equal slabs along its principal axis and bound each slab
            n = CAPSULES_PER_LINK.get(link, 1)
            axis = np.linalg.svd(pts - pts.mean(0), full_matrices=False)[2][0]
            s_ = pts @ axis
            edges = np.linspace(s_.min(), s_.max() + 1e-9, n + 1)
            slab = np.clip(np.searchsorted(edges, s_, side="right") - 1, 0, n - 1)
            caps += [Capsule(link, *fit_capsule(pts[slab == k])) for k in range(n) if (slab == k).sum() >= 4]
        # the parallel gripper: palm and fingers, from the flange to 1 cm past the TCP (fingertips)
        tool0 = self.model.frames[self.tool0_frame].placement
        a = tool0.act(np.array([0.0, 0.0, 0.0]))
        b = tool0.act(np.array([0.0, 0.0, TCP_OFFSET_M - 0.03]))
        caps.append(Capsule("wrist_3_link", a, b, 0.04))
        return caps

    def _capsules_that_reach_the_bench(self) -> np.ndarray:
        """Indices of the capsules that can touch the bench top (z = 0) in some configuration.

        Base and shoulder ride at fixed heights (bolted to the bench / turning about the vertical
        axis); a capsule on the upper arm whose every point stays closer to the shoulder-lift axis
        than that axis' height cannot come down to the bench either. Leaving them out keeps d_ro
        from reporting the arm's own mounting as a nearby obstacle.
        """
        import pinocchio as pin

        data = self.model.createData()
        pin.forwardKinematics(self.model, data, np.zeros(self.model.nq))
        lift_height = float(data.oMi[2].translation[2])
        axis = np.asarray(data.joints[2].S).reshape(6, -1)[3:, 0]
        keep = []
        for k, (cap, joint) in enumerate(zip(self.capsules, self._cap_joint, strict=True)):
            if joint <= 1:
                continue
            if joint == 2:
                pts = self._cap_local[k]
                perp = np.linalg.norm(pts - np.outer(pts @ axis, axis), axis=1).max()
                if perp + cap.radius < lift_height:
                    continue
            keep.append(k)
        return np.array(keep)

    # -- kinematics --------------------------------------------------------
    def forward(self, q: np.ndarray) -> None:
        """Kinematics at ``q`` (6,) radians: joint placements, joint Jacobians, TCP, capsules.

        Afterwards :attr:`tcp_pos` (3,), :attr:`tcp_rot` (3, 3) tool->world and
        :attr:`segments` (K, 2, 3) world metres hold the results; Pinocchio's
        ``data.oMf`` is *not* updated (call :meth:`link_poses` for frames).
        """
        q = np.asarray(q, dtype=np.float64)
        self._pin.computeJointJacobians(self.model, self.data, q)
        if self._fk_chain is not None:
            # the same chain of placements in one compiled call, bit-identical to Pinocchio's data.oMi
            # (checked in tests/test_sim_robot.py); reading oMi back joint by joint costs ~10x more
            self.segments, self.tcp_pos, self.tcp_rot = _chain_forward(
                q, *self._fk_chain, self._cap_joint, self._cap_local, self._tcp_joint, self._tcp_p, self._tcp_R)
        else:
            self.segments, self.tcp_pos, self.tcp_rot = self._placed(self.data)
        self._q_last, self._q_bytes = q.copy(), q.tobytes()

    def forward_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(segments (K, 2, 3), tcp position (3,), tcp rotation (3, 3), TCP Jacobian (6, 6))`` at ``q``.

        World metres, tool->world rotation, the Jacobian's rows linear then angular in world-aligned
        axes. Leaves this object's own state (:meth:`forward`'s results) alone, so several users of
        the one process-wide robot cannot disturb each other; one compiled call on a revolute chain.
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.model.nq,):  # the compiled chain trusts its input's length
            raise ValueError(f"joint angles must have shape ({self.model.nq},), got {q.shape}")
        if self.kinematics is not None:
            return _forward_jacobian(q, *self.kinematics)
        pin = self._pin
        data = self.model.createData()
        pin.computeJointJacobians(self.model, data, q)
        return (*self._placed(data),
                pin.getFrameJacobian(self.model, data, self.tcp_frame, pin.LOCAL_WORLD_ALIGNED).copy())

    def _placed(self, data) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(capsule segments, TCP position, TCP rotation)`` from Pinocchio's joint placements in ``data``."""
        H = np.array([data.oMi[j].homogeneous for j in range(self.model.njoints)])
        Ht = H[self._tcp_joint]
        return (_place_points(H, self._cap_joint, self._cap_local), Ht[:3, :3] @ self._tcp_p + Ht[:3, 3],
                Ht[:3, :3] @ self._tcp_R)

    def tcp(self, q: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """TCP ``(position (3,) world metres, rotation (3, 3) tool->world)``; ``q=None`` reuses :meth:`forward`."""
        if q is not None:
            self.forward(q)
        return self.tcp_pos.copy(), self.tcp_rot.copy()

    def capsule_segments(self, q: np.ndarray | None = None) -> np.ndarray:
        """Capsule end points ``(K, 2, 3)`` world metres (radii in :attr:`capsule_radii`)."""
        if q is not None:
            self.forward(q)
        return self.segments

    def link_poses(self, q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World pose ``(position, rotation)`` of every arm link, tool0 and tcp at ``q`` (Pinocchio frames)."""
        self._pin.framesForwardKinematics(self.model, self.data, q)
        self._q_last = None  # framesForwardKinematics does not refresh the Jacobians
        out = {}
        for name in (*ARM_LINKS, "tool0", "tcp"):
            M = self.data.oMf[self.model.getFrameId(name)]
            out[name] = (M.translation.copy(), M.rotation.copy())
        return out

    def tcp_jacobian(self) -> np.ndarray:
        """(6, 6) TCP Jacobian (linear; angular) in world-aligned axes at the last :meth:`forward` configuration."""
        pin = self._pin
        return pin.getFrameJacobian(self.model, self.data, self.tcp_frame, pin.LOCAL_WORLD_ALIGNED)

    def point_jacobian(self, capsule: int, point: np.ndarray) -> np.ndarray:
        """(3, 6) Jacobian of world ``point`` (metres) riding on capsule ``capsule``, at the last :meth:`forward`.

        The point moves with the capsule's joint: v = v_joint + omega x (point - joint origin).
        """
        pin = self._pin
        joint = int(self._cap_joint[capsule])
        if joint == 0:  # the base: does not move
            return np.zeros((3, 6))
        Jj = pin.getJointJacobian(self.model, self.data, joint, pin.LOCAL_WORLD_ALIGNED)
        arm = np.asarray(point, dtype=np.float64) - self.data.oMi[joint].translation
        skew = np.array([[0.0, -arm[2], arm[1]], [arm[2], 0.0, -arm[0]], [-arm[1], arm[0], 0.0]])
        return Jj[:3] - skew @ Jj[3:]

    def ik_step(self, q: np.ndarray, p_target: np.ndarray, R_target: np.ndarray | None,
                damping: float = 1e-2, dt: float | None = None) -> np.ndarray:
        """One damped-least-squares step towards the TCP target; returns the new ``q`` (6,) radians.

        ``p_target`` world metres, ``R_target`` tool->world rotation (``None``: position only).
        With ``dt`` the step is limited by the joint speed limits over ``dt`` seconds.
        Joint limits are enforced by clipping. Reuses :meth:`forward` when it was last called at ``q``.
        """
        pin = self._pin
        # the last forward's Jacobians are those of q when it ran at the same joint values (the env's
        # measurement at the end of one step is the IK's linearisation point of the next)
        # (compared as bytes: equal bytes are equal values; a mismatch only costs a recomputation)
        if self._q_last is None or self._q_bytes != np.asarray(q, dtype=np.float64).tobytes():
            self.forward(q)
        J = pin.getFrameJacobian(self.model, self.data, self.tcp_frame, pin.LOCAL_WORLD_ALIGNED)
        if R_target is None:
            return _dls_step(q, J[:3], p_target - self.tcp_pos, damping,
                             self.v_max * (dt if dt is not None else np.inf), self.q_lower, self.q_upper)
        return _dls_pose_step(q, J, np.asarray(p_target, dtype=np.float64), self.tcp_pos,
                              pin.log3(R_target @ self.tcp_rot.T), damping, self.v_max,
                              np.inf if dt is None else float(dt), self.q_lower, self.q_upper)


_REVOLUTE_AXES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


def _revolute_chain(model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """``(rotations (n, 3, 3), translations (n, 3), axis (n,), parent (n,))`` of joints 1..n, or None.

    The joint placements (parent frame -> joint frame at q = 0) and each joint's rotation axis (0 x,
    1 y, 2 z) for :func:`_chain_forward`; None when a joint is not a revolute joint about one of its
    frame's axes (then :meth:`UR3.forward` reads Pinocchio's placements back instead).
    """
    n = model.njoints - 1
    axes = [_REVOLUTE_AXES.get(model.joints[j].shortname(), -1) for j in range(1, n + 1)]
    if min(axes, default=-1) < 0:
        return None
    rot = np.array([model.jointPlacements[j].rotation for j in range(1, n + 1)])
    trans = np.array([model.jointPlacements[j].translation for j in range(1, n + 1)])
    return rot, trans, np.array(axes, dtype=np.int64), np.array([model.parents[j] for j in range(1, n + 1)],
                                                                 dtype=np.int64)


def _on_path(model, joint: int) -> np.ndarray:
    """``(n,)`` bool: which of joints 1..n lie on the chain from the base to ``joint`` (move a frame on it)."""
    on = np.zeros(model.njoints - 1, dtype=np.bool_)
    while joint > 0:
        on[joint - 1] = True
        joint = model.parents[joint]
    return on


@njit(cache=True)
def _chain_forward(q, rot, trans, axis, parent, cap_joint, cap_local, tcp_joint, tcp_p, tcp_R
                   ):  # pragma: no cover - compiled
    """Capsule end points ``(K, 2, 3)``, TCP position ``(3,)`` and rotation ``(3, 3)``, world, at ``q``.

    Pinocchio's forward kinematics operation for operation: the joint placement times the joint's
    rotation (column by column, as pinocchio's revolute transform product does), then the parent's
    pose times that (Eigen's 3x3 products sum in index order), so the joint poses are bit-identical.
    The TCP goes through BLAS (np.dot) as numpy's ``@`` does, which gives numpy's numbers
    (tests/test_sim_robot.py checks all three against the Pinocchio + numpy path).
    """
    H = _joint_poses(q, rot, trans, axis, parent)
    Ht = H[tcp_joint]
    A = np.ascontiguousarray(Ht[:3, :3])
    return _place_points(H, cap_joint, cap_local), np.dot(A, tcp_p) + Ht[:3, 3], np.dot(A, tcp_R)


@njit(cache=True)
def _joint_poses(q, rot, trans, axis, parent):  # pragma: no cover - compiled
    """World poses ``(n + 1, 4, 4)`` of the universe and joints 1..n at ``q`` (see :func:`_chain_forward`)."""
    n = q.shape[0]
    H = np.zeros((n + 1, 4, 4))
    for r in range(4):
        H[0, r, r] = 1.0
    R = np.empty((3, 3))
    for i in range(n):
        c, s = np.cos(q[i]), np.sin(q[i])
        P = rot[i]
        ax = axis[i]
        for r in range(3):
            if ax == 0:
                R[r, 0] = P[r, 0]
                R[r, 1] = c * P[r, 1] + s * P[r, 2]
                R[r, 2] = c * P[r, 2] - s * P[r, 1]
            elif ax == 1:
                R[r, 0] = c * P[r, 0] - s * P[r, 2]
                R[r, 1] = P[r, 1]
                R[r, 2] = s * P[r, 0] + c * P[r, 2]
            else:
                R[r, 0] = c * P[r, 0] + s * P[r, 1]
                R[r, 1] = c * P[r, 1] - s * P[r, 0]
                R[r, 2] = P[r, 2]
        t = trans[i]
        out = H[i + 1]
        out[3, 3] = 1.0
        p = parent[i]
        if p == 0:
            for r in range(3):
                for k in range(3):
                    out[r, k] = R[r, k]
                out[r, 3] = t[r]
        else:
            A = H[p]
            for r in range(3):
                for k in range(3):
                    out[r, k] = A[r, 0] * R[0, k] + A[r, 1] * R[1, k] + A[r, 2] * R[2, k]
                out[r, 3] = A[r, 3] + (A[r, 0] * t[0] + A[r, 1] * t[1] + A[r, 2] * t[2])
    return H


@njit(cache=True)
def _dls_step(q, J, err, damping, dq_max, lo, hi):  # pragma: no cover - compiled
    """q + J^T (J J^T + damping I)^-1 err, scaled into |dq| <= dq_max, clipped to [lo, hi]."""
    # J J^T + damping I is symmetric positive definite (damping > 0): a Cholesky solve in loops, as LAPACK's
    # general solve and BLAS products cost more in call overhead than the arithmetic of these 6 x 6 systems
    m, n = J.shape
    A = np.empty((m, m))
    for r in range(m):
        for c in range(r + 1):
            v = 0.0
            for k in range(n):
                v += J[r, k] * J[c, k]
            A[r, c] = v
    for r in range(m):
        A[r, r] += damping
    L = np.zeros((m, m))
    for r in range(m):
        for c in range(r + 1):
            v = A[r, c]
            for k in range(c):
                v -= L[r, k] * L[c, k]
            L[r, c] = np.sqrt(v) if r == c else v / L[c, c]
    y = np.empty(m)
    for r in range(m):  # L y = err
        v = err[r]
        for k in range(r):
            v -= L[r, k] * y[k]
        y[r] = v / L[r, r]
    for r in range(m - 1, -1, -1):  # L^T x = y
        v = y[r]
        for k in range(r + 1, m):
            v -= L[k, r] * y[k]
        y[r] = v / L[r, r]
    dq = np.empty(n)
    scale = 0.0
    for k in range(n):
        v = 0.0
        for r in range(m):
            v += J[r, k] * y[r]
        dq[k] = v
        scale = max(scale, abs(v) / dq_max[k])
    out = np.empty(n)
    for k in range(n):
        v = q[k] + (dq[k] / scale if scale > 1.0 else dq[k])
        out[k] = min(max(v, lo[k]), hi[k])
    return out


@njit(cache=True)
def _dls_pose_step(q, J, p_target, p_now, rot_err, damping, v_max, dt, lo, hi):  # pragma: no cover - compiled
    """:func:`_dls_step` with err = (p_target - p_now, rot_err) and dq_max = v_max * dt built here."""
    err = np.empty(6)
    err[:3] = p_target - p_now
    err[3:] = rot_err
    return _dls_step(q, J, err, damping, v_max * dt, lo, hi)


@njit(cache=True)
def _forward_jacobian(q, rot, trans, axis, parent, cap_joint, cap_local, tcp_joint, tcp_p, tcp_R, on_path
                      ):  # pragma: no cover - compiled
    """:func:`_chain_forward` plus the TCP Jacobian ``(6, n)`` (linear; angular, world-aligned axes) at ``q``.

    A revolute joint ``i`` on the path to the TCP (``on_path[i]``) with world axis ``w`` through ``o``
    moves the TCP at ``w x (p_tcp - o)`` and turns it at ``w`` per rad/s: Pinocchio's
    ``getFrameJacobian(..., LOCAL_WORLD_ALIGNED)``, to rounding (tests/test_sim_robot.py).
    """
    H = _joint_poses(q, rot, trans, axis, parent)
    Ht = H[tcp_joint]
    p = np.empty(3)
    R = np.empty((3, 3))
    for r in range(3):  # loops: BLAS calls on 3 x 3 cost more than their arithmetic
        p[r] = Ht[r, 3] + (Ht[r, 0] * tcp_p[0] + Ht[r, 1] * tcp_p[1] + Ht[r, 2] * tcp_p[2])
        for c in range(3):
            R[r, c] = Ht[r, 0] * tcp_R[0, c] + Ht[r, 1] * tcp_R[1, c] + Ht[r, 2] * tcp_R[2, c]
    n = q.shape[0]
    J = np.zeros((6, n))
    for i in range(n):
        if not on_path[i]:
            continue
        Hi = H[i + 1]
        ax = axis[i]
        wx, wy, wz = Hi[0, ax], Hi[1, ax], Hi[2, ax]
        rx, ry, rz = p[0] - Hi[0, 3], p[1] - Hi[1, 3], p[2] - Hi[2, 3]
        J[0, i], J[1, i], J[2, i] = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
        J[3, i], J[4, i], J[5, i] = wx, wy, wz
    return _place_points(H, cap_joint, cap_local), p, R, J


@njit(cache=True)
def _exp3(w):  # pragma: no cover - compiled
    """Rotation matrix of the rotation vector ``w`` (3,) radians (Rodrigues; series below 1e-4 rad)."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    th = np.sqrt(th2)
    if th < 1e-4:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        a, b = np.sin(th) / th, (1.0 - np.cos(th)) / th2
    c = 1.0 - b * th2
    R = np.empty((3, 3))
    for r in range(3):
        for k in range(3):
            R[r, k] = b * w[r] * w[k]
        R[r, r] += c
    R[0, 1] -= a * w[2]
    R[1, 0] += a * w[2]
    R[0, 2] += a * w[1]
    R[2, 0] -= a * w[1]
    R[1, 2] -= a * w[0]
    R[2, 1] += a * w[0]
    return R


@njit(cache=True)
def _log3(R):  # pragma: no cover - compiled
    """Rotation vector ``(3,)`` radians of the rotation matrix ``R``, angle in [0, pi] (pin.log3, to rounding)."""
    c = min(max((R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    th = np.arccos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-4:
        return v * (0.5 * (1.0 + th * th / 6.0))
    if th < np.pi - 1e-3:
        return v * (th / (2.0 * np.sin(th)))
    # near a half turn (R - R^T) vanishes: read the axis off the symmetric part, R = c I + (1 - c) n n^T + ...
    k = 0
    for i in range(1, 3):
        if R[i, i] > R[k, k]:
            k = i
    n = np.empty(3)
    n[k] = np.sqrt(max((R[k, k] - c) / (1.0 - c), 0.0))
    if v[k] < 0.0:
        n[k] = -n[k]
    for j in range(3):
        if j != k:
            n[j] = (R[k, j] + R[j, k]) / (2.0 * (1.0 - c) * n[k])
    return n * th


@njit(cache=True)
def _tcp_step(q, tcp, tcp_rot, J, R_cmd, a, beta_pos, beta_rot, cos_tilt, box_lo, box_hi, damping, v_max, dt,
              q_lo, q_hi):  # pragma: no cover - compiled
    """One TCP command step of the env (eq 15) and its damped-least-squares IK step, in one call.

    The TCP command moves ``beta_pos * a[:3]`` metres from the reached TCP ``tcp`` (clipped to the box
    ``box_lo``..``box_hi``), the commanded rotation ``R_cmd`` turns by ``exp3(beta_rot * a[3:6])`` (world axes)
    unless that tilts the tool's z axis past ``cos_tilt`` from straight down; an all-zero ``a[:6]`` holds
    the arm (no IK step). ``J`` is the TCP Jacobian at ``q``, ``tcp_rot`` the TCP's rotation there.
    Returns ``(p_cmd (3,), R_cmd (3, 3), q_target (6,), held)``.
    """
    held = True
    for i in range(6):
        if a[i] != 0.0:
            held = False
    if held:
        return tcp.copy(), R_cmd, q, True
    p_cmd = np.empty(3)
    for i in range(3):
        p_cmd[i] = min(max(tcp[i] + beta_pos * a[i], box_lo[i]), box_hi[i])
    E = _exp3(beta_rot * a[3:6])
    R_new = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            R_new[r, c] = E[r, 0] * R_cmd[0, c] + E[r, 1] * R_cmd[1, c] + E[r, 2] * R_cmd[2, c]
    if -R_new[2, 2] >= cos_tilt:  # tool z stays near straight down
        R_cmd = R_new
    D = np.empty((3, 3))  # R_cmd tcp_rot^T: the rotation still to go, world axes
    for r in range(3):
        for c in range(3):
            D[r, c] = R_cmd[r, 0] * tcp_rot[c, 0] + R_cmd[r, 1] * tcp_rot[c, 1] + R_cmd[r, 2] * tcp_rot[c, 2]
    rot_err = _log3(D)
    return p_cmd, R_cmd, _dls_pose_step(q, J, p_cmd, tcp, rot_err, damping, v_max, dt, q_lo, q_hi), False


@njit(cache=True)
def _place_points(H, joint, local):  # pragma: no cover - compiled
    """World points (K, 2, 3) of link-local points ``local`` (K, 2, 3) on joints ``joint`` (K,) with poses H."""
    out = np.empty_like(local)
    for k in range(local.shape[0]):
        j = joint[k]
        for e in range(2):
            for r in range(3):
                out[k, e, r] = (H[j, r, 0] * local[k, e, 0] + H[j, r, 1] * local[k, e, 1]
                                + H[j, r, 2] * local[k, e, 2] + H[j, r, 3])
    return out


@cache
def load_ur3() -> UR3:
    """The process-wide UR3 (loading meshes and fitting capsules takes ~0.3 s)."""
    return UR3()


# ----------------------------------------------------------------- MuJoCo --

def add_ur3_to_spec(spec, parent, robot: UR3 | None = None, prefix: str = "") -> dict[str, list[str]]:
    """Add the UR3 with its parallel gripper under MjSpec body ``parent``.

    Bodies are named after the Pinocchio links; arm joints after Pinocchio's joints.
    Position actuators (with joint damping and armature, which MuJoCo needs to stay
    stable) drive the six arm joints and the two fingers. Returns the names of the
    arm joints, finger joints, actuators and the ``tcp`` site.
    """
    import mujoco
    import pinocchio as pin

    robot = robot or load_ur3()
    spec.compiler.degree = False  # joint ranges below are radians
    m = robot.model
    zero = m.createData()
    pin.forwardKinematics(m, zero, np.zeros(m.nq))
    for link, (verts, faces) in robot.meshes.items():
        spec.add_mesh(name=f"{prefix}{link}_mesh", uservert=verts.astype(np.float32).ravel().tolist(),
                      userface=faces.astype(np.int32).ravel().tolist())
    base = parent.add_body(name=f"{prefix}base_link")
    base.add_geom(contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY, type=mujoco.mjtGeom.mjGEOM_MESH,
                  meshname=f"{prefix}base_link_mesh", name=f"{prefix}base_link", rgba=[0.3, 0.3, 0.35, 1])
    bodies = {0: base}
    joint_names, actuators = [], []
    for j in range(1, m.njoints):
        link = m.frames[next(i for i, f in enumerate(m.frames)
                             if f.parentJoint == j and f.type.name == "BODY")].name
        place = m.jointPlacements[j]
        body = bodies[m.parents[j]].add_body(name=f"{prefix}{link}", pos=place.translation,
                                             quat=matrix_to_quat(place.rotation))
        inert = m.inertias[j]
        body.mass = float(inert.mass)
        body.ipos = inert.lever
        body.fullinertia = np.array(inert.inertia)[[0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]]
        body.explicitinertial = True
        body.gravcomp = 1.0  # as a real arm controller does; leaves the position servos without droop
        axis = np.asarray(zero.joints[j].S).reshape(6, -1)[3:, 0]
        jname = f"{prefix}{m.names[j]}"
        body.add_joint(name=jname, type=mujoco.mjtJoint.mjJNT_HINGE, axis=axis,
                       range=[robot.q_lower[j - 1], robot.q_upper[j - 1]], damping=5.0, armature=0.1)
        joint_names.append(jname)
        if link in robot.meshes:
            body.add_geom(contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY, type=mujoco.mjtGeom.mjGEOM_MESH,
                          meshname=f"{prefix}{link}_mesh", name=f"{prefix}{link}",
                          rgba=[0.55, 0.6, 0.65, 1])
        bodies[j] = body
        act = spec.add_actuator(name=f"{prefix}act_{m.names[j]}", target=jname,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=2000.0, kv=80.0)
        actuators.append(act.name)
    tool0 = m.frames[robot.tool0_frame]
    flange = bodies[tool0.parentJoint].add_body(name=f"{prefix}tool0", pos=tool0.placement.translation,
                                                quat=matrix_to_quat(tool0.placement.rotation))
    fingers = _add_gripper(spec, flange, prefix)
    actuators += [f"{prefix}act_finger_l", f"{prefix}act_finger_r"]
    return {"arm_joints": joint_names, "finger_joints": fingers, "actuators": actuators, "tcp_site": [f"{prefix}tcp"]}


def _add_gripper(spec, flange, prefix: str) -> list[str]:
    """Parallel gripper on the flange: palm box and two fingers on slide joints along tool0 y.

    The fingertips end at the TCP (``TCP_OFFSET_M`` from the flange), as the kinematic tasks assume.
    """
    import mujoco

    flange.add_geom(contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY, type=mujoco.mjtGeom.mjGEOM_BOX,
                    size=[0.02, 0.045, 0.02], pos=[0, 0, 0.02], name=f"{prefix}palm",
                    rgba=[0.15, 0.15, 0.15, 1], mass=0.2)
    flange.gravcomp = 1.0
    flange.add_site(name=f"{prefix}tcp", pos=[0, 0, TCP_OFFSET_M], size=[0.005, 0, 0])
    names = []
    for side, sign in (("l", 1.0), ("r", -1.0)):
        finger = flange.add_body(name=f"{prefix}finger_{side}", pos=[0, sign * 0.008, 0.04])
        finger.gravcomp = 1.0
        jname = f"{prefix}finger_{side}_joint"
        finger.add_joint(name=jname, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, sign, 0],
                         range=[0, GRIPPER_STROKE_M], damping=2.0, armature=0.01)
        finger.add_geom(contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY, type=mujoco.mjtGeom.mjGEOM_BOX,
                        size=[0.01, 0.004, 0.03], pos=[0, 0, 0.03], name=f"{prefix}finger_{side}",
                        rgba=[0.2, 0.2, 0.2, 1], mass=0.05, friction=[1.5, 0.01, 0.001])
        act = spec.add_actuator(name=f"{prefix}act_finger_{side}", target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=200.0, kv=5.0)
        act.ctrlrange = [0, GRIPPER_STROKE_M]
        act.ctrllimited = True
        names.append(jname)
    return names


def robot_spec(robot: UR3 | None = None):
    """An MjSpec holding only the UR3 and gripper on the world origin (for checks and tools)."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "ur3"
    add_ur3_to_spec(spec, spec.worldbody, robot)
    return spec
