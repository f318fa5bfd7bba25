"""Lifter kinds: what differs between a DSTformer, a TCN and an MLP lifter, one class each.

A kind is serialised by its name (``TrainConfig.kind``, the ``kind`` of a
checkpoint, :attr:`Lifter.kind`); everything else about it is asked of its
:class:`LifterKind`: how its network is built from a config dict, how many
frames one forward pass sees, how a whole sequence, a live stream and a
training window are fed to it, and what it can do (prune frames, serve
several streamed frames per forward pass, stream causally with cached
keys/values). Adding a kind is one subclass registered with
:func:`register_kind`; no other module compares kind names.

All poses are root-relative camera-frame metres ``(..., 17, 3)``; inputs are
normalised screen x, y + confidence ``(..., 17, 3)``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, ClassVar, Protocol

import numpy as np
import torch
from torch import nn

from hdt_service.perception.lifter.baselines import FrameMLP, MLPConfig, TCNConfig, TemporalConvNet
from hdt_service.perception.lifter.model import DSTConfig, DSTformer
from hdt_service.perception.lifter.pruners import FramePruner

Window = Callable[[int], np.ndarray]
"""``window(length)``: the newest ``length`` streamed frames ``(length, 17, 3)``, the oldest repeated to fill."""


class KindError(ValueError):
    """An unknown lifter kind name; the message lists the known ones."""


class RunsClips(Protocol):
    """What a kind needs of a lifter to feed it (a :class:`~.lifter.Lifter` is one)."""

    @property
    def clip_len(self) -> int: ...

    def forward(self, x: torch.Tensor, out_frames: torch.Tensor | None = None) -> torch.Tensor: ...


class LifterKind(ABC):
    """One kind of lifting network: construction, feeding and capabilities.

    Attributes:
        name: the serialised name (configs, checkpoints).
        clip_output: what one forward pass on one clip returns, in words (model cards).
        can_prune: frame pruning (:class:`~.lifter.PruneSpec`) applies to its network.
        supports_window_hop: in a stream, one forward pass can serve several consecutive
            output frames (``StreamingLifter(hop > 1)``).
        supports_cached_stream: it can stream causally with cached keys/values
            (:mod:`.causal`) and be trained with causal steps (``p_causal`` > 0).
    """

    name: ClassVar[str]
    clip_output: ClassVar[str]
    can_prune: ClassVar[bool] = False
    supports_window_hop: ClassVar[bool] = False
    supports_cached_stream: ClassVar[bool] = False

    @abstractmethod
    def build(self, model_cfg: dict[str, Any]) -> nn.Module:
        """The network from its config dict (as stored in checkpoints)."""

    @abstractmethod
    def clip_len(self, net: nn.Module) -> int:
        """Input frames one forward pass sees."""

    def history_frames(self, clip_len: int, lookahead: int) -> int:
        """Frames a stream keeps to emit a pose ``lookahead`` frames late (default: a window centred on it)."""
        return (clip_len - 1) // 2 + lookahead + 1

    def forward(self, net: nn.Module, x: torch.Tensor, pruner: FramePruner | None, prune_after: int,
                out_frames: torch.Tensor | None) -> torch.Tensor:
        """The network on a batch ``x``; ``out_frames`` picks output frames (default: all)."""
        y = net(x)
        return y if out_frames is None else y[:, out_frames]

    @abstractmethod
    def predict_sequence(self, lifter: RunsClips, kp: torch.Tensor, stride: int | None, batch: int) -> np.ndarray:
        """A whole clean sequence ``(T, 17, 3)`` -> poses ``(T, 17, 3)``."""

    @abstractmethod
    def stream_poses(self, lifter: RunsClips, window: Window, lag: int, hop: int) -> np.ndarray:
        """Poses ``(n, 17, 3)``, n >= 1, of stream frames ``e .. e + n - 1``, ``e`` being ``lag`` frames before
        the newest; frames after ``e`` are what the same forward pass serves for the next pushes (``hop``)."""

    @abstractmethod
    def train_window(self, net: nn.Module, out_frames: int) -> int:
        """Input frames per training window that regresses ``out_frames`` poses (where the kind chooses)."""

    @abstractmethod
    def train_forward(self, net: nn.Module, x: torch.Tensor, y: torch.Tensor, pruner: FramePruner | None,
                      prune_after: int, causal: bool, out_frames: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Prediction and matching target of a training batch ``x, y (B, L, 17, 3)``."""


