"""Model predictive control: the hybrid paper's QP over a horizon, on Pinocchio kinematics, solved by OSQP.

Decision variables are the joint steps ``dq_0 .. dq_{N-1}`` (radians per control period), held
constant over blocks of 1, 2, 3, 4 steps (move blocking: 4 x 6 variables for N = 10), and one
slack per separation constraint. With the TCP linearised at the current joints,
``x_k = p + J_p (q_k - q)``, ``q_k = q + sum_{j<k} dq_j``, the cost is the paper's

    J = sum_{k=1..N} (x_k - x_ref,k)^T Q (x_k - x_ref,k) + dq_{k-1}^T R dq_{k-1}
        + w_path |P (x_k - a)|^2 + w_rot |J_w (q_k - q) - e_rot|^2 + rho |slack|^2 + rho_1 sum slack

where ``x_ref,k`` is the stage's target, moved along at its estimated velocity (the board
moves), ``P (x_k - a)`` the TCP's offset across the stage's reference path (the straight line from
the TCP where the stage began, ``a``, to the goal: what the deviation metric measures), and ``e_rot``
the rotation that keeps the tool pointing down. Constraints, at every step
of the horizon: joint position limits, joint speed limits (``v_max dt``), joint acceleration
limits (``a_max dt^2`` between consecutive steps, the first against the last applied step), the
env's workspace box for the TCP, and linearised separations

    d + n^T J_r (q_k - q) + slack >= d_safe(k)

for the closest robot-capsule points to the worker's capsules (``d_safe`` is the separation
limit's stop distance S_p(0) for that capsule's tracked speed plus ``human_margin_m``, growing with the
capsule's travel over at most ``worker_travel_s`` of the horizon, by default none), to the obstacle
capsules and to the bench top.
The first step ``dq_0`` is the decision; it is returned as eq 15's normalised TCP step. The
gripper follows the task stage as the scripted reference does.

The QP is dense and small (6 variables per block, one slack per separation row, about a hundred
constraint rows) and is solved exactly by DAQP's dual active-set method
(:func:`~hdt_service.planning.qp.solve_qp`): OSQP's ADMM needed 150-400 iterations to its 1e-4
tolerance here and stopped short of it at the iteration cap in one decision in 25.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numba import njit

from hdt_service.planning.controller import Action
from hdt_service.planning.qp import solve_qp
from hdt_service.planning.reference import GRASP_FRACTION, REGRASP_FRACTION
from hdt_service.planning.ssm import SSMConfig, protective_distance
from hdt_service.sim.distance import capsule_distance_matrix
from hdt_service.sim.env import EnvConfig
from hdt_service.sim.robot import UR3, load_ur3
from hdt_service.sim.state import HRCState, Obstacles, cell_obstacles, measure_separations
from hdt_service.sim.tasks import ButtonPress

_DOWN = np.diag([1.0, -1.0, -1.0])  # tool z pointing down, tool x along world +x (the env's home orientation)
KEEP_CLEAR_M = 0.006
"""Gap to the obstacles and the bench that an executed step must keep, metres. The grasp of the cube
brings the lowest capsule to 6-7 mm above the bench; the robot's IK realises a step up to ~4 mm
lower than one predicted IK step (it tracks its own commanded orientation), hence not less."""
ESCAPE_LIFT = 0.5
"""Upward part (fraction of a full TCP step) of the lifted steps :meth:`MPCController._keep_clear` tries when
no shortened step keeps the clearance."""
ESCAPE_MIN_LATERAL = 0.1
"""Horizontal part (fraction of a full step) from which a refused step is retried lifted."""
ESCAPE_STEP = np.array([0.0, 0.0, ESCAPE_LIFT, 0.0, 0.0, 0.0])
"""The last step tried: straight up, orientation held."""
PLACE_LIFT_M = 0.01
"""The carried object is brought this much above P_p before release (the place tolerance is 3 cm):
the straight path to P_p otherwise runs the fingers along the bench."""


@dataclass(frozen=True)
class MPCConfig:
    """Weights, horizon and margins of the MPC.

    Attributes:
        horizon: N, control periods predicted (N x 0.1 s).
        q_pos: Q, weight of the TCP position error, per m^2 (isotropic).
        w_path: weight of the TCP's distance across the stage's reference path, per m^2 (the metric's
            path: the straight line from the TCP where the stage began to the goal; Q becomes
            ``q_pos I + w_path P``, P the projection across that line). Without it the plan went
            straight for the (moving) goal from wherever it was, and the button's deviation was
            0.032 m against the hybrid paper's 0.03 m. Chosen on validation seeds 20000-20199 (200
            episodes per task, MPC, switcher and hybrid): 100 took the button's deviation from
            0.031-0.032 to 0.025-0.027 m with every task's success unchanged; 200 cost the MPC alone
            2 of 200 pick-and-place episodes (overtime, chasing the cube across its line) (docs/planning.md).
        path_fade_m: the path's pull fades linearly to 0 within this distance of the goal, metres:
            at the goal the TCP must follow the moving target sideways, off the line, and the full
            pull held it back there (one pick-and-place episode in 200 ran out of time with none).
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
        worker_travel_s: the margin to a worker capsule at step k grows by the capsule's speed times
            ``min((k - 1) dt, worker_travel_s)``, seconds. Default 0: the plan is solved again every period
            and the separation limit checks every executed step at the speeds measured then, so a worst
            case that the worker keeps coming for the whole horizon is not needed; it was costly. With
            0.9 s (all of it) a perceived worker (lifted skeletons, whose capsule speeds read 0.4-0.8 m/s
            median) grew the margins to 0.45-1.9 m at the horizon's end and walled the cube off: 45 % of 40
            replayed demo-worker episodes succeeded against 100 % with 0 (docs/planning.md).
    """

    horizon: int = 10
    q_pos: float = 100.0
    w_path: float = 100.0
    path_fade_m: float = 0.05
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
    worker_travel_s: float = 0.0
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
        self._q_iso = self.cfg.q_pos * np.eye(3)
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
        # steps of the worker's travel added to the margin at each check: (k - 1), capped at worker_travel_s
        self._growth_steps = np.minimum(ends - 1.0, self.cfg.worker_travel_s * self.env.control_hz)
        self._Sk_check = np.kron(counts[ends - 1], np.eye(6))
        nb = len(lengths)
        self._Db = np.kron(np.eye(nb) - np.eye(nb, k=-1), np.eye(6))

    def reset(self, seed: int | None = None) -> None:
        self.closed = False
        self._R_cmd: np.ndarray | None = None  # the orientation the robot is commanded to (see _keep_clear)
        self._last_dq = np.zeros(6)
        self._warm: np.ndarray | None = None  # the last solution (the predicted path)
        self._d_ro_now: float | None = None  # d_ro at the decision's joints, from its separation rows
        self._prev_target: np.ndarray | None = None
        self._prev_t: float | None = None
        self.last_solve_status = ""
        self.predicted_tcp: np.ndarray | None = None
        self._stage: int | None = None
        self._stage_start: np.ndarray | None = None  # the TCP where the task's stage began (its path's start)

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

    def _separation_rows(self, state: HRCState, segs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Linearised separation rows: ``gap + a.(q_k - q) >= margin + (k-1) growth``.

        Returns ``(a (r, 6), gap - margin (r,), growth (r,), d_ro)``: per row the joint Jacobian of the
        pair's unit normal (at the last ``forward``, which is at ``q``), the gap beyond the margin
        (metres) and the margin's growth per step, for the closest ``max_pairs`` robot capsules to the
        obstacles, to the worker and (both ends) to the bench, pairs within ``influence_m`` (plus the
        worker capsule's travel over the horizon); and the robot's gap to the obstacles and the bench at
        ``q`` (``measure_separations``' d_ro without a worker), for :meth:`_keep_clear`. The pairs are
        chosen and their rows built in one compiled pass per kind: a dozen numpy calls per pair cost
        more than the QP's solve.
        """
        r, cfg, obst = self.robot, self.cfg, self.obstacles
        rad, J, cols = r.capsule_radii, r.data.J, self._capsule_cols  # data.J: Jacobians at q, world frame
        m = self._m_max
        a, gap, grow = np.empty((m, 6)), np.empty(m), np.empty(m)
        gaps, s_, t_ = capsule_distance_matrix(segs, rad, obst.segments, obst.radii)
        d_ro = float(gaps.min()) if gaps.size else np.inf
        count = _pair_rows(segs, obst.segments, gaps, s_, t_, self._obstacle_margins, np.zeros(len(obst.radii)),
                           cfg.max_pairs, cfg.influence_m, cfg.horizon, J, cols, a, gap, grow, 0)
        if state.human_fresh and state.human_capsules is not None and len(state.human_capsules):
            caps = np.ascontiguousarray(state.human_capsules, dtype=np.float64)
            # each capsule's tracked speed plus the limit's margin; where untracked (NaN) the default speed:
            # the limit holds the arm then anyway, and ISO 13855's 2 m/s would send the plan off the bench
            v_h = self._capsule_speeds(state, len(caps)) + cfg.ssm.speed_margin_mps
            v_h[~np.isfinite(v_h)] = cfg.human_speed_mps
            margin = protective_distance(cfg.ssm, 0.0, v_h) + cfg.human_margin_m
            growth = v_h * self.dt  # travel per step beyond the first (S_p(0) holds the reaction time's), if any
            gaps, s_, t_ = capsule_distance_matrix(segs, rad, caps, state.human_radii())
            count = _pair_rows(segs, caps, gaps, s_, t_, margin, growth, cfg.max_pairs, cfg.influence_m,
                               float(self._growth_steps[-1]),
                               J, cols, a, gap, grow, count)
        if obst.plane_z is not None:
            # both ends of every low capsule: a capsule turning about its middle lowers one end
            count, d_plane = _plane_rows(segs, rad, r.plane_capsules, float(obst.plane_z), cfg.obstacle_margin_m,
                                         cfg.max_pairs, cfg.influence_m, J, cols, a, gap, grow, count)
            d_ro = min(d_ro, d_plane)
        return a[:count], gap[:count], grow[:count], d_ro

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
        if state.stage != self._stage:  # the metric's reference path starts where the stage began
            self._stage, self._stage_start = state.stage, p.copy()
        e_rot = pin.log3(_DOWN @ R.T)
        rows = self._separation_rows(state, segs)
        self._d_ro_now = rows[3]
        dq = self._solve(q, p, Jp, Jw, e_rot, goal, v_goal, rows[:3], n, dt)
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
        # The commanded orientation is taken as the one reached, not carried over between decisions: a step
        # the separation limit held or scaled never turned the robot's command, and a carried-over copy
        # drifted up to 69 degrees from it in 12 HMM-worker episodes (then every predicted IK step turned a
        # link down). The arm tracks its command within a step, so the pose reached is its best estimate.
        self._R_cmd = R.copy()
        now = self._d_ro_now if self._d_ro_now is not None else measure_separations(r, q, (), self.obstacles).d_ro
        self._d_ro_now = None  # a reclear's q is not the decision's
        need = min(now, KEEP_CLEAR_M)  # never closer than this, and never closer than now once inside it
        if not delta.any():
            return delta  # a standstill: the env holds the arm, no IK step
        # The step, shortened; then, inside the clearance (a retreat from the worker had lowered the arm
        # onto the bench), the same steps lifting the tool: without them every step the QP wants there
        # can lower some link, and the arm stood still as long as the worker stayed (a live deadlock).
        # A step mostly down (the grasp, at the clearance) has nowhere to go but stays held, as before.
        # Last, the same lifts without turning the tool (a turn can lower the wrist).
        lateral = float(np.hypot(delta[0], delta[1])) >= ESCAPE_MIN_LATERAL
        escapes: list[np.ndarray] = []
        if lateral:
            for rot in (delta[3:], np.zeros(3)):
                escapes += [np.concatenate([d[:2], [max(d[2], ESCAPE_LIFT)], s * rot])
                            for d, s in ((delta, 1.0), (0.5 * delta, 0.5))]
            escapes.append(ESCAPE_STEP)  # straight up, the tool not turned
        for d in (delta, 0.5 * delta, 0.25 * delta, *escapes):
            R_new = pin.exp3(env.beta_rot_rad * d[3:]) @ self._R_cmd
            R_next = R_new if -R_new[2, 2] >= np.cos(env.max_tilt_rad) else self._R_cmd
            q_next = r.ik_step(q, p + env.beta_pos_m * d[:3], R_next, dt=self.dt)
            if measure_separations(r, q_next, (), self.obstacles).d_ro >= need:
                self._R_cmd = R_next
                return d
        return np.zeros(6)

    def reclear(self, state: HRCState, delta: np.ndarray) -> np.ndarray:
        """The obstacle check of :meth:`_keep_clear` for a step that replaces this decision's (a residual's).

        The check starts from the orientation reached, as every check does, so the decision's own
        check leaves nothing to undo.
        """
        if state.q is None:
            raise ValueError("the MPC needs the joint angles: HRCState.q is None")
        p, R = self.robot.tcp(np.asarray(state.q, dtype=np.float64))
        return self._keep_clear(np.asarray(state.q, dtype=np.float64), p, R, np.asarray(delta, dtype=np.float64))

    def _position_cost(self, p: np.ndarray, goal: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The TCP cost's ``(Q (3, 3), qref (N, 3))``: Q's pull to the target plus the pull to the stage's path.

        ``Q = q_pos I + w_path P`` with ``P`` the projection across the stage's reference path (the line
        from the TCP where the stage began to the goal): the cost ``q_pos |x_k - x_ref,k|^2 + w_path
        |P (x_k - a)|^2`` in terms of ``e = x_k - p`` is ``e^T Q e - 2 qref_k^T e`` + const with
        ``qref_k = q_pos (x_ref,k - p) + w_path P (a - p)``.
        """
        cfg, a = self.cfg, self._stage_start
        w = cfg.w_path
        if cfg.path_fade_m > 0.0:
            w *= min(1.0, float(np.linalg.norm(goal - p)) / cfg.path_fade_m)
        length = float(np.linalg.norm(goal - a)) if a is not None else 0.0
        if w <= 0.0 or length < 1e-6:  # no stage begun yet, or the goal where it began: no line to follow
            return self._q_iso, cfg.q_pos * ref
        u = (goal - a) / length
        P = np.eye(3) - np.outer(u, u)
        return self._q_iso + w * P, cfg.q_pos * ref + w * (P @ (a - p))

    def _predict(self, p: np.ndarray, Jp: np.ndarray) -> np.ndarray | None:
        """The TCP path ``(N, 3)`` world metres the last solution predicts (linearised at the joints), or None."""
        if self._warm is None:
            return None
        dq_k = (self._Sk @ self._warm[: 6 * len(self._blocks)]).reshape(-1, 6)  # q_k - q, k = 1..N
        return p + dq_k @ Jp.T

    def _setup_qp(self) -> None:
        """The parts of the QP that do not change between decisions (move blocking and the constant rows).

        With ``C`` the step counts of :meth:`_setup_blocks` ((N, nb): steps of block b before step k),
        ``q_k - q = (C_k kron I_6) z``, so the TCP rows are ``C kron J_p`` and the position cost's
        Hessian ``(C^T C) kron (J_p^T J_p)``: built from 6 x 6 blocks, never from the (6N, 6nb) map.
        """
        nb = len(self._blocks)
        nz = 6 * nb
        counts = self._Sk[::6, ::6]  # (N, nb)
        self._counts = counts
        self._counts_check = counts[self._checks - 1]  # (kc, nb)
        self._CtC = counts.T @ counts
        self._count_sum = counts.sum(axis=0)  # (nb,)
        self._top = np.vstack([self._Sk_check, np.eye(nz), self._Db])  # joint limits, speed, acceleration
        r, dt = self.robot, self.dt
        self._v_step = np.tile(r.v_max * dt, nb)  # |z_b| per block step, rad
        self._a_step = self.cfg.a_max_rad_s2 * dt * dt * self._block_len_rep  # |z_b - z_(b-1)|, rad
        self._r_diag = 2.0 * self.cfg.r_joint * self._block_len_rep  # R, per block variable (a block is L steps)
        # which joints move each capsule (those up to the one it rides on; none for the base): (K, 6) 0/1
        cap_joint = np.asarray(r._cap_joint)
        self._capsule_cols = (np.arange(6)[None, :] < cap_joint[:, None]).astype(np.float64)
        self._m_max = 4 * self.cfg.max_pairs  # obstacles, worker, and both ends of the bench's capsules
        self._obstacle_margins = np.full(len(self.obstacles.radii), self.cfg.obstacle_margin_m)

    def _solve(self, q, p, Jp, Jw, e_rot, goal, v_goal, rows, n, dt) -> np.ndarray:
        """The QP of the module docstring at joints ``q``; returns the first joint step (6,) radians."""
        cfg, r = self.cfg, self.robot
        a_rows, gap, growth = rows
        ref = goal - p + v_goal * np.arange(1, n + 1)[:, None] * dt  # (N, 3) the target relative to the TCP now
        Q, qref = self._position_cost(p, goal, ref)
        H, c, A, lo, hi = _assemble_qp(
            Jp, Jw, e_rot, qref, Q, a_rows, gap, growth, self._last_dq, r.q_lower - q, r.q_upper - q,
            np.asarray(self.env.workspace_lo) - p, np.asarray(self.env.workspace_hi) - p, self._counts,
            self._counts_check, self._CtC, self._count_sum, self._r_diag, self._top, self._v_step, self._a_step,
            self._growth_steps, cfg.w_rot, cfg.slack_weight)
        res = solve_qp(H, c, A, lo, hi)
        self.last_solve_status = res.status
        if not res.solved:
            self._warm = None
            return np.zeros(6)  # no solution: stand still (the separation limit decides the rest)
        x = res.x
        self._warm = x
        # the step meets its bounds to the solver's feasibility tolerance: clip it onto the hard limits
        step = np.clip(x[:6], -r.v_max * dt, r.v_max * dt)
        return np.clip(q + step, r.q_lower, r.q_upper) - q


@njit(cache=True)
def _normal_row(n, p, J, cols, out):  # pragma: no cover - compiled
    """``out (6,) = n^T J(p)``: a point's velocity is ``v_O + omega x p`` (world-frame joint Jacobians J (6, 6),
    linear part at the world origin), so the row is ``n^T J_v + (p x n)^T J_omega`` on the joints ``cols``."""
    cx = p[1] * n[2] - p[2] * n[1]
    cy = p[2] * n[0] - p[0] * n[2]
    cz = p[0] * n[1] - p[1] * n[0]
    for c in range(6):
        out[c] = (n[0] * J[0, c] + n[1] * J[1, c] + n[2] * J[2, c] + cx * J[3, c] + cy * J[4, c]
                  + cz * J[5, c]) * cols[c]


@njit(cache=True)
def _pair_rows(segs, other, gaps, s_, t_, margins, growths, max_pairs, reach, steps, J, cols, a, gap, grow,
               count):  # pragma: no cover - compiled
    """Rows for the ``max_pairs`` robot capsules closest to ``other`` (each against its closest capsule there).

    ``gaps, s_, t_`` (K, M): :func:`~hdt_service.sim.distance.capsule_distance_matrix` of ``segs``
    (K, 2, 3) and ``other`` (M, 2, 3). A pair beyond ``reach + growth * steps`` metres is left out (``steps``:
    the most steps of travel any check adds).
    Writes rows ``count..`` of ``a, gap, grow``; returns the new count.
    """
    K, M = gaps.shape
    if M == 0:
        return count
    best = np.empty(K)
    arg = np.empty(K, dtype=np.int64)
    for i in range(K):
        jb = 0
        for j in range(1, M):
            if gaps[i, j] < gaps[i, jb]:
                jb = j
        arg[i], best[i] = jb, gaps[i, jb]
    order = np.argsort(best)
    n, pa = np.empty(3), np.empty(3)
    for k in range(min(max_pairs, K)):
        i = order[k]
        j = arg[i]
        if gaps[i, j] > reach + growths[j] * steps:
            continue
        norm = 0.0
        for c in range(3):
            pa[c] = segs[i, 0, c] + s_[i, j] * (segs[i, 1, c] - segs[i, 0, c])
            n[c] = pa[c] - (other[j, 0, c] + t_[i, j] * (other[j, 1, c] - other[j, 0, c]))
            norm += n[c] * n[c]
        norm = np.sqrt(norm)
        if norm < 1e-9:  # axes touching: no direction to push along
            continue
        n /= norm
        _normal_row(n, pa, J, cols[i], a[count])
        gap[count], grow[count] = gaps[i, j] - margins[j], growths[j]
        count += 1
    return count


@njit(cache=True)
def _plane_rows(segs, rad, low, plane_z, margin, max_pairs, reach, J, cols, a, gap, grow,
                count):  # pragma: no cover - compiled
    """Rows for both ends of the ``max_pairs`` capsules of ``low`` lowest over the plane z = ``plane_z``.

    An end higher than ``reach`` over the plane is left out. Writes rows ``count..``; returns the new
    count and the lowest capsule's gap to the plane, metres.
    """
    L = low.shape[0]
    zs = np.empty((L, 2))
    zmin = np.empty(L)
    for k in range(L):
        i = low[k]
        for e in range(2):
            zs[k, e] = segs[i, e, 2] - rad[i] - plane_z
        zmin[k] = min(zs[k, 0], zs[k, 1])
    order = np.argsort(zmin)
    up = np.array([0.0, 0.0, 1.0])
    for kk in range(min(max_pairs, L)):
        k = order[kk]
        i = low[k]
        for e in range(2):
            if zs[k, e] > reach:
                continue
            _normal_row(up, segs[i, e], J, cols[i], a[count])
            gap[count], grow[count] = zs[k, e] - margin, 0.0
            count += 1
    return count, zmin.min() if L else np.inf


@njit(cache=True)
def _assemble_qp(Jp, Jw, e_rot, qref, Q, a_rows, gap, growth, last_dq, dq_lo, dq_hi, tcp_lo, tcp_hi, C, Cc, CtC,
                 count_sum, r_diag, top, v_step, a_step, travel, w_rot, slack_weight):  # pragma: no cover
    """The MPC's QP ``(H, c, A, lo, hi)`` for :func:`~hdt_service.planning.qp.solve_qp` (module docstring).

    Variables: the block steps z (6 nb) and one slack per separation row (m). Rows: joint limits at
    the checked steps (``dq_lo <= C_check z <= dq_hi``, relative to q), speed and acceleration
    (``top``, constant), the TCP box (``tcp_lo/hi`` relative to the TCP), the separations
    (``a.(q_k - q) + slack >= -gap + growth travel[k]``, ``travel[k]`` the steps of the worker's travel
    at check k) and ``slack >= 0``. ``C`` (N, nb) counts the steps of each block before step k;
    ``CtC = C^T C``; the position cost is ``sum_k (x_k - p)^T Q (x_k - p) - 2 qref_k^T (x_k - p)`` + const,
    ``Q`` (3, 3), ``qref`` (N, 3) (:meth:`MPCController._position_cost`).
    """
    nb, kc, m = C.shape[1], Cc.shape[0], gap.shape[0]
    nz = 6 * nb
    nv, n_top = nz + m, top.shape[0]
    K = 2.0 * (Jp.T @ Q @ Jp + w_rot * Jw.T @ Jw)
    H = np.zeros((nv, nv))
    for a in range(nb):  # (C^T C) kron K: the TCP path's Hessian
        for b in range(nb):
            w = CtC[a, b]
            for i in range(6):
                for j in range(6):
                    H[6 * a + i, 6 * b + j] = w * K[i, j]
    for i in range(nz):
        H[i, i] += r_diag[i]
    for i in range(m):
        H[nz + i, nz + i] = 2.0 * slack_weight
    CtR = np.ascontiguousarray(C.T) @ qref  # (nb, 3)
    eJw = e_rot @ Jw  # (6,)
    c = np.empty(nv)
    for b in range(nb):
        for j in range(6):
            c[6 * b + j] = -2.0 * ((CtR[b, 0] * Jp[0, j] + CtR[b, 1] * Jp[1, j] + CtR[b, 2] * Jp[2, j])
                                   + w_rot * count_sum[b] * eJw[j])
    c[nz:] = slack_weight
    rows = n_top + 3 * kc + kc * m + m
    A = np.zeros((rows, nv))
    lo, hi = np.empty(rows), np.full(rows, np.inf)
    A[:n_top, :nz] = top
    for k in range(kc):  # joint limits at the checked steps
        lo[6 * k:6 * k + 6], hi[6 * k:6 * k + 6] = dq_lo, dq_hi
    e = 6 * kc
    lo[e:e + nz], hi[e:e + nz] = -v_step, v_step
    e += nz
    lo[e:e + nz], hi[e:e + nz] = -a_step, a_step  # the first block against the last applied step
    lo[e:e + 6] += last_dq
    hi[e:e + 6] += last_dq
    e += nz
    for k in range(kc):  # the TCP box at the checked steps
        for d in range(3):
            for b in range(nb):
                for j in range(6):
                    A[e, 6 * b + j] = Cc[k, b] * Jp[d, j]
            lo[e], hi[e] = tcp_lo[d], tcp_hi[d]
            e += 1
    for k in range(kc):  # the separations at the checked steps, each with its slack
        for i in range(m):
            for b in range(nb):
                for j in range(6):
                    A[e, 6 * b + j] = Cc[k, b] * a_rows[i, j]
            A[e, nz + i] = 1.0
            lo[e] = -gap[i] + growth[i] * travel[k]
            e += 1
    for i in range(m):
        A[e, nz + i] = 1.0
        lo[e] = 0.0
        e += 1
    return H, c, A, lo, hi
