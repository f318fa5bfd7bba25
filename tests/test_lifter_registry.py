"""Lifter checkpoints, the name registry and whole-sequence inference."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

from hdt_service.perception.lifter.baselines import FrameMLP, MLPConfig
from hdt_service.perception.lifter.lifter import Lifter, LifterError, PruneSpec
from hdt_service.perception.lifter.model import DSTConfig, DSTformer
from hdt_service.perception.lifter.registry import load_lifter

CFG = DSTConfig(num_frames=9, dim=16, depth=2, heads=2, dim_rep=16)


def dst(prune: PruneSpec | None = PruneSpec(keep=3)) -> Lifter:
    torch.manual_seed(0)
    return Lifter("dstformer", DSTformer(CFG), asdict(CFG), prune)


def keypoints(T: int) -> np.ndarray:
    kp = np.random.default_rng(T).uniform(-0.5, 0.5, (T, 17, 3)).astype(np.float32)
    kp[..., 2] = 1.0
    return kp


def test_checkpoint_round_trip_gives_identical_predictions(tmp_path: Path) -> None:
    lf = dst()
    lf.save(tmp_path / "m.pt")
    back = load_lifter(str(tmp_path / "m.pt"))
    assert back.prune == lf.prune
    np.testing.assert_array_equal(back.predict_sequence(keypoints(20)), lf.predict_sequence(keypoints(20)))


def test_names_resolve_in_the_models_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    dst().save(tmp_path / "ac-hpe.pt")
    monkeypatch.setenv("HDT_MODELS_DIR", str(tmp_path))
    assert load_lifter("ac-hpe").name == "ac-hpe"


def test_unknown_name_lists_the_known_ones() -> None:
    with pytest.raises(LifterError, match="ac-hpe, ac-hpe-full, tcn, mlp"):
        load_lifter("motionbert")


def test_known_name_without_weights_says_where_it_looked(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HDT_MODELS_DIR", str(tmp_path))
    with pytest.raises(LifterError, match="missing"):
        load_lifter("tcn")


def test_corrupt_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(LifterError, match=r"bad\.pt"):
        load_lifter(str(tmp_path / "bad.pt"))


@pytest.mark.parametrize("T", [1, 5, 9, 23])
def test_predict_sequence_returns_one_pose_per_input_frame(T: int) -> None:
    out = dst().predict_sequence(keypoints(T))
    assert out.shape == (T, 17, 3) and out.dtype == np.float32
    assert np.isfinite(out).all()


def test_sequence_of_exactly_one_clip_equals_the_network_output() -> None:
    lf, kp = dst(), keypoints(9)
    expected = lf.forward(torch.from_numpy(kp)[None])[0].detach().numpy()
    np.testing.assert_allclose(lf.predict_sequence(kp), expected, atol=1e-6)


def test_long_sequence_windows_cover_the_end() -> None:
    lf, kp = dst(None), keypoints(23)
    last = lf.forward(torch.from_numpy(kp[-9:])[None])[0].detach().numpy()
    # Frames 18..22 are covered only by the last window (aligned to the end).
    np.testing.assert_allclose(lf.predict_sequence(kp)[18:], last[4:], atol=1e-6)


def test_missing_joints_are_fed_as_zero_confidence() -> None:
    lf, kp = dst(), keypoints(9)
    nan = kp.copy()
    nan[3, 5] = np.nan
    zero = kp.copy()
    zero[3, 5] = 0.0
    np.testing.assert_array_equal(lf.predict_sequence(nan), lf.predict_sequence(zero))


def test_wrong_keypoint_shape_is_a_clear_error() -> None:
    with pytest.raises(LifterError, match=r"\(T, 17, 3\)"):
        dst().predict_sequence(np.zeros((10, 16, 3)))


def test_baselines_cannot_prune() -> None:
    cfg = MLPConfig(hidden=16)
    with pytest.raises(LifterError, match="only a dstformer"):
        Lifter("mlp", FrameMLP(cfg), asdict(cfg), PruneSpec())


def test_shipped_models_load_and_match_their_cards() -> None:
    """Every name in the registry has weights in models/ whose hash and settings are the ones its card states."""
    import hashlib
    import json

    from hdt_service.perception.lifter.registry import KNOWN, models_dir

    for name in KNOWN:
        lf = load_lifter(name)
        meta = json.loads((models_dir() / f"{name}.json").read_text())
        assert hashlib.sha256((models_dir() / f"{name}.pt").read_bytes()).hexdigest() == meta["sha256"], name
        assert meta["sha256"] in (models_dir() / f"{name}.md").read_text(), name
        assert lf.num_params() == meta["params"], name
    default = load_lifter("ac-hpe")
    assert default.prune is not None and default.prune.pruner == "dadc"
    assert default.trained_causal  # the live causal stream uses its cached path
    assert load_lifter("ac-hpe-full").prune is None
