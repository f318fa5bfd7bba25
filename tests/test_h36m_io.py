"""Human3.6M-format npz IO: round trips and every validation error path."""

from __future__ import annotations

import numpy as np
import pytest

from hdt_service.data.h36m import (
    Dataset2D,
    H36MFormatError,
    check_pairing,
    load_2d,
    load_3d,
    load_world_motion,
    save_2d,
    save_3d,
)
from hdt_service.skeleton import h36m17_to_32


def _obj(d) -> np.ndarray:
    a = np.empty((), dtype=object)
    a[()] = d
    return a


def _clip(frames: int = 6, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(frames, 17, 3)).astype(np.float32)


def test_3d_round_trip_32_joints(tmp_path) -> None:
    data = {"S1": {"Walking 1": _clip()}, "S9": {"Sitting": _clip(4, 1)}}
    save_3d(tmp_path / "d3.npz", data)
    raw = np.load(tmp_path / "d3.npz", allow_pickle=True)["positions_3d"].item()
    assert raw["S1"]["Walking 1"].shape == (6, 32, 3) and raw["S1"]["Walking 1"].dtype == np.float32
    back = load_3d(tmp_path / "d3.npz")
    np.testing.assert_array_equal(back["S1"]["Walking 1"], data["S1"]["Walking 1"])
    np.testing.assert_array_equal(back["S9"]["Sitting"], data["S9"]["Sitting"])


def test_3d_accepts_17_joint_files(tmp_path) -> None:
    np.savez(tmp_path / "p.npz", positions_3d=_obj({"S9": {"A": _clip()}}))
    assert load_3d(tmp_path / "p.npz")["S9"]["A"].shape == (6, 17, 3)


def test_3d_reads_videopose3d_32_joint_layout(tmp_path) -> None:
    x17 = _clip()
    np.savez(tmp_path / "p.npz", positions_3d=_obj({"S1": {"A": h36m17_to_32(x17)}}))
    np.testing.assert_array_equal(load_3d(tmp_path / "p.npz")["S1"]["A"], x17)


def test_2d_round_trip_with_confidence(tmp_path) -> None:
    views = [np.concatenate([_clip(5, i)[..., :2] * 100, np.full((5, 17, 1), 0.8, np.float32)], -1) for i in range(4)]
    ds = Dataset2D(positions={"S1": {"Walking": views}})
    save_2d(tmp_path / "d2.npz", ds)
    back = load_2d(tmp_path / "d2.npz")
    assert back.has_confidence
    assert back.metadata["keypoints_symmetry"] == [[4, 5, 6, 11, 12, 13], [1, 2, 3, 14, 15, 16]]
    for a, b in zip(views, back.positions["S1"]["Walking"], strict=True):
        np.testing.assert_array_equal(a, b)


def test_2d_without_metadata_gets_the_default(tmp_path) -> None:
    np.savez(tmp_path / "d2.npz", positions_2d=_obj({"S1": {"A": [_clip()[..., :2]]}}))
    assert load_2d(tmp_path / "d2.npz").metadata["num_joints"] == 17


def test_detections_may_mark_missing_joints_with_nan_and_zero_confidence(tmp_path) -> None:
    v = np.concatenate([_clip()[..., :2], np.ones((6, 17, 1), np.float32)], -1)
    v[2, 5, :2] = np.nan
    v[2, 5, 2] = 0.0
    np.savez(tmp_path / "d2.npz", positions_2d=_obj({"S1": {"A": [v]}}))
    assert np.isnan(load_2d(tmp_path / "d2.npz").positions["S1"]["A"][0][2, 5, 0])


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        ({"S1": {"Walk": np.zeros((5, 16, 3))}}, r"subject S1, action 'Walk'.*\(T, 17 or 32, 3\).*\(5, 16, 3\)"),
        ({"S1": {"Walk": np.zeros((0, 17, 3))}}, "no frames"),
        ({"S1": {"Walk": np.array([["a"]])}}, "numeric"),
        ({"S1": [1, 2]}, "subject S1: expected a dict of actions"),
        ({}, "no subjects"),
    ],
)
def test_malformed_3d_is_refused_naming_where(tmp_path, payload, message) -> None:
    path = tmp_path / "bad.npz"
    np.savez(path, positions_3d=_obj(payload))
    with pytest.raises(H36MFormatError, match=message) as e:
        load_3d(path)
    assert str(path) in str(e.value)


def test_nan_in_3d_names_frame_and_joint(tmp_path) -> None:
    x = _clip()
    x[3, 13, 1] = np.nan
    np.savez(tmp_path / "bad.npz", positions_3d=_obj({"S11": {"Eating": x}}))
    with pytest.raises(H36MFormatError, match="S11, action 'Eating': NaN or infinity at frame 3, joint l_wrist"):
        load_3d(tmp_path / "bad.npz")


def test_missing_key_and_missing_file_and_garbage(tmp_path) -> None:
    np.savez(tmp_path / "other.npz", something=np.zeros(3))
    with pytest.raises(H36MFormatError, match="missing key 'positions_3d'"):
        load_3d(tmp_path / "other.npz")
    with pytest.raises(H36MFormatError, match="no such file"):
        load_3d(tmp_path / "absent.npz")
    (tmp_path / "garbage.npz").write_bytes(b"not a zip at all")
    with pytest.raises(H36MFormatError, match="not a readable npz"):
        load_3d(tmp_path / "garbage.npz")


