"""The perception service over a real Zenoh session: 2D keypoints in, placed world skeletons out."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
import torch

from hdt_service.perception.lifter.baselines import FrameMLP, MLPConfig
from hdt_service.perception.lifter.lifter import Lifter
from hdt_service.services.perception import PerceptionConfig, PerceptionService, PerceptionSettings
from hdt_service.skeleton import h36m_cameras
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import free_tcp_port, hub_settings, node_settings, wait_for


def _untrained_mlp() -> Lifter:
    # An untrained net still gives a pose per frame; what this test checks (timing, keys,
    # placement geometry, refusals) does not depend on its accuracy.
    torch.manual_seed(0)
    cfg = MLPConfig(hidden=32, blocks=1)
    return Lifter("mlp", FrameMLP(cfg), {"hidden": 32, "blocks": 1}, name="tiny-mlp")


def _keypoints(cam, t_ns: int, seq: int, camera_id: str, pelvis_conf: float = 1.0) -> s.Keypoints2D:
    world = np.zeros((17, 3))
    world[:, 2] = np.linspace(0.0, 1.7, 17)
    world[:, 0] = np.linspace(-0.2, 0.2, 17)
    px = cam.project_world(world)
    conf = np.ones(17)
    conf[0] = pelvis_conf
    return s.Keypoints2D(
        t_ns=t_ns, seq=seq, frame=f"camera:{camera_id}", track="7", camera=camera_id,
        keypoints=[[float(u), float(v)] for u, v in px], confidence=[float(c) for c in conf],
        res_w=cam.res_w, res_h=cam.res_h,
    )  # fmt: skip


@contextmanager
def _running_service(port: int, cam, **config) -> Iterator[PerceptionService]:
    """The service on its own injected bus, ``run`` on a thread (as ``hdt serve perception`` runs it)."""
    settings = node_settings(port).extend(PerceptionSettings, perception=PerceptionConfig(**config))
    stop = threading.Event()
    with Bus(settings, service="perception") as bus:
        svc = PerceptionService(settings, bus, lifter=_untrained_mlp(), cameras={cam.id: cam})
        runner = threading.Thread(target=svc.run, args=(stop,), daemon=True)
        runner.start()
        try:
            yield svc
        finally:
            stop.set()
            runner.join(timeout=5)
            svc.close()


@pytest.fixture
def buses():
    port = free_tcp_port()
    cam = h36m_cameras()["S9"][0]
    with (
        Bus(hub_settings(port), service="test", hub=True) as hub,
        _running_service(port, cam, lookahead=0, placement="ground", ankle_height_m=0.0) as svc,
    ):
        assert hub.wait_connected(10)
        yield hub, svc, cam


def test_each_keypoints_frame_becomes_a_world_skeleton_on_the_floor(buses) -> None:
    hub, svc, cam = buses
    got: list[s.Skeleton] = []
    lock = threading.Lock()

    def on_skel(d) -> None:
        with lock:
            got.append(d.message)

    hub.subscribe(hub.keys.skeleton("7"), on_skel, expected=s.Skeleton)
    time.sleep(0.5)  # let the subscription reach the perception service's session
    t0 = time.time_ns()
    for i in range(5):
        hub.publish(_keypoints(cam, t0 + i * 20_000_000, i + 1, cam.id))
    assert wait_for(lambda: len(got) == 5, timeout=10)
    with lock:
        msgs = sorted(got, key=lambda m: m.t_ns)
    assert [m.t_ns for m in msgs] == [t0 + i * 20_000_000 for i in range(5)]
    for m in msgs:
        assert m.frame == "world" and m.track == "7" and m.camera == cam.id
        j = m.joints_array()
        assert min(j[3, 2], j[6, 2]) == pytest.approx(0.0, abs=1e-6)  # lowest ankle on the floor
        # the pelvis lies on the camera ray of its detected pixel
        px = cam.project_world(j[0])
        np.testing.assert_allclose(px, cam.project_world(np.array([-0.2, 0.0, 0.0])), atol=1e-6)
    assert svc.stats()["skeletons"] == 5


def test_unknown_camera_and_missing_pelvis_are_counted_not_published(buses) -> None:
    hub, svc, cam = buses
    got = []
    hub.subscribe(hub.keys.skeleton("7"), lambda d: got.append(d.message), expected=s.Skeleton)
    time.sleep(0.5)
    t0 = time.time_ns()
    other = h36m_cameras()["S9"][1]
    hub.publish(_keypoints(other, t0, 1, other.id))
    hub.publish(_keypoints(cam, t0 + 1, 2, cam.id, pelvis_conf=0.0))
    assert wait_for(lambda: svc.stats().get("keypoints", 0) == 2, timeout=10)
    time.sleep(0.3)
    stats = svc.stats()
    assert stats["unknown_camera"] == 1 and stats["pelvis_missing"] == 1
    assert stats.get("skeletons", 0) == 0 and got == []


def test_lookahead_delays_each_pose_by_that_many_frames_and_keeps_its_timestamp() -> None:
    port = free_tcp_port()
    cam = h36m_cameras()["S9"][0]
    with (
        Bus(hub_settings(port), service="test", hub=True) as hub,
        _running_service(port, cam, lookahead=2) as svc,
    ):
        assert hub.wait_connected(10)
        got = []
        hub.subscribe(hub.keys.skeleton("7"), lambda d: got.append(d.message), expected=s.Skeleton)
        time.sleep(0.5)
        t0 = time.time_ns()
        for i in range(5):
            hub.publish(_keypoints(cam, t0 + i * 20_000_000, i + 1, cam.id))
        assert wait_for(lambda: len(got) == 3, timeout=10)
        assert sorted(m.t_ns for m in got) == [t0 + i * 20_000_000 for i in range(3)]
        # The stream then falls silent: the last two poses are flushed, nothing is lost.
        assert wait_for(lambda: len(got) == 5, timeout=5)
        assert sorted(m.t_ns for m in got) == [t0 + i * 20_000_000 for i in range(5)]
        assert svc.stats()["flushed"] == 2
        assert all(np.isfinite(m.joints_array()).all() for m in got)
        assert svc.placement == "reprojection"


def test_a_frame_that_waited_too_long_in_the_queue_is_dropped_to_catch_up(buses) -> None:
    from hdt_service.twin.dispatch import Delivery

    hub, svc, cam = buses
    now = time.time_ns()
    msg = _keypoints(cam, now, 1, cam.id)
    late = Delivery(hub.keys.keypoints2d("7"), msg, now - int(1e9 * (svc.config.max_backlog_s + 0.5)), 100)
    svc._on_message(late)
    assert svc.stats()["backlog"] == 1
    svc._on_message(Delivery(hub.keys.keypoints2d("7"), _keypoints(cam, now + 1, 2, cam.id), time.time_ns(), 100))
    assert svc.stats().get("backlog", 0) == 1 and svc.stats()["keypoints"] == 2


def test_frames_that_keep_arriving_without_a_skeleton_are_reported_as_a_stall(caplog) -> None:
    """A refusal is logged the first time only; a camera whose every frame is refused now must still show."""
    from hdt_service.twin.dispatch import Delivery

    port = free_tcp_port()
    cam, other = h36m_cameras()["S9"][0], h36m_cameras()["S9"][1]
    settings = node_settings(port).extend(PerceptionSettings, perception=PerceptionConfig(
        lookahead=0, placement="ground", ankle_height_m=0.0))  # fmt: skip
    with Bus(hub_settings(port), service="test", hub=True) as hub, Bus(settings, service="perception") as bus:
        svc = PerceptionService(settings, bus, lifter=_untrained_mlp(), cameras={cam.id: cam})  # not run: our clock
        key, t0 = hub.keys.keypoints2d("7"), time.time_ns()

        def frame(c, i: int) -> None:
            svc._on_message(Delivery(key, _keypoints(c, t0 + i * 20_000_000, i + 1, c.id), time.time_ns(), 100))

        frame(cam, 0)  # a skeleton
        assert not svc.check_stall(100.0)
        with caplog.at_level("WARNING", logger="hdt.perception"):
            for k in range(1, 25):  # 2.4 s of frames from a camera without calibration: every one refused
                frame(other, k)
                stalled = svc.check_stall(100.0 + 0.1 * k)
                assert stalled == (k >= 20), k
            assert "no skeleton published for 2.0 s while 20 keypoints frames arrived" in caplog.text
            assert "'unknown_camera': 20" in caplog.text  # the counts when the stall began
            frame(cam, 25)  # the calibrated camera again
            assert not svc.check_stall(102.6) and "stall over: skeletons published again" in caplog.text
        # a camera that sends nothing is no stall, however long
        assert not any(svc.check_stall(110.0 + k) for k in range(10))
        svc.close()
