"""The MuJoCo twin of the cell: bench, UR3 + gripper, task fixtures, moving board, worker capsules, cameras.

Built with MjSpec from the same constants the kinematic env uses
(:mod:`hdt_service.sim.tasks`, :mod:`hdt_service.sim.human`), so a state of the
env (or of the live twin) can be mirrored with :meth:`Scene.sync` and rendered.

* the bench top is z = 0 (a box below it), the floor is ``FLOOR_Z``;
* the board is a body on a slide joint along y (the track); on it sit the button
  (a cap on a sprung slide joint along z), the drawer cabinet (the drawer on a
  slide joint along x, with a handle) and the pick cube (a free body);
* the placing area is a thin visual pad, the pillar a capsule obstacle;
* the worker is one mocap body per capsule of :data:`HUMAN_CAPSULE_NAMES`, resized each sync;
* cameras use perception's conventions (:class:`hdt_service.skeleton.camera.Camera`:
  ``X_cam = R (X_world - t)``, x right, y down, z forward) and render an
  undistorted pinhole image (MuJoCo has no lens distortion).

Rendering needs an OpenGL backend: ``MUJOCO_GL=egl`` (set as the default by
``hdt_service.sim``) or ``osmesa``; without one :class:`RenderUnavailableError` is raised.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdt_service.sim.human import FLOOR_Z, HUMAN_CAPSULE_NAMES, HUMAN_RADII, skeleton_capsules
from hdt_service.sim.robot import GRIPPER_STROKE_M, UR3, add_ur3_to_spec, load_ur3
from hdt_service.sim.tasks import (
    BOARD_HALF_TRACK_M,
    BOARD_TOP_Z,
    BOARD_X,
    PILLAR,
    PLACE_XY,
    ButtonPress,
    DrawerOpen,
    PickPlace,
    Task,
)
from hdt_service.skeleton.camera import Camera
from hdt_service.skeleton.rotations import matrix_to_quat

SCENE_CONTYPE, SCENE_CONAFFINITY = 2, 3
"""Collision bits of scene geoms: they touch each other and the robot (see robot.ROBOT_CONTYPE)."""
HUMAN_CONTYPE, HUMAN_CONAFFINITY = 4, 1
"""Worker capsules: reported in contacts with the robot, never pushed by the scene."""


class RenderUnavailableError(RuntimeError):
    """No OpenGL backend for offscreen rendering (set MUJOCO_GL=egl or osmesa)."""


class SceneCameraError(ValueError):
    """A camera MuJoCo cannot render exactly (off-centre principal point, fx != fy); names the camera."""


@dataclass(frozen=True)
class Contact:
    """A MuJoCo contact: geom names, bodies, signed distance (metres, < 0 = penetration) and world position."""

    geom1: str
    geom2: str
    body1: str
    body2: str
    distance: float
    position: tuple[float, float, float]


def look_at_camera(cam_id: str, eye: np.ndarray, target: np.ndarray, res_w: int = 320, res_h: int = 240,
                   fov_y_deg: float = 60.0) -> Camera:
    """A distortion-free :class:`Camera` at ``eye`` looking at ``target`` (world metres), image y pointing down."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    f = res_h / 2 / np.tan(np.radians(fov_y_deg) / 2)
    return Camera(id=cam_id, res_w=res_w, res_h=res_h, focal_length=np.array([f, f]),
                  center=np.array([res_w / 2, res_h / 2]), R_world_to_cam=np.stack([x, y, z]),
                  translation=np.asarray(eye, float))


DEFAULT_CAMERAS = (
    look_at_camera("overview", np.array([0.9, -0.9, 0.9]), np.array([0.3, 0.0, 0.0])),
    look_at_camera("top", np.array([0.3, 0.0, 1.4]) + [0.0, -0.01, 0.0], np.array([0.3, 0.0, 0.0])),
    look_at_camera("bench", np.array([0.40, 0.50, 0.50]), np.array([0.33, 0.0, 0.04]), 640, 480, 45.0),
)
"""Cameras of every scene: an oblique overview, a near-top-down view of the bench, and ``bench``, the
object estimator's depth camera (640x480, 0.7 m from the board, on the side away from the pillar and
the worker): the top camera sees the 4 cm cube as about 6 x 6 pixels, too few to estimate it from."""