@pytest.mark.parametrize(
    ("views", "message"),
    [
        ([np.zeros((5, 17, 2)), np.zeros((4, 17, 2))], "cameras disagree on frame count"),
        ([np.zeros((5, 17, 4))], r"camera 0: expected shape \(T, 17, 2 or 3\)"),
        (np.zeros((5, 17, 2)), "list of per-camera arrays"),
        ([np.full((5, 17, 2), np.nan)], "NaN or infinity at frame 0"),
        ([np.concatenate([np.zeros((5, 17, 2)), np.full((5, 17, 1), 1.5)], -1)], r"confidence channel.*\[0, 1\]"),
    ],
)
def test_malformed_2d_is_refused_naming_where(tmp_path, views, message) -> None:
    path = tmp_path / "bad2d.npz"
    np.savez(path, positions_2d=_obj({"S9": {"Phoning 1": views}}))
    with pytest.raises(H36MFormatError, match=message) as e:
        load_2d(path)
    assert "subject S9, action 'Phoning 1'" in str(e.value)


def test_2d_with_other_joint_count_in_metadata_is_refused(tmp_path) -> None:
    positions = _obj({"S1": {"A": [np.zeros((2, 17, 2))]}})
    np.savez(tmp_path / "d.npz", positions_2d=positions, metadata=_obj({"num_joints": 25}))
    with pytest.raises(H36MFormatError, match="num_joints is 25"):
        load_2d(tmp_path / "d.npz")


def test_pairing_check_finds_missing_action_and_short_2d() -> None:
    d3 = {"S9": {"Walk": np.zeros((10, 17, 3)), "Sit": np.zeros((10, 17, 3))}}
    d2 = Dataset2D(positions={"S9": {"Walk": [np.zeros((10, 17, 2))]}})
    with pytest.raises(H36MFormatError, match=r"action 'Sit' is in d3\.npz but has no 2D"):
        check_pairing(d3, d2, ["S9"], "d3.npz", "d2.npz")
    d2.positions["S9"]["Sit"] = [np.zeros((8, 17, 2))]
    with pytest.raises(H36MFormatError, match="8 2D frames but 10 3D frames"):
        check_pairing(d3, d2, ["S9"], "d3.npz", "d2.npz")
    with pytest.raises(H36MFormatError, match="subject S11 not found"):
        check_pairing(d3, d2, ["S11"], "d3.npz", "d2.npz")


def test_a_selected_subject_the_file_lacks_is_an_error_naming_the_ones_it_has(tmp_path) -> None:
    save_3d(tmp_path / "d3.npz", {"S1": {"Walking": _clip()}})
    with pytest.raises(H36MFormatError, match=r"d3\.npz: subject S9 missing \(has \['S1'\]\)"):
        load_3d(tmp_path / "d3.npz", subjects=["S9"])


def _person(frames: int = 8) -> np.ndarray:
    """A person standing, world metres, z up (1.70 m; pelvis to head about 0.6 m)."""
    from hdt_service.sim.human import standing_skeleton

    return np.repeat(standing_skeleton()[None], frames, axis=0).astype(np.float32)


def _lean(clip: np.ndarray, degrees: float) -> np.ndarray:
    """``clip`` bent forward about the pelvis (a rotation about y by ``degrees``)."""
    a = np.radians(degrees)
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    pelvis = clip[:, :1]
    return ((clip - pelvis) @ R.T + pelvis).astype(np.float32)


def test_a_persons_world_motion_in_metres_with_z_up_loads(tmp_path) -> None:
    save_3d(tmp_path / "ok.npz", {"W1": {"Stand": _person(), "Climb": _lean(_person(), 50.0)}})
    assert set(load_world_motion(tmp_path / "ok.npz")["W1"]) == {"Stand", "Climb"}


@pytest.mark.parametrize(("scale", "unit"), [(1000.0, "millimetres"), (100.0, "centimetres"), (0.1, "")])
def test_world_motion_in_other_units_is_refused_naming_the_unit(tmp_path, scale: float, unit: str) -> None:
    save_3d(tmp_path / "w.npz", {"W1": {"Stand": _person() * scale}})
    with pytest.raises(H36MFormatError, match="median pelvis-to-head distance") as e:
        load_world_motion(tmp_path / "w.npz")
    assert "expected 0.25-1.5 m for a person" in str(e.value)
    if unit:
        assert f"({unit}? the file must be in metres)" in str(e.value)


@pytest.mark.parametrize("axes", [[0, 2, 1], [2, 1, 0]])  # y up; x up
def test_world_motion_without_z_up_is_refused(tmp_path, axes: list[int]) -> None:
    save_3d(tmp_path / "w.npz", {"W1": {"Stand": _person()[..., axes]}})
    with pytest.raises(H36MFormatError, match="must have z up"):
        load_world_motion(tmp_path / "w.npz")


def test_upside_down_and_lying_motion_is_refused_but_one_bent_clip_among_others_is_not(tmp_path) -> None:
    save_3d(tmp_path / "flip.npz", {"W1": {"Stand": _person() * np.float32([1, 1, -1])}})
    with pytest.raises(H36MFormatError, match="points along -z"):
        load_world_motion(tmp_path / "flip.npz")
    save_3d(tmp_path / "lying.npz", {"W1": {"Lie": _lean(_person(), 80.0)}})
    with pytest.raises(H36MFormatError, match="must have z up"):
        load_world_motion(tmp_path / "lying.npz")
    save_3d(tmp_path / "mixed.npz", {"W1": {"Crawl": _lean(_person(), 85.0), "Stand": _person(), "Walk": _person()}})
    assert len(load_world_motion(tmp_path / "mixed.npz")["W1"]) == 3  # the file as a whole stands


def test_world_motion_with_subjects_but_no_clips_is_refused(tmp_path) -> None:
    np.savez(tmp_path / "empty.npz", positions_3d=np.array({"W1": {}}, dtype=object))
    with pytest.raises(H36MFormatError, match="no clips"):
        load_world_motion(tmp_path / "empty.npz")
