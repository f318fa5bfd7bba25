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
  along the track by the estimated board position minus the scene's, and the scene's ``board_y``
  becomes the estimate.

Applying it twice is applying it once with the newer pose (the simulation twin applies it before it
publishes, a planner set to ``estimated`` applies it again with the poses it holds). "Fresh" is the
twin's staleness limit of the ``object_pose`` stream (``HDT_STALE_S``, 2 s, or
``HDT_STALE_LIMITS='{"object_pose": ...}'``; :func:`object_stale_s`): an estimate takes a render and a
pose search, and a busy machine stretches both.
"""

from __future__ import annotations

from collections.abc import Mapping

import msgspec

from hdt_service.twin import schema as s

TASK_OBJECT = {"pick_place": "pick_cube", "button_press": "board", "drawer_open": "board"}
"""The object whose pose sets each task's target (the ids of the simulation twin's bodies)."""


def object_stale_s(settings) -> float:
    """The staleness limit (seconds) of object poses under ``settings`` (:class:`~hdt_service.config.Settings`)."""
    from hdt_service.twin.state import stale_limits_from

    return stale_limits_from(settings)["object_pose"]


def usable(pose: s.ObjectPose | None, now_ns: int, stale_s: float, min_confidence: float) -> bool:
    """A world-frame pose at most ``stale_s`` old with at least ``min_confidence``."""
    return (pose is not None and pose.frame == "world" and now_ns - pose.t_ns <= stale_s * 1e9
            and pose.confidence >= min_confidence)


def estimated_scene(scene: s.SceneState, poses: Mapping[str, s.ObjectPose], now_ns: int, stale_s: float = 2.0,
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
        board_y = float(pose.position[1])
        return msgspec.structs.replace(scene, target=(float(x), float(y + board_y - scene.board_y), float(z)),
                                       board_y=board_y)
    return msgspec.structs.replace(scene, target=target)
