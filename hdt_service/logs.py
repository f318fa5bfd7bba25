"""Logging set-up shared by every service: stdlib logging with the service name."""

from __future__ import annotations

import logging
import os
import sys
from typing import TextIO


class _StderrHandler(logging.StreamHandler):
    """A stream handler that writes to whatever ``sys.stderr`` is now, not to the one it was created with.

    Test runners and embedding code swap ``sys.stderr``; a handler holding the old one would
    write to a closed file from a service thread that outlives the swap.
    """

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property  # type: ignore[override]
    def stream(self) -> TextIO:
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        """Ignored: the stream is always the current ``sys.stderr`` (logging assigns it in ``setStream``)."""


LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
"""The values ``HDT_LOG_LEVEL`` takes (any case)."""


def setup_logging(service: str, level: str | None = None) -> logging.Logger:
    """Configure the root logger once (``HDT_LOG_LEVEL``, default INFO) and return ``hdt.<service>``."""
    lvl = (level or os.environ.get("HDT_LOG_LEVEL", "INFO")).upper()
    root = logging.getLogger()
    if not any(getattr(h, "_hdt", False) for h in root.handlers):
        h = _StderrHandler()
        h.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        h._hdt = True  # type: ignore[attr-defined]
        root.addHandler(h)
    if lvl not in LEVELS:
        root.setLevel("INFO")
        logging.getLogger("hdt").warning("HDT_LOG_LEVEL=%r is not one of %s: logging at INFO", lvl, ", ".join(LEVELS))
    else:
        root.setLevel(lvl)
    return logging.getLogger(f"hdt.{service}")
