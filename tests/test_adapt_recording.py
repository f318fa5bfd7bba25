"""``hdt data from-recording``: a bus recording's world skeletons -> Human3.6M-format clips, one per track and
continuous interval, 50 Hz; a round trip through the project's own recorder (``clients/record.py``)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hdt_service.cli import app
from hdt_service.data.h36m import load_3d, save_3d
from hdt_service.data.recording import RecordingConversionError, convert, convert_file, resample
from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.recording import RecordLine, encode_line
from hdt_service.twin.testing import child_env, free_tcp_port, hub_settings, spawn, wait_for

CLIENTS = Path(__file__).resolve().parents[1] / "clients"
NS = 1_000_000_000


def _skeleton_line(track: str, t_ns: int, joints: np.ndarray, frame: str = "world", seq: int = 0) -> RecordLine:
    msg = s.skeleton_from_array(joints, track=track, t_ns=t_ns, seq=seq)
    if frame != "world":
        msg = s.Skeleton(t_ns=t_ns, seq=seq, frame=frame, track=track, joints=msg.joints, confidence=msg.confidence)
    return RecordLine.of(f"hdt/cell0/human/{track}/skeleton", t_ns + 1000, s.encode(msg))


def _moving(t_s: np.ndarray) -> np.ndarray:
    """A standing skeleton sliding along x at 0.5 m/s: ``(N, 17, 3)``."""
    return samples.STANDING_17[None] + (0.5 * t_s)[:, None, None] * np.array([1.0, 0.0, 0.0])


def test_resampling_to_50_hz_interpolates_between_skeletons() -> None:
    t = np.array([0, 33_000_000, 66_000_000, 100_000_000], dtype=np.int64)  # ~30 Hz
    joints = _moving(t / NS)
    out = resample(t, joints)
    assert out.shape == (6, 17, 3)  # 0, 20, ..., 100 ms
    np.testing.assert_allclose(out, _moving(np.arange(6) / 50.0), atol=1e-6)


def test_one_clip_per_track_and_continuous_interval() -> None:
    t0 = 1_700_000_000 * NS
    times = np.arange(0, 1.5, 1 / 30)  # 1.5 s at 30 Hz, then a 2 s gap, then 1.5 s more
    lines = [_skeleton_line("0", t0 + int(x * NS), _moving(np.array([x]))[0]) for x in times]
    lines += [_skeleton_line("0", t0 + int((3.5 + x) * NS), _moving(np.array([x]))[0]) for x in times]
    lines += [_skeleton_line("7", t0 + int(x * NS), samples.STANDING_17) for x in times]
    lines += [RecordLine.of("hdt/cell0/plan", t0, b'{"not": "a skeleton"}'),
              RecordLine.of("hdt/cell0/human/0/skeleton", t0, b"\xff garbage"),
              _skeleton_line("0", t0 + NS // 2, samples.STANDING_17, frame="camera:c0")]
    conv = convert(lines)
    assert [(c.subject, c.action) for c in conv.clips] == [("track-0", "Recording 00"), ("track-0", "Recording 01"),
                                                           ("track-7", "Recording 00")]  # fmt: skip
    assert all(c.frames == 74 for c in conv.clips)  # 45 skeletons over 0 .. 1.4667 s: 74 frames at 50 Hz
    np.testing.assert_allclose(conv.positions["track-0"]["Recording 01"][:5], _moving(np.arange(5) / 50.0), atol=1e-5)
    assert conv.skipped == {"other messages": 1, "malformed skeletons": 1, "skeletons in frame 'camera:c0'": 1}


def test_only_the_interval_asked_for_is_read() -> None:
    t0 = 10 * NS
    lines = [_skeleton_line("0", t0 + int(x * NS), _moving(np.array([x]))[0]) for x in np.arange(0, 4, 0.02)]
    conv = convert(lines, start_ns=t0 + NS, end_ns=t0 + 3 * NS)
    (clip,) = conv.clips
    assert (clip.t_start_ns, clip.t_end_ns) == (t0 + NS, t0 + 3 * NS) and clip.frames == 101
    assert conv.skipped["skeletons outside the interval"] == 99
    with pytest.raises(RecordingConversionError, match="before it starts"):
        convert(lines, start_ns=5, end_ns=5)


def test_a_recording_without_skeletons_is_one_error_line(tmp_path: Path) -> None:
    rec = tmp_path / "r.jsonl"
    rec.write_bytes(encode_line(RecordLine.of("hdt/cell0/plan", 1, b"{}")))
    with pytest.raises(RecordingConversionError, match="no world skeleton interval"):
        convert_file(rec)
    res = CliRunner().invoke(app, ["data", "from-recording", str(rec), "--out", str(tmp_path / "o.npz")])
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "no world skeleton interval" in lines[0], res.output
    bad = tmp_path / "bad.jsonl"
    bad.write_text("not json\n")
    res = CliRunner().invoke(app, ["data", "from-recording", str(bad), "--out", str(tmp_path / "o.npz")])
    assert res.exit_code == 2 and "bad.jsonl:1: not a recording line" in res.output


def test_a_replayed_clip_recorded_by_the_recorder_comes_back_as_the_same_clip(tmp_path: Path) -> None:
    """clients/record.py records two ``hdt replay h36m:`` runs a second apart; from-recording gives both clips back."""
    frames = 60  # 1.2 s at 50 Hz
    clips = {"Reach": _moving(np.arange(frames) / 50.0).astype(np.float32),
             "Back": _moving(np.arange(frames)[::-1] / 50.0).astype(np.float32)}
    src = tmp_path / "src.npz"
    save_3d(src, {"S1": clips})
    rec, out = tmp_path / "run.jsonl", tmp_path / "worker.npz"
    port = free_tcp_port()
    with Bus(hub_settings(port), service="hub", hub=True) as bus:
        recorder = spawn([str(CLIENTS / "record.py"), "--connect", f"tcp/127.0.0.1:{port}", "--out", str(rec),
                          "--count", str(2 * frames)], child_env(port, listen=False))  # fmt: skip
        assert wait_for(lambda: len(bus.session.info.peers_zid()) >= 1, 15)
        for action in ("Reach", "Back"):  # two processes: a gap of over a second between the two clips
            player = spawn(["-m", "hdt_service.cli", "replay", f"h36m:{src}", "--subject", "S1", "--action", action,
                            "--wait", "15"], child_env(port, listen=False))  # fmt: skip
            _o, err = player.communicate(timeout=60)
            assert player.returncode == 0, err
            time.sleep(1.0)  # the gap itself: a quick second process start would leave less than from-recording's 0.5 s
        _o, err = recorder.communicate(timeout=30)
        assert recorder.returncode == 0, err
    res = CliRunner().invoke(app, ["data", "from-recording", str(rec), "--out", str(out)])
    assert res.exit_code == 0, res.output
    back = load_3d(out)["track-0"]
    assert list(back) == ["Recording 00", "Recording 01"]
    for got, want in zip(back.values(), clips.values(), strict=True):
        assert abs(len(got) - frames) <= 2  # publication jitter moves the last 50 Hz tick by a frame at most
        n = min(len(got), frames)
        # resampled on the publication times, so off by the publication jitter: at 0.5 m/s, 1 cm per 20 ms late
        np.testing.assert_allclose(got[:n], want[:n], atol=0.03)
        assert np.abs(got[:n] - want[:n]).mean() < 0.005
