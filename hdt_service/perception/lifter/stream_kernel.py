"""One causal DSTformer frame as one compiled call: the arithmetic of :class:`~.causal.CausalStream`.

Why by hand: a streamed frame is 17 tokens of width 64 through 20 attention
blocks, about 11 M multiply-adds. Run as PyTorch calls it is ~300 operator
dispatches whose fixed cost (5-10 us each on one core) is most of the frame's
time; no library fuses a whole dual-stream step on CPU without a C++ compiler
at run time (``torch.compile`` needs one). Here the step is one numba function
(numba is already the planner's kernel compiler, cached on disk and warmed by
``hdt warm-up``): the matrix products are blocked by hand (BLAS through
``np.dot`` above :data:`SMALL_ROWS` rows), and the norms, attention and
activations are plain loops.

The cached keys and values are int16, each frame's 64 channels of one joint
scaled by their largest magnitude (a float32 scale per frame, :func:`new_caches`):
a frame reads every layer's cache of the frames before it (3.5 MB at float32,
from L3, not L2), and at half the bytes a frame took 0.95-0.96 of the float32
cache's time with the caches cold before each frame (``bench/lifter_generalisation.py``;
0.94 warm, in two one-off paired runs); a stream's memory halves too. The rounding
(at most 1.5e-5 of a frame's largest key or value) moved the shipped weights'
poses by at most 6.2e-5 m from the float32 cache's (the tests compare the stream
with ``DSTformer(..., causal=True)`` on whole clips).

Layout. ``rows`` tokens run together, row ``a`` = one clip of one stream:
``cache_of[a]`` picks its key/value cache in ``caches`` (one array per stream,
``(2, 2 * depth, K, J, H, dh, F)``: keys/values, the temporal attention blocks
``2 b`` (ST stream) and ``2 b + 1`` (TS stream) of block ``b``, K clips) and its
scales in ``scales`` (``(2, 2 * depth, K, J, F)``),
``clip_of[a]`` the clip in it and ``pos[a]`` the frame's slot in that clip:
its time embedding, where its keys and values are written, and the frames it
attends to (slots ``0 .. pos[a]``, one contiguous run). Weights are packed by
:func:`pack_weights`, axis blocks in the order st_s, st_t, ts_t, ts_s.
"""

from __future__ import annotations

import math
import weakref

import numpy as np
from numba import njit
from numba.typed import List

from hdt_service.perception.lifter.model import AxisBlock, DSTformer

# Axis-block order inside a packed block (matches DualStreamBlock's attributes).
_ST_S, _ST_T, _TS_T, _TS_S = 0, 1, 2, 3


def _f32(t: object) -> np.ndarray:
    # A copy always: np.ascontiguousarray would hand back the parameter's own memory, and a stream's weights
    # would change under it when the network is trained or reloaded.
    return np.array(t.detach().numpy(), dtype=np.float32, copy=True)  # type: ignore[attr-defined]


def _axis_weights(blk: AxisBlock) -> list[np.ndarray]:
    a = _f32
    return [a(blk.norm1.weight), a(blk.norm1.bias), a(blk.attn.qkv.weight), a(blk.attn.qkv.bias),
            a(blk.attn.proj.weight), a(blk.attn.proj.bias), a(blk.norm2.weight), a(blk.norm2.bias),
            a(blk.mlp[0].weight), a(blk.mlp[0].bias), a(blk.mlp[2].weight), a(blk.mlp[2].bias)]


