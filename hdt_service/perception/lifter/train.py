"""Training loop of ``hdt train lifter``: seeded, resumable, with a learning curve.

Writes to ``out_dir``: ``checkpoint.pt`` (weights, optimiser, step, curve,
RNG states; resumed automatically), ``config.json``, ``curve.json``,
``learning_curve.png`` and, at the end, ``metrics.json``. Then every
``ship`` entry is written to ``models_dir`` as ``NAME.pt`` + ``NAME.md``
(:mod:`.cards`).
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from hdt_service.data.outputs import output_folder
from hdt_service.metrics.pose import mpjpe_torch, mpjve_torch
from hdt_service.perception.lifter.cards import sha256, ship_models
from hdt_service.perception.lifter.config import PruneCfg, TrainConfig
from hdt_service.perception.lifter.data import (
    Augment,
    Clip,
    ClipWindows,
    Sequence,
    Windows,
    augment,
    load_clips,
    load_sequences,
)
from hdt_service.perception.lifter.kinds import kind_of
from hdt_service.perception.lifter.lifter import PruneSpec, build_network, load_torch_file
from hdt_service.perception.lifter.pruners import FramePruner, make_pruner

log = logging.getLogger("hdt.lifter.train")


@dataclass
class Split:
    """Training windows, and the held-out sequences of each source (by label): validation and test."""

    train: ClipWindows | Windows
    test: dict[str, list[Sequence]]
    val: dict[str, list[Sequence]] = field(default_factory=dict)


def window_length(cfg: TrainConfig, net: torch.nn.Module) -> int:
    """Input frames per training window (:meth:`~.kinds.LifterKind.train_window`)."""
    return kind_of(cfg.kind).train_window(net, cfg.out_frames)


def load_split(cfg: TrainConfig, length: int) -> Split:
    """Training clips of every source (3D-only folders too), the test and the validation sequences."""
    train: list[Clip] = []
    test: dict[str, list[Sequence]] = {}
    val: dict[str, list[Sequence]] = {}
    for i, src in enumerate(cfg.data):
        label = src.label or Path(src.dir).name
        if src.train_subjects:
            train += load_clips(src.dir, src.train_subjects, source=i)
        if src.test_subjects:
            test[label] = test.get(label, []) + load_sequences(src.dir, src.test_subjects)
        if src.val_subjects:
            val[f"val-{label}"] = val.get(f"val-{label}", []) + load_sequences(src.dir, src.val_subjects)
    if not train:
        raise ValueError("the config's data sources name no train_subjects")
    if cfg.augment.p_virtual == 0 and not all(c.views for c in train):
        raise ValueError("a training source has 3D only (no data_2d_h36m_gt.npz): it needs virtual cameras "
                         "(augment.p_virtual > 0)")
    if is_legacy(cfg):
        # Rig views only, every window alike: the windows (and random draws) of the configs before
        # virtual cameras, so their model cards' commands still give the same weights.
        views = [v for c in train for v in c.views]
        return Split(Windows.build(views, length, cfg.stride), test, val)
    weights = tuple(s.weight or 1.0 for s in cfg.data)
    return Split(ClipWindows.build(train, length, cfg.stride, weights), test, val)


def is_legacy(cfg: TrainConfig) -> bool:
    """No virtual cameras and no source weights: the training batches of the configs that came before them."""
    return cfg.augment.p_virtual == 0 and all(s.weight is None for s in cfg.data)


def draw_batch(cfg: TrainConfig, split: Split, aug: Augment, rng: np.random.Generator) -> tuple[torch.Tensor,
                                                                                                  torch.Tensor]:
    """One training batch before :func:`~.data.augment`: ``(B, L, 17, 3)`` inputs and targets."""
    if isinstance(split.train, ClipWindows):
        return split.train.batch(split.train.sample_rows(cfg.batch_size, rng), aug, rng)
    return split.train.batch(rng.integers(0, len(split.train), cfg.batch_size))


def draw_pruner(cfg: TrainConfig, rng: np.random.Generator) -> tuple[FramePruner | None, int]:
    """The pruning of one training step (see ``PruneTrainingCfg``)."""
    pt = cfg.prune_training
    if pt is None or rng.random() < pt.p_unpruned:
        return None, 1
    m = pt.main
    if rng.random() < pt.p_main:
        spec = m
    else:
        spec = PruneCfg(pruner=str(rng.choice(pt.others)), prune_after=int(rng.choice(pt.other_blocks)),
                        keep=m.keep, keep_ratio=m.keep_ratio, k=m.k)
    kw = {"k": spec.k} if spec.pruner == "dadc" else {}
    return make_pruner(spec.pruner, keep=spec.keep, keep_ratio=spec.keep_ratio, **kw), spec.prune_after


def forward_train(cfg: TrainConfig, net: torch.nn.Module, x: torch.Tensor, y: torch.Tensor,
                  pruner: FramePruner | None, n: int, causal: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Prediction and matching target for a batch (``causal``: unpruned, a kind that supports it)."""
    return kind_of(cfg.kind).train_forward(net, x, y, pruner, n, causal, cfg.out_frames)