def add_camera(spec, cam: Camera) -> None:
    """Add ``cam`` to the MjSpec world; MuJoCo cameras look along their -z with y up, hence the axis flip."""
    if abs(cam.focal_length[0] - cam.focal_length[1]) > 1e-3 * cam.focal_length[0]:
        raise SceneCameraError(f"camera {cam.id}: fx {cam.focal_length[0]} != fy {cam.focal_length[1]}")
    if np.abs(cam.center - [cam.res_w / 2, cam.res_h / 2]).max() > 1.0:
        raise SceneCameraError(f"camera {cam.id}: principal point {cam.center.tolist()} is not the image centre")
    R_mj = cam.R_world_to_cam.T @ np.diag([1.0, -1.0, -1.0])
    fovy = float(np.degrees(2 * np.arctan(cam.res_h / 2 / cam.focal_length[1])))
    spec.worldbody.add_camera(name=cam.id, pos=cam.translation, quat=matrix_to_quat(R_mj), fovy=fovy)


def build_scene_spec(robot: UR3 | None = None, cameras: tuple[Camera, ...] = DEFAULT_CAMERAS,
                     task: str | None = "pick_place"):
    """The cell as an MjSpec (compile with ``spec.compile()``) with the fixture of ``task`` on the board.

    ``task`` is ``button_press``, ``drawer_open``, ``pick_place`` or ``None`` (an empty board):
    the fixtures share the board's centre, so a cell holds one at a time.
    """
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "hdt_cell"
    spec.compiler.degree = False
    spec.option.timestep = 0.002
    spec.visual.global_.offwidth = max([640, *(c.res_w for c in cameras)])
    spec.visual.global_.offheight = max([480, *(c.res_h for c in cameras)])
    G = mujoco.mjtGeom
    world = spec.worldbody
    scene = {"contype": SCENE_CONTYPE, "conaffinity": SCENE_CONAFFINITY}
    world.add_light(name="sun", pos=[0.3, 0.0, 2.0], dir=[0.0, 0.0, -1.0], diffuse=[0.8, 0.8, 0.8])
    world.add_geom(name="floor", type=G.mjGEOM_PLANE, size=[3, 3, 0.1], pos=[0, 0, FLOOR_Z], rgba=[0.5, 0.5, 0.5, 1],
                   **scene)
    world.add_geom(name="bench", type=G.mjGEOM_BOX, size=[0.45, 0.6, -FLOOR_Z / 2],
                   pos=[0.2, 0.0, FLOOR_Z / 2], rgba=[0.6, 0.45, 0.3, 1], **scene)
    world.add_geom(name="place_area", type=G.mjGEOM_BOX, size=[0.05, 0.05, 0.001], pos=[*PLACE_XY, 0.001],
                   rgba=[0.1, 0.7, 0.2, 1], contype=0, conaffinity=0)
    bottom, top, radius = PILLAR
    world.add_geom(name="pillar", type=G.mjGEOM_CAPSULE, fromto=[*bottom, *top], size=[radius, 0, 0],
                   rgba=[0.8, 0.2, 0.2, 1], **scene)
    add_ur3_to_spec(spec, world, robot)
    spec.add_exclude(bodyname1="world", bodyname2="base_link")  # the base is bolted to the bench
    _add_board(spec, world, scene, task)
    for name, r in zip(HUMAN_CAPSULE_NAMES, HUMAN_RADII, strict=True):
        body = world.add_body(name=f"human_{name}", mocap=True, pos=[2.0, 0.0, 0.0])
        body.add_geom(name=f"human_{name}", type=G.mjGEOM_CAPSULE, size=[r, 0.1, 0], rgba=[0.9, 0.7, 0.55, 1],
                      contype=HUMAN_CONTYPE, conaffinity=HUMAN_CONAFFINITY)
    for cam in cameras:
        add_camera(spec, cam)
    return spec


