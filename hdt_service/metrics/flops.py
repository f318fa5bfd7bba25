"""FLOP counting with ``torch.utils.flop_counter``, attention included.

On CPU ``FlopCounterMode`` counts 0 for the fused ``scaled_dot_product_attention``
kernel (no formula is registered for the CPU op). :func:`count_flops` therefore
runs the forward under the math SDPA backend (which decomposes attention into
matmuls the counter sees) with the ``nn.MultiheadAttention`` fast path off.

Conventions: one multiply-add = 2 FLOPs (the counter's convention).
``linear`` counts ``nn.Linear`` layers only (forward hooks: ``2 * in * out``
per input row), the convention of the AC-HPE paper's 131.09 / 64.33 GFLOPs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.utils.flop_counter import FlopCounterMode

ATTENTION_OPS = ("bmm", "baddbmm", "_scaled_dot_product")


@dataclass(frozen=True)
class FlopReport:
    """FLOPs of one forward call.

    Attributes:
        total: every op the counter knows (matmuls, convolutions, attention).
        linear: ``nn.Linear`` layers only.
        attention: batched matmuls (attention scores and weighted values) and SDPA ops.
        by_op: total per aten op name.
    """

    total: int
    linear: int
    attention: int
    by_op: dict[str, int]

    def as_dict(self) -> dict[str, Any]:
        return {"total": self.total, "linear": self.linear, "attention": self.attention, "by_op": self.by_op}


def count_flops(fn: Callable[[], Any], module: nn.Module | None = None) -> FlopReport:
    """Count the FLOPs of ``fn()`` (a forward call); ``module`` enables the linear-only count."""
    linear = 0

    def hook(mod: nn.Module, inputs: tuple[torch.Tensor, ...], _out: Any) -> None:
        nonlocal linear
        x = inputs[0]
        linear += 2 * mod.in_features * mod.out_features * (x.numel() // mod.in_features)

    handles = []
    if module is not None:
        handles = [m.register_forward_hook(hook) for m in module.modules() if isinstance(m, nn.Linear)]
    prev = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    counter = FlopCounterMode(display=False)
    try:
        with torch.no_grad(), sdpa_kernel(SDPBackend.MATH), counter:
            fn()
    finally:
        torch.backends.mha.set_fastpath_enabled(prev)
        for h in handles:
            h.remove()
    by_op: dict[str, int] = {}
    for op, n in counter.get_flop_counts().get("Global", {}).items():
        key = str(op).removeprefix("aten.").split(".")[0]
        by_op[key] = by_op.get(key, 0) + int(n)
    attention = sum(n for op, n in by_op.items() if op.startswith(ATTENTION_OPS))
    return FlopReport(total=int(counter.get_total_flops()), linear=linear, attention=attention, by_op=by_op)
