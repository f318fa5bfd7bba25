"""Reading the inputs of ``hdt eval h36m`` and describing them for ``results.json``."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import hdt_service
from hdt_service.data.h36m import Positions3D, load_3d
from hdt_service.eval.report import sha256


def load_predictions(path: str | Path, subjects: list[str]) -> Positions3D:
    """``positions_3d`` of a predictions file, validated for the selected subjects only.

    Subjects that are not selected are ignored (not even validated), so a file
    with predictions for the training subjects too is fine. Arrays may have 17
    or 32 joints; they come back as 17-joint arrays (metres, the 3D file's world frame).
    """
    return load_3d(path, subjects=subjects)


def describe_inputs(files: dict[str, Path | None], **fields: Any) -> dict[str, Any]:
    """``inputs`` block: the paths given, their sha256, the hdt version and the date (UTC)."""
    given = {k: v for k, v in files.items() if v is not None}
    return {
        **{k: (str(v) if v is not None else None) for k, v in files.items()},
        **fields,
        "sha256": {k: sha256(v) for k, v in given.items() if Path(v).is_file()},
        "hdt_version": hdt_service.__version__,
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
    }
