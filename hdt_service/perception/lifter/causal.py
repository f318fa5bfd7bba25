"""Causal streaming of a DSTformer with cached keys and values: one new frame costs one frame's work.

With causal temporal attention (``DSTformer(..., causal=True)``) the tokens of
frame t at every layer depend on frames 0..t of the clip only, so when frame
t+1 arrives nothing computed for 0..t changes: each layer keeps the keys and
values of its two temporal attentions, and a new frame runs the whole network
for its own 17 tokens, attending to the cache. That is exact, not an
approximation: :class:`CausalStream` returns what the causal network returns
on the whole clip (tested).

The clip has absolute temporal position embeddings for slots 0..F-1, so a
clip cannot slide. The stream therefore runs ``chunks`` = K causal clips
staggered by F // K frames: clip k starts at frame ``k * (F // K)`` and
restarts every F frames. Each frame enters every running clip (one batched
step), and the pose is read from the clip that has seen the most frames, so
after the first F frames every pose has between ``F - F // K`` and F frames of
past context (K = 3, F = 81: 55 to 81). K = 1 (the default) restarts its one
clip every F frames: the frame after a restart sees only itself, which the
causal training covers (every slot 0..F-1 is trained), and measured on the
held-out sets it costs no accuracy against K = 2 or 3. :func:`causal_schedule`
is that rule, and :func:`predict_causal` computes the same poses offline for a
whole sequence (one batched forward pass per clip) for evaluation.

Use weights trained with causal steps (``p_causal`` > 0 in the training
config, :attr:`Lifter.trained_causal`): a network trained only
bidirectionally never saw the causal mask, so ``StreamingLifter`` keeps such
weights on the window path.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.nn import functional as fn

from hdt_service.perception.lifter.kinds import kinds_with
from hdt_service.perception.lifter.lifter import Lifter, LifterError, clean_keypoints
from hdt_service.perception.lifter.model import AxisBlock, DSTformer, root_relative

# One clip by default: on the held-out sets K = 1, 2, 3 are equally accurate (real P1 83.8 / 83.7 / 83.9 mm,
# docs/benchmarks/lifter.md) and K = 1 costs least. A one-off check (predict_causal + metrics.pose.mpjve on
# the real held-out subjects) gave MPJVE 5.56 / 5.52 / 5.52 mm per frame: no jitter from K = 1's restarts.
DEFAULT_CHUNKS = 1


def causal_schedule(t: int, num_frames: int, chunks: int) -> tuple[int, int]:
    """The staggered clip that serves frame ``t``: ``(k, position of t in clip k)``.

    Clip k starts at ``s_k = k * (F // K)`` and restarts every F frames, so frame
    t sits at slot ``(t - s_k) mod F`` of it; the clip with the largest slot
    (the most past context) serves. Until clip k has started only earlier
    clips count.
    """
    step = num_frames // chunks
    best_k, best_p = 0, -1
    for k in range(chunks):
        s = k * step
        if t < s:
            break
        p = (t - s) % num_frames
        if p > best_p:
            best_k, best_p = k, p
    return best_k, best_p


def _check(lifter: Lifter, chunks: int) -> DSTformer:
    if not lifter.supports_cached_stream:
        raise LifterError(f"causal streaming with cached keys/values needs a "
                          f"{kinds_with('supports_cached_stream')}, not a {lifter.kind}")
    F = lifter.clip_len
    if not 1 <= chunks <= F:
        raise LifterError(f"chunks must be in 1..{F} (the clip length), got {chunks}")
    return lifter.net  # type: ignore[return-value]


@torch.inference_mode()
def predict_causal(lifter: Lifter, keypoints: np.ndarray, chunks: int = DEFAULT_CHUNKS, batch: int = 16) -> np.ndarray:
    """What :class:`CausalStream` emits for a whole sequence, computed offline: ``(T, 17, 3)`` metres.

    Each frame is regressed by the causal network from the staggered clip of
    :func:`causal_schedule` (frames after t are never seen: the clip's later
    slots are padded and causal attention ignores them).
    """
    net = _check(lifter, chunks)
    kp = torch.from_numpy(clean_keypoints(keypoints))
    T, F = kp.shape[0], lifter.clip_len
    starts = np.empty(T, dtype=np.int64)
    for t in range(T):
        starts[t] = t - causal_schedule(t, F, chunks)[1]
    out = torch.empty(T, 17, 3)
    uniq = np.unique(starts)
    for i in range(0, len(uniq), batch):
        group = uniq[i : i + batch]
        # Slots past the sequence end repeat its last frame; causal attention never looks at them.
        idx = torch.from_numpy(np.minimum(group[:, None] + np.arange(F)[None], T - 1))
        y = net(kp[idx], causal=True)
        for s, ys in zip(group, y, strict=True):
            ts = np.nonzero(starts == s)[0]
            out[ts] = ys[torch.from_numpy(ts - s)]
    return out.numpy()


class CausalStream:
    """Per-frame causal DSTformer inference with per-layer key/value caches (see the module docstring).

    Args:
        lifter: a dstformer lifter (its pruning is ignored: causal streaming runs unpruned).
        chunks: K staggered clips; more clips = more guaranteed context and more work per frame.

    ``push(keypoints (17, 3))`` returns the pose ``(17, 3)`` (root-relative
    camera-frame metres) of the frame just pushed.
    """

    def __init__(self, lifter: Lifter, chunks: int = DEFAULT_CHUNKS) -> None:
        self.net = _check(lifter, chunks)
        cfg = self.net.cfg
        self.F, self.K, self.J, self.C, self.H = cfg.num_frames, chunks, cfg.num_joints, cfg.dim, cfg.heads
        self.step = self.F // chunks
        dh = self.C // self.H
        # One cache per temporal AxisBlock (st_t and ts_t of every block): keys and values (K, J, H, F, dh).
        shape = (chunks, self.J, self.H, self.F, dh)
        self._k = [torch.zeros(shape) for _ in range(2 * len(self.net.blocks))]
        self._v = [torch.zeros(shape) for _ in range(2 * len(self.net.blocks))]
        self._slots = torch.arange(self.F)
        self.scale = dh**-0.5
        self._zero = torch.zeros(1, 1, 1)  # the additive mask of the one-clip slice: nothing masked
        self._w = stream_weights(self.net)
        self.reset()

    def reset(self) -> None:
        """Forget the stream (a new person / a new camera)."""
        self.t = -1
        self.pos = torch.full((self.K,), -1, dtype=torch.long)  # slot of the newest frame in each clip

    @torch.inference_mode()
    def push(self, keypoints: np.ndarray) -> np.ndarray:
        """Add one frame ``(17, 3)`` (screen x, y, confidence); the pose ``(17, 3)`` m of that frame."""
        kp = torch.from_numpy(clean_keypoints(np.asarray(keypoints)[None])[0])
        self.t += 1
        active = min(self.K, self.t // self.step + 1)
        for k in range(active):
            self.pos[k] = (self.t - k * self.step) % self.F
        pos = self.pos[:active]
        # Every clip writes frame t to ring slot t mod F (one slice write, not a scatter). Attention
        # ignores key order (positions live in the tokens), so clip k only needs to know which slots
        # hold frames of its current run: those of age (t - frame) <= pos[k].
        ring = self.t % self.F
        # One clip (the default): it restarts with the ring, so its frames are exactly slots 0..ring and
        # attention reads that slice, with no mask (the masked slots' weights were exact zeros).
        bias = None if self.K == 1 else self._bias(ring, pos)
        net, w = self.net, self._w
        # Tokens of the new frame in each running clip: (A, J, C).
        h = fn.linear(kp, *w["embed"])[None] + w["pos_joint"] + w["pos_time"][pos]
        for b, blk in enumerate(w["blocks"]):
            x_st = self._spatial_step(blk["st_s"], h)
            x_st = self._temporal_step(blk["st_t"], x_st, 2 * b, active, ring, bias)
            x_ts = self._temporal_step(blk["ts_t"], h, 2 * b + 1, active, ring, bias)
            x_ts = self._spatial_step(blk["ts_s"], x_ts)
            alpha = fn.linear(torch.cat([x_st, x_ts], dim=-1), *blk["fuse"]).softmax(dim=-1)
            h = x_st * alpha[..., :1] + x_ts * alpha[..., 1:]
        best = int(torch.argmax(pos)) if active > 1 else 0
        y = net.head(net.pre_logits(net.norm(h[best])))
        return root_relative(y).numpy()

    def _bias(self, ring: int, pos: torch.Tensor) -> torch.Tensor:
        """Additive attention mask, one row per (clip, joint, head) query: 0 where the slot is in the clip, -inf not.

        With one clip (the default) the rows are all alike: one ``(1, 1, F)`` row broadcast by ``baddbmm``.
        """
        age = (ring - self._slots) % self.F
        bias = torch.zeros(pos.shape[0], self.F).masked_fill_(age[None] > pos[:, None], float("-inf"))
        if pos.shape[0] == 1:
            return bias[:, None, :]
        return bias.repeat_interleave(self.J * self.H, dim=0)[:, None, :]

    def _spatial_step(self, blk: dict[str, tuple[torch.Tensor, ...]], x: torch.Tensor) -> torch.Tensor:
        """One spatial AxisBlock on the new frame's tokens ``x (A, J, C)`` (the module's math, fewer calls)."""
        A, J, C = x.shape
        H = self.H
        qkv = fn.linear(fn.layer_norm(x, (C,), *blk["norm1"]), *blk["qkv"])
        q, k, v = qkv.view(A, J, 3, H, C // H).permute(2, 0, 3, 1, 4)
        a = fn.scaled_dot_product_attention(q, k, v)
        x = x + fn.linear(a.transpose(1, 2).reshape(A, J, C), *blk["proj"])
        m = fn.gelu(fn.linear(fn.layer_norm(x, (C,), *blk["norm2"]), *blk["fc1"]))
        return x + fn.linear(m, *blk["fc2"])

    def _temporal_step(self, blk: dict[str, tuple[torch.Tensor, ...]], x: torch.Tensor, i: int, active: int,
                       ring: int, bias: torch.Tensor | None) -> torch.Tensor:
        """One temporal AxisBlock for the new frame's tokens ``x (A, J, C)``, attending to cache ``i``."""
        A, J, C = x.shape
        H, F, dh = self.H, self.F, C // self.H
        seq = x.reshape(A * J, C)
        q, k, v = fn.linear(fn.layer_norm(seq, (C,), *blk["norm1"]), *blk["qkv"]).view(A * J, 3, H, dh).unbind(1)
        keys = self._k[i][:active].view(A * J, H, F, dh)
        vals = self._v[i][:active].view(A * J, H, F, dh)
        keys[:, :, ring] = k
        vals[:, :, ring] = v
        keys, vals = keys.view(A * J * H, F, dh), vals.view(A * J * H, F, dh)
        if bias is None:  # one clip: its frames are slots 0..ring
            keys, vals, bias = keys[:, : ring + 1], vals[:, : ring + 1], self._zero
        # One query per row: mask, scale and q.k in one baddbmm beat the CPU SDPA kernel here (~5x).
        logits = torch.baddbmm(bias, q.reshape(A * J * H, 1, dh), keys.transpose(1, 2), alpha=self.scale)
        a = torch.bmm(logits.softmax(dim=-1), vals)  # (A*J*H, 1, dh)
        seq = seq + fn.linear(a.view(A * J, C), *blk["proj"])
        m = fn.gelu(fn.linear(fn.layer_norm(seq, (C,), *blk["norm2"]), *blk["fc1"]))
        seq = seq + fn.linear(m, *blk["fc2"])
        return seq.view(A, J, C)


