"""DADC (eqs 1-11) on small hand-made frame-feature sets."""

from __future__ import annotations

import torch

from hdt_service.perception.lifter.dadc import dadc
from hdt_service.perception.lifter.pruners import DADCPruner

# One fixed cluster shape, reused for every cluster so their densities are equal: a middle
# frame and a hexagon around it (the middle is the only frame with 6 neighbours at 2 cm).
_ANG = torch.arange(6) * torch.pi / 3
OFFSETS = torch.cat([torch.zeros(1, 2), 0.02 * torch.stack([_ANG.cos(), _ANG.sin()], dim=1)])
N = len(OFFSETS)


def clusters(centres: list[tuple[float, float]]) -> torch.Tensor:
    """``(1, N * len(centres), 2)`` frames: one copy of OFFSETS around each centre, cluster after cluster."""
    return torch.cat([OFFSETS + torch.tensor(c) for c in centres])[None]


TRIANGLE = [(0.0, 0.0), (10.0, 0.0), (5.0, 8.66)]


def test_three_clear_clusters_give_one_centre_each() -> None:
    res = dadc(clusters(TRIANGLE), k=5)
    centres = torch.nonzero(res.centres[0]).flatten().tolist()
    assert len(centres) == 3
    assert sorted(c // N for c in centres) == [0, 1, 2]


def test_centres_are_the_dense_middle_of_their_cluster() -> None:
    res = dadc(clusters(TRIANGLE), k=5)
    # The offset at the middle of the shape (index 0) is the densest frame of each cluster.
    assert torch.nonzero(res.centres[0]).flatten().tolist() == [0, N, 2 * N]


def test_every_frame_is_assigned_to_its_own_clusters_centre() -> None:
    res = dadc(clusters(TRIANGLE), k=5)
    assert res.assignment[0].tolist() == [0] * N + [N] * N + [2 * N] * N


def test_constant_sequence_gives_one_centre() -> None:
    res = dadc(torch.ones(1, 27, 8), k=5)
    assert int(res.num_centres[0]) == 1
    assert not res.outliers.any()
    assert torch.isfinite(res.density).all()


def test_far_isolated_frame_is_an_outlier_not_a_centre() -> None:
    x = torch.cat([clusters([(0.0, 0.0), (30.0, 0.0)])[0], torch.tensor([[50.0, 3.0]])])[None]
    res = dadc(x, k=5)
    assert bool(res.outliers[0, 2 * N])
    assert not bool(res.centres[0, 2 * N])
    assert int(res.assignment[0, 2 * N]) == -1
    assert int(res.outliers.sum()) == 1


def test_budget_keeps_centres_and_never_the_outlier() -> None:
    x = torch.cat([clusters([(0.0, 0.0), (30.0, 0.0)])[0], torch.tensor([[50.0, 3.0]])])[None]
    tokens = x[:, :, None, :]  # (B, F, J=1, C)
    for keep in (2, 5, 2 * N):
        idx = DADCPruner(keep=keep).select(tokens).indices[0].tolist()
        assert len(idx) == keep
        assert 2 * N not in idx
        assert {0, N} <= set(idx)


def test_adaptive_selection_keeps_each_clips_own_centres_with_padding() -> None:
    three = clusters(TRIANGLE)[0]
    one = torch.ones_like(three)
    tokens = torch.stack([three, one])[:, :, None, :]
    sel = DADCPruner(keep=None, keep_ratio=None).select(tokens)
    assert sel.valid.sum(dim=1).tolist() == [3, 1]
    assert sel.indices[0].tolist() == [0, N, 2 * N]


def test_batched_result_equals_per_clip_result() -> None:
    gen = torch.Generator().manual_seed(3)
    x = torch.randn(3, 40, 6, generator=gen)
    batched = dadc(x, k=4)
    for b in range(3):
        single = dadc(x[b : b + 1], k=4)
        assert torch.equal(batched.centres[b], single.centres[0])
        assert torch.equal(batched.assignment[b], single.assignment[0])


def test_dadc_is_deterministic() -> None:
    x = torch.randn(2, 81, 16, generator=torch.Generator().manual_seed(0))
    a, b = dadc(x), dadc(x)
    assert torch.equal(a.centres, b.centres) and torch.equal(a.gamma, b.gamma)
