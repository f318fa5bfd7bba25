"""Output folders of the commands that write files (``--out`` of ``hdt data synth``, ``hdt eval h36m``, training)."""

from __future__ import annotations

from pathlib import Path


class OutputFolderError(ValueError):
    """An output folder that cannot be made: the message names the path and why."""


def output_folder(path: str | Path) -> Path:
    """Create the folder ``path`` (and its parents) if missing and return it.

    An existing file there, a file among its parents or a place it may not be written are an
    :class:`OutputFolderError` naming the path, not an ``OSError`` traceback.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise OutputFolderError(f"{out}: is an existing file, not a folder (name a new or existing folder)")
    blocking = next((p for p in out.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise OutputFolderError(f"{out}: cannot create the folder, {blocking} is a file")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputFolderError(f"{out}: cannot create the folder ({e.strerror or e})") from None
    return out