@torch.inference_mode()
def push_many(streams: Sequence[CausalStream], keypoints: np.ndarray) -> np.ndarray:
    """One new frame ``keypoints (N, 17, 3)`` for each of N streams; their poses ``(N, 17, 3)`` metres.

    The same poses as :meth:`CausalStream.push` one stream at a time (tested), computed together when
    the streams share one network and run one clip each (the default): every linear layer, norm and
    activation runs once on the N streams' tokens, and only the attention over each stream's own
    key/value cache stays per stream. A frame is ~150 small calls whose cost is mostly per call, so
    three people in view cost little more than one (measured: ``docs/benchmarks/perception.md``).
    Other streams (several clips, different networks) are pushed one by one.
    """
    kps = np.asarray(keypoints)
    if len(streams) != len(kps):
        raise LifterError(f"{len(streams)} streams but {len(kps)} frames of keypoints")
    first = streams[0] if streams else None
    if first is None or len(streams) == 1 or any(st.net is not first.net or st.K != 1 for st in streams):
        return np.stack([st.push(k) for st, k in zip(streams, kps, strict=True)]) if streams else \
            np.zeros((0, 17, 3), dtype=np.float32)
    kp = torch.from_numpy(clean_keypoints(kps))
    rings = []
    for st in streams:
        st.t += 1
        st.pos[0] = st.t % st.F  # one clip: its newest frame's slot is the ring's
        rings.append(st.t % st.F)
    w = first._w
    h = fn.linear(kp, *w["embed"]) + w["pos_joint"] + w["pos_time"][torch.tensor(rings)]
    for b, blk in enumerate(w["blocks"]):
        x_st = first._spatial_step(blk["st_s"], h)
        x_st = _temporal_many(streams, blk["st_t"], x_st, 2 * b, rings)
        x_ts = _temporal_many(streams, blk["ts_t"], h, 2 * b + 1, rings)
        x_ts = first._spatial_step(blk["ts_s"], x_ts)
        alpha = fn.linear(torch.cat([x_st, x_ts], dim=-1), *blk["fuse"]).softmax(dim=-1)
        h = x_st * alpha[..., :1] + x_ts * alpha[..., 1:]
    net = first.net
    return root_relative(net.head(net.pre_logits(net.norm(h)))).numpy()


