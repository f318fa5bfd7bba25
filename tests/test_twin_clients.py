"""The standalone clients and ``hdt replay`` with real processes: record, replay, print, snapshot."""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hdt_service.cli import app
from hdt_service.data.h36m import save_3d
from hdt_service.skeleton.camera import cameras_for, load_cameras
from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus, Delivery
from hdt_service.twin.recording import RecordLine, encode_line
from hdt_service.twin.testing import child_env, free_tcp_port, hub_settings, node_settings, spawn, wait_for

CLIENTS = Path(__file__).resolve().parents[1] / "clients"
SAMPLE_CAMERAS = Path(__file__).resolve().parents[1] / "pose_data" / "sample" / "cameras.json"
FRAMES = 25


@pytest.fixture
def clip(tmp_path: Path) -> tuple[Path, np.ndarray]:
    """A 25-frame Human3.6M-format file: subject S1, action 'Walking', a standing pose drifting along x."""
    frames = samples.STANDING_17[None] + np.linspace(0, 0.5, FRAMES)[:, None, None] * np.array([1.0, 0.0, 0.0])
    path = tmp_path / "data_3d_h36m.npz"
    save_3d(path, {"S1": {"Walking": frames.astype(np.float32)}})
    return path, frames.astype(np.float32)


@pytest.fixture
def hub():
    port = free_tcp_port()
    with Bus(hub_settings(port), service="hub", hub=True) as bus:
        yield port, bus


def _collect(bus: Bus, key_expr: str) -> tuple[list[Delivery], object]:
    got: list[Delivery] = []
    lock = threading.Lock()

    def on(d: Delivery) -> None:
        with lock:
            got.append(d)

    return got, bus.subscribe(key_expr, on)


def _hdt(args: list[str], port: int):
    return spawn(["-m", "hdt_service.cli", *args], child_env(port, listen=False))


def test_every_client_has_help() -> None:
    for script in sorted(CLIENTS.glob("*.py")):
        proc = spawn([str(script), "--help"], child_env(0, listen=False))
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert ("--url" if script.name.startswith("api_") else "--connect") in out  # the API's clients speak HTTP


def test_the_recorder_writes_every_sample_of_a_replayed_clip_in_order(hub, clip, tmp_path: Path) -> None:
    port, bus = hub
    path, frames = clip
    rec = tmp_path / "run.jsonl"
    recorder = spawn([str(CLIENTS / "record.py"), "--connect", f"tcp/127.0.0.1:{port}", "--out", str(rec),
                      "--count", str(FRAMES)], child_env(port, listen=False))  # fmt: skip
    assert wait_for(lambda: len(bus.session.info.peers_zid()) >= 1, 15)
    player = _hdt(["replay", f"h36m:{path}", "--subject", "S1", "--action", "Walking", "--wait", "15"], port)
    _out, err = player.communicate(timeout=60)
    assert player.returncode == 0, err
    _out, err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, err

    lines = [json.loads(t) for t in rec.read_text().splitlines()]
    assert len(lines) == FRAMES
    assert {ln["key"] for ln in lines} == {bus.keys.skeleton("0")}
    msgs = [s.decode(ln["payload"], s.Skeleton) for ln in lines]
    assert [m.seq for m in msgs] == list(range(FRAMES))
    np.testing.assert_allclose(np.stack([m.joints_array() for m in msgs]), frames, atol=1e-6)
    assert all(m.frame == "world" and m.track == "0" for m in msgs)


def test_the_replay_client_republishes_a_recording_at_its_recorded_pace(hub, tmp_path: Path) -> None:
    port, bus = hub
    t0, period_ns = time.time_ns(), 20_000_000  # a 50 Hz recording
    msgs = [samples.skeleton(t0 + i * period_ns, seq=i) for i in range(FRAMES)]
    rec = tmp_path / "run.jsonl"
    rec.write_bytes(b"".join(encode_line(RecordLine.of(bus.keys.skeleton("0"), m.t_ns, s.encode(m))) for m in msgs))
    got, sub = _collect(bus, bus.keys.skeletons)
    player = spawn([str(CLIENTS / "replay.py"), str(rec), "--connect", f"tcp/127.0.0.1:{port}"],
                   child_env(port, listen=False))  # fmt: skip
    _out, err = player.communicate(timeout=60)
    assert player.returncode == 0, err
    assert wait_for(lambda: sub.stats()["valid"] == FRAMES, 10), sub.stats()
    assert [d.message for d in got] == msgs  # byte-for-byte replay decodes to the same messages
    span_recorded = (FRAMES - 1) * period_ns / 1e9
    span_replayed = (got[-1].t_recv_ns - got[0].t_recv_ns) / 1e9
    assert span_replayed >= 0.9 * span_recorded  # paced by the recorded times, not sent in a burst


