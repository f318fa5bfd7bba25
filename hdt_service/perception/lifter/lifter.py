"""A ready-to-use lifter: a network, its pruning setting, and batch inference on any sequence length.

``Lifter.predict_sequence(keypoints (T, 17, 3)) -> (T, 17, 3)``: normalised
screen x, y + confidence in, root-relative camera-frame metres out.

How a sequence is fed depends on the network's kind (:mod:`.kinds`):

* DSTformer (F frames per clip): T < F is resampled to F frames the way
  MotionBERT does (``floor(linspace(0, T, F))``, i.e. frames repeated), and the
  outputs of repeated slots are averaged back; T > F runs windows of F with
  stride ``stride`` (default F), the last window aligned to the end, overlaps
  averaged.
* TCN (receptive field R): edges padded by repeating the first/last frame
  (VideoPose3D), one pass.
* MLP: frame by frame.

Missing joints (NaN, confidence below ``masking.CONF_MIN``) are fed as ``(0, 0, 0)``
(:func:`~.masking.mask_missing`), as in training.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from hdt_service.perception.lifter.kinds import KindError, LifterKind, kind_of, kinds_with
from hdt_service.perception.lifter.masking import mask_missing
from hdt_service.perception.lifter.pruners import FramePruner, make_pruner

CHECKPOINT_FORMAT = "hdt-lifter/1"


class LifterError(ValueError):
    """Bad lifter input, checkpoint or name; the message says what and where."""


def load_torch_file(path: Path) -> Any:
    """``torch.load(weights_only=True)``: tensors, dicts, lists, strings and numbers only, so no pickled code runs.

    Any failure (a corrupt file, a pickle naming another global) is a :class:`LifterError` naming the file.
    """
    try:
        with warnings.catch_warnings():  # a bare pickle renamed .pt warns about its protocol before it is refused
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a corrupt or refused file
        reason = " ".join(str(e).split())
        if "weights_only" in reason.lower():
            found = re.search(r"GLOBAL (\S+)", reason)
            reason = (f"refused to unpickle {found.group(1) if found else 'a global'}: a checkpoint may hold only "
                      "tensors, dicts, lists, strings and numbers (the file may be crafted to run code)")
        raise LifterError(f"{path}: not a readable torch checkpoint ({reason[:300]})") from None


@dataclass(frozen=True)
class PruneSpec:
    """Where and how a DSTformer prunes frames.

    Attributes:
        pruner: ``dadc``, ``uniform``, ``motion``, ``attention`` or ``kmeans``.
        prune_after: block index n (1-based) after which frames are pruned.
        keep: frames kept (overrides ``keep_ratio``); both None = adaptive (DADC only).
        keep_ratio: fraction of F kept.
        k: KNN neighbours (DADC).
    """

    pruner: str = "dadc"
    prune_after: int = 1
    keep: int | None = None
    keep_ratio: float | None = 0.25
    k: int = 5

    def build(self) -> FramePruner:
        kw = {"k": self.k} if self.pruner == "dadc" else {}
        return make_pruner(self.pruner, keep=self.keep, keep_ratio=self.keep_ratio, **kw)


def lifter_kind(kind: str) -> LifterKind:
    """The :class:`~.kinds.LifterKind` called ``kind``; :class:`LifterError` if there is none."""
    try:
        return kind_of(kind)
    except KindError as e:
        raise LifterError(str(e)) from None


def build_network(kind: str, model_cfg: dict[str, Any]) -> nn.Module:
    """The network of ``kind`` from its config dict (as stored in checkpoints)."""
    return lifter_kind(kind).build(model_cfg)


def clean_keypoints(keypoints: np.ndarray) -> np.ndarray:
    """Validate ``(T, 17, 2|3)`` and return float32 ``(T, 17, 3)``, missing joints masked (``mask_missing``).

    A joint with NaN or a confidence below ``masking.CONF_MIN`` becomes ``(0, 0, 0)``: the convention the
    training augmentation writes, so training and inference cannot drift apart.
    """
    kp = np.asarray(keypoints, dtype=np.float32)
    if kp.ndim != 3 or kp.shape[1] != 17 or kp.shape[2] not in (2, 3):
        raise LifterError(f"keypoints must be (T, 17, 3) screen x, y, confidence; got shape {kp.shape}")
    if kp.shape[0] == 0:
        raise LifterError("keypoints hold no frames (T = 0)")
    if kp.shape[2] == 2:
        kp = np.concatenate([kp, np.ones_like(kp[..., :1])], axis=-1)
    return mask_missing(kp)


def flip_averaged(predict: Callable[[np.ndarray], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    """Test-time flip augmentation: the mean of ``predict(kp)`` and the mirrored ``predict(mirror(kp))``.

    Mirroring negates the normalised screen x (about the image centre) and swaps left and right joints;
    its 3D counterpart negates camera-frame x, so the second prediction is mirrored back before the mean.
    MotionBERT and VideoPose3D report their Human3.6M numbers this way. It doubles the compute and uses
    no other frames, so a causal ``predict`` stays causal.
    """
    from hdt_service.perception.lifter.data import flip  # data imports nothing of this module's

    def run(keypoints: np.ndarray) -> np.ndarray:
        kp = clean_keypoints(keypoints)
        a = predict(kp)
        b = flip(torch.from_numpy(np.ascontiguousarray(predict(flip(torch.from_numpy(kp)).numpy())))).numpy()
        return (a + b) / 2

    return run


class Lifter:
    """A trained lifting network with its inference settings.

    Args:
        kind: the kind's name (``dstformer``, ``tcn``, ``mlp``: :data:`~.kinds.KINDS`).
        net: the network (put in eval mode here).
        model_cfg: the network's config dict (saved with it).
        prune: pruning, for a kind that can prune (a DSTformer); None = unpruned.
        name: display name (registry name or checkpoint path).
        meta: anything stored with the checkpoint (training config, metrics).
    """

    def __init__(
        self,
        kind: str,
        net: nn.Module,
        model_cfg: dict[str, Any],
        prune: PruneSpec | None = None,
        name: str = "",
        meta: dict[str, Any] | None = None,
    ) -> None:
        spec = lifter_kind(kind)
        if prune is not None and not spec.can_prune:
            raise LifterError(f"only a {kinds_with('can_prune')} can prune frames, not a {kind}")
        self.kind = kind
        self.kind_spec = spec
        self.net = net.eval()
        self.model_cfg = dict(model_cfg)
        self.prune = prune
        self.pruner = prune.build() if prune is not None else None
        self.name = name
        self.meta = dict(meta or {})

    # -- properties ---------------------------------------------------
    @property
    def clip_len(self) -> int:
        """Frames the network sees at once: F (dstformer), receptive field (tcn), 1 (mlp)."""
        return self.kind_spec.clip_len(self.net)

    @property
    def can_prune(self) -> bool:
        """Frame pruning applies to this kind (:attr:`~.kinds.LifterKind.can_prune`)."""
        return self.kind_spec.can_prune

    @property
    def supports_window_hop(self) -> bool:
        """A stream can serve several frames per forward pass (:attr:`~.kinds.LifterKind.supports_window_hop`)."""
        return self.kind_spec.supports_window_hop

    @property
    def supports_cached_stream(self) -> bool:
        """The kind can stream causally with cached keys/values (weights permitting: :attr:`trained_causal`)."""
        return self.kind_spec.supports_cached_stream

    def history_frames(self, lookahead: int) -> int:
        """Frames a stream keeps to emit each pose ``lookahead`` frames late."""
        return self.kind_spec.history_frames(self.clip_len, lookahead)

    @property
    def trained_causal(self) -> bool:
        """True when the weights were trained with causal steps (``p_causal`` > 0) and can stream causally."""
        return float((self.meta.get("train_config") or {}).get("p_causal") or 0) > 0

    def with_prune(self, prune: PruneSpec | None, name: str | None = None) -> Lifter:
        """The same weights with another pruning setting."""
        return Lifter(self.kind, self.net, self.model_cfg, prune, name or self.name, self.meta)

    def num_params(self) -> int:
        return sum(p.numel() for p in self.net.parameters())

    # -- inference ----------------------------------------------------
    def forward(self, x: torch.Tensor, out_frames: torch.Tensor | None = None) -> torch.Tensor:
        """Network on a batch: dstformer/mlp ``(B, F, 17, 3)`` -> same shape; tcn ``(B, T+R-1)`` -> ``(B, T)``."""
        n = self.prune.prune_after if self.prune else 1
        return self.kind_spec.forward(self.net, x, self.pruner, n, out_frames)

    @torch.inference_mode()
    def predict_sequence(self, keypoints: np.ndarray, stride: int | None = None, batch: int = 16) -> np.ndarray:
        """Lift a whole sequence: ``(T, 17, 3)`` screen coords -> ``(T, 17, 3)`` root-relative metres."""
        kp = torch.from_numpy(clean_keypoints(keypoints))
        return self.kind_spec.predict_sequence(self, kp, stride, batch)

    # -- persistence --------------------------------------------------
    def save(self, path: str | Path, extra: dict[str, Any] | None = None) -> None:
        """Write a checkpoint (float32 weights, configs, ``meta`` + ``extra``)."""
        obj = {
            "format": CHECKPOINT_FORMAT,
            "kind": self.kind,
            "model_cfg": self.model_cfg,
            "prune": asdict(self.prune) if self.prune else None,
            "state_dict": {k: v.detach().float().cpu() for k, v in self.net.state_dict().items()},
            "meta": {**self.meta, **(extra or {})},
        }
        torch.save(obj, Path(path))

    @classmethod
    def load(cls, path: str | Path, name: str | None = None) -> Lifter:
        """Read a checkpoint written by :meth:`save`; errors name the file and the problem."""
        path = Path(path)
        if not path.is_file():
            raise LifterError(f"{path}: no such lifter checkpoint")
        obj = load_torch_file(path)
        if not isinstance(obj, dict) or obj.get("format") != CHECKPOINT_FORMAT:
            raise LifterError(f"{path}: not an hdt lifter checkpoint (expected format {CHECKPOINT_FORMAT!r})")
        net = build_network(obj["kind"], obj["model_cfg"])
        try:
            net.load_state_dict(obj["state_dict"])
        except RuntimeError as e:
            raise LifterError(f"{path}: weights do not match the stored config ({e})") from None
        prune = PruneSpec(**obj["prune"]) if obj.get("prune") else None
        return cls(obj["kind"], net, obj["model_cfg"], prune, name or str(path), obj.get("meta", {}))
