"""Movement primitives for the synthetic human: minimum-jerk tracks, stepping, reach planning.

* :func:`min_jerk` / :func:`keyframes`: point-to-point movements with the
  bell-shaped velocity profile of human reaching (Flash & Hogan 1985).
* :func:`fitts_duration`: movement time growing with distance (Fitts' law).
* :class:`HandPlan`: a timeline of one wrist (rest <-> targets, holds, small
  oscillations for screwing or aligning) built with a time cursor.
* :func:`step_feet`: feet that stay planted and swing to new footprints.
* :func:`torso_for_reach`: forward lean and twist a person adds when a target
  is out of the arm's reach.
* :func:`smooth_noise`: low-frequency random signals (postural sway).

Times in seconds, positions in metres, angles in radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d

from hdt_service.data.body import LEFT, RIGHT, Body, Controls

FPS = 50.0
"""Frame rate of every synthetic clip (Human3.6M's mocap rate)."""


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk position profile on [0, 1]: ``10 t^3 - 15 t^4 + 6 t^5`` (clipped outside)."""
    t = np.clip(tau, 0.0, 1.0)
    return t**3 * (10 - 15 * t + 6 * t * t)


def bump(tau: np.ndarray) -> np.ndarray:
    """Smooth lift profile on [0, 1] peaking at 1 for tau = 0.5, zero value and slope at both ends."""
    t = np.clip(tau, 0.0, 1.0)
    return 16 * t * t * (1 - t) ** 2


def keyframes(t: np.ndarray, times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Piecewise minimum-jerk interpolation: ``(T,)`` times -> ``(T, D)``.

    ``times`` ``(K,)`` non-decreasing, ``values`` ``(K, D)``. Every keyframe is
    reached at rest (zero velocity and acceleration); the value holds before
    the first and after the last keyframe.
    """
    times = np.asarray(times, dtype=float)
    values = np.asarray(values, dtype=float).reshape(len(times), -1)
    if len(times) == 1:
        return np.repeat(values, len(t), axis=0)
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    span = np.maximum(times[i + 1] - times[i], 1e-9)
    s = min_jerk((t - times[i]) / span)[:, None]
    return values[i] + s * (values[i + 1] - values[i])


def fitts_duration(distance: float, body: Body, precision_m: float = 0.02, rng: np.random.Generator | None = None
                   ) -> float:
    """Movement time (s) of a reach of ``distance`` metres to a target of size ``precision_m``."""
    mt = 0.22 + 0.13 * np.log2(1.0 + distance / precision_m)
    if rng is not None:
        mt *= float(np.exp(rng.normal(0.0, 0.1)))
    return float(mt / body.speed)


def smooth_noise(rng: np.random.Generator, n: int, sigma: float, timescale_s: float, dims: int = 1) -> np.ndarray:
    """Gaussian-filtered white noise ``(n, dims)`` with standard deviation ``sigma``."""
    pad = int(4 * timescale_s * FPS) + 1
    w = rng.normal(size=(n + 2 * pad, dims))
    f = gaussian_filter1d(w, timescale_s * FPS, axis=0)[pad:-pad]
    f /= max(float(f.std()), 1e-12)
    return sigma * f


# ------------------------------------------------------------------ hands --


@dataclass
class HandPlan:
    """Timeline of one wrist: keyframes of (x, y, z, weight, swivel) plus additive oscillations.

    ``weight`` 0 = arm at rest (the target is then irrelevant), 1 = wrist on the
    target. Methods append movements at the cursor ``t`` and advance it.
    """

    body: Body
    t: float = 0.0
    times: list[float] = field(default_factory=list)
    keys: list[np.ndarray] = field(default_factory=list)
    wiggles: list[tuple[float, float, np.ndarray, float, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.times.append(0.0)
        self.keys.append(np.zeros(5))

    @property
    def current(self) -> np.ndarray:
        return self.keys[-1]

    def _key(self, dt: float, value: np.ndarray) -> None:
        self.t += dt
        self.times.append(self.t)
        self.keys.append(np.asarray(value, dtype=float))

    def hold(self, dt: float) -> None:
        """Stay still for ``dt`` seconds."""
        self._key(max(dt, 1e-3), self.current.copy())

    def move(self, target: np.ndarray, dt: float, swivel: float = 0.0) -> None:
        """Minimum-jerk movement of the wrist to ``target`` (3,) world metres in ``dt`` s."""
        cur = self.current
        if cur[3] < 1e-6:  # at rest the target is irrelevant: jump it (at weight 0) to the new one
            self._key(0.0, np.array([*target, 0.0, cur[4]]))
        self._key(max(dt, 1e-3), np.array([*target, 1.0, swivel]))

    def rest(self, dt: float) -> None:
        """Return the arm to rest in ``dt`` s."""
        cur = self.current.copy()
        cur[3], cur[4] = 0.0, 0.0
        self._key(max(dt, 1e-3), cur)

    def wiggle(self, dt: float, amp_m: np.ndarray, freq_hz: float, swivel_amp: float) -> None:
        """Small oscillation at the current target for ``dt`` s (screwing: wrist circles + forearm roll)."""
        self.wiggles.append((self.t, self.t + dt, np.asarray(amp_m, dtype=float), freq_hz, swivel_amp))
        self.hold(dt)

    def corrections(self, rng: np.random.Generator, n: int, size_m: float) -> None:
        """``n`` small corrective sub-movements with shrinking size (aligning a part)."""
        base = self.current[:3].copy()
        for k in range(n):
            off = rng.normal(0.0, size_m * 0.6**k, 3) * np.array([1.0, 1.0, 0.4])
            self.move(base + off, fitts_duration(np.linalg.norm(off), self.body, 0.004), swivel=self.current[4])
            self.hold(float(rng.uniform(0.1, 0.3)))
        self.move(base, 0.25 / self.body.speed, swivel=self.current[4])

    def render(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(T, 3)`` targets, ``(T,)`` weights, ``(T,)`` swivel."""
        v = keyframes(t, np.array(self.times), np.stack(self.keys))
        pos, w, swivel = v[:, :3].copy(), v[:, 3].copy(), v[:, 4].copy()
        for t0, t1, amp, f, sw_amp in self.wiggles:
            m = (t >= t0) & (t < t1)
            env = np.sin(np.pi * (t[m] - t0) / (t1 - t0)) ** 2  # fade in/out: no jump in velocity
            ph = 2 * np.pi * f * (t[m] - t0)
            circle = np.column_stack([amp[0] * np.cos(ph), amp[1] * np.sin(ph), amp[2] * np.sin(2 * ph)])
            pos[m] += env[:, None] * circle
            swivel[m] += env * sw_amp * np.sin(ph)
        return pos, w, swivel


def apply_hands(c: Controls, t: np.ndarray, plans: dict[int, HandPlan]) -> None:
    """Render hand plans into ``c`` (sides without a plan stay at rest)."""
    for side, plan in plans.items():
        c.hands[side], c.hand_w[side], c.swivel[side] = plan.render(t)


# ------------------------------------------------------------------- feet --


@dataclass(frozen=True)
class Step:
    """One foot moving from where it is to ``target`` (ankle, world metres) during [t0, t1] s."""

    side: int
    t0: float
    t1: float
    target: np.ndarray
    lift: float = 0.06
    heel_rise: float = 0.0  # ankle rise before lift-off (heel-off in walking), metres
    heel_time: float = 0.0  # how long before t0 the heel starts rising, seconds


def step_feet(t: np.ndarray, initial: np.ndarray, steps: list[Step]) -> np.ndarray:
    """Feet ``(2, T, 3)``: planted between steps, min-jerk swing with a lift bump during steps.

    ``initial`` ``(2, 3)`` ankle positions before the first step of each foot.
    """
    feet = np.repeat(np.asarray(initial, dtype=float)[:, None, :], len(t), axis=1)
    for side in (RIGHT, LEFT):
        pos = feet[side, 0].copy()
        for st in sorted((s for s in steps if s.side == side), key=lambda s: s.t0):
            m = t >= st.t0
            tau = (t[m] - st.t0) / max(st.t1 - st.t0, 1e-3)
            s = min_jerk(tau)[:, None]
            seg = pos + s * (st.target - pos)
            seg[:, 2] += st.lift * bump(tau) + st.heel_rise * (1 - min_jerk(2 * tau))
            feet[side, m] = seg
            if st.heel_rise > 0:
                pre = (t >= st.t0 - st.heel_time) & (t < st.t0)
                feet[side, pre, 2] += st.heel_rise * min_jerk((t[pre] - st.t0 + st.heel_time) / st.heel_time)
            pos = np.asarray(st.target, dtype=float)
    return feet


def footprint(body: Body, xy: np.ndarray, yaw: float, side: int, stance: float = 1.0) -> np.ndarray:
    """Ankle position of foot ``side`` for a body at ``xy`` facing ``yaw`` (stance width factor)."""
    s = 1.0 if side == LEFT else -1.0
    lat = s * stance * (body.hip_half + 0.02)
    return np.array([xy[0] - np.sin(yaw) * lat, xy[1] + np.cos(yaw) * lat, body.ankle_h])


# ------------------------------------------------------------------ torso --


def torso_for_reach(body: Body, c: Controls, grid: int = 48) -> None:
    """Set ``c.lean`` and ``c.twist`` so that the wrist targets come within reach.

    For each frame and hand, the smallest forward lean (over a grid up to the
    limit) that brings the shoulder within 90 % of the arm length of its
    target; the thorax also turns part of the way toward the target. Both are
    weighted by how far the arm is out of rest, and added to what ``c`` had.
    """
    thetas = np.linspace(0.0, np.deg2rad(85.0), grid)
    lean = np.zeros(len(c.yaw))
    twist = np.zeros(len(c.yaw))
    wsum = np.zeros(len(c.yaw))
    cy, sy = np.cos(c.yaw), np.sin(c.yaw)
    for side in (RIGHT, LEFT):
        # The trunk is recruited early in a far reach: weight sqrt(w) leads the hand.
        w = np.sqrt(np.clip(c.hand_w[side], 0.0, 1.0))
        d = c.hands[side] - np.column_stack([c.root_xy, c.pelvis_z])
        fwd = cy * d[:, 0] + sy * d[:, 1]
        lat = -sy * d[:, 0] + cy * d[:, 1]
        s = 1.0 if side == LEFT else -1.0
        # Shoulder position (forward, lateral, up) over lean angles: (T, G).
        sh_f = body.torso * np.sin(thetas)[None, :]
        sh_z = body.torso * np.cos(thetas)[None, :] - body.shoulder_drop
        dist = np.sqrt((fwd[:, None] - sh_f) ** 2 + (lat[:, None] - s * body.shoulder_half) ** 2
                       + (d[:, 2:3] - sh_z) ** 2)
        ok = dist <= 0.9 * body.arm
        first = np.where(ok.any(axis=1), ok.argmax(axis=1), dist.argmin(axis=1))
        lean += w * thetas[first]
        twist += w * np.clip(0.45 * np.arctan2(lat, np.maximum(fwd, 0.05)), -0.6, 0.6)
        wsum += w
    c.lean += gaussian_filter1d(lean / np.maximum(wsum, 1.0), 0.06 * FPS) if len(c.yaw) > 1 else lean
    c.twist += twist / np.maximum(wsum, 1.0)
