"""The live planner's view of the bus: the latest messages -> the env's :class:`HRCState`, and why it must stop.

Pure computation (no Zenoh, no threads), so the planner's state and its fail-safe are tested without a bus.

* :class:`WorkerTracks` keeps the newest skeletons of every track (world frame only):
  which are fresh (newer than ``stale_after_s``), which were seen lately but went stale, the workers'
  speed (:func:`~hdt_service.sim.state.joint_speed` over ``speed_baseline_s``) and when the next
  fresh one goes stale.
* :func:`scene_obstacles` turns the scene's capsules and bench plane into the env's :class:`Obstacles`.
* :func:`assess` builds the state a controller sees from robot state, scene and the fresh skeletons
  through the same :func:`~hdt_service.sim.state.measure_separations` and
  :func:`~hdt_service.sim.state.observe` the gymnasium env calls, and lists every reason for a
  protective stop: robot state or scene missing or older than their limit, no fresh worker skeleton
  (or a tracked worker whose skeleton went stale: "unknown and close"), a watched service whose
  liveliness token was up and is gone.

Times are integer nanoseconds since the epoch (the messages' ``t_ns``, the planner's wall clock);
positions world metres.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from hdt_service.sim.distance import min_separation
from hdt_service.sim.human import HUMAN_RADII, capsule_speeds
from hdt_service.sim.human.body import unseen_capsules
from hdt_service.sim.robot import UR3
from hdt_service.sim.state import HRCState, Obstacles, joint_speed, measure_separations, observe
from hdt_service.sim.tasks import STAGES
from hdt_service.twin import schema as s

NS = 1_000_000_000


@dataclass
class _Track:
    joints: np.ndarray  # (17, 3) world metres
    t_ns: int
    # where the capsules of joints the newest skeleton's camera did not see can be (unseen_capsules), or None
    unseen: tuple[np.ndarray, np.ndarray] | None = None
    prev_joints: np.ndarray | None = None  # the skeleton the speed is taken from (see WorkerTracks)
    prev_t_ns: int = 0
    first_t_ns: int = 0  # the first skeleton since the track was last lost
    history: deque = field(default_factory=lambda: deque(maxlen=256))  # (t_ns, joints), oldest first


@dataclass
class WorkerTracks:
    """The newest two skeletons of every track, their freshness and the workers' speed.

    Args:
        stale_after_s: a skeleton older than this is stale (the worker is "unknown and close"), seconds.
        forget_after_s: a track silent this long has left (its staleness no longer stops the robot), seconds.
        speed_baseline_s: speeds are taken between the newest skeleton and the newest one at least this
            much older (the env's control period, so live speeds are the evaluation's), not between two
            consecutive skeletons: a lifter's few millimetres of jitter per frame read as 0.1-0.3 m/s at
            50 Hz, which would widen every protective distance and hold the arm beside a resting worker.
        unseen_reach_factor: a capsule of joints the camera did not see (a skeleton's ``missing`` flags) is
            weighed as a sphere around a seen joint, this many times the bones' reach from it
            (:func:`bus_state`): the lifter's bones can be short (one test actor's by 9-13 %,
            docs/perception.md), and a sphere too small would let the arm into a hand nobody saw.
    """

    stale_after_s: float = 0.1
    forget_after_s: float = 2.0
    speed_baseline_s: float = 0.1
    unseen_reach_factor: float = 1.2
    _tracks: dict[str, _Track] = field(default_factory=dict)

    def update(self, msg: s.Skeleton) -> bool:
        """Take ``msg``; False (ignored) for a skeleton outside the world frame, older than the track's newest,
        or with every joint unseen (nothing of it was observed: the track goes stale, the worker unknown)."""
        if msg.frame != "world":
            return False
        missing = None if msg.missing is None or not any(msg.missing) else np.asarray(msg.missing, dtype=bool)
        if missing is not None and missing.all():
            return False
        tr = self._tracks.get(msg.track)
        if tr is not None and msg.t_ns <= tr.t_ns:
            return False
        joints = msg.joints_array()
        unseen = None if missing is None else unseen_capsules(joints, missing)  # once per skeleton, not per tick
        if tr is None:
            tr = self._tracks[msg.track] = _Track(joints, msg.t_ns, unseen, first_t_ns=msg.t_ns)
            tr.history.append((tr.t_ns, tr.joints))
            return True
        if msg.t_ns - tr.t_ns > self._speed_gap_s * NS:  # lost too long to take a speed across: tracked anew
            tr.first_t_ns = msg.t_ns
        tr.joints, tr.t_ns, tr.unseen = joints, msg.t_ns, unseen
        base = msg.t_ns - int(self.speed_baseline_s * NS)
        while len(tr.history) > 1 and tr.history[1][0] <= base:
            tr.history.popleft()  # keep one skeleton at least the baseline old, and the newer ones
        tr.prev_t_ns, tr.prev_joints = tr.history[0]
        tr.history.append((tr.t_ns, tr.joints))
        return True

    @property
    def _speed_gap_s(self) -> float:
        """The longest gap between two skeletons a speed is taken across (longer would underestimate it), s."""
        return 2 * max(self.stale_after_s, self.speed_baseline_s)

    def _fresh(self, tr: _Track, now_ns: int) -> bool:
        return now_ns - tr.t_ns <= self.stale_after_s * NS

    def fresh(self, now_ns: int) -> list[np.ndarray]:
        """The newest ``(17, 3)`` skeleton of every fresh track."""
        return [tr.joints for tr in self._tracks.values() if self._fresh(tr, now_ns)]

    def fresh_unseen(self, now_ns: int) -> list[tuple[np.ndarray, np.ndarray] | None]:
        """:func:`~hdt_service.sim.human.body.unseen_capsules` of :meth:`fresh`'s skeletons (None: every joint seen)."""
        return [tr.unseen for tr in self._tracks.values() if self._fresh(tr, now_ns)]

    def stale(self, now_ns: int) -> list[str]:
        """Tracks seen within ``forget_after_s`` whose newest skeleton is stale (sorted)."""
        return sorted(k for k, tr in self._tracks.items()
                      if not self._fresh(tr, now_ns) and now_ns - tr.t_ns <= self.forget_after_s * NS)

    def _moving(self, now_ns: int) -> list[_Track] | None:
        """Every fresh track with the previous skeleton its speed comes from, in :meth:`fresh`'s order.

        None when a fresh track has no previous skeleton within twice ``stale_after_s`` (or the speed
        baseline, if longer) of its newest:
        a speed over a gap that long would underestimate the worker.
        """
        out = []
        for tr in self._tracks.values():
            if not self._fresh(tr, now_ns):
                continue
            if tr.prev_joints is None or (tr.t_ns - tr.prev_t_ns) / NS > self._speed_gap_s:
                return None
            out.append(tr)
        return out

    def speed_mps(self, now_ns: int) -> float | None:
        """The fastest joint of any fresh track between its last two skeletons, m/s.

        None (the separation limit then assumes ISO 13855's speeds) when a fresh track has no
        recent previous skeleton, or no track is fresh.
        """
        tracks = self._moving(now_ns)
        if not tracks:
            return None
        return max(joint_speed(tr.prev_joints, tr.joints, (tr.t_ns - tr.prev_t_ns) / NS) for tr in tracks)

    def capsule_speeds(self, now_ns: int) -> np.ndarray | None:
        """A speed bound of every capsule of every fresh track ``(8 n,)`` m/s, in :meth:`fresh`'s order.

        None where :meth:`speed_mps` is None (the limit then weighs the worker as one).
        """
        tracks = self._moving(now_ns)
        if not tracks:
            return None
        out = []
        for tr in tracks:
            dt = (tr.t_ns - tr.prev_t_ns) / NS
            v = capsule_speeds(tr.prev_joints, tr.joints, dt)
            if tr.unseen is not None:
                anchor, reach = tr.unseen
                for k in np.flatnonzero(reach > 0):  # a sphere around a seen joint moves as that joint does
                    v[k] = float(np.linalg.norm(tr.joints[anchor[k]] - tr.prev_joints[anchor[k]])) / dt
            out.append(v)
        return np.concatenate(out)

    def tracked_s(self, now_ns: int) -> float | None:
        """How long the youngest fresh track has been tracked, seconds of skeleton time (first to newest
        skeleton since it was last lost: silent longer than a speed is taken across, twice the staleness
        limit); None without a fresh track. The skeletons' own times, not the planner's clock: a worker is
        as well known as the motion seen of it. A shorter dropout (stale, then back) keeps the track's age:
        its speed spans the gap, so the limit weighs it tracked again from its first skeleton back."""
        ages = [(tr.t_ns - tr.first_t_ns) / NS for tr in self._tracks.values() if self._fresh(tr, now_ns)]
        return min(ages) if ages else None

    def next_stale_ns(self, now_ns: int) -> int | None:
        """When the first fresh track goes stale (epoch ns), None without a fresh track."""
        ends = [tr.t_ns + int(self.stale_after_s * NS) for tr in self._tracks.values() if self._fresh(tr, now_ns)]
        return min(ends) if ends else None

    def age_s(self, now_ns: int) -> float | None:
        """How old the oldest fresh track's newest skeleton is at ``now_ns``, seconds (None: no fresh track)."""
        ts = [tr.t_ns for tr in self._tracks.values() if self._fresh(tr, now_ns)]
        return max((now_ns - min(ts)) / NS, 0.0) if ts else None

    def newest_t_ns(self) -> int | None:
        """``t_ns`` of the newest skeleton of any track."""
        return max((tr.t_ns for tr in self._tracks.values()), default=None)


