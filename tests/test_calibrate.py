"""``hdt calibrate``: chessboard images rendered through a known camera -> the camera back, in a cameras file."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from hdt_service.cli import app
from hdt_service.perception.calibrate import Board, CalibrationError, calibrate, write_calibration
from hdt_service.perception.placement import pixel_ray
from hdt_service.skeleton.camera import Camera, load_cameras

BOARD = Board(9, 6, 0.025)
TRUE = Camera(id="truth", res_w=640, res_h=480, focal_length=np.array([610.0, 606.0]),
              center=np.array([327.0, 236.0]), radial=np.array([-0.12, 0.05, 0.0]))  # fmt: skip


def _rot(rx: float, ry: float, rz: float) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.array([rx, ry, rz]))
    return R


_MAPS: dict[str, tuple[np.ndarray, np.ndarray]] = {}
PAD = 120  # px around the undistorted canvas: barrel distortion looks beyond the image's own rectangle


def _distortion_maps(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """For each pixel of the (distorted) image, where it lies in the undistorted canvas (``cv2.remap`` maps)."""
    if camera.id not in _MAPS:
        uu, vv = np.meshgrid(np.arange(camera.res_w, dtype=np.float64), np.arange(camera.res_h, dtype=np.float64))
        ray = pixel_ray(camera, np.stack([uu, vv], -1))  # undistorted rays, z = 1 (hdt's distortion model)
        und = ray[..., :2] * camera.focal_length + camera.center + PAD
        _MAPS[camera.id] = (und[..., 0].astype(np.float32), und[..., 1].astype(np.float32))
    return _MAPS[camera.id]


def render_board(camera: Camera, R_bc: np.ndarray, t_bc: np.ndarray, board: Board = BOARD, pps: int = 24) -> np.ndarray:
    """Grayscale image of a chessboard whose frame is ``X_cam = R_bc P + t_bc``, through ``camera`` (distortion
    included). Square (i, j) (board x, y in squares, from -1) is black when i + j is even, so the outer square at
    the origin corner is black; a white margin of one square, gray beyond. The board texture (``pps`` pixels a
    square) goes through the plane's homography into an undistorted canvas, then through the distortion."""
    s = board.square_m
    i, j = np.meshgrid(np.arange((board.cols + 3) * pps), np.arange((board.rows + 3) * pps))
    i, j = i // pps - 2, j // pps - 2  # square indices, from -2 (the margin)
    on_board = (i >= -1) & (i <= board.cols - 1) & (j >= -1) & (j <= board.rows - 1)
    texture = np.where(on_board, np.where((i + j) % 2 == 0, 20, 235), 235).astype(np.uint8)
    # texture pixel (a, b) -> board point ((a + 0.5) / pps - 2) s  -> camera -> undistorted canvas pixel
    A = np.array([[s / pps, 0, (0.5 / pps - 2) * s], [0, s / pps, (0.5 / pps - 2) * s], [0, 0, 1.0]])
    K = np.array([[camera.focal_length[0], 0, camera.center[0] + PAD],
                  [0, camera.focal_length[1], camera.center[1] + PAD], [0, 0, 1.0]])  # fmt: skip
    Hm = K @ np.column_stack([R_bc[:, 0], R_bc[:, 1], t_bc]) @ A
    canvas = cv2.warpPerspective(texture, Hm, (camera.res_w + 2 * PAD, camera.res_h + 2 * PAD),
                                 flags=cv2.INTER_LINEAR, borderValue=120)  # fmt: skip
    mu, mv = _distortion_maps(camera)
    return cv2.remap(canvas, mu, mv, cv2.INTER_LINEAR, borderValue=120)


