"""``hdt serve perception`` on detector files: tracks, missing joints, refusals, depth, and the real process.

The end-to-end test runs ``hdt serve perception --source openpose:DIR`` as its own process over real
Zenoh, with this test's plain zenoh session (no hdt code on the receiving side) validating every
message against the exported JSON Schemas.
"""

from __future__ import annotations

import json
import threading
import time
from collections import defaultdict

import jsonschema
import numpy as np
import pytest
import zenoh

from hdt_service.perception.lifter.lifter import Lifter
from hdt_service.perception.sources import OpenPoseFolder, SourceFrame, write_openpose_folder
from hdt_service.services.perception import PerceptionConfig, PerceptionService, PerceptionSettings
from hdt_service.sim.human.placement import standing_skeleton
from hdt_service.skeleton import h36m_cameras, save_cameras
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.schema_export import DEFAULT_OUT
from hdt_service.twin.testing import child_env, endpoint, free_tcp_port, hub_settings, node_settings, spawn, wait_for

CAM = h36m_cameras()["S9"][0]
L_WRIST = 13
HEAD = 10


@pytest.fixture(scope="module")
def mlp() -> Lifter:
    """The shipped per-frame MLP: small and quick to load, and its poses are metric, so they place."""
    from hdt_service.perception.lifter.registry import load_lifter

    return load_lifter("mlp")


@pytest.fixture(scope="module")
def default_lifter() -> Lifter:
    """The lifter perception runs by default (``ac-hpe``, causal stream)."""
    from hdt_service.perception.lifter.registry import load_lifter

    return load_lifter()


def _person_px(x_m: float, y_m: float = 0.0) -> np.ndarray:
    """``(17, 3)`` pixels + confidence 1 of a standing person at world (x, y) seen by ``CAM``."""
    world = standing_skeleton(stand_xy=np.array([x_m, y_m]))
    return np.concatenate([CAM.project_world(world), np.ones((17, 1))], axis=1)


class _Collector:
    """A hub-side subscriber of every human key (skeletons and keypoints2d), by track."""

    def __init__(self, hub: Bus) -> None:
        self.lock = threading.Lock()
        self.skeletons: dict[str, list[s.Skeleton]] = defaultdict(list)
        self.keypoints: dict[str, list[s.Keypoints2D]] = defaultdict(list)
        hub.subscribe(hub.keys.humans, self._on)

    def _on(self, d) -> None:
        with self.lock:
            m = d.message
            (self.skeletons if isinstance(m, s.Skeleton) else self.keypoints)[m.track].append(m)

    def count(self) -> int:
        with self.lock:
            return sum(len(v) for v in self.skeletons.values())


def _serve_source(tmp_path, mlp: Lifter, frames: list[np.ndarray], **config) -> tuple[PerceptionService, _Collector]:
    """Run the service over an OpenPose folder of ``frames`` to its end; return it and what came out."""
    folder = tmp_path / "openpose"
    write_openpose_folder(folder, frames)
    port = free_tcp_port()
    cfg = PerceptionConfig(source=f"openpose:{folder}", **{"fps": 100.0, "birth_frames": 1, **config})
    settings = node_settings(port).extend(PerceptionSettings, perception=cfg)
    with Bus(hub_settings(port), service="test", hub=True) as hub, Bus(settings, service="perception") as bus:
        assert hub.wait_connected(10)
        got = _Collector(hub)
        svc = PerceptionService(settings, bus, lifter=mlp, cameras={CAM.id: CAM},
                                source=OpenPoseFolder(folder, CAM.id))  # fmt: skip
        time.sleep(0.5)  # let the subscription reach the service's session
        svc.run(threading.Event())  # returns when the folder is done
        n = svc.stats().get("skeletons", 0)
        assert wait_for(lambda: got.count() == n, timeout=10)
        svc.close()
    return svc, got


