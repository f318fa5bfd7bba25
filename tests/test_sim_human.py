"""Worker models: capsule body, clip replay, HMM fit and generation, predictability, stop-and-go."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hdt_service.sim.human import (
    HUMAN_CAPSULE_NAMES,
    HUMAN_STAND_XY,
    ClipHuman,
    HMMHuman,
    HMMHumanConfig,
    HumanModelError,
    J,
    LiveHuman,
    StaticHuman,
    WorkerHMM,
    default_reach_clips,
    heading,
    place_clip,
    reach_clip,
    skeleton_capsules,
    standing_skeleton,
    two_link_elbow,
)


@pytest.fixture(scope="module")
def clips():
    rng = np.random.default_rng(0)
    out = []
    for hand in ("r", "l", "r"):
        side = -1.0 if hand == "r" else 1.0
        targets = np.stack([rng.uniform(0.2, 0.35, 2), side * rng.uniform(0.0, 0.2, 2), np.full(2, 0.85)], axis=1)
        out.append(place_clip(reach_clip(targets, hand=hand, seconds_per_move=1.0, hold_s=0.5)))
    return out


@pytest.fixture(scope="module")
def hmm(clips):
    return WorkerHMM.fit(clips, n_states=4, n_iter=15)


def _wrist_speeds(model, steps: int, dt: float = 0.1, seed: int = 0) -> np.ndarray:
    prev = model.reset(np.random.default_rng(seed))
    speeds = []
    for _ in range(steps):
        sk = model.step(dt)
        speeds.append(np.linalg.norm(sk[[J["l_wrist"], J["r_wrist"]]] - prev[[J["l_wrist"], J["r_wrist"]]], axis=1))
        prev = sk
    return np.array(speeds) / dt


def test_capsules_follow_the_limbs():
    sk = standing_skeleton()
    seg = skeleton_capsules(sk)
    assert seg.shape == (len(HUMAN_CAPSULE_NAMES), 2, 3)
    torso = HUMAN_CAPSULE_NAMES.index("torso")
    assert np.allclose(seg[torso], sk[[J["pelvis"], J["thorax"]]])
    hand = HUMAN_CAPSULE_NAMES.index("r_hand")
    assert np.linalg.norm(seg[hand, 1] - seg[hand, 0]) == pytest.approx(0.08)


def test_standing_worker_faces_the_robot():
    sk = standing_skeleton()
    assert np.allclose(heading(sk), [-1.0, 0.0], atol=1e-9)
    assert np.allclose(sk[J["pelvis"], :2], HUMAN_STAND_XY)


def test_place_clip_turns_a_clip_to_face_the_robot():
    clip = reach_clip(np.array([[0.3, -0.1, 0.85]]), seconds_per_move=0.5, hold_s=0.1)
    turned = np.einsum("ij,tkj->tki", np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), clip)
    placed = place_clip(turned + [3.0, 4.0, 0.0])
    assert np.allclose(np.median(heading(placed), axis=0), [-1.0, 0.0], atol=1e-6)
    assert np.allclose(np.median(placed[:, J["pelvis"], :2], axis=0), HUMAN_STAND_XY, atol=1e-6)


def test_place_clip_puts_the_floor_of_a_clip_on_the_cells_from_either_convention():
    from hdt_service.sim.human import FLOOR_Z

    clip = reach_clip(np.array([[0.3, -0.1, 0.85]]), seconds_per_move=0.5, hold_s=0.1)  # floor at z = 0
    in_cell = clip + [0.2, 0.1, FLOOR_Z]  # the same motion recorded in this cell (hdt data from-recording)
    a, b = place_clip(clip), place_clip(in_cell)
    np.testing.assert_allclose(a, b, atol=1e-9)  # not sunk 0.8 m below the cell's floor
    feet = [J["l_ankle"], J["r_ankle"]]
    assert abs(float(a[:, feet, 2].min()) - (float(clip[:, feet, 2].min()) + FLOOR_Z)) < 1e-6


def test_clip_human_interpolates_between_frames():
    clip = np.zeros((3, 17, 3))
    clip[1] += 1.0
    clip[2] += 2.0
    human = ClipHuman([clip], fps=10.0, random_start=False)
    human.reset(np.random.default_rng(0))
    assert np.allclose(human.step(0.05), 0.5)


def test_a_clip_of_the_wrong_shape_is_rejected_with_its_shape():
    with pytest.raises(HumanModelError, match=r"\(5, 3\)"):
        ClipHuman([np.zeros((5, 3))])


def test_a_skeleton_with_nan_is_rejected():
    with pytest.raises(HumanModelError, match="NaN"):
        LiveHuman().set(np.full((17, 3), np.nan), 0)


def test_live_human_is_unknown_until_a_skeleton_arrives():
    live = LiveHuman()
    assert not live.known
    assert np.allclose(live.step(0.1), standing_skeleton())


def test_live_human_reports_the_last_skeleton():
    live = LiveHuman()
    sk = standing_skeleton() + 0.1
    live.set(sk, 123)
    assert live.known and live.t_ns == 123
    assert np.allclose(live.step(0.1), sk)


def test_static_human_never_moves():
    human = StaticHuman()
    first = human.reset(np.random.default_rng(0))
    assert np.array_equal(human.step(1.0), first)


def test_hmm_fit_keeps_only_populated_states(hmm):
    assert 2 <= hmm.n_states <= 4
    assert np.allclose(hmm.transmat.sum(axis=1), 1.0)
    assert np.all(np.sqrt(hmm.covars) < 0.3)  # no empty state with its meaningless initial spread


def test_a_saved_hmm_loads_back_the_same(hmm, tmp_path):
    hmm.save(tmp_path / "w.npz")
    again = WorkerHMM.load(tmp_path / "w.npz")
    assert np.allclose(again.means, hmm.means) and np.allclose(again.transmat, hmm.transmat)


def test_loading_a_non_hmm_file_names_the_file(tmp_path):
    np.savez(tmp_path / "x.npz", foo=1)
    with pytest.raises(HumanModelError, match=r"x\.npz"):
        WorkerHMM.load(tmp_path / "x.npz")


def test_hmm_worker_hands_move_at_10_to_20_cm_per_second(hmm):
    speeds = _wrist_speeds(HMMHuman(hmm, HMMHumanConfig(predictability=0.5)), 600)
    assert speeds.max() <= 0.20 + 1e-9
    moving = speeds.max(axis=1)
    assert (moving > 0.01).mean() > 0.2  # it does move
    # a full step of motion (not the last bit before a target) is at least 10 cm/s
    assert np.percentile(moving[moving > 0.01], 75) >= 0.10 - 1e-9


def test_hmm_worker_hands_reach_towards_the_robot(hmm):
    human = HMMHuman(hmm, HMMHumanConfig(predictability=0.5))
    human.reset(np.random.default_rng(1))
    xs = [human.step(0.1)[[J["l_wrist"], J["r_wrist"]], 0].min() for _ in range(600)]
    assert min(xs) < HUMAN_STAND_XY[0] - 0.15


def _state_sequence(hmm, predictability: float) -> list[int]:
    human = HMMHuman(hmm, HMMHumanConfig(predictability=predictability))
    human.reset(np.random.default_rng(2))
    seq = []
    for _ in range(3000):
        human.step(0.1)
        if not seq or seq[-1] != human._state:
            seq.append(human._state)
    return seq


def _transition_entropy(seq: list[int], k: int) -> float:
    counts = np.zeros((k, k))
    for a, b in itertools.pairwise(seq):
        counts[a, b] += 1
    p = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -np.nansum(np.where(p > 0, p * np.log(p), 0.0), axis=1)
    return float(np.average(h, weights=counts.sum(axis=1) + 1e-9))


def test_habitual_workers_are_more_predictable_than_erratic_ones(hmm):
    habitual = _transition_entropy(_state_sequence(hmm, 1.0), hmm.n_states)
    erratic = _transition_entropy(_state_sequence(hmm, 0.0), hmm.n_states)
    assert habitual < erratic


def test_stop_and_go_worker_pauses_mid_motion(hmm):
    smooth = _wrist_speeds(HMMHuman(hmm, HMMHumanConfig(predictability=0.0)), 1500, seed=3).max(axis=1)
    stop_go = _wrist_speeds(HMMHuman(hmm, HMMHumanConfig(predictability=0.0, stop_and_go=True, pause_rate_hz=1.0)),
                            1500, seed=3).max(axis=1)
    assert (stop_go < 1e-6).mean() > (smooth < 1e-6).mean()


def test_predictability_outside_unit_interval_is_rejected(hmm):
    with pytest.raises(HumanModelError, match="predictability"):
        HMMHuman(hmm, HMMHumanConfig(predictability=1.5))


def test_compiled_capsule_and_joint_speeds_equal_numpys_bit_for_bit():
    from hdt_service.sim.human import capsule_speeds_between
    from hdt_service.sim.state import fastest_joint_speed, joint_speeds

    rng = np.random.default_rng(3)
    for _ in range(200):
        a = standing_skeleton() + rng.normal(0.0, 0.05, (17, 3))
        b = a + rng.normal(0.0, 0.02, (17, 3))
        d = skeleton_capsules(b) - skeleton_capsules(a)
        assert np.array_equal(capsule_speeds_between(skeleton_capsules(a), skeleton_capsules(b), 0.1),
                              np.sqrt(np.einsum("kij,kij->ki", d, d)).max(axis=1) / 0.1)
        assert fastest_joint_speed(a, b, 0.1) == float(joint_speeds(a, b, 0.1).max())


def test_compiled_wrist_move_and_arm_pose_equal_the_numpy_expressions():
    from hdt_service.sim.human.models import _pose_arms, _wrist_move

    rng = np.random.default_rng(4)
    human = HMMHuman(WorkerHMM.fit(default_reach_clips(), n_states=4, n_iter=5))
    for _ in range(200):
        target, wrists = rng.normal(0.0, 0.3, (2, 3)), rng.normal(0.0, 0.3, (2, 3))
        delta = target - wrists
        dist = np.sqrt((delta * delta).sum(axis=1))
        moving, moved = _wrist_move(target, wrists, 0.015)
        assert moving == (dist.max() > 1e-3)
        assert np.array_equal(moved, wrists + delta * (np.minimum(dist, 0.015) / np.maximum(dist, 1e-9))[:, None])
        sk = human.base.copy()
        for i, (s, e, w, upper, fore) in enumerate(human._arm):
            sk[e], sk[w] = two_link_elbow(human.base[s], moved[i], upper, fore, human._poles[i])
        assert np.array_equal(_pose_arms(human.base, moved, human._arm_joints, human._arm_lengths,
                                         human._pole_array), sk)


@pytest.mark.parametrize("predictability", [1.0, 0.7, 0.0])
def test_the_hmm_workers_next_state_is_numpys_choice_from_the_same_stream(hmm, predictability):
    import copy

    worker = HMMHuman(hmm, HMMHumanConfig(predictability=predictability))
    worker.reset(np.random.default_rng(3))
    for _ in range(300):
        clone = copy.deepcopy(worker._rng)
        want = int(clone.choice(hmm.n_states, p=worker.jump[worker._state]))
        worker._advance()
        assert worker._state == want
        # the new segment's draws follow the one uniform the choice drew: the two generators stay in step
        clone.normal(size=6), clone.uniform(), clone.uniform()
        assert clone.random() == copy.deepcopy(worker._rng).random()


def test_an_unseen_joints_capsules_are_spheres_around_the_nearest_seen_joint() -> None:
    from hdt_service.sim.human.body import BONE_MAX_M, CAPSULE_SPECS, HAND_LENGTH_M, unseen_capsules

    j = standing_skeleton()
    names = [c[0] for c in CAPSULE_SPECS]
    # a bone with an unseen end: this skeleton's length, or the longest measured if that is longer
    bone = {n: max(float(np.linalg.norm(j[J[a]] - j[J[b]])), float(BONE_MAX_M[J[b]])) for n, a, b in
            (("fore", "l_elbow", "l_wrist"), ("upper", "l_shoulder", "l_elbow"))}
    assert bone["fore"] > np.linalg.norm(j[J["l_elbow"]] - j[J["l_wrist"]])  # this body's forearm is shorter

    def unseen(*joints: str) -> dict[str, tuple[int, float]]:
        m = np.zeros(17, dtype=bool)
        m[[J[n] for n in joints]] = True
        anchor, reach = unseen_capsules(j, m)
        return {names[k]: (int(anchor[k]), float(reach[k])) for k in range(len(names)) if reach[k] > 0}

    # the wrist: its forearm and hand may be anywhere the forearm reaches from the elbow
    got = unseen("l_wrist")
    assert set(got) == {"l_forearm", "l_hand"}
    assert got["l_forearm"] == (J["l_elbow"], pytest.approx(bone["fore"]))
    assert got["l_hand"] == (J["l_elbow"], pytest.approx(bone["fore"] + HAND_LENGTH_M))
    # the elbow alone: the upper arm hangs from the shoulder, the forearm from the seen wrist, the hand's
    # direction is unknown but it starts at the wrist
    got = unseen("l_elbow")
    assert got["l_upper_arm"] == (J["l_shoulder"], pytest.approx(bone["upper"]))
    assert got["l_forearm"] == (J["l_wrist"], pytest.approx(bone["fore"]))
    assert got["l_hand"] == (J["l_wrist"], pytest.approx(HAND_LENGTH_M))
    assert unseen("l_elbow", "l_wrist")["l_hand"] == (J["l_shoulder"], pytest.approx(
        bone["upper"] + bone["fore"] + HAND_LENGTH_M))
    assert unseen() == {} and unseen_capsules(j, None)[1].sum() == 0.0
    assert set(unseen(*J)) == set(names) and all(r == np.inf for _, r in unseen(*J).values())
    # wherever the unseen forearm points, the hand capsule's axis stays inside its sphere
    anchor, reach = unseen_capsules(j, np.eye(17, dtype=bool)[J["l_wrist"]])
    hand = names.index("l_hand")
    rng = np.random.default_rng(0)
    for _ in range(50):
        d = rng.normal(size=3)
        moved = j.copy()
        moved[J["l_wrist"]] = j[J["l_elbow"]] + bone["fore"] * d / np.linalg.norm(d)
        axis = skeleton_capsules(moved)[hand]
        assert np.linalg.norm(axis - j[anchor[hand]], axis=1).max() <= reach[hand] + 1e-9
    with pytest.raises(HumanModelError, match="missing flags"):
        unseen_capsules(j, np.ones(5, dtype=bool))
