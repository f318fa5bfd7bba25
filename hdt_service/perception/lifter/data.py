"""Training and evaluation sequences for lifters, from Human3.6M-format folders.

A folder holds ``data_3d_h36m.npz`` (world metres), ``data_2d_h36m_gt.npz``
(pixels) and optionally ``cameras.json`` (else the built-in Human3.6M
calibration). Each subject x action x camera becomes one :class:`Sequence`:
normalised screen 2D in, root-relative camera-frame metres out.

Training sees every clip through the real rig's cameras or through random
virtual cameras (:class:`VirtualCameras`: azimuth all round, elevation,
distance, focal length, principal point, lens distortion), with random bone
lengths and body size (:func:`scale_bones`); 3D-only data (no 2D file) is seen
through virtual cameras only. :func:`augment` then mirrors clips and applies
the detector-noise model (:func:`detector_noise`: jitter, dropped joints,
left/right swaps), and masks missing joints with
:func:`~hdt_service.perception.lifter.masking.mask_missing`, the function every
inference path uses too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hdt_service.data.h36m import check_pairing, load_2d, load_3d
from hdt_service.perception.lifter.masking import mask_missing
from hdt_service.skeleton.camera import Camera, cameras_for, load_cameras, normalize_screen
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
class VirtualCameras:
    """Random virtual cameras around the person (every clip of a batch gets its own camera).

    The camera stands ``distance_m`` from the window's mean pelvis at azimuth uniform over the full
    circle and ``elevation_deg`` above the pelvis height (positive = looking down), aims at the pelvis
    plus up to ``aim_jitter_m`` in each axis, rolls by up to ``roll_deg``; the image is one of
    ``resolutions`` (width, height) pixels with a horizontal field of view in ``fov_deg`` (narrowed
    where the person would not fit), the principal point off-centre by up to ``center_jitter`` of the
    width, and Human3.6M's distortion model with k1, k2 in ``k1``, ``k2`` and p1, p2 within
    ``tangential``.
    """

    distance_m: tuple[float, float] = (2.0, 6.0)
    elevation_deg: tuple[float, float] = (-10.0, 50.0)
    roll_deg: float = 5.0
    aim_jitter_m: float = 0.25
    fov_deg: tuple[float, float] = (40.0, 90.0)
    resolutions: tuple[tuple[int, int], ...] = ((1000, 1000), (1280, 960), (1920, 1080), (1280, 720), (640, 480))
    center_jitter: float = 0.04
    k1: tuple[float, float] = (-0.3, 0.05)
    k2: tuple[float, float] = (-0.05, 0.3)
    tangential: float = 0.002


@dataclass(frozen=True)
class Augment:
    """Augmentation settings (screen units: x spans [-1, 1], so 0.01 ~ 5 px in a 1000 px image).

    Attributes:
        flip_prob: probability of a left/right flip of a clip (2D and 3D together).
        noise_prob: probability that a clip gets 2D jitter.
        noise_std_max: the clip's jitter std is uniform in ``[0, noise_std_max]`` (screen units).
        drop_prob: probability per joint and frame of a dropped detection, in every clip.
        drop_clip_prob: probability that a clip also gets a clip-wide drop rate uniform in ``[0, drop_max]``
            (detectors lose many joints in some stretches: occlusion, motion blur).
        drop_max: see ``drop_clip_prob``.
        swap_prob: probability per frame and limb (arm, leg) that the detector swaps its left and right 2D.
        p_virtual: probability that a clip with real rig views is seen through a virtual camera instead.
        bone_std: std of the per-bone length factor (symmetric left/right), virtual views only.
        body_scale: range of the global body-size factor, virtual views only.
        cameras: the virtual camera distribution.
    """

    flip_prob: float = 0.5
    noise_prob: float = 0.8
    noise_std_max: float = 0.012
    drop_prob: float = 0.03
    drop_clip_prob: float = 0.0
    drop_max: float = 0.3
    swap_prob: float = 0.0
    p_virtual: float = 0.0
    bone_std: float = 0.0
    body_scale: tuple[float, float] = (1.0, 1.0)
    cameras: VirtualCameras = VirtualCameras()


FLIP = torch.as_tensor(H36M17.flip_permutation())
SWAP_LIMBS = (([1, 2, 3], [4, 5, 6]), ([14, 15, 16], [11, 12, 13]))
"""(right, left) joints of the legs and of the arms (H36M-17): what a detector's left/right swap exchanges."""


