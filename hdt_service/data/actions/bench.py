"""Bench work: reaching, picking, placing, aligning, screwing and handing over at a workbench.

Each task appends wrist movements to the two hands' plans (:class:`~.motion.HandPlan`);
:func:`bench_generator` repeats one task for the length of a clip and adds the
torso, hip and gaze that follow the hands. Distances across and along the
bench are for a 1.75 m person and scale with the subject's height
(:attr:`Bench.scale`); heights above the bench top do not. Metres, seconds,
radians; the local frame of :mod:`hdt_service.data.actions`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hdt_service.data.actions.common import (
    HAND_ACTIVE,
    Generator,
    breathe_and_sway,
    dominant,
    frames,
    gaze_from_hands,
    side_sign,
    sync,
)
from hdt_service.data.body import LEFT, RIGHT, Body, Controls
from hdt_service.data.motion import HandPlan, apply_hands, fitts_duration, torso_for_reach

# The bench (a sample per clip).
REFERENCE_HEIGHT_M = 1.75
"""Subject height the bench layout below is given for, metres."""
EDGE_X_M = (0.2, 0.28)
"""Front edge of the bench ahead of the pelvis, metres (scaled)."""
TOP_Z_PER_HEIGHT = (0.5, 0.56)
"""Bench top height as a fraction of the subject's height."""
TARGET_Y_M = (-0.42, 0.42)
"""Sideways range of a wrist target on the bench, metres (scaled)."""
TARGET_DEPTH_M = (0.04, 0.32)
"""Range of a wrist target behind the front edge, metres (scaled)."""
TARGET_LIFT_M = (0.03, 0.08)
"""Height of a wrist target above the bench top, metres."""
FIXTURE_DEPTH_M = 0.12
"""The assembly fixture behind the front edge, metres (scaled), on the midline."""
FIXTURE_LIFT_M = 0.06
"""Height of the fixture's working point above the bench top, metres."""
HANDOVER_DEPTH_M = (0.05, 0.2)
"""Handover point behind the front edge, metres (scaled)."""
HANDOVER_SIDE_M = (0.42, 0.55)
"""Handover point out to the robot's side, metres (scaled)."""
HANDOVER_LIFT_M = (0.15, 0.35)
"""Handover point above the bench top, metres."""
CROSS_BODY_M = 0.12
"""A target further than this onto the other hand's side is taken by that hand, metres."""

# Movement timing shared by the tasks.
REACH_PRECISION_M = 0.02
"""Default target size of a reach (Fitts' law), metres."""
REST_REACH_M = 0.45
"""Distance assumed for a reach that starts from the rest pose, metres."""
REST_PRECISION_M = 0.05
"""Target size of a return to the rest pose (Fitts' law), metres."""
START_PAUSE_S = (0.2, 0.8)
"""Pause of each hand before the first task, seconds."""

# Reach: touch one point (sometimes a second one near it) and come back.
REACH_HOLD_S = (0.15, 0.5)
REACH_SECOND_POINT_P = 0.4
REACH_SECOND_POINT_Y_M = 0.2
"""The second point lies this far either side of the first, metres (scaled)."""
REACH_SECOND_HOLD_S = (0.15, 0.4)
REACH_RETURN_M = 0.4
REACH_PAUSE_S = (0.2, 1.0)

# Pick: from a bin at the dominant side to the fixture.
BIN_DEPTH_M = (0.12, 0.28)
BIN_SIDE_M = (0.3, 0.42)
BIN_LIFT_M = 0.1
"""The bin's rim above the bench top, metres."""
BIN_PRECISION_M = 0.06
BIN_DIP_M = (0.04, 0.08)
"""How far the wrist goes down into the bin, metres."""
BIN_DIP_S = 0.35
GRASP_S = (0.2, 0.5)
BIN_RAISE_M = 0.05
"""Height above the rim the part is lifted to, metres."""
BIN_RAISE_S = 0.4
FIXTURE_SCATTER_M = 0.02
"""Standard deviation of where the part meets the fixture, metres."""
FIXTURE_PRECISION_M = 0.01
RELEASE_S = (0.3, 0.7)
PICK_RETURN_M = 0.35
PICK_PAUSE_S = (0.2, 0.8)

