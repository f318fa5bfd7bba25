"""Action generators of the synthetic human: bench work, walking, turning, sitting, bending, idling.

Each generator ``(body, rng, duration_s, extent) -> Controls`` plans a
purposeful movement sequence for one clip in a local frame (subject near the
origin, facing +x at the start); :mod:`hdt_service.data.synth` places the
clip in the capture volume. ``extent`` (<= 1) shrinks how far the subject
travels, used when a clip does not fit all cameras' views.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from hdt_service.data.body import LEFT, RIGHT, Body, Controls
from hdt_service.data.motion import (
    FPS,
    HandPlan,
    Step,
    apply_hands,
    bump,
    fitts_duration,
    footprint,
    keyframes,
    min_jerk,
    smooth_noise,
    step_feet,
    torso_for_reach,
)

Generator = Callable[[Body, np.random.Generator, float, float], Controls]


def _frames(duration_s: float) -> tuple[int, np.ndarray]:
    n = max(round(duration_s * FPS), 2)
    return n, np.arange(n) / FPS


def _breathe_and_sway(c: Controls, rng: np.random.Generator, sway_m: float) -> None:
    """Postural sway of the pelvis (random, slow) and breathing (thorax flexion at 0.2-0.33 Hz)."""
    n = len(c.yaw)
    c.root_xy += smooth_noise(rng, n, sway_m, 0.7, 2)
    f = rng.uniform(0.2, 0.33)
    c.lean += np.deg2rad(0.8) * np.sin(2 * np.pi * f * np.arange(n) / FPS + rng.uniform(0, 2 * np.pi))


def _sync(plans: dict[int, HandPlan]) -> None:
    """Let the hand that is ahead in time wait for the other (bimanual steps start together)."""
    t = max(p.t for p in plans.values())
    for p in plans.values():
        if p.t < t:
            p.hold(t - p.t)


def _gaze_from_hands(c: Controls, t: np.ndarray, plans: dict[int, HandPlan], default: np.ndarray) -> None:
    """Eyes lead the hand: look at the wrist targets 0.3 s ahead, else at ``default``."""
    num = 0.3 * np.asarray(default, dtype=float)[None, :].repeat(len(t), 0)
    den = np.full(len(t), 0.3)
    for p in plans.values():
        pos, w, _ = p.render(t + 0.3)
        num += w[:, None] * pos
        den += w
    c.gaze = num / den[:, None]


# ------------------------------------------------------------ bench work --


@dataclass(frozen=True)
class Bench:
    """A workbench in front of the subject (local frame): front edge, top height, robot side."""

    edge_x: float
    top_z: float
    robot_side: int
    scale: float  # reach scale: subject height / 1.75 m (a small person gets a bench laid out closer)

    @classmethod
    def sample(cls, body: Body, rng: np.random.Generator) -> Bench:
        k = body.height / 1.75
        return cls(edge_x=float(k * rng.uniform(0.2, 0.28)), top_z=float(body.height * rng.uniform(0.5, 0.56)),
                   robot_side=int(rng.integers(2)), scale=k)

    def point(self, rng: np.random.Generator, y: tuple[float, float] = (-0.42, 0.42), depth: float = 0.32,
              lift: tuple[float, float] = (0.03, 0.08)) -> np.ndarray:
        """A random wrist target above the bench top; ``y`` and ``depth`` in metres for a 1.75 m person."""
        k = self.scale
        return np.array([self.edge_x + k * rng.uniform(0.04, depth), k * rng.uniform(*y),
                         self.top_z + rng.uniform(*lift)])

    @property
    def fixture(self) -> np.ndarray:
        """Where parts are assembled: centre of the bench, close to the body."""
        return np.array([self.edge_x + 0.12 * self.scale, 0.0, self.top_z + 0.06])

    def handover(self, rng: np.random.Generator) -> np.ndarray:
        s = 1.0 if self.robot_side == LEFT else -1.0
        k = self.scale
        return np.array([self.edge_x + k * rng.uniform(0.05, 0.2), s * k * rng.uniform(0.42, 0.55),
                         self.top_z + rng.uniform(0.15, 0.35)])


def _dominant(body: Body) -> int:
    return LEFT if body.left_handed else RIGHT


def _hand_for(body: Body, y: float) -> int:
    """The dominant hand unless the target is well on the other side."""
    dom = _dominant(body)
    s = 1.0 if dom == LEFT else -1.0
    return dom if s * y > -0.12 else 1 - dom


def _reach(p: HandPlan, target: np.ndarray, rng: np.random.Generator, precision: float = 0.02,
           swivel: float = 0.0) -> None:
    dist = float(np.linalg.norm(target - p.current[:3])) if p.current[3] > 0.5 else 0.45
    p.move(target, fitts_duration(dist, p.body, precision, rng), swivel=swivel)


def _task_reach(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan]) -> None:
    tgt = bench.point(rng)
    p = plans[_hand_for(body, tgt[1])]
    _reach(p, tgt, rng)
    p.hold(rng.uniform(0.15, 0.5))
    if rng.random() < 0.4:  # touch a second point before returning
        tgt2 = bench.point(rng, y=(tgt[1] - 0.2, tgt[1] + 0.2))
        _reach(p, tgt2, rng)
        p.hold(rng.uniform(0.15, 0.4))
    p.rest(fitts_duration(0.4, body, 0.05, rng))
    p.hold(rng.uniform(0.2, 1.0))


def _task_pick(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan]) -> None:
    """Pick a part from a bin at the side and bring it to the fixture."""
    dom = _dominant(body)
    s = 1.0 if dom == LEFT else -1.0
    k = bench.scale
    bin_pt = np.array([bench.edge_x + k * rng.uniform(0.12, 0.28), s * k * rng.uniform(0.3, 0.42), bench.top_z + 0.1])
    p = plans[dom]
    _reach(p, bin_pt, rng, 0.06)
    p.move(bin_pt - [0, 0, rng.uniform(0.04, 0.08)], 0.35 / body.speed)  # down into the bin
    p.hold(rng.uniform(0.2, 0.5))  # grasp
    p.move(bin_pt + [0, 0, 0.05], 0.4 / body.speed)
    _reach(p, bench.fixture + rng.normal(0, 0.02, 3), rng, 0.01)
    p.hold(rng.uniform(0.3, 0.7))  # release
    p.rest(fitts_duration(0.35, body, 0.05, rng))
    p.hold(rng.uniform(0.2, 0.8))


def _task_place(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan]) -> None:
    """Take a finished part from the fixture and place it precisely into a tray slot."""
    k = bench.scale
    slot_y = k * rng.choice([-0.38, -0.29, -0.2, 0.2, 0.29, 0.38])
    slot = np.array([bench.edge_x + k * rng.choice([0.14, 0.21, 0.28]), slot_y, bench.top_z + 0.04])
    p = plans[_hand_for(body, slot_y)]
    _reach(p, bench.fixture, rng, 0.02)
    p.hold(rng.uniform(0.2, 0.4))
    p.move(bench.fixture + [0, 0, 0.08], 0.35 / body.speed)
    _reach(p, slot + [0, 0, 0.05], rng, 0.01)
    p.move(slot, 0.4 / body.speed)  # lower into the slot
    p.hold(rng.uniform(0.2, 0.4))
    p.rest(fitts_duration(0.35, body, 0.05, rng))
    p.hold(rng.uniform(0.2, 0.8))


def _task_align(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan]) -> None:
    """Steady the workpiece with one hand, align a part on it with the other (corrective sub-movements)."""
    dom = _dominant(body)
    s = 1.0 if dom == LEFT else -1.0
    _reach(plans[1 - dom], bench.fixture + [0, -s * 0.12, 0], rng, 0.03)
    _sync(plans)
    p = plans[dom]
    _reach(p, bench.fixture + [0.02, s * 0.05, 0.05], rng, 0.01)
    p.corrections(rng, int(rng.integers(3, 6)), 0.02)
    p.hold(rng.uniform(0.2, 0.5))
    _sync(plans)
    for h in plans.values():
        h.rest(fitts_duration(0.3, body, 0.05, rng))
    _sync(plans)
    plans[dom].hold(rng.uniform(0.3, 1.0))
    _sync(plans)


def _task_screw(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan]) -> None:
    """Hold the part with one hand; drive one or two screws with the other (wrist circles, forearm roll)."""
    dom = _dominant(body)
    s = 1.0 if dom == LEFT else -1.0
    _reach(plans[1 - dom], bench.fixture + [0, -s * 0.1, 0.0], rng, 0.03)
    _sync(plans)
    p = plans[dom]
    for _ in range(int(rng.integers(1, 3))):
        screw = bench.fixture + [rng.uniform(-0.04, 0.06), s * rng.uniform(0.02, 0.08), 0.07]
        _reach(p, screw, rng, 0.005, swivel=0.2)
        # Turning a screwdriver is forearm roll: with joint centres only, the wrist makes millimetre
        # circles and the elbow swivels a little.
        p.wiggle(rng.uniform(1.5, 3.5), np.array([0.006, 0.006, 0.003]), rng.uniform(1.5, 2.5) * body.speed, 0.12)
        p.hold(rng.uniform(0.1, 0.3))
    _sync(plans)
    for h in plans.values():
        h.rest(fitts_duration(0.3, body, 0.05, rng))
    _sync(plans)
    plans[dom].hold(rng.uniform(0.3, 1.0))
    _sync(plans)


def _task_handover(body: Body, rng: np.random.Generator, bench: Bench, plans: dict[int, HandPlan]) -> None:
    """Hand a part to the robot at its side point, or take one from it and put it on the bench."""
    p = plans[bench.robot_side]
    hand_pt = bench.handover(rng)
    part = bench.point(rng, y=(-0.2, 0.2), depth=0.3)
    if rng.random() < 0.6:  # give
        _reach(p, part, rng, 0.03)
        p.hold(rng.uniform(0.2, 0.4))
        _reach(p, hand_pt, rng, 0.05)
        p.hold(rng.uniform(0.5, 1.2))  # the robot takes it
    else:  # receive
        _reach(p, hand_pt, rng, 0.05)
        p.hold(rng.uniform(0.6, 1.4))
        _reach(p, part, rng, 0.03)
        p.hold(rng.uniform(0.2, 0.4))
    p.rest(fitts_duration(0.4, body, 0.05, rng))
    p.hold(rng.uniform(0.3, 1.0))


BenchTask = Callable[[Body, np.random.Generator, Bench, dict[int, HandPlan]], None]


def _bench_generator(task: BenchTask) -> Generator:
    def generate(body: Body, rng: np.random.Generator, duration_s: float, extent: float) -> Controls:
        n, t = _frames(duration_s)
        c = Controls.standing(body, n)
        bench = Bench.sample(body, rng)
        plans = {RIGHT: HandPlan(body), LEFT: HandPlan(body)}
        for p in plans.values():
            p.hold(rng.uniform(0.2, 0.8))
        while min(p.t for p in plans.values()) < duration_s:
            task(body, rng, bench, plans)
            _sync(plans)
        apply_hands(c, t, plans)
        _gaze_from_hands(c, t, plans, bench.fixture)
        torso_for_reach(body, c)
        # Hip strategy: the pelvis shifts back as the torso leans, and toward the reaching side.
        lat = sum(c.hand_w[h] * c.hands[h, :, 1] for h in (RIGHT, LEFT))
        c.root_xy[:, 0] -= 0.06 * np.sin(c.lean)
        c.root_xy[:, 1] += np.clip(0.08 * lat, -0.04, 0.04)
        c.pelvis_roll += -0.5 * np.clip(0.08 * lat, -0.04, 0.04)
        _breathe_and_sway(c, rng, 0.005)
        return c

    return generate


# --------------------------------------------------------------- walking --


def _ellipse_path(rng: np.random.Generator, extent: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed walking loop: dense points ``(M, 2)`` and their cumulative arc length ``(M,)``."""
    a, b = extent * rng.uniform(1.0, 1.5), extent * rng.uniform(0.6, 1.0)
    direction = rng.choice([-1.0, 1.0])
    u = np.linspace(0, 2 * np.pi, 2000)
    pts = np.column_stack([a * np.cos(direction * u), b * np.sin(direction * u)])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    return pts, arc


