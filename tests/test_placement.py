"""World placement of lifted skeletons: ground plane, reprojection, reprojection scaled by the floor contact."""

from __future__ import annotations

import numpy as np
import pytest

from hdt_service.perception.placement import (
    ANKLES,
    FloorScale,
    PlacementError,
    pixel_ray,
    place_by_reprojection,
    place_on_ground,
)
from hdt_service.skeleton import h36m_cameras
from hdt_service.skeleton.camera import Camera
from hdt_service.skeleton.layouts import H36M17


def _standing_person(frames: int = 4) -> np.ndarray:
    """World skeletons with both ankles on the floor, drifting along x."""
    rng = np.random.default_rng(0)
    base = rng.normal(scale=0.15, size=(17, 3))
    base[:, 2] = np.abs(base[:, 2]) + 0.2
    base[[3, 6], 2] = 0.0  # ankles on the floor
    base[0] = [0.0, 0.0, 0.95]
    shift = np.linspace(0, 0.5, frames)[:, None, None] * np.array([1.0, 0.3, 0.0])
    return base[None] + shift


def test_pixel_ray_inverts_distorted_projection() -> None:
    cam = h36m_cameras()["S9"][1]
    X = np.array([[0.3, -0.2, 4.0], [-0.5, 0.4, 5.5]])
    ray = pixel_ray(cam, cam.project(X))
    np.testing.assert_allclose(ray, X / X[:, 2:], atol=1e-9)


def test_ground_placement_recovers_the_world_pose() -> None:
    cam = h36m_cameras()["S11"][3]
    world = _standing_person()
    cam_pts = cam.world_to_camera(world)
    rel = cam_pts - cam_pts[:, :1]
    pelvis_px = cam.project(cam_pts[:, 0])
    placed = place_on_ground(rel, pelvis_px, cam)
    np.testing.assert_allclose(placed, world, atol=1e-7)


def test_floor_height_is_respected() -> None:
    cam = h36m_cameras()["S1"][0]
    world = _standing_person() + np.array([0, 0, 0.4])
    cam_pts = cam.world_to_camera(world)
    placed = place_on_ground(cam_pts - cam_pts[:, :1], cam.project(cam_pts[:, 0]), cam, floor_z=0.4)
    np.testing.assert_allclose(placed, world, atol=1e-7)


def test_impossible_geometry_names_the_frame() -> None:
    cam = h36m_cameras()["S1"][0]
    world = _standing_person()
    cam_pts = cam.world_to_camera(world)
    rel = cam_pts - cam_pts[:, :1]
    # a floor far above the camera would need the person behind the camera
    with pytest.raises(PlacementError, match="frame 0"):
        place_on_ground(rel, cam.project(cam_pts[:, 0]), cam, floor_z=10.0)


def test_wrong_shape_is_refused() -> None:
    with pytest.raises(ValueError, match=r"\(T, 17, 3\)"):
        place_on_ground(np.zeros((4, 16, 3)), np.zeros((4, 2)), h36m_cameras()["S1"][0])


def test_ankle_height_lifts_the_floor_contact() -> None:
    cam = h36m_cameras()["S5"][2]
    world = _standing_person() + np.array([0, 0, 0.07])  # ankle joints 7 cm above the floor
    cam_pts = cam.world_to_camera(world)
    placed = place_on_ground(cam_pts - cam_pts[:, :1], cam.project(cam_pts[:, 0]), cam, ankle_height_m=0.07)
    np.testing.assert_allclose(placed, world, atol=1e-7)


def test_reprojection_placement_recovers_the_world_pose() -> None:
    cam = h36m_cameras()["S9"][3]
    world = _standing_person() + np.array([0.3, -0.2, 0.11])  # no floor assumption needed
    cam_pts = cam.world_to_camera(world)
    placed = place_by_reprojection(cam_pts - cam_pts[:, :1], cam.project(cam_pts), cam)
    np.testing.assert_allclose(placed, world, atol=1e-6)


