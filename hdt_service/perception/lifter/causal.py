"""Causal streaming of a DSTformer with cached keys and values: one new frame costs one frame's work.

With causal temporal attention (``DSTformer(..., causal=True)``) the tokens of
frame t at every layer depend on frames 0..t of the clip only, so when frame
t+1 arrives nothing computed for 0..t changes: each layer keeps the keys and
values of its two temporal attentions, and a new frame runs the whole network
for its own 17 tokens, attending to the cache. That is not an approximation
of the network: :class:`CausalStream` returns what the causal network returns
on the whole clip (tested), but for the cache's int16 rounding
(:mod:`.stream_kernel`: at most 6.2e-5 m on the shipped weights).

The clip has absolute temporal position embeddings for slots 0..F-1, so a
clip cannot slide. The stream therefore runs ``chunks`` = K causal clips
staggered by F // K frames: clip k starts at frame ``k * (F // K)`` and
restarts every F frames. Each frame enters every running clip (rows of one
kernel call, :mod:`.stream_kernel`), and the pose is read from the clip that has seen the most frames, so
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

import time
from collections.abc import Sequence
from dataclasses import asdict

import numpy as np
import torch

from hdt_service.perception.lifter.kinds import kinds_with
from hdt_service.perception.lifter.lifter import Lifter, LifterError, clean_keypoints
from hdt_service.perception.lifter.model import DSTConfig, DSTformer
from hdt_service.perception.lifter.stream_kernel import SMALL_ROWS, cache_list, new_caches, packed_weights, stream_step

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
    camera-frame metres) of the frame just pushed. A frame is one call of the compiled
    :func:`~.stream_kernel.stream_step` on the network's weights as they were when the stream was made.
    """

    def __init__(self, lifter: Lifter, chunks: int = DEFAULT_CHUNKS) -> None:
        self.net = _check(lifter, chunks)
        cfg = self.net.cfg
        self.F, self.K, self.H = cfg.num_frames, chunks, cfg.heads
        self.step = self.F // chunks
        self.eps = float(self.net.norm.eps)
        self.weights = packed_weights(self.net)  # shared by the streams of this network
        self.cache, self.scales = new_caches(self.net, chunks)  # keys and values of every temporal attention block
        self._caches, self._scales = cache_list([self.cache]), cache_list([self.scales])
        self._zeros, self._clips = np.zeros(chunks, dtype=np.int64), np.arange(chunks, dtype=np.int64)
        self.reset()

    def reset(self) -> None:
        """Forget the stream (a new person / a new camera). Old cache slots are never read again."""
        self.t = -1
        self.pos = np.full(self.K, -1, dtype=np.int64)  # slot of the newest frame in each clip

    def _advance(self) -> int:
        """Count the new frame in; the number of running clips (``pos[:active]`` their newest slots)."""
        self.t += 1
        active = min(self.K, self.t // self.step + 1)
        self.pos[:active] = (self.t - np.arange(active) * self.step) % self.F
        return active

    def push(self, keypoints: np.ndarray) -> np.ndarray:
        """Add one frame ``(17, 3)`` (screen x, y, confidence); the pose ``(17, 3)`` m of that frame."""
        return self._step(clean_keypoints(np.asarray(keypoints)[None]))

    def _step(self, kp: np.ndarray) -> np.ndarray:
        """One stream's rows of :func:`push_many`, without its bookkeeping; ``kp (1, 17, 3)`` cleaned."""
        active = self._advance()
        pos = self.pos[:active].copy()
        y = stream_step(kp if active == 1 else np.repeat(kp, active, axis=0), pos, self._caches, self._scales,
                        self._zeros[:active], self._clips[:active], self.H, self.eps, *self.weights)
        return y[int(np.argmax(pos))]


def push_many(streams: Sequence[CausalStream], keypoints: np.ndarray) -> np.ndarray:
    """One new frame ``keypoints (N, 17, 3)`` for each of N streams; their poses ``(N, 17, 3)`` metres.

    The same poses as :meth:`CausalStream.push` one stream at a time (tested). Streams of one network go
    through one kernel call: every running clip of every stream is a row of the same matrix products (BLAS
    once they have more than ``SMALL_ROWS`` rows), and only the attention reads each stream's own cache
    (three people in view: ``docs/benchmarks/perception.md``).
    """
    kps = np.asarray(keypoints)
    if len(streams) != len(kps):
        raise LifterError(f"{len(streams)} streams but {len(kps)} frames of keypoints")
    out = np.zeros((len(streams), 17, 3), dtype=np.float32)
    if not streams:
        return out
    kp = clean_keypoints(kps)
    groups: dict[int, list[int]] = {}  # streams of the same packed weights: one kernel call
    for n, st in enumerate(streams):
        groups.setdefault(id(st.weights), []).append(n)
    for members in groups.values():
        first = streams[members[0]]
        if len(members) == 1:
            out[members[0]] = first._step(kp[members[0] : members[0] + 1])
            continue
        # One row per running clip of each stream: its cache, its clip, the new frame's slot in that clip.
        cache_of, clip_of, pos, owner = [], [], [], []
        for m, n in enumerate(members):
            st = streams[n]
            active = st._advance()
            cache_of += [m] * active
            clip_of += range(active)
            pos += st.pos[:active].tolist()
            owner += [n] * active
        caches = cache_list([streams[n].cache for n in members])
        scales = cache_list([streams[n].scales for n in members])
        slot = np.asarray(pos, dtype=np.int64)
        y = stream_step(kp[owner], slot, caches, scales, np.asarray(cache_of, dtype=np.int64),
                        np.asarray(clip_of, dtype=np.int64), first.H, first.eps, *first.weights)
        # Each stream's pose comes from its clip with the most past context (the largest slot).
        owners = np.asarray(owner)
        for n in members:
            idx = np.nonzero(owners == n)[0]
            out[n] = y[idx[int(np.argmax(slot[idx]))]]
    return out


def warm_up() -> float:
    """Compile (or load from numba's disk cache) the stream kernel, on a tiny random network: the kernel's
    types do not depend on the network's size, so the shipped weights then run compiled. Seconds taken."""
    t0 = time.perf_counter()
    cfg = DSTConfig(num_frames=3, dim=8, depth=1, heads=2, dim_rep=8)
    lf = Lifter("dstformer", DSTformer(cfg), asdict(cfg), None, "warm-up", {"train_config": {"p_causal": 0.5}})
    kp = np.zeros((SMALL_ROWS // 17 + 1, 17, 3), dtype=np.float32)
    # One stream (the one-person path) and enough streams together to take the BLAS path of the products.
    push_many([CausalStream(lf)], kp[:1])
    push_many([CausalStream(lf) for _ in range(len(kp))], kp)
    return time.perf_counter() - t0
