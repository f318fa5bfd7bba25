"""Ground-plane placement of lifted skeletons."""

from __future__ import annotations

import numpy as np
import pytest

from hdt_service.perception.placement import PlacementError, pixel_ray, place_by_reprojection, place_on_ground
from hdt_service.skeleton import h36m_cameras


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