def scaled_mpjpe(pred: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """N-MPJPE with the optimal scale clamped to [0.5, 2] (per frame, metres).

    The plain N-MPJPE is scale invariant, so its gradient grows like 1 / |pred|:
    with a near-zero prediction (any fresh network) it swamps the MPJPE term,
    and with gradient clipping it drove our DSTformer into a collapsed,
    all-joints-at-the-root output. Clamping keeps the term's intent (forgive a
    wrong overall size) without the blow-up.
    """
    p = pred - pred[..., :1, :]
    t = y - y[..., :1, :]
    s = ((p * t).sum(dim=(-1, -2), keepdim=True) / (p * p).sum(dim=(-1, -2), keepdim=True).clamp_min(1e-12))
    return torch.linalg.vector_norm(s.clamp(0.5, 2.0) * p - t, dim=-1).mean(dim=-1)


def loss_fn(cfg: TrainConfig, pred: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """MotionBERT: MPJPE + w_n N-MPJPE (scale clamped, :func:`scaled_mpjpe`) + w_v velocity error (metres)."""
    loss = mpjpe_torch(pred, y).mean() + cfg.loss.w_nmpjpe * scaled_mpjpe(pred, y).mean()
    if pred.shape[1] > 1:
        loss = loss + cfg.loss.w_velocity * mpjve_torch(pred, y).mean()
    return loss


def lr_at(cfg: TrainConfig, step: int, elapsed_s: float) -> float:
    """Linear warm-up over 5 % of the run, then cosine decay to 5 % of ``lr``.

    Progress is the larger of ``step / steps`` and ``elapsed / max_minutes``, so a
    run cut short by its time budget (a busy shared CPU) still ends decayed.
    """
    p = max(step / cfg.steps, elapsed_s / (cfg.max_minutes * 60))
    if p < 0.05:
        return cfg.lr * max(p, 1 / cfg.steps) / 0.05
    t = (p - 0.05) / 0.95
    return cfg.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, t))))


@torch.no_grad()
def validate(cfg: TrainConfig, net: torch.nn.Module, windows: Windows | None, causal: bool = False) -> float | None:
    """Mean MPJPE (mm) on fixed held-out windows: the main pruning (or unpruned), or ``causal``."""
    if windows is None:
        return None
    net.eval()
    rows = np.linspace(0, len(windows) - 1, min(cfg.val_windows, len(windows))).astype(np.int64)
    pruner, n = None, 1
    if cfg.prune_training is not None and not causal:
        m = cfg.prune_training.main
        pruner, n = PruneSpec(m.pruner, m.prune_after, m.keep, m.keep_ratio, m.k).build(), m.prune_after
    errs = []
    for i in range(0, len(rows), cfg.batch_size):
        x, y = windows.batch(rows[i : i + cfg.batch_size])
        pred, tgt = forward_train(cfg, net, x, y, pruner, n, causal)
        errs.append(mpjpe_torch(pred, tgt).mean().item())
    net.train()
    return float(np.mean(errs)) * 1e3