def _walk(body: Body, rng: np.random.Generator, duration_s: float, extent: float) -> Controls:
    """Continuous walking around a loop with a gait cycle: planted feet, swing, pelvis vault, arm swing."""
    pad = 3.0  # simulate before and after the clip so feet are mid-gait at its edges
    n_all, t_all = _frames(duration_s + 2 * pad)
    v = np.sqrt(body.speed) * rng.uniform(0.95, 1.25) * (1.0 + smooth_noise(rng, n_all, 0.06, 1.5)[:, 0])
    pts, arc = _ellipse_path(rng, extent)
    s = (np.cumsum(v) / FPS + rng.uniform(0, arc[-1])) % arc[-1]
    root = np.column_stack([np.interp(s, arc, pts[:, 0]), np.interp(s, arc, pts[:, 1])])
    vel = np.gradient(root, 1 / FPS, axis=0)
    yaw = np.unwrap(np.arctan2(vel[:, 1], vel[:, 0]))
    step_len = 0.34 * body.height * (v / 1.3) ** 0.5
    phase = np.cumsum(v / step_len) / FPS + rng.uniform(0, 2)  # in steps; a cycle is 2 steps
    c = Controls.standing(body, n_all)
    c.root_xy, c.yaw = root, yaw
    steps = []
    for k in range(int(np.floor(phase[0])) - 2, int(np.ceil(phase[-1])) + 2):
        side = k % 2
        # Swing over 40 % of the cycle (0.8 step); the foot lands where the pelvis will pass half a step later.
        t_heel, t0, t1, t_mid = np.interp([k - 0.5, k, k + 0.8, k + 1.3], phase, t_all, left=-1.0, right=1e9)
        if t_heel < 0 or t1 >= t_all[-1]:
            continue
        i = min(round(t_mid * FPS), n_all - 1)
        steps.append(Step(side, float(t0), float(t1), footprint(body, root[i], float(yaw[i]), side, 0.7),
                          lift=0.04 + 0.02 * rng.random(), heel_rise=0.09, heel_time=float(t0 - t_heel)))
    first = {st.side: st for st in reversed(steps)}
    init = np.stack([footprint(body, root[int(first[h].t0 * FPS)], float(yaw[int(first[h].t0 * FPS)]), h, 0.7)
                     for h in (RIGHT, LEFT)])
    # Before its first step each foot stands where the body was a stride earlier.
    for h in (RIGHT, LEFT):
        back = np.array([np.cos(yaw[0]), np.sin(yaw[0]), 0.0]) * float(step_len[0])
        init[h] -= back
    c.feet = step_feet(t_all, init, steps)
    c.pelvis_z[:] = body.stand_pelvis_z + 0.01  # the legs' reach lowers it at double support (vault)
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], 1)
    rel = np.einsum("stk,tk->st", c.feet[..., :2] - root[None], fwd)  # foot ahead of pelvis, (2, T)
    # Arms swing with the opposite leg, as a pendulum: smoothed, not following the fast foot swing.
    arm = gaussian_filter1d(rel, 0.12 * FPS, axis=1)
    c.swing[RIGHT], c.swing[LEFT] = 0.35 * arm[LEFT], 0.35 * arm[RIGHT]
    c.pelvis_yaw = 0.25 * (rel[RIGHT] - rel[LEFT])  # right leg forward -> pelvis turns left
    c.twist = -0.5 * c.pelvis_yaw  # thorax counter-rotates
    c.root_xy += 0.02 * np.cos(np.pi * phase)[:, None] * np.stack([-np.sin(yaw), np.cos(yaw)], 1)
    c.lean += np.deg2rad(rng.uniform(3.0, 8.0))
    ahead = root + 3.0 * fwd
    c.gaze = np.column_stack([ahead, np.full(n_all, 0.8 * body.height)])
    keep = slice(int(pad * FPS), int(pad * FPS) + round(duration_s * FPS))
    return _crop(c, keep)


