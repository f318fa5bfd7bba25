"""Procedural reach clips: a standing worker reaching one hand through body-frame targets.

:func:`two_link_elbow` places an elbow for a shoulder-wrist pair (also used by
:class:`~hdt_service.sim.human.models.HMMHuman`); :func:`reach_clip` builds one
minimum-jerk reaching clip and :func:`default_reach_clips` the env's default worker.
"""

from __future__ import annotations

import itertools

import numpy as np
from numba import njit

from hdt_service.sim.human.body import J
from hdt_service.sim.human.placement import FLOOR_Z, FPS_CLIP, place_clip, standing_skeleton


@njit(cache=True)
def _two_link(shoulder, wrist, upper, fore, pole):  # pragma: no cover - compiled
    d = wrist - shoulder
    n = np.sqrt(np.sum(d * d))
    reach = upper + fore - 1e-6
    if n > reach:
        d = d * (reach / n)
        n = reach
        wrist = shoulder + d
    n = max(n, 1e-9)
    u = d / n
    a = (upper * upper - fore * fore + n * n) / (2.0 * n)
    h = np.sqrt(max(upper * upper - a * a, 0.0))
    perp = pole - np.sum(pole * u) * u
    pn = np.sqrt(np.sum(perp * perp))
    perp = perp / pn if pn > 1e-9 else np.array([0.0, 0.0, -1.0])
    return shoulder + a * u + h * perp, wrist


def two_link_elbow(shoulder: np.ndarray, wrist: np.ndarray, upper: float, fore: float,
                   pole: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elbow for a shoulder-wrist pair with bone lengths (metres); the elbow bends towards ``pole``.

    Returns ``(elbow (3,), wrist (3,))``; a wrist out of reach is pulled in to full extension.
    Compiled (numba): the HMM worker calls it twice per env step.
    """
    return _two_link(np.asarray(shoulder, dtype=np.float64), np.asarray(wrist, dtype=np.float64), float(upper),
                     float(fore), np.asarray(pole, dtype=np.float64))


def reach_clip(targets_body: np.ndarray, hand: str = "r", seconds_per_move: float = 2.5, hold_s: float = 1.0,
               fps: float = FPS_CLIP, stature: float = 1.70) -> np.ndarray:
    """A standing worker reaching one hand through ``targets_body (N, 3)`` and back to rest.

    Targets are wrist positions in the body frame (x front, y left, z up, metres
    from the floor under the pelvis). Minimum-jerk moves, then a hold; the other
    arm hangs. Returns ``(T, 17, 3)`` with the floor at z = 0, facing +x, at the origin
    (:func:`place_clip` puts it in the cell). Used for tests and as the default
    worker when no recorded motion is given.
    """
    base = standing_skeleton(stature, np.zeros(2), np.array([1.0, 0.0]), 0.0)
    s, e, w = (J[f"{hand}_shoulder"], J[f"{hand}_elbow"], J[f"{hand}_wrist"])
    upper = float(np.linalg.norm(base[e] - base[s]))
    fore = float(np.linalg.norm(base[w] - base[e]))
    rest = base[w].copy()
    waypoints = [rest, *np.asarray(targets_body, dtype=np.float64), rest]
    frames = []
    n_move, n_hold = max(int(seconds_per_move * fps), 2), int(hold_s * fps)
    side = base[s] - base[J["thorax"]]
    for p0, p1 in itertools.pairwise(waypoints):
        tau = np.linspace(0, 1, n_move, endpoint=False)
        blend = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        for b in np.concatenate([blend, np.ones(n_hold)]):
            sk = base.copy()
            sk[e], sk[w] = two_link_elbow(base[s], p0 + (p1 - p0) * b, upper, fore,
                                          side * 2.0 + np.array([-0.2, 0.0, -1.0]))
            frames.append(sk)
    return np.asarray(frames, dtype=np.float32)


def default_reach_clips(rng: np.random.Generator | None = None, n: int = 4) -> list[np.ndarray]:
    """Procedural reaching clips into the shared workspace (both hands), placed in the cell.

    Reach targets are 0.15-0.35 m in front of the pelvis at bench height, so the
    hands enter the robot's workspace; the worker stands at :data:`HUMAN_STAND_XY`.
    """
    rng = rng or np.random.default_rng(0)
    pelvis_h = 0.53 * 1.70
    clips = []
    for i in range(n):
        hand = "r" if i % 2 == 0 else "l"
        side = -1.0 if hand == "r" else 1.0
        t = np.stack([rng.uniform(0.15, 0.35, 3), side * rng.uniform(0.0, 0.25, 3),
                      -FLOOR_Z + rng.uniform(0.03, 0.15, 3)], axis=1)
        t[:, 2] = np.minimum(t[:, 2], pelvis_h + 0.35)
        clips.append(place_clip(reach_clip(t, hand=hand)))
    return clips
