"""The live detector: MediaPipe's 33 landmarks -> H36M-17, the frame source, and ``hdt-detect`` end to end.

The mapping, frames and command-line checks run in the main environment (no mediapipe). The end-to-end
tests need ``.venv-detector`` (``make detector``) and skip without it: they run ``hdt-detect --video`` on
videos made here, one of a real photograph of a person (matplotlib's sample portrait of Grace Hopper), and
receive its keypoints over a real Zenoh session.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from hdt_service.perception.detector.cli import keypoints_message
from hdt_service.perception.detector.frames import FrameSourceError, frames, open_capture
from hdt_service.perception.detector.mapping import MEDIAPIPE33, landmarks_to_h36m
from hdt_service.skeleton.layouts import H36M17
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus, Delivery
from hdt_service.twin.testing import child_env, free_tcp_port, hub_settings, wait_for

REPO = Path(__file__).resolve().parents[1]
DETECT = REPO / ".venv-detector" / "bin" / "hdt-detect"
needs_detector = pytest.mark.skipif(
    not DETECT.exists(), reason="needs .venv-detector (build it with `make detector`: mediapipe, ~3 min, ~1 GB)"
)
MP = {n: i for i, n in enumerate(MEDIAPIPE33)}
J = H36M17.index


# ---------------------------------------------------------------- mapping --
def _landmarks(rng: np.random.Generator) -> np.ndarray:
    """33 landmarks (x, y in [0.1, 0.9] of the image, z, visibility in [0.5, 1])."""
    lm = np.zeros((33, 4))
    lm[:, :2] = rng.uniform(0.1, 0.9, (33, 2))
    lm[:, 2] = rng.normal(size=33)
    lm[:, 3] = rng.uniform(0.5, 1.0, 33)
    return lm


def test_derived_joints_follow_the_coco_convention() -> None:
    lm = _landmarks(np.random.default_rng(0))
    W, H = 640, 480
    px = lm[:, :2] * [W, H]
    kp = landmarks_to_h36m(lm, W, H)
    assert kp.shape == (17, 3)
    hips = (px[MP["left_hip"]] + px[MP["right_hip"]]) / 2
    shoulders = (px[MP["left_shoulder"]] + px[MP["right_shoulder"]]) / 2
    np.testing.assert_allclose(kp[J("pelvis"), :2], hips)
    np.testing.assert_allclose(kp[J("thorax"), :2], shoulders)
    np.testing.assert_allclose(kp[J("spine"), :2], (hips + shoulders) / 2)
    np.testing.assert_allclose(kp[J("neck"), :2], px[MP["nose"]])
    np.testing.assert_allclose(kp[J("head"), :2], (px[MP["left_eye"]] + px[MP["right_eye"]]) / 2)
    vis = lm[:, 3]
    assert kp[J("pelvis"), 2] == pytest.approx(min(vis[MP["left_hip"]], vis[MP["right_hip"]]))
    assert kp[J("spine"), 2] == pytest.approx(vis[[MP["left_hip"], MP["right_hip"], MP["left_shoulder"],
                                                   MP["right_shoulder"]]].min())  # fmt: skip


@pytest.mark.parametrize("side", ["left", "right"])
def test_limbs_keep_the_persons_side(side: str) -> None:
    lm = _landmarks(np.random.default_rng(1))
    kp = landmarks_to_h36m(lm, 1000, 1000)
    short = side[0]
    for limb in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
        np.testing.assert_allclose(kp[J(f"{short}_{limb}"), :2], lm[MP[f"{side}_{limb}"], :2] * 1000)
        assert kp[J(f"{short}_{limb}"), 2] == pytest.approx(lm[MP[f"{side}_{limb}"], 3])


def test_landmarks_outside_the_image_or_not_finite_are_missing() -> None:
    lm = _landmarks(np.random.default_rng(2))
    lm[MP["left_ankle"], 1] = 1.3  # below the image: MediaPipe extrapolates
    lm[MP["right_wrist"], 0] = np.nan
    lm[MP["left_eye"], 3] = 0.0  # visibility 0: the head (mid eyes) goes too
    kp = landmarks_to_h36m(lm, 640, 480)
    for j in ("l_ankle", "r_wrist", "head"):
        np.testing.assert_array_equal(kp[J(j)], [0.0, 0.0, 0.0])
    assert (kp[[J("pelvis"), J("r_ankle"), J("l_wrist")], 2] > 0).all()


def test_pixel_landmarks_and_three_columns_are_accepted() -> None:
    lm = _landmarks(np.random.default_rng(3))
    a = landmarks_to_h36m(lm, 640, 480)
    px = np.concatenate([lm[:, :2] * [640, 480], lm[:, 3:]], axis=1)
    np.testing.assert_allclose(landmarks_to_h36m(px, 640, 480, normalized=False), a)


def test_wrong_landmark_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match=r"\(33, 3\)"):
        landmarks_to_h36m(np.zeros((17, 3)), 640, 480)
    with pytest.raises(ValueError, match="image size"):
        landmarks_to_h36m(np.zeros((33, 3)), 0, 480)


def test_a_detection_becomes_a_valid_keypoints2d_message() -> None:
    kp = landmarks_to_h36m(_landmarks(np.random.default_rng(4)), 640, 480)
    msg = keypoints_message(kp, t_ns=1_700_000_000_000_000_000, seq=3, track="0", camera="cam0", res_w=640, res_h=480)
    back = s.decode(s.encode(msg), s.Keypoints2D)
    assert back.frame == "camera:cam0" and back.seq == 3 and back.layout == "h36m17"
    np.testing.assert_allclose(np.array(back.keypoints), kp[:, :2])
    np.testing.assert_allclose(back.confidence, kp[:, 2])


# ----------------------------------------------------------------- frames --
def _video(path: Path, images: list[np.ndarray], fps: float = 25.0) -> Path:
    h, w = images[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert writer.isOpened()
    for img in images:
        writer.write(img)
    writer.release()
    return path


def test_video_frames_are_paced_and_strictly_timestamped(tmp_path: Path) -> None:
    video = _video(tmp_path / "v.avi", [np.full((48, 64, 3), 10 * i, np.uint8) for i in range(10)], fps=50)
    cap = open_capture(video=video)
    t0 = time.monotonic()
    got = list(frames(cap, live=False))
    elapsed = time.monotonic() - t0
    cap.release()
    assert [f.index for f in got] == list(range(10))
    dt = np.diff([f.t_ns for f in got])
    np.testing.assert_allclose(dt, 20_000_000, atol=1)  # 1 / 50 s, from the file's own rate
    assert elapsed >= 0.17  # nine frame intervals of 20 ms
    assert got[0].image.shape == (48, 64, 3)


def test_unpaced_frames_and_max_frames(tmp_path: Path) -> None:
    video = _video(tmp_path / "v.avi", [np.zeros((48, 64, 3), np.uint8)] * 6)
    cap = open_capture(video=video)
    got = list(frames(cap, live=False, fps=0, max_frames=4))
    cap.release()
    assert len(got) == 4 and all(b.t_ns > a.t_ns for a, b in itertools.pairwise(got))


def test_live_frames_carry_their_grab_time(tmp_path: Path) -> None:
    video = _video(tmp_path / "v.avi", [np.zeros((48, 64, 3), np.uint8)] * 5, fps=2)
    cap = open_capture(video=video)
    before = time.time_ns()
    t0 = time.monotonic()
    got = list(frames(cap, live=True))  # as a camera: no pacing, the wall clock at each grab
    cap.release()
    assert time.monotonic() - t0 < 1.5  # not paced at the file's 2 Hz
    assert len(got) == 5 and before <= got[0].t_ns <= time.time_ns()
    assert all(b.t_ns > a.t_ns for a, b in itertools.pairwise(got))


def test_stop_ends_a_paced_video_early(tmp_path: Path) -> None:
    video = _video(tmp_path / "v.avi", [np.zeros((48, 64, 3), np.uint8)] * 30, fps=2)
    stop = threading.Event()
    cap = open_capture(video=video)
    threading.Timer(0.3, stop.set).start()
    t0 = time.monotonic()
    got = list(frames(cap, live=False, stop=stop))
    cap.release()
    assert len(got) == 1 and time.monotonic() - t0 < 2.0


def test_missing_and_unreadable_videos_are_refused(tmp_path: Path) -> None:
    with pytest.raises(FrameSourceError, match="no such video file"):
        open_capture(video=tmp_path / "none.mp4")
    (tmp_path / "junk.mp4").write_bytes(b"not a video at all")
    with pytest.raises(FrameSourceError, match=r"junk\.mp4"):
        cap = open_capture(video=tmp_path / "junk.mp4")
        list(frames(cap, live=False, fps=0, what=str(tmp_path / "junk.mp4")))


# ------------------------------------------------------------ the command --
def _detect(*args: str, env: dict[str, str] | None = None, exe: list[str] | None = None,
            timeout: float = 180) -> subprocess.CompletedProcess:  # fmt: skip
    cmd = exe or [sys.executable, "-m", "hdt_service.perception.detector.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=timeout, env=env)


def test_usage_errors_are_one_line() -> None:
    for args in (["--video", "a.mp4", "--camera", "0"], [], ["--video", "a.mp4", "--track", "a/b"],
                 ["--video", "a.mp4", "--fps", "-1"], ["--video", "a.mp4", "--connect", "localhost"]):  # fmt: skip
        r = _detect(*args)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), (args, r.stderr)


@pytest.mark.skipif(
    subprocess.run([sys.executable, "-c", "import mediapipe"], capture_output=True).returncode == 0,
    reason="mediapipe is importable in this environment",
)
def test_without_mediapipe_the_command_says_where_it_runs(tmp_path: Path) -> None:
    video = _video(tmp_path / "v.avi", [np.zeros((48, 64, 3), np.uint8)] * 2)
    r = _detect("--video", str(video), "--wait", "0")
    assert r.returncode == 1
    assert "error: mediapipe is not installed" in r.stderr and "make detector" in r.stderr


def _portrait() -> np.ndarray:
    import matplotlib

    img = cv2.imread(str(Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg"))
    assert img is not None
    return img


def _run_detector(video: Path, port: int, *args: str) -> tuple[subprocess.CompletedProcess, list[Delivery], dict]:
    got: list[Delivery] = []
    with Bus(hub_settings(port, cell="det"), service="test", hub=True) as bus:
        sub = bus.subscribe(bus.keys.humans, got.append)
        env = child_env(port, listen=False, extra={"HDT_CELL": "det"})
        r = _detect("--video", str(video), "--camera-id", "front", *args, env=env, exe=[str(DETECT)])
        wait_for(lambda: sub.stats()["received"] >= len(got), 5)
        sub.wait_idle()
        stats = sub.stats()
    return r, got, stats


@needs_detector
def test_detector_publishes_the_person_of_a_real_video(tmp_path: Path) -> None:
    img = _portrait()
    # the portrait drifting 2 px right per frame, 12 frames
    images = [np.roll(img, 2 * i, axis=1) for i in range(12)]
    video = _video(tmp_path / "hopper.avi", images, fps=25)
    r, got, stats = _run_detector(video, free_tcp_port(), "--fps", "0")
    assert r.returncode == 0, r.stderr[-2000:]
    assert stats["valid"] == stats["received"] == len(got) >= 10, stats  # MediaPipe finds her in (nearly) every frame
    msgs = [d.message for d in got]
    assert all(isinstance(m, s.Keypoints2D) for m in msgs)
    assert {d.key for d in got} == {"hdt/det/human/0/keypoints2d"}
    assert [m.seq for m in msgs] == list(range(len(msgs)))
    assert all(b.t_ns > a.t_ns for a, b in itertools.pairwise(msgs))
    m = msgs[0]
    assert (m.frame, m.camera, m.res_w, m.res_h) == ("camera:front", "front", img.shape[1], img.shape[0])
    kp = np.array(m.keypoints)
    conf = np.array(m.confidence)
    # a head-and-shoulders portrait: nose, eyes and shoulders seen, hips below the frame missing
    for j in ("neck", "head", "l_shoulder", "r_shoulder", "thorax"):
        assert conf[J(j)] > 0.5, (j, conf)
    assert conf[J("pelvis")] == 0.0 and tuple(kp[J("pelvis")]) == (0.0, 0.0)
    # her left shoulder is on the image's right (she faces the camera); the nose sits above the thorax
    assert kp[J("l_shoulder"), 0] > kp[J("r_shoulder"), 0]
    assert kp[J("neck"), 1] < kp[J("thorax"), 1]
    # the nose follows the drift: 22 px from the first frame to the last
    drift = np.array(msgs[-1].keypoints)[J("neck"), 0] - kp[J("neck"), 0]
    assert 14 < drift < 30, drift
    assert f"{len(msgs)} published" in r.stderr


@needs_detector
def test_detector_on_a_video_without_people_publishes_nothing_and_exits(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    video = _video(tmp_path / "empty.avi", [rng.integers(0, 255, (120, 160, 3), dtype=np.uint8) for _ in range(5)])
    r, got, stats = _run_detector(video, free_tcp_port(), "--fps", "0", "--wait", "0.5")
    assert r.returncode == 0, r.stderr[-2000:]
    assert got == [] and stats["received"] == 0
    assert "5 frames, 0 with a person, 0 published" in r.stderr


@needs_detector
def test_detector_refuses_a_video_it_cannot_read(tmp_path: Path) -> None:
    (tmp_path / "junk.mp4").write_bytes(b"not a video")
    r = _detect("--video", str(tmp_path / "junk.mp4"), "--wait", "0", exe=[str(DETECT)],
                env=child_env(free_tcp_port(), listen=False))  # fmt: skip
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1].startswith("error: ") and "junk.mp4" in r.stderr


def test_the_detector_imports_neither_torch_nor_the_lifter() -> None:
    code = ("import sys, hdt_service.perception.detector.cli, hdt_service.perception.detector.pose; "
            "bad = [m for m in sys.modules if m == 'torch' or m.startswith(('hdt_service.perception.lifter', "
            "'hdt_service.services'))]; print(bad); sys.exit(1 if bad else 0)")  # fmt: skip
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


@needs_detector
def test_the_perception_service_lifts_what_the_detector_publishes(tmp_path: Path) -> None:
    """hdt-detect -> bus -> ``hdt serve perception --source bus`` (the service on its own bus, as it runs)."""
    from hdt_service.perception.lifter.registry import load_lifter
    from hdt_service.services.perception import PerceptionConfig, PerceptionService, PerceptionSettings
    from hdt_service.skeleton.camera import Camera
    from hdt_service.twin.testing import node_settings

    img = _portrait()
    video = _video(tmp_path / "hopper.avi", [np.roll(img, 2 * i, axis=1) for i in range(8)], fps=25)
    h, w = img.shape[:2]
    cam = Camera(id="front", res_w=w, res_h=h, focal_length=np.array([600.0, 600.0]), center=np.array([w / 2, h / 2]),
                 translation=np.array([0.0, -3.0, 1.5]))  # fmt: skip
    lifter = load_lifter("mlp")  # the shipped frame MLP: a person-sized pose, so reprojection can place it
    port = free_tcp_port()
    skeletons: list[Delivery] = []
    with Bus(hub_settings(port, cell="det"), service="test", hub=True) as hub:
        sub = hub.subscribe(hub.keys.skeletons, skeletons.append, expected=s.Skeleton)
        settings = node_settings(port, cell="det").extend(
            PerceptionSettings, perception=PerceptionConfig(source="bus", min_joints=3, flush_after_s=5.0))
        stop = threading.Event()
        with Bus(settings, service="perception") as bus:
            svc = PerceptionService(settings, bus, lifter=lifter, cameras={"front": cam})
            runner = threading.Thread(target=svc.run, args=(stop,), daemon=True)
            runner.start()
            try:
                env = child_env(port, listen=False, extra={"HDT_CELL": "det"})
                r = _detect("--video", str(video), "--camera-id", "front", "--fps", "0", env=env, exe=[str(DETECT)])
                assert r.returncode == 0, r.stderr[-2000:]
                published = int(r.stderr.split(" with a person, ")[1].split(" published")[0])
                assert published >= 6
                assert wait_for(lambda: len(skeletons) >= published, 30), (len(skeletons), svc.stats())
            finally:
                stop.set()
                runner.join(timeout=10)
                svc.close()
        sub.wait_idle()
    assert {d.key for d in skeletons} == {"hdt/det/human/0/skeleton"}
    sk = [d.message for d in skeletons]
    assert all(m.source == "perception" and m.camera == "front" and m.frame == "world" for m in sk)
    assert all(b.t_ns > a.t_ns for a, b in itertools.pairwise(sk))
    # a head-and-shoulders portrait 600 px tall through f = 600 px: the person is well under 2 m from the camera
    assert all(0.3 < np.linalg.norm(m.joints_array()[8] - cam.translation) < 2.0 for m in sk)
