"""``--objects estimated``: the task scene's target P_t from the object estimator's poses instead of the sim's truth.

The simulation twin knows where its objects are; a real cell only knows what perception says. With
``objects = "estimated"`` the simulation twin (before it publishes the scene) and the planner (before
it builds its state) pass the scene through :func:`estimated_scene`: P_t comes from the latest pose of
the task's object on ``hdt/<cell>/object/<id>/pose`` (:data:`TASK_OBJECT`), if it is in the world
frame, fresh and confident; otherwise the scene has no target (the planner then has nothing to reach
and holds) rather than silently falling back to the truth.

* ``pick_place``: before the grasp (stage ``approach``) P_t is the estimated cube centre; once the
  cube is held it moves with the gripper and the scene's own target stands.
* ``button_press`` / ``drawer_open``: the fixture rides the board: P_t is the scene's target moved
  along the track by the estimated board position minus the sim's.
"""

from __future__ import annotations

from collections.abc import Mapping

import msgspec

from hdt_service.twin import schema as s

TASK_OBJECT = {"pick_place": "pick_cube", "button_press": "board", "drawer_open": "board"}
"""The object whose pose sets each task's target (the ids of the simulation twin's bodies)."""


def usable(pose: s.ObjectPose | None, now_ns: int, stale_s: float, min_confidence: float) -> bool:
    """A world-frame pose at most ``stale_s`` old with at least ``min_confidence``."""
    return (pose is not None and pose.frame == "world" and now_ns - pose.t_ns <= stale_s * 1e9
            and pose.confidence >= min_confidence)


def estimated_scene(scene: s.SceneState, poses: Mapping[str, s.ObjectPose], now_ns: int, stale_s: float = 0.5,
                    min_confidence: float = 0.3) -> s.SceneState:
    """``scene`` with P_t from the estimated pose of its task's object (see the module docstring)."""
    ident = TASK_OBJECT.get(scene.task or "")
    if ident is None or scene.target is None:
        return scene
    if ident == "pick_cube" and scene.stage != "approach":
        return scene
    pose = poses.get(ident)
    if not usable(pose, now_ns, stale_s, min_confidence):
        return msgspec.structs.replace(scene, target=None)
    if ident == "pick_cube":
        target = tuple(float(v) for v in pose.position)
    else:
        x, y, z = scene.target
        target = (float(x), float(y + pose.position[1] - scene.board_y), float(z))
    return msgspec.structs.replace(scene, target=target)
