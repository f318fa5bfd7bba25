"""The training loss terms."""

from __future__ import annotations

import torch

from hdt_service.perception.lifter.train import scaled_mpjpe


def pose() -> torch.Tensor:
    return torch.randn(4, 5, 17, 3, generator=torch.Generator().manual_seed(0))


def test_scaled_mpjpe_forgives_a_uniform_scale_error() -> None:
    y = pose()
    y = y - y[..., :1, :]
    assert float(scaled_mpjpe(1.5 * y, y).max()) < 1e-5


def test_scaled_mpjpe_gradient_stays_bounded_for_a_near_zero_prediction() -> None:
    y = pose()
    p = (1e-6 * pose()).requires_grad_(True)
    scaled_mpjpe(p, y).mean().backward()
    # The unclamped N-MPJPE gradient grows like 1 / |p| (here ~1e6); clamped it stays O(1).
    assert float(p.grad.abs().max()) < 1.0
