"""Causal DSTformer and its cached stream: the network's poses (to its cache's rounding), causal, and chosen
only for weights trained for it."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest
import torch

from hdt_service.perception.lifter.causal import CausalStream, causal_schedule, predict_causal
from hdt_service.perception.lifter.config import TrainConfig
from hdt_service.perception.lifter.lifter import Lifter, LifterError, PruneSpec
from hdt_service.perception.lifter.model import DSTConfig, DSTformer
from hdt_service.perception.lifter.streaming import StreamingLifter

F = 9
# The stream against the network, or against itself on another path: float32 rounding plus the int16 key/value
# cache's (stream_kernel): 1.1e-5 m at most on these tiny networks here, 6.2e-5 on the shipped weights. A wrong
# slot, clip or frame moves a pose by more than 1e-3 (the tests below that check what does change).
STREAM_ATOL = 5e-5


def lifter(trained_causal: bool = True, prune: PruneSpec | None = None, dim: int = 16, heads: int = 2) -> Lifter:
    torch.manual_seed(0)
    cfg = DSTConfig(num_frames=F, dim=dim, depth=2, heads=heads, dim_rep=16)
    net = DSTformer(cfg)
    # Larger weights than the initialisation, so every layer visibly mixes frames.
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0, 0.3)
    meta = {"train_config": {"p_causal": 0.25 if trained_causal else 0.0}}
    return Lifter("dstformer", net, asdict(cfg), prune, "tiny", meta)


def keypoints(T: int, seed: int = 0) -> np.ndarray:
    kp = np.random.default_rng(seed).uniform(-0.5, 0.5, (T, 17, 3)).astype(np.float32)
    kp[..., 2] = 1.0
    return kp


def test_causal_network_output_does_not_depend_on_later_frames() -> None:
    net = lifter().net
    x = torch.from_numpy(keypoints(F))[None]
    y = x.clone()
    y[:, 5:] = torch.from_numpy(keypoints(F, seed=1))[None, 5:]
    with torch.no_grad():
        a, b = net(x, causal=True), net(y, causal=True)
        full_a, full_b = net(x), net(y)
    torch.testing.assert_close(a[:, :5], b[:, :5])
    assert (a[:, 5:] - b[:, 5:]).abs().max() > 1e-3
    # Without the mask the early frames do see the later ones.
    assert (full_a[:, :5] - full_b[:, :5]).abs().max() > 1e-3


def test_a_shorter_causal_clip_is_the_first_slots_of_a_full_one() -> None:
    net = lifter().net
    x = torch.from_numpy(keypoints(F))[None]
    with torch.no_grad():
        full = net(x, causal=True)
        for T in (1, 4, F - 1):
            torch.testing.assert_close(net(x[:, :T], causal=True), full[:, :T], atol=1e-6, rtol=1e-6)
        with pytest.raises(ValueError, match="causal"):
            net(x[:, :4])  # bidirectional attention needs the whole clip
        with pytest.raises(ValueError, match="expected"):
            net(torch.zeros(1, F + 1, 17, 3), causal=True)


def test_causal_mode_refuses_pruning() -> None:
    lf = lifter(prune=PruneSpec(keep=3))
    with pytest.raises(ValueError, match="causal"):
        lf.net(torch.zeros(1, F, 17, 3), pruner=lf.pruner, causal=True)


@pytest.mark.parametrize("chunks", [1, 2, 3])
def test_cached_stream_equals_the_causal_network_on_its_clip(chunks: int) -> None:
    lf, kp = lifter(), keypoints(4 * F + 3)
    stream = CausalStream(lf, chunks)
    with torch.no_grad():
        for t in range(len(kp)):
            pose = stream.push(kp[t])
            _, p = causal_schedule(t, F, chunks)
            clip = np.minimum(np.arange(t - p, t - p + F), len(kp) - 1)  # slots after t do not matter
            expected = lf.net(torch.from_numpy(kp[clip])[None], causal=True)[0, p].numpy()
            np.testing.assert_allclose(pose, expected, atol=STREAM_ATOL, err_msg=f"frame {t}")


def test_the_stream_handles_a_head_width_that_is_not_a_multiple_of_four() -> None:
    """The kernel's attention passes four channels at a time; heads of 6 channels take its remainder path."""
    lf, kp = lifter(dim=18, heads=3), keypoints(2 * F + 1)
    stream = CausalStream(lf)
    with torch.no_grad():
        for t in range(len(kp)):
            pose = stream.push(kp[t])
            _, p = causal_schedule(t, F, 1)
            clip = np.minimum(np.arange(t - p, t - p + F), len(kp) - 1)
            expected = lf.net(torch.from_numpy(kp[clip])[None], causal=True)[0, p].numpy()
            np.testing.assert_allclose(pose, expected, atol=STREAM_ATOL, err_msg=f"frame {t}")


@pytest.mark.parametrize("chunks", [1, 2, 3])
def test_offline_causal_prediction_equals_the_stream(chunks: int) -> None:
    lf, kp = lifter(), keypoints(5 * F + 2)
    stream = CausalStream(lf, chunks)
    streamed = np.stack([stream.push(k) for k in kp])
    np.testing.assert_allclose(predict_causal(lf, kp, chunks, batch=2), streamed, atol=STREAM_ATOL)


