"""Locomotion: walking round a loop (a full gait cycle) and turning on the spot (stepping round).

Metres, seconds, radians; the local frame of :mod:`hdt_service.data.actions`.
Gait timing is in steps (a cycle is two steps): phase k is the lift-off of
step k.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from hdt_service.data.actions.common import GAZE_DISTANCE_M, breathe_and_sway, frames
from hdt_service.data.body import LEFT, RIGHT, Body, Controls
from hdt_service.data.motion import FPS, Step, footprint, keyframes, smooth_noise, step_feet

# Walking.
LOOP_HALF_LENGTH_M = (1.0, 1.5)
"""Semi-axis of the elliptical walking loop along x, metres (times ``extent``)."""
LOOP_HALF_WIDTH_M = (0.6, 1.0)
"""Semi-axis of the loop along y, metres (times ``extent``)."""
LOOP_SAMPLES = 2000
"""Points the loop is sampled at for its arc length."""
GAIT_PAD_S = 3.0
"""Walking simulated before and after the clip, so the feet are mid-gait at its edges, seconds."""
WALK_SPEED_M_S = (0.95, 1.25)
"""Walking speed of an average-speed person, m/s (times sqrt(body.speed))."""
WALK_SPEED_JITTER = 0.06
"""Relative standard deviation of the speed along the walk."""
WALK_SPEED_JITTER_TIMESCALE_S = 1.5
STEP_LENGTH_PER_HEIGHT = 0.34
"""Step length at :data:`REFERENCE_WALK_SPEED_M_S` as a fraction of height (it grows with sqrt(speed))."""
REFERENCE_WALK_SPEED_M_S = 1.3
START_PHASE_STEPS = 2
"""The gait starts at a random phase in [0, this) steps (one cycle)."""
EXTRA_STEPS = 2
"""Steps planned beyond each end of the simulated stretch."""
HEEL_RISE_LEAD_STEPS = 0.5
"""The heel starts rising this long before lift-off, steps."""
SWING_STEPS = 0.8
"""A foot swings for this long (40 % of the cycle), steps."""
FOOT_PLACE_STEPS = 1.3
"""A foot lands where the pelvis will be this long after its lift-off (half a step after landing), steps."""
WALK_STANCE = 0.7
"""Stance width of walking, as a fraction of standing's."""
STEP_LIFT_M = 0.04
"""Least foot clearance of a walking step, metres."""
STEP_LIFT_SPREAD_M = 0.02
"""A step's clearance is up to this much more (uniform), metres."""
HEEL_RISE_M = 0.09
"""Ankle rise before lift-off (heel-off), metres."""
WALK_PELVIS_RAISE_M = 0.01
"""The pelvis is set this much above standing height; the legs' reach lowers it at double support (vault)."""
ARM_SWING_SMOOTHING_S = 0.12
"""Arms swing as pendulums: the foot's lead is smoothed over this long, seconds."""
ARM_SWING_GAIN = 0.35
"""Arm swing per metre of the opposite foot's lead over the pelvis."""
PELVIS_YAW_RAD_PER_M = 0.25
"""Pelvis yaw per metre of right-foot lead over the left, radians per metre."""
THORAX_COUNTER_ROTATION = -0.5
"""Thorax twist as a fraction of the pelvis yaw (it counter-rotates)."""
LATERAL_SWAY_M = 0.02
"""Side-to-side sway of the pelvis over each step, metres."""
WALK_LEAN_DEG = (3.0, 8.0)
"""Forward lean of the torso while walking, degrees."""
WALK_GAZE_HEIGHT = 0.8
"""Height of the gaze point ahead, as a fraction of body height."""

# Turning.
TURN_RAD_PER_STEP = 0.7
"""A turn takes one step per this many radians, plus one."""
TURN_STEPS = (2, 5)
"""Fewest and most steps of one turn."""
TURN_STEP_SPACING = 0.6
"""A turning step starts this fraction of a step's duration after the previous one."""
TURN_STEP_LIFT_M = 0.035
FIRST_TURN_S = (0.5, 1.5)
TURN_ANGLE_RAD = (np.deg2rad(60), np.pi)
"""Size of a turn, radians (either direction)."""
TURN_BASE_S = 0.9
TURN_S_PER_RAD = 0.5
"""A turn lasts TURN_BASE_S + TURN_S_PER_RAD * |angle| seconds for an average-speed person."""
TURN_DRIFT_M = 0.12
"""Standard deviation of the pelvis's drift over a turn, metres (times ``extent``)."""
TURN_DRIFT_MAX_M = 0.3
"""The pelvis stays within this of the start, per axis, metres (times ``extent``)."""
TURN_PAUSE_S = (0.8, 2.5)
HEAD_LEAD_S = 0.35
"""Head and gaze lead the pelvis into a turn by this long, seconds."""
TURN_GAZE_HEIGHT = 0.85
"""Height of the gaze point, as a fraction of body height."""
TWIST_LEAD_GAIN = 0.5
"""Thorax twist as a fraction of the head's lead over the pelvis yaw."""
TWIST_MAX_RAD = 0.4
TURN_SWAY_M = 0.004
"""Postural sway while turning, metres (standard deviation)."""


