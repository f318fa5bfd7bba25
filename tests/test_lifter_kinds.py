"""Lifter kinds: one class per kind, and nothing else needs to know a kind's name."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch
from torch import nn

from hdt_service.perception.lifter import kinds
from hdt_service.perception.lifter.kinds import KINDS, KindError, MLPKind, kind_of, kinds_with
from hdt_service.perception.lifter.lifter import Lifter, LifterError, build_network
from hdt_service.perception.lifter.streaming import StreamingLifter


def test_the_three_kinds_are_registered_under_their_serialised_names() -> None:
    assert list(KINDS) == ["dstformer", "tcn", "mlp"]
    assert all(kind_of(name).name == name for name in KINDS)


def test_capabilities_name_the_kinds_that_have_them() -> None:
    assert kinds_with("can_prune") == "dstformer"
    assert kinds_with("supports_window_hop") == "dstformer"
    assert kinds_with("supports_cached_stream") == "dstformer"


def test_an_unknown_kind_is_a_kind_error_listing_the_known_ones() -> None:
    with pytest.raises(KindError, match=r"known: .*tcn"):
        kind_of("gru")
    with pytest.raises(LifterError, match="unknown lifter kind 'gru'"):
        build_network("gru", {})


def test_history_frames_is_the_clip_for_a_dstformer_and_a_centred_window_otherwise() -> None:
    assert kind_of("dstformer").history_frames(27, 4) == 27
    assert kind_of("tcn").history_frames(27, 4) == 13 + 4 + 1
    assert kind_of("mlp").history_frames(1, 0) == 1


class _MeanNet(nn.Module):
    """Every output pose is the mean input x, y (and zero z), root-relative: a stand-in network."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.zeros_like(x)
        y[..., :2] = x[..., :2].mean(dim=1, keepdim=True)
        return y - y[..., :1, :]


class _MeanKind(MLPKind):
    name = "mean"
    clip_output = "one pose per input frame"

    def build(self, model_cfg: dict[str, Any]) -> nn.Module:
        return _MeanNet()


def test_a_new_kind_is_one_registered_class(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(kinds, "KINDS", {**KINDS})
    kinds.register_kind(_MeanKind)
    lf = Lifter("mean", build_network("mean", {}), {})
    kp = np.random.default_rng(0).uniform(-1, 1, (5, 17, 3)).astype(np.float32)
    assert lf.predict_sequence(kp).shape == (5, 17, 3)
    stream = StreamingLifter(lf, lookahead=0)
    assert stream.mode == "window" and stream.history == 1
    assert stream.push(kp[0]).shape == (17, 3)