# Place: from the fixture into a tray slot.
TRAY_SLOT_Y_M = (-0.38, -0.29, -0.2, 0.2, 0.29, 0.38)
"""Sideways positions of the tray slots, metres (scaled)."""
TRAY_SLOT_DEPTH_M = (0.14, 0.21, 0.28)
"""Tray slot rows behind the front edge, metres (scaled)."""
TRAY_SLOT_LIFT_M = 0.04
PLACE_GRASP_S = (0.2, 0.4)
PLACE_RAISE_M = 0.08
PLACE_RAISE_S = 0.35
SLOT_APPROACH_M = 0.05
"""Height above the slot the part arrives at before it is lowered, metres."""
SLOT_PRECISION_M = 0.01
SLOT_LOWER_S = 0.4
PLACE_RELEASE_S = (0.2, 0.4)
PLACE_RETURN_M = 0.35
PLACE_PAUSE_S = (0.2, 0.8)

# Align and screw: the other hand steadies the workpiece beside the fixture.
STEADY_PRECISION_M = 0.03
BOTH_RETURN_M = 0.3
BOTH_PAUSE_S = (0.3, 1.0)
ALIGN_STEADY_Y_M = 0.12
"""The steadying hand's offset from the fixture to its own side, metres."""
ALIGN_OFFSET_M = (0.02, 0.05, 0.05)
"""Where the part is aligned: ahead, to the working hand's side and above the fixture, metres."""
ALIGN_PRECISION_M = 0.01
ALIGN_CORRECTIONS = (3, 6)
"""Corrective sub-movements, a count in [low, high)."""
ALIGN_CORRECTION_M = 0.02
"""Size of the first corrective sub-movement, metres (later ones shrink)."""
ALIGN_HOLD_S = (0.2, 0.5)
SCREW_STEADY_Y_M = 0.1
SCREWS = (1, 3)
"""Screws driven per task, a count in [low, high)."""
SCREW_X_M = (-0.04, 0.06)
SCREW_Y_M = (0.02, 0.08)
SCREW_LIFT_M = 0.07
SCREW_PRECISION_M = 0.005
SCREW_SWIVEL_RAD = 0.2
"""Elbow swivel while driving a screw, radians."""
SCREW_TURNING_S = (1.5, 3.5)
SCREW_CIRCLE_M = (0.006, 0.006, 0.003)
"""Amplitudes of the wrist's small circles while a screwdriver turns (x, y, z), metres."""
SCREW_TURN_HZ = (1.5, 2.5)
"""Rate of the wrist circles for an average-speed person, Hz."""
SCREW_ROLL_RAD = 0.12
"""Swivel amplitude of the forearm roll, radians."""
SCREW_HOLD_S = (0.1, 0.3)

# Handover: give a part to the robot at its side, or take one from it.
HANDOVER_PART_Y_M = (-0.2, 0.2)
HANDOVER_PART_DEPTH_M = (0.04, 0.3)
HANDOVER_GIVE_P = 0.6
PART_PRECISION_M = 0.03
HANDOVER_PRECISION_M = 0.05
HANDOVER_GRASP_S = (0.2, 0.4)
ROBOT_TAKES_S = (0.5, 1.2)
ROBOT_GIVES_S = (0.6, 1.4)
HANDOVER_RETURN_M = 0.4
HANDOVER_PAUSE_S = (0.3, 1.0)

# The body following the hands.
HIP_BACK_M = 0.06
"""The pelvis shifts back by this times sin(torso lean), metres."""
HIP_SHIFT_PER_M = 0.08
"""Sideways pelvis shift per metre of the hands' weighted sideways position."""
HIP_SHIFT_MAX_M = 0.04
PELVIS_ROLL_RAD_PER_M = -0.5
"""Pelvis roll per metre of sideways pelvis shift, radians per metre."""
SWAY_M = 0.005
"""Postural sway while working, metres (standard deviation)."""


