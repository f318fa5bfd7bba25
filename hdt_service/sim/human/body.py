"""The worker's body: H36M-17 joint indices, skeleton validation and the capsule colliders.

Eight capsules (torso, head, and upper arm, forearm and hand per side) hang on
an H36M-17 skeleton ``(17, 3)`` world metres; :func:`skeleton_capsules` gives
their segments and :data:`HUMAN_RADII` their radii.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hdt_service.sim.human.errors import HumanModelError
from hdt_service.skeleton.layouts import H36M17

J = {name: i for i, name in enumerate(H36M17.joints)}

# (name, from joint, to joint, radius m); a hand capsule extends its forearm by HAND_LENGTH_M
CAPSULE_SPECS: tuple[tuple[str, int, int, float], ...] = (
    ("torso", J["pelvis"], J["thorax"], 0.13),
    ("head", J["neck"], J["head"], 0.10),
    ("l_upper_arm", J["l_shoulder"], J["l_elbow"], 0.05),
    ("l_forearm", J["l_elbow"], J["l_wrist"], 0.04),
    ("l_hand", J["l_wrist"], J["l_wrist"], 0.045),
    ("r_upper_arm", J["r_shoulder"], J["r_elbow"], 0.05),
    ("r_forearm", J["r_elbow"], J["r_wrist"], 0.04),
    ("r_hand", J["r_wrist"], J["r_wrist"], 0.045),
)
HAND_LENGTH_M = 0.08
HUMAN_CAPSULE_NAMES = tuple(c[0] for c in CAPSULE_SPECS)
HUMAN_RADII = np.array([c[3] for c in CAPSULE_SPECS])
"""Radius of every human capsule, metres, in :data:`HUMAN_CAPSULE_NAMES` order."""
_A = np.array([c[1] for c in CAPSULE_SPECS])
_B = np.array([c[2] for c in CAPSULE_SPECS])
_HANDS = np.array([4, 7])
_ELBOW_OF_HAND = np.array([J["l_elbow"], J["r_elbow"]])


def check_skeleton(joints: np.ndarray, where: str = "skeleton") -> np.ndarray:
    """Validate a ``(17, 3)`` finite skeleton (metres) and return it as float64."""
    a = np.asarray(joints, dtype=np.float64)
    if a.shape != (17, 3):
        raise HumanModelError(f"{where}: expected (17, 3) H36M-17 joints, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise HumanModelError(f"{where}: contains NaN or infinity")
    return a


@njit(cache=True)
def _skeleton_capsules(joints, idx_a, idx_b, hands, elbows, hand_length):  # pragma: no cover - compiled
    n = idx_a.shape[0]
    seg = np.empty((n, 2, 3))
    for k in range(n):
        seg[k, 0] = joints[idx_a[k]]
        seg[k, 1] = joints[idx_b[k]]
    for h in range(hands.shape[0]):
        k = hands[h]
        fore = joints[idx_a[k]] - joints[elbows[h]]
        nrm = max(np.sqrt(np.sum(fore * fore)), 1e-9)
        seg[k, 1] = seg[k, 1] + fore / nrm * hand_length
    return seg


def capsule_speeds(previous: np.ndarray, current: np.ndarray, dt: float) -> np.ndarray:
    """The fastest point of each capsule ``(8,)`` m/s between two skeletons ``(17, 3)`` world metres ``dt`` s apart.

    A capsule's axis is a straight segment between its two end points (a hand's far end lies
    ``HAND_LENGTH_M`` past the wrist), and every point of it moves by the interpolation of its ends'
    displacements, so the faster end bounds the whole capsule: exact, where a bound from the joints'
    speeds alone would have to allow for the forearm's rotation.
    """
    if dt <= 0:
        raise ValueError(f"dt must be > 0 s, got {dt}")
    return capsule_speeds_between(skeleton_capsules(previous), skeleton_capsules(current), dt)


def capsule_speeds_between(previous: np.ndarray, current: np.ndarray, dt: float) -> np.ndarray:
    """:func:`capsule_speeds` from the two skeletons' :func:`skeleton_capsules` ``(8, 2, 3)`` (already at hand)."""
    return _end_speeds(np.ascontiguousarray(previous, dtype=np.float64),
                       np.ascontiguousarray(current, dtype=np.float64), float(dt))


@njit(cache=True)
def _end_speeds(previous, current, dt):  # pragma: no cover - compiled
    # (x^2 + z^2) + y^2: the order numpy's einsum sums three squares in, so results match it bit for bit
    n = current.shape[0]
    out = np.empty(n)
    for k in range(n):
        best = 0.0
        for e in range(2):
            dx = current[k, e, 0] - previous[k, e, 0]
            dy = current[k, e, 1] - previous[k, e, 1]
            dz = current[k, e, 2] - previous[k, e, 2]
            v = np.sqrt((dx * dx + dz * dz) + dy * dy)
            if e == 0 or v > best:
                best = v
        out[k] = best / dt
    return out