def pack_weights(net: DSTformer) -> tuple[np.ndarray, ...]:
    """The network's tensors as float32 arrays for :func:`stream_step`, copied (:func:`packed_weights` shares them).

    Linear weights keep torch's ``(out, in)`` layout. Returns, in :func:`stream_step`'s argument order:
    embed W (C, 3), b; pos_joint (J, C); pos_time (F, C); per axis block stacked ``(depth, 4, ...)``:
    norm1 g, b, qkv W (3C, C), b, proj W, b, norm2 g, b, fc1 W, b, fc2 W, b; fuse W (depth, 2, 2C), b;
    final norm g, b; pre_logits W (R, C), b; head W (3, R), b.
    """
    per = [[_axis_weights(getattr(b, n)) for n in ("st_s", "st_t", "ts_t", "ts_s")] for b in net.blocks]
    stacked = [np.ascontiguousarray(np.stack([np.stack([ab[i] for ab in blk]) for blk in per]))
               for i in range(12)]
    a = _f32
    fuse_w = np.ascontiguousarray(np.stack([a(b.fuse.weight) for b in net.blocks]))
    fuse_b = np.ascontiguousarray(np.stack([a(b.fuse.bias) for b in net.blocks]))
    return (a(net.embed.weight), a(net.embed.bias), a(net.pos_joint[0, 0]), a(net.pos_time[0, :, 0]),
            *stacked, fuse_w, fuse_b, a(net.norm.weight), a(net.norm.bias),
            a(net.pre_logits[0].weight), a(net.pre_logits[0].bias), a(net.head.weight), a(net.head.bias))


_PACKED: weakref.WeakKeyDictionary[DSTformer, tuple[tuple[int, ...], tuple[np.ndarray, ...]]] = \
    weakref.WeakKeyDictionary()


def packed_weights(net: DSTformer) -> tuple[np.ndarray, ...]:
    """:func:`pack_weights` once per set of weights: the streams of one network (a new one per person who
    comes into view) share it, where packing took 5.1 of the 6.5 ms a new stream cost here. Packed again
    when a parameter has been written in place since (torch counts every tensor's in-place writes:
    optimiser steps, ``load_state_dict``; not writes through ``.data``, which bypass the count)."""
    versions = tuple(p._version for p in net.parameters())
    hit = _PACKED.get(net)
    if hit is None or hit[0] != versions:
        hit = _PACKED[net] = (versions, pack_weights(net))
    return hit[1]


