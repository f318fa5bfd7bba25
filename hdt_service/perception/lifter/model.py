"""DSTformer (MotionBERT's dual-stream spatio-temporal transformer) with frame pruning.

Input ``(B, F, 17, 3)``: normalised screen x, y and confidence. Output
``(B, F, 17, 3)``: root-relative camera-frame metres.

Each block runs two streams on the ``(B, F, J, C)`` tokens, spatial-then-temporal
(ST) and temporal-then-spatial (TS); a learned per-token softmax weight fuses
them (MotionBERT's ``ts_attn``). Spatial attention mixes the J joints of a
frame, temporal attention the frames of a joint.

Pruning (AC-HPE): after block ``n`` a :class:`FramePruner` keeps ``f`` of the F
frames; blocks ``n+1..depth`` run on those only. A token-recovery cross
attention (as in HoT) then restores all F frames: per joint, the queries are
the un-pruned block-``n`` tokens of every frame, the keys/values the final
kept tokens. With no pruner the recovery layer is skipped, so the same weights
give the unpruned network.

Causal mode (``causal=True``, unpruned): temporal attention is masked so frame
t sees frames 0..t; weights trained with some causal steps (``p_causal``)
serve offline clips bidirectionally and live streams causally, with cached
keys and values (:mod:`.causal`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as fn
from torch import nn

from hdt_service.perception.lifter.pruners import FramePruner, Selection


@dataclass(frozen=True)
class DSTConfig:
    """DSTformer size.

    Attributes:
        num_frames: clip length F the temporal embedding is built for (27, 81, 243).
        num_joints: J (17 for H36M-17).
        in_channels: 3 (x, y, confidence).
        dim: token width C.
        depth: number of dual-stream blocks.
        heads: attention heads (dim must divide).
        mlp_ratio: hidden width of the MLPs / dim.
        dim_rep: width of the representation before the regression head.
    """

    num_frames: int = 81
    num_joints: int = 17
    in_channels: int = 3
    dim: int = 64
    depth: int = 5
    heads: int = 4
    mlp_ratio: float = 2.0
    dim_rep: int = 256


class Attention(nn.Module):
    """Multi-head attention over axis 1 of ``(N, L, C)``; optional key mask and received-attention scores."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(
        self, x: torch.Tensor, key_mask: torch.Tensor | None = None, need_scores: bool = False, causal: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        N, L, C = x.shape
        q, k, v = self.qkv(x).reshape(N, L, 3, self.heads, C // self.heads).permute(2, 0, 3, 1, 4)
        mask = None if key_mask is None else key_mask[:, None, None, :]
        if causal and mask is not None:
            raise ValueError("causal attention takes no key mask (pruned frames are not causal)")
        out = fn.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=causal)
        scores = None
        if need_scores:
            if causal:
                raise ValueError("received-attention scores are not defined for causal attention")
            # Received attention per key, averaged over heads and queries: (N, L).
            logits = (q @ k.transpose(-1, -2)) * (C // self.heads) ** -0.5
            if mask is not None:
                logits = logits.masked_fill(~mask, float("-inf"))
            scores = logits.softmax(dim=-1).mean(dim=(1, 2))
        return self.proj(out.transpose(1, 2).reshape(N, L, C)), scores


class CrossAttention(nn.Module):
    """Multi-head cross attention: queries ``(N, Lq, C)`` attend to keys/values ``(N, Lk, C)``."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, q_in: torch.Tensor, kv_in: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        N, Lq, C = q_in.shape
        Lk = kv_in.shape[1]
        h = self.heads
        q = self.q(q_in).reshape(N, Lq, h, C // h).transpose(1, 2)
        k, v = self.kv(kv_in).reshape(N, Lk, 2, h, C // h).permute(2, 0, 3, 1, 4)
        mask = None if key_mask is None else key_mask[:, None, None, :]
        out = fn.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.proj(out.transpose(1, 2).reshape(N, Lq, C))


def _mlp(dim: int, ratio: float) -> nn.Sequential:
    hidden = int(dim * ratio)
    return nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))


class AxisBlock(nn.Module):
    """Pre-norm attention + MLP over one axis of ``(B, F, J, C)``: ``"spatial"`` (J) or ``"temporal"`` (F)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float, axis: str) -> None:
        super().__init__()
        if axis not in ("spatial", "temporal"):
            raise ValueError(f"axis must be 'spatial' or 'temporal', got {axis!r}")
        self.axis = axis
        self.norm1 = nn.LayerNorm(dim)
        self.attn = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = _mlp(dim, mlp_ratio)

    def forward(
        self, x: torch.Tensor, frame_mask: torch.Tensor | None = None, need_scores: bool = False,
        causal: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``causal`` (temporal axis only): frame t attends to frames 0..t of the clip."""
        B, F, J, C = x.shape
        if self.axis == "spatial":
            seq = x.reshape(B * F, J, C)
            a, _ = self.attn(self.norm1(seq))
            seq = seq + a
            seq = seq + self.mlp(self.norm2(seq))
            return seq.reshape(B, F, J, C), None
        seq = x.transpose(1, 2).reshape(B * J, F, C)
        mask = None if frame_mask is None else frame_mask.repeat_interleave(J, dim=0)
        a, scores = self.attn(self.norm1(seq), key_mask=mask, need_scores=need_scores, causal=causal)
        seq = seq + a
        seq = seq + self.mlp(self.norm2(seq))
        if scores is not None:
            scores = scores.reshape(B, J, F).mean(dim=1)
        return seq.reshape(B, J, F, C).transpose(1, 2), scores


class DualStreamBlock(nn.Module):
    """One DSTformer block: ST and TS streams fused with learned per-token weights."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.st_s = AxisBlock(dim, heads, mlp_ratio, "spatial")
        self.st_t = AxisBlock(dim, heads, mlp_ratio, "temporal")
        self.ts_t = AxisBlock(dim, heads, mlp_ratio, "temporal")
        self.ts_s = AxisBlock(dim, heads, mlp_ratio, "spatial")
        self.fuse = nn.Linear(2 * dim, 2)
        # MotionBERT's initialisation: equal weights for both streams.
        nn.init.zeros_(self.fuse.weight)
        nn.init.constant_(self.fuse.bias, 0.5)

    def forward(
        self, x: torch.Tensor, frame_mask: torch.Tensor | None = None, need_scores: bool = False,
        causal: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        x_st, _ = self.st_s(x)
        x_st, scores = self.st_t(x_st, frame_mask, need_scores, causal)
        x_ts, _ = self.ts_t(x, frame_mask, causal=causal)
        x_ts, _ = self.ts_s(x_ts)
        alpha = self.fuse(torch.cat([x_st, x_ts], dim=-1)).softmax(dim=-1)
        return x_st * alpha[..., :1] + x_ts * alpha[..., 1:], scores


class TokenRecovery(nn.Module):
    """Restore F frames from f kept ones: per joint, block-n tokens of all frames query the kept tokens.

    One pre-norm cross attention with a residual, as HoT's token-recovering attention; no MLP after it
    (the regression head's tanh layer follows). An MLP here would run on all F frames and, at the
    MotionBERT-Lite size, cost 4.3 of the pruned model's 57 GFLOPs.
    """

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.norm_q = nn.LayerNorm(dim)
        self.norm_kv = nn.LayerNorm(dim)
        self.attn = CrossAttention(dim, heads)

    def forward(self, queries: torch.Tensor, kept: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
        """``queries (B, Fq, J, C)``, ``kept (B, f, J, C)``, ``valid (B, f)`` -> ``(B, Fq, J, C)``."""
        B, Fq, J, C = queries.shape
        f = kept.shape[1]
        q = queries.transpose(1, 2).reshape(B * J, Fq, C)
        kv = kept.transpose(1, 2).reshape(B * J, f, C)
        mask = None if valid is None else valid.repeat_interleave(J, dim=0)
        x = q + self.attn(self.norm_q(q), self.norm_kv(kv), mask)
        return x.reshape(B, J, Fq, C).transpose(1, 2)


def gather_frames(x: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """``x (B, F, ...)`` and ``indices (B, f)`` -> ``(B, f, ...)``."""
    shape = indices.shape + (1,) * (x.ndim - 2)
    return torch.gather(x, 1, indices.reshape(shape).expand(*indices.shape, *x.shape[2:]))


class DSTformer(nn.Module):
    """The AC-HPE lifting network: DSTformer blocks, optional frame pruning after block ``prune_after``.

    Args:
        cfg: sizes (:class:`DSTConfig`).
    """

    def __init__(self, cfg: DSTConfig) -> None:
        super().__init__()
        self.cfg = cfg
        C = cfg.dim
        self.embed = nn.Linear(cfg.in_channels, C)
        self.pos_joint = nn.Parameter(torch.zeros(1, 1, cfg.num_joints, C))
        self.pos_time = nn.Parameter(torch.zeros(1, cfg.num_frames, 1, C))
        nn.init.trunc_normal_(self.pos_joint, std=0.02)
        nn.init.trunc_normal_(self.pos_time, std=0.02)
        self.blocks = nn.ModuleList([DualStreamBlock(C, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.depth)])
        self.recovery = TokenRecovery(C, cfg.heads)
        self.norm = nn.LayerNorm(C)
        self.pre_logits = nn.Sequential(nn.Linear(C, cfg.dim_rep), nn.Tanh())
        self.head = nn.Linear(cfg.dim_rep, 3)

    def forward(
        self,
        x: torch.Tensor,
        pruner: FramePruner | None = None,
        prune_after: int = 1,
        out_frames: torch.Tensor | None = None,
        causal: bool = False,
    ) -> torch.Tensor:
        """Lift ``x (B, F, J, 3)`` to ``(B, F, J, 3)`` metres (or ``(B, len(out_frames), J, 3)``).

        Args:
            pruner: keeps ``f`` frames after block ``prune_after`` (1-based); None = unpruned.
            prune_after: block index n in ``1..depth``.
            out_frames: ``(Fo,)`` frame indices to regress (streaming needs only one);
                default all F.
            causal: temporal attention of frame t sees frames 0..t only (no pruning then):
                the output of frame t depends on no later frame, which is what lets
                :class:`~hdt_service.perception.lifter.causal.CausalStream` cache keys and values.
                A causal clip may be shorter than F: ``x (B, T, J, 3)``, T <= F, is slots 0..T-1 of a
                clip (the same outputs as those slots of a full one, as no slot sees a later one).
        """
        F, J = self.cfg.num_frames, self.cfg.num_joints
        T = x.shape[1] if x.ndim == 4 else -1
        if x.ndim != 4 or x.shape[2] != J or not (T == F or (causal and 1 <= T < F)):
            raise ValueError(f"expected (B, {F}, {J}, 3) input (causal: (B, T <= {F}, {J}, 3)), got {tuple(x.shape)}")
        if causal and pruner is not None:
            raise ValueError("causal attention and frame pruning do not combine (clustering sees the whole clip)")
        if pruner is not None and not 1 <= prune_after <= self.cfg.depth:
            raise ValueError(f"prune_after must be in 1..{self.cfg.depth}, got {prune_after}")
        h = self.embed(x) + self.pos_joint + self.pos_time[:, :T]
        sel: Selection | None = None
        queries = None
        mask = None
        for i, block in enumerate(self.blocks, start=1):
            want = pruner is not None and i == prune_after and pruner.needs_attention
            h, scores = block(h, mask, need_scores=want, causal=causal)
            if pruner is not None and i == prune_after:
                sel = pruner.select(h, scores)
                queries = h
                h = gather_frames(h, sel.indices)
                mask = sel.valid if sel.padded else None
        if sel is not None and queries is not None:
            if out_frames is not None:
                queries = queries[:, out_frames]
            h = self.recovery(queries, h, mask)
        elif out_frames is not None:
            h = h[:, out_frames]
        return root_relative(self.head(self.pre_logits(self.norm(h))))


def root_relative(y: torch.Tensor) -> torch.Tensor:
    """``(..., J, 3)`` with joint 0 (pelvis) moved to the origin.

    The losses are all root-aligned, so the network is free to put its pelvis anywhere (the shipped
    weights put it ~0.3 m off); the output contract is root-relative, and placement relies on it.
    """
    return y - y[..., :1, :]
