"""Paired block bootstrap of an MPJPE difference (``hdt_service.metrics.stats``)."""

from __future__ import annotations

import numpy as np
import pytest

from hdt_service.metrics.pose import aggregate_by_action
from hdt_service.metrics.stats import paired_block_bootstrap


def clips(seed: int = 0) -> tuple[list[np.ndarray], list[str]]:
    rng = np.random.default_rng(seed)
    lengths, actions = [50, 81, 30, 200], ["Walk 1", "Walk 2", "Sit", "Jump"]
    return [rng.uniform(0.02, 0.1, n) for n in lengths], actions


def test_identical_errors_differ_by_exactly_zero() -> None:
    a, act = clips()
    r = paired_block_bootstrap(a, a, act, reps=200)
    assert r.diff == 0 and r.low == 0 and r.high == 0


def test_a_constant_offset_is_the_difference_and_the_whole_interval() -> None:
    a, act = clips()
    r = paired_block_bootstrap(a, [x + 0.005 for x in a], act, reps=200)
    assert r.diff == pytest.approx(-0.005) and r.low == pytest.approx(-0.005) and r.high == pytest.approx(-0.005)


def test_the_difference_follows_the_action_aggregation() -> None:
    a, act = clips(1)
    b, _ = clips(2)
    _, ma = aggregate_by_action(zip(act, a, strict=True))
    _, mb = aggregate_by_action(zip(act, b, strict=True))
    r = paired_block_bootstrap(a, b, act, block=9, reps=500)
    assert r.diff == pytest.approx(ma - mb)
    assert r.low < r.diff < r.high


def test_interval_width_matches_independent_noise() -> None:
    # One action, independent frames, block 1: the difference of two means of N frames with std s
    # has std s * sqrt(2 / N), so the 95 % interval is about +-1.96 of that.
    rng = np.random.default_rng(3)
    n, s = 4000, 0.01
    r = paired_block_bootstrap([rng.normal(0.05, s, n)], [rng.normal(0.05, s, n)], ["Walk"], block=1, reps=2000)
    half = (r.high - r.low) / 2
    assert half == pytest.approx(1.96 * s * np.sqrt(2 / n), rel=0.15)


def test_bad_input_is_refused() -> None:
    a, act = clips()
    with pytest.raises(ValueError, match="one a, b and action"):
        paired_block_bootstrap(a, a[:-1], act)
    with pytest.raises(ValueError, match="frames in a"):
        paired_block_bootstrap(a, [x[:-1] for x in a], act)
    with pytest.raises(ValueError, match="non-finite"):
        paired_block_bootstrap(a, [np.full_like(x, np.nan) for x in a], act)
    with pytest.raises(ValueError):
        paired_block_bootstrap([], [], [])
