"""``hdt eval h36m``: metric values, VideoPose3D aggregation, report layout and every error path."""

from __future__ import annotations

import json
from collections import defaultdict

import numpy as np
import pytest
from typer.testing import CliRunner

from hdt_service.cli import app
from hdt_service.data.h36m import save_3d
from hdt_service.eval import h36m as ev
from hdt_service.skeleton.camera import normalize_screen

EVAL_SUBJECTS = ("S9", "S11")


def _run(*args: str):
    return CliRunner().invoke(app, ["eval", "h36m", *args])


def _pred_file(tmp_path, positions, name="pred.npz", joints=17):
    path = tmp_path / name
    save_3d(path, positions, joints=joints)
    return path


def _save_raw(tmp_path, positions, name="raw.npz"):
    """Write a predictions file without any validation (to make malformed ones)."""
    obj = np.empty((), dtype=object)
    obj[()] = positions
    path = tmp_path / name
    np.savez(path, positions_3d=obj)
    return path


def _copy(positions, fn=lambda s, a, x: x):
    return {s: {a: fn(s, a, x.astype(np.float64)).astype(np.float32) for a, x in acts.items()}
            for s, acts in positions.items()}


def _eval_pred(small, tmp_path, pred_path, *extra: str):
    out = tmp_path / "out"
    res = _run("--data-3d", str(small.data_3d), "--data-2d", str(small.data_2d), "--predictions", str(pred_path),
               "--out", str(out), *extra)
    return res, out


def _vp3d_reference(gt, pred, subjects):
    """An independent implementation of VideoPose3D's evaluate(): P1 and P2 per action group and their mean (mm)."""
    def p_mpjpe(predicted, target):
        muX, muY = target.mean(1, keepdims=True), predicted.mean(1, keepdims=True)
        X0, Y0 = target - muX, predicted - muY
        normX = np.sqrt((X0**2).sum((1, 2), keepdims=True))
        normY = np.sqrt((Y0**2).sum((1, 2), keepdims=True))
        X0, Y0 = X0 / normX, Y0 / normY
        U, s, Vt = np.linalg.svd(np.matmul(X0.transpose(0, 2, 1), Y0))
        V = Vt.transpose(0, 2, 1)
        R = np.matmul(V, U.transpose(0, 2, 1))
        sign = np.sign(np.expand_dims(np.linalg.det(R), 1))
        V[:, :, -1] *= sign
        s[:, -1] *= sign.flatten()
        R = np.matmul(V, U.transpose(0, 2, 1))
        a = np.expand_dims(s.sum(1, keepdims=True), 2) * normX / normY
        t = muX - a * np.matmul(muY, R)
        return np.linalg.norm(a * np.matmul(predicted, R) + t - target, axis=-1).mean(-1)

    sums = defaultdict(lambda: np.zeros(2))
    counts = defaultdict(int)
    for s in subjects:
        for act in gt[s]:
            t = gt[s][act].astype(np.float64)
            p = pred[s][act].astype(np.float64)
            t, p = t - t[:, :1], p - p[:, :1]
            g = act.split(" ")[0]
            sums[g] += [np.linalg.norm(p - t, axis=-1).mean(-1).sum(), p_mpjpe(p, t).sum()]
            counts[g] += len(t)
    per = {g: 1000 * sums[g] / counts[g] for g in sums}
    return per, np.mean(list(per.values()), axis=0)


# ------------------------------------------------------------ metrics --


def test_ground_truth_as_predictions_scores_zero(small_h36m, tmp_path) -> None:
    res, out = _eval_pred(small_h36m, tmp_path, small_h36m.data_3d)
    assert res.exit_code == 0, res.output
    mean = json.loads((out / "results.json").read_text())["mean"]
    for key in ev.METRICS:
        assert mean[key] == pytest.approx(0.0, abs=1e-6)


