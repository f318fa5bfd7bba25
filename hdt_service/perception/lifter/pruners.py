"""Frame pruners: which of the F frame tokens survive after transformer block n.

One class per strategy behind one interface (:class:`FramePruner`):

* :class:`DADCPruner`  - density clustering, the paper's method (eqs 1-11, :mod:`.dadc`).
* :class:`UniformPruner` - evenly spaced frames.
* :class:`MotionPruner` - the frames whose tokens change most from the previous frame.
* :class:`AttentionPruner` - the frames that receive the most temporal attention in block n.
* :class:`KMeansPruner` - k-means with k = budget clusters, the frame nearest each centroid (TPC).

Every pruner sees the block-n tokens ``(B, F, J, C)`` and returns a
:class:`Selection` of frame indices in time order. The budget is the same
option for all: ``keep`` frames (an int) or ``keep_ratio`` of F. DADC alone can
also run adaptively (``keep=None, keep_ratio=None``): each clip keeps exactly
its own centres, and clips of a batch are padded to the largest count with a
``valid`` mask (the model masks the padding out of attention).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch

from hdt_service.perception.lifter.dadc import dadc, rank_for_budget


@dataclass(frozen=True)
class Selection:
    """Kept frames of a batch.

    Attributes:
        indices: ``(B, f)`` long, frame indices into F, ascending in each row.
        valid: ``(B, f)`` bool, False for padding (only the adaptive DADC pads).
    """

    indices: torch.Tensor
    valid: torch.Tensor

    @property
    def padded(self) -> bool:
        return not bool(self.valid.all())


class FramePruner(ABC):
    """Choose the frames to keep. Subclasses implement :meth:`scores` or :meth:`select`.

    Args:
        keep: frames to keep per clip (takes precedence over ``keep_ratio``).
        keep_ratio: fraction of F to keep, rounded to the nearest frame (at least 1).
    """

    name: str = "pruner"
    needs_attention: bool = False

    def __init__(self, keep: int | None = None, keep_ratio: float | None = 0.25) -> None:
        if keep is not None and keep < 1:
            raise ValueError(f"keep must be >= 1 frames, got {keep}")
        if keep_ratio is not None and not 0 < keep_ratio <= 1:
            raise ValueError(f"keep_ratio must be in (0, 1], got {keep_ratio}")
        self.keep = keep
        self.keep_ratio = keep_ratio

    def budget(self, num_frames: int) -> int | None:
        """Frames to keep out of ``num_frames``; None means adaptive (DADC only)."""
        if self.keep is not None:
            return min(self.keep, num_frames)
        if self.keep_ratio is not None:
            return max(1, min(num_frames, round(self.keep_ratio * num_frames)))
        return None

    def select(self, tokens: torch.Tensor, attention: torch.Tensor | None = None) -> Selection:
        """Frames to keep from ``tokens (B, F, J, C)``; ``attention (B, F)`` if :attr:`needs_attention`."""
        f = self.budget(tokens.shape[1])
        if f is None:
            raise ValueError(f"{self.name} pruner needs a budget (keep or keep_ratio)")
        return top_frames(self.scores(tokens, attention), f)

    @abstractmethod
    def scores(self, tokens: torch.Tensor, attention: torch.Tensor | None) -> torch.Tensor:
        """``(B, F)`` priority per frame, higher = keep."""

    def describe(self) -> str:
        b = f"keep={self.keep}" if self.keep is not None else f"keep_ratio={self.keep_ratio}"
        return f"{self.name}({b})"


def frame_features(tokens: torch.Tensor) -> torch.Tensor:
    """``(B, F, J, C)`` tokens -> ``(B, F, C)``: the mean over joints (as HoT's clustering does)."""
    return tokens.mean(dim=2)


def top_frames(scores: torch.Tensor, f: int) -> Selection:
    """The ``f`` highest-scoring frames per row, in time order. Ties go to the earlier frame."""
    F = scores.shape[1]
    # A tiny index-dependent offset makes topk deterministic under ties.
    tie = torch.arange(F, device=scores.device, dtype=torch.float64).flip(0) * 1e-12
    idx = torch.topk(scores.to(torch.float64) + tie, f, dim=1).indices
    idx = idx.sort(dim=1).values
    return Selection(idx, torch.ones_like(idx, dtype=torch.bool))


class DADCPruner(FramePruner):
    """The paper's DADC: keep the cluster centres (eq 9).

    With a budget ``f``: more centres than ``f`` keep the ``f`` with the highest
    gamma; fewer are filled up with the non-outlier frames of highest gamma
    (density x delta rank); outliers only if nothing else is left. Without a
    budget the clip keeps exactly its centres (adaptive).

    Args:
        k: neighbours of the KNN density (eq 3).
    """

    name = "dadc"

    def __init__(self, keep: int | None = None, keep_ratio: float | None = 0.25, k: int = 5) -> None:
        super().__init__(keep, keep_ratio)
        self.k = k

    def scores(self, tokens: torch.Tensor, attention: torch.Tensor | None) -> torch.Tensor:
        return rank_for_budget(dadc(frame_features(tokens), self.k))

    def select(self, tokens: torch.Tensor, attention: torch.Tensor | None = None) -> Selection:
        f = self.budget(tokens.shape[1])
        if f is not None:
            return top_frames(self.scores(tokens, attention), f)
        res = dadc(frame_features(tokens), self.k)
        counts = res.num_centres
        fmax = int(counts.max())
        # Centres sorted to the front in time order; padding repeats a real centre and is masked.
        F = tokens.shape[1]
        t = torch.arange(F, device=tokens.device)
        key = torch.where(res.centres, t, t + F)
        order = key.argsort(dim=1)[:, :fmax]
        valid = torch.arange(fmax, device=tokens.device)[None, :] < counts[:, None]
        order = torch.where(valid, order, order[:, :1])
        return Selection(order, valid)

    def describe(self) -> str:
        if self.keep is None and self.keep_ratio is None:
            return f"dadc(adaptive, k={self.k})"
        return super().describe()[:-1] + f", k={self.k})"


class UniformPruner(FramePruner):
    """Evenly spaced frames (``round(linspace(0, F-1, f))``)."""

    name = "uniform"

    def scores(self, tokens: torch.Tensor, attention: torch.Tensor | None) -> torch.Tensor:
        B, F = tokens.shape[:2]
        f = self.budget(F) or F
        s = torch.zeros(B, F, dtype=torch.float64, device=tokens.device)
        pos = torch.linspace(0, F - 1, f, dtype=torch.float64).round().long().unique()
        s[:, pos] = 1.0
        return s


class MotionPruner(FramePruner):
    """Frames whose token features move most: ``||x_t - x_{t-1}||`` (frame 0 uses frame 1)."""

    name = "motion"

    def scores(self, tokens: torch.Tensor, attention: torch.Tensor | None) -> torch.Tensor:
        x = frame_features(tokens).to(torch.float64)
        m = torch.linalg.vector_norm(x[:, 1:] - x[:, :-1], dim=-1)
        return torch.cat([m[:, :1], m], dim=1)


class AttentionPruner(FramePruner):
    """Frames that receive the most temporal attention in block n (mean over heads, joints, queries)."""

    name = "attention"
    needs_attention = True

    def scores(self, tokens: torch.Tensor, attention: torch.Tensor | None) -> torch.Tensor:
        if attention is None:
            raise ValueError("attention pruner needs the block's attention scores (B, F)")
        return attention.to(torch.float64)


class KMeansPruner(FramePruner):
    """k-means (k = budget) on the frame features; keep the frame nearest each centroid (TPC).

    Deterministic: centroids start at evenly spaced frames, ``iters`` Lloyd steps.
    An empty cluster keeps its starting frame; duplicates are replaced by the
    frames farthest from their centroid.
    """

    name = "kmeans"

    def __init__(self, keep: int | None = None, keep_ratio: float | None = 0.25, iters: int = 10) -> None:
        super().__init__(keep, keep_ratio)
        self.iters = iters

    def scores(self, tokens: torch.Tensor, attention: torch.Tensor | None) -> torch.Tensor:
        x = frame_features(tokens).detach().to(torch.float64)
        B, F, _ = x.shape
        k = self.budget(F) or F
        init = torch.linspace(0, F - 1, k, dtype=torch.float64).round().long()
        cent = x[:, init]
        for _ in range(self.iters):
            lab = torch.cdist(x, cent).argmin(dim=2)  # (B, F)
            onehot = torch.nn.functional.one_hot(lab, k).to(x.dtype)  # (B, F, k)
            n = onehot.sum(dim=1)  # (B, k)
            new = onehot.transpose(1, 2) @ x / n.clamp_min(1)[..., None]
            cent = torch.where(n[..., None] > 0, new, cent)
        dist = torch.cdist(x, cent)  # (B, F, k)
        lab = dist.argmin(dim=2)
        own = dist.gather(2, lab[..., None])[..., 0]
        member = torch.nn.functional.one_hot(lab, k).bool()
        rep = dist.masked_fill(~member, math.inf).argmin(dim=1)  # (B, k); empty -> 0, fixed below
        empty = ~member.any(dim=1)
        rep = torch.where(empty, init[None, :].expand(B, k), rep)
        s = own / (own.max(dim=1, keepdim=True).values + 1e-12)  # in [0, 1]: fill order for duplicates
        s = s.scatter(1, rep, 2.0)  # representatives first
        return s


PRUNERS: dict[str, type[FramePruner]] = {
    p.name: p for p in (DADCPruner, UniformPruner, MotionPruner, AttentionPruner, KMeansPruner)
}


def make_pruner(name: str, keep: int | None = None, keep_ratio: float | None = 0.25, **kw: int) -> FramePruner:
    """Pruner by name (``dadc``, ``uniform``, ``motion``, ``attention``, ``kmeans``)."""
    if name not in PRUNERS:
        raise ValueError(f"unknown pruner {name!r}; known: {sorted(PRUNERS)}")
    return PRUNERS[name](keep=keep, keep_ratio=keep_ratio, **kw)