def new_caches(net: DSTformer, chunks: int) -> tuple[np.ndarray, np.ndarray]:
    """Zeroed key/value cache of one stream: ``(2, 2 * depth, K, J, H, dh, F)`` int16 (frames last) and
    its scales ``(2, 2 * depth, K, J, F)`` float32 (a cached value = int16 * its frame's scale)."""
    c = net.cfg
    shape = (2, 2 * c.depth, chunks, c.num_joints)
    return (np.zeros((*shape, c.heads, c.dim // c.heads, c.num_frames), dtype=np.int16),
            np.ones((*shape, c.num_frames), dtype=np.float32))


def cache_list(caches: list[np.ndarray]) -> List:
    """A numba typed list of stream caches, or of their scales (what :func:`stream_step` takes)."""
    out = List()
    for c in caches:
        out.append(c)
    return out


@njit(cache=True, fastmath=True)
def _layer_norm(x: np.ndarray, g: np.ndarray, b: np.ndarray, eps: float) -> np.ndarray:
    n, c = x.shape
    out = np.empty_like(x)
    for i in range(n):
        xi, oi = x[i], out[i]
        m = np.float32(0.0)
        for k in range(c):
            m += xi[k]
        m /= c
        v = np.float32(0.0)
        for k in range(c):
            d = xi[k] - m
            v += d * d
        inv = np.float32(1.0 / math.sqrt(v / c + eps))
        for k in range(c):
            oi[k] = (xi[k] - m) * inv * g[k] + b[k]
    return out


# Rows up to which the hand-blocked product beats BLAS's sgemm: a (17, 64) x (64, 192) product (one stream) took
# 11.4 against 21.7 us here, at 51 rows (three streams together) 41.5 against 25.6 us (best of five runs each).
SMALL_ROWS = 24


@njit(cache=True, fastmath=True)
def _linear(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``x (M, K) @ w.T + b`` with ``w (N, K)`` in torch's layout."""
    M, K = x.shape
    N = w.shape[0]
    if M > SMALL_ROWS:
        y = np.dot(x, w.T)
        for i in range(M):
            yi = y[i]
            for j in range(N):
                yi[j] += b[j]
        return y
    y = np.empty((M, N), dtype=np.float32)
    # Four rows by two columns per pass over K: each loaded weight is used four times and each input twice,
    # and the eight dot products vectorise along K (the contiguous axis of both operands).
    i = 0
    while i + 4 <= M:
        x0, x1, x2, x3 = x[i], x[i + 1], x[i + 2], x[i + 3]
        for j in range(0, N - 1, 2):
            w0, w1 = w[j], w[j + 1]
            s00 = s01 = s10 = s11 = s20 = s21 = s30 = s31 = np.float32(0.0)
            for k in range(K):
                u, v = w0[k], w1[k]
                s00 += x0[k] * u
                s01 += x0[k] * v
                s10 += x1[k] * u
                s11 += x1[k] * v
                s20 += x2[k] * u
                s21 += x2[k] * v
                s30 += x3[k] * u
                s31 += x3[k] * v
            y[i, j], y[i, j + 1] = s00 + b[j], s01 + b[j + 1]
            y[i + 1, j], y[i + 1, j + 1] = s10 + b[j], s11 + b[j + 1]
            y[i + 2, j], y[i + 2, j + 1] = s20 + b[j], s21 + b[j + 1]
            y[i + 3, j], y[i + 3, j + 1] = s30 + b[j], s31 + b[j + 1]
        if N % 2:
            for r in range(i, i + 4):
                y[r, N - 1] = _dot(x[r], w[N - 1]) + b[N - 1]
        i += 4
    for r in range(i, M):
        for j in range(N):
            y[r, j] = _dot(x[r], w[j]) + b[j]
    return y


@njit(cache=True, fastmath=True)
def _dot(a: np.ndarray, b: np.ndarray) -> np.float32:
    s = np.float32(0.0)
    for k in range(a.shape[0]):
        s += a[k] * b[k]
    return s


@njit(cache=True, fastmath=True)
def _exp_parts(y: np.ndarray, bits: np.ndarray) -> None:
    """``y (n,)`` float32 exponents in base 2, in place -> the mantissa part; ``bits`` (int32) gets the
    exponent part, so that ``exp2(y) = y_out * bits.view(float32)``; exactly 0 below ``2^-60``.

    By hand (2^round(y) from the exponent bits times a degree-7 series of 2^f, |f| <= 1/2: relative error
    ~1e-7, float32's rounding) because numba's math.exp is a scalar libm call per element, which was a third
    of the attention's time; this loop vectorises. The cut at 2^-60 (far below float32's resolution next to
    the terms that matter: a softmax's largest is 1, erf's 1) keeps denormal floats out of the products.
    """
    for i in range(y.shape[0]):
        r = np.float32(np.rint(max(y[i], np.float32(-61.0))))
        f = (y[i] - r) * np.float32(0.6931471805599453)
        y[i] = np.float32(1.0) + f * (np.float32(1.0) + f * (np.float32(1 / 2) + f * (np.float32(1 / 6) + f * (
            np.float32(1 / 24) + f * (np.float32(1 / 120) + f * (np.float32(1 / 720) + f * np.float32(1 / 5040)))))))
        bits[i] = (np.int32(r) + np.int32(127)) << 23 if r >= np.float32(-60.0) else 0


@njit(cache=True, fastmath=True)
def _softmax(v: np.ndarray, bits: np.ndarray) -> None:
    """In place, ``v (n,)`` float32; ``bits`` an int32 scratch of at least n."""
    n = v.shape[0]
    mx = v.max()
    for i in range(n):
        v[i] = (v[i] - mx) * np.float32(1.4426950408889634)
    _exp_parts(v, bits[:n])
    scale = bits[:n].view(np.float32)
    z = np.float32(0.0)
    for i in range(n):
        v[i] *= scale[i]
        z += v[i]
    iz = np.float32(1.0) / z
    for i in range(n):
        v[i] *= iz


@njit(cache=True, fastmath=True)
def _gelu(x: np.ndarray) -> None:
    """In place on ``x (n, m)``: ``x * (1 + erf(x / sqrt 2)) / 2``, torch's exact GELU.

    erf by Abramowitz & Stegun 7.1.26 (absolute error <= 1.5e-7) on the vectorised exp above: math.erf
    is a scalar libm call per element, and the GELUs were 14 % of a frame with it.
    """
    flat = x.reshape(x.size)
    n = flat.shape[0]
    t = np.empty(n, dtype=np.float32)
    e = np.empty(n, dtype=np.float32)
    bits = np.empty(n, dtype=np.int32)
    r = np.float32(1.0 / math.sqrt(2.0))
    for i in range(n):
        a = abs(flat[i]) * r
        t[i] = np.float32(1.0) / (np.float32(1.0) + np.float32(0.3275911) * a)
        e[i] = -a * a * np.float32(1.4426950408889634)
    _exp_parts(e, bits)
    scale = bits.view(np.float32)
    for i in range(n):
        ti = t[i]
        poly = ti * (np.float32(0.254829592) + ti * (np.float32(-0.284496736) + ti * (np.float32(1.421413741) + ti * (
            np.float32(-1.453152027) + ti * np.float32(1.061405429)))))
        erf = np.float32(1.0) - poly * e[i] * scale[i]
        v = flat[i]
        flat[i] = np.float32(0.5) * v * (np.float32(1.0) + (erf if v >= 0 else -erf))


@njit(cache=True, fastmath=True)
def _tanh(x: np.ndarray) -> None:
    """In place on ``x (n, m)``: tanh, as ``(1 - e) / (1 + e)``, ``e = exp(-2 |x|)``, with the sign of x.

    On the vectorised exp above (within 2e-7 of float64's tanh, tested): math.tanh is a scalar libm
    call per element: the 17 x 256 of the representation layer took 68 us a frame with it, 8 us so (timed
    alone, the other core busy).
    """
    flat = x.reshape(x.size)
    n = flat.shape[0]
    e = np.empty(n, dtype=np.float32)
    bits = np.empty(n, dtype=np.int32)
    for i in range(n):
        e[i] = np.float32(-2.8853900817779268) * abs(flat[i])  # -2 |x| log2(e): exp(-2 |x|) = 2^this
    _exp_parts(e, bits)
    scale = bits.view(np.float32)
    for i in range(n):
        u = e[i] * scale[i]
        t = (np.float32(1.0) - u) / (np.float32(1.0) + u)
        flat[i] = t if flat[i] >= 0 else -t


@njit(cache=True, fastmath=True)
def _mlp_residual(x: np.ndarray, g: np.ndarray, b: np.ndarray, w1: np.ndarray, b1: np.ndarray,
                  w2: np.ndarray, b2: np.ndarray, eps: float) -> np.ndarray:
    """``x + fc2(gelu(fc1(norm2(x))))``."""
    hid = _linear(_layer_norm(x, g, b, eps), w1, b1)
    _gelu(hid)
    y = _linear(hid, w2, b2)
    y += x
    return y


@njit(cache=True, fastmath=True)
def _qkv(x: np.ndarray, W: tuple, blk: int, ab: int, eps: float) -> np.ndarray:
    """An AxisBlock's queries, keys and values ``(n, 3C)`` of its tokens ``x (n, C)``."""
    g1, b1, wqkv, bqkv = W[0], W[1], W[2], W[3]
    return _linear(_layer_norm(x, g1[blk, ab], b1[blk, ab], eps), wqkv[blk, ab], bqkv[blk, ab])


@njit(cache=True, fastmath=True)
def _attention_out(att: np.ndarray, x: np.ndarray, W: tuple, blk: int, ab: int, eps: float) -> np.ndarray:
    """The rest of an AxisBlock after its attention ``att (n, C)``: projection, residual, MLP with residual."""
    (_, _, _, _, wp, bp, g2, b2, w1, bb1, w2, bb2) = W
    y = _linear(att, wp[blk, ab], bp[blk, ab])
    y += x
    return _mlp_residual(y, g2[blk, ab], b2[blk, ab], w1[blk, ab], bb1[blk, ab], w2[blk, ab], bb2[blk, ab], eps)


@njit(cache=True, fastmath=True)
def _spatial(x: np.ndarray, rows: int, J: int, H: int, W: tuple, blk: int, ab: int, eps: float) -> np.ndarray:
    """One spatial AxisBlock: tokens ``x (rows * J, C)``, attention among the J joints of each row."""
    C = x.shape[1]
    dh = C // H
    scale = np.float32(dh ** -0.5)
    qkv = _qkv(x, W, blk, ab, eps)
    att = np.zeros((rows * J, C), dtype=np.float32)
    logit = np.empty(J, dtype=np.float32)
    bits = np.empty(J, dtype=np.int32)
    for a in range(rows):
        base = a * J
        for h in range(H):
            o = h * dh
            for i in range(J):
                q = qkv[base + i, o : o + dh]
                for j in range(J):
                    k = qkv[base + j, C + o : C + o + dh]
                    s = np.float32(0.0)
                    for d in range(dh):
                        s += q[d] * k[d]
                    logit[j] = s * scale
                _softmax(logit, bits)
                out = att[base + i, o : o + dh]
                for j in range(J):
                    p = logit[j]
                    v = qkv[base + j, 2 * C + o : 2 * C + o + dh]
                    for d in range(dh):
                        out[d] += p * v[d]
    return _attention_out(att, x, W, blk, ab, eps)


@njit(cache=True, fastmath=True)
def _head_logits(row: np.ndarray, keys: np.ndarray, c0: int, dh: int, n: int, scale: np.float32,
                 out: np.ndarray) -> None:
    """``out[:n]`` = the query's logits against frames ``0 .. n-1`` of one head (channels ``c0 .. c0+dh-1``
    of ``row`` and of ``keys (C, F)``), before the frames' key scales.

    Four channels per pass over the frames: a pass is one short loop (n <= F frames) whose fixed cost (the
    views, the vector loop's set-up and tail) was most of the time with one channel a pass. With four (and
    the heads' exponentials in one loop, :func:`_temporal`) a temporal block's attention took 0.65-0.67 of
    the time on its own (the 17 joints of one row, caches warm, n = 1..81; eight channels a pass was no
    faster), and a whole frame 0.93-0.99 of it (the caches' bytes, not the arithmetic, are the rest; one-off
    paired runs; ``bench/lifter_generalisation.py`` pairs the kernel before too).
    """
    for i in range(n):
        out[i] = 0.0
    c = c0
    while c + 4 <= c0 + dh:
        q0, q1, q2, q3 = row[c] * scale, row[c + 1] * scale, row[c + 2] * scale, row[c + 3] * scale
        k0, k1, k2, k3 = keys[c, :n], keys[c + 1, :n], keys[c + 2, :n], keys[c + 3, :n]
        for i in range(n):
            out[i] += (q0 * np.float32(k0[i]) + q1 * np.float32(k1[i]) + q2 * np.float32(k2[i])
                       + q3 * np.float32(k3[i]))
        c += 4
    while c < c0 + dh:  # a head width that is not a multiple of four
        q, k = row[c] * scale, keys[c, :n]
        for i in range(n):
            out[i] += q * np.float32(k[i])
        c += 1


@njit(cache=True, fastmath=True)
def _head_values(p: np.ndarray, vals: np.ndarray, c0: int, dh: int, n: int, out: np.ndarray) -> None:
    """``out[c] = sum_i p[i] * vals[c, i]`` for the head's channels ``c0 .. c0+dh-1``, frames ``0 .. n-1``
    (four channels per pass, as :func:`_head_logits`)."""
    c = c0
    while c + 4 <= c0 + dh:
        v0, v1, v2, v3 = vals[c, :n], vals[c + 1, :n], vals[c + 2, :n], vals[c + 3, :n]
        a0 = a1 = a2 = a3 = np.float32(0.0)
        for i in range(n):
            w = p[i]
            a0 += w * np.float32(v0[i])
            a1 += w * np.float32(v1[i])
            a2 += w * np.float32(v2[i])
            a3 += w * np.float32(v3[i])
        out[c], out[c + 1], out[c + 2], out[c + 3] = a0, a1, a2, a3
        c += 4
    while c < c0 + dh:
        v = vals[c, :n]
        a = np.float32(0.0)
        for i in range(n):
            a += p[i] * np.float32(v[i])
        out[c] = a
        c += 1


@njit(cache=True, fastmath=True)
def _temporal(x: np.ndarray, rows: int, J: int, H: int, W: tuple, blk: int, ab: int, ci: int, caches: List,
              scales: List, cache_of: np.ndarray, clip_of: np.ndarray, pos: np.ndarray, eps: float) -> np.ndarray:
    """One temporal AxisBlock: the new frame's tokens write their keys/values to cache ``ci`` and attend to it."""
    C = x.shape[1]
    dh = C // H
    scale = np.float32(dh ** -0.5)
    log2e = np.float32(1.4426950408889634)
    qkv = _qkv(x, W, blk, ab, eps)
    att = np.zeros((rows * J, C), dtype=np.float32)
    for a in range(rows):
        cache, sc = caches[cache_of[a]], scales[cache_of[a]]
        keys, vals = cache[0, ci, clip_of[a]], cache[1, ci, clip_of[a]]
        key_scales, val_scales = sc[0, ci, clip_of[a]], sc[1, ci, clip_of[a]]
        F = keys.shape[3]
        r = pos[a]
        n = r + 1
        # The heads' logits side by side in one buffer: the exponentials of all heads are one loop.
        logit = np.empty((H, n), dtype=np.float32)
        flat = logit.reshape(H * n)
        bits = np.empty(H * n, dtype=np.int32)
        two = bits.view(np.float32)
        for j in range(J):
            t = a * J + j
            row = qkv[t]
            # The joint's heads side by side: (H, dh, F) is (C, F), channel c in head c // dh; frames on the
            # contiguous axis, so the loops over them vectorise.
            kj = keys[j].reshape((C, F))
            vj = vals[j].reshape((C, F))
            ks, vs = key_scales[j], val_scales[j]
            ks[r] = _quantise(row[C : 2 * C], kj[:, r])
            vs[r] = _quantise(row[2 * C :], vj[:, r])
            for h in range(H):
                lh = logit[h]  # views indexed from 0: numba's negative-index check would stop vectorising
                _head_logits(row, kj, h * dh, dh, n, scale, lh)
                m = np.float32(-np.inf)
                for i in range(n):
                    lh[i] *= ks[i]
                    m = max(m, lh[i])
                m *= log2e
                for i in range(n):
                    lh[i] = lh[i] * log2e - m
            _exp_parts(flat, bits)  # the softmax of every head: 2^(logit - max), then each head's sum
            out = att[t]
            for h in range(H):
                lh, sh = logit[h], two[h * n : (h + 1) * n]
                z = np.float32(0.0)
                for i in range(n):
                    lh[i] *= sh[i]
                    z += lh[i]
                iz = np.float32(1.0) / z
                for i in range(n):  # each frame's value scale folded into its weight
                    lh[i] *= iz * vs[i]
                _head_values(lh, vj, h * dh, dh, n, out)
    return _attention_out(att, x, W, blk, ab, eps)


@njit(cache=True, fastmath=True)
def _quantise(v: np.ndarray, out: np.ndarray) -> np.float32:
    """``v (C,)`` float32 -> ``out (C,)`` int16 (a strided view is fine); returns the scale (out * scale ~ v)."""
    m = np.float32(0.0)
    for c in range(v.shape[0]):
        m = max(m, abs(v[c]))
    if not m > 0:  # all zero (or NaN, which the cleaned keypoints cannot produce): zeros, scale 1
        out[:] = 0
        return np.float32(1.0)
    s = m / np.float32(32767.0)
    inv = np.float32(1.0) / s
    for c in range(v.shape[0]):
        out[c] = np.int16(np.rint(v[c] * inv))  # half to even, as round(); rint vectorises
    return s


@njit(cache=True, fastmath=True)
def stream_step(kp: np.ndarray, pos: np.ndarray, caches: List, scales: List, cache_of: np.ndarray, clip_of: np.ndarray,
                heads: int, eps: float,
                emb_w: np.ndarray, emb_b: np.ndarray, pos_joint: np.ndarray, pos_time: np.ndarray,
                g1: np.ndarray, b1: np.ndarray, wqkv: np.ndarray, bqkv: np.ndarray, wp: np.ndarray,
                bp: np.ndarray, g2: np.ndarray, b2: np.ndarray, w1: np.ndarray, bb1: np.ndarray,
                w2: np.ndarray, bb2: np.ndarray, fuse_w: np.ndarray, fuse_b: np.ndarray,
                norm_g: np.ndarray, norm_b: np.ndarray, pre_w: np.ndarray, pre_b: np.ndarray,
                head_w: np.ndarray, head_b: np.ndarray) -> np.ndarray:
    """Every row's new frame through the causal network: ``kp (rows, J, 3)`` normalised 2D with
    confidence, ``pos (rows,)`` its slot in its clip -> root-relative poses ``(rows, J, 3)`` metres
    (camera axes). Writes the frame's keys and values to the caches (see the module docstring)."""
    rows, J = kp.shape[0], kp.shape[1]
    C = emb_w.shape[0]
    W = (g1, b1, wqkv, bqkv, wp, bp, g2, b2, w1, bb1, w2, bb2)
    h = _linear(kp.reshape(rows * J, 3), emb_w, emb_b)
    for a in range(rows):
        for j in range(J):
            for c in range(C):
                h[a * J + j, c] += pos_joint[j, c] + pos_time[pos[a], c]
    depth = g1.shape[0]
    for b in range(depth):
        x_st = _spatial(h, rows, J, heads, W, b, _ST_S, eps)
        x_st = _temporal(x_st, rows, J, heads, W, b, _ST_T, 2 * b, caches, scales, cache_of, clip_of, pos, eps)
        x_ts = _temporal(h, rows, J, heads, W, b, _TS_T, 2 * b + 1, caches, scales, cache_of, clip_of, pos, eps)
        x_ts = _spatial(x_ts, rows, J, heads, W, b, _TS_S, eps)
        n = h.shape[0]
        f0s, f0t, f1s, f1t = fuse_w[b, 0, :C], fuse_w[b, 0, C:], fuse_w[b, 1, :C], fuse_w[b, 1, C:]
        for i in range(n):
            xs, xt = x_st[i], x_ts[i]
            l0 = fuse_b[b, 0]
            l1 = fuse_b[b, 1]
            for c in range(C):
                l0 += xs[c] * f0s[c] + xt[c] * f0t[c]
                l1 += xs[c] * f1s[c] + xt[c] * f1t[c]
            m = max(l0, l1)
            e0 = math.exp(l0 - m)
            e1 = math.exp(l1 - m)
            a0 = np.float32(e0 / (e0 + e1))
            a1 = np.float32(e1 / (e0 + e1))
            for c in range(C):
                h[i, c] = x_st[i, c] * a0 + x_ts[i, c] * a1
    rep = _linear(_layer_norm(h, norm_g, norm_b, eps), pre_w, pre_b)
    _tanh(rep)
    y = _linear(rep, head_w, head_b).reshape(rows, J, 3)
    for a in range(rows):
        for j in range(J - 1, -1, -1):
            for k in range(3):
                y[a, j, k] -= y[a, 0, k]
    return y