def test_a_known_offset_gives_the_known_mpjpe(small_h36m, tmp_path) -> None:
    off = np.zeros((17, 3))
    off[1:, 0] = 0.010  # 10 mm on every joint but the root
    pred = _pred_file(tmp_path, _copy(small_h36m.positions_3d, lambda s, a, x: x + off))
    res, out = _eval_pred(small_h36m, tmp_path, pred)
    assert res.exit_code == 0, res.output
    r = json.loads((out / "results.json").read_text())
    for scores in r["per_action"].values():
        assert scores["p1_mm"] == pytest.approx(10.0 * 16 / 17, abs=1e-3)
        assert scores["mpjve_mm"] == pytest.approx(0.0, abs=1e-3)  # a constant offset has no velocity error
    assert r["mean"]["p1_mm"] == pytest.approx(10.0 * 16 / 17, abs=1e-3)


def test_a_global_translation_costs_nothing(small_h36m, tmp_path) -> None:
    pred = _pred_file(tmp_path, _copy(small_h36m.positions_3d, lambda s, a, x: x + [0.5, -0.3, 0.2]))
    res, out = _eval_pred(small_h36m, tmp_path, pred)
    assert res.exit_code == 0, res.output
    assert json.loads((out / "results.json").read_text())["mean"]["p1_mm"] == pytest.approx(0.0, abs=1e-3)


def test_a_scaled_rotated_prediction_has_zero_p2_but_not_zero_p1(small_h36m, tmp_path) -> None:
    a = 0.4
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    pred = _pred_file(tmp_path, _copy(small_h36m.positions_3d, lambda s, act, x: 1.3 * x @ R.T + [1.0, 2.0, 0.0]))
    res, out = _eval_pred(small_h36m, tmp_path, pred)
    assert res.exit_code == 0, res.output
    mean = json.loads((out / "results.json").read_text())["mean"]
    assert mean["p2_mm"] == pytest.approx(0.0, abs=1e-3)
    assert mean["p1_mm"] > 50.0
    assert mean["n_mpjpe_mm"] > 10.0  # scale alone does not undo a rotation


def test_matches_an_independent_videopose3d_implementation(small_h36m, tmp_path) -> None:
    rng = np.random.default_rng(0)
    noisy = _copy(small_h36m.positions_3d, lambda s, a, x: x + rng.normal(0, 0.03, x.shape) * (1 + len(a) % 3))
    res, out = _eval_pred(small_h36m, tmp_path, _pred_file(tmp_path, noisy))
    assert res.exit_code == 0, res.output
    r = json.loads((out / "results.json").read_text())
    per, mean = _vp3d_reference(small_h36m.positions_3d, noisy, EVAL_SUBJECTS)
    assert sorted(r["per_action"]) == sorted(per)
    for g, (p1, p2) in per.items():
        assert r["per_action"][g]["p1_mm"] == pytest.approx(p1, abs=1e-4)
        assert r["per_action"][g]["p2_mm"] == pytest.approx(p2, abs=1e-4)
    assert r["mean"]["p1_mm"] == pytest.approx(mean[0], abs=1e-4)
    assert r["mean"]["p2_mm"] == pytest.approx(mean[1], abs=1e-4)


def test_mpjve_weights_clip_means_by_frame_count() -> None:
    t = np.zeros((3, 17, 3))
    t[:, 1:, 0] = 1.0
    p_short = t.copy()
    p_short[1, 1:, 0] += 0.01  # velocity errors 10 mm, 10 mm
    long_t = np.zeros((5, 17, 3))
    long_t[:, 1:, 0] = 1.0
    clips = [ev.clip_errors(p_short, t, "S9", "Walk"), ev.clip_errors(long_t, long_t, "S11", "Walk 1")]
    per, mean = ev.aggregate(clips)
    expected = (3 * 10.0 * 16 / 17 + 5 * 0.0) / 8
    assert per["Walk"].mpjve_mm == pytest.approx(expected)
    assert per["Walk"].frames == 8
    assert mean["mpjve_mm"] == pytest.approx(expected)


