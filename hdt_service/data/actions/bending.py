"""Bending to pick objects from the floor (a stoop-squat mix), lifting them to carry height and back.

Metres, seconds, radians; the local frame of :mod:`hdt_service.data.actions`.
"""

from __future__ import annotations

import numpy as np

from hdt_service.data.actions.common import breathe_and_sway, dominant, frames, gaze_from_hands, side_sign, sync
from hdt_service.data.body import LEFT, RIGHT, Body, Controls
from hdt_service.data.motion import HandPlan, apply_hands, keyframes, torso_for_reach

FIRST_PICK_S = (0.5, 1.5)
SQUAT_SHARE = (0.1, 0.8)
"""How much of a pick is squatting (bent knees) rather than stooping (bent back), 0 to 1."""
OBJECT_X_M = (0.35, 0.55)
OBJECT_Y_M = (-0.25, 0.25)
OBJECT_Z_M = (0.06, 0.15)
"""Where the object on the floor is grasped, metres."""
TWO_HANDED_P = 0.35
GRASP_HALF_WIDTH_M = 0.12
"""A two-handed grasp holds the object this far either side of its centre, metres."""
BEND_DOWN_S = (1.1, 1.7)
"""Time to reach down for an average-speed person, seconds."""
GRASP_S = (0.3, 0.7)
BEND_UP_S = (1.1, 1.6)
CARRY_X_M = 0.28
CARRY_HEIGHT = 0.55
"""Carry height as a fraction of body height."""
CARRY_HALF_WIDTH_M = 0.1
CARRY_S = (0.6, 1.5)
REST_S = 0.6
"""Time to lower the arms after carrying, for an average-speed person, seconds."""
BETWEEN_PICKS_S = (0.5, 1.5)
SQUAT_DEPTH = 0.35
"""The pelvis drops by this fraction of the leg length in a full squat."""
SQUAT_HIPS_BACK_M = 0.12
"""The pelvis moves back by this in a full squat, metres."""
STOOP_HIPS_BACK_M = 0.1
"""Stooping pushes the hips back by this times sin(lean), metres."""
GAZE_TARGET_M = (1.5, 0.0, 0.0)
"""Where the eyes rest when no hand leads them: on the floor ahead, metres."""
SWAY_M = 0.004
"""Postural sway, metres (standard deviation)."""


def bend(body: Body, rng: np.random.Generator, duration_s: float, extent: float) -> Controls:
    """Bending to pick objects from the floor (stoop or squat mix), carrying them up and putting them back."""
    n, t = frames(duration_s)
    c = Controls.standing(body, n)
    plans = {RIGHT: HandPlan(body), LEFT: HandPlan(body)}
    squat_keys = [(0.0, 0.0)]
    dom = dominant(body)
    tc = rng.uniform(*FIRST_PICK_S)
    for p in plans.values():
        p.hold(tc)
    while tc < duration_s:
        q = rng.uniform(*SQUAT_SHARE)
        obj = np.array([rng.uniform(*OBJECT_X_M), rng.uniform(*OBJECT_Y_M), rng.uniform(*OBJECT_Z_M)])
        both = rng.random() < TWO_HANDED_P
        hands = [RIGHT, LEFT] if both else [dom]
        down = rng.uniform(*BEND_DOWN_S) / body.speed
        for h in hands:
            off = np.array([0, side_sign(h) * GRASP_HALF_WIDTH_M if both else 0.0, 0])
            plans[h].move(obj + off, down)
            plans[h].hold(rng.uniform(*GRASP_S))
        sync(plans)
        squat_keys += [(tc, 0.0), (tc + down, q)]
        t_up = plans[dom].t
        up = rng.uniform(*BEND_UP_S) / body.speed
        carry = np.array([CARRY_X_M, 0.0, CARRY_HEIGHT * body.height])
        for h in hands:
            off = np.array([0, side_sign(h) * CARRY_HALF_WIDTH_M if both else 0.0, 0])
            plans[h].move(carry + off, up)
            plans[h].hold(rng.uniform(*CARRY_S))
            plans[h].rest(REST_S / body.speed)
        sync(plans)
        squat_keys += [(t_up, q), (t_up + up, 0.0)]
        for p in plans.values():
            p.hold(rng.uniform(*BETWEEN_PICKS_S))
        sync(plans)
        tc = plans[dom].t
    apply_hands(c, t, plans)
    sk = np.array(squat_keys)
    q = keyframes(t, sk[:, 0], sk[:, 1:])[:, 0]
    c.pelvis_z = body.stand_pelvis_z - q * SQUAT_DEPTH * body.leg
    c.root_xy[:, 0] = -SQUAT_HIPS_BACK_M * q
    torso_for_reach(body, c)
    c.root_xy[:, 0] -= STOOP_HIPS_BACK_M * np.sin(c.lean) * (1 - q)  # stooping pushes the hips back
    gaze_from_hands(c, t, plans, np.array(GAZE_TARGET_M))
    breathe_and_sway(c, rng, SWAY_M)
    return c
