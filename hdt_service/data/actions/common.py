"""What every action generator shares: the clip's frames, sway and breathing, bimanual timing, gaze, handedness.

Frames are the local frame of :mod:`hdt_service.data.actions` (metres, z-up,
subject near the origin facing +x at the start); times are seconds.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hdt_service.data.body import LEFT, RIGHT, Body, Controls
from hdt_service.data.motion import FPS, HandPlan, smooth_noise

Generator = Callable[[Body, np.random.Generator, float, float], Controls]
"""``(body, rng, duration_s, extent) -> Controls``: one clip in the local frame (see the package docstring)."""

MIN_FRAMES = 2
"""Fewest frames of a clip, however short ``duration_s``."""
SWAY_TIMESCALE_S = 0.7
"""Correlation time of the pelvis's random postural sway, seconds."""
BREATH_RATE_HZ = (0.2, 0.33)
"""Range of the breathing rate (12 to 20 breaths a minute), Hz."""
BREATH_LEAN_RAD = np.deg2rad(0.8)
"""Thorax flexion amplitude of breathing, radians."""
GAZE_LEAD_S = 0.3
"""The eyes look where the hands will be this much later, seconds."""
GAZE_DEFAULT_WEIGHT = 0.3
"""Weight of the default gaze target against the active hands' targets (a hand on its target weighs 1)."""
GAZE_DISTANCE_M = 3.0
"""Distance of a gaze point that only gives a direction (looking ahead, around), metres."""
HAND_ACTIVE = 0.5
"""A hand whose plan weight exceeds this is off its rest pose (weight 0 = at rest, 1 = on its target)."""


def frames(duration_s: float) -> tuple[int, np.ndarray]:
    """Frame count and times ``(n,)`` seconds of a clip of ``duration_s`` at :data:`~.motion.FPS`."""
    n = max(round(duration_s * FPS), MIN_FRAMES)
    return n, np.arange(n) / FPS


def breathe_and_sway(c: Controls, rng: np.random.Generator, sway_m: float) -> None:
    """Add postural sway of the pelvis (random, slow, ``sway_m`` metres std) and breathing (thorax flexion)."""
    n = len(c.yaw)
    c.root_xy += smooth_noise(rng, n, sway_m, SWAY_TIMESCALE_S, 2)
    f = rng.uniform(*BREATH_RATE_HZ)
    c.lean += BREATH_LEAN_RAD * np.sin(2 * np.pi * f * np.arange(n) / FPS + rng.uniform(0, 2 * np.pi))


def sync(plans: dict[int, HandPlan]) -> None:
    """Let the hand that is ahead in time wait for the other (bimanual steps start together)."""
    t = max(p.t for p in plans.values())
    for p in plans.values():
        if p.t < t:
            p.hold(t - p.t)


def gaze_from_hands(c: Controls, t: np.ndarray, plans: dict[int, HandPlan], default: np.ndarray) -> None:
    """Eyes lead the hands: look at the wrist targets :data:`GAZE_LEAD_S` ahead, else at ``default`` (3,) m."""
    num = GAZE_DEFAULT_WEIGHT * np.asarray(default, dtype=float)[None, :].repeat(len(t), 0)
    den = np.full(len(t), GAZE_DEFAULT_WEIGHT)
    for p in plans.values():
        pos, w, _ = p.render(t + GAZE_LEAD_S)
        num += w[:, None] * pos
        den += w
    c.gaze = num / den[:, None]


def dominant(body: Body) -> int:
    """The subject's dominant hand (``LEFT`` or ``RIGHT``)."""
    return LEFT if body.left_handed else RIGHT


def side_sign(hand: int) -> float:
    """+1 for the left hand (the +y side of the local frame), -1 for the right."""
    return 1.0 if hand == LEFT else -1.0