def scene_obstacles(scene: s.SceneState) -> Obstacles:
    """The scene's capsules ``(M, 2, 3)`` and radii and its bench plane as the env's :class:`Obstacles`."""
    segs = np.array([[c.a, c.b] for c in scene.obstacles], dtype=np.float64).reshape(-1, 2, 3)
    radii = np.array([c.radius for c in scene.obstacles], dtype=np.float64)
    return Obstacles(segs, radii, scene.plane_z)


@dataclass(frozen=True)
class Limits:
    """Staleness limits of the planner's inputs, seconds, and the liveliness tokens it watches.

    Attributes:
        robot_stale_s: robot state and scene older than this stop the robot.
        watch: services whose liveliness token, once seen, must stay up (its loss stops the robot).
    """

    robot_stale_s: float = 0.1
    watch: tuple[str, ...] = ("simtwin", "perception")


@dataclass(frozen=True)
class Assessment:
    """What the planner knows at one instant.

    Attributes:
        state: the controller's state (None when robot state or scene is missing or stale).
        reasons: why the robot must be in protective stop now (empty: it may move).
        causes: each reason's kind (:data:`~hdt_service.twin.schema.StopCause`), one per reason, in order.
        human_stale: no fresh worker skeleton, or a tracked worker went stale.
        humans: fresh workers in the state.
        next_stale_ns: when the next input that is fresh now goes stale (epoch ns; None: nothing fresh).
    """

    state: HRCState | None
    reasons: tuple[str, ...]
    human_stale: bool
    humans: int
    next_stale_ns: int | None
    causes: tuple[str, ...] = ()