def test_a_joint_missing_longer_than_the_fill_limit_is_flagged_missing_with_confidence_0(tmp_path, mlp) -> None:
    frames = []
    for k in range(12):
        p = _person_px(0.0)
        if k >= 4:
            p[L_WRIST] = 0.0  # the detector loses the left wrist from frame 4 on
        frames.append(p[None])
    svc, got = _serve_source(tmp_path, mlp, frames, fill_limit_s=0.03)  # 3 frames at 100 Hz
    msgs = sorted(got.skeletons["0"], key=lambda m: m.frame_index)
    assert [m.frame_index for m in msgs] == list(range(12))
    held = [m for m in msgs if 4 <= m.frame_index <= 6]
    gone = [m for m in msgs if m.frame_index >= 8]  # 0.04 s and more since the wrist was seen
    assert all(not m.missing[L_WRIST] and 0 < m.confidence[L_WRIST] < 1 for m in held)
    assert all(m.missing[L_WRIST] and m.confidence[L_WRIST] == 0.0 for m in gone)
    assert all(sum(m.missing) == 1 for m in gone)
    assert svc.stats()["joints_missing"] >= len(gone)
    # the published 2D says the same: held at its last position, then (0, 0, 0)
    kp = {m.frame_index: m for m in got.keypoints["0"]}
    np.testing.assert_allclose(kp[5].keypoints[L_WRIST], frames[3][0, L_WRIST, :2], atol=1e-3)  # files: 3 decimals
    assert kp[9].keypoints[L_WRIST] == (0.0, 0.0) and kp[9].confidence[L_WRIST] == 0.0


def test_two_people_get_two_tracks_and_one_who_leaves_comes_back_as_a_new_track(tmp_path, mlp) -> None:
    empty = np.zeros((0, 17, 3))
    a, b = _person_px(-0.8), _person_px(0.8)
    frames = [np.stack([a, b])] * 10 + [b[None]] * 40 + [np.stack([b, a])] * 10  # a away 0.4 s
    svc, got = _serve_source(tmp_path, mlp, frames + [empty], lost_after_s=0.2, birth_frames=2)
    assert sorted(got.skeletons) == ["0", "1", "2"]
    left = {t for t, ms in got.skeletons.items() if ms[0].joints[0][0] < 0}
    assert len(left) == 2  # person a: one track before leaving, a new one after
    first, second = sorted(left, key=int)
    assert max(m.frame_index for m in got.skeletons[first]) == 9
    assert min(m.frame_index for m in got.skeletons[second]) == 51  # born after 2 frames back
    (stayed,) = set(got.skeletons) - left
    assert len(got.skeletons[stayed]) == 59
    assert svc.stats()["tracks_ended"] == 1


def test_a_frame_whose_lift_fails_costs_only_that_frame(tmp_path, mlp, monkeypatch) -> None:
    from hdt_service.perception.lifter.streaming import StreamingLifter

    push_many, calls = StreamingLifter.push_many, []

    def failing_once(lifters, keypoints):
        calls.append(len(calls))
        if len(calls) == 4:  # the fourth frame
            raise RuntimeError("lifter failed")
        return push_many(lifters, keypoints)

    monkeypatch.setattr(StreamingLifter, "push_many", staticmethod(failing_once))
    frames = [np.stack([_person_px(-0.8), _person_px(0.8)]) for _ in range(8)]
    svc, got = _serve_source(tmp_path, mlp, frames)
    assert svc.stats()["frame_errors"] == 1
    for track in ("0", "1"):  # every later pose carries its own frame, not the failed one's
        assert sorted(m.frame_index for m in got.skeletons[track]) == [0, 1, 2, 4, 5, 6, 7]


def test_frames_out_of_order_or_with_a_repeated_time_are_refused_and_counted(tmp_path, mlp) -> None:
    p = _person_px(0.0)[None]
    write_openpose_folder(tmp_path, [p])
    port = free_tcp_port()
    settings = node_settings(port).extend(PerceptionSettings, perception=PerceptionConfig(birth_frames=1))
    with Bus(hub_settings(port), hub=True), Bus(settings, service="perception") as bus:
        svc = PerceptionService(settings, bus, lifter=mlp, cameras={CAM.id: CAM},
                                source=OpenPoseFolder(tmp_path, CAM.id))  # fmt: skip
        t0 = time.time_ns()
        for dt in (100, 200, 200, 150, 300):
            svc.process_frame(t0 + dt * 1_000_000, SourceFrame(index=0, camera=CAM.id, people=p))
        stats = svc.stats()
        assert stats["frames"] == 5 and stats["duplicate_t"] == 1 and stats["out_of_order"] == 1
        assert stats["skeletons"] == 3
        svc.close()


