"""``hdt viz``: Rerun recordings of the live twin (real processes, real .rrd files, loopback web viewer)."""

from __future__ import annotations

import signal
import socket
import subprocess
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from hdt_service.data.h36m import save_3d
from hdt_service.twin import samples
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import child_env, free_tcp_port, hub_settings, node_settings, spawn, wait_for
from hdt_service.viz.live import VizOptions, rerun_binary, run
from hdt_service.viz.rerun_log import TwinLogger

FRAMES = 25


@pytest.fixture
def xdg(tmp_path: Path, monkeypatch) -> dict[str, str]:
    """Rerun's config / analytics / cache go to a temp dir, never the user's home."""
    env = {f"XDG_{k}_HOME": str(tmp_path / f"xdg-{k.lower()}") for k in ("CONFIG", "DATA", "CACHE")}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    return env


def _rrd_print(path: Path) -> str:
    out = subprocess.run([rerun_binary(), "rrd", "print", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout + out.stderr


def test_logger_writes_every_message_type_to_an_rrd_file(tmp_path: Path, xdg) -> None:
    path = tmp_path / "unit.rrd"
    rec = rr.RecordingStream("hdt-test")
    rec.set_sinks(rr.FileSink(str(path)))
    logger = TwinLogger(rec)
    for seq in range(2):
        for msg in samples.every_message(1_700_000_000_000_000_000 + seq * 10**7, seq=seq):
            logger.log(msg)
    rec.flush()
    rec.disconnect()
    assert logger.logged == 16
    text = _rrd_print(path)
    entities = [
        *("/world/human/0/joints", "/world/human/0/bones", "/camera/54138969/human/0/joints", "/world/object/cup-1"),
        *("/world/robot/links", "/world/plan/path", "/safety/d_rh", "/log/task/pick-1"),
    ]
    assert [e for e in entities if e not in text] == []


def test_viz_saves_a_recording_of_a_replayed_clip(tmp_path: Path, xdg) -> None:
    clip = tmp_path / "clip.npz"
    frames = samples.STANDING_17[None] + np.linspace(0, 0.3, FRAMES)[:, None, None]
    save_3d(clip, {"S1": {"Walking": frames.astype(np.float32)}})
    out_rrd = tmp_path / "run.rrd"
    port = free_tcp_port()
    with Bus(hub_settings(port), service="hub", hub=True) as hub:
        watcher = hub.watch_alive()
        viz = spawn(["-m", "hdt_service.cli", "viz", "--save", str(out_rrd)], child_env(port, listen=False, extra=xdg))
        try:
            assert wait_for(lambda: "viz" in watcher.services(), 20), "viz never came up"
            player = spawn(["-m", "hdt_service.cli", "replay", f"h36m:{clip}", "--subject", "S1", "--action", "Walking",
                            "--rate", "100", "--wait", "15"], child_env(port, listen=False))  # fmt: skip
            _out, err = player.communicate(timeout=60)
            assert player.returncode == 0, err
            time.sleep(0.5)  # let the last samples land: hdt viz tells what it logged only on exit, so there
            # is no condition to wait on across the process boundary
        finally:
            viz.send_signal(signal.SIGTERM)
            out, err = viz.communicate(timeout=30)
    assert viz.returncode == 0, err
    assert f"logged {FRAMES} messages" in out
    assert out_rrd.stat().st_size > 1000
    verify = subprocess.run([rerun_binary(), "rrd", "verify", str(out_rrd)], capture_output=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    assert "/world/human/0/joints" in _rrd_print(out_rrd)


def _port_open(port: int) -> bool:
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0


def test_viz_serves_the_web_viewer_on_loopback_and_stops_it(xdg) -> None:
    web, grpc = free_tcp_port(), free_tcp_port()
    args = ["-m", "hdt_service.cli", "viz", "--serve", "--web-port", str(web), "--grpc-port", str(grpc)]
    viz = spawn(args, child_env(free_tcp_port(), listen=False, extra=xdg))
    try:
        assert wait_for(lambda: _port_open(web), 20), "web viewer port never opened"
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=5) as resp:
            assert resp.status == 200
            assert "Rerun" in resp.read().decode("utf-8", "replace")
    finally:
        viz.send_signal(signal.SIGTERM)
        _out, err = viz.communicate(timeout=30)
    assert viz.returncode == 0, err
    assert f"http://127.0.0.1:{web}/?url=" in err
    assert wait_for(lambda: not _port_open(web), 10), "the web viewer outlived hdt viz"


def test_viz_stops_by_itself_after_its_duration(tmp_path: Path, xdg) -> None:
    opts = VizOptions(save=tmp_path / "short.rrd", duration_s=0.2)
    t = time.monotonic()
    assert run(node_settings(free_tcp_port()), opts, threading.Event()) == 0
    assert time.monotonic() - t < 10.0
    assert opts.save.exists()


def test_an_object_with_a_known_mesh_gets_it_drawn_at_its_pose(tmp_path: Path, xdg) -> None:
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "cup.obj").write_text("v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nf 1 2 3\n")
    path = tmp_path / "mesh.rrd"
    rec = rr.RecordingStream("hdt-test")
    rec.set_sinks(rr.FileSink(str(path)))
    logger = TwinLogger(rec, mesh_dir=meshes)
    pose = samples.every_message(1_700_000_000_000_000_000)[2]
    logger.log(pose)
    logger.log(pose)
    rec.flush()
    rec.disconnect()
    text = _rrd_print(path)
    assert "/world/object/cup-1/mesh" in text and "Asset3D" in text