@dataclass(frozen=True)
class Bench:
    """A workbench in front of the subject (local frame): front edge, top height, robot side."""

    edge_x: float
    top_z: float
    robot_side: int
    scale: float  # reach scale: subject height / 1.75 m (a small person gets a bench laid out closer)

    @classmethod
    def sample(cls, body: Body, rng: np.random.Generator) -> Bench:
        """A bench laid out for ``body``."""
        k = body.height / REFERENCE_HEIGHT_M
        return cls(edge_x=float(k * rng.uniform(*EDGE_X_M)), top_z=float(body.height * rng.uniform(*TOP_Z_PER_HEIGHT)),
                   robot_side=int(rng.integers(2)), scale=k)

    def point(self, rng: np.random.Generator, y: tuple[float, float] = TARGET_Y_M,
              depth: tuple[float, float] = TARGET_DEPTH_M, lift: tuple[float, float] = TARGET_LIFT_M) -> np.ndarray:
        """A random wrist target (3,) above the bench top; ``y`` and ``depth`` in metres for a 1.75 m person."""
        k = self.scale
        return np.array([self.edge_x + k * rng.uniform(*depth), k * rng.uniform(*y), self.top_z + rng.uniform(*lift)])

    @property
    def fixture(self) -> np.ndarray:
        """Where parts are assembled (3,): centre of the bench, close to the body."""
        return np.array([self.edge_x + FIXTURE_DEPTH_M * self.scale, 0.0, self.top_z + FIXTURE_LIFT_M])

    def handover(self, rng: np.random.Generator) -> np.ndarray:
        """A random point (3,) out to the robot's side where a part changes hands."""
        s = side_sign(self.robot_side)
        k = self.scale
        return np.array([self.edge_x + k * rng.uniform(*HANDOVER_DEPTH_M), s * k * rng.uniform(*HANDOVER_SIDE_M),
                         self.top_z + rng.uniform(*HANDOVER_LIFT_M)])


def _hand_for(body: Body, y: float) -> int:
    """The dominant hand unless the target (at ``y`` metres) is well on the other side."""
    dom = dominant(body)
    return dom if side_sign(dom) * y > -CROSS_BODY_M else 1 - dom


def _reach(p: HandPlan, target: np.ndarray, rng: np.random.Generator, precision: float = REACH_PRECISION_M,
           swivel: float = 0.0) -> None:
    """A Fitts'-law reach of the wrist to ``target`` (3,) m, of size ``precision`` m, elbow swivel rad."""
    dist = float(np.linalg.norm(target - p.current[:3])) if p.current[3] > HAND_ACTIVE else REST_REACH_M
    p.move(target, fitts_duration(dist, p.body, precision, rng), swivel=swivel)


def _return_to_rest(p: HandPlan, body: Body, rng: np.random.Generator, distance_m: float,
                    pause_s: tuple[float, float]) -> None:
    """The arm back to rest from ``distance_m`` away, then a pause."""
    p.rest(fitts_duration(distance_m, body, REST_PRECISION_M, rng))
    p.hold(rng.uniform(*pause_s))


def _task_reach(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan]) -> None:
    """Touch a point on the bench (sometimes a second one near it) and come back."""
    tgt = bench.point(rng)
    p = plans[_hand_for(body, tgt[1])]
    _reach(p, tgt, rng)
    p.hold(rng.uniform(*REACH_HOLD_S))
    if rng.random() < REACH_SECOND_POINT_P:  # touch a second point before returning
        tgt2 = bench.point(rng, y=(tgt[1] - REACH_SECOND_POINT_Y_M, tgt[1] + REACH_SECOND_POINT_Y_M))
        _reach(p, tgt2, rng)
        p.hold(rng.uniform(*REACH_SECOND_HOLD_S))
    _return_to_rest(p, body, rng, REACH_RETURN_M, REACH_PAUSE_S)