def test_bus_keypoints_out_of_order_or_duplicated_are_refused_per_stream(mlp) -> None:
    port = free_tcp_port()
    settings = node_settings(port).extend(PerceptionSettings, perception=PerceptionConfig())
    with Bus(hub_settings(port), hub=True) as hub, Bus(settings, service="perception") as bus:
        assert hub.wait_connected(10)
        svc = PerceptionService(settings, bus, lifter=mlp, cameras={CAM.id: CAM})
        time.sleep(0.5)
        px = _person_px(0.0)
        t0 = time.time_ns()
        pub = hub.publisher(hub.keys.keypoints2d("w"))
        for k, dt in enumerate((0, 20, 20, 10, 40)):
            pub.put(s.Keypoints2D(t_ns=t0 + dt * 1_000_000, seq=k, frame=f"camera:{CAM.id}", track="w",
                                  camera=CAM.id, keypoints=tuple(map(tuple, px[:, :2].tolist())),
                                  confidence=(1.0,) * 17, res_w=CAM.res_w, res_h=CAM.res_h))  # fmt: skip
        assert wait_for(lambda: svc.stats().get("keypoints", 0) == 5, timeout=10)
        stats = svc.stats()
        assert stats["duplicate_t"] == 1 and stats["out_of_order"] == 1 and stats["skeletons"] == 3
        svc.close()


def test_with_depth_the_root_distance_comes_from_the_depth_images(tmp_path, mlp) -> None:
    pytest.importorskip("hdt_service.perception.depth")
    frames = [_person_px(0.0)[None] for _ in range(5)]
    depth_dir = tmp_path / "depth"
    depth_dir.mkdir()
    for i in range(5):  # a flat surface 3-3.8 m from the camera (each frame its own), the camera's resolution
        np.save(depth_dir / f"{i:012d}.npy", np.full((CAM.res_h, CAM.res_w), 3.0 + 0.2 * i, dtype=np.float32))
    svc, got = _serve_source(tmp_path, mlp, frames, depth_dir=depth_dir)
    assert svc.stats()["placed_by_depth"] == 5
    assert sorted(m.frame_index for m in got.skeletons["0"]) == [0, 1, 2, 3, 4]
    for m in got.skeletons["0"]:  # each frame placed by its own image (the images are read ahead of their frames)
        root_cam = CAM.world_to_camera(np.asarray(m.joints[0]))
        surface = 3.0 + 0.2 * m.frame_index
        assert surface < root_cam[2] < surface + 0.4  # behind the measured surface by a body's half depth
        np.testing.assert_allclose(CAM.project(root_cam), frames[0][0, 0, :2], atol=30)


def test_a_corrupted_depth_file_costs_only_its_frame_its_depth(tmp_path, mlp) -> None:
    pytest.importorskip("hdt_service.perception.depth")
    frames = [_person_px(0.0)[None] for _ in range(4)]
    depth_dir = tmp_path / "depth"
    depth_dir.mkdir()
    for i in range(4):
        np.save(depth_dir / f"{i:012d}.npy", np.full((CAM.res_h, CAM.res_w), 3.0, dtype=np.float32))
    (depth_dir / "000000000002.npy").write_bytes(b"\x93NUMPY garbage")
    svc, got = _serve_source(tmp_path, mlp, frames, depth_dir=depth_dir)
    stats = svc.stats()
    assert stats["bad_depth"] == 1 and stats["placed_by_depth"] == 3 and stats["skeletons"] == 4
    assert sorted(m.frame_index for m in got.skeletons["0"]) == [0, 1, 2, 3]


