"""Recordings of the bus: JSON lines, one sample per line, as ``clients/record.py`` writes them.

Each line is ``{"key": str, "t_ns": int, "payload": str}``: the key expression
the sample came on, when the recorder received it (integer nanoseconds since
the epoch), and the payload as UTF-8 text. A payload that is not UTF-8 is
stored as ``"payload_b64"`` (standard base64) instead, so a recording keeps
every byte that was on the bus, malformed messages included.
"""

from __future__ import annotations

import base64
import binascii
from collections.abc import Iterator
from pathlib import Path

import msgspec


class RecordingError(ValueError):
    """A recording file is malformed; the message names the file and line."""


class RecordLine(msgspec.Struct, forbid_unknown_fields=True):
    key: str
    t_ns: int
    payload: str | None = None
    payload_b64: str | None = None

    def payload_bytes(self) -> bytes:
        if self.payload is not None:
            return self.payload.encode("utf-8")
        return base64.b64decode(self.payload_b64 or "")

    @classmethod
    def of(cls, key: str, t_ns: int, payload: bytes) -> RecordLine:
        try:
            return cls(key=key, t_ns=t_ns, payload=payload.decode("utf-8"))
        except UnicodeDecodeError:
            return cls(key=key, t_ns=t_ns, payload_b64=base64.b64encode(payload).decode("ascii"))


_decoder = msgspec.json.Decoder(RecordLine)
_encoder = msgspec.json.Encoder()


def encode_line(line: RecordLine) -> bytes:
    return _encoder.encode(line) + b"\n"


def read_recording(path: str | Path) -> list[RecordLine]:
    """Every line of a recording, in file order; :class:`RecordingError` names the first bad line."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    return list(_iter_lines(path))


def _iter_lines(path: Path) -> Iterator[RecordLine]:
    with path.open("rb") as f:
        for n, raw in enumerate(f, start=1):
            if not raw.strip():
                continue
            try:
                line = _decoder.decode(raw)
            except (msgspec.DecodeError, msgspec.ValidationError) as e:
                raise RecordingError(f"{path}:{n}: not a recording line ({e})") from None
            if (line.payload is None) == (line.payload_b64 is None):
                raise RecordingError(f"{path}:{n}: needs exactly one of payload / payload_b64")
            if line.payload_b64 is not None:
                try:
                    base64.b64decode(line.payload_b64, validate=True)
                except binascii.Error as e:
                    raise RecordingError(f"{path}:{n}: payload_b64 is not base64 ({e})") from None
            yield line
