"""Recording files: every byte kept, malformed lines named with their line number."""

from __future__ import annotations

from pathlib import Path

import pytest

from hdt_service.twin.recording import RecordingError, RecordLine, encode_line, read_recording


def test_utf8_and_binary_payloads_survive_a_write_and_read(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    lines = [RecordLine.of("hdt/cell0/plan", 5, b'{"a": "\\u00e9"}'), RecordLine.of("hdt/cell0/plan", 6, b"\xff\x00")]
    path.write_bytes(b"".join(encode_line(ln) for ln in lines))
    back = read_recording(path)
    assert [ln.payload_bytes() for ln in back] == [b'{"a": "\\u00e9"}', b"\xff\x00"]
    assert back[1].payload is None and back[1].payload_b64 is not None


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"key": "k", "t_ns": 1, "payload": "x"}\nnot json\n', "r.jsonl:2: not a recording line"),
        ('{"key": "k", "t_ns": "soon", "payload": "x"}\n', "r.jsonl:1: not a recording line"),
        ('{"key": "k", "t_ns": 1}\n', "exactly one of payload / payload_b64"),
        ('{"key": "k", "t_ns": 1, "payload_b64": "***"}\n', "not base64"),
    ],
)
def test_a_malformed_line_is_named(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "r.jsonl"
    path.write_text(text)
    with pytest.raises(RecordingError, match=message):
        read_recording(path)


def test_a_missing_recording_is_named(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such recording"):
        read_recording(tmp_path / "none.jsonl")
