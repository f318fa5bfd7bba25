"""Files of ``hdt objects estimate``: depth images, masks, intrinsics JSON, the result JSON.

* depth: ``.npy`` float metres (``(H, W)``, read without pickle), or a 16-bit ``.png`` in millimetres;
  0 (and NaN in a ``.npy``) = missing;
* mask: ``.png``, non-zero = object (8 or 16 bit, grey or colour: any channel non-zero);
* intrinsics: JSON ``{"fx", "fy", "cx", "cy", "width", "height"}`` (pixels; pixel centres at integers);
* result: JSON ``{"R": 3x3, "t": [x, y, z] metres, "score", "ms"}``, the model-to-camera pose.

Every reader raises :class:`InputError` with the file and the problem in one line.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from hdt_service.perception.objects.render import Intrinsics, RenderError

MAX_PIXELS = 16384 * 16384


class InputError(ValueError):
    """An input file that is not what ``hdt objects estimate`` reads (the message names the file)."""


def read_intrinsics(path: str | Path) -> Intrinsics:
    """``K.json`` -> :class:`Intrinsics` (exactly the keys fx, fy, cx, cy, width, height)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{p}: not a JSON file ({e})") from None
    keys = {"fx", "fy", "cx", "cy", "width", "height"}
    if not isinstance(data, dict) or set(data) != keys:
        got = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise InputError(f"{p}: intrinsics must be an object with exactly the keys {sorted(keys)}, got {got}")
    for k in ("width", "height"):
        v = data[k]
        if isinstance(v, float) and v.is_integer():
            data[k] = int(v)
    try:
        return Intrinsics(**{k: data[k] for k in ("fx", "fy", "cx", "cy")}, width=data["width"],
                          height=data["height"])
    except (RenderError, TypeError) as e:
        raise InputError(f"{p}: {e}") from None


def _read_png(p: Path):
    import cv2

    if not p.is_file():
        raise InputError(f"{p}: no such file")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{p}: not a readable PNG image")
    return img


def read_depth(path: str | Path) -> np.ndarray:
    """A depth file -> ``(H, W)`` float32 metres, 0 = missing (see the module docstring)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".npy":
        if not p.is_file():
            raise InputError(f"{p}: no such file")
        try:
            d = np.load(p, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise InputError(f"{p}: not a numpy .npy array without pickles ({e})") from None
        if d.ndim != 2 or d.dtype.kind not in "fiu":
            raise InputError(f"{p}: depth must be a 2-D numeric array (H, W) in metres, got {d.dtype} {d.shape}")
        d = np.nan_to_num(d.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        if (d < 0).any():
            raise InputError(f"{p}: negative depth values (metres; 0 = missing)")
        if d.max() > 100.0:
            raise InputError(f"{p}: depth up to {d.max():.0f}: a .npy depth is in metres (millimetres go in a "
                             "16-bit .png)")
    elif suffix == ".png":
        img = _read_png(p)
        if img.dtype != np.uint16 or img.ndim != 2:
            raise InputError(f"{p}: a depth PNG must be 16-bit single-channel millimetres, got {img.dtype} "
                             f"with shape {img.shape}")
        d = img.astype(np.float32) / 1000.0
    else:
        raise InputError(f"{p}: depth must be .npy (float metres) or 16-bit .png (millimetres)")
    if d.size == 0 or d.size > MAX_PIXELS:
        raise InputError(f"{p}: image size {d.shape} out of range")
    if not (d > 0).any():
        raise InputError(f"{p}: no valid depth pixel (all 0)")
    return d


def read_mask(path: str | Path) -> np.ndarray:
    """A mask PNG -> ``(H, W)`` bool, non-zero = object."""
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise InputError(f"{p}: a mask must be a .png (non-zero = object)")
    img = _read_png(p)
    m = img != 0
    if m.ndim == 3:
        m = m.any(axis=2)
    if not m.any():
        raise InputError(f"{p}: the mask is empty (no non-zero pixel)")
    return m


def write_result(path: str | Path, result: dict) -> None:
    """Write the result JSON atomically (a reader never sees half a file)."""
    p = Path(path)
    for v in [*np.ravel(result["R"]), *result["t"], result["score"], result["ms"]]:
        if not math.isfinite(float(v)):
            raise ValueError(f"non-finite value in the result: {result}")
    text = json.dumps(result, indent=2) + "\n"
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, p)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