def _ellipse_path(rng: np.random.Generator, extent: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed walking loop: dense points ``(M, 2)`` metres and their cumulative arc length ``(M,)`` metres."""
    a, b = extent * rng.uniform(*LOOP_HALF_LENGTH_M), extent * rng.uniform(*LOOP_HALF_WIDTH_M)
    direction = rng.choice([-1.0, 1.0])
    u = np.linspace(0, 2 * np.pi, LOOP_SAMPLES)
    pts = np.column_stack([a * np.cos(direction * u), b * np.sin(direction * u)])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    return pts, arc


def walk(body: Body, rng: np.random.Generator, duration_s: float, extent: float) -> Controls:
    """Continuous walking around a loop with a gait cycle: planted feet, swing, pelvis vault, arm swing."""
    pad = GAIT_PAD_S
    n_all, t_all = frames(duration_s + 2 * pad)
    v = np.sqrt(body.speed) * rng.uniform(*WALK_SPEED_M_S) * (
        1.0 + smooth_noise(rng, n_all, WALK_SPEED_JITTER, WALK_SPEED_JITTER_TIMESCALE_S)[:, 0])
    pts, arc = _ellipse_path(rng, extent)
    s = (np.cumsum(v) / FPS + rng.uniform(0, arc[-1])) % arc[-1]
    root = np.column_stack([np.interp(s, arc, pts[:, 0]), np.interp(s, arc, pts[:, 1])])
    vel = np.gradient(root, 1 / FPS, axis=0)
    yaw = np.unwrap(np.arctan2(vel[:, 1], vel[:, 0]))
    step_len = STEP_LENGTH_PER_HEIGHT * body.height * (v / REFERENCE_WALK_SPEED_M_S) ** 0.5
    phase = np.cumsum(v / step_len) / FPS + rng.uniform(0, START_PHASE_STEPS)  # in steps
    c = Controls.standing(body, n_all)
    c.root_xy, c.yaw = root, yaw
    steps = []
    for k in range(int(np.floor(phase[0])) - EXTRA_STEPS, int(np.ceil(phase[-1])) + EXTRA_STEPS):
        side = k % 2
        t_heel, t0, t1, t_mid = np.interp([k - HEEL_RISE_LEAD_STEPS, k, k + SWING_STEPS, k + FOOT_PLACE_STEPS],
                                          phase, t_all, left=-1.0, right=1e9)
        if t_heel < 0 or t1 >= t_all[-1]:
            continue
        i = min(round(t_mid * FPS), n_all - 1)
        steps.append(Step(side, float(t0), float(t1), footprint(body, root[i], float(yaw[i]), side, WALK_STANCE),
                          lift=STEP_LIFT_M + STEP_LIFT_SPREAD_M * rng.random(), heel_rise=HEEL_RISE_M,
                          heel_time=float(t0 - t_heel)))
    first = {st.side: st for st in reversed(steps)}
    init = np.stack([footprint(body, root[int(first[h].t0 * FPS)], float(yaw[int(first[h].t0 * FPS)]), h,
                               WALK_STANCE) for h in (RIGHT, LEFT)])
    # Before its first step each foot stands where the body was a stride earlier.
    for h in (RIGHT, LEFT):
        back = np.array([np.cos(yaw[0]), np.sin(yaw[0]), 0.0]) * float(step_len[0])
        init[h] -= back
    c.feet = step_feet(t_all, init, steps)
    c.pelvis_z[:] = body.stand_pelvis_z + WALK_PELVIS_RAISE_M
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], 1)
    rel = np.einsum("stk,tk->st", c.feet[..., :2] - root[None], fwd)  # foot ahead of pelvis, (2, T)
    # Arms swing with the opposite leg, as a pendulum: smoothed, not following the fast foot swing.
    arm = gaussian_filter1d(rel, ARM_SWING_SMOOTHING_S * FPS, axis=1)
    c.swing[RIGHT], c.swing[LEFT] = ARM_SWING_GAIN * arm[LEFT], ARM_SWING_GAIN * arm[RIGHT]
    c.pelvis_yaw = PELVIS_YAW_RAD_PER_M * (rel[RIGHT] - rel[LEFT])  # right leg forward -> pelvis turns left
    c.twist = THORAX_COUNTER_ROTATION * c.pelvis_yaw
    c.root_xy += LATERAL_SWAY_M * np.cos(np.pi * phase)[:, None] * np.stack([-np.sin(yaw), np.cos(yaw)], 1)
    c.lean += np.deg2rad(rng.uniform(*WALK_LEAN_DEG))
    ahead = root + GAZE_DISTANCE_M * fwd
    c.gaze = np.column_stack([ahead, np.full(n_all, WALK_GAZE_HEIGHT * body.height)])
    keep = slice(int(pad * FPS), int(pad * FPS) + round(duration_s * FPS))
    return _crop(c, keep)


def _crop(c: Controls, keep: slice) -> Controls:
    """The frames ``keep`` of every control signal."""
    out = {}
    for name, arr in vars(c).items():
        out[name] = arr[:, keep] if name in ("feet", "hands", "hand_w", "swing", "swivel") else arr[keep]
    return Controls(**out)


def _turn_steps(body: Body, t0: float, t1: float, root: np.ndarray, yaw: np.ndarray, angle: float) -> list[Step]:
    """Steps spread over a turn by ``angle`` rad, led by the foot on the turning side; each lands under the new
    heading."""
    n_steps = int(np.clip(round(abs(angle) / TURN_RAD_PER_STEP) + 1, *TURN_STEPS))
    lead = LEFT if angle > 0 else RIGHT
    dur = (t1 - t0) / (TURN_STEP_SPACING * n_steps + (1 - TURN_STEP_SPACING))
    steps = []
    for k in range(n_steps):
        a = t0 + TURN_STEP_SPACING * k * dur
        b = a + dur
        i = min(int(b * FPS), len(yaw) - 1)
        side = lead if k % 2 == 0 else 1 - lead
        steps.append(Step(side, a, b, footprint(body, root[i], float(yaw[i]), side), lift=TURN_STEP_LIFT_M))
    return steps


def turn(body: Body, rng: np.random.Generator, duration_s: float, extent: float) -> Controls:
    """Turning on the spot by 60-180 degrees, with stepping, head leading the turn."""
    n, t = frames(duration_s)
    c = Controls.standing(body, n)
    times, yaws, xys, turns = [0.0], [0.0], [np.zeros(2)], []
    tc = rng.uniform(*FIRST_TURN_S)
    while tc < duration_s:
        d = rng.choice([-1, 1]) * rng.uniform(*TURN_ANGLE_RAD)
        dur = (TURN_BASE_S + TURN_S_PER_RAD * abs(d)) / body.speed
        xy = np.clip(xys[-1] + rng.normal(0, TURN_DRIFT_M * extent, 2), -TURN_DRIFT_MAX_M * extent,
                     TURN_DRIFT_MAX_M * extent)
        times += [tc, tc + dur]
        yaws += [yaws[-1], yaws[-1] + d]
        xys += [xys[-1], xy]
        turns.append((tc, tc + dur, float(d)))
        tc += dur + rng.uniform(*TURN_PAUSE_S)
    kf = keyframes(t, np.array(times), np.column_stack([yaws, np.stack(xys)]))
    c.yaw, c.root_xy = kf[:, 0], kf[:, 1:]
    steps = []
    for a, b, angle in turns:
        steps += _turn_steps(body, a, b, c.root_xy, c.yaw, angle)
    init = np.stack([footprint(body, c.root_xy[0], 0.0, h) for h in (RIGHT, LEFT)])
    c.feet = step_feet(t, init, steps)
    lead_yaw = keyframes(t + HEAD_LEAD_S, np.array(times), np.array(yaws)[:, None])[:, 0]
    c.gaze = np.column_stack([c.root_xy + GAZE_DISTANCE_M * np.stack([np.cos(lead_yaw), np.sin(lead_yaw)], 1),
                              np.full(n, TURN_GAZE_HEIGHT * body.height)])
    # Head and thorax lead the pelvis into the turn.
    c.twist = np.clip(TWIST_LEAD_GAIN * (lead_yaw - c.yaw), -TWIST_MAX_RAD, TWIST_MAX_RAD)
    breathe_and_sway(c, rng, TURN_SWAY_M)
    return c