def _views(rng: np.random.Generator, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Board poses in front of the camera, tilted up to ~35 degrees, 0.35-0.6 m away, centred in view."""
    poses = []
    centre = np.array([(BOARD.cols - 1) / 2, (BOARD.rows - 1) / 2, 0.0]) * BOARD.square_m
    s = BOARD.square_m
    outline = np.array([[-2 * s, -2 * s, 0], [(BOARD.cols + 1) * s, -2 * s, 0], [-2 * s, (BOARD.rows + 1) * s, 0],
                        [(BOARD.cols + 1) * s, (BOARD.rows + 1) * s, 0]])  # fmt: skip
    while len(poses) < n:
        R = _rot(*rng.uniform(-0.6, 0.6, 2), rng.uniform(-0.4, 0.4))
        target = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.15, 0.15), rng.uniform(0.35, 0.6)])
        t = target - R @ centre
        px = TRUE.project(outline @ R.T + t)
        if (px >= 0).all() and (px[:, 0] < TRUE.res_w).all() and (px[:, 1] < TRUE.res_h).all():
            poses.append((R, t))  # the whole board with its margin in view
    return poses


@pytest.fixture(scope="module")
def board_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("boards")
    for k, (R, t) in enumerate(_views(np.random.default_rng(0), 10)):
        cv2.imwrite(str(d / f"view_{k}.png"), render_board(TRUE, R, t))
    cv2.imwrite(str(d / "view_99_blank.png"), np.full((480, 640), 128, np.uint8))  # no board
    return d


def test_intrinsics_are_recovered_from_rendered_boards(board_dir: Path) -> None:
    result = calibrate(board_dir, BOARD, camera_id="front", progress=False)
    cam = result.camera
    assert (cam.id, cam.res_w, cam.res_h) == ("front", 640, 480)
    np.testing.assert_allclose(cam.focal_length, TRUE.focal_length, rtol=0.005)  # within 0.5 %
    np.testing.assert_allclose(cam.center, TRUE.center, atol=2.0)  # within 2 px
    # k1 and k2 trade off against each other: check k1, and the distortion through the projection below
    assert cam.radial[0] == pytest.approx(TRUE.radial[0], abs=0.02)
    np.testing.assert_array_equal(cam.tangential, [0.0, 0.0])
    assert result.rms_px < 0.3
    assert result.skipped == ["view_99_blank.png"] and len(result.views) == 10
    # the recovered camera projects like the true one across the image (hdt's own projection)
    # (over the central 90 % of the image, where the boards were: measured 0.63 px, 1.1 px at the very corners)
    X = np.stack(np.meshgrid(np.linspace(-0.45, 0.45, 9), np.linspace(-0.34, 0.34, 7), [1.0]), -1).reshape(-1, 3)
    assert np.abs(cam.project(X) - TRUE.project(X)).max() < 0.75


def test_the_cameras_file_round_trips_and_collects_a_rig(board_dir: Path, tmp_path: Path) -> None:
    result = calibrate(board_dir, BOARD, camera_id="front", progress=False)
    out = tmp_path / "cams.json"
    write_calibration(out, result, subject="cell")
    rig = load_cameras(out)
    assert list(rig) == ["cell"] and [c.id for c in rig["cell"]] == ["front"]
    back = rig["cell"][0]
    np.testing.assert_allclose(back.focal_length, result.camera.focal_length)
    np.testing.assert_allclose(back.R_world_to_cam, np.eye(3))
    summary = json.loads(out.read_text())["calibration"]["cell/front"]
    assert summary["views_used"] == 10 and summary["skipped_no_board"] == ["view_99_blank.png"]
    # a second camera joins the file; calibrating "front" again replaces its entry
    side = calibrate(board_dir, BOARD, camera_id="side", progress=False)
    write_calibration(out, side, subject="cell")
    write_calibration(out, result, subject="cell")
    assert [c.id for c in load_cameras(out)["cell"]] == ["side", "front"]


def test_the_world_board_defines_the_world_frame(board_dir: Path, tmp_path: Path) -> None:
    # the camera 1.2 m above the floor, 0.6 m behind and to the side of a board lying on a table at (0.4, 0.3, 0.8)
    origin = np.array([0.4, 0.3, 0.8])
    centre = np.array([0.25, -0.15, 1.2])
    look = origin + np.array([0.1, 0.06, 0.0]) - centre
    fwd = look / np.linalg.norm(look)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    R = np.stack([right, np.cross(fwd, right), fwd])  # world -> camera
    M = np.diag([1.0, -1.0, -1.0])  # board frame in the world: x along the rows, z down into the table
    world_img = tmp_path / "world.png"
    cv2.imwrite(str(world_img), render_board(TRUE, R @ M, R @ (origin - centre)))
    result = calibrate(board_dir, BOARD, world_image=world_img, board_origin=tuple(origin), progress=False)
    cam = result.camera
    np.testing.assert_allclose(cam.translation, centre, atol=0.01)  # camera centre within 1 cm
    angle = np.degrees(np.arccos(np.clip((np.trace(cam.R_world_to_cam @ R.T) - 1) / 2, -1, 1)))
    assert angle < 0.5
    assert result.world_image == "world.png" and result.world_rms_px < 0.5


@pytest.mark.parametrize("reverse", [False, True])
def test_the_board_origin_is_found_from_either_side(board_dir: Path, tmp_path: Path, monkeypatch, reverse) -> None:
    """The camera on either side of the board; and OpenCV's corners in the other order (it may start at either end
    of a board: then the origin's black corner square is what tells the ends apart)."""
    import hdt_service.perception.calibrate as calib

    result = calibrate(board_dir, BOARD, progress=False)
    K = np.array([[*result.camera.focal_length[:1], 0, result.camera.center[0]],
                  [0, result.camera.focal_length[1], result.camera.center[1]], [0, 0, 1]])  # fmt: skip
    dist = np.array([result.camera.radial[0], result.camera.radial[1], 0, 0, 0])
    if reverse:
        found = calib.find_board
        monkeypatch.setattr(calib, "find_board", lambda g, b: None if (c := found(g, b)) is None else c[::-1].copy())
    mid = np.array([0.1, -0.0625, 0.0])
    for centre in (np.array([0.1, -0.6, 0.5]), np.array([0.1, 0.5, 0.5]), np.array([0.7, -0.06, 0.5])):
        fwd = (mid - centre) / np.linalg.norm(mid - centre)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        R = np.stack([right, np.cross(fwd, right), fwd])
        img = render_board(TRUE, R @ np.diag([1.0, -1.0, -1.0]), R @ -centre)
        R_got, centre_got, rms = calib.world_pose(img, BOARD, K, dist, np.zeros(3))
        np.testing.assert_allclose(centre_got, centre, atol=0.01)
        np.testing.assert_allclose(R_got, R, atol=0.01)
        assert rms < 0.5


def test_a_symmetric_board_cannot_define_the_world(tmp_path: Path) -> None:
    sym = Board(8, 6, 0.025)
    for k, (R, t) in enumerate(_views(np.random.default_rng(1), 4)):
        cv2.imwrite(str(tmp_path / f"v{k}.png"), render_board(TRUE, R, t, board=sym))
    assert len(calibrate(tmp_path, sym, progress=False).views) == 4
    with pytest.raises(CalibrationError, match="turned by 180 degrees"):
        calibrate(tmp_path, sym, world_image=tmp_path / "v0.png", progress=False)


def test_folders_without_boards_are_refused(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="no images"):
        calibrate(tmp_path, BOARD, progress=False)
    for k in range(4):
        cv2.imwrite(str(tmp_path / f"blank{k}.png"), np.full((120, 160), 30 * k, np.uint8))
    with pytest.raises(CalibrationError, match=r"found a 9x6 board \(inner corners\) in 0 of 4 images"):
        calibrate(tmp_path, BOARD, progress=False)
    with pytest.raises(CalibrationError, match="no such folder"):
        calibrate(tmp_path / "nope", BOARD, progress=False)


def test_mixed_image_sizes_are_refused(board_dir: Path, tmp_path: Path) -> None:
    for p in sorted(board_dir.glob("view_[0-3].png")):
        (tmp_path / p.name).write_bytes(p.read_bytes())
    cv2.imwrite(str(tmp_path / "view_9.png"), np.zeros((240, 320), np.uint8))
    with pytest.raises(CalibrationError, match="one camera, one image size"):
        calibrate(tmp_path, BOARD, progress=False)


@pytest.mark.parametrize(("text", "square"), [("9", 0.025), ("9x2", 0.025), ("ninexsix", 0.025), ("9x6", -1.0)])
def test_bad_board_specs_are_refused(text: str, square: float) -> None:
    with pytest.raises(CalibrationError):
        Board.parse(text, square)


def test_the_command_writes_the_file_and_errors_are_one_line(board_dir: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "cams.json"
    r = runner.invoke(app, ["calibrate", "--images", str(board_dir), "--board", "9x6", "--square", "0.025",
                            "--out", str(out), "--id", "front"])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "calibrated front from 10 of 11 images (no board in: view_99_blank.png)" in r.output
    assert load_cameras(out)["rig"][0].id == "front"
    empty = tmp_path / "empty"
    empty.mkdir()
    cv2.imwrite(str(empty / "a.png"), np.zeros((50, 50), np.uint8))
    r = runner.invoke(app, ["calibrate", "--images", str(empty), "--out", str(tmp_path / "x.json")])
    assert r.exit_code == 1
    assert r.output.strip().splitlines()[-1].startswith("error: hdt calibrate: ")
    assert not (tmp_path / "x.json").exists()
    r = runner.invoke(app, ["calibrate", "--images", str(board_dir), "--board", "9by6"])
    assert r.exit_code == 2 and "error: --board/--square" in r.output


def test_the_command_with_a_world_image_draws_the_world_axes(board_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "cams.json"
    r = CliRunner().invoke(app, ["calibrate", "--images", str(board_dir), "--out", str(out), "--world-image",
                                 "view_0.png", "--board-origin", "1,2,0"])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "world from view_0.png" in r.output and (tmp_path / "cams.world.png").is_file()
    cam = load_cameras(out)["rig"][0]
    # the world origin (1, 2, 0) lands on the pixel of the board's origin corner (the one at its black corner square)
    _, t = _views(np.random.default_rng(0), 10)[0]  # view_0's board pose: its origin corner at t, camera frame
    assert np.linalg.norm(cam.project_world(np.array([1.0, 2.0, 0.0])) - TRUE.project(t)) < 1.0
    r = CliRunner().invoke(app, ["calibrate", "--images", str(board_dir), "--out", str(out), "--board-origin", "1,2"])
    assert r.exit_code == 2 and "--board-origin" in r.output