# --------------------------------------------------------------- the process --
def test_hdt_serve_perception_on_an_openpose_folder_publishes_schema_valid_tracks_and_exits(tmp_path, mlp) -> None:
    frames = [np.stack([_person_px(-0.7 + 0.01 * k), _person_px(0.7)]) for k in range(20)]
    folder = tmp_path / "openpose"
    write_openpose_folder(folder, frames)
    (folder / "000000000007_keypoints.json").write_text('{"people": [{"pose_keypoints_2d": [1, 2')  # corrupted
    cams = tmp_path / "cams.json"
    save_cameras(cams, {"S9": [CAM]})
    validators = {}
    for f in DEFAULT_OUT.glob("*.schema.json"):
        doc = json.loads(f.read_text())
        validators[doc["properties"]["schema"]["enum"][0]] = jsonschema.Draft202012Validator(doc)

    port = free_tcp_port()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([endpoint(port)]))
    received: list[tuple[str, dict, int]] = []
    lock = threading.Lock()

    def on_sample(smp) -> None:
        with lock:
            received.append((str(smp.key_expr), json.loads(smp.payload.to_bytes()), time.time_ns()))

    with zenoh.open(conf) as session:
        session.declare_subscriber("hdt/cell0/human/**", on_sample)
        proc = spawn(["-m", "hdt_service.cli", "serve", "perception", "--source", f"openpose:{folder}",
                      "--cameras-file", str(cams), "--model", "mlp", "--fps", "50", "--birth-frames", "2"],
                     child_env(port, listen=False))  # fmt: skip
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
        time.sleep(0.3)
    assert "skipping bad frames (bad_json)" in err and "000000000007_keypoints.json" in err
    assert "source exhausted" in err
    with lock:
        msgs = list(received)
    for key, msg, _ in msgs:
        errors = [e.message for e in validators[msg["schema"]].iter_errors(msg)]
        assert errors == [], (key, errors)
        kind = "skeleton" if msg["schema"] == "hdt.skeleton/1" else "keypoints2d"
        assert key == f"hdt/cell0/human/{msg['track']}/{kind}"
    skel = [m for _, m, _ in msgs if m["schema"] == "hdt.skeleton/1"]
    assert sorted({m["track"] for m in skel}) == ["0", "1"]
    for track in ("0", "1"):
        idx = sorted(m["frame_index"] for m in skel if m["track"] == track)
        assert idx == [i for i in range(1, 20) if i != 7]  # born after 2 frames; frame 7 was corrupted
    period = {m["frame_index"]: m["t_ns"] for m in skel if m["track"] == "0"}
    assert period[10] - period[5] == 5 * 20_000_000  # stamped at 50 Hz by frame index
    for _, m, t_rx in msgs:
        assert 0 <= m["latency_s"] < 1.0 and t_rx >= m["t_ns"]


# ------------------------------------------------------------------ the sim --
def _look_at(cam_id: str, eye, target):
    from hdt_service.skeleton.camera import Camera

    eye, target = np.asarray(eye, float), np.asarray(target, float)
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return Camera(id=cam_id, res_w=640, res_h=480, focal_length=np.array([600.0, 600.0]),
                  center=np.array([320.0, 240.0]), R_world_to_cam=np.stack([right, np.cross(fwd, right), fwd]),
                  translation=eye)  # fmt: skip


def test_the_sim_source_is_the_simulated_worker_seen_through_the_detector_model(default_lifter) -> None:
    # The default lifter: this view (f = 600 px at 3 m, a quarter of the joints dropped or unsure, knees and
    # ankles below the image) is far from the baselines' training. Median pelvis x (the worker stands at
    # 0.55 m): the MLP of 2026-12-24 1.75 m, the MLP before it 0.36 m (with a 1.6 m thigh: close by luck).
    # ac-hpe lifts this synthetic body ~12 % small: with exact 2D of every joint (even those outside the
    # image) its reprojected pelvis is 0.36 m from the truth, with the unseen legs shown at the 2D pose
    # prior's place (the service's default) 0.37-0.39 m; with them masked it was 0.12-0.18 m, by luck (thighs
    # lifted 0.93 m long). Measured offline on 300 frames of the same worker (seed 3), lifted each way.
    from hdt_service.services.perception import build_source

    cam = _look_at("front", [3.5, 0.0, 1.4], [0.55, 0.0, 1.0])  # the env's worker stands at x = 0.55 m
    cfg = PerceptionConfig(source="sim", fps=50.0, sim_seed=3)
    source = build_source(cfg, {cam.id: cam})
    assert not source.finite
    port = free_tcp_port()
    settings = node_settings(port).extend(PerceptionSettings, perception=cfg)
    with Bus(hub_settings(port), service="test", hub=True) as hub, Bus(settings, service="perception") as bus:
        assert hub.wait_connected(10)
        got = _Collector(hub)
        svc = PerceptionService(settings, bus, lifter=default_lifter, cameras={cam.id: cam}, source=source)
        time.sleep(0.5)
        stop = threading.Event()
        runner = threading.Thread(target=svc.run, args=(stop,), daemon=True)
        runner.start()
        assert wait_for(lambda: got.count() >= 100, timeout=30)
        stop.set()
        runner.join(10)
        svc.close()
    assert not runner.is_alive()
    worker = max(got.skeletons.values(), key=len)
    pelvis = np.array([m.joints[0] for m in worker])
    assert np.median(np.linalg.norm(pelvis[:, :2] - [0.55, 0.0], axis=1)) < 0.45  # placed where the worker stands
    assert svc.stats()["detections"] > svc.stats()["frames"] * 0.9


