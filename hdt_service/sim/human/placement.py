"""Where the worker stands in the cell, and moving skeletons and clips there.

Cell layout: the worker stands across the bench from the robot, at
:data:`HUMAN_STAND_XY` facing :data:`HUMAN_FACING` (-x, towards the robot at the
origin); the floor is :data:`FLOOR_Z` (the bench top is z = 0). The body frame is
x front, y left, z up, origin on the floor under the pelvis.
"""

from __future__ import annotations

import numpy as np

from hdt_service.sim.human.body import J
from hdt_service.sim.human.errors import HumanModelError
from hdt_service.skeleton.rotations import rot_z

FLOOR_Z = -0.80
"""Floor height in the cell (bench top at z = 0), metres."""
HUMAN_STAND_XY = np.array([0.55, 0.0])
"""Where the worker's pelvis stands, world metres."""
HUMAN_FACING = np.array([-1.0, 0.0])
"""Unit horizontal direction the worker faces (towards the robot)."""
FPS_CLIP = 50.0
"""Frame rate of Human3.6M-format clips, Hz."""


def heading(joints: np.ndarray) -> np.ndarray:
    """Unit horizontal front direction ``(2,)`` of a skeleton (up x (r_shoulder - l_shoulder))."""
    side = joints[..., J["r_shoulder"], :2] - joints[..., J["l_shoulder"], :2]
    front = np.stack([-side[..., 1], side[..., 0]], axis=-1)
    return front / np.maximum(np.linalg.norm(front, axis=-1, keepdims=True), 1e-9)


def clip_floor_z(clip: np.ndarray) -> float:
    """The floor under a clip ``(T, 17, 3)``: 0 (the Human3.6M files' convention) or :data:`FLOOR_Z`.

    World skeletons of this cell (``hdt data from-recording`` of a bus recording) stand on the cell's
    floor, :data:`FLOOR_Z` below the bench top; motion capture from elsewhere stands on z = 0. The feet
    say which: the lower ankle's 5th-percentile height is nearer one floor than the other (0.06 m in
    the recorded HRC motions, -0.80 m in the cell's recordings).
    """
    feet = np.percentile(np.minimum(clip[:, J["l_ankle"], 2], clip[:, J["r_ankle"], 2]), 5)
    return FLOOR_Z if abs(feet - FLOOR_Z) < abs(feet) else 0.0


def place_clip(clip: np.ndarray, stand_xy: np.ndarray = HUMAN_STAND_XY, facing: np.ndarray = HUMAN_FACING,
               floor_z: float = FLOOR_Z) -> np.ndarray:
    """Move a clip ``(T, 17, 3)`` rigidly into the cell.

    Yaw turns the clip's median heading onto ``facing``; the working position -
    the median pelvis over the 20 % of frames where the worker is furthest
    forward (recorded clips walk up to the table and away again) - goes to
    ``stand_xy``; the clip's floor (:func:`clip_floor_z`: z = 0, or the cell's
    for one recorded in this cell) goes to ``floor_z``. Relative motion is kept.
    """
    clip = np.asarray(clip, dtype=np.float64)
    if clip.ndim != 3 or clip.shape[1:] != (17, 3):
        raise HumanModelError(f"clip: expected (T, 17, 3), got shape {clip.shape}")
    h = np.median(heading(clip), axis=0)
    yaw = np.arctan2(facing[1], facing[0]) - np.arctan2(h[1], h[0])
    R = rot_z(yaw)
    pelvis = clip[:, J["pelvis"], :2]
    forward = pelvis @ h
    near = forward >= np.quantile(forward, 0.8)
    centre = np.median(pelvis[near], axis=0)
    out = (clip - [centre[0], centre[1], clip_floor_z(clip)]) @ R.T
    return out + [stand_xy[0], stand_xy[1], floor_z]


def standing_skeleton(stature: float = 1.70, stand_xy: np.ndarray = HUMAN_STAND_XY,
                      facing: np.ndarray = HUMAN_FACING, floor_z: float = FLOOR_Z) -> np.ndarray:
    """A neutral standing pose ``(17, 3)``, arms hanging, from Winter's segment ratios of ``stature`` metres."""
    s = stature
    # body frame: x front, y left, z up; floor at 0
    pelvis_z = 0.53 * s
    body = np.zeros((17, 3))
    body[J["pelvis"]] = [0, 0, pelvis_z]
    for name, side in (("r", -1.0), ("l", 1.0)):
        body[J[f"{name}_hip"]] = [0, side * 0.055 * s, pelvis_z]
        body[J[f"{name}_knee"]] = [0, side * 0.055 * s, pelvis_z - 0.245 * s]
        body[J[f"{name}_ankle"]] = [0, side * 0.055 * s, 0.039 * s]
        body[J[f"{name}_shoulder"]] = [0, side * 0.13 * s, 0.818 * s]
        body[J[f"{name}_elbow"]] = [0.02, side * 0.135 * s, 0.818 * s - 0.186 * s]
        body[J[f"{name}_wrist"]] = [0.05, side * 0.135 * s, 0.818 * s - 0.332 * s]
    body[J["thorax"]] = [0, 0, 0.818 * s]
    body[J["spine"]] = (body[J["pelvis"]] + body[J["thorax"]]) / 2
    body[J["neck"]] = [0.02, 0, 0.87 * s]
    body[J["head"]] = [0.0, 0, 0.96 * s]
    return body_to_world(body, stand_xy, facing, floor_z)


def body_to_world(body: np.ndarray, stand_xy: np.ndarray, facing: np.ndarray, floor_z: float) -> np.ndarray:
    """Body-frame points (x front, y left, z up, origin on the floor under the pelvis) -> world."""
    R = rot_z(np.arctan2(facing[1], facing[0]))
    return body @ R.T + [stand_xy[0], stand_xy[1], floor_z]