def _temporal_many(streams: Sequence[CausalStream], blk: dict[str, tuple[torch.Tensor, ...]], x: torch.Tensor,
                   i: int, rings: list[int]) -> torch.Tensor:
    """:meth:`CausalStream._temporal_step` of one-clip streams together: tokens ``x (N, J, C)``, stream n's cache
    ``i`` written at slot ``rings[n]`` and attended over its slots ``0..rings[n]``."""
    N, J, C = x.shape
    first = streams[0]
    H, F, dh = first.H, first.F, C // first.H
    seq = x.reshape(N * J, C)
    q, k, v = fn.linear(fn.layer_norm(seq, (C,), *blk["norm1"]), *blk["qkv"]).view(N, J, 3, H, dh).unbind(2)
    out = torch.empty(N, J * H, 1, dh)
    for n, st in enumerate(streams):
        r = rings[n]
        keys, vals = st._k[i][0], st._v[i][0]  # (J, H, F, dh) views: the writes stay in the cache
        keys[:, :, r] = k[n]
        vals[:, :, r] = v[n]
        kk = keys.view(J * H, F, dh)[:, : r + 1]
        vv = vals.view(J * H, F, dh)[:, : r + 1]
        logits = torch.baddbmm(first._zero, q[n].reshape(J * H, 1, dh), kk.transpose(1, 2), alpha=first.scale)
        out[n] = torch.bmm(logits.softmax(dim=-1), vv)
    seq = seq + fn.linear(out.view(N * J, C), *blk["proj"])
    m = fn.gelu(fn.linear(fn.layer_norm(seq, (C,), *blk["norm2"]), *blk["fc1"]))
    seq = seq + fn.linear(m, *blk["fc2"])
    return seq.view(N, J, C)


