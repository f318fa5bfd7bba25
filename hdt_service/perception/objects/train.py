"""Training of the viewpoint encoder (``hdt train viewpoint-encoder``): contrastive, on procedural meshes.

Data: ``n_meshes`` random parts (:func:`.meshes.random_part`, seeds ``seed * 100000 + i``), each seen
from ``n_views`` random directions, twice per direction: at different distances and crop resolutions,
with independent sensor noise (:class:`.render.SensorNoise` of random strength) and random partial
occlusion (0-35 % of the mask cut by a random line). Crops are made by the estimator's own
:func:`.crops.make_crop`. At every step each crop is also rotated by a random in-plane angle (a camera
roll is a crop rotation), so the network learns to ignore it.

Loss: InfoNCE (temperature ``temperature``) between the two renders of a direction against every other
crop of the batch; other directions of the same mesh closer than ``near_deg`` are not counted as
negatives (they look the same). Evaluation: viewpoint retrieval on ``n_val`` held-out meshes (other
seeds): the share of noisy, rotated, occluded queries whose top-1 codebook view is within 15 degrees,
for the learned and the classical descriptor alike.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hdt_service.perception.objects.crops import MARGIN, CropError, make_crop, polar, polar_spectrum
from hdt_service.perception.objects.encoder import DEFAULT_WEIGHTS, ClassicalEncoder, LearnedEncoder, build_network
from hdt_service.perception.objects.meshes import random_part
from hdt_service.perception.objects.model import ObjectModel
from hdt_service.perception.objects.render import Intrinsics, SensorNoise, look_at, render_depth

log = logging.getLogger("hdt.objects.train")


@dataclass
class TrainConfig:
    """Settings of one training run (saved beside the weights; the model card is written from them).

    Attributes:
        n_meshes, n_views: training meshes and directions per mesh (two renders each).
        n_val: held-out meshes for the retrieval evaluation; val_views: codebook size per held-out mesh.
        steps: optimiser steps (the run also stops after ``max_minutes``).
        batch_meshes, batch_views: a batch is this many meshes x directions x 2 renders.
        dim, width: embedding size and CNN width; lr, temperature, near_deg: see the module docstring.
        threads: torch threads (1: the machine is shared). seed: everything random.
    """

    n_meshes: int = 300
    n_views: int = 12
    n_val: int = 12
    val_views: int = 600
    steps: int = 1500
    max_minutes: float = 5.0
    batch_meshes: int = 16
    batch_views: int = 4
    dim: int = 64
    width: int = 32
    lr: float = 2e-3
    temperature: float = 0.1
    near_deg: float = 20.0
    threads: int = 1
    seed: int = 0
    out: str = str(DEFAULT_WEIGHTS)


def _occlude(mask: np.ndarray, rng: np.random.Generator, max_fraction: float) -> np.ndarray:
    """``mask`` with up to ``max_fraction`` of its pixels cut away by a random straight line."""
    frac = rng.uniform(0.0, max_fraction)
    if frac <= 0.01:
        return mask
    vv, uu = np.nonzero(mask)
    a = rng.uniform(0, 2 * np.pi)
    proj = uu * np.cos(a) + vv * np.sin(a)
    cut = np.quantile(proj, 1.0 - frac)
    out = mask.copy()
    out[vv[proj > cut], uu[proj > cut]] = False
    return out


def render_crop(model: ObjectModel, direction: np.ndarray, rng: np.random.Generator, occlusion: float = 0.35,
                noise: bool = True) -> np.ndarray | None:
    """A training / query crop ``(2, 64, 64)`` of ``model`` seen from ``direction`` at a random range and resolution."""
    z = rng.uniform(0.4, 1.2)
    span = rng.uniform(40.0, 160.0)  # pixels across the crop window
    f = span * z / (MARGIN * model.diameter)
    size = int(span * 1.6)
    K = Intrinsics(f, f, (size - 1) / 2, (size - 1) / 2, size, size)
    R = look_at(direction)
    depth = render_depth(model.vertices, model.faces, R, np.array([0.0, 0.0, z]) - R @ model.centre, K)
    mask = depth > 0
    if noise:
        sn = SensorNoise(sigma_b_per_m=rng.uniform(0.0, 0.006), edge_drop=rng.uniform(0.0, 0.8),
                         random_drop=rng.uniform(0.0, 0.05))
        depth = sn.apply(depth, rng)
    mask = _occlude(mask, rng, occlusion)
    try:
        return make_crop(depth, mask, K.fx, K.fy, K.cx, K.cy, model.diameter).image
    except CropError:
        return None


def _rotate(images: np.ndarray, angles: np.ndarray) -> np.ndarray:
    import cv2

    out = np.empty_like(images)
    S = images.shape[-1]
    c = ((S - 1) / 2, (S - 1) / 2)
    for i, a in enumerate(angles):
        M = cv2.getRotationMatrix2D(c, float(np.degrees(a)), 1.0)
        for ch in range(images.shape[1]):
            out[i, ch] = cv2.warpAffine(images[i, ch], M, (S, S), flags=cv2.INTER_LINEAR, borderValue=0.0)
    out[:, 1] *= out[:, 0] > 0.5
    return out


def make_dataset(cfg: TrainConfig, rng: np.random.Generator):
    """Crops ``(M, V, 2, 2, 64, 64)`` float16 and directions ``(M, V, 3)`` of the training meshes."""
    from tqdm import tqdm

    crops = np.zeros((cfg.n_meshes, cfg.n_views, 2, 2, 64, 64), dtype=np.float16)
    dirs = np.zeros((cfg.n_meshes, cfg.n_views, 3))
    ok = np.ones((cfg.n_meshes, cfg.n_views), dtype=bool)
    for i in tqdm(range(cfg.n_meshes), desc="rendering training views", unit="mesh"):
        model = ObjectModel.from_trimesh(random_part(cfg.seed * 100000 + i), n_samples=200)
        for v in range(cfg.n_views):
            d = rng.standard_normal(3)
            dirs[i, v] = d / np.linalg.norm(d)
            for k in range(2):
                c = render_crop(model, dirs[i, v], rng)
                if c is None:
                    ok[i, v] = False
                else:
                    crops[i, v, k] = c
    return crops, dirs, ok


def evaluate_retrieval(encoders: dict, cfg: TrainConfig, n_queries: int = 40) -> dict:
    """Top-1 viewpoint retrieval within 15 degrees on held-out meshes, per encoder (0..1)."""
    from hdt_service.perception.objects.codebook import build_codebook

    rng = np.random.default_rng(cfg.seed + 1)
    hits = {name: [] for name in encoders}
    for j in range(cfg.n_val):
        model = ObjectModel.from_trimesh(random_part(900000 + cfg.seed * 1000 + j), n_samples=200)
        queries, qdirs = [], []
        while len(queries) < n_queries:
            d = rng.standard_normal(3)
            d /= np.linalg.norm(d)
            c = render_crop(model, d, rng, occlusion=0.0)
            if c is not None:
                queries.append(_rotate(c[None], rng.uniform(0, 2 * np.pi, 1))[0])
                qdirs.append(d)
        q = np.stack(queries)
        qspec = polar_spectrum(np.stack([polar(x) for x in q]))
        for name, enc in encoders.items():
            cb = build_codebook(model, enc, cfg.val_views)
            top = np.argmax(enc.encode(q, qspec) @ cb.descriptors.T, axis=1)
            cosang = (cb.directions[top] * np.stack(qdirs)).sum(1)
            hits[name].extend(list(cosang > np.cos(np.radians(15.0))))
    return {name: float(np.mean(h)) for name, h in hits.items()}


def train(cfg: TrainConfig) -> dict:
    """Train, evaluate and write the weights, their JSON and model card and a loss curve; returns the metrics."""
    import torch
    from torch.nn import functional as nnf

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    t_start = time.time()
    crops, dirs, ok = make_dataset(cfg, rng)
    t_data = time.time() - t_start
    net = build_network(cfg.dim, cfg.width)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=1e-4)
    cos_near = np.cos(np.radians(cfg.near_deg))
    curve = []
    from tqdm import tqdm

    t0 = time.time()
    bar = tqdm(range(cfg.steps), desc="training viewpoint encoder", unit="step")
    for _step in bar:
        mi = rng.choice(cfg.n_meshes, cfg.batch_meshes, replace=False)
        vi = np.stack([rng.choice(np.flatnonzero(ok[m]), cfg.batch_views, replace=False) for m in mi])
        a = crops[mi[:, None], vi, 0].reshape(-1, 2, 64, 64).astype(np.float32)
        b = crops[mi[:, None], vi, 1].reshape(-1, 2, 64, 64).astype(np.float32)
        n = len(a)
        a = _rotate(a, rng.uniform(0, 2 * np.pi, n))
        b = _rotate(b, rng.uniform(0, 2 * np.pi, n))
        d = dirs[mi[:, None], vi].reshape(-1, 3)
        same_mesh = np.repeat(np.arange(cfg.batch_meshes), cfg.batch_views)
        near = (same_mesh[:, None] == same_mesh[None, :]) & ((d @ d.T) > cos_near) & ~np.eye(n, dtype=bool)
        z = nnf.normalize(net(torch.from_numpy(np.concatenate([a, b]))), dim=1)
        za, zb = z[:n], z[n:]
        logits = za @ zb.T / cfg.temperature
        logits = logits.masked_fill(torch.from_numpy(near), -1e4)
        target = torch.arange(n)
        loss = 0.5 * (nnf.cross_entropy(logits, target) + nnf.cross_entropy(logits.T, target))
        # one cycle over whichever ends first, the steps or the time budget: warm up over the first
        # 10 %, then cosine down (a step schedule cut short by the budget would never anneal)
        frac = max((_step + 1) / cfg.steps, (time.time() - t0) / (cfg.max_minutes * 60))
        lr = cfg.lr * (frac / 0.1 if frac < 0.1 else 0.5 * (1 + np.cos(np.pi * min((frac - 0.1) / 0.9, 1.0))))
        for g in opt.param_groups:
            g["lr"] = lr
        opt.zero_grad()
        loss.backward()
        opt.step()
        curve.append(loss.item())
        bar.set_postfix(loss=f"{np.mean(curve[-20:]):.3f}")
        if time.time() - t0 > cfg.max_minutes * 60:
            log.info("time budget reached after %d steps", len(curve))
            break
    t_train = time.time() - t0
    out = Path(cfg.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": net.state_dict(), "config": json.dumps(asdict(cfg))}, out)
    metrics = evaluate_retrieval({"learned": LearnedEncoder(out), "classical": ClassicalEncoder()}, cfg)
    info = {"config": asdict(cfg), "steps_done": len(curve), "final_loss": float(np.mean(curve[-50:])),
            "data_seconds": round(t_data, 1), "train_seconds": round(t_train, 1),
            "retrieval_top1_within_15deg": metrics,
            "params": int(sum(p.numel() for p in net.parameters())),
            "sha256": hashlib.sha256(out.read_bytes()).hexdigest()}
    out.with_suffix(".json").write_text(json.dumps(info, indent=2) + "\n")
    _plot(curve, out.with_suffix(".curve.png"))
    _card(info, out.with_suffix(".md"))
    return info


def _plot(curve: list[float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(curve, alpha=0.3, label="loss")
    k = 25
    if len(curve) > k:
        ax.plot(np.arange(k - 1, len(curve)), np.convolve(curve, np.ones(k) / k, mode="valid"), label=f"mean of {k}")
    ax.set_xlabel("step")
    ax.set_ylabel("InfoNCE loss")
    ax.set_title("viewpoint encoder training")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _card(info: dict, path: Path) -> None:
    c, m = info["config"], info["retrieval_top1_within_15deg"]
    path.write_text(f"""# viewpoint_encoder: OVE6D-style viewpoint descriptor (CPU-sized)