def test_hdt_replay_of_a_recording_restamps_messages_as_live(hub, tmp_path: Path) -> None:
    port, bus = hub
    t_old = time.time_ns() - 3600 * 10**9
    rec = tmp_path / "old.jsonl"
    rec.write_text(
        "".join(
            json.dumps({"key": bus.keys.skeleton("0"), "t_ns": t_old + i * 20_000_000,
                        "payload": s.encode(samples.skeleton(t_old + i * 20_000_000, seq=i)).decode()}) + "\n"
            for i in range(5)
        )
        + json.dumps({"key": bus.keys.skeleton("0"), "t_ns": t_old + 10**8, "payload_b64": "//79"}) + "\n"
    )  # fmt: skip
    got, sub = _collect(bus, bus.keys.skeletons)
    before = time.time_ns()
    player = _hdt(["replay", f"rec:{rec}", "--wait", "15"], port)
    out, err = player.communicate(timeout=60)
    assert player.returncode == 0, err
    assert "published 6 messages" in out
    assert wait_for(lambda: sub.stats()["received"] == 6, 10), sub.stats()
    assert [d.message.seq for d in got] == list(range(5))
    assert all(d.message.t_ns >= before for d in got)
    assert sub.stats()["drops"] == {"bad_json": 1}  # the non-UTF-8 payload went out as recorded


def test_hdt_replay_with_a_camera_publishes_its_2d_keypoints(hub, clip) -> None:
    port, bus = hub
    path, frames = clip
    got, sub = _collect(bus, bus.keys.humans)
    player = _hdt(["replay", f"h36m:{path}", "--subject", "S1", "--action", "Walking", "--camera", "1",
                   "--rate", "200", "--wait", "15"], port)  # fmt: skip
    _out, err = player.communicate(timeout=60)
    assert player.returncode == 0, err
    assert wait_for(lambda: sub.stats()["valid"] == 2 * FRAMES, 10), sub.stats()
    cam = cameras_for("S1")[1]
    skeletons = [d.message for d in got if isinstance(d.message, s.Skeleton)]
    keypoints = [d.message for d in got if isinstance(d.message, s.Keypoints2D)]
    assert all(m.camera == cam.id and m.frame == "world" and m.source == "replay" for m in skeletons)
    assert keypoints[3].frame == f"camera:{cam.id}" and keypoints[3].seq == 3
    np.testing.assert_allclose(np.asarray(keypoints[3].keypoints), cam.project_world(frames[3]), atol=1e-3)


def test_hdt_replay_keypoints_only_publishes_the_cameras_2d_and_no_skeleton(hub, clip) -> None:
    port, bus = hub
    path, frames = clip
    got, sub = _collect(bus, bus.keys.humans)
    player = _hdt(["replay", f"h36m:{path}", "--subject", "S1", "--action", "Walking", "--camera", "1",
                   "--cameras-file", str(SAMPLE_CAMERAS), "--keypoints-only", "--rate", "200", "--wait", "15"],
                  port)  # fmt: skip
    out, err = player.communicate(timeout=60)
    assert player.returncode == 0, err
    assert f"published {FRAMES} frames" in out
    assert wait_for(lambda: sub.stats()["valid"] == FRAMES, 10), sub.stats()
    time.sleep(0.2)  # nothing else is on its way
    cam = load_cameras(SAMPLE_CAMERAS)["S1"][1]
    assert all(isinstance(d.message, s.Keypoints2D) for d in got) and len(got) == FRAMES
    np.testing.assert_allclose(np.asarray(got[3].message.keypoints), cam.project_world(frames[3]), atol=1e-3)


def test_the_live_perception_loop_runs_from_a_keypoints_only_replay(hub, clip) -> None:
    from hdt_service.perception.lifter.registry import load_lifter
    from hdt_service.services.perception import PerceptionService, PerceptionSettings

    port, bus = hub
    path, _ = clip
    cam = load_cameras(SAMPLE_CAMERAS)["S1"][1]
    got, sub = _collect(bus, bus.keys.skeletons)
    settings = node_settings(port).extend(PerceptionSettings)
    stop = threading.Event()
    with Bus(settings, service="perception") as perc_bus:
        perc = PerceptionService(settings, perc_bus, lifter=load_lifter("mlp"), cameras={cam.id: cam})
        runner = threading.Thread(target=perc.run, args=(stop,), daemon=True)
        runner.start()
        try:
            player = _hdt(["replay", f"h36m:{path}", "--subject", "S1", "--action", "Walking", "--camera", "1",
                           "--cameras-file", str(SAMPLE_CAMERAS), "--keypoints-only", "--rate", "100", "--wait", "15"],
                          port)  # fmt: skip
            _out, err = player.communicate(timeout=60)
            assert player.returncode == 0, err
            assert wait_for(lambda: sub.stats()["valid"] >= FRAMES - 2, 10), (sub.stats(), perc.stats())
        finally:
            stop.set()
            runner.join(timeout=5)
            perc.close()
    assert {d.message.source for d in got} == {"perception"}  # lifted, not the replayed ground truth
    assert all(d.message.camera == cam.id for d in got)


