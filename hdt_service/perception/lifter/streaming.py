"""Streaming inference: one 3D pose out per 2D frame in, from a ring buffer.

``StreamingLifter.push(keypoints (17, 3))`` returns the root-relative pose
``(17, 3)`` metres of frame ``t - lookahead`` (``t`` = the frame just pushed),
or None while the first ``lookahead`` frames arrive; :meth:`flush` returns the
poses still owed at the end of a stream.

What is computed per frame (honestly):

* DSTformer, causal (``lookahead = 0``) with weights trained for it (``p_causal``
  in the training config, :attr:`Lifter.trained_causal`): :class:`~.causal.CausalStream`,
  causal temporal attention with per-layer key/value caches, so a frame costs
  one frame's tokens through the network, not a window (``mode="cached"``).
* DSTformer otherwise (``mode="window"``): the network sees the last F frames (the oldest frame repeated
  until F have arrived, a causal version of MotionBERT's padding). Its
  temporal attention mixes every frame and the temporal position embedding
  shifts with the window, so nothing inside the window can be reused when it
  slides: each recompute is a full forward pass. What the design saves:
  the token-recovery attention and the regression head run only for the
  output frames needed (``out_frames``), and with ``hop = s > 1`` one forward
  pass serves ``s`` consecutive output frames (this needs ``lookahead >= s - 1``,
  because the last frame served must already be in the window). The cost per
  frame is then one forward pass / s; the latency of frame e is between
  ``lookahead - s + 1`` and ``lookahead`` frames of look-ahead.
* TCN: the receptive field centred on the output frame; frames beyond the
  newest one are the newest repeated (``lookahead`` < R/2 makes it causal-ish).
* MLP: the output frame alone.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from hdt_service.perception.lifter.causal import DEFAULT_CHUNKS, CausalStream
from hdt_service.perception.lifter.kinds import kinds_with
from hdt_service.perception.lifter.lifter import Lifter, LifterError, clean_keypoints

MODES = ("auto", "window", "cached")


class StreamingLifter:
    """Ring-buffer streaming around a :class:`Lifter`.

    Args:
        lifter: the lifter (any kind).
        lookahead: frames of delay; 0 = causal (pose of the newest frame).
        hop: output frames per forward pass (DSTformer only); ``1 <= hop <= lookahead + 1``.
        mode: ``"cached"`` = causal DSTformer with key/value caches (needs ``lookahead = 0``);
            ``"window"`` = a forward pass over the last F frames; ``"auto"`` = cached when
            ``lookahead = 0`` and the weights were trained causally, else window.
        chunks: staggered causal clips of the cached mode (:class:`~.causal.CausalStream`).
    """

    def __init__(self, lifter: Lifter, lookahead: int = 0, hop: int = 1, mode: str = "auto",
                 chunks: int = DEFAULT_CHUNKS) -> None:
        if lookahead < 0:
            raise LifterError(f"lookahead must be >= 0 frames, got {lookahead}")
        if not 1 <= hop <= lookahead + 1:
            raise LifterError(f"hop must be in 1..lookahead+1 = 1..{lookahead + 1}, got {hop}")
        if hop > 1 and not lifter.supports_window_hop:
            raise LifterError(f"hop > 1 only helps a {kinds_with('supports_window_hop')}, "
                              f"not a {lifter.kind}")
        if mode not in MODES:
            raise LifterError(f"mode must be one of {MODES}, got {mode!r}")
        if mode == "auto":
            mode = ("cached" if lookahead == 0 and lifter.supports_cached_stream and lifter.trained_causal
                    else "window")
        if mode == "cached" and lookahead != 0:
            raise LifterError(f"mode 'cached' is causal: it needs lookahead 0, got {lookahead}")
        self.mode = mode
        self._causal = CausalStream(lifter, chunks) if mode == "cached" else None
        self.lifter = lifter
        self.lookahead = lookahead
        self.hop = hop
        self.history = lifter.history_frames(lookahead)
        self.buffer: deque[np.ndarray] = deque(maxlen=self.history)
        self.t = -1  # index of the newest frame
        self._cache: dict[int, np.ndarray] = {}

    def reset(self) -> None:
        """Forget the stream (a new person / a new camera)."""
        self.buffer.clear()
        self.t = -1
        self._cache.clear()
        if self._causal is not None:
            self._causal.reset()

    def push(self, keypoints: np.ndarray) -> np.ndarray | None:
        """Add one frame ``(17, 3)`` (screen x, y, confidence); pose of frame ``t - lookahead`` or None."""
        kp = clean_keypoints(np.asarray(keypoints)[None])[0]
        if self._causal is not None:
            self.t += 1
            return self._causal.push(kp)
        self.buffer.append(kp)
        self.t += 1
        e = self.t - self.lookahead
        if e < 0:
            return None
        return self._pose(e, newest=self.t)

    @staticmethod
    def push_many(lifters: list[StreamingLifter], keypoints: list[np.ndarray]) -> list[np.ndarray | None]:
        """:meth:`push` of one frame into each of several streams (one per person in view); the same poses.

        Causal streams with cached keys/values on one network go through the network together
        (:func:`~.causal.push_many`); any other stream is pushed on its own.
        """
        from hdt_service.perception.lifter.causal import push_many

        if len(lifters) != len(keypoints):
            raise LifterError(f"{len(lifters)} streams but {len(keypoints)} frames of keypoints")
        cached = [i for i, lf in enumerate(lifters) if lf._causal is not None]
        if len(cached) < 2:
            cached = []
        out: list[np.ndarray | None] = [None] * len(lifters)
        if cached:
            # each frame checked before any stream counts it (a malformed one: a LifterError, nothing counted)
            kps = np.stack([clean_keypoints(np.asarray(keypoints[i])[None])[0] for i in cached])
            poses = push_many([lifters[i]._causal for i in cached], kps)
            for i, pose in zip(cached, poses, strict=True):
                lifters[i].t += 1
                out[i] = pose
        for i in sorted(set(range(len(lifters))) - set(cached)):
            out[i] = lifters[i].push(keypoints[i])
        return out

    def flush(self) -> list[np.ndarray]:
        """Poses of the last ``lookahead`` frames (their future never came: the newest frame is repeated)."""
        out = []
        for e in range(max(0, self.t - self.lookahead + 1), self.t + 1):
            self._cache.clear()
            out.append(self._pose(e, newest=self.t))
        return out

    # -- internals ----------------------------------------------------
    def _window(self, length: int) -> np.ndarray:
        """The last ``length`` frames, the oldest repeated on the left until there are enough."""
        frames = list(self.buffer)[-length:]
        if len(frames) < length:
            frames = [frames[0]] * (length - len(frames)) + frames
        return np.stack(frames)

    @torch.inference_mode()
    def _pose(self, e: int, newest: int) -> np.ndarray:
        if e in self._cache:
            return self._cache.pop(e)
        y = self.lifter.kind_spec.stream_poses(self.lifter, self._window, newest - e, self.hop)
        # Frames e+1 .. are emitted on the next pushes from this same window.
        for i in range(1, len(y)):
            self._cache[e + i] = y[i]
        return y[0]
