"""Camera calibration from chessboard images (OpenCV), written as an hdt cameras file.

``hdt calibrate --images DIR --board 9x6 --square 0.025 [--out CAMS.json]``:

* **Board.** ``9x6`` counts the *inner* corners (columns x rows), as OpenCV's
  ``patternSize`` does (a 10 x 7-square board); ``--square`` is a square's side
  in metres.
* **Intrinsics.** Every image of ``DIR`` (``png``, ``jpg``, ``jpeg``, ``bmp``,
  ``tif``, ``tiff``; natural name order) is searched for the board
  (``findChessboardCorners``, refined by ``cornerSubPix``); images without one are
  skipped and named. At least :data:`MIN_VIEWS` views are needed, all of one
  size. ``calibrateCamera`` fits fx, fy, cx, cy and the radial distortion k1, k2
  (k3 too with ``fit_k3``). Tangential distortion is fixed at 0: OpenCV's
  tangential model and Human3.6M's (the one hdt's :class:`~hdt_service.skeleton.camera.Camera`
  projects with) differ, and their radial terms are the same, so a radial-only
  fit means the same camera in both.
* **Extrinsics.** Without ``world_image`` the camera frame is the world
  (``R_world_to_cam`` = identity, ``translation_m`` = 0): set them yourself or
  calibrate again with a world image. With ``world_image`` (a file of ``DIR`` or
  any other image from this camera, taken where it is mounted) the board in that
  image *defines the world*: it lies flat and face up, its origin corner is at
  ``board_origin`` (world metres), world x runs along its first row of corners,
  world z points up out of it. The origin is the inner corner next to one of
  the board's two *black* corner squares, the one from which the rows of
  ``cols`` corners run along x; on a ``9x6`` board that is unambiguous because the
  board looks different turned by 180 degrees (boards with an even sum of
  counts, e.g. ``8x6``, do not, and are refused for it). A preview with the world
  axes drawn is written beside the cameras file (``<out>.world.png``) to check it.
* **Output.** The cameras file of :mod:`hdt_service.skeleton.camera`: the camera
  goes into ``subjects[subject].cameras``; an existing file keeps its other
  cameras (an entry with the same id is replaced), so one file collects a rig.
  The fit's figures (RMS reprojection error, views used and skipped) go to the
  file's top-level ``calibration`` object, which camera readers ignore.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from hdt_service.skeleton.camera import Camera, CameraFileError, load_cameras, save_cameras

MIN_VIEWS = 3
"""Fewest board views ``calibrate`` accepts (OpenCV's fit is underdetermined below; 10-20 varied views are good)."""

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")

# board z (into the board, away from a camera that sees its face) -> world z up; x stays, y flips
BOARD_TO_WORLD = np.diag([1.0, -1.0, -1.0])


class CalibrationError(ValueError):
    """Calibration cannot be done from these images or arguments; the message says why."""


@dataclass(frozen=True)
class Board:
    """A chessboard: ``cols`` x ``rows`` inner corners, ``square_m`` metres a side."""

    cols: int
    rows: int
    square_m: float

    @classmethod
    def parse(cls, text: str, square_m: float) -> Board:
        """``"9x6"`` (inner corners, columns x rows) and the square size in metres."""
        m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
        if not m:
            raise CalibrationError(f"board must be COLSxROWS inner corners, e.g. 9x6; got {text!r}")
        cols, rows = int(m.group(1)), int(m.group(2))
        if cols < 3 or rows < 3:
            raise CalibrationError(f"board {cols}x{rows}: needs at least 3x3 inner corners")
        if not (np.isfinite(square_m) and 0 < square_m < 10):
            raise CalibrationError(f"square must be a side length in metres (0 < square < 10), got {square_m}")
        return cls(cols, rows, float(square_m))

    @property
    def pattern(self) -> tuple[int, int]:
        return (self.cols, self.rows)

    def object_points(self) -> np.ndarray:
        """``(cols * rows, 3)`` float32 corner positions in the board frame, metres, OpenCV's order (row by row)."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], axis=1).astype(np.float32) * self.square_m

    @property
    def symmetric(self) -> bool:
        """True when the board looks the same turned by 180 degrees (its origin corner is then ambiguous)."""
        return (self.cols + self.rows) % 2 == 0


@dataclass
class Calibration:
    """The result: the camera and the fit's figures (pixels)."""

    camera: Camera
    rms_px: float
    views: dict[str, float]
    """RMS reprojection error per image used."""
    skipped: list[str] = field(default_factory=list)
    """Images without a (complete) board."""
    world_image: str | None = None
    world_rms_px: float | None = None

    def summary(self) -> dict[str, Any]:
        """The cameras file's ``calibration`` entry of this camera."""
        out: dict[str, Any] = {
            "rms_reprojection_px": round(self.rms_px, 4),
            "views_used": len(self.views),
            "per_view_rms_px": {k: round(v, 4) for k, v in self.views.items()},
            "skipped_no_board": self.skipped,
            "tangential_distortion": "fixed at 0 (OpenCV's model differs from Human3.6M's)",
        }
        if self.world_image is not None:
            out["world_image"] = self.world_image
            out["world_rms_px"] = round(float(self.world_rms_px or 0.0), 4)
        return out


def _natural_key(path: Path) -> list[object]:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]


