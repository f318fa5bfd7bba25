"""The frame pruners behind the common interface (hand-made token sets)."""

from __future__ import annotations

import pytest
import torch

from hdt_service.perception.lifter.pruners import (
    PRUNERS,
    AttentionPruner,
    KMeansPruner,
    MotionPruner,
    UniformPruner,
    make_pruner,
)


def random_tokens(B: int = 2, F: int = 27, J: int = 3, C: int = 8) -> torch.Tensor:
    return torch.randn(B, F, J, C, generator=torch.Generator().manual_seed(1))


@pytest.mark.parametrize("name", sorted(PRUNERS))
def test_every_pruner_keeps_budget_many_distinct_frames_in_time_order(name: str) -> None:
    tok = random_tokens()
    att = torch.rand(2, 27, generator=torch.Generator().manual_seed(2))
    sel = make_pruner(name, keep=7).select(tok, att)
    assert sel.indices.shape == (2, 7)
    for row in sel.indices:
        assert row.tolist() == sorted(set(row.tolist()))
        assert int(row.min()) >= 0 and int(row.max()) < 27
    assert bool(sel.valid.all())


@pytest.mark.parametrize("name", sorted(PRUNERS))
def test_keep_ratio_gives_the_same_budget_for_every_pruner(name: str) -> None:
    sel = make_pruner(name, keep=None, keep_ratio=0.25).select(random_tokens(F=81), torch.rand(2, 81))
    assert sel.indices.shape == (2, 20)


def test_uniform_pruner_keeps_evenly_spaced_frames() -> None:
    sel = UniformPruner(keep=5).select(random_tokens(F=9))
    assert sel.indices[0].tolist() == [0, 2, 4, 6, 8]


def test_motion_pruner_keeps_the_frames_where_tokens_jump() -> None:
    tok = torch.zeros(1, 20, 2, 4)
    tok[:, 5:] += 1.0
    tok[:, 12:] += 3.0
    assert MotionPruner(keep=2).select(tok).indices[0].tolist() == [5, 12]


def test_attention_pruner_keeps_the_most_attended_frames() -> None:
    att = torch.zeros(1, 10)
    att[0, [7, 2]] = torch.tensor([0.5, 0.3])
    assert AttentionPruner(keep=2).select(random_tokens(1, 10), att).indices[0].tolist() == [2, 7]


def test_attention_pruner_without_scores_is_an_error() -> None:
    with pytest.raises(ValueError, match="attention scores"):
        AttentionPruner(keep=2).select(random_tokens())


def test_kmeans_pruner_keeps_one_frame_per_clear_cluster() -> None:
    tok = torch.zeros(1, 30, 1, 2)
    tok[0, 10:20, 0, 0] = 10.0
    tok[0, 20:, 0, 1] = 10.0
    tok += 0.01 * torch.randn(tok.shape, generator=torch.Generator().manual_seed(0))
    idx = KMeansPruner(keep=3).select(tok).indices[0].tolist()
    assert sorted(i // 10 for i in idx) == [0, 1, 2]


def test_unknown_pruner_name_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"known: .*dadc"):
        make_pruner("random")


def test_budget_without_keep_or_ratio_is_an_error_except_for_dadc() -> None:
    with pytest.raises(ValueError, match="needs a budget"):
        UniformPruner(keep=None, keep_ratio=None).select(random_tokens())
