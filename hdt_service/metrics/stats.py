"""How sure is a difference in MPJPE? A paired block bootstrap over frames.

Two lifters evaluated on the same frames give per-frame errors ``a`` and ``b``.
The reported number is the Human3.6M aggregation (mean over each action's
frames, then the mean over actions, :func:`~hdt_service.metrics.pose.aggregate_by_action`)
of ``a`` minus that of ``b``. Neighbouring frames are strongly correlated, so
frames are resampled in blocks of consecutive frames (a moving-block bootstrap
with non-overlapping blocks), within each action, the same blocks for both
lifters. The interval says how much the difference moves under resampling of
these frames; it says nothing about subjects that are not in the set.

Written here because the resampling has to follow this aggregation and the
pairing; scipy.stats.bootstrap knows neither (and is not a dependency).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hdt_service.metrics.pose import action_group


@dataclass(frozen=True)
class PairedDifference:
    """``mean(a) - mean(b)`` with a percentile interval (units of the inputs).

    Attributes:
        diff: the difference on all frames.
        low, high: the ``level`` percentile interval of the bootstrap differences.
        level: e.g. 0.95.
        blocks: number of blocks resampled (over all actions).
    """

    diff: float
    low: float
    high: float
    level: float
    blocks: int

    def describe(self, unit: str = "mm", scale: float = 1.0) -> str:
        """``"+0.40 mm (95% interval -0.21 to +1.02)"``."""
        return (f"{self.diff * scale:+.2f} {unit} ({self.level:.0%} interval {self.low * scale:+.2f} to "
                f"{self.high * scale:+.2f})")


def paired_block_bootstrap(
    a: Sequence[np.ndarray],
    b: Sequence[np.ndarray],
    actions: Sequence[str],
    block: int = 27,
    reps: int = 2000,
    level: float = 0.95,
    seed: int = 0,
) -> PairedDifference:
    """Difference of the action-averaged mean errors of ``a`` and ``b``, with a bootstrap interval.

    Args:
        a, b: per-frame errors, one ``(T_i,)`` array per clip, the same frames in both.
        actions: the action of each clip (grouped with ``action_group``).
        block: frames per block; a clip's last, shorter block is kept as one block.
        reps: bootstrap resamples.
        level: coverage of the interval.
        seed: of the resampling.

    Raises:
        ValueError: lengths that do not pair up, an empty set, or non-finite errors.
    """
    if not (len(a) == len(b) == len(actions)) or not a:
        raise ValueError(f"need one a, b and action per clip; got {len(a)}, {len(b)}, {len(actions)}")
    if block < 1 or reps < 1 or not 0 < level < 1:
        raise ValueError(f"bad block {block}, reps {reps} or level {level}")
    sums: dict[str, list[tuple[float, float, int]]] = {}
    for ea, eb, act in zip(a, b, actions, strict=True):
        ea, eb = np.asarray(ea, np.float64).ravel(), np.asarray(eb, np.float64).ravel()
        if ea.shape != eb.shape:
            raise ValueError(f"clip of action {act!r}: {ea.size} frames in a, {eb.size} in b")
        if not (np.isfinite(ea).all() and np.isfinite(eb).all()):
            raise ValueError(f"clip of action {act!r}: non-finite errors")
        for s in range(0, ea.size, block):
            sums.setdefault(action_group(act), []).append((ea[s:s + block].sum(), eb[s:s + block].sum(),
                                                           ea[s:s + block].size))
    rng = np.random.default_rng(seed)
    point = 0.0
    boot = np.zeros(reps)
    for rows in sums.values():  # per action: its mean difference, on all blocks and on each resample
        sa, sb, n = (np.array(c, np.float64) for c in zip(*rows, strict=True))
        point += (sa.sum() - sb.sum()) / n.sum()
        pick = rng.integers(0, len(n), size=(reps, len(n)))
        boot += (sa[pick].sum(axis=1) - sb[pick].sum(axis=1)) / n[pick].sum(axis=1)
    k = len(sums)
    lo, hi = np.quantile(boot / k, [(1 - level) / 2, (1 + level) / 2])
    return PairedDifference(point / k, float(lo), float(hi), level, sum(len(r) for r in sums.values()))