def flip(x: torch.Tensor) -> torch.Tensor:
    """Mirror ``(..., 17, C)`` poses left/right: negate x, swap the symmetric joints."""
    x = x[..., FLIP, :].clone()
    x[..., 0] = -x[..., 0]
    return x


def detector_noise(frames: np.ndarray, rng: np.random.Generator, jitter: float = 0.0, drop: float = 0.0,
                   swap: float = 0.0) -> np.ndarray:
    """The detector-noise model on ``frames (..., T, 17, 3)`` x, y, confidence (any units; float copy returned).

    * jitter: Gaussian noise of std ``jitter`` (the frames' units) on x and y;
    * drop: each joint of each frame is missed with probability ``drop``, written the OpenPose / COCO way
      (x = y = 0, confidence 0), which :func:`~.masking.mask_missing` then masks;
    * swap: each limb (arm, leg) of each frame has its left and right 2D swapped with probability ``swap``.

    ``hdt eval h36m --noise`` applies it to pixels, :func:`augment` to normalised screen coordinates.
    """
    out = np.array(frames, dtype=np.float32, copy=True)
    if swap > 0:
        for rs, ls in SWAP_LIMBS:
            m = (rng.random(out.shape[:-2]) < swap)[..., None, None]  # (..., T, 1, 1)
            a, b = out[..., rs, :].copy(), out[..., ls, :].copy()
            out[..., rs, :] = np.where(m, b, a)
            out[..., ls, :] = np.where(m, a, b)
    if jitter > 0:
        out[..., :2] += rng.normal(0.0, jitter, out[..., :2].shape).astype(np.float32)
    if drop > 0:
        out[rng.random(out.shape[:-1]) < drop] = 0.0
    return out