def skeleton_capsules(joints: np.ndarray) -> np.ndarray:
    """Capsule segments ``(8, 2, 3)`` world metres for an H36M-17 skeleton ``(17, 3)`` (radii: HUMAN_RADII).

    Hand capsules extend the forearm direction by ``HAND_LENGTH_M`` past the wrist.
    """
    return _skeleton_capsules(np.ascontiguousarray(joints, dtype=np.float64), _A, _B, _HANDS, _ELBOW_OF_HAND,
                              HAND_LENGTH_M)


# The longest each bone (joint to its H36M-17 parent) was, metres, over every frame of the real motion capture in
# ../shared/data (mocap_h36m, mocap_h36m_more and its hdm05, hrc_motions: CMU, HDM05 and HRC recordings; measured
# 2026-12-25). A bone with an unseen end is taken at least this long: the lifter's guess of that end also sets the
# bone's length, and on the validation subjects an unseen wrist's guessed forearm was often far too short.
BONE_MAX_M = np.array([0.0, 0.107, 0.437, 0.494, 0.107, 0.445, 0.476, 0.274, 0.302, 0.270, 0.162,
                       0.264, 0.323, 0.260, 0.261, 0.323, 0.260])

# The joints each capsule's axis depends on: its two ends, and for a hand its elbow (the direction it extends in).
_CAPSULE_JOINTS: tuple[tuple[int, ...], ...] = tuple(
    (a, b, int(_ELBOW_OF_HAND[list(_HANDS).index(k)])) if k in _HANDS else (a, b)
    for k, (_, a, b, _) in enumerate(CAPSULE_SPECS))


def unseen_capsules(joints: np.ndarray, missing: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Where each capsule of a skeleton with unseen joints can be: ``(anchor (8,) joint index, reach (8,) m)``.

    A capsule whose joints were all seen has reach 0 (anchor -1). For one with an unseen joint (``missing``
    ``(17,)`` bool, a skeleton message's flags: the 2D detector did not see it for longer than perception
    fills), its axis lies within ``reach`` of the seen joint ``anchor``: the seen joint nearest along the body
    tree, reach the longest path of bones (this skeleton's lengths, a bone with an unseen end at least
    :data:`BONE_MAX_M`; a hand adds ``HAND_LENGTH_M``) from it to the capsule's far joint. The lifter puts an
    unseen joint somewhere plausible, but nothing saw it there: a wrist the camera lost may be anywhere its
    forearm reaches from the elbow. No joint seen at all: reach inf.
    """
    j = check_skeleton(joints)
    anchor, reach = np.full(len(CAPSULE_SPECS), -1), np.zeros(len(CAPSULE_SPECS))
    if missing is None or not np.any(missing):
        return anchor, reach
    unseen = np.asarray(missing, dtype=bool)
    if unseen.shape != (17,):
        raise HumanModelError(f"missing flags: expected (17,), got shape {unseen.shape}")
    path = _tree_paths(j, unseen)  # (17, 17) bone-path lengths
    seen = np.flatnonzero(~unseen)
    for k, (_, a, b, _) in enumerate(CAPSULE_SPECS):
        if not unseen[list(_CAPSULE_JOINTS[k])].any():
            continue
        if not len(seen):
            reach[k] = np.inf
            continue
        # a hand's axis runs from its wrist to HAND_LENGTH_M past it, wherever the (maybe unseen) elbow points
        extra = HAND_LENGTH_M if k in _HANDS else 0.0
        need = path[np.ix_(seen, [a, b])].max(axis=1)  # from each seen joint, the farther end of the axis
        best = int(np.argmin(need))
        anchor[k], reach[k] = seen[best], need[best] + extra
    return anchor, reach


def _lowest_common_ancestors(parents: tuple[int, ...]) -> np.ndarray:
    """``(J, J)`` index of the lowest common ancestor of every two joints of a tree given by ``parents``."""
    chains = []
    for c in range(len(parents)):
        chain, n = [], c
        while n >= 0:
            chain.append(n)
            n = parents[n]
        chains.append(chain)
    return np.array([[next(n for n in ca if n in set(cb)) for cb in chains] for ca in chains])


_PARENTS = np.array(H36M17.parents)
_LCA = _lowest_common_ancestors(H36M17.parents)  # the tree is fixed: only the bones' lengths change
assert all(p < c for c, p in enumerate(H36M17.parents)), "_tree_paths sums depths parent first"


def _tree_paths(joints: np.ndarray, unseen: np.ndarray) -> np.ndarray:
    """Lengths ``(17, 17)`` of the bone paths between every two joints of the H36M-17 tree, metres; a bone with
    an ``unseen`` end at least :data:`BONE_MAX_M` long."""
    child = np.flatnonzero(_PARENTS >= 0)
    par = _PARENTS[child]
    bone = np.zeros(17)
    bone[child] = np.linalg.norm(joints[child] - joints[par], axis=1)
    loose = unseen[child] | unseen[par]
    bone[child[loose]] = np.maximum(bone[child[loose]], BONE_MAX_M[child[loose]])
    depth = np.zeros(17)  # bone length from the root; H36M17 lists every parent before its children
    for c, p in zip(child, par, strict=True):
        depth[c] = depth[p] + bone[c]
    return depth[:, None] + depth[None, :] - 2.0 * depth[_LCA]