def _add_board(spec, world, scene: dict, task: str | None) -> None:
    """The moving board on its track, carrying the button, the drawer cabinet or the pick cube."""
    import mujoco

    G, Jt = mujoco.mjtGeom, mujoco.mjtJoint
    board = world.add_body(name="board", pos=[BOARD_X, 0.0, BOARD_TOP_Z / 2])
    board.add_joint(name="board_track", type=Jt.mjJNT_SLIDE, axis=[0, 1, 0],
                    range=[-BOARD_HALF_TRACK_M, BOARD_HALF_TRACK_M], damping=50.0, armature=1.0)
    board.add_geom(name="board", type=G.mjGEOM_BOX, size=[0.1, 0.1, BOARD_TOP_Z / 2], rgba=[0.3, 0.3, 0.7, 1],
                   mass=2.0, **scene)
    top = BOARD_TOP_Z / 2
    if task == "button_press":
        _add_button(board, scene, top)
    elif task == "drawer_open":
        _add_drawer(board, scene, top)
    elif task == "pick_place":
        cube = world.add_body(name="pick_cube", pos=[BOARD_X, 0.0, BOARD_TOP_Z + PickPlace.cube_half_m])
        cube.add_freejoint(name="pick_cube")
        h = PickPlace.cube_half_m
        cube.add_geom(name="pick_cube", type=G.mjGEOM_BOX, size=[h, h, h], rgba=[0.95, 0.8, 0.1, 1], mass=0.05,
                      **scene)
    elif task is not None:
        raise ValueError(f"task must be button_press, drawer_open, pick_place or None, got {task!r}")


def _add_button(board, scene: dict, top: float) -> None:
    import mujoco

    G, Jt = mujoco.mjtGeom, mujoco.mjtJoint
    # button: a housing and a sprung cap (the spring holds it up; springref 0 = rest height)
    board.add_geom(name="button_base", type=G.mjGEOM_CYLINDER, size=[0.03, 0.01, 0], pos=[0, 0, top + 0.01],
                   rgba=[0.2, 0.2, 0.2, 1], mass=0.1, **scene)
    cap = board.add_body(name="button_cap", pos=[0, 0, top + ButtonPress.cap_height_m - 0.005])
    cap.add_joint(name="button_press", type=Jt.mjJNT_SLIDE, axis=[0, 0, 1], range=[-ButtonPress.travel_m, 0.0],
                  stiffness=200.0, springref=0.0, damping=2.0, armature=0.01)
    cap.add_geom(name="button_cap", type=G.mjGEOM_CYLINDER, size=[ButtonPress.cap_radius_m, 0.005, 0],
                 rgba=[0.9, 0.1, 0.1, 1], mass=0.02, **scene)


def _add_drawer(board, scene: dict, top: float) -> None:
    import mujoco

    G, Jt = mujoco.mjtGeom, mujoco.mjtJoint
    # drawer: cabinet, drawer front + handle facing the robot (-x)
    hx, _hy, hz = DrawerOpen.handle_offset
    board.add_geom(name="cabinet", type=G.mjGEOM_BOX, size=[0.05, 0.06, 0.04], pos=[hx + 0.06, 0.0, top + 0.04],
                   rgba=[0.5, 0.5, 0.45, 1], mass=0.5, **scene)
    drawer = board.add_body(name="drawer", pos=[hx + 0.015, 0.0, top + 0.04])
    drawer.add_joint(name="drawer_slide", type=Jt.mjJNT_SLIDE, axis=[-1, 0, 0], range=[0.0, DrawerOpen.open_m],
                     damping=5.0, armature=0.05)
    drawer.add_geom(name="drawer_front", type=G.mjGEOM_BOX, size=[0.005, 0.055, 0.035], rgba=[0.7, 0.7, 0.6, 1],
                    mass=0.2, **scene)
    drawer.add_geom(name="drawer_handle", type=G.mjGEOM_CAPSULE, fromto=[-0.015, -0.03, hz - 0.04, -0.015, 0.03,
                                                                          hz - 0.04],
                    size=[0.006, 0, 0], rgba=[0.1, 0.1, 0.1, 1], mass=0.02, **scene)