def test_print_skeleton_prints_live_skeletons(hub) -> None:
    port, bus = hub
    proc = spawn([str(CLIENTS / "print_skeleton.py"), "--connect", f"tcp/127.0.0.1:{port}", "--count", "3"],
                 child_env(port, listen=False))  # fmt: skip
    pub = bus.publisher(bus.keys.skeleton("0"))
    assert pub.wait_matched(15)
    for seq in range(500):  # at 50 Hz until the client has printed its three and exited
        pub.put(samples.skeleton(time.time_ns(), seq=seq))
        if wait_for(lambda: proc.poll() is not None, timeout=0.02):
            break
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 3
    assert all(ln.startswith("track    0") and "pelvis (+1.200, +0.000, +0.950)" in ln for ln in lines)


def test_snapshot_client_prints_the_twins_streams(tmp_path: Path) -> None:
    port = free_tcp_port()
    twin = spawn(["-m", "hdt_service.cli", "serve", "twin"], child_env(port, listen=True))
    try:
        with Bus(node_settings(port)) as b:
            watcher = b.watch_alive()
            assert wait_for(lambda: "twin" in watcher.services(), 15)
            b.publish(samples.skeleton(time.time_ns()))
            assert wait_for(lambda: len(b.snapshot().streams) == 1, 10)
        ep = f"tcp/127.0.0.1:{port}"
        proc = spawn([str(CLIENTS / "snapshot.py"), "--connect", ep, "--json"], child_env(port, listen=False))
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        snap = json.loads(out)
        assert snap["schema"] == "hdt.twin_snapshot/1"
        assert list(snap["streams"]) == ["hdt/cell0/human/0/skeleton"]
        proc = spawn([str(CLIENTS / "snapshot.py"), "--connect", ep], child_env(port, listen=False))
        out, _ = proc.communicate(timeout=30)
        assert "hdt/cell0/human/0/skeleton" in out and "hdt.skeleton/1" in out
    finally:
        twin.terminate()
        twin.communicate(timeout=15)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["h36m:/nonexistent.npz", "--subject", "S1", "--action", "Walking"], "no such file"),
        (["video:x.mp4"], "h36m:FILE or rec:FILE"),
        (["h36m:{clip}", "--subject", "S2", "--action", "Walking"], "no subject 'S2'"),
        (["h36m:{clip}", "--subject", "S1", "--action", "Jumping"], "no action 'Jumping'"),
        (["h36m:{clip}", "--subject", "S1"], "need --subject and --action"),
        (["h36m:{clip}", "--subject", "S1", "--action", "Walking", "--keypoints-only"], "--camera N"),
        (["h36m:{clip}", "--subject", "S1", "--action", "Walking", "--camera", "0", "--cameras-file", "/no.json"],
         "no such cameras file"),
    ],
)
def test_hdt_replay_names_what_is_wrong_with_its_input(clip, args: list[str], message: str, monkeypatch) -> None:
    monkeypatch.setenv("HDT_ZENOH_CONNECT", f"tcp/127.0.0.1:{free_tcp_port()}")
    monkeypatch.setenv("HDT_ZENOH_LISTEN", "tcp/127.0.0.1:0")
    result = CliRunner().invoke(app, ["replay", *[a.replace("{clip}", str(clip[0])) for a in args], "--wait", "0"])
    assert result.exit_code != 0
    assert message in result.output + str(result.exception)


def test_hdt_replay_loops_with_increasing_seq_until_interrupted(hub, clip) -> None:
    port, bus = hub
    path, _ = clip
    got, sub = _collect(bus, bus.keys.skeletons)
    player = _hdt(["replay", f"h36m:{path}", "--subject", "S1", "--action", "Walking", "--rate", "200", "--loop",
                   "--wait", "15"], port)  # fmt: skip
    try:
        assert wait_for(lambda: sub.stats()["valid"] >= 2 * FRAMES + 5, 30), sub.stats()
    finally:
        player.send_signal(signal.SIGINT)
        _out, err = player.communicate(timeout=30)
    assert player.returncode == 0, err
    seqs = [d.message.seq for d in got]
    assert seqs == list(range(len(seqs)))
    np.testing.assert_allclose(got[FRAMES].message.joints_array(), got[0].message.joints_array())
