"""``hdt serve objects`` over a real Zenoh session: depth frames from a folder in, world-frame object poses out."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hdt_service.metrics.objects import add
from hdt_service.perception.objects.model import ObjectModel
from hdt_service.perception.objects.render import Intrinsics, SensorNoise, render_depth
from hdt_service.services.objects import (
    ObjectsConfig,
    ObjectsFileError,
    ObjectsService,
    ObjectsSettings,
    load_objects_file,
)
from hdt_service.skeleton.rotations import quat_to_matrix
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import free_tcp_port, hub_settings, node_settings, wait_for
from tests.test_objects import l_part

K = Intrinsics(500.0, 500.0, 159.5, 119.5, 320, 240)
# a camera 0.8 m above the bench looking straight down: X_cam = R (X_world - c)
R_WC = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
CENTRE = np.array([0.3, 0.0, 0.8])


def _objects_file(tmp: Path) -> Path:
    l_part().export(tmp / "part.stl")
    toml = tmp / "objects.toml"
    toml.write_text(f"""
[[object]]
id = "part"
mesh = "part.stl"

[camera]
fx = {K.fx}
fy = {K.fy}
cx = {K.cx}
cy = {K.cy}
width = {K.width}
height = {K.height}
R_world_to_cam = {R_WC.tolist()}
translation_m = {CENTRE.tolist()}
""")
    return toml


def _frames(tmp: Path, model: ObjectModel, R_world: np.ndarray, t_world: np.ndarray, n: int) -> Path:
    """``n`` noisy frames of the part resting at one world pose on the bench (z = 0)."""
    folder = tmp / "frames"
    folder.mkdir()
    R_c, t_c = R_WC @ R_world, R_WC @ (t_world - CENTRE)
    bench = 0.8  # the bench top is 0.8 m below the camera
    obj = render_depth(model.vertices, model.faces, R_c, t_c, K, backend="rays", mesh=model.mesh)
    clean = np.where(obj > 0, obj, bench).astype(np.float32)
    rng = np.random.default_rng(0)
    for i in range(n):
        np.save(folder / f"{i:04d}.npy", SensorNoise().apply(clean, rng))
    return folder


def test_objects_file_errors_name_the_problem(tmp_path: Path) -> None:
    bad = tmp_path / "o.toml"
    bad.write_text('[[object]]\nid = "a/b"\nmesh = "x.stl"\n')
    with pytest.raises(ObjectsFileError, match="object id"):
        load_objects_file(bad)
    bad.write_text('[[object]]\nid = "a"\n')
    with pytest.raises(ObjectsFileError, match="id, mesh"):
        load_objects_file(bad)
    bad.write_text('[[object]]\nid = "a"\nmesh = "x.stl"\n[camera]\nfx = 1\n')
    with pytest.raises(ObjectsFileError, match="camera"):
        load_objects_file(bad)
    for region in ("[[0, 0, 0], [1, 1]]", "[[0, 0, 0], [1, 0, 1]]", '"box"', "[[0, 0, 0], [1, 1, nan]]"):
        bad.write_text(f'[[object]]\nid = "a"\nmesh = "x.stl"\nregion = {region}\n')
        with pytest.raises(ObjectsFileError, match="region must be"):
            load_objects_file(bad)


def test_a_region_keeps_the_depth_pixels_whose_world_point_is_inside(tmp_path: Path) -> None:
    from hdt_service.services.objects_config import CameraSpec

    toml = _objects_file(tmp_path)
    toml.write_text(toml.read_text().replace('mesh = "part.stl"', 'mesh = "part.stl"\nregion = [[0.2, -0.1, 0.05], '
                                             '[0.4, 0.1, 0.3]]'))
    (spec,), cam = load_objects_file(toml)
    assert spec.region == ((0.2, -0.1, 0.05), (0.4, 0.1, 0.3))
    depth = np.full((K.height, K.width), 0.8, dtype=np.float32)  # the bench, z = 0: outside (below 0.05)
    depth[100:140, 150:170] = 0.7  # a block 0.1 m high under the camera centre: inside
    depth[10:20, 10:20] = 0.7  # as high, but at x = 0.3 - 149.5 px * 0.7 m / 500 px = 0.09 m: outside
    depth[120, 160] = 0.0  # missing stays missing
    seen = spec.in_region(depth, cam)
    inside = np.zeros(depth.shape, dtype=bool)
    inside[100:140, 150:170] = True
    inside[120, 160] = False
    assert np.array_equal(seen > 0, inside) and np.all(seen[inside] == 0.7) and seen.dtype == depth.dtype
    # by hand, pixel (u, v) = (160, 100) at 0.7 m: x_cam = 0.5 * 0.7 / 500, y_cam = -19.5 * 0.7 / 500
    x_world = CENTRE + R_WC.T @ np.array([(160 - K.cx) * 0.7 / K.fx, (100 - K.cy) * 0.7 / K.fy, 0.7])
    assert spec.contains(x_world) and not spec.contains(x_world + [0.0, 0.0, 0.3])
    assert isinstance(cam, CameraSpec)


def test_an_object_outside_its_region_is_not_published(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("HDT_OBJECTS_CACHE", str(tmp_path / "cache"))
    toml = _objects_file(tmp_path)
    model = ObjectModel.from_trimesh(l_part(), "part")
    t_world = np.array([0.32, 0.03, -model.vertices[:, 2].min()])
    folder = _frames(tmp_path, model, np.eye(3), t_world, 2)
    frames = sorted(folder.glob("*.npy"))
    for region, published in (("[[0.2, -0.1, -0.01], [0.45, 0.15, 0.2]]", True),  # holds the part
                              ("[[0.2, 0.1, -0.01], [0.45, 0.3, 0.2]]", False)):  # beside it
        toml.write_text(_objects_file(tmp_path).read_text().replace('mesh = "part.stl"',
                                                                    f'mesh = "part.stl"\nregion = {region}'))
        cfg = ObjectsConfig(objects_file=toml, source=f"folder:{folder}", encoder="classical", views=400)
        port = free_tcp_port()
        settings = node_settings(port).extend(ObjectsSettings, objects=cfg)
        with Bus(hub_settings(port), service="test", hub=True), Bus(settings, service="objects") as bus:
            svc = ObjectsService(settings, bus)
            try:
                out = [svc.process(np.load(f), i) for i, f in enumerate(frames)]
            finally:
                svc.close()
        assert all(bool(o) == published for o in out), region
        if published:
            assert np.linalg.norm(np.asarray(out[-1][0].position) - t_world) < 0.01
        else:
            assert svc.tracks[0].lost == len(frames)


def test_service_publishes_tracked_world_poses_with_confidence(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("HDT_OBJECTS_CACHE", str(tmp_path / "cache"))
    toml = _objects_file(tmp_path)
    model = ObjectModel.from_trimesh(l_part(), "part")
    # lying on the bench (its lowest point at z = 0), turned 30 degrees about the vertical
    a = np.radians(30.0)
    R_world = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    t_world = np.array([0.32, 0.03, -model.vertices[:, 2].min()])
    folder = _frames(tmp_path, model, R_world, t_world, 6)
    port = free_tcp_port()
    got: list[s.ObjectPose] = []
    when: list[float] = []
    cfg = ObjectsConfig(objects_file=toml, source=f"folder:{folder}", rate_hz=20.0, encoder="classical", views=400)
    settings = node_settings(port).extend(ObjectsSettings, objects=cfg)
    stop = threading.Event()
    with Bus(hub_settings(port), service="test", hub=True) as hub:
        hub.subscribe(hub.keys.object_pose("part"), lambda d: (got.append(d.message), when.append(time.monotonic())),
                      expected=s.ObjectPose)
        with Bus(settings, service="objects") as bus:
            svc = ObjectsService(settings, bus)
            assert hub.wait_connected(10)
            runner = threading.Thread(target=svc.run, args=(stop,), daemon=True)
            runner.start()
            try:
                assert wait_for(lambda: len(got) >= 20, timeout=30), f"{len(got)} poses"
            finally:
                stop.set()
                runner.join(timeout=10)
                svc.close()
    track = svc.tracks[0]
    assert track.full >= 1 and track.tracked >= 10  # detected once, then tracked
    rate = (len(when) - 1) / (when[-1] - when[0])
    assert rate >= 10.0, f"{rate:.1f} Hz"  # 20 Hz requested; tracking updates must keep 10 Hz
    seqs = [m.seq for m in got]
    assert seqs == sorted(seqs)
    for m in got[-5:]:
        assert m.frame == "world" and m.id == "part" and 0.5 < m.confidence <= 1.0
        R = quat_to_matrix(np.asarray(m.orientation))
        assert add(R, np.asarray(m.position), R_world, t_world, model.samples) < 0.1 * model.diameter


def test_the_default_objects_file_describes_the_simulated_cell(tmp_path: Path) -> None:
    from hdt_service.services.objects_config import sim_cell_objects_file

    objects, camera = load_objects_file(sim_cell_objects_file(tmp_path))
    assert [(o.id, o.symmetric) for o in objects] == [("board", True), ("pick_cube", True)]
    assert camera is None  # the simtwin source takes the scene camera's own
    cube = ObjectModel.from_trimesh(__import__("trimesh").load(objects[1].mesh), "cube")
    assert abs(cube.diameter - 0.04 * 3**0.5) < 1e-6


def test_depth_on_a_workers_body_is_left_out(tmp_path: Path, monkeypatch) -> None:
    from hdt_service.services.objects_config import clear_of_capsules

    toml = _objects_file(tmp_path)
    (_spec,), cam = load_objects_file(toml)
    depth = np.full((K.height, K.width), 0.8, dtype=np.float32)  # the bench under the camera
    # a capsule 0.05 m round lying on the bench along x under the image centre: world (0.25..0.35, 0, 0.05)
    seg, r = np.array([[[0.25, 0.0, 0.05], [0.35, 0.0, 0.05]]]), np.array([0.06])
    cleared = clear_of_capsules(depth, cam, seg, r)
    assert cleared[119, 159] == 0.0 and cleared[119, 10] == 0.8 and cleared[10, 159] == 0.8
    # by hand: the pixel at world x = 0.3 + 0.08 is 0.08 - 0.05 = 0.03 m from the segment's end in x and
    # 0.05 below its axis: sqrt(0.03^2 + 0.05^2) = 0.058 < 0.06 (gone); at x = 0.3 + 0.09: 0.064 (kept)
    u_in, u_out = round(K.cx + 0.08 * K.fx / 0.8), round(K.cx + 0.09 * K.fx / 0.8)
    assert cleared[119, u_in] == 0.0 and cleared[119, u_out] == 0.8, (u_in, u_out)
    assert clear_of_capsules(depth, cam, np.zeros((0, 2, 3)), np.zeros(0)) is depth

    # the service: a worker's hand on the part hides it; gone, the part is found again
    monkeypatch.setenv("HDT_OBJECTS_CACHE", str(tmp_path / "cache"))
    model = ObjectModel.from_trimesh(l_part(), "part")
    t_world = np.array([0.32, 0.03, -model.vertices[:, 2].min()])
    folder = _frames(tmp_path, model, np.eye(3), t_world, 1)
    frame = np.load(next(folder.glob("*.npy")))
    joints = np.tile([2.0, 0.0, 1.0], (17, 1))  # far away
    # the right forearm over the part, along its length: forearm and hand capsules cover it
    joints[16] = t_world + [-0.01, 0.0, 0.04]  # wrist
    joints[15] = t_world + [0.2, 0.0, 0.04]  # elbow
    port = free_tcp_port()
    cfg = ObjectsConfig(objects_file=toml, source=f"folder:{folder}", encoder="classical", views=400)
    settings = node_settings(port).extend(ObjectsSettings, objects=cfg)
    with Bus(hub_settings(port), service="test", hub=True) as hub, Bus(settings, service="objects") as bus:
        svc = ObjectsService(settings, bus)
        try:
            assert hub.wait_connected(10)
            pub = hub.publisher(hub.keys.skeleton("0"))
            now = time.time_ns()
            msg = s.Skeleton(t_ns=now, track="0", joints=tuple(map(tuple, joints.tolist())), confidence=(1.0,) * 17)
            assert wait_for(lambda: (pub.put(msg), bool(svc._workers))[1], timeout=10)
            assert svc.process(frame, now) == [] and svc.masked_pixels > 100
            assert svc.process(frame, now + 2 * 10**9)  # the skeleton is 2 s older than this frame: ignored
        finally:
            svc.close()
