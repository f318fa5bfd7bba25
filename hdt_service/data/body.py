"""A kinematic human: anthropometric body sampling and forward kinematics with IK.

The body is driven by :class:`Controls` (per-frame root pose, torso angles,
ankle and wrist targets, gaze point) and produces H36M-17 joint positions.
Every bone is built from a fixed per-subject length, so a body is rigid by
construction; joint limits (elbow and knee flexion, torso lean/twist/side
bend, head yaw/pitch, arm workspace) are enforced here, whatever the motion
generator asks for.

Frames: world z-up, metres. The body frame of a heading ``yaw`` has x forward,
y to the body's left, z up (yaw 0 faces world +x).

Written by hand because no maintained library generates H36M-17 skeletons
from task-level targets; the maths is two-bone analytic IK and rotation
matrices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdt_service.skeleton.layouts import H36M17
from hdt_service.skeleton.rotations import rot_x, rot_y, rot_z

# -- joint limits (radians) --------------------------------------------------
ELBOW_MAX_FLEXION = np.deg2rad(150.0)
KNEE_MAX_FLEXION = np.deg2rad(150.0)
TORSO_LEAN = (np.deg2rad(-15.0), np.deg2rad(85.0))  # + = forward flexion
TORSO_TWIST = np.deg2rad(40.0)  # |axial rotation| of thorax vs pelvis
TORSO_SIDE = np.deg2rad(25.0)  # |lateral flexion|
HEAD_YAW = np.deg2rad(70.0)
HEAD_PITCH = (np.deg2rad(-40.0), np.deg2rad(55.0))  # + = looking down
ARM_BEHIND_M = 0.20  # a wrist cannot go further than this behind its shoulder (torso frame)
ARM_ACROSS_M = 0.30  # ... nor further than this past the body midline

RIGHT, LEFT = 0, 1
"""Side index used in (2, ...) arrays of :class:`Controls`."""


@dataclass(frozen=True)
class Body:
    """Segment lengths of one subject, metres.

    Attributes:
        height: standing height (floor to top of head).
        ankle_h: ankle joint above the floor.
        shank, thigh: knee-ankle and hip-knee.
        hip_half: lateral pelvis-to-hip-joint offset.
        pelvis_spine, spine_thorax: spine segments (H36M joints 0-7-8).
        neck_fwd, neck_up: thorax -> neck/nose (joint 9) in the head frame.
        head_up: neck/nose -> head top (joint 10).
        shoulder_half, shoulder_drop: thorax -> shoulder, lateral and downward.
        upper_arm, forearm: shoulder-elbow and elbow-wrist.
        speed: movement speed factor of this person (1 = average; durations divide by it).
        left_handed: the dominant hand is the left one.
    """

    height: float
    ankle_h: float
    shank: float
    thigh: float
    hip_half: float
    pelvis_spine: float
    spine_thorax: float
    neck_fwd: float
    neck_up: float
    head_up: float
    shoulder_half: float
    shoulder_drop: float
    upper_arm: float
    forearm: float
    speed: float = 1.0
    left_handed: bool = False

    @property
    def leg(self) -> float:
        return self.thigh + self.shank

    @property
    def arm(self) -> float:
        return self.upper_arm + self.forearm

    @property
    def torso(self) -> float:
        return self.pelvis_spine + self.spine_thorax

    @property
    def stand_pelvis_z(self) -> float:
        """Pelvis height standing with nearly straight knees."""
        return self.ankle_h + 0.985 * self.leg


# Segment lengths as fractions of standing height, after Drillis & Contini's
# anthropometric table, adjusted to Human3.6M's joint placement (its "pelvis"
# is the hip-joint centre height, its thorax the base of the neck).
_PROPORTIONS = {
    "ankle_h": 0.039, "shank": 0.246, "thigh": 0.245, "hip_half": 0.074,
    "pelvis_spine": 0.130, "spine_thorax": 0.160, "neck_fwd": 0.030, "neck_up": 0.068,
    "head_up": 0.074, "shoulder_half": 0.094, "shoulder_drop": 0.012,
    "upper_arm": 0.172, "forearm": 0.146,
}


def sample_body(rng: np.random.Generator) -> Body:
    """Draw a subject: height 1.55-1.95 m (mixture of two sexes), each proportion varied by ~4 %."""
    male = rng.random() < 0.5
    height = 0.0
    while not 1.55 <= height <= 1.95:  # truncated normal: no pile-up at the bounds
        height = float(rng.normal(1.77 if male else 1.64, 0.07))
    seg = {k: height * v * float(np.exp(rng.normal(0.0, 0.04))) for k, v in _PROPORTIONS.items()}
    if male:  # broader shoulders, narrower hips relative to height
        seg["shoulder_half"] *= 1.05
        seg["hip_half"] *= 0.96
    speed = float(np.clip(rng.normal(1.0, 0.12), 0.75, 1.3))
    return Body(height=height, speed=speed, left_handed=bool(rng.random() < 0.12), **seg)


@dataclass
class Controls:
    """Per-frame drive signals of a :class:`Body`; T frames, world frame, metres/radians.

    Attributes:
        root_xy: ``(T, 2)`` pelvis position on the floor plane.
        pelvis_z: ``(T,)`` desired pelvis height; lowered where the legs cannot reach the feet.
        yaw: ``(T,)`` heading of the body (rotation about z, 0 = facing +x).
        pelvis_yaw, pelvis_roll: ``(T,)`` extra pelvis rotation (gait) relative to the heading.
        lean, twist, side: ``(T,)`` torso flexion (+ forward), axial twist (+ to the left), side bend.
        feet: ``(2, T, 3)`` ankle targets, [RIGHT, LEFT].
        hands: ``(2, T, 3)`` wrist targets.
        hand_w: ``(2, T)`` blend 0 = arm at rest by the side, 1 = wrist on ``hands``.
        swing: ``(2, T)`` forward offset of the resting wrist (arm swing), metres.
        swivel: ``(2, T)`` elbow rotation about the shoulder-wrist axis (+ = elbow raised outward).
        gaze: ``(T, 3)`` point the head looks at.
    """

    root_xy: np.ndarray
    pelvis_z: np.ndarray
    yaw: np.ndarray
    pelvis_yaw: np.ndarray
    pelvis_roll: np.ndarray
    lean: np.ndarray
    twist: np.ndarray
    side: np.ndarray
    feet: np.ndarray
    hands: np.ndarray
    hand_w: np.ndarray
    swing: np.ndarray
    swivel: np.ndarray
    gaze: np.ndarray

    @classmethod
    def standing(cls, body: Body, n: int) -> Controls:
        """Upright, facing +x at the origin, feet under the hips, arms at rest, looking ahead."""
        z = np.zeros(n)
        feet = np.zeros((2, n, 3))
        for side, sign in ((RIGHT, -1.0), (LEFT, 1.0)):
            feet[side, :, 1] = sign * (body.hip_half + 0.02)
            feet[side, :, 2] = body.ankle_h
        gaze = np.tile([3.0, 0.0, 0.9 * body.height], (n, 1))
        return cls(
            root_xy=np.zeros((n, 2)), pelvis_z=np.full(n, body.stand_pelvis_z), yaw=z.copy(),
            pelvis_yaw=z.copy(), pelvis_roll=z.copy(), lean=z.copy(), twist=z.copy(), side=z.copy(),
            feet=feet, hands=np.zeros((2, n, 3)), hand_w=np.zeros((2, n)), swing=np.zeros((2, n)),
            swivel=np.zeros((2, n)), gaze=gaze,
        )


# ---------------------------------------------------------------- rotations --


def _apply(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``(T, 3, 3) @ (T, 3) or (3,)`` -> ``(T, 3)``."""
    return np.einsum("tij,...tj->...ti", R, np.broadcast_to(v, R.shape[:-1]))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