def _age_s(msg: s.Message | None, now_ns: int) -> float | None:
    return None if msg is None else (now_ns - msg.t_ns) / NS


def assess(robot: UR3, now_ns: int, robot_state: s.RobotState | None, scene: s.SceneState | None,
           tracks: WorkerTracks, *, limits: Limits, alive: Collection[str], seen: Collection[str],
           cap_m: float = 2.0, t0_ns: int = 0) -> Assessment:
    """The controller's state from the latest messages, and every reason to stop (see the module docstring).

    Args:
        robot: the arm model (forward kinematics, capsules).
        now_ns: the planner's clock, epoch ns.
        robot_state, scene: the newest of each (None: never received).
        tracks: the workers' skeletons.
        limits: staleness limits and watched services.
        alive: services whose liveliness token is up now; ``seen``: those seen up since the planner started.
        cap_m: measured gaps above this are reported as this (the env's ``obs_distance_cap_m``).
        t0_ns: origin of the state's ``t_s`` (the planner's start).
    """
    reasons: list[str] = []
    causes: list[str] = []
    deadlines: list[int] = []
    inputs_ok = True
    for what, msg in (("robot state", robot_state), ("scene", scene)):
        age = _age_s(msg, now_ns)
        if age is None or age > limits.robot_stale_s:
            inputs_ok = False
            reasons.append(f"{what} missing" if age is None else
                           f"{what} stale ({age:.3f} s > {limits.robot_stale_s} s)")
            causes.append("inputs_stale")
        else:
            deadlines.append(msg.t_ns + int(limits.robot_stale_s * NS))
    lost = sorted(n for n in limits.watch if n in seen and n not in alive)
    reasons += [f"{n} liveliness lost" for n in lost]
    causes += ["service_lost"] * len(lost)
    humans = tracks.fresh(now_ns)
    gone = tracks.stale(now_ns)
    human_stale = not humans or bool(gone)
    if gone:
        reasons.append(f"worker skeleton stale (track {', '.join(gone)}: older than {tracks.stale_after_s} s)")
    elif not humans:
        reasons.append("no worker skeleton" if tracks.newest_t_ns() is None
                       else f"worker skeleton stale (older than {tracks.stale_after_s} s)")
    if human_stale:
        causes.append("worker_unknown")
    nxt = tracks.next_stale_ns(now_ns)
    if nxt is not None:
        deadlines.append(nxt)
    state = None
    if inputs_ok:
        try:
            state = bus_state(robot, robot_state, scene, humans, human_fresh=not human_stale,
                              humans_unseen=tracks.fresh_unseen(now_ns),
                              unseen_reach_factor=tracks.unseen_reach_factor,
                              human_speed_mps=tracks.speed_mps(now_ns),
                              human_capsule_speeds=tracks.capsule_speeds(now_ns),
                              human_tracked_s=tracks.tracked_s(now_ns), human_age_s=tracks.age_s(now_ns), cap_m=cap_m,
                              t_s=(scene.t_ns - t0_ns) / NS)
        except RobotModelError as e:
            reasons.append(str(e))
            causes.append("robot_model")
    return Assessment(state, tuple(reasons), human_stale, len(humans), min(deadlines) if deadlines else None,
                      tuple(causes))