def _task_pick(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan]) -> None:
    """Pick a part from a bin at the side and bring it to the fixture."""
    dom = dominant(body)
    s = side_sign(dom)
    k = bench.scale
    bin_pt = np.array([bench.edge_x + k * rng.uniform(*BIN_DEPTH_M), s * k * rng.uniform(*BIN_SIDE_M),
                       bench.top_z + BIN_LIFT_M])
    p = plans[dom]
    _reach(p, bin_pt, rng, BIN_PRECISION_M)
    p.move(bin_pt - [0, 0, rng.uniform(*BIN_DIP_M)], BIN_DIP_S / body.speed)  # down into the bin
    p.hold(rng.uniform(*GRASP_S))  # grasp
    p.move(bin_pt + [0, 0, BIN_RAISE_M], BIN_RAISE_S / body.speed)
    _reach(p, bench.fixture + rng.normal(0, FIXTURE_SCATTER_M, 3), rng, FIXTURE_PRECISION_M)
    p.hold(rng.uniform(*RELEASE_S))  # release
    _return_to_rest(p, body, rng, PICK_RETURN_M, PICK_PAUSE_S)


def _task_place(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan]) -> None:
    """Take a finished part from the fixture and place it precisely into a tray slot."""
    k = bench.scale
    slot_y = k * rng.choice(TRAY_SLOT_Y_M)
    slot = np.array([bench.edge_x + k * rng.choice(TRAY_SLOT_DEPTH_M), slot_y, bench.top_z + TRAY_SLOT_LIFT_M])
    p = plans[_hand_for(body, slot_y)]
    _reach(p, bench.fixture, rng, REACH_PRECISION_M)
    p.hold(rng.uniform(*PLACE_GRASP_S))
    p.move(bench.fixture + [0, 0, PLACE_RAISE_M], PLACE_RAISE_S / body.speed)
    _reach(p, slot + [0, 0, SLOT_APPROACH_M], rng, SLOT_PRECISION_M)
    p.move(slot, SLOT_LOWER_S / body.speed)  # lower into the slot
    p.hold(rng.uniform(*PLACE_RELEASE_S))
    _return_to_rest(p, body, rng, PLACE_RETURN_M, PLACE_PAUSE_S)


def _steady_workpiece(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan],
                      offset_y_m: float) -> tuple[int, float]:
    """The non-dominant hand holds the workpiece ``offset_y_m`` beside the fixture; ``(dominant, its side)``."""
    dom = dominant(body)
    s = side_sign(dom)
    _reach(plans[1 - dom], bench.fixture + [0, -s * offset_y_m, 0.0], rng, STEADY_PRECISION_M)
    sync(plans)
    return dom, s


def _both_hands_rest(body: Body, rng: np.random.Generator, plans: dict[int, HandPlan], dom: int) -> None:
    """Both arms back to rest together, then a pause."""
    sync(plans)
    for h in plans.values():
        h.rest(fitts_duration(BOTH_RETURN_M, body, REST_PRECISION_M, rng))
    sync(plans)
    plans[dom].hold(rng.uniform(*BOTH_PAUSE_S))
    sync(plans)


def _task_align(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan]) -> None:
    """Steady the workpiece with one hand, align a part on it with the other (corrective sub-movements)."""
    dom, s = _steady_workpiece(body, rng, bench, plans, ALIGN_STEADY_Y_M)
    p = plans[dom]
    dx, dy, dz = ALIGN_OFFSET_M
    _reach(p, bench.fixture + [dx, s * dy, dz], rng, ALIGN_PRECISION_M)
    p.corrections(rng, int(rng.integers(*ALIGN_CORRECTIONS)), ALIGN_CORRECTION_M)
    p.hold(rng.uniform(*ALIGN_HOLD_S))
    _both_hands_rest(body, rng, plans, dom)


