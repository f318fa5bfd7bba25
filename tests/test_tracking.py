"""Multi-person tracking (stable ids through crossing, leaving, returning) and the missing-joint filler."""

from __future__ import annotations

import numpy as np
import pytest

from hdt_service.perception.tracking import JointFiller, Tracker, TrackerConfig

MS = 1_000_000
DT = 20 * MS  # 50 Hz


def _figure(x: float, height: float, y_feet: float = 800.0) -> np.ndarray:
    """``(17, 3)`` a stick person of ``height`` pixels standing at ``x`` (confidence 1)."""
    rel = np.array([
        [0.0, 0.5], [-0.07, 0.5], [-0.07, 0.75], [-0.07, 1.0], [0.07, 0.5], [0.07, 0.75], [0.07, 1.0],
        [0.0, 0.37], [0.0, 0.22], [0.0, 0.12], [0.0, 0.03], [0.12, 0.22], [0.16, 0.37], [0.18, 0.5],
        [-0.12, 0.22], [-0.16, 0.37], [-0.18, 0.5],
    ])  # fmt: skip
    p = np.ones((17, 3))
    p[:, 0] = x + rel[:, 0] * height
    p[:, 1] = y_feet - (1.0 - rel[:, 1]) * height
    return p


def _run(tracker: Tracker, frames: list[np.ndarray], t0: int = 0) -> list[dict[str, np.ndarray]]:
    """Per frame: ``{track id: detection}`` of the confirmed tracks."""
    out = []
    for k, people in enumerate(frames):
        upd = tracker.update(t0 + k * DT, np.asarray(people).reshape(-1, 17, 3))
        out.append({tr.id: det for tr, det in upd.matched})
    return out


def test_two_people_crossing_keep_their_ids() -> None:
    # A tall person walking right and a shorter one walking left pass through each other.
    frames = []
    for k in range(60):
        a = _figure(200 + 10 * k, 400)
        b = _figure(800 - 10 * k, 300)
        frames.append(np.stack([a, b] if k % 2 else [b, a]))  # detector order means nothing
    got = _run(Tracker(TrackerConfig(birth_frames=3)), frames)
    assert all(len(g) == 2 for g in got[2:])
    ids = sorted(got[2])
    tall = ids[0] if np.ptp(got[2][ids[0]][:, 1]) > 350 else ids[1]
    for g in got[2:]:
        assert np.ptp(g[tall][:, 1]) == pytest.approx(np.ptp(_figure(0, 400)[:, 1]))  # still the tall one
    assert set(got[-1]) == set(ids)


def test_a_new_person_is_published_only_after_birth_frames_in_a_row() -> None:
    tracker = Tracker(TrackerConfig(birth_frames=3))
    got = _run(tracker, [_figure(300, 400)] * 5)
    assert [len(g) for g in got] == [0, 0, 1, 1, 1]
    assert list(got[2]) == ["0"]


def test_a_flickering_ghost_never_becomes_a_track() -> None:
    person = _figure(300, 400)
    ghost = _figure(900, 150)
    ghost[:, 2] = 0.3
    frames = [np.stack([person, ghost]) if k % 3 == 0 else person[None] for k in range(30)]
    tracker = Tracker(TrackerConfig(birth_frames=3))
    got = _run(tracker, frames)
    assert {tid for g in got for tid in g} == {"0"}


def test_a_fragment_with_too_few_joints_is_ignored() -> None:
    frag = np.zeros((17, 3))
    frag[:3] = _figure(500, 300)[:3]
    upd = Tracker(TrackerConfig(birth_frames=1, min_joints=6)).update(0, frag[None])
    assert upd.ignored == 1 and upd.matched == []