@pytest.mark.parametrize("chunks", [1, 2, 3, 4])
def test_schedule_guarantees_past_context_after_the_first_clip(chunks: int) -> None:
    for t in range(F, 10 * F):
        _, p = causal_schedule(t, F, chunks)
        assert F - F // chunks <= p + 1 <= F
    # Before that, the first clip sees every frame so far.
    assert [causal_schedule(t, F, chunks)[1] for t in range(F)] == list(range(F))


def test_stream_handles_missing_joints_and_reset() -> None:
    lf, kp = lifter(), keypoints(12)
    kp[3, 4] = np.nan
    stream = CausalStream(lf, 2)
    first = [stream.push(k) for k in kp]
    assert all(np.isfinite(p).all() for p in first)
    stream.reset()
    np.testing.assert_allclose(stream.push(kp[0]), first[0], atol=1e-6)


def test_streaming_lifter_picks_the_cached_path_only_for_causally_trained_weights() -> None:
    assert StreamingLifter(lifter(True), lookahead=0).mode == "cached"
    assert StreamingLifter(lifter(False), lookahead=0).mode == "window"
    assert StreamingLifter(lifter(True), lookahead=2, hop=3).mode == "window"
    with pytest.raises(LifterError, match="lookahead 0"):
        StreamingLifter(lifter(True), lookahead=2, mode="cached")
    lf, kp = lifter(), keypoints(2 * F)
    stream = StreamingLifter(lf, lookahead=0)
    np.testing.assert_allclose(np.stack([stream.push(k) for k in kp]), predict_causal(lf, kp), atol=STREAM_ATOL)


def test_cached_stream_needs_a_dstformer() -> None:
    from hdt_service.perception.lifter.baselines import FrameMLP, MLPConfig

    cfg = MLPConfig(hidden=8)
    with pytest.raises(LifterError, match="dstformer"):
        CausalStream(Lifter("mlp", FrameMLP(cfg), asdict(cfg)))
    with pytest.raises(LifterError, match="chunks"):
        CausalStream(lifter(), chunks=F + 1)


def test_causal_training_is_only_for_a_dstformer() -> None:
    with pytest.raises(ValueError, match="p_causal"):
        TrainConfig.model_validate({"kind": "tcn", "p_causal": 0.2, "data": []})


def test_several_streams_pushed_together_give_each_streams_own_poses() -> None:
    """Three people in view: one pass of the layers for all gives what each stream gives alone, across
    clip restarts, a person who joins late, one who leaves, and missing joints."""
    from hdt_service.perception.lifter.causal import push_many

    lf = lifter()
    T = 3 * F + 4
    kp = np.stack([keypoints(T, seed=s) for s in range(3)], axis=1)  # (T, 3, 17, 3)
    kp[5, 1, 3:6] = 0.0  # joints the detector missed
    alone = [CausalStream(lf) for _ in range(3)]
    together = [CausalStream(lf) for _ in range(3)]
    for t in range(T):
        present = [n for n in range(3) if not (n == 2 and t < 5) and not (n == 0 and t > 2 * F)]
        want = np.stack([alone[n].push(kp[t, n]) for n in present])
        got = push_many([together[n] for n in present], kp[t, present])
        # the products of one and of several streams (BLAS) round differently: a key or value next to a step of
        # the int16 cache can land one step apart (1.1e-6 m seen here)
        np.testing.assert_allclose(got, want, atol=STREAM_ATOL, err_msg=f"frame {t}")
    # streaming lifters: the cached ones go together, a window one (another network) on its own
    window = lifter(trained_causal=False)
    mixed = [StreamingLifter(lf), StreamingLifter(lf), StreamingLifter(window)]
    solo = [StreamingLifter(lf), StreamingLifter(lf), StreamingLifter(window)]
    assert [m.mode for m in mixed] == ["cached", "cached", "window"]
    for t in range(F + 2):
        got = StreamingLifter.push_many(mixed, list(kp[t]))
        want = [s.push(kp[t, n]) for n, s in enumerate(solo)]
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, atol=STREAM_ATOL)
    with pytest.raises(LifterError, match="2 streams but 3"):
        push_many(together[:2], kp[0])
    # a malformed frame is refused before any stream counts it: the next frame is still frame t
    counts = [m.t for m in mixed]
    with pytest.raises(LifterError, match="keypoints must be"):
        StreamingLifter.push_many(mixed, [kp[0, 0], kp[0, 1, :, :1], kp[0, 2]])
    assert [m.t for m in mixed] == counts


