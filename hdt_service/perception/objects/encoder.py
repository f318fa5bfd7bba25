"""Viewpoint encoders: a crop -> a unit vector, nearly unchanged by in-plane rotation, that tells viewpoints apart.

Two behind one interface (:class:`Encoder`):

* :class:`LearnedEncoder`: OVE6D's idea on CPU scale, a small CNN (four stride-2 convolutions, global
  average pooling, a linear layer) on the 2-channel normalised crop (:mod:`.crops`), trained
  contrastively on renders of procedurally generated meshes so that the same viewpoint under any
  in-plane rotation, distance and sensor noise maps close and other viewpoints far
  (``hdt train viewpoint-encoder``, :mod:`.train`). Weights: ``models/viewpoint_encoder/viewpoint_encoder.pt``.
* :class:`ClassicalEncoder`: the Fourier-polar descriptor of :func:`.crops.classical_descriptor`,
  rotation-invariant by construction; nothing to train (the comparison baseline, and the fallback
  when no weights are shipped).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import ClassVar, Protocol

import numpy as np

from hdt_service.perception.objects.crops import classical_descriptor

MODELS_DIR = Path(__file__).resolve().parents[3] / "models"
DEFAULT_WEIGHTS = MODELS_DIR / "viewpoint_encoder" / "viewpoint_encoder.pt"


class EncoderError(ValueError):
    """An unknown encoder name or unreadable weights file (the message names it)."""


class Encoder(Protocol):
    """Maps crops to L2-normalised descriptors (cosine similarity = dot product)."""

    name: str
    digest: str
    """Identifies the weights (a codebook built with other weights is not reused)."""

    def encode(self, images: np.ndarray, specs: np.ndarray) -> np.ndarray:
        """``images (N, 2, S, S)`` crops and their polar spectra ``(N, C, A, R)`` -> ``(N, D)`` float32 unit rows."""
        ...


class ClassicalEncoder:
    """The rotation-invariant Fourier-polar descriptor (see :func:`.crops.classical_descriptor`)."""

    name: ClassVar[str] = "classical"
    digest: ClassVar[str] = "fourier-polar-1"

    def encode(self, images: np.ndarray, specs: np.ndarray) -> np.ndarray:
        return np.stack([classical_descriptor(s) for s in specs]).astype(np.float32)


def build_network(dim: int = 64, width: int = 32):
    """The viewpoint CNN: ``(N, 2, 64, 64)`` -> ``(N, dim)`` (not normalised)."""
    import torch.nn as nn

    def block(i: int, o: int) -> list:
        return [nn.Conv2d(i, o, 3, stride=2, padding=1), nn.GroupNorm(8, o), nn.ReLU(inplace=True)]

    return nn.Sequential(*block(2, width), *block(width, 2 * width), *block(2 * width, 4 * width),
                         *block(4 * width, 4 * width), nn.AdaptiveAvgPool2d(1), nn.Flatten(),
                         nn.Linear(4 * width, 4 * width), nn.ReLU(inplace=True), nn.Linear(4 * width, dim))


class LearnedEncoder:
    """The trained CNN (weights file: a ``state_dict`` plus its ``config`` JSON, read with ``weights_only``)."""

    name: ClassVar[str] = "learned"

    def __init__(self, weights: str | Path = DEFAULT_WEIGHTS, batch: int = 256) -> None:
        import torch

        p = Path(weights)
        if not p.is_file():
            raise EncoderError(f"{p}: no viewpoint-encoder weights (train them: hdt train viewpoint-encoder)")
        try:
            blob = torch.load(p, map_location="cpu", weights_only=True)
            cfg = json.loads(blob["config"])
            self.net = build_network(dim=int(cfg["dim"]), width=int(cfg["width"]))
            self.net.load_state_dict(blob["state_dict"])
        except Exception as e:  # a truncated or foreign file
            raise EncoderError(f"{p}: not viewpoint-encoder weights ({type(e).__name__}: {e})") from None
        self.net.eval()
        self.config = cfg
        self.batch = batch
        self.digest = hashlib.sha256(p.read_bytes()).hexdigest()[:16]

    def encode(self, images: np.ndarray, specs: np.ndarray) -> np.ndarray:
        import torch

        out = []
        with torch.inference_mode():
            for i in range(0, len(images), self.batch):
                z = self.net(torch.from_numpy(np.ascontiguousarray(images[i:i + self.batch], dtype=np.float32)))
                out.append(torch.nn.functional.normalize(z, dim=1).numpy())
        return np.concatenate(out).astype(np.float32)


def learned_is_better() -> bool:
    """True if shipped weights exist and their card's held-out retrieval beats the classical descriptor's."""
    card = DEFAULT_WEIGHTS.with_suffix(".json")
    if not (DEFAULT_WEIGHTS.is_file() and card.is_file()):
        return False
    try:
        m = json.loads(card.read_text())["retrieval_top1_within_15deg"]
        return float(m["learned"]) >= float(m["classical"])
    except (OSError, ValueError, KeyError, TypeError):
        return False


def load_encoder(name: str = "auto") -> Encoder:
    """``classical``, ``learned`` (shipped weights), a ``.pt`` path, or ``auto``.

    ``auto`` is the learned encoder when its model card measured better held-out retrieval than the
    classical descriptor, else the classical one.
    """
    if name == "classical":
        return ClassicalEncoder()
    if name == "learned":
        return LearnedEncoder(DEFAULT_WEIGHTS)
    if name == "auto":
        return LearnedEncoder(DEFAULT_WEIGHTS) if learned_is_better() else ClassicalEncoder()
    if name.endswith(".pt"):
        return LearnedEncoder(name)
    raise EncoderError(f"encoder must be auto, learned, classical or a .pt file, got {name!r}")