def _crop(c: Controls, keep: slice) -> Controls:
    out = {}
    for name, arr in vars(c).items():
        out[name] = arr[:, keep] if name in ("feet", "hands", "hand_w", "swing", "swivel") else arr[keep]
    return Controls(**out)


# --------------------------------------------------------------- turning --


def _turn_steps(body: Body, t0: float, t1: float, root: np.ndarray, yaw: np.ndarray, angle: float) -> list[Step]:
    """Steps spread over a turn by ``angle``, led by the foot on the turning side; each lands under the new heading."""
    n_steps = int(np.clip(round(abs(angle) / 0.7) + 1, 2, 5))
    lead = LEFT if angle > 0 else RIGHT
    dur = (t1 - t0) / (0.6 * n_steps + 0.4)
    steps = []
    for k in range(n_steps):
        a = t0 + 0.6 * k * dur
        b = a + dur
        i = min(int(b * FPS), len(yaw) - 1)
        side = lead if k % 2 == 0 else 1 - lead
        steps.append(Step(side, a, b, footprint(body, root[i], float(yaw[i]), side), lift=0.035))
    return steps


def _turn(body: Body, rng: np.random.Generator, duration_s: float, extent: float) -> Controls:
    """Turning on the spot by 60-180 degrees, with stepping, head leading the turn."""
    n, t = _frames(duration_s)
    c = Controls.standing(body, n)
    times, yaws, xys, turns = [0.0], [0.0], [np.zeros(2)], []
    tc = rng.uniform(0.5, 1.5)
    while tc < duration_s:
        d = rng.choice([-1, 1]) * rng.uniform(np.deg2rad(60), np.pi)
        dur = (0.9 + 0.5 * abs(d)) / body.speed
        xy = np.clip(xys[-1] + rng.normal(0, 0.12 * extent, 2), -0.3 * extent, 0.3 * extent)
        times += [tc, tc + dur]
        yaws += [yaws[-1], yaws[-1] + d]
        xys += [xys[-1], xy]
        turns.append((tc, tc + dur, float(d)))
        tc += dur + rng.uniform(0.8, 2.5)
    kf = keyframes(t, np.array(times), np.column_stack([yaws, np.stack(xys)]))
    c.yaw, c.root_xy = kf[:, 0], kf[:, 1:]
    steps = []
    for a, b, angle in turns:
        steps += _turn_steps(body, a, b, c.root_xy, c.yaw, angle)
    init = np.stack([footprint(body, c.root_xy[0], 0.0, h) for h in (RIGHT, LEFT)])
    c.feet = step_feet(t, init, steps)
    lead_yaw = keyframes(t + 0.35, np.array(times), np.array(yaws)[:, None])[:, 0]
    c.gaze = np.column_stack([c.root_xy + 3.0 * np.stack([np.cos(lead_yaw), np.sin(lead_yaw)], 1),
                              np.full(n, 0.85 * body.height)])
    # Head and thorax lead the pelvis into the turn.
    c.twist = np.clip(0.5 * (lead_yaw - c.yaw), -0.4, 0.4)
    _breathe_and_sway(c, rng, 0.004)
    return c