class RobotModelError(ValueError):
    """A robot state this planner's arm model cannot take (the message says what)."""


def bus_state(robot: UR3, robot_state: s.RobotState, scene: s.SceneState, humans: Sequence[np.ndarray], *,
              human_fresh: bool, human_speed_mps: float | None, cap_m: float, t_s: float,
              human_capsule_speeds: np.ndarray | None = None, human_tracked_s: float | None = None,
              human_age_s: float | None = None,
              humans_unseen: Sequence[tuple[np.ndarray, np.ndarray] | None] | None = None,
              unseen_reach_factor: float = 1.2) -> HRCState:
    """The env's :class:`HRCState` of the robot at ``robot_state``'s joints among ``humans`` ``(17, 3)`` and the scene.

    P_t and P_p are the scene's target and place (the TCP where the scene has none: nothing to reach),
    the stage the scene's, the gripper closed when the robot reports it under half open. A capsule of joints
    the camera did not see (``humans_unseen``, each worker's :func:`~hdt_service.sim.human.body.unseen_capsules`
    or None) becomes the sphere it can be anywhere in (its reach times ``unseen_reach_factor``:
    the lifter's bones may be short), and the worker's gap ``d_rh`` the gap to the nearer of capsule and
    sphere, so the controllers and the separation limit keep the arm off every place an unseen limb may be.
    """
    q = np.asarray(robot_state.joint_positions, dtype=np.float64)
    if q.shape != (6,):
        raise RobotModelError(f"robot state of {robot_state.model!r} has {len(q)} joints; the planner's UR3 has 6")
    sep = measure_separations(robot, q, humans, scene_obstacles(scene))
    caps = radii = None
    if humans_unseen is not None and any(u is not None for u in humans_unseen):
        caps, radii = unseen_geometry(sep.human_segments, humans, humans_unseen, unseen_reach_factor)
        near = min_separation(robot.segments, robot.capsule_radii, caps, radii)  # robot.forward(q) ran above
        if near.distance < sep.d_rh:
            sep = replace(sep, d_rh=near.distance, p_human=near.point_b, p_robot_human=near.point_a,
                          human_index=near.index_b // len(HUMAN_RADII), robot_capsule_human=near.index_a)
    target = sep.tcp if scene.target is None else np.asarray(scene.target, dtype=np.float64)
    place = target if scene.place is None else np.asarray(scene.place, dtype=np.float64)
    return observe(sep, target, place, STAGES.index(scene.stage), robot_state.gripper < 0.5, human_fresh=human_fresh,
                   cap_m=cap_m, q=q, human_speed_mps=human_speed_mps, human_capsule_speeds=human_capsule_speeds,
                   human_tracked_s=human_tracked_s, t_s=t_s, human_age_s=human_age_s, human_capsules=caps,
                   human_capsule_radii=radii)


def unseen_geometry(segments: np.ndarray, humans: Sequence[np.ndarray],
                    humans_unseen: Sequence[tuple[np.ndarray, np.ndarray] | None],
                    reach_factor: float) -> tuple[np.ndarray, np.ndarray]:
    """Every worker's capsules ``(8 n, 2, 3)`` and radii ``(8 n,)`` metres, those of unseen joints made spheres.

    ``segments`` are the skeletons' own capsule axes (:attr:`Separations.human_segments`); a capsule with an
    unseen joint is replaced by a sphere around its anchor joint, of its radius plus ``reach_factor`` times its
    reach (``humans_unseen``: each worker's :func:`~hdt_service.sim.human.body.unseen_capsules`, or None).
    """
    caps = np.array(segments, dtype=np.float64)
    radii = np.tile(HUMAN_RADII, len(humans)).astype(np.float64)
    n = len(HUMAN_RADII)
    for i, (joints, unseen) in enumerate(zip(humans, humans_unseen, strict=True)):
        if unseen is None:
            continue
        anchor, reach = unseen
        for k in np.flatnonzero(reach > 0):
            caps[i * n + k] = joints[anchor[k]]
            radii[i * n + k] += reach_factor * reach[k]
    return caps, radii