def test_streams_of_other_networks_and_several_clips_pushed_together_match_each_alone() -> None:
    """One call, three kinds of stream: two of one network (one clip each), one of that network with three
    staggered clips, one of another network: each gets what it gets alone, through restarts."""
    from hdt_service.perception.lifter.causal import push_many

    lf = lifter()
    torch.manual_seed(1)
    other = Lifter("dstformer", DSTformer(lf.net.cfg), asdict(lf.net.cfg), None, "other",
                   {"train_config": {"p_causal": 0.5}})

    def make() -> list[CausalStream]:
        return [CausalStream(lf), CausalStream(lf), CausalStream(lf, 3), CausalStream(other)]

    alone, together = make(), make()
    T = 3 * F + 2
    kp = np.stack([keypoints(T, seed=s) for s in range(4)], axis=1)
    for t in range(T):
        want = np.stack([st.push(kp[t, n]) for n, st in enumerate(alone)])
        np.testing.assert_allclose(push_many(together, kp[t]), want, atol=STREAM_ATOL, err_msg=f"frame {t}")
    assert np.abs(want[3] - want[0]).max() > 1e-3  # the other network is another function


def test_the_kernels_exp_erf_tanh_and_softmax_match_torch_to_float32_rounding() -> None:
    """The stream kernel's own GELU, tanh and softmax (vectorised exp and erf) against torch's, over their range.

    The GELU against torch's in float64: torch's float32 GELU is itself up to 1.0e-6 off it on some CPUs
    (an AMD EPYC with AVX-512, 2026-12-25: at x = 3.49), the kernel's 3.7e-7 there.
    """
    from hdt_service.perception.lifter.stream_kernel import _gelu, _softmax, _tanh

    x = np.linspace(-30, 30, 60003, dtype=np.float32).reshape(3, -1)
    want = torch.nn.functional.gelu(torch.from_numpy(x.astype(np.float64))).numpy()
    got = x.copy()
    _gelu(got)
    np.testing.assert_allclose(got, want, atol=1e-6, rtol=1e-6)
    got = x.copy()
    _tanh(got)
    np.testing.assert_allclose(got, np.tanh(x.astype(np.float64)), atol=2e-7, rtol=0)
    assert (np.sign(got) * np.sign(x) >= 0).all() and np.abs(got).max() <= 1.0
    rng = np.random.default_rng(0)
    for scale in (0.01, 1.0, 30.0):
        v = rng.normal(0, scale, 81).astype(np.float32)
        want = torch.softmax(torch.from_numpy(v), 0).numpy()
        got = v.copy()
        _softmax(got, np.empty(81, dtype=np.int32))
        np.testing.assert_allclose(got, want, atol=1e-7, rtol=1e-5)
        assert abs(float(got.sum()) - 1.0) < 1e-5


def test_the_caches_int16_rounding_is_half_a_step_of_each_frames_largest_value() -> None:
    from hdt_service.perception.lifter.stream_kernel import _quantise

    rng = np.random.default_rng(0)
    for scale in (1e-6, 1.0, 300.0):
        v = rng.normal(0, scale, 64).astype(np.float32)
        out = np.zeros((64, 3), dtype=np.int16)  # a column of the cache: a strided view
        s = _quantise(v, out[:, 1])
        assert np.abs(out[:, 1]).max() == 32767 and not out[:, [0, 2]].any()
        assert np.abs(out[:, 1] * np.float64(s) - v).max() <= 0.5001 * s
    out[:] = 7
    assert _quantise(np.zeros(64, dtype=np.float32), out[:, 0]) == 1.0 and not out[:, 0].any()


@pytest.mark.parametrize("shape", [(17, 64, 192), (17, 256, 3), (1, 8, 5), (5, 7, 3), (4, 4, 4), (23, 64, 7),
                                   (51, 64, 192)])
def test_the_kernels_matrix_product_is_x_times_w_transposed_plus_b(shape: tuple[int, int, int]) -> None:
    """Blocked by hand below 25 rows (every remainder of rows and columns), BLAS above."""
    from hdt_service.perception.lifter.stream_kernel import _linear

    M, K, N = shape
    rng = np.random.default_rng(M * K * N)
    x, w, b = (rng.normal(size=s).astype(np.float32) for s in ((M, K), (N, K), (N,)))
    np.testing.assert_allclose(_linear(x, w, b), x.astype(np.float64) @ w.T.astype(np.float64) + b, atol=2e-5)


def test_streams_of_one_network_share_its_packed_weights_until_they_change() -> None:
    """A person coming into view makes a stream; it must not repack the network, nor stream stale weights."""
    lf, kp = lifter(), keypoints(3)
    a, b = CausalStream(lf), CausalStream(lf)
    assert a.weights is b.weights
    before = a.push(kp[0])
    with torch.no_grad():
        lf.net.head.bias.add_(0.5)  # an in-place write, as an optimiser step or load_state_dict makes
    c = CausalStream(lf)
    assert c.weights is not a.weights
    np.testing.assert_allclose(c.push(kp[0]), before, atol=STREAM_ATOL)  # root-relative: a bias on x, y, z cancels
    with torch.no_grad():
        lf.net.pre_logits[0].weight.mul_(2.0)
    d = CausalStream(lf)
    assert np.abs(d.push(kp[0]) - before).max() > 1e-3  # the new weights, not the old ones
    b.push(kp[0])
    old = a.push(kp[1])
    np.testing.assert_allclose(b.push(kp[1]), old, atol=1e-6)  # the streams made before keep their weights
    assert np.abs(d.push(kp[1]) - old).max() > 1e-3
