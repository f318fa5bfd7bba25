"""One valid example of every message type, for tests, benchmarks and client examples.

The skeleton is a standing person (H36M-17, metres, world z-up) 1.2 m in front
of the robot base; all other values are plausible for a desktop cobot cell.
"""

from __future__ import annotations

import numpy as np

from hdt_service.twin import schema as s

# A standing pose, H36M-17 order, metres, pelvis at the origin, z up.
STANDING_17 = np.array(
    [
        [0.00, 0.00, 0.95], [-0.10, 0.00, 0.92], [-0.11, 0.02, 0.50], [-0.12, 0.04, 0.08],
        [0.10, 0.00, 0.92], [0.11, 0.02, 0.50], [0.12, 0.04, 0.08], [0.00, 0.00, 1.18],
        [0.00, 0.00, 1.42], [0.00, -0.05, 1.52], [0.00, 0.00, 1.65], [0.17, 0.00, 1.40],
        [0.22, 0.00, 1.12], [0.24, -0.05, 0.88], [-0.17, 0.00, 1.40], [-0.22, 0.00, 1.12],
        [-0.24, -0.05, 0.88],
    ]
)  # fmt: skip


def skeleton(
    t_ns: int, seq: int = 0, track: str = "0", offset: tuple[float, float, float] = (1.2, 0.0, 0.0)
) -> s.Skeleton:
    """A standing skeleton translated by ``offset`` metres, world frame."""
    return s.skeleton_from_array(STANDING_17 + np.asarray(offset), track=track, t_ns=t_ns, seq=seq, camera="54138969")


def every_message(t_ns: int, seq: int = 0) -> list[s.Message]:
    """One example of each of :data:`~hdt_service.twin.schema.STREAM_MESSAGES`, in that order."""
    uv = tuple((500.0 + 10 * i, 300.0 + 20 * i) for i in range(s.NUM_JOINTS))
    ident = (1.0, 0.0, 0.0, 0.0)
    q_half = (0.7071067811865476, 0.0, 0.0, 0.7071067811865476)
    joints = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
    return [
        skeleton(t_ns, seq),
        s.Keypoints2D(
            t_ns=t_ns,
            seq=seq,
            frame="camera:54138969",
            track="0",
            camera="54138969",
            keypoints=uv,
            confidence=(0.9,) * 17,
            res_w=1000,
            res_h=1002,
        ),
        s.ObjectPose(
            t_ns=t_ns,
            seq=seq,
            id="cup-1",
            model="cup",
            position=(0.4, -0.1, 0.02),
            orientation=q_half,
            confidence=0.87,
        ),
        s.RobotState(
            t_ns=t_ns,
            seq=seq,
            model="ur3",
            joint_names=joints,
            joint_positions=(0.0, -1.57, 1.57, -1.57, -1.57, 0.0),
            joint_velocities=(0.0,) * 6,
            ee_position=(0.3, 0.1, 0.25),
            ee_orientation=ident,
            gripper=1.0,
            link_names=("base", "shoulder", "elbow", "wrist"),
            link_positions=((0.0, 0.0, 0.0), (0.0, 0.0, 0.15), (0.24, 0.0, 0.15), (0.45, 0.0, 0.15)),
        ),
        s.RobotCommand(
            t_ns=t_ns,
            seq=seq,
            mode="ee_delta",
            ee_delta=(0.001, 0.0, -0.002, 0.0, 0.0, 0.01),
            gripper=0.0,
            speed_scale=0.5,
            controller="ppo",
        ),
        s.Plan(
            t_ns=t_ns,
            seq=seq,
            controller="mpc",
            horizon_s=1.0,
            task="pick-1",
            waypoints=tuple(s.Waypoint(position=(0.3 + 0.01 * i, 0.1, 0.25), t_s=0.1 * i) for i in range(10)),
        ),
        s.SafetyState(
            t_ns=t_ns,
            seq=seq,
            d_rh=0.82,
            d_ro=0.31,
            separation_limit=0.45,
            alert="clear",
            protective_stop=False,
        ),
        s.Task(
            t_ns=t_ns,
            seq=seq,
            id="pick-1",
            kind="pick_place",
            status="active",
            assignee="robot",
            progress=0.25,
            target=(0.5, 0.2, 0.02),
            description="pick the cup and place it in the tray",
        ),
        s.SceneState(
            t_ns=t_ns,
            seq=seq,
            task="pick_place",
            stage="manipulate",
            target=(0.33, 0.05, 0.04),
            place=(0.16, -0.30, 0.02),
            obstacles=(s.Capsule(a=(0.36, -0.27, 0.0), b=(0.36, -0.27, 0.2), radius=0.03),),
            board_y=0.05,
            board_velocity=-0.07,
        ),
        s.TaskProgress(t_ns=t_ns, seq=seq, id="pick-1", kind="pick_place", event="stage", stage="execute",
                       progress=0.5, controller="mpc"),
    ]
