"""Shipped lifters by name: ``load_lifter("ac-hpe")``, or a checkpoint path.

Names resolve to ``<models dir>/<name>.pt``; the models dir is ``$HDT_MODELS_DIR``
or ``models/`` at the repository root (next to ``hdt_service/``).
"""

from __future__ import annotations

import os
from pathlib import Path

from hdt_service.perception.lifter.lifter import Lifter, LifterError

KNOWN: dict[str, str] = {
    "ac-hpe": "DSTformer with DADC frame pruning after block 1, 20 % of the frames kept (the default)",
    "ac-hpe-full": "the same DSTformer weights, unpruned (both stream causally with cached keys/values)",
    "tcn": "VideoPose3D-style dilated temporal convolutions, receptive field 81",
    "mlp": "Martinez-style single-frame MLP",
}
DEFAULT = "ac-hpe"


def models_dir() -> Path:
    """Where shipped weights live: ``$HDT_MODELS_DIR`` or ``<repo>/models``."""
    env = os.environ.get("HDT_MODELS_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[3] / "models"


def checkpoint_path(name_or_path: str) -> Path:
    """The file behind a shipped name (see :data:`KNOWN`) or a checkpoint path.

    Raises:
        LifterError: unknown name (the message lists the known ones), or missing weights.
    """
    if name_or_path in KNOWN:
        path = models_dir() / f"{name_or_path}.pt"
        if not path.is_file():
            raise LifterError(f"lifter {name_or_path!r}: weights {path} are missing (set HDT_MODELS_DIR?)")
        return path
    p = Path(name_or_path)
    if p.suffix == ".pt" or p.is_file():
        return p
    raise LifterError(f"unknown lifter {name_or_path!r}; known names: {', '.join(KNOWN)} (or a path to a .pt file)")


def load_lifter(name_or_path: str = DEFAULT) -> Lifter:
    """A shipped lifter by name (see :data:`KNOWN`) or a checkpoint file path.

    Raises:
        LifterError: unknown name (the message lists the known ones), or a bad file.
    """
    path = checkpoint_path(name_or_path)
    return Lifter.load(path, name=name_or_path if name_or_path in KNOWN else None)