def test_a_person_back_within_the_timeout_keeps_the_id_and_after_it_gets_a_new_one() -> None:
    cfg = TrackerConfig(birth_frames=2, lost_after_s=0.5)
    tracker = Tracker(cfg)
    p = _figure(400, 400)
    got = _run(tracker, [p] * 5)  # frames 0..4
    assert list(got[-1]) == ["0"]
    # gone for 0.3 s (15 empty frames), back at the same place: same id
    got = _run(tracker, [np.zeros((0, 17, 3))] * 15 + [p] * 3, t0=5 * DT)
    assert list(got[-1]) == ["0"]
    # gone for 1 s: the track ends, and the person comes back as track 1 after birth_frames
    ended = []
    for k in range(50):
        ended += tracker.update((23 + k) * DT, np.zeros((0, 17, 3))).ended
    assert [t.id for t in ended] == ["0"]
    got = _run(tracker, [p] * 3, t0=73 * DT)
    assert [list(g) for g in got] == [[], ["1"], ["1"]]


def test_detection_order_does_not_change_the_assignment() -> None:
    a, b = _figure(200, 400), _figure(700, 400)
    t1 = Tracker(TrackerConfig(birth_frames=1))
    t1.update(0, np.stack([a, b]))
    upd = t1.update(DT, np.stack([b + [5, 0, 0], a + [5, 0, 0]]))
    by_id = {tr.id: det for tr, det in upd.matched}
    assert by_id["0"][0, 0] == pytest.approx(a[0, 0] + 5) and by_id["1"][0, 0] == pytest.approx(b[0, 0] + 5)


def test_a_jump_beyond_the_gate_is_a_new_person() -> None:
    tracker = Tracker(TrackerConfig(birth_frames=1, gate=0.5))
    tracker.update(0, _figure(100, 200)[None])
    upd = tracker.update(DT, _figure(900, 200)[None])
    assert [tr.id for tr, _ in upd.matched] == ["1"]


# ------------------------------------------------------------------ filler --
def test_a_missing_joint_is_held_up_to_the_limit_then_reported_missing() -> None:
    filler = JointFiller(fill_limit_s=0.05)  # 2 frames at 50 Hz
    p = _figure(300, 400)
    p[:, 2] = 0.8
    f0 = filler.fill(0, p)
    assert not f0.held.any() and not f0.missing.any()
    gone = p.copy()
    gone[13] = 0.0
    f1, f2, f3 = (filler.fill(k * DT, gone) for k in (1, 2, 3))
    for f in (f1, f2):
        assert f.held[13] and not f.missing[13]
        np.testing.assert_allclose(f.keypoints[13, :2], p[13, :2])
        assert f.keypoints[13, 2] == pytest.approx(0.4)
    assert f3.missing[13] and not f3.held[13] and f3.keypoints[13].tolist() == [0.0, 0.0, 0.0]
    assert f3.missing.sum() == 1
    back = filler.fill(4 * DT, p)  # seen again: observed, the gap is over
    assert not back.missing.any() and not back.held.any()


def test_a_joint_never_seen_is_missing_and_limit_zero_never_holds() -> None:
    p = _figure(300, 400)
    p[5] = 0.0
    assert JointFiller(0.1).fill(0, p).missing[5]
    filler = JointFiller(0.0)
    filler.fill(0, _figure(300, 400))
    q = _figure(300, 400)
    q[5, 2] = 0.01  # below the masking threshold: missing
    f = filler.fill(DT, q)
    assert f.missing[5] and not f.held.any()


def test_irregular_frame_times_do_not_break_a_track() -> None:
    # Frames 1 ms to 200 ms apart while the people move a fixed step per frame: the velocity
    # estimates are wild, and the "stayed where seen" alternative keeps everyone matched.
    rng = np.random.default_rng(0)
    tracker = Tracker(TrackerConfig(birth_frames=2))
    t = 0
    for k in range(300):
        t += int(rng.uniform(0.001, 0.2) * 1e9)
        people = np.stack([_figure(200 + k % 7, 400), _figure(500, 380), _figure(800 - k % 5, 420)])
        upd = tracker.update(t, people)
        if k >= 1:
            assert sorted(tr.id for tr, _ in upd.matched) == ["0", "1", "2"], k