# ----------------------------------------------------------------------- IK --


def two_bone_ik(
    root: np.ndarray, target: np.ndarray, a: float, b: float, pole: np.ndarray, max_flexion: float,
    swivel: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Analytic two-bone IK (shoulder-elbow-wrist or hip-knee-ankle).

    Args:
        root, target: ``(T, 3)`` proximal joint and wanted end position.
        a, b: proximal and distal bone lengths.
        pole: ``(T, 3)`` direction the middle joint should bend toward.
        max_flexion: joint limit of the middle joint (0 = straight).
        swivel: ``(T,)`` extra rotation of the middle joint about the root-target axis.

    Returns:
        ``(middle, end)`` positions ``(T, 3)``; the end is ``target`` moved along the
        root-target line where the limb cannot reach it (too far or too folded).
    """
    d_vec = target - root
    d = np.linalg.norm(d_vec, axis=-1)
    n = _unit(d_vec)
    d_min = np.sqrt(a * a + b * b - 2 * a * b * np.cos(np.pi - max_flexion))
    d = _soft_clip(d, d_min, 0.9995 * (a + b), 0.04 * (a + b))
    x = (a * a - b * b + d * d) / (2 * d)
    r = np.sqrt(np.maximum(a * a - x * x, 0.0))
    m = pole - np.sum(pole * n, -1, keepdims=True) * n
    # Degenerate pole (parallel to the limb): fall back to any perpendicular.
    fallback = np.cross(n, np.array([0.0, 0.0, 1.0]))
    m = np.where(np.linalg.norm(m, axis=-1, keepdims=True) < 1e-6, fallback, m)
    m = _unit(m)
    if swivel is not None:
        k = np.cross(n, m)
        m = np.cos(swivel)[:, None] * m + np.sin(swivel)[:, None] * k
    middle = root + x[:, None] * n + r[:, None] * m
    end = root + d[:, None] * n
    return middle, end


def _soft_clip(x: np.ndarray, lo: float, hi: float, margin: float) -> np.ndarray:
    """Clip to [lo, hi] with tanh knees ``margin`` wide, so a limb reaching its limit decelerates smoothly."""
    y = np.asarray(x, dtype=float).copy()
    top, bot = hi - margin, lo + margin
    m = y > top
    y[m] = top + margin * np.tanh((y[m] - top) / margin)
    m = y < bot
    y[m] = bot - margin * np.tanh((bot - y[m]) / margin)
    return y


def feasible_pelvis_z(body: Body, c: Controls, hips_xy: np.ndarray) -> np.ndarray:
    """Highest pelvis height at which both legs still reach their ankle targets: ``(T,)``.

    ``hips_xy``: ``(2, T, 2)`` hip joints on the floor plane. Combined with the wanted
    height by a smooth minimum, so the pelvis rises and falls over the stance leg
    (inverted-pendulum gait) instead of the feet sliding.
    """
    reach = 0.995 * body.leg
    horiz = np.linalg.norm(hips_xy - c.feet[..., :2], axis=-1)
    return c.feet[..., 2] + np.sqrt(np.maximum(reach**2 - horiz**2, 0.0))


def _softmin(a: np.ndarray, b: np.ndarray, temp: float = 0.01) -> np.ndarray:
    m = np.minimum(a, b)
    return m - temp * np.log(np.exp(-(a - m) / temp) + np.exp(-(b - m) / temp))


# ----------------------------------------------------------------------- FK --


def pose(body: Body, c: Controls) -> np.ndarray:
    """Forward kinematics: ``(T, 17, 3)`` H36M-17 joints, world metres."""
    n = c.yaw.shape[0]
    J = np.zeros((n, 17, 3))
    idx = H36M17.index
    heading = rot_z(c.yaw)
    R_pelvis = heading @ rot_z(c.pelvis_yaw) @ rot_x(c.pelvis_roll)
    hip_off = [_apply(R_pelvis, np.array([0.0, s * body.hip_half, 0.0])) for s in (-1.0, 1.0)]
    hips_xy = np.stack([c.root_xy + h[:, :2] for h in hip_off])
    zf = feasible_pelvis_z(body, c, hips_xy) - np.stack([h[:, 2] for h in hip_off])
    pelvis_z = _softmin(c.pelvis_z, _softmin(zf[0], zf[1]))
    pelvis = np.column_stack([c.root_xy, pelvis_z])
    J[:, idx("pelvis")] = pelvis

    # Legs: knees bend forward (and slightly outward).
    for side, name in ((RIGHT, "r"), (LEFT, "l")):
        hip = pelvis + hip_off[side]
        pole = _apply(R_pelvis, np.array([1.0, 0.15 * (1 if side == LEFT else -1), 0.0]))
        knee, ankle = two_bone_ik(hip, c.feet[side], body.thigh, body.shank, pole, KNEE_MAX_FLEXION)
        J[:, idx(f"{name}_hip")], J[:, idx(f"{name}_knee")], J[:, idx(f"{name}_ankle")] = hip, knee, ankle

    # Spine: lean, twist and side bend shared between the lower and upper segment.
    lean = np.clip(c.lean, *TORSO_LEAN)
    twist = np.clip(c.twist, -TORSO_TWIST, TORSO_TWIST)
    side_b = np.clip(c.side, -TORSO_SIDE, TORSO_SIDE)
    half = rot_z(twist / 2) @ rot_y(lean / 2) @ rot_x(side_b / 2)
    R_low = heading @ half
    R_up = R_low @ half
    spine = pelvis + _apply(R_low, np.array([0.0, 0.0, body.pelvis_spine]))
    thorax = spine + _apply(R_up, np.array([0.0, 0.0, body.spine_thorax]))
    J[:, idx("spine")], J[:, idx("thorax")] = spine, thorax

    # Head turns toward the gaze point, within neck limits (relative to the thorax).
    g = np.einsum("tji,tj->ti", R_up, c.gaze - thorax)  # gaze in the upper-torso frame
    h_yaw = np.clip(np.arctan2(g[:, 1], g[:, 0]), -HEAD_YAW, HEAD_YAW)
    h_pitch = np.clip(np.arctan2(-g[:, 2], np.hypot(g[:, 0], g[:, 1])), *HEAD_PITCH)
    R_head = R_up @ rot_z(h_yaw) @ rot_y(0.6 * h_pitch)  # the eyes do the rest of the pitch
    nose = thorax + _apply(R_head, np.array([body.neck_fwd, 0.0, body.neck_up]))
    J[:, idx("neck")] = nose
    J[:, idx("head")] = nose + _apply(R_head, np.array([-0.3 * body.neck_fwd, 0.0, body.head_up]))

    for side, name in ((RIGHT, "r"), (LEFT, "l")):
        _arm(body, c, side, name, thorax, R_up, J)
    return J


def _arm(body: Body, c: Controls, side: int, name: str, thorax: np.ndarray, R_up: np.ndarray, J: np.ndarray) -> None:
    """Shoulder, elbow and wrist of one arm into ``J``."""
    idx = H36M17.index
    s = 1.0 if side == LEFT else -1.0
    shoulder = thorax + _apply(R_up, np.array([0.0, s * body.shoulder_half, -body.shoulder_drop]))
    # Rest: wrist hanging slightly in front of the hip, moved forward by the arm swing.
    sw = c.swing[side]
    rest_local = np.stack([
        0.04 + sw, np.full_like(sw, s * 0.06), -0.96 * body.arm + 0.25 * np.abs(sw) + 0.15 * np.maximum(sw, 0.0),
    ], -1)
    rest = shoulder + np.einsum("tij,tj->ti", R_up, rest_local)
    w = np.clip(c.hand_w[side], 0.0, 1.0)[:, None]
    target = rest + w * (c.hands[side] - rest)
    # Workspace limit: not far behind the shoulder, not far across the body midline.
    local = np.einsum("tji,tj->ti", R_up, target - shoulder)
    local[:, 0] = np.maximum(local[:, 0], -ARM_BEHIND_M)
    across = s * local[:, 1]  # > 0 outward, < 0 toward the other side
    local[:, 1] = s * np.maximum(across, -(body.shoulder_half + ARM_ACROSS_M))
    target = shoulder + np.einsum("tij,tj->ti", R_up, local)
    # Elbow hint: back (and out) for a low wrist, down and out once the wrist rises toward the
    # shoulder, so the elbow never points into the torso and the hint is never parallel to the arm.
    h = np.clip((local[:, 2] / body.arm + 0.7) / 0.5, 0.0, 1.0)
    h = (h * h * (3 - 2 * h))[:, None]
    pole_local = (1 - h) * np.array([-1.0, s * 0.5, -0.3]) + h * np.array([0.1, s * 0.6, -1.0])
    pole = np.einsum("tij,tj->ti", R_up, pole_local)
    elbow, wrist = two_bone_ik(shoulder, target, body.upper_arm, body.forearm, pole, ELBOW_MAX_FLEXION,
                               swivel=s * c.swivel[side])
    J[:, idx(f"{name}_shoulder")], J[:, idx(f"{name}_elbow")], J[:, idx(f"{name}_wrist")] = shoulder, elbow, wrist


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    """``(..., 17, 3)`` -> ``(..., 16)`` lengths of H36M-17's bones (in :meth:`Layout.bones` order)."""
    b = H36M17.bones()
    parents = [p for p, _ in b]
    children = [c for _, c in b]
    return np.linalg.norm(joints[..., children, :] - joints[..., parents, :], axis=-1)
