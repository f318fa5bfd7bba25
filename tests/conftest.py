"""Shared fixtures.

``small_h36m``: a small synthetic Human3.6M-format set (subjects S1, S9, S11;
actions Reach, Walk, Sit; two 2-second takes each; with detections), written
once per test session to a temporary folder. Tests must not modify it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from hdt_service.data.h36m import Dataset2D, Positions3D
from hdt_service.skeleton.camera import CameraRig


@dataclass(frozen=True)
class SmallH36M:
    """Paths of the written files and the arrays they hold (17-joint 3D, world metres)."""

    root: Path
    data_3d: Path
    data_2d: Path
    data_2d_det: Path
    cameras: Path
    positions_3d: Positions3D
    dataset_2d: Dataset2D
    detections: Dataset2D
    rig: CameraRig
    subjects: tuple[str, ...]
    actions: tuple[str, ...]


@pytest.fixture(scope="session")
def small_h36m(tmp_path_factory: pytest.TempPathFactory) -> SmallH36M:
    from hdt_service.data import synth as sy

    subjects, actions = ("S1", "S9", "S11"), ("Reach", "Walk", "Sit")
    data = sy.synthesize(subjects=subjects, seed=7, seconds_per_action=2.0, actions=actions, takes=2,
                         detections=True)
    root = tmp_path_factory.mktemp("small_h36m")
    data.write(root, preview=False)
    assert data.detections is not None
    return SmallH36M(
        root=root, data_3d=root / sy.FILE_3D, data_2d=root / sy.FILE_2D_GT, data_2d_det=root / sy.FILE_2D_DET,
        cameras=root / sy.FILE_CAMERAS, positions_3d=data.positions_3d, dataset_2d=data.dataset_2d,
        detections=data.detections, rig=data.cameras, subjects=subjects, actions=actions,
    )