What: a 4-layer stride-2 CNN ({info['params']:,} parameters, width {c['width']}, embedding {c['dim']})
mapping a normalised 2-channel object crop (mask, relative depth; 64x64) to a unit vector that
ignores in-plane rotation. Used by `hdt_service.perception.objects` for viewpoint retrieval.

Data: {c['n_meshes']} procedurally generated parts (`meshes.random_part`, seeds {c['seed'] * 100000}..
{c['seed'] * 100000 + c['n_meshes'] - 1}), {c['n_views']} random directions each, two renders per
direction (range 0.4-1.2 m, 40-160 px crops, RealSense-class noise of random strength, 0-35 %
occlusion), a random in-plane rotation per crop per step. No real data, nothing downloaded.

Command: `nice -n 10 hdt train viewpoint-encoder --seed {c['seed']}` (1 torch thread).
Steps done: {info['steps_done']} (budget {c['steps']} steps / {c['max_minutes']} min), batch
{c['batch_meshes']} meshes x {c['batch_views']} views x 2; AdamW lr {c['lr']}, warm-up + cosine over the
steps or the time budget, whichever ends first; InfoNCE, temperature
{c['temperature']}; data {info['data_seconds']} s, training {info['train_seconds']} s.
Final loss (mean of the last 50 steps): {info['final_loss']:.3f}. Curve: `viewpoint_encoder.curve.png`.

Evaluation (held-out meshes: {c['n_val']} parts of other seeds, {c['val_views']}-view codebooks,
40 noisy queries each at a random in-plane rotation): top-1 retrieved view within 15 degrees of the true
direction: learned **{m['learned']:.3f}**, classical Fourier-polar descriptor **{m['classical']:.3f}**.
End-to-end pose results (with in-plane search, verification and ICP) are in `docs/benchmarks/objects.md`.

sha256 of `viewpoint_encoder.pt`: `{info['sha256']}`.
""")