KINDS: dict[str, LifterKind] = {}
"""Every registered kind by name, in registration order."""


def register_kind(cls: type[LifterKind]) -> type[LifterKind]:
    """Class decorator: make ``cls`` known under ``cls.name``."""
    KINDS[cls.name] = cls()
    return cls


def kind_of(name: str) -> LifterKind:
    """The registered kind called ``name``.

    Raises:
        KindError: no kind has that name.
    """
    try:
        return KINDS[name]
    except KeyError:
        raise KindError(f"unknown lifter kind {name!r}; known: {list(KINDS)}") from None


def kinds_with(capability: str) -> str:
    """Names of the kinds whose flag ``capability`` (e.g. ``"can_prune"``) is true, ``" or "``-joined (messages)."""
    return " or ".join(k.name for k in KINDS.values() if getattr(k, capability))


@register_kind
class DSTformerKind(LifterKind):
    """AC-HPE's DSTformer: F frames in, F poses out; prunes frames, hops, streams causally with caches.

    A sequence with T < F is resampled to F frames the way MotionBERT does
    (``floor(linspace(0, T, F))``, frames repeated) and the outputs of repeated
    slots are averaged back; T > F runs windows of F with ``stride`` (default F),
    the last window aligned to the end, overlaps averaged. A stream sees the last
    F frames and regresses only the frames it serves.
    """

    name = "dstformer"
    clip_output = "one pose per input frame"
    can_prune = True
    supports_window_hop = True
    supports_cached_stream = True

    def build(self, model_cfg: dict[str, Any]) -> nn.Module:
        return DSTformer(DSTConfig(**model_cfg))

    def clip_len(self, net: nn.Module) -> int:
        return int(net.cfg.num_frames)  # type: ignore[union-attr]

    def history_frames(self, clip_len: int, lookahead: int) -> int:
        return clip_len

    def forward(self, net: nn.Module, x: torch.Tensor, pruner: FramePruner | None, prune_after: int,
                out_frames: torch.Tensor | None) -> torch.Tensor:
        return net(x, pruner=pruner, prune_after=prune_after, out_frames=out_frames)

    def predict_sequence(self, lifter: RunsClips, kp: torch.Tensor, stride: int | None, batch: int) -> np.ndarray:
        T, F = kp.shape[0], lifter.clip_len
        if T < F:
            idx = torch.floor(torch.linspace(0, T, F + 1)[:-1]).long().clamp_max(T - 1)
            y = lifter.forward(kp[idx][None])[0]
            out = torch.zeros(T, 17, 3).index_add_(0, idx, y)
            cnt = torch.zeros(T).index_add_(0, idx, torch.ones(F))
            return (out / cnt[:, None, None]).numpy()
        stride = stride or F
        starts = list(range(0, T - F + 1, stride))
        if starts[-1] != T - F:
            starts.append(T - F)
        out = torch.zeros(T, 17, 3)
        cnt = torch.zeros(T)
        for i in range(0, len(starts), batch):
            chunk = starts[i : i + batch]
            y = lifter.forward(torch.stack([kp[s : s + F] for s in chunk]))
            for s, ys in zip(chunk, y, strict=True):
                out[s : s + F] += ys
                cnt[s : s + F] += 1
        return (out / cnt[:, None, None]).numpy()

    def stream_poses(self, lifter: RunsClips, window: Window, lag: int, hop: int) -> np.ndarray:
        F = lifter.clip_len
        slot0 = F - 1 - lag
        served = torch.arange(slot0, min(F, slot0 + hop))
        return lifter.forward(torch.from_numpy(window(F))[None], out_frames=served)[0].numpy()

    def train_window(self, net: nn.Module, out_frames: int) -> int:
        return self.clip_len(net)

    def train_forward(self, net: nn.Module, x: torch.Tensor, y: torch.Tensor, pruner: FramePruner | None,
                      prune_after: int, causal: bool, out_frames: int) -> tuple[torch.Tensor, torch.Tensor]:
        return net(x, pruner=None if causal else pruner, prune_after=prune_after, causal=causal), y


