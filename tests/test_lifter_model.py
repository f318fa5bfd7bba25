"""DSTformer with pruning, the baselines, and FLOP counting."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from hdt_service.metrics.flops import count_flops
from hdt_service.perception.lifter.baselines import FrameMLP, MLPConfig, TCNConfig, TemporalConvNet
from hdt_service.perception.lifter.model import DSTConfig, DSTformer
from hdt_service.perception.lifter.pruners import PRUNERS, DADCPruner, make_pruner

CFG = DSTConfig(num_frames=27, dim=16, depth=3, heads=2, mlp_ratio=2.0, dim_rep=32)


@pytest.fixture(scope="module")
def net() -> DSTformer:
    torch.manual_seed(0)
    return DSTformer(CFG).eval()


def clip(B: int = 2, seed: int = 0) -> torch.Tensor:
    return torch.randn(B, 27, 17, 3, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("name", sorted(PRUNERS))
@pytest.mark.parametrize("n", [1, 2, 3])
def test_pruned_network_restores_all_frames(net: DSTformer, name: str, n: int) -> None:
    y = net(clip(), pruner=make_pruner(name, keep=7), prune_after=n)
    assert y.shape == (2, 27, 17, 3)
    assert torch.isfinite(y).all()


def test_unpruned_network_does_not_use_the_recovery_layer(net: DSTformer) -> None:
    x = clip()
    before = net(x)
    with torch.no_grad():
        for p in net.recovery.parameters():
            p.add_(1.0)
    after = net(x)
    with torch.no_grad():
        for p in net.recovery.parameters():
            p.sub_(1.0)
    assert torch.equal(before, after)


def test_out_frames_match_the_full_output(net: DSTformer) -> None:
    x = clip()
    frames = torch.tensor([3, 26])
    for pruner in (None, DADCPruner(keep=7)):
        full = net(x, pruner=pruner)
        part = net(x, pruner=pruner, out_frames=frames)
        assert torch.allclose(full[:, frames], part, atol=1e-6)


def test_adaptive_dadc_padding_does_not_change_a_clips_result(net: DSTformer) -> None:
    a, b = clip(1, seed=1), clip(1, seed=2)
    b[:] = b[:, :1]  # a constant clip: one DADC centre, so a is padded against it or vice versa
    adaptive = DADCPruner(keep=None, keep_ratio=None)
    alone = net(a, pruner=adaptive)
    together = net(torch.cat([a, b]), pruner=adaptive)
    assert torch.allclose(alone[0], together[0], atol=1e-5)


def test_wrong_clip_length_is_a_clear_error(net: DSTformer) -> None:
    with pytest.raises(ValueError, match="expected"):
        net(torch.zeros(1, 26, 17, 3))


def test_attention_flops_are_counted_on_cpu(net: DSTformer) -> None:
    rep = count_flops(lambda: net(clip(1)), net)
    assert rep.attention > 0
    assert rep.total > rep.linear > 0


def test_pruned_network_executes_fewer_flops_than_the_full_one(net: DSTformer) -> None:
    full = count_flops(lambda: net(clip(1)), net)
    pruned = count_flops(lambda: net(clip(1), pruner=DADCPruner(keep=7), prune_after=1), net)
    assert pruned.total < full.total
    assert pruned.linear < full.linear
    assert pruned.attention < full.attention


def test_linear_flop_count_is_two_per_multiply_add() -> None:
    lin = nn.Linear(4, 8)
    rep = count_flops(lambda: lin(torch.zeros(10, 4)), lin)
    assert rep.linear == 2 * 4 * 8 * 10 == rep.total


def test_tcn_outputs_one_frame_per_receptive_field() -> None:
    tcn = TemporalConvNet(TCNConfig(filter_widths=(3, 3), channels=16)).eval()
    y = tcn(torch.randn(2, 9 + 4, 17, 3))
    assert y.shape == (2, 5, 17, 3)
    assert torch.equal(y[:, :, 0], torch.zeros(2, 5, 3))


def test_mlp_lifts_every_frame_on_its_own() -> None:
    mlp = FrameMLP(MLPConfig(hidden=32)).eval()
    x = torch.randn(1, 6, 17, 3)
    y = mlp(x)
    x2 = x.clone()
    x2[:, 0] += 1.0
    assert torch.allclose(mlp(x2)[:, 1:], y[:, 1:])


def test_output_is_root_relative() -> None:
    """Joint 0 (pelvis) is at the origin whatever the weights: placement and the published skeleton rely on it."""
    torch.manual_seed(0)
    net = DSTformer(CFG)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0, 0.3)
        y = net(torch.rand(2, CFG.num_frames, 17, 3))
    assert torch.equal(y[..., 0, :], torch.zeros_like(y[..., 0, :]))
    assert y[..., 1:, :].abs().max() > 1e-3
