"""Sitting down on a chair behind the subject and standing up again.

Metres, seconds, radians; the local frame of :mod:`hdt_service.data.actions`.
A transition's phases are fractions of its duration: ``(start, length)``.
"""

from __future__ import annotations

import numpy as np

from hdt_service.data.actions.common import GAZE_DISTANCE_M, breathe_and_sway, frames
from hdt_service.data.body import LEFT, RIGHT, Body, Controls
from hdt_service.data.motion import bump, min_jerk

SEAT_KNEE_DEG = (80, 100)
"""Knee flexion when seated, degrees."""
SEAT_BACK_MARGIN_M = 0.03
"""The seated pelvis is this much further forward than the thigh's horizontal reach, metres."""
SEAT_SHANK_FRAC = 0.97
"""Seat height above the ankle as a fraction of the shank."""
SEAT_CUSHION_M = 0.02
"""Added seat height, metres."""
FIRST_SIT_S = (0.8, 2.0)
TRANSITION_S = (1.6, 2.4)
"""Duration of sitting down or standing up for an average-speed person, seconds."""
SIT_HIPS_BACK = (0.0, 0.8)
"""Sitting down: the hips travel back first ..."""
SIT_HIPS_DROP = (0.2, 0.8)
"""... then drop."""
STAND_HIPS_FORWARD = (0.25, 0.75)
"""Standing up: the trunk flexes first (momentum), then the hips come forward ..."""
STAND_HIPS_RISE = (0.2, 0.8)
"""... and rise."""
SEATED_LEAN_RAD = 0.15
"""Forward lean of the seated torso, radians."""
TRANSITION_LEAN_RAD = (0.55, 0.8)
"""Peak extra forward lean during a transition, radians."""
SIT_LEAN_SPAN = 0.9
"""Fraction of sitting down the extra lean lasts."""
STAND_LEAN_SPAN = 0.8
"""Fraction of standing up the extra lean lasts."""
SEATED_S = (1.5, 3.5)
STANDING_S = (1.0, 2.5)
HAND_ON_THIGH = 0.6
"""Where a seated hand rests along the thigh from the hip, fraction of the thigh."""
HAND_OUT_M = 0.03
"""The hand rests this far outside the hip joint, metres."""
HAND_UP_M = 0.1
"""The hand rests this far above the pelvis, metres."""
HAND_ON_THIGH_WEIGHT = 0.9
"""How firmly the seated hand keeps to the thigh (plan weight)."""
GAZE_PELVIS_GAIN = 0.6
GAZE_HEIGHT_FRAC = 0.5
"""The gaze point's height is GAZE_PELVIS_GAIN * pelvis height + GAZE_HEIGHT_FRAC * body height."""
SWAY_M = 0.003
"""Postural sway, metres (standard deviation)."""


def _phase(tau: np.ndarray, phase: tuple[float, float]) -> np.ndarray:
    """Minimum-jerk 0 -> 1 over ``phase = (start, length)`` of a transition at progress ``tau``."""
    start, length = phase
    return min_jerk((tau - start) / length)


def sit(body: Body, rng: np.random.Generator, duration_s: float, extent: float) -> Controls:
    """Sitting down on a chair behind the subject and standing up again, hands to the thighs while seated."""
    n, t = frames(duration_s)
    c = Controls.standing(body, n)
    knee = np.deg2rad(rng.uniform(*SEAT_KNEE_DEG))
    seat_x = -body.thigh * np.sin(knee) + SEAT_BACK_MARGIN_M
    seat_z = body.ankle_h + body.shank * SEAT_SHANK_FRAC + SEAT_CUSHION_M
    x = np.zeros(n)
    z = np.full(n, body.stand_pelvis_z)
    lean = np.zeros(n)
    seated = np.zeros(n)
    tc = rng.uniform(*FIRST_SIT_S)
    while tc < duration_s:
        for down in (True, False):
            dur = rng.uniform(*TRANSITION_S) / body.speed
            tau = (t - tc) / dur
            m = tau >= 0
            sx, sz = (_phase(tau, SIT_HIPS_BACK), _phase(tau, SIT_HIPS_DROP)) if down else \
                (_phase(tau, STAND_HIPS_FORWARD), _phase(tau, STAND_HIPS_RISE))
            a, b = (0.0, 1.0) if down else (1.0, 0.0)
            x[m] = seat_x * (a + (b - a) * sx[m])
            z[m] = body.stand_pelvis_z + (seat_z - body.stand_pelvis_z) * (a + (b - a) * sz[m])
            peak = rng.uniform(*TRANSITION_LEAN_RAD)
            lean[m] = SEATED_LEAN_RAD * (a + (b - a) * min_jerk(tau[m])) + \
                peak * bump(tau[m] / (SIT_LEAN_SPAN if down else STAND_LEAN_SPAN))
            seated[m] = a + (b - a) * min_jerk(tau[m])
            tc += dur + (rng.uniform(*SEATED_S) if down else rng.uniform(*STANDING_S))
            if tc >= duration_s:
                break
    c.root_xy[:, 0] = x
    c.pelvis_z = z
    c.lean = lean
    for h, s in ((RIGHT, -1.0), (LEFT, 1.0)):  # hands onto the thighs
        thigh_pt = np.column_stack([x + HAND_ON_THIGH * body.thigh, np.full(n, s * (body.hip_half + HAND_OUT_M)),
                                    z + HAND_UP_M])
        c.hands[h] = thigh_pt
        c.hand_w[h] = HAND_ON_THIGH_WEIGHT * seated
    c.gaze = np.column_stack([np.full(n, GAZE_DISTANCE_M), np.zeros(n),
                              GAZE_PELVIS_GAIN * z + GAZE_HEIGHT_FRAC * body.height])
    breathe_and_sway(c, rng, SWAY_M)
    return c
