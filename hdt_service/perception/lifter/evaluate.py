"""Held-out accuracy of a lifter: MPJPE (P1) and P-MPJPE (P2) per action and mean over actions.

Also the same two without the Neck/Nose and Head joints (9, 10): the real CMU
capture defines those differently from Human3.6M (see the data README).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from hdt_service.metrics.flops import count_flops
from hdt_service.metrics.pose import aggregate_by_action, mpjpe, n_mpjpe, p_mpjpe
from hdt_service.perception.lifter.data import Sequence
from hdt_service.perception.lifter.lifter import Lifter

BODY_JOINTS = [j for j in range(17) if j not in (9, 10)]


@dataclass(frozen=True)
class Accuracy:
    """Errors in millimetres, means over actions; ``per_action`` maps action -> (P1, P2).

    ``frame_errors`` holds the per-frame P1 errors (metres) of each evaluated sequence, in order, for
    paired comparisons (:func:`hdt_service.metrics.stats.paired_block_bootstrap`); not in :meth:`as_dict`.
    """

    p1_mm: float
    p2_mm: float
    p1_body_mm: float
    p2_body_mm: float
    frames: int
    per_action: dict[str, tuple[float, float]]
    n_mpjpe_mm: float = float("nan")
    frame_errors: tuple[np.ndarray, ...] = field(default=(), repr=False, compare=False)

    def as_dict(self) -> dict[str, object]:
        return {
            "p1_mm": self.p1_mm, "p2_mm": self.p2_mm, "p1_body_mm": self.p1_body_mm,
            "p2_body_mm": self.p2_body_mm, "n_mpjpe_mm": self.n_mpjpe_mm, "frames": self.frames,
            "per_action": self.per_action,
        }


def evaluate(lifter: Lifter, sequences: list[Sequence],
             predict: Callable[[np.ndarray], np.ndarray] | None = None) -> Accuracy:
    """Run ``lifter.predict_sequence`` (or ``predict``, e.g. causal streaming) on every sequence and aggregate.

    Inputs are the sequences' clean ground-truth 2D.
    """
    if not sequences:
        raise ValueError("no sequences to evaluate")
    run = predict or lifter.predict_sequence
    e1, e2, b1, b2, en = [], [], [], [], []
    for s in sequences:
        pred = run(s.inputs)
        e1.append((s.action, mpjpe(pred, s.targets)))
        e2.append((s.action, p_mpjpe(pred, s.targets)))
        en.append((s.action, n_mpjpe(pred - pred[:, :1], s.targets - s.targets[:, :1])))
        b1.append((s.action, mpjpe(pred[:, BODY_JOINTS], s.targets[:, BODY_JOINTS])))
        b2.append((s.action, p_mpjpe(pred[:, BODY_JOINTS], s.targets[:, BODY_JOINTS])))
    pa1, m1 = aggregate_by_action(e1)
    pa2, m2 = aggregate_by_action(e2)
    _, mb1 = aggregate_by_action(b1)
    _, mb2 = aggregate_by_action(b2)
    _, mn = aggregate_by_action(en)
    per_action = {a: (pa1[a][0] * 1e3, pa2[a][0] * 1e3) for a in pa1}
    frames = int(sum(len(e) for _, e in e1))
    return Accuracy(m1 * 1e3, m2 * 1e3, mb1 * 1e3, mb2 * 1e3, frames, per_action, mn * 1e3,
                    tuple(e for _, e in e1))


def clip_input(lifter: Lifter) -> torch.Tensor:
    """A ``(1, L, 17, 3)`` input of the length one forward pass takes (MLP: 1 frame)."""
    return torch.zeros(1, lifter.clip_len, 17, 3)


def clip_flops(lifter: Lifter) -> dict[str, object]:
    """FLOPs of one forward pass on one clip (a TCN or MLP clip is one output frame)."""
    x = clip_input(lifter)
    x[..., 2] = 1.0
    x[..., :2] = torch.linspace(-0.5, 0.5, x.shape[1])[None, :, None, None]
    rep = count_flops(lambda: lifter.forward(x), lifter.net)
    return rep.as_dict()
