"""Depth placement: depth files, the body model's ray casting, and the root from synthetic depth images."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest
from depth_scene import STANDING, body_to_world, looking_camera, render_depth, sensor, working_pose

from hdt_service.perception.depth import (
    TORSO,
    DepthError,
    _png_rows,
    depth_files,
    load_depth,
    place_by_depth,
    ray_capsules,
    root_from_depth,
)


# ------------------------------------------------------------------ files --
def test_png_millimetres_load_as_metres(tmp_path) -> None:
    mm = np.array([[0, 1000], [2500, 65535]], dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), mm)
    depth = load_depth(tmp_path / "d.png")
    assert depth.dtype == np.float32 and depth.shape == (2, 2)
    np.testing.assert_allclose(depth, [[0.0, 1.0], [2.5, 65.535]], rtol=1e-6)


def test_npy_metres_with_nan_load_as_missing(tmp_path) -> None:
    np.save(tmp_path / "d.npy", np.array([[np.nan, 1.25], [np.inf, 3.0]], dtype=np.float64))
    np.testing.assert_allclose(load_depth(tmp_path / "d.npy"), [[0.0, 1.25], [0.0, 3.0]])


def test_single_channel_third_axis_is_accepted(tmp_path) -> None:
    np.save(tmp_path / "d.npy", np.ones((3, 4, 1), dtype=np.float32))
    assert load_depth(tmp_path / "d.npy").shape == (3, 4)


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("eight.png", np.zeros((4, 4), np.uint8), "16-bit"),
        ("colour.png", np.zeros((4, 4, 3), np.uint16), "one channel"),
        ("ints.npy", np.zeros((4, 4), np.uint16), "float metres"),
        ("neg.npy", -np.ones((4, 4)), "negative depth"),
        ("mm.npy", np.full((4, 4), 2500.0), "millimetres saved as metres"),
        ("flat.npy", np.zeros(16), "one channel"),
    ],
)
def test_bad_depth_files_are_refused_by_name(tmp_path, name, content, message) -> None:
    path = tmp_path / name
    if name.endswith(".png"):
        cv2.imwrite(str(path), content)
    else:
        np.save(path, content)
    with pytest.raises(DepthError, match=message) as e:
        load_depth(path)
    assert name in str(e.value)


def test_unreadable_and_unknown_files_are_refused(tmp_path) -> None:
    (tmp_path / "junk.png").write_bytes(b"not a png")
    (tmp_path / "d.tiff").write_bytes(b"x")
    (tmp_path / "junk.npy").write_bytes(b"not npy")
    with pytest.raises(DepthError, match="not a readable PNG"):
        load_depth(tmp_path / "junk.png")
    with pytest.raises(DepthError, match=r"not a readable \.npy"):
        load_depth(tmp_path / "junk.npy")
    with pytest.raises(DepthError, match=r"16-bit \.png"):
        load_depth(tmp_path / "d.tiff")
    with pytest.raises(DepthError, match="no such depth file"):
        load_depth(tmp_path / "missing.png")


def _png(path, img: np.ndarray, filters: list[int]) -> None:
    """Write ``img`` (uint16, H x W) as a greyscale 16-bit PNG, row r filtered with ``filters[r % len]``
    (0 None, 1 Sub, 2 Up, 4 Paeth), the way other PNG writers than OpenCV choose per row."""
    raw = [np.frombuffer(r.astype(">u2").tobytes(), np.uint8).astype(np.int32) for r in img]
    out = b""
    for i, row in enumerate(raw):
        f = filters[i % len(filters)]
        up = raw[i - 1] if i else np.zeros_like(row)
        left = np.concatenate([[0, 0], row[:-2]])
        upleft = np.concatenate([[0, 0], up[:-2]])
        if f == 0:
            pred = np.zeros_like(row)
        elif f == 1:
            pred = left
        elif f == 2:
            pred = up
        else:
            p = left + up - upleft
            pa, pb, pc = np.abs(p - left), np.abs(p - up), np.abs(p - upleft)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, upleft))
        out += bytes([f]) + ((row - pred) % 256).astype(np.uint8).tobytes()

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", img.shape[1], img.shape[0], 16, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(out))
                     + chunk(b"IEND", b""))  # fmt: skip


@pytest.mark.parametrize("filters", [[1], [0, 2, 2, 1], [1, 4]], ids=["opencv-sub", "none-up-sub", "paeth"])
def test_reading_only_some_rows_matches_the_whole_image(tmp_path, filters) -> None:
    rng = np.random.default_rng(0)
    mm = rng.integers(0, 65536, (30, 23), dtype=np.uint16)
    path = tmp_path / "d.png"
    if filters == [1]:
        cv2.imwrite(str(path), mm)  # OpenCV's own writer (Sub on every row)
    else:
        _png(path, mm, filters)
    whole = load_depth(path)
    np.testing.assert_array_equal(whole, mm.astype(np.float32) / 1000.0)  # the hand-made file is a valid PNG
    # the partial decoder handles None / Sub / Up rows; Paeth rows go to OpenCV's whole decode
    assert (_png_rows(path, 5, 17) is None) == (4 in filters)
    for first, last in ((0, 0), (5, 17), (12, 29), (-4, 60)):
        part = load_depth(path, rows=(first, last))
        lo, hi = max(first, 0), min(last, 29)
        np.testing.assert_array_equal(part[lo : hi + 1], whole[lo : hi + 1])
        assert not part[:lo].any() and not part[hi + 1 :].any()
    np.save(tmp_path / "d.npy", whole)
    part = load_depth(tmp_path / "d.npy", rows=(5, 17))
    np.testing.assert_array_equal(part[5:18], whole[5:18])
    assert not part[:5].any() and not part[18:].any()


def test_depth_folder_lists_frames_in_natural_order(tmp_path) -> None:
    for i in (10, 2, 1):
        np.save(tmp_path / f"frame_{i}.npy", np.ones((2, 2)))
    (tmp_path / "notes.txt").write_text("x")
    assert [p.name for p in depth_files(tmp_path)] == ["frame_1.npy", "frame_2.npy", "frame_10.npy"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(DepthError, match="no depth images"):
        depth_files(tmp_path / "empty")
    with pytest.raises(DepthError, match="no such depth folder"):
        depth_files(tmp_path / "nope")


# ------------------------------------------------------------ ray casting --
def test_ray_capsule_hits_side_cap_and_misses() -> None:
    a = np.array([[0.0, -0.5, 3.0]])
    b = np.array([[0.0, 0.5, 3.0]])
    r = np.array([0.1])
    rays = np.array([[0.0, 0.0, 1.0], [0.0, 0.6, 3.0], [0.5, 0.0, 1.0]])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    t = ray_capsules(rays, a, b, r)
    assert t[0] == pytest.approx(2.9)  # the cylinder's front
    # through the end sphere around (0, 0.5, 3): the ray (0, 0.6, 3)/|.| passes 0.1*3/|.| off its centre
    d = rays[1]
    closest = d @ b[0]
    off = np.linalg.norm(b[0] - closest * d)
    assert t[1] == pytest.approx(closest - np.sqrt(0.01 - off**2))
    assert np.isinf(t[2])


# -------------------------------------------------------------- placement --
def _scene(rng: np.random.Generator, dist: float, yaw: float, pose_body: np.ndarray, faults: bool = True,
           girth: float = 1.0):  # fmt: skip
    """A camera ``dist`` m from a person turned by ``yaw``; their depth image (with sensor faults), noisy 2D
    detections (1.5 px) and a lifted pose with 2 cm of error per joint coordinate."""
    world = body_to_world(pose_body, yaw, (rng.uniform(-0.4, 0.4), 0.0))
    cam = looking_camera(np.array([rng.uniform(-0.5, 0.5), -dist, rng.uniform(1.3, 2.2)]), np.array([0.0, 0.0, 1.1]))
    exact = render_depth(cam, world, yaw, girth=girth)
    depth = sensor(exact, rng) if faults else exact.astype(np.float32)
    X_cam = cam.world_to_camera(world)
    px = cam.project(X_cam) + rng.normal(0.0, 1.5, (17, 2))
    kp = np.concatenate([px, np.full((17, 1), 0.9)], axis=1)
    rel = X_cam - X_cam[0] + rng.normal(0.0, 0.02, (17, 3))
    rel[0] = 0.0
    return cam, world, X_cam, depth, kp, rel


def _errors(seed: int, n: int, girth: float = 1.0, **kwargs) -> np.ndarray:
    rng = np.random.default_rng(seed)
    errors = []
    for k in range(n):
        pose = STANDING if k % 2 == 0 else working_pose()
        cam, _, X_cam, depth, kp, rel = _scene(rng, 2.0 + 2.0 * k / (n - 1), rng.uniform(0, 2 * np.pi), pose,
                                               girth=girth)  # fmt: skip
        root = root_from_depth(kp, depth, cam, rel, **kwargs)
        assert root is not None
        errors.append(np.linalg.norm(root - X_cam[0]))
    return np.array(errors)


def test_root_within_5_cm_at_2_to_4_m_with_noise_and_holes() -> None:
    errors = _errors(7, 12)
    # the target: <= 5 cm at 2-4 m (measured here: median ~2 cm; the rendered body is not the model)
    assert np.median(errors) < 0.03, errors
    assert errors.max() <= 0.05, errors


def test_a_heavier_person_than_the_model_still_places_within_5_cm() -> None:
    # trunk 20 % wider and deeper than the rendered default. With a nearly exact pose (2 cm of noise) the
    # whole torso's seven samples average the body model's mismatch out; the default, the pelvis and hips
    # only (chosen for a real lifter's pose, whose upper-torso offsets are wrong by more), does worse here:
    # median 4.7 cm, max 6.2 cm on these six scenes (3.8 cm median over 20 scenes of bench/depth_placement.py).
    errors = _errors(8, 6, girth=1.2, joints=TORSO)
    assert np.median(errors) < 0.035, errors
    assert errors.max() <= 0.05, errors
    assert np.median(_errors(8, 6, girth=1.2)) < 0.05


def test_forearms_covering_the_belly_are_accounted_for() -> None:
    rng = np.random.default_rng(3)
    cam, _, X_cam, depth, kp, rel = _scene(rng, 2.5, 0.0, working_pose(), faults=False)
    # facing the camera: the camera looks at the person's front (body +y towards the camera at -y)
    cam2, _, X2, depth2, kp2, rel2 = _scene(rng, 2.5, np.pi, working_pose(), faults=False)
    for c, X, d, k, r in ((cam, X_cam, depth, kp, rel), (cam2, X2, depth2, kp2, rel2)):
        root = root_from_depth(k, d, c, r)
        assert root is not None and np.linalg.norm(root - X[0]) < 0.04


def test_no_depth_at_the_torso_gives_none() -> None:
    rng = np.random.default_rng(1)
    cam, _, _, depth, kp, rel = _scene(rng, 3.0, 0.5, STANDING)
    assert root_from_depth(kp, np.zeros_like(depth), cam, rel) is None
    # holes exactly over the torso, depth elsewhere
    holed = depth.copy()
    u0, v0 = kp[[0, 1, 4, 7, 8, 11, 14], :2].min(0) - 8
    u1, v1 = kp[[0, 1, 4, 7, 8, 11, 14], :2].max(0) + 8
    holed[int(v0) : int(v1) + 1, int(u0) : int(u1) + 1] = 0.0
    assert root_from_depth(kp, holed, cam, rel) is None


def test_undetected_torso_joints_give_none() -> None:
    rng = np.random.default_rng(2)
    cam, _, _, depth, kp, rel = _scene(rng, 3.0, 0.0, STANDING)
    kp[[0, 1, 4, 7, 8, 11, 14], 2] = 0.0
    assert root_from_depth(kp, depth, cam, rel) is None


def test_a_sample_on_the_background_is_rejected() -> None:
    rng = np.random.default_rng(4)
    cam, _, X_cam, depth, kp, rel = _scene(rng, 3.0, 0.3, STANDING, faults=False)
    good = root_from_depth(kp, depth, cam, rel)
    # the right shoulder's detection slipped 30 px off the body: its window sees the back wall
    kp[14, 0] += 30 if kp[14, 0] > kp[0, 0] else -30
    root = root_from_depth(kp, depth, cam, rel)
    assert root is not None and good is not None
    assert np.linalg.norm(root - X_cam[0]) < 0.04


def test_world_placement_uses_the_camera_extrinsics() -> None:
    rng = np.random.default_rng(5)
    cam, world, _, depth, kp, rel = _scene(rng, 3.5, 1.0, STANDING)
    placed = place_by_depth(rel, kp, depth, cam)
    assert placed is not None and placed.shape == (17, 3)
    assert np.linalg.norm(placed[0] - world[0]) < 0.05
    root = root_from_depth(kp, depth, cam, rel)
    np.testing.assert_allclose(placed, cam.camera_to_world(root + rel))
    assert place_by_depth(rel, kp, np.zeros_like(depth), cam) is None


def test_depth_of_another_resolution_is_refused() -> None:
    rng = np.random.default_rng(6)
    cam, _, _, depth, kp, rel = _scene(rng, 3.0, 0.0, STANDING, faults=False)
    with pytest.raises(ValueError, match="not aligned"):
        root_from_depth(kp, depth[:-1], cam, rel)
    with pytest.raises(ValueError, match=r"\(17, 3\)"):
        root_from_depth(kp[:, :2], depth, cam, rel)