def plot_curve(curve: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    steps = [c["step"] for c in curve]
    ax.plot(steps, [c["train_mpjpe_mm"] for c in curve], label="train MPJPE (augmented 2D)")
    val = [(c["step"], c["val_mpjpe_mm"]) for c in curve if c.get("val_mpjpe_mm") is not None]
    if val:
        ax.plot(*zip(*val, strict=True), label="held-out MPJPE (clean 2D; the main pruning, if any)")
    val_c = [(c["step"], c["val_causal_mpjpe_mm"]) for c in curve if c.get("val_causal_mpjpe_mm") is not None]
    if val_c:
        ax.plot(*zip(*val_c, strict=True), label="held-out MPJPE, causal (clean 2D)")
    ax.set_xlabel("step")
    ax.set_ylabel("MPJPE (mm)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def train(cfg: TrainConfig) -> dict[str, Any]:
    """Train (or resume) per ``cfg``; returns the final state summary. See the module docstring."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    out = output_folder(cfg.out_dir)  # a file there: OutputFolderError (a ValueError) naming it
    (out / "config.json").write_text(cfg.model_dump_json(indent=1))
    net = build_network(cfg.kind, cfg.model)
    length = window_length(cfg, net)
    split = load_split(cfg, length)
    # The curve validates on the validation subjects (all of them), else on the first test source.
    val_seqs = [q for seqs in split.val.values() for q in seqs] or next(iter(split.test.values()), None)
    val = Windows.build(val_seqs, length, length) if val_seqs else None
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    step, curve, elapsed = 0, [], 0.0
    ck = out / "checkpoint.pt"
    if ck.is_file():
        st = load_torch_file(ck)
        net.load_state_dict(st["net"])
        opt.load_state_dict(st["opt"])
        step, curve, elapsed = st["step"], st["curve"], st["elapsed_s"]
        rng.bit_generator.state = st["rng"]
        gen.set_state(st["gen"])
        log.info("resumed from %s at step %d", ck, step)
    elif cfg.init_from:
        init_weights(cfg, net)
    aug = cfg.augment.build()
    log.info("%d training windows of %d frames; %d parameters", len(split.train), length,
             sum(p.numel() for p in net.parameters()))
    net.train()
    t0 = time.monotonic() - elapsed
    recent: list[float] = []
    bar = tqdm(total=cfg.steps, initial=step, desc=f"train {cfg.kind}", unit="step")
    while step < cfg.steps and (time.monotonic() - t0) < cfg.max_minutes * 60:
        x, y = augment(*draw_batch(cfg, split, aug, rng), aug, gen)
        pruner, n = draw_pruner(cfg, rng)
        # Drawn only when asked for, so configs without causal steps keep their random stream.
        causal = cfg.p_causal > 0 and bool(rng.random() < cfg.p_causal)
        for g in opt.param_groups:
            g["lr"] = lr_at(cfg, step, time.monotonic() - t0)
        pred, tgt = forward_train(cfg, net, x, y, pruner, n, causal)
        loss = loss_fn(cfg, pred, tgt)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        recent.append(mpjpe_torch(pred.detach(), tgt).mean().item() * 1e3)
        step += 1
        bar.update(1)
        if step % cfg.eval_every == 0 or step == cfg.steps:
            point = {"step": step, "train_mpjpe_mm": float(np.mean(recent)),
                     "val_mpjpe_mm": validate(cfg, net, val), "elapsed_s": time.monotonic() - t0}
            if cfg.p_causal > 0:
                point["val_causal_mpjpe_mm"] = validate(cfg, net, val, causal=True)
            curve.append(point)
            recent = []
            bar.set_postfix(train=f"{curve[-1]['train_mpjpe_mm']:.1f}", val=f"{curve[-1]['val_mpjpe_mm'] or 0:.1f}")
            save_checkpoint(ck, net, opt, step, curve, time.monotonic() - t0, rng, gen)
            plot_curve(curve, out / "learning_curve.png")
    bar.close()
    elapsed = time.monotonic() - t0
    save_checkpoint(ck, net, opt, step, curve, elapsed, rng, gen)
    (out / "curve.json").write_text(json.dumps(curve, indent=1))
    if curve:
        plot_curve(curve, out / "learning_curve.png")
    state = {"steps_done": step, "train_seconds": elapsed, "train_windows": len(split.train),
             "window": length}
    if isinstance(split.train, ClipWindows):
        state |= {"train_frames": split.train.frames, "train_clips": len(split.train.clips),
                  "train_subjects": sorted({f"{cfg.data[c.source].label or c.source}:{c.subject}"
                                            for c in split.train.clips})}
    else:
        state["train_frames"] = int(sum(s.inputs.shape[0] for s in split.train.sequences))
    if cfg.init_from:
        from hdt_service.perception.lifter.registry import checkpoint_path

        state["init_sha256"] = sha256(checkpoint_path(cfg.init_from))
    state["shipped"] = ship_models(cfg, net, {**split.val, **split.test}, state)
    (out / "metrics.json").write_text(json.dumps(state, indent=1))
    return state


def init_weights(cfg: TrainConfig, net: torch.nn.Module) -> None:
    """Start ``net`` from the weights of ``cfg.init_from`` (a fine-tune); the optimiser starts fresh.

    Raises:
        ValueError: the checkpoint is of another kind or network size.
    """
    from hdt_service.perception.lifter.registry import load_lifter

    base = load_lifter(cfg.init_from)
    if base.kind != cfg.kind or asdict(base.net.cfg) != asdict(net.cfg):  # type: ignore[call-overload]
        raise ValueError(f"init_from {cfg.init_from!r} is a {base.kind} of size {base.model_cfg}; this config "
                         f"trains a {cfg.kind} of size {asdict(net.cfg)}")  # type: ignore[call-overload]
    net.load_state_dict(base.net.state_dict())
    log.info("initialised from %s", cfg.init_from)


def save_checkpoint(path: Path, net: torch.nn.Module, opt: torch.optim.Optimizer, step: int,
                    curve: list[dict[str, Any]], elapsed: float, rng: np.random.Generator,
                    gen: torch.Generator) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "step": step, "curve": curve,
                "elapsed_s": elapsed, "rng": rng.bit_generator.state, "gen": gen.get_state()}, tmp)
    tmp.replace(path)