# --------------------------------------------------------------- sitting --


def _sit(body: Body, rng: np.random.Generator, duration_s: float, extent: float) -> Controls:
    """Sitting down on a chair behind the subject and standing up again, hands to the thighs while seated."""
    n, t = _frames(duration_s)
    c = Controls.standing(body, n)
    knee = np.deg2rad(rng.uniform(80, 100))
    seat_x = -body.thigh * np.sin(knee) + 0.03
    seat_z = body.ankle_h + body.shank * 0.97 + 0.02
    x = np.zeros(n)
    z = np.full(n, body.stand_pelvis_z)
    lean = np.zeros(n)
    seated = np.zeros(n)
    tc = rng.uniform(0.8, 2.0)
    while tc < duration_s:
        for down in (True, False):
            dur = rng.uniform(1.6, 2.4) / body.speed
            tau = (t - tc) / dur
            m = tau >= 0
            # Down: hips travel back first, then drop; up: trunk flexes first (momentum), then rise.
            sx, sz = (min_jerk(tau / 0.8), min_jerk((tau - 0.2) / 0.8)) if down else \
                (min_jerk((tau - 0.25) / 0.75), min_jerk((tau - 0.2) / 0.8))
            a, b = (0.0, 1.0) if down else (1.0, 0.0)
            x[m] = seat_x * (a + (b - a) * sx[m])
            z[m] = body.stand_pelvis_z + (seat_z - body.stand_pelvis_z) * (a + (b - a) * sz[m])
            peak = rng.uniform(0.55, 0.8)
            lean[m] = 0.15 * (a + (b - a) * min_jerk(tau[m])) + peak * bump(tau[m] / (0.9 if down else 0.8))
            seated[m] = a + (b - a) * min_jerk(tau[m])
            tc += dur + (rng.uniform(1.5, 3.5) if down else rng.uniform(1.0, 2.5))
            if tc >= duration_s:
                break
    c.root_xy[:, 0] = x
    c.pelvis_z = z
    c.lean = lean
    for h, s in ((RIGHT, -1.0), (LEFT, 1.0)):  # hands onto the thighs
        thigh_pt = np.column_stack([x + 0.6 * body.thigh, np.full(n, s * (body.hip_half + 0.03)),
                                    z + 0.1])
        c.hands[h] = thigh_pt
        c.hand_w[h] = 0.9 * seated
    c.gaze = np.column_stack([np.full(n, 3.0), np.zeros(n), 0.6 * z + 0.5 * body.height])
    _breathe_and_sway(c, rng, 0.003)
    return c