def _block_weights(blk: AxisBlock) -> dict[str, tuple[torch.Tensor, ...]]:
    """The tensors of one AxisBlock, for calls without the nn.Module machinery (the same parameters, not copies)."""
    return {"norm1": (blk.norm1.weight, blk.norm1.bias, blk.norm1.eps), "qkv": (blk.attn.qkv.weight, blk.attn.qkv.bias),
            "proj": (blk.attn.proj.weight, blk.attn.proj.bias),
            "norm2": (blk.norm2.weight, blk.norm2.bias, blk.norm2.eps),
            "fc1": (blk.mlp[0].weight, blk.mlp[0].bias), "fc2": (blk.mlp[2].weight, blk.mlp[2].bias)}


def stream_weights(net: DSTformer) -> dict[str, object]:
    """Every tensor :class:`CausalStream` uses, looked up once (a frame makes ~150 small calls; attribute
    lookups and module hooks were a third of its time)."""
    return {"embed": (net.embed.weight, net.embed.bias), "pos_joint": net.pos_joint[0],
            "pos_time": net.pos_time[0], "blocks": [
                {"st_s": _block_weights(b.st_s), "st_t": _block_weights(b.st_t), "ts_t": _block_weights(b.ts_t),
                 "ts_s": _block_weights(b.ts_s), "fuse": (b.fuse.weight, b.fuse.bias)} for b in net.blocks]}
