"""Tiny Human3.6M-format data for the lifter tests (a swaying, arm-waving stick figure; no real data)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hdt_service.data.h36m import Dataset2D, save_2d, save_3d
from hdt_service.skeleton.camera import cameras_for

# H36M-17 rest pose, world metres (z up), pelvis at the origin of the capture floor + 0.95 m.
REST = np.array([
    [0, 0, 0.95], [-0.12, 0, 0.95], [-0.12, 0, 0.5], [-0.12, 0, 0.08], [0.12, 0, 0.95], [0.12, 0, 0.5],
    [0.12, 0, 0.08], [0, 0, 1.2], [0, 0, 1.45], [0, 0.02, 1.55], [0, 0, 1.7], [0.18, 0, 1.42], [0.2, 0, 1.15],
    [0.22, 0, 0.9], [-0.18, 0, 1.42], [-0.2, 0, 1.15], [-0.22, 0, 0.9],
], dtype=np.float64)


def motion(T: int, phase: float) -> np.ndarray:
    """``(T, 17, 3)`` world metres: body yaw sway and waving forearms."""
    t = np.arange(T) / 50.0
    out = np.repeat(REST[None], T, axis=0)
    for side, (elbow, wrist) in enumerate(((12, 13), (15, 16))):
        a = 1.2 * np.sin(2 * np.pi * 0.7 * t + phase + side)
        out[:, wrist, 1] = out[:, elbow, 1] + 0.25 * np.sin(a)
        out[:, wrist, 2] = out[:, elbow, 2] - 0.25 * np.cos(a)
    yaw = 0.6 * np.sin(2 * np.pi * 0.3 * t + phase)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.stack([np.stack([c, -s, 0 * c], -1), np.stack([s, c, 0 * c], -1),
                  np.stack([0 * c, 0 * c, 1 + 0 * c], -1)], -2)
    return np.einsum("tij,tkj->tki", R, out)


def write_tiny_set(folder: Path, subjects: tuple[str, ...] = ("S1", "S9"), T: int = 60) -> Path:
    """Write ``data_3d_h36m.npz`` + ``data_2d_h36m_gt.npz`` (built-in Human3.6M cameras) into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    pos3d, pos2d = {}, {}
    for i, s in enumerate(subjects):
        pos3d[s], pos2d[s] = {}, {}
        for j, action in enumerate(("Wave", "Sway 1")):
            joints = motion(T + 7 * j, phase=0.5 * i + j).astype(np.float32)
            pos3d[s][action] = joints
            pos2d[s][action] = [c.project_world(joints).astype(np.float32) for c in cameras_for(s)]
    save_3d(folder / "data_3d_h36m.npz", pos3d)
    save_2d(folder / "data_2d_h36m_gt.npz", Dataset2D(positions=pos2d))
    return folder
