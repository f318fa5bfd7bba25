"""Cameras: frames, projection with distortion, calibration data, cameras files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hdt_service.skeleton import Camera, CameraFileError, cameras_for, h36m_cameras, load_cameras, save_cameras
from hdt_service.skeleton.camera import denormalize_screen, normalize_screen


def _camera(**kw) -> Camera:
    base = dict(id="c", res_w=1000, res_h=1000, focal_length=np.array([1000.0, 1000.0]))
    base["center"] = np.array([500.0, 500.0])
    base.update(kw)
    return Camera(**base)


def test_point_on_optical_axis_projects_to_principal_point() -> None:
    cam = _camera(radial=np.array([-0.2, 0.2, 0.01]), tangential=np.array([0.001, -0.002]))
    np.testing.assert_allclose(cam.project(np.array([0.0, 0.0, 3.0])), [500, 500])


def test_pinhole_projection_of_known_point() -> None:
    cam = _camera()
    # x/z = 0.25, y/z = -0.1 -> (500 + 250, 500 - 100)
    np.testing.assert_allclose(cam.project(np.array([0.5, -0.2, 2.0])), [750, 400])


def test_radial_and_tangential_distortion_hand_computed() -> None:
    k = np.array([0.1, 0.01, 0.001])
    p = np.array([0.002, -0.003])
    cam = _camera(radial=k, tangential=p)
    u, v = 0.3, -0.2
    r2 = u * u + v * v
    radial = 1 + k[0] * r2 + k[1] * r2**2 + k[2] * r2**3
    tan = p[0] * u + p[1] * v
    ud = u * (radial + tan) + p[0] * r2
    vd = v * (radial + tan) + p[1] * r2
    np.testing.assert_allclose(cam.project(np.array([u * 4, v * 4, 4.0])), [1000 * ud + 500, 1000 * vd + 500])


def test_points_behind_camera_are_nan() -> None:
    assert np.isnan(_camera().project(np.array([0.0, 0.0, -1.0]))).all()


def test_world_camera_round_trip() -> None:
    cam = h36m_cameras()["S9"][2]
    X = np.random.default_rng(0).normal(size=(10, 17, 3))
    np.testing.assert_allclose(cam.camera_to_world(cam.world_to_camera(X)), X, atol=1e-12)
    np.testing.assert_allclose(cam.world_to_camera(cam.translation), 0.0, atol=1e-12)


def test_builtin_h36m_cameras_look_at_the_capture_volume() -> None:
    rig = h36m_cameras()
    assert set(rig) == {"S1", "S5", "S6", "S7", "S8", "S9", "S11"}
    for cams in rig.values():
        assert [c.id for c in cams] == ["54138969", "55011271", "58860488", "60457274"]
        for cam in cams:
            # a person standing at the world origin is in front of every camera and inside its image
            for point in ([0, 0, 0.1], [0, 0, 1.7]):
                X = cam.world_to_camera(np.array(point, dtype=float))
                assert X[2] > 3.0
                px = cam.project(X)
                assert 0 < px[0] < cam.res_w and 0 < px[1] < cam.res_h


def test_builtin_calibration_numbers() -> None:
    cam = h36m_cameras()["S1"][0]
    np.testing.assert_allclose(cam.focal_length, [1145.0494384765625, 1143.7811279296875])
    np.testing.assert_allclose(cam.translation, [1.8411070556640625, 4.95528466796875, 1.5634454345703125])
    assert cam.res_h == 1002


def test_normalize_screen_matches_videopose3d_convention() -> None:
    px = np.array([[0.0, 0.0], [1000.0, 1002.0], [500.0, 501.0]])
    n = normalize_screen(px, 1000, 1002)
    np.testing.assert_allclose(n[0], [-1.0, -1.002])
    np.testing.assert_allclose(n[1], [1.0, 1.002])
    np.testing.assert_allclose(n[2], [0.0, 0.0])
    np.testing.assert_allclose(denormalize_screen(n, 1000, 1002), px)


def test_normalize_keeps_confidence_channel() -> None:
    n = normalize_screen(np.array([[500.0, 500.0, 0.7]]), 1000, 1000)
    assert n[0, 2] == pytest.approx(0.7)


def test_cameras_file_round_trip(tmp_path) -> None:
    rig = {"S9": h36m_cameras()["S9"]}
    path = tmp_path / "cams.json"
    save_cameras(path, rig, extra={"note": "test"})
    back = load_cameras(path)
    for a, b in zip(rig["S9"], back["S9"], strict=True):
        np.testing.assert_allclose(a.R_world_to_cam, b.R_world_to_cam)
        np.testing.assert_allclose(a.project_world(np.zeros(3)), b.project_world(np.zeros(3)))


def test_cameras_file_ignores_unknown_keys(tmp_path) -> None:
    entry = h36m_cameras()["S1"][0].to_dict() | {"orientation_wxyz": [1, 0, 0, 0], "azimuth": 70}
    path = tmp_path / "cams.json"
    path.write_text(json.dumps({"subjects": {"X": {"cameras": [entry]}}, "units": "metres"}))
    assert load_cameras(path)["X"][0].id == "54138969"


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda e: e.pop("focal_length_px"), "missing key"),
        (lambda e: e.update(center_px=[1, 2, 3]), "center_px must have shape"),
        (lambda e: e.update(R_world_to_cam=[[2, 0, 0], [0, 1, 0], [0, 0, 1]]), "not a rotation"),
        (lambda e: e.update(translation_m=[0, float("nan"), 0]), "NaN"),
        (lambda e: e.update(focal_length_px=[-1, 1]), "positive"),
        (lambda e: e.update(res_w="wide"), "integers"),
    ],
)
def test_malformed_camera_entry_is_refused_with_the_field(tmp_path, mutate, message) -> None:
    entry = h36m_cameras()["S1"][0].to_dict()
    mutate(entry)
    path = tmp_path / "cams.json"
    path.write_text(json.dumps({"subjects": {"S1": {"cameras": [entry]}}}))
    with pytest.raises(CameraFileError, match=message) as e:
        load_cameras(path)
    assert "S1 camera 0" in str(e.value) and str(path) in str(e.value)


def test_not_json_and_missing_file_are_refused(tmp_path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{nope")
    with pytest.raises(CameraFileError, match="not valid JSON"):
        load_cameras(bad)
    with pytest.raises(CameraFileError, match="no such cameras file"):
        load_cameras(tmp_path / "absent.json")
    bad.write_text(json.dumps({"cameras": []}))
    with pytest.raises(CameraFileError, match="'subjects'"):
        load_cameras(bad)


def test_subject_without_cameras_is_a_clear_error() -> None:
    with pytest.raises(CameraFileError, match=r"T07.*built-in Human3\.6M.*--cameras-file"):
        cameras_for("T07")


def test_a_binary_cameras_file_is_an_error_naming_the_file(tmp_path) -> None:
    path = tmp_path / "cams.json"
    path.write_bytes(b"\xfe\xff\x00binary")
    with pytest.raises(CameraFileError, match=r"cams\.json: not a JSON text file"):
        load_cameras(path)


def test_a_folder_given_as_the_cameras_file_is_an_error_naming_it(tmp_path) -> None:
    with pytest.raises(CameraFileError, match=rf"{tmp_path}: cannot read the cameras file"):
        load_cameras(tmp_path)


def test_a_subject_missing_from_a_cameras_file_names_that_file(tmp_path) -> None:
    path = tmp_path / "only_s1.json"
    save_cameras(path, {"S1": cameras_for("S1")})
    with pytest.raises(CameraFileError, match=r"'S9' has no cameras in .*only_s1\.json \(has: \['S1'\]\); add") as e:
        cameras_for("S9", load_cameras(path))
    assert "--cameras-file" not in str(e.value)
