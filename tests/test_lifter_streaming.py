"""Streaming inference gives one pose per frame, equal to the network on the matching window."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest
import torch

from hdt_service.perception.lifter.baselines import TCNConfig, TemporalConvNet
from hdt_service.perception.lifter.lifter import Lifter, LifterError, PruneSpec
from hdt_service.perception.lifter.model import DSTConfig, DSTformer
from hdt_service.perception.lifter.streaming import StreamingLifter

F = 9


def dst_lifter(prune: PruneSpec | None = PruneSpec(keep=3)) -> Lifter:
    torch.manual_seed(0)
    cfg = DSTConfig(num_frames=F, dim=16, depth=2, heads=2, dim_rep=16)
    return Lifter("dstformer", DSTformer(cfg), asdict(cfg), prune)


def keypoints(T: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    kp = rng.uniform(-0.5, 0.5, (T, 17, 3)).astype(np.float32)
    kp[..., 2] = 1.0
    return kp


def window(kp: np.ndarray, t: int) -> torch.Tensor:
    """The F frames ending at t, the first frame repeated on the left (the streaming padding)."""
    idx = np.clip(np.arange(t - F + 1, t + 1), 0, None)
    return torch.from_numpy(kp[idx])[None]


def test_causal_stream_pose_equals_the_network_on_the_last_window() -> None:
    lf, kp = dst_lifter(), keypoints(15)
    stream = StreamingLifter(lf, lookahead=0)
    for t in range(15):
        pose = stream.push(kp[t])
        expected = lf.forward(window(kp, t))[0, -1].detach().numpy()
        np.testing.assert_allclose(pose, expected, atol=1e-5)


def test_hop_serves_several_frames_from_one_window() -> None:
    lf, kp = dst_lifter(None), keypoints(14)
    stream = StreamingLifter(lf, lookahead=2, hop=3)
    out = [stream.push(kp[t]) for t in range(14)]
    assert out[:2] == [None, None]
    # Windows end at t = 2, 5, 8, ...: the one ending at t = 5 serves frames 3, 4, 5 (emitted at t = 5, 6, 7).
    w = lf.forward(window(kp, 5))[0].detach().numpy()
    for e in (3, 4, 5):
        np.testing.assert_allclose(out[e + 2], w[F - 1 - (5 - e)], atol=1e-5)


def test_stream_with_flush_returns_one_pose_per_frame() -> None:
    stream = StreamingLifter(dst_lifter(), lookahead=3, hop=2)
    kp = keypoints(11)
    poses = [p for p in (stream.push(k) for k in kp) if p is not None] + stream.flush()
    assert len(poses) == 11
    assert all(p.shape == (17, 3) for p in poses)


def test_hop_longer_than_lookahead_allows_is_rejected() -> None:
    with pytest.raises(LifterError, match="hop"):
        StreamingLifter(dst_lifter(), lookahead=1, hop=3)


def test_tcn_stream_with_half_field_lookahead_equals_batch_inference_inside_the_clip() -> None:
    torch.manual_seed(0)
    cfg = TCNConfig(filter_widths=(3, 3), channels=16)
    lf = Lifter("tcn", TemporalConvNet(cfg), asdict(cfg))
    kp = keypoints(20)
    batch = lf.predict_sequence(kp)
    stream = StreamingLifter(lf, lookahead=4)
    poses = [p for p in (stream.push(k) for k in kp) if p is not None]
    np.testing.assert_allclose(np.stack(poses)[4:], batch[4:16], atol=1e-5)


def test_reset_starts_a_new_stream() -> None:
    lf, kp = dst_lifter(), keypoints(5)
    stream = StreamingLifter(lf)
    first = stream.push(kp[0])
    stream.push(kp[1])
    stream.reset()
    np.testing.assert_allclose(stream.push(kp[0]), first, atol=1e-6)
