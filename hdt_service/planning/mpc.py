"""Model predictive control: the hybrid paper's QP over a horizon, on Pinocchio kinematics, solved by OSQP.

Decision variables are the joint steps ``dq_0 .. dq_{N-1}`` (radians per control period), held
constant over blocks of 1, 2, 3, 4 steps (move blocking: 4 x 6 variables for N = 10), and one
slack per separation constraint. With the TCP linearised at the current joints,
``x_k = p + J_p (q_k - q)``, ``q_k = q + sum_{j<k} dq_j``, the cost is the paper's

    J = sum_{k=1..N} (x_k - x_ref,k)^T Q (x_k - x_ref,k) + dq_{k-1}^T R dq_{k-1}
        + w_rot |J_w (q_k - q) - e_rot|^2 + rho |slack|^2 + rho_1 sum slack

where ``x_ref,k`` is the stage's target, moved along at its estimated velocity (the board
moves), and ``e_rot`` the rotation that keeps the tool pointing down. Constraints, at every step
of the horizon: joint position limits, joint speed limits (``v_max dt``), joint acceleration
limits (``a_max dt^2`` between consecutive steps, the first against the last applied step), the
env's workspace box for the TCP, and linearised separations

    d + n^T J_r (q_k - q) + slack >= d_safe(k)

for the closest robot-capsule points to the worker's capsules (``d_safe`` is the separation
limit's stop distance S_p(0) for that capsule's tracked speed plus ``human_margin_m``, and grows with
the capsule's travel over the horizon), to the obstacle capsules and to the bench top.
The first step ``dq_0`` is the decision; it is returned as eq 15's normalised TCP step. The
gripper follows the task stage as the scripted reference does.

Why OSQP: a sparse convex QP of ~70 variables, warm-started from the shifted last solution,
solves in well under a millisecond (DEPENDENCIES.md: 0.11 ms median for N = 10).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import osqp
import pinocchio as pin
from scipy import sparse

from hdt_service.planning.controller import Action
from hdt_service.planning.reference import GRASP_FRACTION, REGRASP_FRACTION
from hdt_service.planning.ssm import SSMConfig, protective_distance
from hdt_service.sim.distance import capsule_distance_matrix
from hdt_service.sim.env import EnvConfig
from hdt_service.sim.human import HUMAN_RADII
from hdt_service.sim.robot import UR3, load_ur3
from hdt_service.sim.state import HRCState, Obstacles, cell_obstacles, measure_separations
from hdt_service.sim.tasks import ButtonPress

_DOWN = np.diag([1.0, -1.0, -1.0])  # tool z pointing down, tool x along world +x (the env's home orientation)
KEEP_CLEAR_M = 0.006
"""Gap to the obstacles and the bench that an executed step must keep, metres. The grasp of the cube
brings the lowest capsule to 6-7 mm above the bench; the robot's IK realises a step up to ~4 mm
lower than one predicted IK step (it tracks its own commanded orientation), hence not less."""
PLACE_LIFT_M = 0.01
"""The carried object is brought this much above P_p before release (the place tolerance is 3 cm):
the straight path to P_p otherwise runs the fingers along the bench."""


@dataclass(frozen=True)
class MPCConfig:
    """Weights, horizon and margins of the MPC.

    Attributes:
        horizon: N, control periods predicted (N x 0.1 s).
        q_pos: Q, weight of the TCP position error, per m^2 (isotropic).
        r_joint: R, weight of a joint step, per rad^2.
        w_rot: weight of the tool-orientation error, per rad^2.
        a_max_rad_s2: joint acceleration limit, rad/s^2.
        human_margin_m: the gap kept to each worker capsule *beyond* the separation limit's protective
            distance of a standing robot for that capsule (S_p(0) with the capsule's tracked speed, ISO/TS
            15066), metres: the plan stays out of the zone where the limit would hold the arm (a held
            arm next to a resting torso is held for good), rather than drive into it.
        ssm: the separation limit's constants (for S_p(0)); default :class:`~hdt_service.planning.ssm.SSMConfig`.
        obstacle_margin_m: the smallest gap kept to the obstacles and the bench, metres.
        human_speed_mps: the worker's speed over the horizon when untracked, m/s (tracked: each
            capsule's own speed plus the limit's ``speed_margin_mps``).
        influence_m: pairs farther apart than this are not constrained, metres.
        max_pairs: separation pairs constrained (the closest robot capsules), per kind.
        slack_weight: rho, quadratic penalty of a violated separation (soft constraints keep the
            QP feasible when the worker is already too close; the limit then stops the robot).
        target_speed_cap_mps: the estimated target velocity is capped at this, m/s (the board is
            at most 10 cm/s; a jump of the target between stages is not a velocity).
    """

    horizon: int = 10
    q_pos: float = 100.0
    r_joint: float = 0.5
    w_rot: float = 10.0
    a_max_rad_s2: float = 8.0
    human_margin_m: float = 0.015
    obstacle_margin_m: float = 0.01
    human_speed_mps: float = 0.2
    influence_m: float = 0.30
    max_pairs: int = 4
    slack_weight: float = 1e3
    target_speed_cap_mps: float = 0.15
    ssm: SSMConfig = field(default_factory=SSMConfig)


class MPCController:
    """The MPC of the module docstring as a :class:`~hdt_service.planning.controller.Controller`.

    Args:
        env_config: the env's step factors, approach tolerance and workspace box.
        config: :class:`MPCConfig`.
        robot: the UR3 model (default the process-wide one).
        obstacles: the cell's static hazards (default the pillar and the bench).
        task: the task it runs: only ``pick_place`` releases the gripper at P_p; a button or a drawer
            completes at P_p with the gripper as it is (releasing early would abort the press).

    :attr:`predicted_tcp` is the TCP path ``(N, 3)`` (world metres, one point per control period) the
    last decision predicts, None before the first solve or after a failed one (the live planner's plan).
    """

    name = "mpc"

    def __init__(self, env_config: EnvConfig | None = None, config: MPCConfig | None = None,
                 robot: UR3 | None = None, obstacles: Obstacles | None = None, task: str = "pick_place") -> None:
        self.env = env_config or EnvConfig()
        self.release_at_place = task == "pick_place"
        self.press = task == "button_press"
        self.cfg = config or MPCConfig()
        self.robot = robot or load_ur3()
        self.obstacles = obstacles or cell_obstacles()
        self.dt = 1.0 / self.env.control_hz
        self._setup_blocks()
        self._setup_qp()
        self.reset()

    def _setup_blocks(self) -> None:
        """Move blocking: the horizon's steps share one joint step per block (lengths 1, 2, 3, 4 for N = 10).

        (q_k - q) = S z for the stacked block steps z; constraints are checked at the end of each block.
        """
        n = self.cfg.horizon
        lengths, k = [], 1
        while sum(lengths) < n:
            lengths.append(min(k, n - sum(lengths)))
            k += 1
        self._blocks = lengths
        self._block_len = np.array(lengths, dtype=np.float64)
        self._block_len_rep = np.repeat(self._block_len, 6)
        ends = np.cumsum(lengths)
        counts = np.zeros((n, len(lengths)))  # how many steps of block b lie before step k (1-based)
        start = 0
        for b, L in enumerate(lengths):
            for kk in range(1, n + 1):
                counts[kk - 1, b] = min(max(kk - start, 0), L)
            start += L
        self._Sk = np.kron(counts, np.eye(6))
        self._checks = ends
        self._Sk_check = np.kron(counts[ends - 1], np.eye(6))
        nb = len(lengths)
        self._Db = np.kron(np.eye(nb) - np.eye(nb, k=-1), np.eye(6))

    def reset(self, seed: int | None = None) -> None:
        self.closed = False
        self._R_cmd: np.ndarray | None = None  # the orientation the robot is commanded to (see _keep_clear)
        self._last_dq = np.zeros(6)
        self._warm: np.ndarray | None = None
        self._solver = None  # a new episode: no warm start from the last one
        self._prev_target: np.ndarray | None = None
        self._prev_t: float | None = None
        self.last_solve_status = ""
        self.predicted_tcp: np.ndarray | None = None

    # -- gripper and reference -------------------------------------------------
    def _goal(self, state: HRCState) -> np.ndarray:
        if self.press:
            return self._press_goal(state)
        tol = self.env.approach_tol_m
        if self.closed and state.d_gt > REGRASP_FRACTION * tol:
            self.closed = False
        if not self.closed:
            if state.d_gt < GRASP_FRACTION * tol:
                self.closed = True
            else:
                return state.p_target
        if self.release_at_place and state.d_gp < GRASP_FRACTION * tol + PLACE_LIFT_M:
            self.closed = False
        if self.closed and self.release_at_place:
            return state.p_place + np.array([0.0, 0.0, PLACE_LIFT_M])
        return state.p_place if self.closed else state.p_target

    def _press_goal(self, state: HRCState) -> np.ndarray:
        """The button's goal: its cap until the TCP is over it, then the pressed point, following the board.

        A press only needs the TCP over the cap (within its radius), not within a grasp's 8 mm of the
        cap's top: the cap moves with the board at up to 10 cm/s. The press is given up (back to the
        cap's top) only when the TCP falls as far behind as a lost grasp. ``closed`` here means
        "pressing"; the gripper stays as it is.
        """
        lateral = float(np.hypot(*(state.p_gripper[:2] - state.p_target[:2])))
        tol = self.env.approach_tol_m
        if self.closed and state.d_gt > REGRASP_FRACTION * tol:
            self.closed = False
        elif not self.closed and lateral < ButtonPress.cap_radius_m and state.d_gt < tol:
            self.closed = True
        return state.p_place if self.closed else state.p_target

    def _target_velocity(self, state: HRCState) -> np.ndarray:
        v = np.zeros(3)
        if self._prev_target is not None and self._prev_t is not None and state.t_s > self._prev_t:
            v = (state.p_target - self._prev_target) / (state.t_s - self._prev_t)
            speed = float(np.linalg.norm(v))
            if speed > self.cfg.target_speed_cap_mps:
                v = np.zeros(3)  # a stage change moved the target: not a motion to extrapolate
        self._prev_target, self._prev_t = state.p_target.copy(), state.t_s
        return v

    # -- kinematics ------------------------------------------------------------
    def _kinematics(self, q: np.ndarray):
        r = self.robot
        r.forward(q)  # capsules, TCP and joint Jacobians at q
        J6 = r.tcp_jacobian()
        return r.tcp_pos.copy(), r.tcp_rot.copy(), J6[:3].copy(), J6[3:].copy(), r.segments.copy()

    def _separation_rows(self, state: HRCState, segs: np.ndarray) -> list[tuple[np.ndarray, float, float]]:
        """Linearised separation rows ``(a (6,), gap, growth per step)``: gap + a.(q_k - q) >= margin + (k-1) growth."""
        r, cfg = self.robot, self.cfg
        rad = r.capsule_radii
        rows: list[tuple[np.ndarray, float, float]] = []
        n_obs = len(self.obstacles.radii)
        groups = [(self.obstacles.segments, self.obstacles.radii, np.full(n_obs, cfg.obstacle_margin_m),
                   np.zeros(n_obs))]
        if state.human_fresh and state.human_capsules is not None and len(state.human_capsules):
            caps = state.human_capsules
            # each capsule's tracked speed plus the limit's margin; where untracked (NaN) the default speed:
            # the limit holds the arm then anyway, and ISO 13855's 2 m/s would send the plan off the bench
            v_cap = self._capsule_speeds(state, len(caps))
            v_h = np.where(np.isfinite(v_cap), np.nan_to_num(v_cap) + cfg.ssm.speed_margin_mps, cfg.human_speed_mps)
            margin = np.array([protective_distance(cfg.ssm, 0.0, float(v)) for v in v_h])
            growth = v_h * self.dt  # the travel per step beyond the first (S_p(0) holds the reaction time's)
            groups.append((caps, np.tile(HUMAN_RADII, len(caps) // len(HUMAN_RADII)), margin + cfg.human_margin_m,
                           growth))
        for other, orad, margins, growths in groups:
            gaps, s_, t_ = capsule_distance_matrix(segs, rad, other, orad)
            best = gaps.min(axis=1)
            for i in np.argsort(best)[: cfg.max_pairs]:
                j = int(np.argmin(gaps[i]))
                margin, growth = float(margins[j]), float(growths[j])
                if gaps[i, j] > cfg.influence_m + growth * cfg.horizon:
                    continue
                pa = segs[i, 0] + s_[i, j] * (segs[i, 1] - segs[i, 0])
                pb = other[j, 0] + t_[i, j] * (other[j, 1] - other[j, 0])
                n = pa - pb
                norm = float(np.linalg.norm(n))
                if norm < 1e-9:
                    continue
                n /= norm
                rows.append((n @ self.robot.point_jacobian(int(i), pa), float(gaps[i, j]) - margin, growth))
        plane = self.obstacles.plane_z
        if plane is not None:
            # both ends of every low capsule: a capsule turning about its middle lowers one end
            low = r.plane_capsules
            zs = segs[low, :, 2] - rad[low, None] - plane
            for k in np.argsort(zs.min(axis=1))[: cfg.max_pairs]:
                i = int(low[k])
                for e in range(2):
                    if zs[k, e] > cfg.influence_m:
                        continue
                    rows.append((self.robot.point_jacobian(i, segs[i, e])[2], float(zs[k, e]) - cfg.obstacle_margin_m,
                                 0.0))
        return rows

    @staticmethod
    def _capsule_speeds(state: HRCState, n: int) -> np.ndarray:
        """The tracked speed of each of the ``n`` worker capsules, m/s (the fastest joint's where not per capsule).

        NaN where the worker is not tracked: :func:`~hdt_service.planning.ssm.human_speed_bound` then
        takes ISO 13855's speed.
        """
        v = state.human_capsule_speeds
        if v is not None and len(v) == n:
            return np.asarray(v, dtype=np.float64)
        return np.full(n, np.nan if state.human_speed_mps is None else state.human_speed_mps)

    # -- the QP ------------------------------------------------------------------
    def act(self, state: HRCState) -> Action:
        if state.q is None:
            raise ValueError("the MPC needs the joint angles: HRCState.q is None")
        n, dt = self.cfg.horizon, self.dt
        goal = self._goal(state)
        # the cap moves with the board while it is pressed; a grasped object's place does not
        moving = not self.closed or state.stage <= 1 or self.press
        v_goal = self._target_velocity(state) if moving else np.zeros(3)
        q = np.asarray(state.q, dtype=np.float64)
        p, R, Jp, Jw, segs = self._kinematics(q)
        e_rot = pin.log3(_DOWN @ R.T)
        rows = self._separation_rows(state, segs)
        dq = self._solve(q, p, Jp, Jw, e_rot, goal, v_goal, rows, n, dt)
        self._last_dq = dq
        self.predicted_tcp = self._predict(p, Jp)
        dp, dw = Jp @ dq, Jw @ dq
        delta = np.clip(np.concatenate([dp / self.env.beta_pos_m, dw / self.env.beta_rot_rad]), -1.0, 1.0)
        delta = self._keep_clear(q, p, R, delta)
        return Action(delta, 1.0 if self.closed else -1.0, controller=self.name)

    def _keep_clear(self, q: np.ndarray, p: np.ndarray, R: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """``delta``, shortened until the robot's own IK step along it keeps clear of the obstacles and the bench.

        The QP plans joint steps, but the step is executed as a TCP step through the robot's damped
        IK, which bends differently near a singularity (a folded wrist near the base): one predicted
        IK step catches a step that would put a link on the bench (the QP's linearisation cannot).
        The prediction steers the orientation the way the env's command does: towards the
        commanded orientation, which the rotation steps turn (within the env's tilt limit).
        """
        r, env = self.robot, self.env
        if self._R_cmd is None:
            self._R_cmd = R.copy()  # the env starts its commanded orientation at the pose reached
        self._R_before = self._R_cmd
        now = measure_separations(r, q, (), self.obstacles).d_ro
        need = min(now, KEEP_CLEAR_M)  # never closer than this, and never closer than now once inside it
        for scale in (1.0, 0.5, 0.25, 0.0):
            d = delta * scale
            R_new = pin.exp3(env.beta_rot_rad * d[3:]) @ self._R_cmd
            R_next = R_new if -R_new[2, 2] >= np.cos(env.max_tilt_rad) else self._R_cmd
            if not d.any():
                return d  # a standstill: the env holds the arm, no IK step
            q_next = r.ik_step(q, p + env.beta_pos_m * d[:3], R_next, dt=self.dt)
            if measure_separations(r, q_next, (), self.obstacles).d_ro >= need:
                self._R_cmd = R_next
                return d
        return np.zeros(6)

    def reclear(self, state: HRCState, delta: np.ndarray) -> np.ndarray:
        """The obstacle check of :meth:`_keep_clear` for a step that replaces this decision's (a residual's).

        The last decision's commanded-orientation update is undone first, so the step that is
        finally executed is the one the controller tracks.
        """
        if state.q is None:
            raise ValueError("the MPC needs the joint angles: HRCState.q is None")
        self._R_cmd = getattr(self, "_R_before", self._R_cmd)
        p, R = self.robot.tcp(np.asarray(state.q, dtype=np.float64))
        return self._keep_clear(np.asarray(state.q, dtype=np.float64), p, R, np.asarray(delta, dtype=np.float64))

    def _predict(self, p: np.ndarray, Jp: np.ndarray) -> np.ndarray | None:
        """The TCP path ``(N, 3)`` world metres the last solution predicts (linearised at the joints), or None."""
        if self._warm is None:
            return None
        dq_k = (self._Sk @ self._warm[: 6 * len(self._blocks)]).reshape(-1, 6)  # q_k - q, k = 1..N
        return p + dq_k @ Jp.T

    def _setup_qp(self) -> None:
        """The QP's fixed sparsity pattern, so one OSQP solver is set up once and only updated per decision.

        OSQP's ``update`` keeps the factorisation's symbolic part and the warm start (primal and dual),
        but only for an unchanged pattern: the separation rows are therefore padded to
        :attr:`_m_max` (unused rows get a zero row and no lower bound, and their slack settles at 0).
        A fresh ``setup`` per decision cost more than the solve itself.
        """
        nb, kc = len(self._blocks), len(self._checks)
        nz = 6 * nb
        m = self._m_max = 4 * self.cfg.max_pairs  # obstacles, worker, and both ends of the bench's capsules
        nv = nz + m
        P_mask = np.zeros((nv, nv), dtype=bool)
        P_mask[:nz, :nz] = np.triu(np.ones((nz, nz), dtype=bool))
        P_mask[nz:, nz:] = np.eye(m, dtype=bool)
        top = np.vstack([self._Sk_check, np.eye(nz), self._Db])
        n_top = len(top)
        self._row_jp = slice(n_top, n_top + 3 * kc)
        self._row_sep = slice(n_top + 3 * kc, n_top + 3 * kc + kc * m)
        A = np.zeros((n_top + 3 * kc + kc * m + m, nv))
        A[:n_top, :nz] = top
        A[self._row_sep, nz:] = np.tile(np.eye(m), (kc, 1))
        A[self._row_sep.stop:, nz:] = np.eye(m)
        A_mask = A != 0
        A_mask[self._row_jp, :nz] = True
        A_mask[self._row_sep, :nz] = True
        self._A = A  # the constant blocks stay; the kinematic rows are written per decision

        def index(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            csc = sparse.csc_matrix(mask.astype(np.float64))
            return csc.indices.copy(), np.repeat(np.arange(mask.shape[1]), np.diff(csc.indptr))

        self._P_idx, self._A_idx = index(P_mask), index(A_mask)
        self._P_mask, self._A_mask = P_mask, A_mask
        self._solver: osqp.OSQP | None = None

    def _solve(self, q, p, Jp, Jw, e_rot, goal, v_goal, rows, n, dt) -> np.ndarray:
        cfg, r = self.cfg, self.robot
        nb, m = len(self._blocks), self._m_max
        rows = rows[:m]
        used = len(rows)
        nz = 6 * nb
        S, Sc = self._Sk, self._Sk_check  # (6N, 6nb) and the rows of the checked steps
        JpS = np.einsum("ij,kjl->kil", Jp, S.reshape(n, 6, nz)).reshape(3 * n, nz)
        JwS = np.einsum("ij,kjl->kil", Jw, S.reshape(n, 6, nz)).reshape(3 * n, nz)
        steps = np.arange(1, n + 1)[:, None]
        ref = (goal - p + v_goal * steps * dt).ravel()
        P = np.zeros((nz + m, nz + m))
        P[:nz, :nz] = 2.0 * (cfg.q_pos * JpS.T @ JpS + cfg.w_rot * JwS.T @ JwS
                             + cfg.r_joint * np.diag(np.repeat(self._block_len, 6)))
        P[nz:, nz:] = 2.0 * cfg.slack_weight * np.eye(m)
        c = np.concatenate([-2.0 * (cfg.q_pos * JpS.T @ ref + cfg.w_rot * JwS.T @ np.tile(e_rot, n)),
                            np.full(m, cfg.slack_weight)])
        kc = len(self._checks)
        A = self._A
        A[self._row_jp, :nz] = np.einsum("ij,kjl->kil", Jp, Sc.reshape(kc, 6, nz)).reshape(3 * kc, nz)
        a_rows = np.zeros((m, 6))
        need = np.full((kc, m), -np.inf)  # padded rows: no lower bound
        if used:
            a_rows[:used] = [a for a, _, _ in rows]
            gap = np.array([g for _, g, _ in rows])
            growth = np.array([gr for _, _, gr in rows])
            need[:, :used] = -gap[None, :] + growth[None, :] * (self._checks[:, None] - 1)
        A[self._row_sep, :nz] = np.einsum("ij,kjl->kil", a_rows, Sc.reshape(kc, 6, nz)).reshape(kc * m, nz)
        a_step = cfg.a_max_rad_s2 * dt * dt
        first = np.zeros(nz)
        first[:6] = self._last_dq
        ws_lo, ws_hi = np.asarray(self.env.workspace_lo), np.asarray(self.env.workspace_hi)
        lo = np.concatenate([np.tile(r.q_lower - q, kc), -np.tile(r.v_max * dt, nb),
                             first - a_step * self._block_len_rep, np.tile(ws_lo - p, kc), need.ravel(), np.zeros(m)])
        hi = np.concatenate([np.tile(r.q_upper - q, kc), np.tile(r.v_max * dt, nb),
                             first + a_step * self._block_len_rep, np.tile(ws_hi - p, kc), np.full(kc * m, np.inf),
                             np.full(m, np.inf)])
        Px, Ax = P[self._P_idx], A[self._A_idx]
        solver = self._solver
        if solver is None:
            solver = self._solver = osqp.OSQP()
            shape_P, shape_A = self._P_mask.shape, self._A_mask.shape
            solver.setup(P=sparse.csc_matrix((Px, self._P_idx), shape=shape_P),
                         q=c, A=sparse.csc_matrix((Ax, self._A_idx), shape=shape_A), l=lo, u=hi, verbose=False,
                         warm_starting=True, polishing=False, eps_abs=1e-4, eps_rel=1e-4, max_iter=400)
        else:
            solver.update(q=c, l=lo, u=hi, Px=Px, Ax=Ax)
        res = solver.solve(raise_error=False)  # an unsolved QP is handled below (stand still)
        self.last_solve_status = str(res.info.status)
        x = res.x
        if x is None or not np.all(np.isfinite(x)):
            self._warm = None
            self._solver = None  # start the next decision from a fresh solver, not from this failure
            return np.zeros(6)  # no solution: stand still (the separation limit decides the rest)
        self._warm = x.copy()
        # the solver meets its bounds to its tolerance (1e-4): clip the step onto the hard limits
        step = np.clip(x[:6], -r.v_max * dt, r.v_max * dt)
        return np.clip(q + step, r.q_lower, r.q_upper) - q
