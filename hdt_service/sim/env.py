"""Gymnasium environment of the HRC tasks (co-evolution paper, eqs 14-20).

* **State**: :class:`~hdt_service.sim.state.HRCState` (:attr:`HRCEnv.state`); the observation is
  its :meth:`~hdt_service.sim.state.HRCState.to_vector`, 19 floats: eq 14's ``P_g`` (TCP),
  ``P_t`` (current target), ``P_o`` (closest hazard point to the robot: on the worker or on the
  pillar, whichever is nearer; the bench top is left out, it lies under everything), ``P_p``
  (placing / goal point), world metres; the measured ``d_ro``, ``d_rh`` (metres, with the
  optional Gaussian noise, capped at ``obs_distance_cap_m``), ``d_gt`` = |P_g - P_t| and
  ``d_gp`` = |P_g - P_p|; then the stage, the gripper command and the worker's freshness.
  Separations come from :func:`~hdt_service.sim.state.measure_separations`, the function the
  simulation twin and the planner call too.
* **Action** (eq 15), 7 floats in [-1, 1]: (dx, dy, dz, dRx, dRy, dRz, gripper); an all-zero
  step holds the arm where it is (a standstill, what a protective stop commands);
  the TCP command moves by ``beta_pos_m`` x (dx, dy, dz) metres and rotates by
  ``beta_rot_rad`` x (dRx, dRy, dRz) (world axes) per control step; gripper > 0
  closes. Joint angles follow by damped-least-squares IK on the TCP Jacobian,
  within the joint speed limits.
* **Reward** (eqs 16-20): ``r = R_a + R_o + R_p + R(s)`` with constants in
  :class:`RewardConfig`.
* **Episode end**: success or collision terminate; the step limit truncates
  (``overtime``).

The step is kinematic (the UR3's Pinocchio model + capsule distances, no physics). The worker, the board
and the task advance first (none of them depends on this step's arm motion); then the TCP command, the
damped-least-squares IK, the forward kinematics with the TCP Jacobian, every capsule gap, the episode
metrics, the reward and the observation run in one compiled (numba) call that fills one flat array
(:class:`_Packed`) and the observation: a compiled function hands back each array for about 1 us and takes
each argument for about a tenth of that, as much as a step's arithmetic, so the constants travel packed in
two arrays and the results in arrays handed in. The Jacobian and the rotation maps are compiled too and
equal Pinocchio's to rounding (1e-12; ``tests/test_sim_robot.py``); :attr:`HRCEnv.fused_step` = False runs
the same step as separate calls (:meth:`HRCEnv._command`, :meth:`HRCEnv._measure`,
:meth:`EpisodeMetrics.update`, :meth:`HRCEnv._reward`, :meth:`HRCEnv._obs`), and every output agrees with
it to rounding (``tests/test_sim_env.py``). :attr:`HRCEnv.state` is built from the measurement when it is
first read: training reads only the observation, which comes from the same numbers. The rate is in
``docs/benchmarks/sim.md`` (issue 11 asks for 20,000 steps/s per core); MuJoCo is used for ``render()``
and for the optional physics mode (``EnvConfig(physics=True)``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from numba import njit

from hdt_service.sim.human import (
    HUMAN_STAND_XY,
    ClipHuman,
    ErraticHuman,
    HMMHuman,
    HMMHumanConfig,
    HumanModel,
    StaticHuman,
    WorkerHMM,
    capsule_speeds_between,
    default_reach_clips,
    place_clip,
    standing_skeleton,
)
from hdt_service.sim.robot import _forward_jacobian, _tcp_step, load_ur3
from hdt_service.sim.state import (
    HUMAN_CAPSULES,
    VECTOR_SIZE,
    HRCState,
    Obstacles,
    Separations,
    _robot_gaps,
    cell_obstacles,
    fastest_joint_speed,
    observe,
    separations_at,
    separations_from,
)
from hdt_service.sim.tasks import (
    _M_COLLISION,
    _M_OVERTIME,
    _M_STEPS,
    STAGES,
    TASKS,
    Board,
    EpisodeMetrics,
    TaskStatus,
    _dist,
    _events_of,
    _metrics_update,
    _task_step,
)

STANDSTILL_RAD = 1e-6
"""A step whose joints all move less than this (radians) leaves the robot standing still (contacts then
count as ``contact_while_stopped``, not as collisions)."""
DEFAULT_MAX_STEPS = {"button_press": 400, "drawer_open": 500, "pick_place": 800}
"""Step limits per task at 10 Hz (the paper's mean episode lengths are 321 / 412 / 704 steps)."""


@dataclass
class RewardConfig:
    """Constants of the staged reward ``r = R_a + R_o + R_p + R(s)`` (eqs 16-20).

    Attributes:
        lambda_approach: R_a = lambda_approach * (d_gt[t-1] - d_gt[t]) in stages approach/manipulate,
            per metre of progress towards P_t. Progress (potential-based shaping) rather than
            -d_gt, so that ending an episode early by a collision never pays.
        lambda_place: R_p = lambda_place * (d_gp[t-1] - d_gp[t]) in stage execute, per metre towards P_p.
        lambda_obstacle: R_o = -lambda_obstacle * max(0, 1 - d_ro / d_safety_m) (the paper's lambda_2).
        lambda_human: the same penalty on d_rh (the human is the obstacle that moves).
        d_safety_m: distance below which the proximity penalties start, metres.
        collide: R(s) on a collision. The paper uses -1; with -1, stock PPO (300k steps, ButtonPress,
            HMM worker) learned to end every episode by a collision, because that stops the per-step
            proximity penalties (measured: collision rate 1.00); hence -10.
        approach, manipulate, execute: R(s) when each stage completes (paper: +1, +5, +10).
    """

    lambda_approach: float = 10.0
    lambda_place: float = 10.0
    lambda_obstacle: float = 0.05
    lambda_human: float = 0.1
    d_safety_m: float = 0.15
    collide: float = -10.0
    approach: float = 1.0
    manipulate: float = 5.0
    execute: float = 10.0


@dataclass
class EnvConfig:
    """Everything that shapes an episode besides the task and the worker.

    Attributes:
        control_hz: control rate (paper: 10 Hz).
        beta_pos_m, beta_rot_rad: the step factor beta of eq 15 for translation / rotation.
        max_steps: step limit (``None``: :data:`DEFAULT_MAX_STEPS` of the task).
        approach_tol_m: "reached" radius around targets. The paper uses 3 mm; with the board moving
            5-10 mm per control step a memoryless policy cannot hold 3 mm, so the default is 2 cm.
        noise_sigma_m: std of the Gaussian measurement noise on d_rh and d_ro (paper option), metres.
        obs_distance_cap_m: measured distances above this are reported as this (no human: the cap).
        workspace_lo, workspace_hi: box the TCP command is clipped to, world metres.
        max_tilt_rad: the TCP's z axis stays within this angle of straight down.
        board_speed: range of the board speed, m/s (paper: 5-10 cm/s).
        physics: optional physics mode: the IK's joint targets drive MuJoCo's position servos for
            one control period and the arm's measured joints are the state (about 50x slower).
        reward: :class:`RewardConfig`.
    """

    control_hz: float = 10.0
    beta_pos_m: float = 0.02
    beta_rot_rad: float = 0.1
    max_steps: int | None = None
    approach_tol_m: float = 0.02
    noise_sigma_m: float = 0.0
    obs_distance_cap_m: float = 2.0
    workspace_lo: tuple[float, float, float] = (-0.10, -0.45, -0.02)
    workspace_hi: tuple[float, float, float] = (0.55, 0.45, 0.45)
    max_tilt_rad: float = 0.8
    board_speed: tuple[float, float] = (0.05, 0.10)
    physics: bool = False
    reward: RewardConfig = field(default_factory=RewardConfig)


@cache
def default_worker_hmm() -> WorkerHMM:
    """The worker HMM used when none is given: fitted once per process on procedural reach clips."""
    import logging

    monitor = logging.getLogger("hmmlearn.base")
    level = monitor.level
    monitor.setLevel(logging.ERROR)  # EM's "not converging" note on these short clips is noise to env users
    try:
        return WorkerHMM.fit(default_reach_clips(), n_states=6, n_iter=20)
    finally:
        monitor.setLevel(level)


def make_human(kind: str, predictability: float = 0.7, stop_and_go: bool = False,
               hmm_path: str | Path | None = None, clip_path: str | Path | None = None,
               stand_x_m: float | None = None) -> HumanModel | None:
    """A worker model: ``hmm`` (default), ``clip`` (a Human3.6M-format 3D file), ``recorded``, ``static``,
    ``erratic``, ``none``.

    ``recorded`` replays a Human3.6M-format 3D file whose clips are already world skeletons of this cell
    (``hdt data from-recording`` of a bus recording: the workers the cameras saw), where they were; ``clip``
    places each clip at the worker's stand (:func:`~hdt_service.sim.human.place_clip`).

    ``stand_x_m`` moves the worker's pelvis along the robot-worker axis (default
    ``HUMAN_STAND_XY``, 0.55 m from the robot base): recorded HRC motions reach
    further than the procedural worker, so they may need more room to the robot.
    """
    stand = HUMAN_STAND_XY if stand_x_m is None else np.array([stand_x_m, HUMAN_STAND_XY[1]])
    shift = np.array([stand[0] - HUMAN_STAND_XY[0], stand[1] - HUMAN_STAND_XY[1], 0.0])
    if kind == "none":
        return None
    if kind == "static":
        return StaticHuman(standing_skeleton(stand_xy=stand))
    if kind == "erratic":
        return ErraticHuman()
    if kind == "hmm":
        hmm = WorkerHMM.load(hmm_path) if hmm_path else default_worker_hmm()
        return HMMHuman(hmm, HMMHumanConfig(predictability=predictability, stop_and_go=stop_and_go),
                        base=standing_skeleton(stand_xy=stand))
    if kind == "clip" and clip_path is None:
        return ClipHuman([c + shift for c in default_reach_clips()])
    if kind in ("clip", "recorded"):
        if clip_path is None:
            raise ValueError("human 'recorded' needs clip_path: a Human3.6M-format 3D file of world skeletons")
        from hdt_service.data.h36m import iter_clips, load_world_motion

        clips = [c for _, _, c in iter_clips(load_world_motion(clip_path))]
        # a recorded worker stays where the cameras saw it; a clip is put at the worker's stand
        return ClipHuman(clips if kind == "recorded" else [place_clip(c, stand_xy=stand) for c in clips])
    raise ValueError(f"human must be one of hmm, clip, recorded, static, erratic, none; got {kind!r}")


class HRCEnv(gym.Env):
    """Button press, drawer open or pick-and-place with a UR3 next to a worker.

    Args:
        task: ``pick_place``, ``button_press`` or ``drawer_open``.
        human: worker model kind (see :func:`make_human`) or a ready :class:`HumanModel`.
        predictability: HMM worker knob, 1 habitual ... 0 erratic.
        stop_and_go: HMM worker pauses at random (the paper's stop-and-go worker).
        hmm_path: a worker HMM file (``hdt train worker-hmm``); default: fitted on procedural clips.
        clip_path: a Human3.6M-format 3D npz for ``human="clip"`` or ``human="recorded"``.
        stand_x_m: where the worker's pelvis stands along x, metres (default 0.55; see :func:`make_human`).
        config: :class:`EnvConfig`; ``noise_sigma_m`` and ``max_steps`` override its fields.
        render_mode: ``rgb_array`` renders the MuJoCo twin from the overview camera.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}
    fused_step: ClassVar[bool] = True
    """Run command, IK, kinematics and every gap of a step in one compiled call (``False``: the same step as
    separate :meth:`_command` and :meth:`_measure` calls, as the physics mode runs it; for checks)."""

    def __init__(self, task: str = "pick_place", human: str | HumanModel = "hmm", predictability: float = 0.7,
                 stop_and_go: bool = False, hmm_path: str | None = None, clip_path: str | None = None,
                 stand_x_m: float | None = None, config: EnvConfig | None = None,
                 noise_sigma_m: float | None = None, max_steps: int | None = None,
                 render_mode: str | None = None) -> None:
        if task not in TASKS:
            raise ValueError(f"task must be one of {sorted(TASKS)}, got {task!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.cfg = replace(config) if config is not None else EnvConfig()  # a copy: overrides stay in this env
        if noise_sigma_m is not None:
            self.cfg.noise_sigma_m = noise_sigma_m
        self.task_name = task
        self.max_steps = max_steps or self.cfg.max_steps or DEFAULT_MAX_STEPS[task]
        self.dt = 1.0 / self.cfg.control_hz
        self.robot = load_ur3()
        self.human = make_human(human, predictability, stop_and_go, hmm_path, clip_path, stand_x_m) \
            if isinstance(human, str) else human
        self.task = TASKS[task](approach_tol_m=self.cfg.approach_tol_m)
        self.board = Board(self.cfg.board_speed)
        self.render_mode = render_mode
        self._scene = None
        self.observation_space = gym.spaces.Box(-10.0, 10.0, shape=(VECTOR_SIZE,), dtype=np.float32)
        self._obs_lo, self._obs_hi = self.observation_space.low, self.observation_space.high
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(7,), dtype=np.float32)
        self._lo, self._hi = np.array(self.cfg.workspace_lo), np.array(self.cfg.workspace_hi)
        self.obstacles = cell_obstacles()
        self.q = self.robot.home_q.copy()
        self._dist = (0.0, 0.0)
        self._last_sep = self._prev_sep = None
        self._tilt_cache: tuple[float, Any] = (math.nan, math.nan)
        self._knobs: tuple[tuple, np.ndarray | None] = ((), None)
        self._fk: tuple[bytes, Any, Any, Any, Any] | None = None
        self._packed: _Packed | None = None
        self._kconst: tuple | None = None
        self._kconst_of: Obstacles | None = None
        self._plane = False
        self._action = np.empty(7)
        n_others = len(self.obstacles.radii) + (HUMAN_CAPSULES if self.human is not None else 0)
        self._lay = _layout(len(self.q), len(self.robot.capsule_radii), n_others)
        self._state: HRCState | None = None
        self._observed: tuple | None = None
        self.t_s = 0.0

    # -- gymnasium API ---------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        self.q = self.robot.home_q.copy()
        if self.cfg.physics:
            self._mujoco().reset()
        self._packed = None
        _, _, tcp, rot, _ = self._kinematics(self.q)
        self.p_cmd, self.R_cmd = tcp.copy(), rot.copy()
        self.closed = False
        self.board.reset(rng)
        self.skeleton = self.human.reset(rng) if self.human is not None else None
        self._prev_skeleton = self._prev_sep = None
        self.status = self.task.reset(rng, self.board)
        self.metrics = EpisodeMetrics()
        self._terms = (0.0, 0.0, 0.0, 0.0)
        self.t_s = 0.0
        self._measure()
        self._prev = self._progress_distances()
        return self._obs(), self._info(0.0)

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (7,):
            raise ValueError(f"action must have shape (7,) = (dx, dy, dz, dRx, dRy, dRz, gripper), got {a.shape}")
        finite = _clipped_action(a, self._action)  # = np.isfinite(a).all(), np.clip(a, -1, 1) in one compiled call
        a = self._action  # (only this step reads it)
        if not finite:
            raise ValueError(f"action must be finite, got {np.asarray(action, dtype=np.float64).tolist()}")
        if self.cfg.physics or self.robot.kinematics is None or not self.fused_step:
            q_before = self.q
            self._command(a)
            moving = _moved(self.q, q_before, STANDSTILL_RAD)
            self._advance_world()
            self._measure()
            self.metrics.update(self.tcp, self.status, self.d_rh, self.d_ro, self.dt, moving=moving)
            reward = self._reward()
            terminated = self.status.success or self.metrics.collision
            truncated = not terminated and self.metrics.steps >= self.max_steps
            self.metrics.overtime = bool(truncated)
            return self._obs(), reward, bool(terminated), bool(truncated), self._info(reward)
        # the worker, the board and the task do not depend on this step's arm motion (the task sees the
        # gripper command and the TCP reached before it): advance them first, then command, IK, kinematics,
        # every gap, the metrics, the reward and the observation run in one compiled call (the numbers of
        # the separate steps above)
        self.closed = bool(a[6] > 0.0)
        self._advance_world(task=self.task.kind < 0)  # a compiled task's state machine runs in the same call
        obs, reward, terminated, truncated = self._command_and_measure(a)
        return obs, reward, terminated, truncated, self._info(reward)

    # -- internals --------------------------------------------------------
    def _advance_world(self, task: bool = True) -> None:
        """Board, worker and (``task``) task one control step on (the task from the TCP the arm reached before)."""
        self.board_dy = self.board.step(self.dt)
        if self.human is not None:
            self._prev_skeleton, self._prev_sep = self.skeleton, self._last_sep
            self.skeleton = self.human.step(self.dt)
        if task:
            self.status = self.task.update(self.tcp, self.closed, self.board_dy)
        self.t_s += self.dt

    def _command_and_measure(self, a: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """:meth:`_command`, :meth:`_measure`, the metrics, :meth:`_reward` and :meth:`_obs` in one compiled call
        (the gripper command ``a[6]`` already taken); returns ``(observation, reward, terminated, truncated)``."""
        cfg, rc, robot, obst, st, sk = self.cfg, self.cfg.reward, self.robot, self.obstacles, self.status, self.skeleton
        sigma = cfg.noise_sigma_m
        noise = self.np_random.normal(0.0, sigma, 2) if sigma > 0 else None  # drawn after the worker's step
        plane_z = obst.plane_z
        prev = self._packed
        if self._kconst is None or self._kconst_of is not obst:  # what stays the same from step to step
            self._kconst_of, self._kconst = obst, (self._obs_lo, self._obs_hi, *_pack_constants(
                self._lo, self._hi, robot.v_max, self.dt, robot.q_lower, robot.q_upper, *robot.kinematics,
                robot.capsule_radii, obst.segments, obst.radii, robot.plane_capsules, plane_z))
            self._plane = plane_z is not None and len(robot.plane_capsules) > 0
        prev_t, prev_p = self._prev
        # the configuration's numbers as one array, rebuilt when one of them changed (configs are mutable)
        knobs = (cfg.beta_pos_m, cfg.beta_rot_rad, cfg.max_tilt_rad, cfg.obs_distance_cap_m, rc.lambda_approach,
                 rc.lambda_place, rc.lambda_obstacle, rc.lambda_human, rc.d_safety_m, rc.collide, rc.approach,
                 rc.manipulate, rc.execute)
        if knobs != self._knobs[0]:
            self._knobs = (knobs, _knob_array(*knobs))
        task, lay = self.task, self._lay
        out, obs = np.empty(lay[_SIZE]), np.empty(VECTOR_SIZE, dtype=np.float32)
        if task.kind >= 0:  # its update in the call: the status comes out of it
            task_args = (task.kind, task.state, task.params, self.tcp, self.board_dy, self.board.y, _NO_POINT,
                         _NO_POINT, 0, False, 0.0)
        else:  # a task of Python code, updated before: its status goes in
            events = st.events
            task_args = (-1, _NO_TASK, _NO_TASK, self.tcp, 0.0, 0.0, np.asarray(st.target, dtype=np.float64),
                         np.asarray(st.place, dtype=np.float64), int(st.stage), bool(events),
                         _stage_bonus(rc, events) if events else 0.0)
        _step_kernel(out, obs, self.q, self.R_cmd, a, _NO_RESULT if prev is None else prev.out, self._knobs[1],
                     _NO_SKELETON if sk is None else sk, sk is not None, *task_args, self.metrics.values, prev_t,
                     prev_p, _NO_NOISE if noise is None else noise, noise is not None, self.max_steps, self.closed,
                     *self._kconst)
        (_, d_gt, d_gp, self.d_rh, self.d_ro, ro_noisy, rh_noisy, self.d_ro_meas, self.d_rh_meas, r_a, r_o, r_p, r_s,
         reward, terminated, truncated, stage, event_mask) = out[lay[_SC]:].tolist()
        if task.kind >= 0:
            st = self.status = TaskStatus(int(stage), out[lay[_TG]:lay[_TG] + 3], out[lay[_PL]:lay[_PL] + 3],
                                          _events_of(int(event_mask)))
        packed = self._packed = _Packed(out, lay, len(obst.radii), sk is not None, self._plane)
        self.q, self.p_cmd, self.R_cmd, self.tcp = packed.q, packed.p_cmd, packed.R_cmd, packed.tcp
        self._fk = None  # the kinematics at the new q live in the packed result
        self._dist = self._prev = (d_gt, d_gp)
        self._terms = (r_a, r_o, r_p, r_s)
        self._last_sep = packed  # this step's worker capsules (the next step's previous ones), read when needed
        self._observed = (packed, st, self.closed, None if noise is None else (ro_noisy, rh_noisy), self.q,
                          self.t_s, self._prev_skeleton, sk, self._prev_sep)
        self._state = None
        return obs, reward, terminated != 0.0, truncated != 0.0

    def _command(self, a: np.ndarray) -> None:
        cfg = self.cfg
        self.closed = bool(a[6] > 0.0)
        _, _, tcp, rot, jac = self._kinematics(self.q)
        # TCP command relative to the pose reached, not to the last command (no wind-up at the edge of
        # reach), the tool's tilt limit and one damped-least-squares step, in one compiled call; a zero
        # step is a standstill (a protective stop holds the arm): no IK step that would keep turning
        # the tool towards the last commanded orientation
        self.p_cmd, self.R_cmd, q_target, _ = _tcp_step(
            self.q, tcp, rot, jac, self.R_cmd, a, float(cfg.beta_pos_m), float(cfg.beta_rot_rad),
            self._cos_tilt(cfg.max_tilt_rad), self._lo, self._hi, 1e-2, self.robot.v_max, self.dt,
            self.robot.q_lower, self.robot.q_upper)
        if cfg.physics:
            sc = self._mujoco()
            sc.set_task(self.board.y, self.task)
            if self.skeleton is None:
                sc.hide_human()
            else:
                sc.set_human(self.skeleton)
            sc.step_physics(q_target, self.closed, self.dt)
            q_target = sc.arm_q
        self.q = q_target

    def _kinematics(self, q: np.ndarray) -> tuple[bytes, Any, Any, Any, Any]:
        """``(q bytes, capsule segments, TCP position, TCP rotation, TCP Jacobian)`` at ``q``, kept per ``q``.

        The measurement at the end of one step is the IK's linearisation point of the next, so one forward
        pass serves both; the env's own copy, not the process-wide robot's state, which other users move.
        """
        key = q.tobytes()
        fk = self._fk
        if fk is None or fk[0] != key:
            packed = self._packed
            if packed is not None and packed.q.tobytes() == key:
                fk = self._fk = (key, *packed.kinematics())
            else:
                fk = self._fk = (key, *self.robot.forward_jacobian(q))
        return fk

    def _cos_tilt(self, tilt_rad: float) -> float:
        """np.cos(tilt_rad), kept while the configured tilt stays the same."""
        if self._tilt_cache[0] != tilt_rad:
            self._tilt_cache = (tilt_rad, np.cos(tilt_rad))
        return self._tilt_cache[1]

    def _mujoco(self):
        """The MuJoCo scene of this env (physics mode, rendering), built on first use."""
        if self._scene is None:
            from hdt_service.sim.scene import Scene

            self._scene = Scene(self.robot, task=self.task_name)
        return self._scene

    def _measure(self) -> None:
        """Forward kinematics at ``self.q``, the true separations and the measured gaps.

        :attr:`state` (the :class:`HRCState`) is built from them when first read: training reads only
        the observation, which comes straight from the same numbers.
        """
        _, seg, tcp, _, _ = self._kinematics(self.q)
        humans = () if self.skeleton is None else (self.skeleton,)
        robot = self.robot
        sep = separations_at(seg, robot.capsule_radii, tcp, robot.plane_capsules, humans, self.obstacles)
        sigma = self.cfg.noise_sigma_m
        st = self.status
        self._measured(sep, self.np_random.normal(0.0, sigma, 2) if sigma > 0 else None,
                       (_dist(sep.tcp, st.target), _dist(sep.tcp, st.place)))

    def _measured(self, sep: Separations, noise: np.ndarray | None, dist: tuple[float, float]) -> None:
        """Keep one measurement of the separate steps: separations ``sep``, the noise on (d_ro, d_rh) or None,
        (d_gt, d_gp) metres (the compiled step keeps its own in :meth:`_command_and_measure`)."""
        self.tcp = sep.tcp
        self.d_rh, self.d_ro = sep.d_rh, sep.d_ro
        measured = (sep.d_ro, sep.d_rh) if noise is None else (sep.d_ro + noise[0], sep.d_rh + noise[1])
        cap = self.cfg.obs_distance_cap_m
        self.d_ro_meas, self.d_rh_meas = min(measured[0], cap), min(measured[1], cap)
        self._dist = dist
        self._last_sep = sep  # this skeleton's capsules (.human_segments): the next step's previous ones
        self._observed = (sep, self.status, self.closed, None if noise is None else measured, self.q, self.t_s,
                          self._prev_skeleton, self.skeleton, self._prev_sep)
        self._state = None

    @property
    def state(self) -> HRCState:
        """The :class:`HRCState` of the last measurement (what controllers see; ``to_vector`` is the observation)."""
        st = self._state
        if st is None:
            st = self._state = self._observe()
        return st

    @state.setter
    def state(self, value: HRCState) -> None:
        self._state = value

    def _observe(self) -> HRCState:
        sep, st, closed, measured, q, t_s, prev_skeleton, skeleton, prev_sep = self._observed
        if type(sep) is _Packed:
            sep = sep.separations()
        if prev_skeleton is None or skeleton is None or self.dt <= 0:
            speed = capsule_v = None
        else:  # = joint_speeds(...).max() and capsule_speeds(...), from the capsules already at hand
            speed = fastest_joint_speed(prev_skeleton, skeleton, self.dt)
            capsule_v = capsule_speeds_between(prev_sep.human_segments, sep.human_segments, self.dt)
        # the worker model yields a skeleton from reset on, every step: tracked for the whole episode so far
        tracked = None if skeleton is None else t_s
        return observe(sep, st.target, st.place, st.stage, closed, measured=measured,
                       cap_m=self.cfg.obs_distance_cap_m, q=q, t_s=t_s, human_speed_mps=speed,
                       human_capsule_speeds=capsule_v, human_tracked_s=tracked)

    def _progress_distances(self) -> tuple[float, float]:
        """(d_gt, d_gp) metres for the TCP and task status of this step (computed by :meth:`_measure`)."""
        return self._dist

    def _reward(self) -> float:
        rc, st = self.cfg.reward, self.status
        d_gt, d_gp = self._progress_distances()
        prev_t, prev_p = self._prev
        self._prev = (d_gt, d_gp)
        self._terms = terms = _reward_terms(
            int(st.stage), bool(st.events), _stage_bonus(rc, st.events), float(prev_t), float(prev_p), float(d_gt),
            float(d_gp), float(self.d_ro_meas), float(self.d_rh_meas), self.metrics.collision,
            float(rc.lambda_approach), float(rc.lambda_place), float(rc.lambda_obstacle), float(rc.lambda_human),
            float(rc.d_safety_m), float(rc.collide))
        r_a, r_o, r_p, r_s = terms
        return float(r_a + r_o + r_p + r_s)

    def _obs(self) -> np.ndarray:
        st = self._state
        if st is not None:  # a state set from outside (a test, a what-if): its vector
            return np.minimum(np.maximum(st.to_vector(), self._obs_lo), self._obs_hi)
        # = state.to_vector() clamped to the observation space, from the measurement in one compiled call
        sep, status, closed = self._observed[:3]
        d_gt, d_gp = self._dist
        v = np.empty(VECTOR_SIZE, dtype=np.float32)
        _clamped_vector(v, sep.tcp, status.target, sep.hazard_point, status.place, float(self.d_ro_meas),
                        float(self.d_rh_meas), d_gt, d_gp, float(status.stage), float(closed), 1.0, self._obs_lo,
                        self._obs_hi)
        return v

    def _info(self, reward: float) -> dict[str, Any]:
        info = self.metrics.as_info()
        stage = int(self.status.stage)
        # item by item: a keyword update builds a second dict first (this runs every step)
        info["stage"], info["stage_name"] = stage, STAGES[stage]
        info["d_rh"], info["d_ro"] = float(self.d_rh), float(self.d_ro)
        info["d_rh_measured"], info["d_ro_measured"] = float(self.d_rh_meas), float(self.d_ro_meas)
        info["d_gt"], info["d_gp"] = self._dist
        info["task"] = self.task_name
        info["r_approach"], info["r_obstacle"], info["r_place"], info["r_stage"] = self._terms
        return info

    # -- rendering ----------------------------------------------------------
    def render(self):
        """An RGB frame ``(H, W, 3)`` uint8 of the MuJoCo twin (needs an OpenGL backend)."""
        if self.render_mode != "rgb_array":
            return None
        scene = self._mujoco()
        scene.sync(q=self.q, closed=self.closed, board_y=self.board.y, skeleton=self.skeleton, task=self.task)
        return scene.render_rgb("overview")

    def close(self) -> None:
        if self._scene is not None:
            self._scene.close()
            self._scene = None

    def config_dict(self) -> dict[str, Any]:
        """The effective configuration (for saving next to trained policies)."""
        return {"task": self.task_name, "max_steps": self.max_steps, **asdict(self.cfg)}


def _stage_bonus(rc: RewardConfig, events: list[str]) -> float:
    """R(s) of the stages completed this step (= sum(getattr(rc, e) for e in events), without the generator)."""
    bonus = 0.0
    for e in events:
        bonus += float(getattr(rc, e))
    return bonus


_NO_SKELETON = np.zeros((17, 3))  # stands in for the missing worker in the compiled step (its flag says so)
_NO_RESULT = np.zeros(0)  # stands in for the last step's result before the first step


_NO_NOISE = np.zeros(2)  # stands in for the measurement noise when there is none (its flag says so)
_NO_POINT = np.zeros(3)  # stands in for the status points of a task updated in the compiled step
_NO_TASK = np.zeros(1)  # stands in for the state and constants of a task updated outside it
_P, _R, _Q, _T, _ROT, _J, _SEG, _OTH, _GAP, _PA, _PB, _IA, _IB, _TG, _PL, _SC, _SIZE = range(17)  # of _layout()
(_S_PLANE, _S_GT, _S_GP, _S_RH, _S_RO, _S_RO_NOISY, _S_RH_NOISY, _S_RO_MEAS, _S_RH_MEAS, _S_RA, _S_RO_TERM, _S_RP,
 _S_RS, _S_REWARD, _S_TERMINATED, _S_TRUNCATED, _S_STAGE, _S_EVENTS, _N_SCALARS) = range(19)  # at the end of _layout()


class _Packed:
    """One :func:`_step_kernel` result: views into its flat array, the :class:`Separations` made when asked.

    Attributes ``q`` (a copy), ``p_cmd``, ``R_cmd`` and ``tcp`` are what every step needs; ``hazard_point`` and
    ``human_segments`` (the worker's capsules or None) are read from the array when asked (the gaps and the
    step's other numbers are its ``_S_*`` entries, which the env reads once).
    """

    __slots__ = ("R_cmd", "_sep", "has_human", "lay", "n_obs", "out", "p_cmd", "plane", "q", "tcp")

    def __init__(self, out: np.ndarray, lay: tuple[int, ...], n_obs: int, has_human: bool, plane: bool) -> None:
        self.out, self.lay, self.n_obs, self.has_human, self.plane = out, lay, n_obs, has_human, plane
        self.q, self.p_cmd = out[lay[_Q]:lay[_T]].copy(), out[lay[_P]:lay[_P] + 3]  # q a copy: env.q may change
        self.R_cmd, self.tcp = out[lay[_R]:lay[_R] + 9].reshape(3, 3), out[lay[_T]:lay[_T] + 3]
        self._sep: Separations | None = None

    @property
    def human_segments(self) -> np.ndarray | None:
        out, lay = self.out, self.lay
        return out[lay[_OTH] + 6 * self.n_obs:lay[_GAP]].reshape(-1, 2, 3) if self.has_human else None

    @property
    def hazard_point(self) -> np.ndarray:
        """P_o of eq 14, as :attr:`Separations.hazard_point`: on the worker when it is nearer than any obstacle."""
        out, pb = self.out, self.lay[_PB]
        on_worker = self.has_human and out[self.lay[_GAP] + 1] <= out[self.lay[_GAP]]
        return out[pb + 3:pb + 6] if on_worker else out[pb:pb + 3]

    def kinematics(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(capsule segments (K, 2, 3), TCP (3,), TCP rotation (3, 3), TCP Jacobian (6, n))`` at :attr:`q`."""
        out, lay = self.out, self.lay
        n = lay[_T] - lay[_Q]
        return (out[lay[_SEG]:lay[_OTH]].reshape(-1, 2, 3), self.tcp, out[lay[_ROT]:lay[_ROT] + 9].reshape(3, 3),
                out[lay[_J]:lay[_J] + 6 * n].reshape(6, n))

    def separations(self) -> Separations:
        """The :class:`Separations` of this step (made once)."""
        if self._sep is None:
            out, lay = self.out, self.lay
            self._sep = separations_from(self.tcp, self.n_obs, self.plane, self.has_human,
                                         out[lay[_OTH]:lay[_GAP]].reshape(-1, 2, 3), out[lay[_GAP]:lay[_PA]],
                                         out[lay[_PA]:lay[_PB]].reshape(2, 3), out[lay[_PB]:lay[_IA]].reshape(2, 3),
                                         out[lay[_IA]:lay[_IB]].astype(np.int64),
                                         out[lay[_IB]:lay[_SC]].astype(np.int64), float(out[lay[_SC] + _S_PLANE]))
        return self._sep


def _knob_array(beta_pos_m: float, beta_rot_rad: float, max_tilt_rad: float, obs_distance_cap_m: float,
                lambda_approach: float, lambda_place: float, lambda_obstacle: float, lambda_human: float,
                d_safety_m: float, collide: float, approach: float, manipulate: float, execute: float) -> np.ndarray:
    """The :class:`EnvConfig` / :class:`RewardConfig` numbers one step uses, as :func:`_step_kernel` reads them
    (the tilt limit as its cosine, np.cos as the separate steps take it)."""
    return np.array([beta_pos_m, beta_rot_rad, np.cos(max_tilt_rad), obs_distance_cap_m, lambda_approach,
                     lambda_place, lambda_obstacle, lambda_human, d_safety_m, collide, approach, manipulate, execute],
                    dtype=np.float64)


def _pack_constants(box_lo, box_hi, v_max, dt, q_lo, q_hi, rot_j, trans_j, axis, parent, cap_joint, cap_local,
                    tcp_joint, tcp_p, tcp_R, on_path, rad, obs_seg, obs_rad, plane_idx, plane_z
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The step's constants as one float64 and one int64 array (:func:`_unpack_constants` reads them back):
    workspace box (world metres), joint speed (rad/s) and position limits, the control period (s), the compiled
    kinematic chain (``UR3.kinematics``), robot capsule radii, obstacle capsules and radii (metres), the arm's
    capsules over the bench and the bench height (``None``: no bench)."""
    n, k, m = len(v_max), len(rad), len(obs_rad)
    floats = np.concatenate([np.ravel(x).astype(np.float64) for x in (
        box_lo, box_hi, v_max, [dt], q_lo, q_hi, rot_j, trans_j, cap_local, tcp_p, tcp_R, rad, obs_seg, obs_rad,
        [0.0 if plane_z is None else plane_z])])
    ints = np.concatenate([np.ravel(x).astype(np.int64) for x in (
        [n, k, m, len(plane_idx), plane_z is not None, tcp_joint], axis, parent, cap_joint, on_path, plane_idx)])
    if len(floats) != 20 + 15 * n + 7 * k + 7 * m or len(ints) != 6 + 3 * n + k + len(plane_idx):
        raise ValueError("the robot's kinematic constants do not have the shapes of a serial chain")
    return floats, ints


@njit(cache=True)
def _unpack_constants(f, i):  # pragma: no cover - compiled
    """The constants of :func:`_pack_constants` as views of its two arrays (``on_path`` as booleans)."""
    n, k, m, p, has_plane, tcp_joint = i[0], i[1], i[2], i[3], i[4] != 0, i[5]
    o = 0
    box_lo, box_hi, v_max, dt = f[0:3], f[3:6], f[6:6 + n], f[6 + n]
    o = 7 + n
    q_lo, q_hi = f[o:o + n], f[o + n:o + 2 * n]
    o += 2 * n
    rot_j = f[o:o + 9 * n].reshape((n, 3, 3))
    o += 9 * n
    trans_j = f[o:o + 3 * n].reshape((n, 3))
    o += 3 * n
    cap_local = f[o:o + 6 * k].reshape((k, 2, 3))
    o += 6 * k
    tcp_p, tcp_R = f[o:o + 3], f[o + 3:o + 12].reshape((3, 3))
    o += 12
    rad = f[o:o + k]
    o += k
    obs_seg = f[o:o + 6 * m].reshape((m, 2, 3))
    o += 6 * m
    obs_rad, plane_z = f[o:o + m], f[o + m]
    j = 6
    axis, parent, cap_joint = i[j:j + n], i[j + n:j + 2 * n], i[j + 2 * n:j + 2 * n + k]
    j += 2 * n + k
    on_path = i[j:j + n] != 0
    plane_idx = i[j + n:j + n + p]
    return (box_lo, box_hi, v_max, dt, q_lo, q_hi, rot_j, trans_j, axis, parent, cap_joint, cap_local, tcp_joint, tcp_p,
            tcp_R, on_path, rad, obs_seg, obs_rad, plane_idx, plane_z, has_plane)


@njit(cache=True)
def _layout(n, k, m):  # pragma: no cover - compiled
    """Offsets in :func:`_step_kernel`'s flat result for ``n`` joints, ``k`` robot capsules, ``m`` other capsules:
    p_cmd (3), R_cmd (9), q (n), TCP (3), TCP rotation (9), Jacobian (6 n), robot capsules (6 k), other capsules
    (6 m: obstacles, then the worker's), gaps (2: obstacles, worker), robot points (6), other points (6),
    robot capsule indices (2), other capsule indices (2), the task's target and place (3 + 3), the step's scalars
    (``_S_*``); and the total length."""
    p_cmd, r_cmd, q = 0, 3, 12
    tcp = q + n
    rot = tcp + 3
    jac = rot + 9
    seg = jac + 6 * n
    others = seg + 6 * k
    gap = others + 6 * m
    pa = gap + 2
    pb = pa + 6
    ia = pb + 6
    ib = ia + 2
    tg = ib + 2
    pl = tg + 3
    sc = pl + 3
    return p_cmd, r_cmd, q, tcp, rot, jac, seg, others, gap, pa, pb, ia, ib, tg, pl, sc, sc + _N_SCALARS


@njit(cache=True)
def _reward_terms(stage, has_events, bonus, prev_t, prev_p, d_gt, d_gp, d_ro_meas, d_rh_meas, collision,
                  lambda_approach, lambda_place, lambda_obstacle, lambda_human, d_safety, collide
                  ):  # pragma: no cover - compiled
    """``(R_a, R_o, R_p, R(s))`` of eqs 16-20 (see :class:`RewardConfig`): progress towards the target in
    stages 0-1 and towards the placing point in stage 2 (none on the step the target jumps with the stage),
    the proximity penalties on the measured gaps, ``bonus`` (the stages completed) and the collision's."""
    if has_events or stage == 3:
        r_a = r_p = 0.0
    elif stage <= 1:
        r_a, r_p = lambda_approach * (prev_t - d_gt), 0.0
    else:
        r_a, r_p = 0.0, lambda_place * (prev_p - d_gp)
    r_o = -lambda_obstacle * max(0.0, 1.0 - d_ro_meas / d_safety) - lambda_human * max(0.0, 1.0 - d_rh_meas / d_safety)
    r_s = bonus + (collide if collision else 0.0)
    return r_a, r_o, r_p, r_s


@njit(cache=True)
def _step_kernel(out, obs, q, R_cmd, a, prev, knobs, skeleton, has_human, task_kind, task_state, task_params, tcp_seen,
                 board_dy, board_y, target, place, stage, has_events, bonus, metrics, prev_t, prev_p, noise, has_noise,
                 max_steps, closed, obs_lo, obs_hi, consts, const_ints):  # pragma: no cover - compiled
    """One env step after the worker and the board advanced: the task's update (:func:`_task_step` on its state,
    from the TCP it saw, ``tcp_seen``; ``task_kind`` -1: the task was updated outside, its ``target``, ``place``,
    ``stage``, ``has_events`` and ``bonus`` given), :meth:`HRCEnv._command` and :meth:`HRCEnv._measure`
    (kinematics, gaps, d_gt, d_gp, the measured gaps), :meth:`EpisodeMetrics.update` (``metrics`` in place),
    the reward terms and the episode's end, and :meth:`HRCEnv._obs`, in one call.

    ``prev`` is the last call's result (or empty), whose TCP, rotation and Jacobian are reused when its joints
    equal ``q`` (the measurement at the end of one step is the IK's linearisation point of the next).
    ``knobs``: the configuration's numbers (:func:`_knob_array`); ``consts``, ``const_ints``: the robot's, the
    workspace's and the obstacles' constants (:func:`_pack_constants`).
    Writes ``out`` (see :func:`_layout`; its last entries the step's scalars, ``_S_*``) and ``obs`` (19 float32):
    each array a compiled function returns costs about as much to hand back (~1 us) as the arithmetic of a
    step, one handed in and filled a tenth of that (hence, too, the packed constants).
    """
    (box_lo, box_hi, v_max, dt, q_lo, q_hi, rot_j, trans_j, axis, parent, cap_joint, cap_local, tcp_joint, tcp_p, tcp_R,
     on_path, rad, obs_seg, obs_rad, plane_idx, plane_z, has_plane) = _unpack_constants(consts, const_ints)
    (beta_pos, beta_rot, cos_tilt, cap, lambda_approach, lambda_place, lambda_obstacle, lambda_human, d_safety,
     collide) = knobs[0], knobs[1], knobs[2], knobs[3], knobs[4], knobs[5], knobs[6], knobs[7], knobs[8], knobs[9]
    n, k = q.shape[0], rad.shape[0]
    if n != rot_j.shape[0] or R_cmd.shape[0] != 3 or R_cmd.shape[1] != 3:  # compiled code trusts its indices
        raise ValueError("the env's joint angles or commanded rotation have the wrong shape")
    n_obs = obs_seg.shape[0]
    m = n_obs + (8 if has_human else 0)
    o_p, o_r, o_q, o_t, o_rot, o_j, o_seg, o_oth, o_gap, o_pa, o_pb, o_ia, o_ib, o_tg, o_pl, o_sc, size = _layout(
        n, k, m)
    if out.shape[0] != size or obs.shape[0] != 19:
        raise ValueError("the step's result arrays have the wrong size")
    target_now, place_now = out[o_tg:o_tg + 3], out[o_pl:o_pl + 3]
    if task_kind >= 0:  # the task's state machine here; R(s) of the stages it completed, in their order
        mask = _task_step(task_kind, task_state, task_params, tcp_seen, closed, board_dy, board_y, target_now,
                          place_now)
        stage, has_events, bonus = int(task_state[0]), mask != 0, 0.0
        for i in range(3):
            if mask >> i & 1:
                bonus += knobs[10 + i]
    else:
        mask = 0
        target_now[:] = target
        place_now[:] = place
    fk_valid = prev.shape[0] == size
    for i in range(n):
        if fk_valid and prev[o_q + i] != q[i]:
            fk_valid = False
    if fk_valid:  # views: the last result is never written again
        tcp = prev[o_t:o_t + 3]
        rot = prev[o_rot:o_rot + 9].reshape((3, 3))
        jac = prev[o_j:o_j + 6 * n].reshape((6, n))
    else:
        _, tcp, rot, jac = _forward_jacobian(q, rot_j, trans_j, axis, parent, cap_joint, cap_local, tcp_joint, tcp_p,
                                             tcp_R, on_path)
    p_cmd, R_new, q_new, held = _tcp_step(q, tcp, rot, jac, R_cmd, a, beta_pos, beta_rot, cos_tilt, box_lo, box_hi,
                                          1e-2, v_max, dt, q_lo, q_hi)
    moving = False if held else _moved(q_new, q, STANDSTILL_RAD)
    seg, tcp_new, rot_new, jac_new = _forward_jacobian(q_new, rot_j, trans_j, axis, parent, cap_joint, cap_local,
                                                       tcp_joint, tcp_p, tcp_R, on_path)
    others, gap, pa, pb, ia, ib, d_plane = _robot_gaps(seg, rad, obs_seg, obs_rad, skeleton, has_human, plane_idx,
                                                       plane_z)
    out[o_p:o_p + 3] = p_cmd
    out[o_r:o_r + 9] = R_new.ravel()
    out[o_q:o_q + n] = q_new
    out[o_t:o_t + 3] = tcp_new
    out[o_rot:o_rot + 9] = rot_new.ravel()
    out[o_j:o_j + 6 * n] = jac_new.ravel()
    out[o_seg:o_seg + 6 * k] = seg.ravel()
    out[o_oth:o_oth + 6 * m] = others.ravel()
    out[o_gap:o_gap + 2] = gap
    out[o_pa:o_pa + 6] = pa.ravel()
    out[o_pb:o_pb + 6] = pb.ravel()
    out[o_ia:o_ia + 2] = ia
    out[o_ib:o_ib + 2] = ib
    # the separations as Separations gives them: d_ro the nearer of the obstacles and the bench (when the arm
    # has capsules over it), the hazard point on the worker when it is nearer than any obstacle
    d_obst = gap[0]
    d_ro = min(d_obst, d_plane) if has_plane and plane_idx.shape[0] > 0 else d_obst
    d_rh = gap[1] if has_human else np.inf
    hazard = pb[1] if has_human and d_rh <= d_obst else pb[0]
    ro_noisy, rh_noisy = (d_ro + noise[0], d_rh + noise[1]) if has_noise else (d_ro, d_rh)
    d_ro_meas, d_rh_meas = min(ro_noisy, cap), min(rh_noisy, cap)
    d_gt, d_gp = _dist(tcp_new, target_now), _dist(tcp_new, place_now)
    _metrics_update(metrics, tcp_new, target_now, stage, stage == 3, d_rh, d_ro, dt, moving)
    collision = metrics[_M_COLLISION] != 0.0
    r_a, r_o, r_p, r_s = _reward_terms(stage, has_events, bonus, prev_t, prev_p, d_gt, d_gp, d_ro_meas, d_rh_meas,
                                       collision, lambda_approach, lambda_place, lambda_obstacle, lambda_human,
                                       d_safety, collide)
    terminated = stage == 3 or collision
    truncated = not terminated and metrics[_M_STEPS] >= max_steps
    metrics[_M_OVERTIME] = 1.0 if truncated else 0.0
    sc = out[o_sc:]
    sc[_S_PLANE], sc[_S_GT], sc[_S_GP], sc[_S_RH], sc[_S_RO] = d_plane, d_gt, d_gp, d_rh, d_ro
    sc[_S_RO_NOISY], sc[_S_RH_NOISY], sc[_S_RO_MEAS], sc[_S_RH_MEAS] = ro_noisy, rh_noisy, d_ro_meas, d_rh_meas
    sc[_S_RA], sc[_S_RO_TERM], sc[_S_RP], sc[_S_RS] = r_a, r_o, r_p, r_s
    sc[_S_REWARD] = r_a + r_o + r_p + r_s
    sc[_S_TERMINATED], sc[_S_TRUNCATED], sc[_S_STAGE], sc[_S_EVENTS] = terminated, truncated, stage, mask
    _clamped_vector(obs, tcp_new, target_now, hazard, place_now, d_ro_meas, d_rh_meas, d_gt, d_gp, float(stage),
                    1.0 if closed else 0.0, 1.0, obs_lo, obs_hi)


@njit(cache=True)
def _clipped_action(a, out):  # pragma: no cover - compiled
    """Whether all entries of ``a`` are finite; ``np.clip(a, -1, 1)`` into ``out`` (a returned array would cost
    a compiled call more than its arithmetic: see :func:`_step_kernel`)."""
    finite = True
    for i in range(a.shape[0]):
        if not np.isfinite(a[i]):
            finite = False
        out[i] = min(max(a[i], -1.0), 1.0)
    return finite


@njit(cache=True)
def _moved(q, q_before, tol):  # pragma: no cover - compiled
    """``np.abs(q - q_before).max() > tol``."""
    m = 0.0
    for i in range(q.shape[0]):
        m = max(m, abs(q[i] - q_before[i]))
    return m > tol


@njit(cache=True)
def _clamped_vector(v, p_g, p_t, p_o, p_p, d_ro, d_rh, d_gt, d_gp, stage, closed, fresh, lo, hi
                    ):  # pragma: no cover - compiled
    """:meth:`HRCState.to_vector` clamped to [lo, hi] (NaN passes through, as np.maximum's) into ``v`` (19 float32)."""
    for i in range(3):
        v[i], v[3 + i], v[6 + i], v[9 + i] = p_g[i], p_t[i], p_o[i], p_p[i]
    v[12], v[13], v[14], v[15] = d_ro, d_rh, d_gt, d_gp
    v[16], v[17], v[18] = stage, closed, fresh
    for i in range(19):
        if v[i] < lo[i]:
            v[i] = lo[i]
        if v[i] > hi[i]:
            v[i] = hi[i]