def _task_screw(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan]) -> None:
    """Hold the part with one hand; drive one or two screws with the other (wrist circles, forearm roll)."""
    dom, s = _steady_workpiece(body, rng, bench, plans, SCREW_STEADY_Y_M)
    p = plans[dom]
    for _ in range(int(rng.integers(*SCREWS))):
        screw = bench.fixture + [rng.uniform(*SCREW_X_M), s * rng.uniform(*SCREW_Y_M), SCREW_LIFT_M]
        _reach(p, screw, rng, SCREW_PRECISION_M, swivel=SCREW_SWIVEL_RAD)
        # Turning a screwdriver is forearm roll: with joint centres only, the wrist makes millimetre
        # circles and the elbow swivels a little.
        p.wiggle(rng.uniform(*SCREW_TURNING_S), np.array(SCREW_CIRCLE_M), rng.uniform(*SCREW_TURN_HZ) * body.speed,
                 SCREW_ROLL_RAD)
        p.hold(rng.uniform(*SCREW_HOLD_S))
    _both_hands_rest(body, rng, plans, dom)


def _task_handover(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan]) -> None:
    """Hand a part to the robot at its side point, or take one from it and put it on the bench."""
    p = plans[bench.robot_side]
    hand_pt = bench.handover(rng)
    part = bench.point(rng, y=HANDOVER_PART_Y_M, depth=HANDOVER_PART_DEPTH_M)
    if rng.random() < HANDOVER_GIVE_P:  # give
        _reach(p, part, rng, PART_PRECISION_M)
        p.hold(rng.uniform(*HANDOVER_GRASP_S))
        _reach(p, hand_pt, rng, HANDOVER_PRECISION_M)
        p.hold(rng.uniform(*ROBOT_TAKES_S))  # the robot takes it
    else:  # receive
        _reach(p, hand_pt, rng, HANDOVER_PRECISION_M)
        p.hold(rng.uniform(*ROBOT_GIVES_S))
        _reach(p, part, rng, PART_PRECISION_M)
        p.hold(rng.uniform(*HANDOVER_GRASP_S))
    _return_to_rest(p, body, rng, HANDOVER_RETURN_M, HANDOVER_PAUSE_S)


BenchTask = Callable[[Body, np.random.Generator, Bench, dict[int, HandPlan]], None]
"""``(body, rng, bench, plans)``: append one task's wrist movements to the hands' plans."""


def bench_generator(task: BenchTask) -> Generator:
    """The action generator that repeats ``task`` at a sampled bench for the length of the clip."""

    def generate(body: Body, rng: np.random.Generator, duration_s: float, extent: float) -> Controls:
        n, t = frames(duration_s)
        c = Controls.standing(body, n)
        bench = Bench.sample(body, rng)
        plans = {RIGHT: HandPlan(body), LEFT: HandPlan(body)}
        for p in plans.values():
            p.hold(rng.uniform(*START_PAUSE_S))
        while min(p.t for p in plans.values()) < duration_s:
            task(body, rng, bench, plans)
            sync(plans)
        apply_hands(c, t, plans)
        gaze_from_hands(c, t, plans, bench.fixture)
        torso_for_reach(body, c)
        # Hip strategy: the pelvis shifts back as the torso leans, and toward the reaching side.
        lat = sum(c.hand_w[h] * c.hands[h, :, 1] for h in (RIGHT, LEFT))
        shift = np.clip(HIP_SHIFT_PER_M * lat, -HIP_SHIFT_MAX_M, HIP_SHIFT_MAX_M)
        c.root_xy[:, 0] -= HIP_BACK_M * np.sin(c.lean)
        c.root_xy[:, 1] += shift
        c.pelvis_roll += PELVIS_ROLL_RAD_PER_M * shift
        breathe_and_sway(c, rng, SWAY_M)
        return c

    return generate


BENCH_TASKS: dict[str, BenchTask] = {
    "Reach": _task_reach,
    "Pick": _task_pick,
    "Place": _task_place,
    "Align": _task_align,
    "Screw": _task_screw,
    "Handover": _task_handover,
}
"""The bench tasks by action name."""