# --------------------------------------------------------------- bending --


def _bend(body: Body, rng: np.random.Generator, duration_s: float, extent: float) -> Controls:
    """Bending to pick objects from the floor (stoop or squat mix), carrying them up and putting them back."""
    n, t = _frames(duration_s)
    c = Controls.standing(body, n)
    plans = {RIGHT: HandPlan(body), LEFT: HandPlan(body)}
    squat_keys = [(0.0, 0.0)]
    dom = _dominant(body)
    tc = rng.uniform(0.5, 1.5)
    for p in plans.values():
        p.hold(tc)
    while tc < duration_s:
        q = rng.uniform(0.1, 0.8)  # squat share of this pick
        obj = np.array([rng.uniform(0.35, 0.55), rng.uniform(-0.25, 0.25), rng.uniform(0.06, 0.15)])
        both = rng.random() < 0.35
        hands = [RIGHT, LEFT] if both else [dom]
        down = rng.uniform(1.1, 1.7) / body.speed
        for h in hands:
            off = np.array([0, (0.12 if h == LEFT else -0.12) if both else 0.0, 0])
            plans[h].move(obj + off, down)
            plans[h].hold(rng.uniform(0.3, 0.7))
        _sync(plans)
        squat_keys += [(tc, 0.0), (tc + down, q)]
        t_up = plans[dom].t
        up = rng.uniform(1.1, 1.6) / body.speed
        carry = np.array([0.28, 0.0, 0.55 * body.height])
        for h in hands:
            off = np.array([0, (0.1 if h == LEFT else -0.1) if both else 0.0, 0])
            plans[h].move(carry + off, up)
            plans[h].hold(rng.uniform(0.6, 1.5))
            plans[h].rest(0.6 / body.speed)
        _sync(plans)
        squat_keys += [(t_up, q), (t_up + up, 0.0)]
        for p in plans.values():
            p.hold(rng.uniform(0.5, 1.5))
        _sync(plans)
        tc = plans[dom].t
    apply_hands(c, t, plans)
    sk = np.array(squat_keys)
    q = keyframes(t, sk[:, 0], sk[:, 1:])[:, 0]
    c.pelvis_z = body.stand_pelvis_z - q * 0.35 * body.leg
    c.root_xy[:, 0] = -0.12 * q
    torso_for_reach(body, c)
    c.root_xy[:, 0] -= 0.1 * np.sin(c.lean) * (1 - q)  # stooping pushes the hips back
    _gaze_from_hands(c, t, plans, np.array([1.5, 0.0, 0.0]))
    _breathe_and_sway(c, rng, 0.004)
    return c


