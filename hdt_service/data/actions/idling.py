"""Idling while standing: sway, weight shifts, looking around and a few idle gestures.

Metres, seconds, radians; the local frame of :mod:`hdt_service.data.actions`.
"""

from __future__ import annotations

import numpy as np

from hdt_service.data.actions.common import (
    GAZE_DISTANCE_M,
    HAND_ACTIVE,
    breathe_and_sway,
    dominant,
    frames,
    side_sign,
    sync,
)
from hdt_service.data.body import LEFT, RIGHT, Body, Controls
from hdt_service.data.motion import HandPlan, apply_hands, keyframes, torso_for_reach

GESTURES = ("clasp", "hips", "face", "watch", "none", "none")
"""Idle gestures, drawn uniformly (so a third of the time none)."""
GESTURE_HOLD_S = (1.5, 4.0)
GESTURE_MOVE_S = (0.6, 1.0)
"""Time to move the hands into a gesture for an average-speed person, seconds."""
CLASP_X_M = 0.2
CLASP_HALF_GAP_M = 0.02
CLASP_HEIGHT = 0.5
"""Hands clasped in front of the body at this fraction of body height."""
HIPS_OUT_M = 0.1
"""Hands on the hips: this far outside the hip joints, metres ..."""
HIPS_UP_M = 0.05
"""... and this far above standing pelvis height, metres."""
VIA_X_M = 0.25
VIA_Y_M = 0.1
VIA_HEIGHT = 0.62
"""On the way to the face or the watch the hand passes in front of the body at this fraction of height."""
FACE_X_M = 0.17
FACE_HEIGHT = 0.86
"""Hand to the chin: this fraction of body height."""
WATCH_X_M = 0.28
WATCH_Y_M = 0.02
WATCH_HEIGHT = 0.68
TO_VIA = 0.6
TO_GOAL = 0.7
BACK_TO_VIA = 0.7
"""Fractions of the gesture's move time of its three legs (to the via point, to the goal, back)."""
WEIGHT_SHIFT_S = (0.6, 1.2)
WEIGHT_HOLD_S = (1.0, 4.0)
WEIGHT_SHIFT_M = (-0.05, 0.05)
"""Sideways shift of the pelvis onto one leg, metres."""
LOOK_AROUND_RAD = (-1.0, 1.0)
"""Direction of a glance from straight ahead, radians."""
PELVIS_ROLL_RAD_PER_M = -2.0
"""Pelvis roll per metre of weight shift (the hip drops on the unloaded side), radians per metre."""
LOOK_LEAD_S = 0.2
"""Glances lead the weight shifts by this long, seconds."""
GAZE_HEIGHT = (0.7, 0.95)
"""Height of the gaze point as a fraction of body height."""
TWIST_GAIN = 0.3
"""Thorax twist as a fraction of the glance direction."""
TWIST_MAX_RAD = 0.3
SWAY_M = 0.008
"""Postural sway, metres (standard deviation)."""


def _gesture(body: Body, plans: dict[int, HandPlan], g: str, hold: float, move: float) -> None:
    """Move the hands into gesture ``g`` in ``move`` s (face and watch: hold ``hold`` s and come back down)."""
    if g == "clasp":
        for h in plans:
            plans[h].move(np.array([CLASP_X_M, side_sign(h) * CLASP_HALF_GAP_M, CLASP_HEIGHT * body.height]), move)
    elif g == "hips":
        for h in plans:
            s = side_sign(h)
            plans[h].move(np.array([0.0, s * (body.hip_half + HIPS_OUT_M), body.stand_pelvis_z + HIPS_UP_M]), move)
    elif g in ("face", "watch"):
        # The hand comes up in front of the body first, then to the chin or the eyes' line:
        # a straight line from the hip would sweep the folding elbow round at high speed.
        h = dominant(body) if g == "face" else LEFT
        s = side_sign(h)
        via = np.array([VIA_X_M, s * VIA_Y_M, VIA_HEIGHT * body.height])
        goal = np.array([FACE_X_M, 0.0, FACE_HEIGHT * body.height]) if g == "face" else \
            np.array([WATCH_X_M, WATCH_Y_M, WATCH_HEIGHT * body.height])
        plans[h].move(via, TO_VIA * move)
        plans[h].move(goal, TO_GOAL * move)
        plans[h].hold(hold)
        plans[h].move(via, BACK_TO_VIA * move)  # and back down the same way


def idle(body: Body, rng: np.random.Generator, duration_s: float, extent: float) -> Controls:
    """Standing: sway, weight shifts with small foot adjustments, looking around, a few idle gestures."""
    n, t = frames(duration_s)
    c = Controls.standing(body, n)
    plans = {RIGHT: HandPlan(body), LEFT: HandPlan(body)}
    while min(p.t for p in plans.values()) < duration_s:
        g = GESTURES[int(rng.integers(len(GESTURES)))]
        hold = rng.uniform(*GESTURE_HOLD_S)
        move = rng.uniform(*GESTURE_MOVE_S) / body.speed
        _gesture(body, plans, g, hold, move)
        sync(plans)
        for p in plans.values():
            p.hold(hold)
            if p.current[3] > HAND_ACTIVE:
                p.rest(move)
        sync(plans)
    apply_hands(c, t, plans)
    # Weight shifts (pelvis over one leg for a while) and looking around.
    k_t, k_v, k_g = [0.0], [[0.0]], [[GAZE_DISTANCE_M, 0.0]]
    tc = 0.0
    while tc < duration_s:
        dur = rng.uniform(*WEIGHT_SHIFT_S)
        k_t += [tc + dur, tc + dur + rng.uniform(*WEIGHT_HOLD_S)]
        shift = rng.uniform(*WEIGHT_SHIFT_M)
        k_v += [[shift], [shift]]
        ang = rng.uniform(*LOOK_AROUND_RAD)
        g = [GAZE_DISTANCE_M * np.cos(ang), GAZE_DISTANCE_M * np.sin(ang)]
        k_g += [g, g]
        tc = k_t[-1]
    c.root_xy[:, 1] = keyframes(t, np.array(k_t), np.array(k_v))[:, 0]
    c.pelvis_roll = PELVIS_ROLL_RAD_PER_M * c.root_xy[:, 1]  # hip drops on the unloaded side
    look = keyframes(t, np.array(k_t) - LOOK_LEAD_S, np.array(k_g))
    c.gaze = np.column_stack([look, np.full(n, body.height * rng.uniform(*GAZE_HEIGHT))])
    c.twist = np.clip(TWIST_GAIN * np.arctan2(look[:, 1], look[:, 0]), -TWIST_MAX_RAD, TWIST_MAX_RAD)
    torso_for_reach(body, c)
    breathe_and_sway(c, rng, SWAY_M)
    return c