def test_32_joint_predictions_are_accepted(small_h36m, tmp_path) -> None:
    pred = _pred_file(tmp_path, small_h36m.positions_3d, joints=32)
    res, out = _eval_pred(small_h36m, tmp_path, pred)
    assert res.exit_code == 0, res.output
    assert json.loads((out / "results.json").read_text())["mean"]["p1_mm"] == pytest.approx(0.0, abs=1e-6)


# ------------------------------------------------------------- report --


def test_results_json_has_exactly_the_documented_layout(small_h36m, tmp_path) -> None:
    res, out = _eval_pred(small_h36m, tmp_path, small_h36m.data_3d)
    assert res.exit_code == 0, res.output
    r = json.loads((out / "results.json").read_text())
    assert set(r) == {"per_action", "mean", "inputs"}
    assert sorted(r["per_action"]) == sorted(small_h36m.actions)  # "Walk" and "Walk 1" are one action
    for action, scores in r["per_action"].items():
        assert set(scores) == {"p1_mm", "p2_mm", "n_mpjpe_mm", "mpjve_mm", "frames"}
        assert scores["frames"] == sum(small_h36m.positions_3d[s][a].shape[0] for s in EVAL_SUBJECTS
                                       for a in small_h36m.positions_3d[s] if a.split(" ")[0] == action)
    assert set(r["mean"]) == {"p1_mm", "p2_mm", "n_mpjpe_mm", "mpjve_mm"}
    inputs = r["inputs"]
    assert inputs["subjects"] == list(EVAL_SUBJECTS)
    assert inputs["data_3d"] == str(small_h36m.data_3d)
    assert inputs["predictions"] == str(small_h36m.data_3d)
    assert len(inputs["sha256"]["data_3d"]) == 64 and "data_2d" in inputs["sha256"]
    assert inputs["hdt_version"] and inputs["date"]
    assert "per frame" in inputs["mpjve_units"]


