"""Log twin messages to a Rerun recording (rerun-sdk 0.41): one method per message type.

Entity layout (world frame, z up, metres)::

    world/human/<track>/joints   Points3D, radius by joint confidence
    world/human/<track>/bones    LineStrips3D (H36M-17 parent -> child)
    camera/<id>/human/<track>    Points2D + LineStrips2D, pixels
    world/object/<id>            Transform3D (+ axes; + Asset3D if a mesh of the model is known)
    world/robot/links            LineStrips3D + Points3D through the link origins
    world/robot/ee               Transform3D (+ axes)
    world/robot/command/target   Points3D (ee_pose commands)
    robot/joints/<name>          Scalars, rad or m
    world/plan/path              LineStrips3D + Points3D of the waypoints
    safety/d_rh, d_ro, separation_limit, speed_scale, protective_stop   Scalars
    robot/command/speed_scale    Scalars
    log/plan, log/safety, log/robot_command, log/task/<id>   TextLog on changes (controller, alert, mode, status)

Every message sets the ``time`` timeline to its ``t_ns``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from hdt_service.skeleton.layouts import H36M17
from hdt_service.skeleton.rotations import wxyz_to_xyzw
from hdt_service.twin import schema as s

BONES = np.asarray(H36M17.bones())  # (16, 2) parent, child
MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".stl")
ALERT_LEVEL = {"clear": "INFO", "warning": "WARN", "slow": "WARN", "stop": "ERROR"}


def _xyzw(q: tuple[float, float, float, float]) -> rr.Quaternion:
    """A twin quaternion (w, x, y, z) as Rerun's scalar-last quaternion."""
    return rr.Quaternion(xyzw=wxyz_to_xyzw(q))


class TwinLogger:
    """Logs :mod:`hdt_service.twin.schema` messages to one :class:`rerun.RecordingStream`.

    Args:
        rec: the recording to log to (its sinks decide file / viewer).
        mesh_dir: folder of object meshes named ``<model>.{glb,gltf,obj,stl}``; logged once per object.
    """

    def __init__(self, rec: rr.RecordingStream, mesh_dir: Path | None = None) -> None:
        self.rec = rec
        self.mesh_dir = mesh_dir
        self.logged = 0
        self._meshed: set[str] = set()
        self._last_text: dict[str, str] = {}
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def log(self, msg: s.Message) -> None:
        """Log one message at its own time."""
        self.rec.set_time("time", timestamp=np.datetime64(msg.t_ns, "ns"))
        handler = getattr(self, f"_log_{msg.short}", None)
        if handler is None:
            return
        handler(msg)
        self.logged += 1

    def _text(self, entity: str, text: str, level: str = "INFO") -> None:
        if self._last_text.get(entity) != text:  # only changes: a status repeated at 50 Hz is noise
            self._last_text[entity] = text
            self.rec.log(entity, rr.TextLog(text, level=level))

    def _log_skeleton(self, m: s.Skeleton) -> None:
        j = m.joints_array()
        conf = np.asarray(m.confidence)
        base = f"world/human/{m.track}"
        self.rec.log(f"{base}/joints", rr.Points3D(j, radii=0.01 + 0.02 * conf))
        self.rec.log(f"{base}/bones", rr.LineStrips3D(j[BONES], radii=0.008))

    def _log_keypoints2d(self, m: s.Keypoints2D) -> None:
        uv = np.asarray(m.keypoints)
        base = f"camera/{m.camera}/human/{m.track}"
        self.rec.log(f"{base}/joints", rr.Points2D(uv, radii=3.0))
        self.rec.log(f"{base}/bones", rr.LineStrips2D(uv[BONES]))

    def _log_object_pose(self, m: s.ObjectPose) -> None:
        entity = f"world/object/{m.id}"
        self.rec.log(entity, rr.Transform3D(translation=m.position, quaternion=_xyzw(m.orientation)))
        if m.id not in self._meshed:
            self._meshed.add(m.id)
            self.rec.log(entity, rr.TransformAxes3D(0.05), static=True)
            mesh = self._mesh_of(m.model)
            if mesh is not None:
                self.rec.log(f"{entity}/mesh", rr.Asset3D(path=mesh), static=True)

    def _mesh_of(self, model: str) -> Path | None:
        if self.mesh_dir is None:
            return None
        for suffix in MESH_SUFFIXES:
            p = self.mesh_dir / f"{model}{suffix}"
            if p.is_file():
                return p
        return None

    def _log_robot_state(self, m: s.RobotState) -> None:
        if m.link_positions:
            links = np.asarray(m.link_positions)
            self.rec.log("world/robot/links", rr.LineStrips3D([links], radii=0.02), rr.Points3D(links, radii=0.03))
        self.rec.log("world/robot/ee", rr.Transform3D(translation=m.ee_position, quaternion=_xyzw(m.ee_orientation)))
        for name, q in zip(m.joint_names, m.joint_positions, strict=True):
            self.rec.log(f"robot/joints/{name}", rr.Scalars(q))
        self.rec.log("robot/gripper", rr.Scalars(m.gripper))

    def _log_robot_command(self, m: s.RobotCommand) -> None:
        if m.ee_position is not None:
            self.rec.log("world/robot/command/target", rr.Points3D([m.ee_position], radii=0.015))
        self.rec.log("robot/command/speed_scale", rr.Scalars(m.speed_scale))
        self._text("log/robot_command", f"{m.mode} from {m.controller or '?'}")

    def _log_plan(self, m: s.Plan) -> None:
        if m.waypoints:
            path = np.asarray([w.position for w in m.waypoints])
            self.rec.log("world/plan/path", rr.LineStrips3D([path], radii=0.005), rr.Points3D(path, radii=0.008))
        else:
            self.rec.log("world/plan/path", rr.Clear(recursive=False))
        self._text("log/plan", f"controller {m.controller}, horizon {m.horizon_s:.2f} s, task {m.task}")

    def _log_safety(self, m: s.SafetyState) -> None:
        for name in ("d_rh", "d_ro"):
            value = getattr(m, name)
            if value is not None:
                self.rec.log(f"safety/{name}", rr.Scalars(value))
        self.rec.log("safety/separation_limit", rr.Scalars(m.separation_limit))
        self.rec.log("safety/speed_scale", rr.Scalars(m.speed_scale))
        self.rec.log("safety/protective_stop", rr.Scalars(float(m.protective_stop)))
        text = (
            f"alert {m.alert}"
            + (", PROTECTIVE STOP" if m.protective_stop else "")
            + (f": {m.reason}" if m.reason else "")
        )
        self._text("log/safety", text, ALERT_LEVEL[m.alert])

    def _log_task(self, m: s.Task) -> None:
        self._text(f"log/task/{m.id}", f"{m.kind} {m.status} ({m.assignee}), {100 * m.progress:.0f} %")