@register_kind
class TCNKind(LifterKind):
    """VideoPose3D's dilated TCN, receptive field R: one pose per R input frames.

    A sequence is edge-padded by repeating its first/last frame and lifted in
    one pass; a stream sees the R frames centred on the output frame, frames
    beyond the newest one being the newest repeated.
    """

    name = "tcn"
    clip_output = "one output pose"

    def build(self, model_cfg: dict[str, Any]) -> nn.Module:
        cfg = dict(model_cfg)
        cfg["filter_widths"] = tuple(cfg.get("filter_widths", (3, 3, 3, 3)))
        return TemporalConvNet(TCNConfig(**cfg))

    def clip_len(self, net: nn.Module) -> int:
        return int(net.cfg.receptive_field)  # type: ignore[union-attr]

    def predict_sequence(self, lifter: RunsClips, kp: torch.Tensor, stride: int | None, batch: int) -> np.ndarray:
        R = lifter.clip_len
        pad = (R - 1) // 2
        x = torch.cat([kp[:1].expand(pad, -1, -1), kp, kp[-1:].expand(R - 1 - pad, -1, -1)])
        return lifter.forward(x[None]).squeeze(0).numpy()

    def stream_poses(self, lifter: RunsClips, window: Window, lag: int, hop: int) -> np.ndarray:
        half = (lifter.clip_len - 1) // 2
        win = window(half + 1 + lag)[: half * 2 + 1]
        future = half * 2 + 1 - win.shape[0]
        if future > 0:
            win = np.concatenate([win, np.repeat(win[-1:], future, axis=0)])
        return lifter.forward(torch.from_numpy(win)[None])[0, :1].numpy()

    def train_window(self, net: nn.Module, out_frames: int) -> int:
        return self.clip_len(net) + out_frames - 1

    def train_forward(self, net: nn.Module, x: torch.Tensor, y: torch.Tensor, pruner: FramePruner | None,
                      prune_after: int, causal: bool, out_frames: int) -> tuple[torch.Tensor, torch.Tensor]:
        pad = (self.clip_len(net) - 1) // 2
        return net(x), y[:, pad : pad + out_frames]


@register_kind
class MLPKind(LifterKind):
    """Martinez et al.'s single-frame MLP: every frame lifted on its own."""

    name = "mlp"
    clip_output = "one output pose"

    def build(self, model_cfg: dict[str, Any]) -> nn.Module:
        return FrameMLP(MLPConfig(**model_cfg))

    def clip_len(self, net: nn.Module) -> int:
        return 1

    def predict_sequence(self, lifter: RunsClips, kp: torch.Tensor, stride: int | None, batch: int) -> np.ndarray:
        return lifter.forward(kp[None]).squeeze(0).numpy()

    def stream_poses(self, lifter: RunsClips, window: Window, lag: int, hop: int) -> np.ndarray:
        x = window(lag + 1)[:1]
        return lifter.forward(torch.from_numpy(x)[None])[0, :1].numpy()

    def train_window(self, net: nn.Module, out_frames: int) -> int:
        return out_frames

    def train_forward(self, net: nn.Module, x: torch.Tensor, y: torch.Tensor, pruner: FramePruner | None,
                      prune_after: int, causal: bool, out_frames: int) -> tuple[torch.Tensor, torch.Tensor]:
        return net(x), y