def test_csv_has_one_row_per_action_and_the_mean_and_the_chart_is_written(small_h36m, tmp_path) -> None:
    res, out = _eval_pred(small_h36m, tmp_path, small_h36m.data_3d)
    assert res.exit_code == 0, res.output
    rows = (out / "results.csv").read_text().strip().splitlines()
    assert rows[0] == "action,p1_mm,p2_mm,n_mpjpe_mm,mpjve_mm,frames"
    assert [r.split(",")[0] for r in rows[1:]] == [*sorted(small_h36m.actions), "mean"]
    assert (out / "per_action.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "mean" in res.output and "P1" in res.output


def test_extra_subjects_and_actions_in_predictions_are_ignored(small_h36m, tmp_path) -> None:
    pred = _copy(small_h36m.positions_3d)
    pred["S9"]["Dance"] = np.zeros((7, 17, 3), np.float32)
    pred["S1"]["Reach"] = np.full((3, 17, 3), np.nan, np.float32)  # S1 is not evaluated: not even validated
    res, out = _eval_pred(small_h36m, tmp_path, _save_raw(tmp_path, pred))
    assert res.exit_code == 0, res.output
    assert "Dance" not in json.loads((out / "results.json").read_text())["per_action"]


# --------------------------------------------------------- lifter path --


class _OracleLifter:
    """Returns the camera-frame ground truth in call order, checking the input contract on the way."""

    def __init__(self, outputs, inputs_px, offset=0.0):
        self.outputs, self.inputs_px, self.offset = list(outputs), list(inputs_px), offset

    def predict_sequence(self, keypoints):
        px, res = self.inputs_px.pop(0)
        assert keypoints.shape == (px.shape[0], 17, 3)
        np.testing.assert_allclose(keypoints[..., 2], 1.0)  # no confidence channel in the GT 2D file
        np.testing.assert_allclose(keypoints[..., :2], normalize_screen(px, *res)[..., :2], atol=1e-5)
        out = self.outputs.pop(0).copy()
        out[:, 1:, 0] += self.offset
        return out


def _oracle(small, cameras, offset=0.0):
    outs, px = [], []
    for s in EVAL_SUBJECTS:
        for a in sorted(small.positions_3d[s]):
            for k in cameras:
                cam = small.rig[s][k]
                x = cam.world_to_camera(small.positions_3d[s][a].astype(np.float64))
                outs.append(x - x[:, :1])
                px.append((small.dataset_2d.positions[s][a][k], (cam.res_w, cam.res_h)))
    return _OracleLifter(outs, px, offset)


def test_lifter_is_scored_in_each_cameras_frame(small_h36m) -> None:
    cams = [0, 2]
    clips = ev.score_lifter(small_h36m.positions_3d, small_h36m.dataset_2d, small_h36m.rig, EVAL_SUBJECTS, cams,
                            _oracle(small_h36m, cams, offset=0.02))
    per, mean = ev.aggregate(clips)
    assert mean["p1_mm"] == pytest.approx(20.0 * 16 / 17, abs=1e-3)
    frames = sum(x.shape[0] for s in EVAL_SUBJECTS for x in small_h36m.positions_3d[s].values())
    assert sum(p.frames for p in per.values()) == frames * len(cams)  # frames counted per camera


def test_cli_model_path_runs_the_lifter_and_records_cameras(small_h36m, tmp_path, monkeypatch) -> None:
    import hdt_service.perception.lifter.registry as registry

    monkeypatch.setattr(registry, "load_lifter", lambda name: _oracle(small_h36m, [1, 3]))
    out = tmp_path / "out"
    res = _run("--data-3d", str(small_h36m.data_3d), "--data-2d", str(small_h36m.data_2d), "--cameras", "1,3",
               "--cameras-file", str(small_h36m.cameras), "--model", "oracle", "--out", str(out))
    assert res.exit_code == 0, res.output
    r = json.loads((out / "results.json").read_text())
    assert r["mean"]["p1_mm"] == pytest.approx(0.0, abs=1e-3)
    assert r["inputs"]["cameras"] == [1, 3] and r["inputs"]["model"] == "oracle"
    assert "cameras_file" in r["inputs"]["sha256"]


# ---------------------------------------------------------- error paths --


def _expect_error(res, *words: str) -> None:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, res.output
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_missing_subject_in_predictions_exits_2(small_h36m, tmp_path) -> None:
    pred = _copy(small_h36m.positions_3d)
    del pred["S11"]
    res, _ = _eval_pred(small_h36m, tmp_path, _pred_file(tmp_path, pred))
    _expect_error(res, "pred.npz", "S11", "missing")


def test_missing_action_in_predictions_exits_2(small_h36m, tmp_path) -> None:
    pred = _copy(small_h36m.positions_3d)
    del pred["S9"]["Walk 1"]
    res, _ = _eval_pred(small_h36m, tmp_path, _pred_file(tmp_path, pred))
    _expect_error(res, "pred.npz", "S9", "'Walk 1'", "missing")


def test_frame_count_mismatch_exits_2(small_h36m, tmp_path) -> None:
    pred = _copy(small_h36m.positions_3d)
    pred["S11"]["Sit"] = pred["S11"]["Sit"][:-5]
    res, _ = _eval_pred(small_h36m, tmp_path, _pred_file(tmp_path, pred))
    _expect_error(res, "S11", "'Sit'", "frames")


def test_wrong_joint_count_exits_2(small_h36m, tmp_path) -> None:
    pred = _copy(small_h36m.positions_3d)
    pred["S9"]["Reach"] = pred["S9"]["Reach"][:, :16]
    res, _ = _eval_pred(small_h36m, tmp_path, _save_raw(tmp_path, pred))
    _expect_error(res, "raw.npz", "S9", "'Reach'", "shape")


def test_nan_in_predictions_exits_2(small_h36m, tmp_path) -> None:
    pred = _copy(small_h36m.positions_3d)
    pred["S9"]["Walk"][3, 5, 1] = np.nan
    res, _ = _eval_pred(small_h36m, tmp_path, _save_raw(tmp_path, pred))
    _expect_error(res, "S9", "'Walk'", "NaN", "frame 3")


def test_camera_index_out_of_range_exits_2(small_h36m, tmp_path) -> None:
    res, _ = _eval_pred(small_h36m, tmp_path, small_h36m.data_3d, "--cameras", "0,4")
    _expect_error(res, "camera index 4", "out of range")


def test_camera_index_out_of_range_with_a_model_exits_2(small_h36m, tmp_path, monkeypatch) -> None:
    import hdt_service.perception.lifter.registry as registry

    monkeypatch.setattr(registry, "load_lifter", lambda name: _oracle(small_h36m, [0]))
    res = _run("--data-3d", str(small_h36m.data_3d), "--data-2d", str(small_h36m.data_2d), "--cameras", "7",
               "--model", "oracle", "--out", str(tmp_path / "o"))
    _expect_error(res, "camera index 7")


def test_subject_missing_from_ground_truth_exits_2(small_h36m, tmp_path) -> None:
    res, _ = _eval_pred(small_h36m, tmp_path, small_h36m.data_3d, "--subjects", "S9,S7")
    _expect_error(res, str(small_h36m.data_3d), "S7", "not found")


def test_unknown_model_exits_2(small_h36m, tmp_path) -> None:
    res = _run("--data-3d", str(small_h36m.data_3d), "--data-2d", str(small_h36m.data_2d), "--model",
               "no-such-lifter", "--out", str(tmp_path / "o"))
    _expect_error(res, "no-such-lifter")


def test_model_and_predictions_together_or_neither_exit_2(small_h36m, tmp_path) -> None:
    base = ["--data-3d", str(small_h36m.data_3d), "--out", str(tmp_path / "o")]
    _expect_error(_run(*base), "exactly one")
    _expect_error(_run(*base, "--model", "x", "--predictions", str(small_h36m.data_3d)), "exactly one")


def test_pose_prior_without_a_model_or_that_is_not_there_exits_2(small_h36m, tmp_path) -> None:
    base = ("--data-3d", str(small_h36m.data_3d), "--out", str(tmp_path / "o"))
    _expect_error(_run(*base, "--predictions", str(small_h36m.data_3d), "--pose-prior", "pose_prior"),
                  "--pose-prior needs --model")
    _expect_error(_run(*base, "--data-2d", str(small_h36m.data_2d), "--model", "mlp", "--pose-prior", "nope"),
                  "pose prior 'nope'", "hdt train pose-prior")


def test_model_without_2d_exits_2(small_h36m, tmp_path) -> None:
    res = _run("--data-3d", str(small_h36m.data_3d), "--model", "mlp", "--out", str(tmp_path / "o"))
    _expect_error(res, "--data-2d")


def test_unreadable_predictions_file_exits_2(small_h36m, tmp_path) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    res, _ = _eval_pred(small_h36m, tmp_path, bad)
    _expect_error(res, "bad.npz")


def test_cameras_file_without_the_subject_exits_2(small_h36m, tmp_path, monkeypatch) -> None:
    import hdt_service.perception.lifter.registry as registry
    from hdt_service.skeleton.camera import save_cameras

    only_s1 = tmp_path / "cams.json"
    save_cameras(only_s1, {"S1": small_h36m.rig["S1"]})
    monkeypatch.setattr(registry, "load_lifter", lambda name: _oracle(small_h36m, [0]))
    res = _run("--data-3d", str(small_h36m.data_3d), "--data-2d", str(small_h36m.data_2d), "--cameras", "0",
               "--cameras-file", str(only_s1), "--model", "oracle", "--out", str(tmp_path / "o"))
    _expect_error(res, "subject 'S9' has no cameras in", "cams.json", "(has: ['S1'])")
    assert "pass --cameras-file" not in res.output  # it was passed: the file lacks the subject


def _tiny_dstformer(tmp_path, p_causal: float):
    import torch

    from hdt_service.perception.lifter.lifter import Lifter
    from hdt_service.perception.lifter.model import DSTConfig, DSTformer

    torch.manual_seed(0)
    cfg = {"num_frames": 9, "dim": 16, "depth": 2, "heads": 2, "dim_rep": 16}
    net = DSTformer(DSTConfig(**cfg))
    with torch.no_grad():  # weights large enough that every frame's output depends on the others
        for p in net.parameters():
            p.normal_(0, 0.3)
    lf = Lifter("dstformer", net, cfg, meta={"train_config": {"p_causal": p_causal}})
    path = tmp_path / f"tiny-{p_causal}.pt"
    lf.save(path)
    return path


def test_cli_causal_scores_what_the_causal_stream_emits(small_h36m, tmp_path) -> None:
    from hdt_service.perception.lifter.causal import predict_causal
    from hdt_service.perception.lifter.lifter import Lifter

    model = _tiny_dstformer(tmp_path, 0.25)
    args = ("--data-3d", str(small_h36m.data_3d), "--data-2d", str(small_h36m.data_2d), "--cameras", "0",
            "--cameras-file", str(small_h36m.cameras), "--model", str(model), "--subjects", "S9")
    res = _run(*args, "--causal", "--chunks", "3", "--out", str(tmp_path / "causal"))
    assert res.exit_code == 0, res.output
    r = json.loads((tmp_path / "causal" / "results.json").read_text())
    assert r["inputs"]["inference"] == "causal stream, cached keys/values, K = 3 staggered clip(s)"
    lf = Lifter.load(model)
    clips = ev.score_lifter(small_h36m.positions_3d, small_h36m.dataset_2d, small_h36m.rig, ["S9"], [0],
                            lambda kp: predict_causal(lf, kp, 3))
    assert r["mean"]["p1_mm"] == pytest.approx(ev.aggregate(clips)[1]["p1_mm"], rel=1e-6)
    assert _run(*args, "--out", str(tmp_path / "offline")).exit_code == 0
    offline = json.loads((tmp_path / "offline" / "results.json").read_text())
    assert offline["mean"]["p1_mm"] != pytest.approx(r["mean"]["p1_mm"], rel=1e-3)


def test_cli_causal_refuses_a_model_not_trained_causally(small_h36m, tmp_path) -> None:
    res = _run("--data-3d", str(small_h36m.data_3d), "--data-2d", str(small_h36m.data_2d), "--subjects", "S9",
               "--model", str(_tiny_dstformer(tmp_path, 0.0)), "--causal", "--out", str(tmp_path / "o"))
    _expect_error(res, "--causal", "causal steps")


def test_cli_model_records_size_pruning_and_flops(small_h36m, tmp_path) -> None:
    from hdt_service.perception.lifter.cards import sha256
    from hdt_service.perception.lifter.lifter import Lifter, PruneSpec

    full = _tiny_dstformer(tmp_path, 0.0)
    pruned = tmp_path / "pruned.pt"
    lf = Lifter.load(full)
    lf.with_prune(PruneSpec("dadc", 1, keep=3, keep_ratio=None)).save(pruned)
    info = {}
    for name, path in (("full", full), ("pruned", pruned)):
        res = _run("--data-3d", str(small_h36m.data_3d), "--data-2d", str(small_h36m.data_2d), "--cameras", "0",
                   "--cameras-file", str(small_h36m.cameras), "--model", str(path), "--subjects", "S9",
                   "--out", str(tmp_path / name))
        assert res.exit_code == 0, res.output
        r = json.loads((tmp_path / name / "results.json").read_text())
        info[name] = r["inputs"]["model_info"]
        assert r["inputs"]["sha256"]["model_file"] == sha256(path)
    assert info["full"]["prune"] is None and info["full"]["kept_frames"] == 9
    assert info["pruned"]["prune"]["pruner"] == "dadc" and info["pruned"]["kept_frames"] == 3
    assert info["full"]["params"] == info["pruned"]["params"] == lf.num_params()
    assert 0 < info["pruned"]["gflops_per_clip"] < info["full"]["gflops_per_clip"]
    assert info["full"]["gflops_attention_per_clip"] > 0


def test_cli_flip_averages_with_the_mirrored_prediction(small_h36m, tmp_path) -> None:
    from hdt_service.perception.lifter.lifter import Lifter, flip_averaged

    model = _tiny_dstformer(tmp_path, 0.0)
    args = ("--data-3d", str(small_h36m.data_3d), "--data-2d", str(small_h36m.data_2d), "--cameras", "0",
            "--cameras-file", str(small_h36m.cameras), "--model", str(model), "--subjects", "S9")
    res = _run(*args, "--flip", "--out", str(tmp_path / "flip"))
    assert res.exit_code == 0, res.output
    r = json.loads((tmp_path / "flip" / "results.json").read_text())
    assert r["inputs"]["inference"] == "offline clips, flip-averaged (test-time augmentation)"
    lf = Lifter.load(model)
    clips = ev.score_lifter(small_h36m.positions_3d, small_h36m.dataset_2d, small_h36m.rig, ["S9"], [0],
                            flip_averaged(lf.predict_sequence))
    assert r["mean"]["p1_mm"] == pytest.approx(ev.aggregate(clips)[1]["p1_mm"], rel=1e-6)


def test_flip_without_a_model_exits_2(small_h36m, tmp_path) -> None:
    res = _run("--data-3d", str(small_h36m.data_3d), "--predictions", str(small_h36m.data_3d), "--flip",
               "--out", str(tmp_path / "o"))
    _expect_error(res, "--flip needs --model")


def test_predictions_without_the_subject_name_the_subjects_they_have(small_h36m, tmp_path) -> None:
    pred = {"S1": _copy(small_h36m.positions_3d)["S1"]}
    res, _ = _eval_pred(small_h36m, tmp_path, _pred_file(tmp_path, pred))
    _expect_error(res, "pred.npz", "subject S9 missing", "(has ['S1'])")


def test_predictions_in_millimetres_are_refused_with_a_units_hint(small_h36m, tmp_path) -> None:
    pred = _copy(small_h36m.positions_3d, lambda s, a, x: x * 1000)
    res, out = _eval_pred(small_h36m, tmp_path, _pred_file(tmp_path, pred))
    _expect_error(res, "pred.npz", "1,000 times the ground truth's size", "millimetres", "metres")
    assert not out.exists()


def test_predictions_a_little_off_in_scale_are_scored(small_h36m) -> None:
    pred = _copy(small_h36m.positions_3d, lambda s, a, x: x * 1.3)
    clips = ev.score_predictions(small_h36m.positions_3d, pred, EVAL_SUBJECTS)
    assert ev.aggregate(clips)[1]["p1_mm"] > 0


def test_a_camera_given_twice_is_refused(small_h36m, tmp_path) -> None:
    res, _ = _eval_pred(small_h36m, tmp_path, small_h36m.data_3d, "--cameras", "0,1,0")
    _expect_error(res, "camera index 0 given twice", "count twice")


def test_the_lifter_scorer_refuses_a_camera_given_twice(small_h36m) -> None:
    with pytest.raises(ev.EvalError, match="camera index 2 given twice"):
        ev.score_lifter(small_h36m.positions_3d, small_h36m.dataset_2d, small_h36m.rig, EVAL_SUBJECTS, [2, 2],
                        _oracle(small_h36m, [2, 2]))