def test_reprojection_ignores_zero_confidence_joints() -> None:
    cam = h36m_cameras()["S9"][0]
    world = _standing_person()
    cam_pts = cam.world_to_camera(world)
    px = cam.project(cam_pts)
    px[:, 5] += 300.0  # a wildly wrong detection ...
    conf = np.ones(px.shape[:2])
    conf[:, 5] = 0.0  # ... that the detector marked as missing
    placed = place_by_reprojection(cam_pts - cam_pts[:, :1], px, cam, confidence=conf)
    np.testing.assert_allclose(placed, world, atol=1e-6)


def test_reprojection_needs_two_joints() -> None:
    cam = h36m_cameras()["S9"][0]
    conf = np.zeros((1, 17))
    conf[0, 0] = 1.0
    with pytest.raises(PlacementError, match="frame 0: fewer than 2"):
        place_by_reprojection(np.zeros((1, 17, 3)), np.zeros((1, 17, 2)), cam, confidence=conf)


# ------------------------------------------------------------- floor-scale --
def _look_at(eye: np.ndarray, target: np.ndarray) -> Camera:
    """A 1000 x 1000 px camera (f = 1145 px, no distortion) at ``eye`` looking at ``target``, world z up."""
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return Camera(id="c", res_w=1000, res_h=1000, focal_length=np.array([1145.0, 1145.0]),
                  center=np.array([500.0, 500.0]), R_world_to_cam=np.stack([right, np.cross(fwd, right), fwd]),
                  translation=np.asarray(eye, dtype=np.float64))  # fmt: skip


def _upright_person(ankle_z: float = 0.09, lift_right: float = 0.0) -> np.ndarray:
    """An upright skeleton facing +x, every joint in the plane x = 0 (pelvis above the feet), ankles at ``ankle_z``."""
    y = {"pelvis": 0.0, "r_hip": -0.1, "r_knee": -0.1, "r_ankle": -0.1, "l_hip": 0.1, "l_knee": 0.1, "l_ankle": 0.1,
         "spine": 0.0, "thorax": 0.0, "neck": 0.0, "head": 0.0, "l_shoulder": 0.18, "l_elbow": 0.25,
         "l_wrist": 0.28, "r_shoulder": -0.18, "r_elbow": -0.25, "r_wrist": -0.28}  # fmt: skip
    z = {"pelvis": 0.95, "r_hip": 0.93, "r_knee": 0.5, "r_ankle": ankle_z, "l_hip": 0.93, "l_knee": 0.5,
         "l_ankle": ankle_z, "spine": 1.2, "thorax": 1.45, "neck": 1.55, "head": 1.7, "l_shoulder": 1.42,
         "l_elbow": 1.15, "l_wrist": 0.9, "r_shoulder": 1.42, "r_elbow": 1.15, "r_wrist": 0.9}  # fmt: skip
    world = np.array([[0.0, y[n], z[n]] for n in H36M17.joints])
    world[H36M17.index("r_ankle"), 2] += lift_right
    world[H36M17.index("r_knee"), 2] += lift_right / 2
    return world


@pytest.mark.parametrize("contact", ["ankle", "over-foot"])
def test_floor_scale_corrects_the_lifters_size(contact) -> None:
    cam = _look_at(np.array([3.0, 0.0, 1.3]), np.array([0.0, 0.0, 1.0]))
    world = _upright_person()
    X = cam.world_to_camera(world)
    px, conf = cam.project(X), np.ones(17)
    lifted = 1.1 * (X - X[0])  # the lifter's pose 10 % too large
    plain = place_by_reprojection(lifted[None], px[None], cam)[0]
    assert np.linalg.norm(plain[0] - world[0]) > 0.25  # 10 % of 3 m
    floor = FloorScale(cam, ankle_height_m=0.09, contact=contact, lifter_weight=0.0)
    placed = floor.place(lifted, px, conf)
    np.testing.assert_allclose(placed, world, atol=1e-6)  # the root, and the pose scaled to its true size
    assert floor.scale() == pytest.approx(1 / 1.1)


