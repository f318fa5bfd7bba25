"""Joint layouts: names, kinematic parents and left/right symmetry.

The canonical layout of hdt is H36M-17 (the 17 of Human3.6M's 32 joints that
VideoPose3D and MotionBERT keep). Every other layout converts *to* it with
:mod:`hdt_service.skeleton.convert`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Layout:
    """A joint layout.

    Attributes:
        name: short identifier (``"h36m"``, ``"coco17"``, ...).
        joints: joint names in index order.
        parents: parent index per joint, ``-1`` for the root.
        left: indices of left-side joints, paired element-wise with ``right``.
        right: indices of right-side joints.
    """

    name: str
    joints: tuple[str, ...]
    parents: tuple[int, ...]
    left: tuple[int, ...]
    right: tuple[int, ...]
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.parents) != len(self.joints):
            raise ValueError(f"{self.name}: {len(self.parents)} parents for {len(self.joints)} joints")
        if len(self.left) != len(self.right):
            raise ValueError(f"{self.name}: left/right symmetry lists differ in length")
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(self.joints)})

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    def index(self, name: str) -> int:
        """Index of joint ``name``; ``KeyError`` naming the layout if absent."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"layout {self.name!r} has no joint {name!r}") from None

    def bones(self) -> list[tuple[int, int]]:
        """(parent, child) pairs, for drawing and bone-length statistics."""
        return [(p, c) for c, p in enumerate(self.parents) if p >= 0]

    def flip_permutation(self) -> np.ndarray:
        """Permutation that swaps left and right joints (for flip augmentation)."""
        perm = np.arange(self.num_joints)
        perm[list(self.left)] = self.right
        perm[list(self.right)] = self.left
        return perm


H36M17 = Layout(
    name="h36m",
    joints=(
        "pelvis", "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle",
        "spine", "thorax", "neck", "head",
        "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist",
    ),
    parents=(-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 8, 11, 12, 8, 14, 15),
    left=(4, 5, 6, 11, 12, 13),
    right=(1, 2, 3, 14, 15, 16),
)
"""H36M-17: 0 pelvis ... 16 r_wrist (see DESIGN.md). Joint 9 is 'neck/nose'."""

H36M32_TO_17: tuple[int, ...] = (0, 1, 2, 3, 6, 7, 8, 12, 13, 14, 15, 17, 18, 19, 25, 26, 27)
"""Indices of the 17 kept joints in Human3.6M's raw 32-joint arrays."""

H36M32 = Layout(
    name="h36m32",
    joints=(
        "hip", "r_up_leg", "r_leg", "r_foot", "r_toe_base", "r_toe_site",
        "l_up_leg", "l_leg", "l_foot", "l_toe_base", "l_toe_site",
        "spine", "spine1", "neck", "head", "head_site",
        "l_shoulder_anchor", "l_arm", "l_fore_arm", "l_hand", "l_hand_thumb", "l_thumb_site",
        "l_wrist_end", "l_wrist_site",
        "r_shoulder_anchor", "r_arm", "r_fore_arm", "r_hand", "r_hand_thumb", "r_thumb_site",
        "r_wrist_end", "r_wrist_site",
    ),
    parents=(-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 0, 11, 12, 13, 14, 12,
             16, 17, 18, 19, 20, 19, 22, 12, 24, 25, 26, 27, 28, 27, 30),
    left=(6, 7, 8, 9, 10, 16, 17, 18, 19, 20, 21, 22, 23),
    right=(1, 2, 3, 4, 5, 24, 25, 26, 27, 28, 29, 30, 31),
)
"""Human3.6M's raw 32-joint layout (as in VideoPose3D's ``h36m_skeleton``)."""

COCO17 = Layout(
    name="coco17",
    joints=(
        "nose", "l_eye", "r_eye", "l_ear", "r_ear", "l_shoulder", "r_shoulder",
        "l_elbow", "r_elbow", "l_wrist", "r_wrist", "l_hip", "r_hip",
        "l_knee", "r_knee", "l_ankle", "r_ankle",
    ),
    parents=(-1, 0, 0, 1, 2, 0, 0, 5, 6, 7, 8, 5, 6, 11, 12, 13, 14),
    left=(1, 3, 5, 7, 9, 11, 13, 15),
    right=(2, 4, 6, 8, 10, 12, 14, 16),
)

BODY25 = Layout(
    name="body25",
    joints=(
        "nose", "neck", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow",
        "l_wrist", "mid_hip", "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee",
        "l_ankle", "r_eye", "l_eye", "r_ear", "l_ear", "l_big_toe", "l_small_toe",
        "l_heel", "r_big_toe", "r_small_toe", "r_heel",
    ),
    parents=(1, 8, 1, 2, 3, 1, 5, 6, -1, 8, 9, 10, 8, 12, 13, 0, 0, 15, 16, 14, 19, 14, 11, 22, 11),
    left=(5, 6, 7, 12, 13, 14, 16, 18, 19, 20, 21),
    right=(2, 3, 4, 9, 10, 11, 15, 17, 22, 23, 24),
)
"""OpenPose BODY_25 (``--model_pose BODY_25``, OpenPose's default)."""

COCO18 = Layout(
    name="coco18",
    joints=(
        "nose", "neck", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow",
        "l_wrist", "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle",
        "r_eye", "l_eye", "r_ear", "l_ear",
    ),
    parents=(1, -1, 1, 2, 3, 1, 5, 6, 1, 8, 9, 1, 11, 12, 0, 0, 14, 15),
    left=(5, 6, 7, 11, 12, 13, 15, 17),
    right=(2, 3, 4, 8, 9, 10, 14, 16),
)
"""OpenPose COCO-18 (``--model_pose COCO``): COCO-17 plus a neck joint, OpenPose order."""

LAYOUTS: dict[str, Layout] = {lay.name: lay for lay in (H36M17, H36M32, COCO17, BODY25, COCO18)}


def get_layout(name: str) -> Layout:
    """Layout by name; the error lists the known names."""
    try:
        return LAYOUTS[name.lower()]
    except KeyError:
        raise KeyError(f"unknown layout {name!r}; known: {sorted(LAYOUTS)}") from None