# ---------------------------------------------------------------- idling --


def _idle(body: Body, rng: np.random.Generator, duration_s: float, extent: float) -> Controls:
    """Standing: sway, weight shifts with small foot adjustments, looking around, a few idle gestures."""
    n, t = _frames(duration_s)
    c = Controls.standing(body, n)
    plans = {RIGHT: HandPlan(body), LEFT: HandPlan(body)}
    gestures = ("clasp", "hips", "face", "watch", "none", "none")
    while min(p.t for p in plans.values()) < duration_s:
        g = gestures[int(rng.integers(len(gestures)))]
        hold = rng.uniform(1.5, 4.0)
        move = rng.uniform(0.6, 1.0) / body.speed
        if g == "clasp":
            for h in plans:
                plans[h].move(np.array([0.2, 0.02 if h == LEFT else -0.02, 0.5 * body.height]), move)
        elif g == "hips":
            for h in plans:
                s = 1.0 if h == LEFT else -1.0
                plans[h].move(np.array([0.0, s * (body.hip_half + 0.1), body.stand_pelvis_z + 0.05]), move)
        elif g in ("face", "watch"):
            # The hand comes up in front of the body first, then to the chin or the eyes' line:
            # a straight line from the hip would sweep the folding elbow round at high speed.
            h = _dominant(body) if g == "face" else LEFT
            s = 1.0 if h == LEFT else -1.0
            via = np.array([0.25, s * 0.1, 0.62 * body.height])
            goal = np.array([0.17, 0.0, 0.86 * body.height]) if g == "face" else \
                np.array([0.28, 0.02, 0.68 * body.height])
            plans[h].move(via, 0.6 * move)
            plans[h].move(goal, 0.7 * move)
            plans[h].hold(hold)
            plans[h].move(via, 0.7 * move)  # and back down the same way
        _sync(plans)
        for p in plans.values():
            p.hold(hold)
            if p.current[3] > 0.5:
                p.rest(move)
        _sync(plans)
    apply_hands(c, t, plans)
    # Weight shifts (pelvis over one leg for a while) and looking around.
    k_t, k_v, k_g = [0.0], [[0.0]], [[3.0, 0.0]]
    tc = 0.0
    while tc < duration_s:
        dur = rng.uniform(0.6, 1.2)
        k_t += [tc + dur, tc + dur + rng.uniform(1.0, 4.0)]
        shift = rng.uniform(-0.05, 0.05)
        k_v += [[shift], [shift]]
        ang = rng.uniform(-1.0, 1.0)
        g = [3.0 * np.cos(ang), 3.0 * np.sin(ang)]
        k_g += [g, g]
        tc = k_t[-1]
    c.root_xy[:, 1] = keyframes(t, np.array(k_t), np.array(k_v))[:, 0]
    c.pelvis_roll = -2.0 * c.root_xy[:, 1]  # hip drops on the unloaded side
    look = keyframes(t, np.array(k_t) - 0.2, np.array(k_g))
    c.gaze = np.column_stack([look, np.full(n, body.height * rng.uniform(0.7, 0.95))])
    c.twist = np.clip(0.3 * np.arctan2(look[:, 1], look[:, 0]), -0.3, 0.3)
    torso_for_reach(body, c)
    _breathe_and_sway(c, rng, 0.008)
    return c


ACTIONS: dict[str, Generator] = {
    "Reach": _bench_generator(_task_reach),
    "Pick": _bench_generator(_task_pick),
    "Place": _bench_generator(_task_place),
    "Align": _bench_generator(_task_align),
    "Screw": _bench_generator(_task_screw),
    "Handover": _bench_generator(_task_handover),
    "Walk": _walk,
    "Turn": _turn,
    "Sit": _sit,
    "Bend": _bend,
    "Idle": _idle,
}
"""Action groups (VideoPose3D-style names; takes are ``"Walk"``, ``"Walk 1"``, ...)."""

BENCH_ACTIONS = ("Reach", "Pick", "Place", "Align", "Screw", "Handover")
"""The actions done standing at the bench (hand speeds stay below ~2 m/s)."""
