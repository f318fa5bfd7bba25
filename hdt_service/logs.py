"""Logging set-up shared by every service: stdlib logging with the service name."""

from __future__ import annotations

import logging
import os
import sys


def setup_logging(service: str, level: str | None = None) -> logging.Logger:
    """Configure the root logger once (``HDT_LOG_LEVEL``, default INFO) and return ``hdt.<service>``."""
    lvl = (level or os.environ.get("HDT_LOG_LEVEL", "INFO")).upper()
    root = logging.getLogger()
    if not any(getattr(h, "_hdt", False) for h in root.handlers):
        h = logging.StreamHandler(sys.stderr)
        h.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        h._hdt = True  # type: ignore[attr-defined]
        root.addHandler(h)
    root.setLevel(lvl)
    return logging.getLogger(f"hdt.{service}")