def test_floor_scale_without_feet_is_reprojection_then_keeps_the_factor() -> None:
    cam = _look_at(np.array([3.0, 0.5, 1.3]), np.array([0.0, 0.0, 1.0]))
    world = _upright_person()
    X = cam.world_to_camera(world)
    px, lifted = cam.project(X), 1.1 * (X - X[0])
    hidden = np.ones(17)
    hidden[list(ANKLES)] = 0.1  # feet behind a bench: low confidence
    floor = FloorScale(cam, ankle_height_m=0.09, contact="ankle", lifter_weight=0.0)  # exact: off-axis
    plain = place_by_reprojection(lifted[None], px[None], cam, confidence=hidden[None])[0]
    np.testing.assert_allclose(floor.place(lifted, px, hidden), plain, atol=1e-9)
    assert floor.scale() is None
    floor.place(lifted, px, np.ones(17))  # the feet seen once
    np.testing.assert_allclose(floor.place(lifted, px, hidden)[0], world[0], atol=1e-6)


def test_floor_scale_ignores_a_raised_foot_and_a_short_jump() -> None:
    cam = _look_at(np.array([3.0, 0.0, 1.3]), np.array([0.0, 0.0, 1.0]))
    floor = FloorScale(cam, ankle_height_m=0.09, contact="over-foot", window=5, lifter_weight=0.0)

    def frame(world: np.ndarray, conf: np.ndarray | None = None) -> np.ndarray:
        X = cam.world_to_camera(world)
        return floor.place(1.1 * (X - X[0]), cam.project(X), np.ones(17) if conf is None else conf)

    for _ in range(3):
        frame(_upright_person())
    s = floor.scale()
    only_right = np.ones(17)
    only_right[H36M17.index("l_ankle")] = 0.0
    frame(_upright_person(lift_right=0.3), only_right)  # the one ankle seen is 30 cm up: no sample
    assert len(floor.factors) == 3
    for _ in range(2):  # both feet 30 cm off the floor: too-large factors, outvoted by the window's median
        jump = _upright_person() + np.array([0.0, 0.0, 0.3])
        placed = frame(jump)
    assert floor.scale() == pytest.approx(s)
    np.testing.assert_allclose(placed[0], jump[0], atol=1e-6)


def test_floor_scale_mixes_the_floors_factor_with_the_lifters_size() -> None:
    cam = _look_at(np.array([3.0, 0.0, 1.3]), np.array([0.0, 0.0, 1.0]))
    world = _upright_person()
    X = cam.world_to_camera(world)
    px, lifted = cam.project(X), 1.1 * (X - X[0])  # the lifter's pose 10 % too large
    floor = FloorScale(cam, ankle_height_m=0.09, contact="ankle", lifter_weight=0.25)
    assert floor.placing_factor() == 1.0  # no floor contact yet: the lifter's size
    placed = floor.place(lifted, px, np.ones(17))
    assert floor.scale() == pytest.approx(1 / 1.1)  # the floor's factor itself is unchanged
    s = 0.75 / 1.1 + 0.25
    assert floor.placing_factor() == pytest.approx(s)
    # the pose reprojects onto the same pixels at s times the unscaled root, its size s times the lifter's
    root_unit = place_by_reprojection(lifted[None], px[None], cam)[0]
    unit_cam = cam.world_to_camera(root_unit)
    np.testing.assert_allclose(cam.world_to_camera(placed), s * unit_cam, atol=1e-9)
    assert np.linalg.norm(placed[0] - world[0]) < np.linalg.norm(root_unit[0] - world[0]) / 3
    with pytest.raises(ValueError, match="lifter_weight"):
        FloorScale(cam, lifter_weight=1.5)