def calibration_images(directory: str | Path) -> list[Path]:
    """The images of ``directory`` in natural name order; :class:`CalibrationError` if none."""
    directory = Path(directory)
    if not directory.is_dir():
        raise CalibrationError(f"{directory}: no such folder")
    files = sorted((p for p in directory.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                   key=_natural_key)  # fmt: skip
    if not files:
        raise CalibrationError(f"{directory}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def _gray(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise CalibrationError(f"{path}: not a readable image")
    return img


def find_board(gray: np.ndarray, board: Board) -> np.ndarray | None:
    """``(cols * rows, 2)`` float32 sub-pixel corners of ``board`` in a grayscale image (OpenCV's order), or None."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    found, corners = cv2.findChessboardCorners(gray, board.pattern, flags=flags)
    if not found or corners is None or len(corners) != board.cols * board.rows:
        return None
    # the refinement window: about a third of a square's side in pixels (11 px at most, OpenCV's usual)
    grid = corners.reshape(board.rows, board.cols, 2)
    side = float(np.median(np.linalg.norm(np.diff(grid, axis=1), axis=2)))
    win = int(np.clip(side / 3, 2, 11))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    corners = cv2.cornerSubPix(gray, corners, (win, win), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(np.float32)


def _camera(ident: str, size: tuple[int, int], K: np.ndarray, dist: np.ndarray, R: np.ndarray, C: np.ndarray) -> Camera:
    d = np.zeros(5)
    d[: min(5, dist.size)] = dist.ravel()[:5]
    return Camera(
        id=ident, res_w=size[0], res_h=size[1],
        focal_length=np.array([K[0, 0], K[1, 1]]), center=np.array([K[0, 2], K[1, 2]]),
        radial=np.array([d[0], d[1], d[4]]), tangential=np.zeros(2),
        R_world_to_cam=R, translation=C,
    )  # fmt: skip


def _board_is_the_right_way_round(gray: np.ndarray, corners: np.ndarray, board: Board, K: np.ndarray,
                                  dist: np.ndarray, rvec: np.ndarray, tvec: np.ndarray) -> bool:  # fmt: skip
    """Whether the outer square at corner 0 is darker than its neighbour along the first row (black origin)."""
    s = board.square_m
    pts = np.array([[-0.5 * s, -0.5 * s, 0.0], [0.5 * s, -0.5 * s, 0.0]], dtype=np.float32)
    px, _ = cv2.projectPoints(pts, rvec, tvec, K, dist)
    vals = []
    for u, v in px.reshape(-1, 2):
        c, r = round(float(u)), round(float(v))
        if not (0 <= c < gray.shape[1] and 0 <= r < gray.shape[0]):
            raise CalibrationError("the board's corner squares are outside the world image: show the whole board")
        vals.append(float(np.median(gray[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2])))
    return vals[0] < vals[1]


def world_pose(gray: np.ndarray, board: Board, K: np.ndarray, dist: np.ndarray,
               board_origin: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:  # fmt: skip
    """``(R_world_to_cam, camera centre in the world, RMS px)`` from a board lying face up at ``board_origin``."""
    if board.symmetric:
        raise CalibrationError(
            f"board {board.cols}x{board.rows} looks the same turned by 180 degrees, so its origin corner is "
            "ambiguous: use a board with one odd and one even count (e.g. 9x6) for the world image"
        )
    corners = find_board(gray, board)
    if corners is None:
        raise CalibrationError("no complete board found in the world image")
    obj = board.object_points()
    for attempt in range(2):
        ok, rvec, tvec = cv2.solvePnP(obj, corners, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise CalibrationError("cannot solve the world image's board pose")
        if _board_is_the_right_way_round(gray, corners, board, K, dist, rvec, tvec) or attempt == 1:
            break
        corners = corners[::-1].copy()  # OpenCV started at the white end: the same board, turned by 180 degrees
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - corners) ** 2, axis=1))))
    R_bc, _ = cv2.Rodrigues(rvec)
    # X_cam = R_bc P_board + t, P_board = M (P_world - origin)  =>  R = R_bc M, centre = origin - R^T t
    R = R_bc @ BOARD_TO_WORLD
    centre = np.asarray(board_origin, dtype=np.float64) - R.T @ tvec.ravel()
    return R, centre, rms


def calibrate(
    images: str | Path,
    board: Board,
    *,
    camera_id: str = "cam0",
    fit_k3: bool = False,
    world_image: str | Path | None = None,
    board_origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    progress: bool = True,
) -> Calibration:
    """Calibrate one camera from the chessboard images in ``images`` (see the module docstring).

    Raises:
        CalibrationError: no images, mixed sizes, fewer than :data:`MIN_VIEWS` boards, a bad world image.
    """
    files = calibration_images(images)
    obj = board.object_points()
    object_points, image_points, used, skipped = [], [], [], []
    size: tuple[int, int] | None = None
    for path in tqdm(files, desc="finding boards", unit="image", disable=not progress):
        gray = _gray(path)
        here = (gray.shape[1], gray.shape[0])
        if size is None:
            size = here
        elif here != size:
            raise CalibrationError(f"{path}: {here[0]}x{here[1]} pixels, the other images are {size[0]}x{size[1]}: "
                                   "one camera, one image size")  # fmt: skip
        corners = find_board(gray, board)
        if corners is None:
            skipped.append(path.name)
            continue
        object_points.append(obj)
        image_points.append(corners)
        used.append(path.name)
    if len(used) < MIN_VIEWS:
        raise CalibrationError(
            f"{images}: found a {board.cols}x{board.rows} board (inner corners) in {len(used)} of {len(files)} "
            f"images; need at least {MIN_VIEWS} (check --board: it counts inner corners, columns x rows)"
        )
    assert size is not None
    flags = cv2.CALIB_ZERO_TANGENT_DIST | (0 if fit_k3 else cv2.CALIB_FIX_K3)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-9)
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(object_points, image_points, size, None, None,
                                                     flags=flags, criteria=criteria)  # fmt: skip
    views = {}
    for name, o, ip, rv, tv in zip(used, object_points, image_points, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(o, rv, tv, K, dist)
        views[name] = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - ip) ** 2, axis=1))))
    R, centre = np.eye(3), np.zeros(3)
    world_name, world_rms = None, None
    if world_image is not None:
        wpath = Path(world_image)
        if not wpath.is_file() and (Path(images) / wpath).is_file():
            wpath = Path(images) / wpath
        if not wpath.is_file():
            raise CalibrationError(f"world image {world_image}: no such file")
        wgray = _gray(wpath)
        if (wgray.shape[1], wgray.shape[0]) != size:
            raise CalibrationError(f"world image {wpath}: {wgray.shape[1]}x{wgray.shape[0]} pixels, the "
                                   f"calibration images are {size[0]}x{size[1]}")  # fmt: skip
        try:
            R, centre, world_rms = world_pose(wgray, board, K, dist, np.asarray(board_origin, dtype=np.float64))
        except CalibrationError as e:
            raise CalibrationError(f"world image {wpath}: {e}") from None
        world_name = wpath.name
    cam = _camera(camera_id, size, K, dist, R, centre)
    return Calibration(camera=cam, rms_px=float(rms), views=views, skipped=skipped, world_image=world_name,
                       world_rms_px=world_rms)  # fmt: skip


def write_calibration(path: str | Path, result: Calibration, subject: str = "rig") -> None:
    """Write (or merge into) the cameras file ``path``: ``result.camera`` replaces the entry with its id."""
    path = Path(path)
    rig: dict[str, list[Camera]] = {}
    extra: dict[str, Any] = {}
    if path.exists():
        try:
            rig = dict(load_cameras(path))
            extra = {k: v for k, v in json.loads(path.read_text(encoding="utf-8")).items() if k != "subjects"}
        except CameraFileError as e:
            raise CalibrationError(f"{path} exists and is not a cameras file ({e}); choose another --out") from None
    cams = [c for c in rig.get(subject, []) if c.id != result.camera.id]
    rig[subject] = [*cams, result.camera]
    calib = extra.get("calibration") if isinstance(extra.get("calibration"), dict) else {}
    calib[f"{subject}/{result.camera.id}"] = result.summary()
    extra["calibration"] = calib
    save_cameras(path, rig, extra=extra)


def draw_world_axes(image_path: str | Path, camera: Camera, out_path: str | Path, length_m: float) -> None:
    """Write ``image_path`` with the world axes drawn at the origin (x red, y green, z blue), to check the frame."""
    img = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
    if img is None:
        raise CalibrationError(f"{image_path}: not a readable image")
    K = np.array([[camera.focal_length[0], 0, camera.center[0]], [0, camera.focal_length[1], camera.center[1]],
                  [0, 0, 1]])  # fmt: skip
    dist = np.array([camera.radial[0], camera.radial[1], 0.0, 0.0, camera.radial[2]])
    rvec, _ = cv2.Rodrigues(camera.R_world_to_cam)
    tvec = -camera.R_world_to_cam @ camera.translation
    cv2.drawFrameAxes(img, K, dist, rvec, tvec, length_m, 3)
    cv2.imwrite(str(out_path), img)