def augment(x: torch.Tensor, y: torch.Tensor, cfg: Augment, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Augment a batch: ``x (B, T, 17, 3)`` screen + confidence, ``y (B, T, 17, 3)`` metres.

    Mirroring, per-clip jitter with confidence falling with the displacement, left/right swaps, dropped
    joints (per frame, and clip-wide rates), then :func:`~.masking.mask_missing`, so that a dropped joint
    reaches the network exactly as it does at inference.
    """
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
    rate = torch.full((B, 1, 1), cfg.drop_prob)
    if cfg.drop_clip_prob > 0:
        clip_rate = torch.rand(B, 1, 1, generator=gen) * cfg.drop_max
        rate = torch.maximum(rate, clip_rate * (torch.rand(B, 1, 1, generator=gen) < cfg.drop_clip_prob))
    drop = torch.rand(x.shape[:3], generator=gen) < rate
    x[drop] = 0.0  # the OpenPose / COCO way (x = y = 0, confidence 0); mask_missing below does the rest
    xn = x.numpy()
    if cfg.swap_prob > 0:
        rng = np.random.default_rng(int(torch.randint(0, 2**62, (1,), generator=gen)))
        xn = detector_noise(xn, rng, swap=cfg.swap_prob)
    return torch.from_numpy(mask_missing(xn)), y


# ----------------------------------------------------------------- training clips with 3D --


@dataclass(frozen=True)
class Clip:
    """One clip for training: its world 3D and the fixed camera views it was recorded with (if any).

    Attributes:
        subject, action: where it comes from.
        world: ``(T, 17, 3)`` float32 world metres, z up (Human3.6M / hdt world).
        views: the real rig's views of this clip (:class:`Sequence`, same length); empty for 3D-only
            data (such as ``hrc_motions``), which is seen through virtual cameras only.
        source: index of the data source (for per-source sampling weights).
    """

    subject: str
    action: str
    world: np.ndarray
    views: tuple[Sequence, ...]
    source: int = 0


def load_clips(folder: str | Path, subjects: list[str], source: int = 0) -> list[Clip]:
    """Clips of ``subjects`` in a Human3.6M-format folder; a folder without a 2D file gives 3D-only clips."""
    folder = Path(folder)
    p3 = folder / "data_3d_h36m.npz"
    if not p3.is_file():
        raise FileNotFoundError(f"{p3}: missing (a Human3.6M-format folder needs data_3d_h36m.npz)")
    d3 = load_3d(p3)
    for s in subjects:
        if s not in d3:
            raise ValueError(f"{p3}: subject {s} not found (has {sorted(d3)})")
    views: dict[tuple[str, str], list[Sequence]] = {}
    if (folder / "data_2d_h36m_gt.npz").is_file():
        for seq in load_sequences(folder, subjects):
            views.setdefault((seq.subject, seq.action), []).append(seq)
    return [Clip(s, a, np.asarray(d3[s][a], dtype=np.float32), tuple(views.get((s, a), ())), source)
            for s in subjects for a in sorted(d3[s])]


def look_at(centre: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """``(3, 3)`` R_world_to_cam of a camera at ``centre`` looking at ``target`` (world z up).

    Camera axes as everywhere in hdt: x right, y down, z forward; ``roll`` (radians) turns the image
    about the optical axis.
    """
    f = np.asarray(target, dtype=np.float64) - np.asarray(centre, dtype=np.float64)
    f /= np.linalg.norm(f)
    up = np.array([0.0, 0.0, 1.0])
    r = np.cross(f, up)
    if np.linalg.norm(r) < 1e-6:  # looking straight up or down: any right-hand side will do
        r = np.cross(f, np.array([0.0, 1.0, 0.0]))
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    c, s = np.cos(roll), np.sin(roll)
    return np.stack([c * r + s * d, -s * r + c * d, f])


def random_camera(world: np.ndarray, vc: VirtualCameras, rng: np.random.Generator) -> Camera:
    """A random :class:`Camera` (see :class:`VirtualCameras`) that sees ``world (T, 17, 3)`` in front of it."""
    root = world[:, 0].mean(axis=0).astype(np.float64)
    az = rng.uniform(0, 2 * np.pi)
    el = np.deg2rad(rng.uniform(*vc.elevation_deg))
    dist = rng.uniform(*vc.distance_m)
    direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    centre = root + dist * direction
    target = root + rng.uniform(-vc.aim_jitter_m, vc.aim_jitter_m, 3)
    R = look_at(centre, target, np.deg2rad(rng.uniform(-vc.roll_deg, vc.roll_deg)))
    # The person moves within the window: push the camera back until every joint is >= 1 m in front.
    zmin = float(((world.reshape(-1, 3) - centre) @ R[2]).min())
    if zmin < 1.0:
        centre = centre - (1.0 - zmin) * R[2]
    w, h = vc.resolutions[rng.integers(len(vc.resolutions))]
    # Focal length from the field of view, capped so that a 2 m tall person fits the image height.
    f_wide = w / 2 / np.tan(np.deg2rad(vc.fov_deg[1]) / 2)
    f_narrow = w / 2 / np.tan(np.deg2rad(vc.fov_deg[0]) / 2)
    f_fit = h / 2 * dist / 1.2
    f = rng.uniform(f_wide, max(f_wide, min(f_narrow, f_fit)))
    cx = w / 2 + rng.uniform(-vc.center_jitter, vc.center_jitter) * w
    cy = h / 2 + rng.uniform(-vc.center_jitter, vc.center_jitter) * w
    return Camera(id="virtual", res_w=int(w), res_h=int(h), focal_length=np.array([f, f]),
                  center=np.array([cx, cy]),
                  radial=np.array([rng.uniform(*vc.k1), rng.uniform(*vc.k2), 0.0]),
                  tangential=rng.uniform(-vc.tangential, vc.tangential, 2), R_world_to_cam=R,
                  translation=centre)


def view_through(camera: Camera, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lifter input and target of ``world (T, 17, 3)`` seen by ``camera``.

    Returns ``(inputs, targets)``: ``(T, 17, 3)`` float32 normalised screen x, y + confidence 1 (the
    distorted projection), and root-relative camera-frame metres.
    """
    cam_xyz = camera.world_to_camera(world)
    px = camera.project(cam_xyz)
    inp = normalize_screen(px, camera.res_w, camera.res_h)
    inp = np.concatenate([inp, np.ones_like(inp[..., :1])], -1).astype(np.float32)
    return inp, (cam_xyz - cam_xyz[:, :1]).astype(np.float32)


def scale_bones(world: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """``world (T, 17, 3)`` with each bone (parent -> joint) ``scales[joint]`` times as long.

    The pelvis stays where it is and every joint moves with its parent, so the skeleton stays
    connected and keeps its joint angles; ``scales[0]`` (the pelvis has no bone) is ignored.
    """
    out = np.empty_like(world)
    out[:, 0] = world[:, 0]
    for j in range(1, 17):  # H36M-17 parents come before their children
        p = H36M17.parents[j]
        out[:, j] = out[:, p] + (world[:, j] - world[:, p]) * scales[j]
    return out


def random_bone_scales(rng: np.random.Generator, bone_std: float, global_range: tuple[float, float]) -> np.ndarray:
    """``(17,)`` bone-length factors: one global body size times a per-bone factor, the same left and right."""
    per = np.clip(1 + bone_std * rng.standard_normal(17), 1 - 3 * bone_std, 1 + 3 * bone_std)
    per = (per + per[FLIP.numpy()]) / 2  # a body is (about) symmetric
    return (per * rng.uniform(*global_range)).astype(np.float32)


@dataclass(frozen=True)
class ClipWindows:
    """Training windows over clips with 3D: each window seen through a real rig camera or a virtual one.

    ``sample`` draws windows by source weight (``weights[clip.source]``), then uniformly within the
    source; a clip with real views is seen through one of them with probability ``1 - p_virtual``.
    """

    clips: list[Clip]
    index: np.ndarray  # (N, 2) clip index, start
    length: int
    weights: tuple[float, ...]

    @classmethod
    def build(cls, clips: list[Clip], length: int, stride: int, weights: tuple[float, ...] | None = None
              ) -> ClipWindows:
        idx = []
        for i, c in enumerate(clips):
            T = c.world.shape[0]
            idx += [(i, st) for st in range(0, max(1, T - length + 1), stride)]
        if not idx:
            raise ValueError("no training windows: no clips")
        n_src = max(c.source for c in clips) + 1
        return cls(clips, np.asarray(idx, dtype=np.int64), length, tuple(weights or (1.0,) * n_src))

    def __len__(self) -> int:
        return len(self.index)

    @property
    def frames(self) -> int:
        return int(sum(c.world.shape[0] for c in self.clips))

    def sample_rows(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` window rows: a source by weight, then a window of it uniformly."""
        src = np.array([self.clips[i].source for i in self.index[:, 0]])
        present = sorted(set(src.tolist()))
        w = np.array([self.weights[s] if s < len(self.weights) else 1.0 for s in present], dtype=np.float64)
        picks = rng.choice(len(present), size=n, p=w / w.sum())
        by_src = {s: np.flatnonzero(src == s) for s in present}
        return np.array([rng.choice(by_src[present[k]]) for k in picks], dtype=np.int64)

    def batch(self, rows: np.ndarray, aug: Augment, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, length, 17, 3)`` inputs and targets: real rig views or virtual cameras, bones scaled."""
        xs, ys = [], []
        for i, st in self.index[rows]:
            c = self.clips[i]
            sl = np.minimum(np.arange(st, st + self.length), c.world.shape[0] - 1)
            if c.views and (aug.p_virtual == 0 or rng.random() >= aug.p_virtual):
                v = c.views[rng.integers(len(c.views))]
                xs.append(v.inputs[sl])
                ys.append(v.targets[sl])
                continue
            world = c.world[sl]
            if aug.bone_std > 0 or aug.body_scale != (1.0, 1.0):
                world = scale_bones(world, random_bone_scales(rng, aug.bone_std, aug.body_scale))
            x, y = view_through(random_camera(world, aug.cameras, rng), world)
            xs.append(x)
            ys.append(y)
        return torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(ys))