class Scene:
    """A compiled cell with its data, kinematic mirroring (:meth:`sync`) and rendering.

    Renderers are created on first use and must be released with :meth:`close`
    (or use the scene as a context manager).
    """

    def __init__(self, robot: UR3 | None = None, cameras: tuple[Camera, ...] = DEFAULT_CAMERAS,
                 task: str | None = "pick_place") -> None:
        import mujoco

        self._mj = mujoco
        self.robot = robot or load_ur3()
        self.task_name = task
        self.cameras = {c.id: c for c in cameras}
        self.model = build_scene_spec(self.robot, cameras, task).compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._arm_qpos = np.array([m.jnt_qposadr[m.joint(n).id] for n in
                                   ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                                    "wrist_2_joint", "wrist_3_joint")])
        self._finger_qpos = np.array([m.jnt_qposadr[m.joint(n).id] for n in ("finger_l_joint", "finger_r_joint")])
        names = [m.joint(j).name for j in range(m.njnt)]
        self._adr = {n: m.jnt_qposadr[m.joint(n).id] for n in ("board_track", "button_press", "drawer_slide",
                                                               "pick_cube") if n in names}
        self._human_mocap = np.array([m.body_mocapid[m.body(f"human_{n}").id] for n in HUMAN_CAPSULE_NAMES])
        self._human_geoms = np.array([m.geom(f"human_{n}").id for n in HUMAN_CAPSULE_NAMES])
        self._renderers: dict[tuple[int, int], object] = {}
        self.data.qpos[self._arm_qpos] = self.robot.home_q
        self.data.ctrl[:6] = self.robot.home_q
        self.hide_human()
        mujoco.mj_forward(m, self.data)

    def reset(self) -> None:
        """Back to the start: arm at home (servo targets too), no worker, board centred."""
        self._mj.mj_resetData(self.model, self.data)
        self.data.ctrl[:6] = self.robot.home_q
        self.sync(self.robot.home_q, False, 0.0, None)

    # -- mirroring ----------------------------------------------------------
    def set_cube(self, position: np.ndarray) -> None:
        """Place the pick cube (world metres, upright); no-op in cells without one."""
        if "pick_cube" in self._adr:
            a = self._adr["pick_cube"]
            self.data.qpos[a:a + 3] = position
            self.data.qpos[a + 3:a + 7] = [1.0, 0.0, 0.0, 0.0]

    def set_robot(self, q: np.ndarray, closed: bool) -> None:
        """Arm joints ``q`` (6,) radians; fingers fully closed or open."""
        self.data.qpos[self._arm_qpos] = q
        self.data.qpos[self._finger_qpos] = 0.0 if closed else GRIPPER_STROKE_M

    def set_human(self, skeleton: np.ndarray) -> None:
        """Place and size the worker capsules for an H36M-17 skeleton ``(17, 3)`` world metres."""
        mj, m, d = self._mj, self.model, self.data
        seg = skeleton_capsules(skeleton)
        for k, (a, b) in enumerate(seg):
            axis = b - a
            half = float(np.linalg.norm(axis)) / 2
            quat = np.array([1.0, 0.0, 0.0, 0.0])
            if half > 1e-9:
                mj.mju_quatZ2Vec(quat, axis / (2 * half))
            d.mocap_pos[self._human_mocap[k]] = (a + b) / 2
            d.mocap_quat[self._human_mocap[k]] = quat
            g = self._human_geoms[k]
            m.geom_size[g, 1] = max(half, 1e-4)
            m.geom_rbound[g] = m.geom_size[g, 0] + m.geom_size[g, 1]

    def hide_human(self) -> None:
        """Move the worker capsules far away (no worker in the cell)."""
        for k in range(len(self._human_mocap)):
            self.data.mocap_pos[self._human_mocap[k]] = [5.0 + k, 5.0, FLOOR_Z]

    def set_task(self, board_y: float, task: Task | None) -> None:
        """Board position on its track (metres) and the task objects' state."""
        d, adr = self.data, self._adr
        d.qpos[adr["board_track"]] = board_y
        if isinstance(task, ButtonPress) and "button_press" in adr:
            d.qpos[adr["button_press"]] = -task.depression
        if isinstance(task, DrawerOpen) and "drawer_slide" in adr:
            d.qpos[adr["drawer_slide"]] = task.opening
        if isinstance(task, PickPlace):
            self.set_cube(task.obj)

    def sync(self, q: np.ndarray, closed: bool, board_y: float, skeleton: np.ndarray | None,
             task: Task | None = None) -> None:
        """Mirror a full kinematic state and recompute positions and contacts (``mj_forward``)."""
        self.set_robot(q, closed)
        self.set_task(board_y, task)
        if skeleton is None:
            self.hide_human()
        else:
            self.set_human(skeleton)
        self._mj.mj_forward(self.model, self.data)

    def contacts(self) -> list[Contact]:
        """Current MuJoCo contacts (after :meth:`sync` or a physics step), named."""
        m, d, mj = self.model, self.data, self._mj
        out = []
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            out.append(Contact(mj.mj_id2name(m, mj.mjtObj.mjOBJ_GEOM, g1) or f"geom{g1}",
                               mj.mj_id2name(m, mj.mjtObj.mjOBJ_GEOM, g2) or f"geom{g2}",
                               mj.mj_id2name(m, mj.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g1])) or "",
                               mj.mj_id2name(m, mj.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g2])) or "",
                               float(c.dist), tuple(float(v) for v in c.pos)))
        return out

    def step_physics(self, q_target: np.ndarray, closed: bool, seconds: float) -> None:
        """Optional physics mode: drive the position servos to ``q_target`` for ``seconds``."""
        self.data.ctrl[:6] = q_target
        self.data.ctrl[6:8] = 0.0 if closed else GRIPPER_STROKE_M
        for _ in range(max(1, round(seconds / self.model.opt.timestep))):
            self._mj.mj_step(self.model, self.data)

    @property
    def arm_q(self) -> np.ndarray:
        """Arm joint angles in the MuJoCo data, radians (6,)."""
        return self.data.qpos[self._arm_qpos].copy()

    # -- rendering ----------------------------------------------------------
    def _renderer(self, w: int, h: int):
        key = (w, h)
        if key not in self._renderers:
            try:
                self._renderers[key] = self._mj.Renderer(self.model, height=h, width=w)
            except Exception as e:  # no GL context: EGL/OSMesa missing, or a display-only backend
                raise RenderUnavailableError(f"offscreen rendering unavailable ({type(e).__name__}: {e}); "
                                        "set MUJOCO_GL=egl or MUJOCO_GL=osmesa before mujoco is imported") from None
        return self._renderers[key]

    def render_rgb(self, camera: str) -> np.ndarray:
        """``(H, W, 3)`` uint8 image from camera ``camera`` at its resolution."""
        cam = self._camera(camera)
        r = self._renderer(cam.res_w, cam.res_h)
        r.disable_depth_rendering()
        r.update_scene(self.data, camera=camera)
        return r.render().copy()

    def render_depth(self, camera: str) -> np.ndarray:
        """``(H, W)`` float32 depth along the optical axis (camera z), metres."""
        cam = self._camera(camera)
        r = self._renderer(cam.res_w, cam.res_h)
        r.enable_depth_rendering()
        r.update_scene(self.data, camera=camera)
        depth = r.render().copy()
        r.disable_depth_rendering()
        return depth

    def _camera(self, name: str) -> Camera:
        if name not in self.cameras:
            raise KeyError(f"no camera {name!r}; cameras: {sorted(self.cameras)}")
        return self.cameras[name]

    def close(self) -> None:
        """Release the renderers' GL contexts."""
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
