"""Baseline lifters a user would pick instead of AC-HPE.

* :class:`TemporalConvNet` - VideoPose3D's dilated temporal convolutions
  (Pavllo et al. 2019): filter widths ``(3, 3, 3, 3)`` give a receptive field of
  81 frames; ``(B, T + R - 1, 17, 3)`` in, ``(B, T, 17, 3)`` out (one pose per
  full receptive field).
* :class:`FrameMLP` - Martinez et al. 2017: a single-frame residual MLP,
  ``(B, T, 17, 3)`` in, ``(B, T, 17, 3)`` out, every frame on its own.

Both output root-relative camera-frame metres (the root joint is zeroed).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn


@dataclass(frozen=True)
class TCNConfig:
    """VideoPose3D sizes: ``filter_widths`` (product = receptive field), ``channels``, ``dropout``."""

    filter_widths: tuple[int, ...] = field(default=(3, 3, 3, 3))
    channels: int = 256
    dropout: float = 0.25
    num_joints: int = 17
    in_channels: int = 3

    @property
    def receptive_field(self) -> int:
        r = 1
        for w in self.filter_widths:
            r *= w
        return r


class TemporalConvNet(nn.Module):
    """VideoPose3D's TemporalModel (the non-strided variant used for sequences)."""

    def __init__(self, cfg: TCNConfig) -> None:
        super().__init__()
        self.cfg = cfg
        J, C = cfg.num_joints, cfg.channels
        w0 = cfg.filter_widths[0]
        self.expand = nn.Sequential(
            nn.Conv1d(J * cfg.in_channels, C, w0, bias=False), nn.BatchNorm1d(C), nn.ReLU(), nn.Dropout(cfg.dropout)
        )
        layers = []
        dilation = w0
        self.pads: list[int] = []
        for w in cfg.filter_widths[1:]:
            self.pads.append((w - 1) * dilation // 2)
            layers.append(
                nn.ModuleList(
                    [
                        nn.Sequential(
                            nn.Conv1d(C, C, w, dilation=dilation, bias=False),
                            nn.BatchNorm1d(C),
                            nn.ReLU(),
                            nn.Dropout(cfg.dropout),
                        ),
                        nn.Sequential(nn.Conv1d(C, C, 1, bias=False), nn.BatchNorm1d(C), nn.ReLU(),
                                      nn.Dropout(cfg.dropout)),
                    ]
                )
            )
            dilation *= w
        self.layers = nn.ModuleList(layers)
        self.shrink = nn.Conv1d(C, J * 3, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, T + R - 1, J, 3)`` -> ``(B, T, J, 3)`` root-relative metres."""
        B, T, J, Cin = x.shape
        R = self.cfg.receptive_field
        if T < R:
            raise ValueError(f"TCN needs at least its receptive field of {R} frames, got {T}")
        h = self.expand(x.reshape(B, T, J * Cin).transpose(1, 2))
        for pad, (conv, pointwise) in zip(self.pads, self.layers, strict=True):
            # Residual: the centre of the input, as in VideoPose3D.
            res = h[:, :, pad : h.shape[2] - pad]
            h = res + pointwise(conv(h))
        out = self.shrink(h).transpose(1, 2).reshape(B, T - R + 1, J, 3)
        return out - out[:, :, :1]


@dataclass(frozen=True)
class MLPConfig:
    """Martinez et al. sizes: ``hidden`` width, ``blocks`` residual blocks of two layers, ``dropout``."""

    hidden: int = 512
    blocks: int = 2
    dropout: float = 0.25
    num_joints: int = 17
    in_channels: int = 3


class _Residual(nn.Module):
    def __init__(self, hidden: int, dropout: float) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(hidden, hidden), nn.BatchNorm1d(hidden), nn.ReLU(), nn.Dropout(dropout),
            nn.Linear(hidden, hidden), nn.BatchNorm1d(hidden), nn.ReLU(), nn.Dropout(dropout),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


class FrameMLP(nn.Module):
    """Martinez et al.'s simple baseline: 2D pose of one frame -> 3D pose of that frame."""

    def __init__(self, cfg: MLPConfig) -> None:
        super().__init__()
        self.cfg = cfg
        J = cfg.num_joints
        self.inp = nn.Sequential(nn.Linear(J * cfg.in_channels, cfg.hidden), nn.BatchNorm1d(cfg.hidden), nn.ReLU(),
                                 nn.Dropout(cfg.dropout))
        self.blocks = nn.Sequential(*[_Residual(cfg.hidden, cfg.dropout) for _ in range(cfg.blocks)])
        self.out = nn.Linear(cfg.hidden, J * 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, T, J, 3)`` -> ``(B, T, J, 3)`` root-relative metres, frames independent."""
        B, T, J, C = x.shape
        y = self.out(self.blocks(self.inp(x.reshape(B * T, J * C)))).reshape(B, T, J, 3)
        return y - y[:, :, :1]