def test_a_missing_openpose_folder_is_one_error_line(tmp_path) -> None:
    from typer.testing import CliRunner

    from hdt_service.cli import app

    cams = tmp_path / "cams.json"
    save_cameras(cams, {"S9": [CAM]})
    (tmp_path / "empty").mkdir()
    res = CliRunner().invoke(app, ["serve", "perception", "--source", f"openpose:{tmp_path / 'empty'}",
                                   "--cameras-file", str(cams), "--model", "mlp"])  # fmt: skip
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: openpose source") and "no *_keypoints.json" in lines[0]


def test_floor_scale_placement_stands_the_person_on_the_cells_floor(tmp_path, mlp) -> None:
    from hdt_service.sim.human.placement import FLOOR_Z

    truth = standing_skeleton(stand_xy=np.array([0.3, 0.0]))[0]
    frames = [_person_px(0.3)[None]] * 10
    errors = {}
    for placement, weight in (("reprojection", 0.35), ("floor-scale", 0.35), ("floor-scale", 0.0)):
        _, got = _serve_source(tmp_path / f"{placement}{weight}", mlp, frames, placement=placement, floor_z=FLOOR_Z,
                               ankle_height_m=0.039 * 1.70,  # standing_skeleton's ankle joint height
                               floor_lifter_weight=weight)  # fmt: skip
        roots = np.array([m.joints[0] for m in got.skeletons["0"]])
        assert len(roots) == 10
        errors[placement, weight] = float(np.linalg.norm(roots - truth, axis=1).max())
    # the MLP's size is off for this body (0.54 m of root error by reprojection); the floor contact fixes
    # the scale with the floor alone (0.09 m), and about 65 % of the error mixed with the lifter's size at
    # the default weight (0.25 m: the price of a weight chosen on real people with the shipped lifter)
    plain = errors["reprojection", 0.35]
    assert errors["floor-scale", 0.0] < 0.15 and errors["floor-scale", 0.0] < plain / 3, errors
    assert errors["floor-scale", 0.0] < errors["floor-scale", 0.35] < plain / 2, errors


def test_a_head_the_detector_never_finds_is_flagged_missing_and_lifted_where_the_prior_puts_it(
        tmp_path, default_lifter) -> None:
    # A detector that never finds the eyes (a worker seen from behind) gives no H36M head. Masked, the
    # lifter puts the head wherever; shown at the 2D pose prior's place, near the true head.
    world = standing_skeleton(stand_xy=np.array([0.0, 0.0]))
    truth = world[HEAD] - world[0]
    seen = [_person_px(0.0)[None] for _ in range(40)]
    frames = [f.copy() for f in seen]
    for f in frames:
        f[0, HEAD] = 0.0
    errors = {}
    for label, fs, prior in (("seen", seen, "pose_prior"), ("prior", frames, "pose_prior"), ("masked", frames, "none")):
        _, got = _serve_source(tmp_path / label, default_lifter, fs, pose_prior=prior)
        msgs = got.skeletons["0"]
        assert len(msgs) == 40
        if label != "seen":  # reported missing either way
            assert all(m.missing[HEAD] and m.confidence[HEAD] == 0.0 for m in msgs[5:])
        heads = np.array([np.subtract(m.joints[HEAD], m.joints[0]) for m in msgs[5:]])
        errors[label] = float(np.median(np.linalg.norm(heads - truth, axis=1)))
    # measured: seen 0.037 m, prior 0.085 m, masked 0.303 m (the prior is fitted on motion capture, whose head
    # joint sits a little differently from this synthetic body's)
    assert errors["seen"] < 0.08 and errors["prior"] < 0.15 and errors["prior"] < 0.5 * errors["masked"], errors


def test_a_pose_prior_that_is_not_there_is_one_error_line(tmp_path) -> None:
    from typer.testing import CliRunner

    from hdt_service.cli import app

    cams = tmp_path / "cams.json"
    save_cameras(cams, {"S9": [CAM]})
    folder = tmp_path / "openpose"
    write_openpose_folder(folder, [_person_px(0.0)[None]])
    args = ["serve", "perception", "--source", f"openpose:{folder}", "--cameras-file", str(cams), "--model", "mlp",
            "--pose-prior", str(tmp_path / "nope.npz")]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: pose prior") and "hdt train pose-prior" in lines[0]
