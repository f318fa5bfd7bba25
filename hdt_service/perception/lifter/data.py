"""Training and evaluation sequences for lifters, from Human3.6M-format folders.

A folder holds ``data_3d_h36m.npz`` (world metres), ``data_2d_h36m_gt.npz``
(pixels) and optionally ``cameras.json`` (else the built-in Human3.6M
calibration). Each subject x action x camera becomes one :class:`Sequence`:
normalised screen 2D in, root-relative camera-frame metres out.

Augmentation (:func:`augment`, torch, batched) makes a model survive detector
output: per-clip Gaussian noise with confidence falling with the noise,
dropped joints (``(0, 0)``, confidence 0), and left/right flips.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hdt_service.data.h36m import check_pairing, load_2d, load_3d
from hdt_service.skeleton.camera import cameras_for, load_cameras, normalize_screen
from hdt_service.skeleton.layouts import H36M17


@dataclass(frozen=True)
class Sequence:
    """One camera view of one clip.

    Attributes:
        subject, action, camera: where it comes from.
        inputs: ``(T, 17, 3)`` float32 normalised screen x, y and confidence (1 for ground truth).
        targets: ``(T, 17, 3)`` float32 root-relative camera-frame metres.
    """

    subject: str
    action: str
    camera: int
    inputs: np.ndarray
    targets: np.ndarray


def load_sequences(folder: str | Path, subjects: list[str], twod_file: str = "data_2d_h36m_gt.npz") -> list[Sequence]:
    """All camera views of ``subjects`` in ``folder``; clear errors for missing files and subjects."""
    folder = Path(folder)
    p3, p2, pc = folder / "data_3d_h36m.npz", folder / twod_file, folder / "cameras.json"
    for p in (p3, p2):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: missing (a Human3.6M-format folder needs data_3d_h36m.npz and {twod_file})")
    d3, d2 = load_3d(p3), load_2d(p2)
    check_pairing(d3, d2, subjects, str(p3), str(p2))
    rig = load_cameras(pc) if pc.is_file() else None
    out: list[Sequence] = []
    for s in subjects:
        cams = cameras_for(s, rig)
        for a in sorted(d3[s]):
            world = d3[s][a]
            views = d2.positions[s][a]
            if len(views) != len(cams):
                raise ValueError(f"{p2}: subject {s}, action {a!r}: {len(views)} views but {len(cams)} cameras")
            for c, (cam, px) in enumerate(zip(cams, views, strict=True)):
                cam_xyz = cam.world_to_camera(world)
                tgt = (cam_xyz - cam_xyz[:, :1]).astype(np.float32)
                inp = normalize_screen(px[: world.shape[0], :, :2], cam.res_w, cam.res_h)
                conf = px[: world.shape[0], :, 2:3] if px.shape[-1] == 3 else np.ones_like(inp[..., :1])
                out.append(Sequence(s, a, c, np.concatenate([inp, conf], -1).astype(np.float32), tgt))
    return out


@dataclass(frozen=True)
class Windows:
    """Training windows over a list of sequences: ``(sequence index, start)`` pairs.

    A window is ``length`` input frames; sequences shorter than ``length`` are
    padded by repeating their last frame (the loss then sees those frames too,
    which is harmless: they are real poses).
    """

    sequences: list[Sequence]
    index: np.ndarray  # (N, 2) int64
    length: int

    @classmethod
    def build(cls, sequences: list[Sequence], length: int, stride: int) -> Windows:
        idx = []
        for i, s in enumerate(sequences):
            T = s.inputs.shape[0]
            starts = list(range(0, max(1, T - length + 1), stride))
            idx += [(i, st) for st in starts]
        if not idx:
            raise ValueError("no training windows: no sequences")
        return cls(sequences, np.asarray(idx, dtype=np.int64), length)

    def __len__(self) -> int:
        return len(self.index)

    def batch(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, length, 17, 3)`` inputs and targets for window rows ``rows``."""
        xs, ys = [], []
        for i, st in self.index[rows]:
            s = self.sequences[i]
            sl = np.minimum(np.arange(st, st + self.length), s.inputs.shape[0] - 1)
            xs.append(s.inputs[sl])
            ys.append(s.targets[sl])
        return torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(ys))


@dataclass(frozen=True)
class Augment:
    """Augmentation settings (screen units: x spans [-1, 1], so 0.01 ~ 5 px in a 1000 px image).

    Attributes:
        flip_prob: probability of a left/right flip of a clip (2D and 3D together).
        noise_prob: probability that a clip gets 2D noise.
        noise_std_max: the clip's noise std is uniform in ``[0, noise_std_max]``.
        drop_prob: probability per joint and frame of a dropped detection.
    """

    flip_prob: float = 0.5
    noise_prob: float = 0.8
    noise_std_max: float = 0.012
    drop_prob: float = 0.03


FLIP = torch.as_tensor(H36M17.flip_permutation())


def flip(x: torch.Tensor) -> torch.Tensor:
    """Mirror ``(..., 17, C)`` poses left/right: negate x, swap the symmetric joints."""
    x = x[..., FLIP, :].clone()
    x[..., 0] = -x[..., 0]
    return x


def augment(x: torch.Tensor, y: torch.Tensor, cfg: Augment, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Augment a batch: ``x (B, T, 17, 3)`` screen + confidence, ``y (B, T, 17, 3)`` metres."""
    B = x.shape[0]
    x, y = x.clone(), y.clone()
    f = torch.rand(B, generator=gen) < cfg.flip_prob
    if f.any():
        x[f], y[f] = flip(x[f]), flip(y[f])
    std = torch.rand(B, 1, 1, 1, generator=gen) * cfg.noise_std_max
    std = std * (torch.rand(B, 1, 1, 1, generator=gen) < cfg.noise_prob)
    noise = torch.randn(x[..., :2].shape, generator=gen) * std
    x[..., :2] += noise
    # Confidence falls with the joint's displacement, as a detector's heat-map peak would.
    mag = torch.linalg.vector_norm(noise, dim=-1)
    x[..., 2] = x[..., 2] * (1 - mag / (4 * cfg.noise_std_max + 1e-9)).clamp(0.2, 1.0)
    drop = torch.rand(x.shape[:3], generator=gen) < cfg.drop_prob
    x[drop] = 0.0
    return x, y
