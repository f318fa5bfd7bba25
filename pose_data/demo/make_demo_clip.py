"""Make the demo's bundled clip (``pose_data/demo/``) from the recorded HRC motions.

    .venv/bin/python pose_data/demo/make_demo_clip.py [--data ../shared/data/hrc_motions/data_3d_h36m.npz]

Takes one real motion-capture clip of a worker next to a pick-and-place robot (``W04 / PickPlace 00`` of
``../shared/data/hrc_motions``), moves it into the cell where the simulator's worker stands
(:func:`~hdt_service.sim.human.placement.place_clip`: across the bench, facing the robot), and projects it
through one calibrated camera looking at the bench. Writes, beside this script:

* ``data_2d_h36m.npz``: the camera's 2D keypoints (``positions_2d["W04"]["PickPlace 00"]``, one camera,
  (T, 17, 3) pixels + confidence 1), what perception lifts;
* ``data_3d_h36m.npz``: the placed 3D clip (17 joints, world metres), the ground truth;
* ``cameras.json``: the camera (subject ``W04``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hdt_service.data.h36m import Dataset2D, load_3d, save_2d, save_3d
from hdt_service.sim.human.placement import place_clip
from hdt_service.skeleton.camera import Camera, save_cameras

HERE = Path(__file__).resolve().parent
SUBJECT, ACTION = "W04", "PickPlace 00"
KEEP = [0, 1, 2, 3, 6, 7, 8, 12, 13, 14, 15, 17, 18, 19, 25, 26, 27]
CAMERA_CENTRE = np.array([-0.8, -2.0, 1.0])
"""World metres: behind and to the right of the robot (at the origin), 1 m above the bench top."""
LOOK_AT = np.array([0.45, 0.0, 0.1])
"""Between the bench and the worker."""


def look_at_camera(centre: np.ndarray, target: np.ndarray, cam_id: str = "cell0-cam0") -> Camera:
    """A pinhole camera (1280 x 960, f = 1000 px, no distortion) at ``centre`` looking at ``target``."""
    z = (target - centre) / np.linalg.norm(target - centre)  # forward
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)  # right
    y = np.cross(z, x)  # down
    return Camera(id=cam_id, res_w=1280, res_h=960, focal_length=np.array([1000.0, 1000.0]),
                  center=np.array([640.0, 480.0]), R_world_to_cam=np.stack([x, y, z]), translation=centre)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=HERE.parents[2] / "shared/data/hrc_motions/data_3d_h36m.npz")
    args = ap.parse_args()
    clip = load_3d(args.data)[SUBJECT][ACTION]
    clip = clip[:, KEEP] if clip.shape[1] == 32 else clip
    world = place_clip(clip).astype(np.float32)
    cam = look_at_camera(CAMERA_CENTRE, LOOK_AT)
    px = cam.project_world(world.astype(np.float64))
    inside = (px[..., 0] >= 0) & (px[..., 0] < cam.res_w) & (px[..., 1] >= 0) & (px[..., 1] < cam.res_h)
    if not inside.all():
        raise SystemExit(f"{(~inside).sum()} joints fall outside the image: move the camera")
    kp = np.concatenate([px, np.ones(px.shape[:-1] + (1,))], axis=-1).astype(np.float32)
    save_2d(HERE / "data_2d_h36m.npz", Dataset2D(positions={SUBJECT: {ACTION: [kp]}}))
    save_3d(HERE / "data_3d_h36m.npz", {SUBJECT: {ACTION: world}}, joints=17)
    save_cameras(HERE / "cameras.json", {SUBJECT: [cam]})
    print(f"{len(world)} frames ({len(world) / 50:.1f} s at 50 Hz); wrote {HERE}/data_2d_h36m.npz, "
          f"data_3d_h36m.npz, cameras.json")


if __name__ == "__main__":
    main()
