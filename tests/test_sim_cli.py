"""``hdt train worker-hmm`` and the env's file-driven workers, on tiny Human3.6M-format files made here."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from hdt_service.cli import app
from hdt_service.data.h36m import save_3d
from hdt_service.sim.env import HRCEnv
from hdt_service.sim.human import ClipHuman, HMMHuman, reach_clip


@pytest.fixture(scope="module")
def clips_file(tmp_path_factory):
    """Two 'subjects' of reaching clips, floor at z = 0, anywhere in the capture volume (as recordings are)."""
    rng = np.random.default_rng(0)
    positions = {}
    for subject, offset in (("W1", [2.0, -1.0, 0.0]), ("W2", [-0.5, 3.0, 0.0])):
        positions[subject] = {}
        for k, hand in enumerate(("r", "l")):
            side = -1.0 if hand == "r" else 1.0
            targets = np.stack([rng.uniform(0.2, 0.35, 2), side * rng.uniform(0, 0.2, 2), np.full(2, 0.9)], axis=1)
            positions[subject][f"Reach {k}"] = reach_clip(targets, hand=hand, seconds_per_move=1.0, hold_s=0.4) \
                + np.array(offset, dtype=np.float32)
    path = tmp_path_factory.mktemp("hrc") / "data_3d_h36m.npz"
    save_3d(path, positions)
    return path


def test_train_worker_hmm_writes_model_summary_and_plot(clips_file, tmp_path):
    out = tmp_path / "w.npz"
    res = CliRunner().invoke(app, ["train", "worker-hmm", "--data", str(clips_file), "--out", str(out),
                                   "--states", "4", "--iterations", "10", "--holdout", "W2"])
    assert res.exit_code == 0, res.output
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["subjects"] == ["W1"] and summary["holdout"] == ["W2"]
    assert np.isfinite(summary["holdout_log_likelihood_per_frame"])
    assert out.with_suffix(".png").stat().st_size > 1000
    env = HRCEnv("button_press", human="hmm", hmm_path=str(out))
    assert isinstance(env.human, HMMHuman)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(7, dtype=np.float32))
    assert np.isfinite(info["d_rh"])


def test_train_worker_hmm_names_unknown_subjects(clips_file, tmp_path):
    res = CliRunner().invoke(app, ["train", "worker-hmm", "--data", str(clips_file), "--out", str(tmp_path / "x.npz"),
                                   "--subjects", "W9"])
    assert res.exit_code != 0 and "W9" in res.output


def test_env_replays_a_clip_file_at_the_bench(clips_file):
    env = HRCEnv("pick_place", human="clip", clip_path=str(clips_file))
    assert isinstance(env.human, ClipHuman) and len(env.human.clips) == 4
    env.reset(seed=1)
    pelvis = env.skeleton[0]
    assert abs(pelvis[0] - 0.55) < 0.05 and abs(pelvis[1]) < 0.05  # placed at the worker's spot, not at +2 m


def test_serve_simtwin_seeds_its_task_fixture(monkeypatch):
    from hdt_service.services import simtwin

    got = []
    monkeypatch.setattr(simtwin, "run", lambda settings, **kw: got.append(settings))
    assert CliRunner().invoke(app, ["serve", "simtwin", "--seed", "7"]).exit_code == 0
    assert got[0].simtwin.seed == 7
    res = CliRunner().invoke(app, ["serve", "simtwin", "--seed", "-1"])
    assert res.exit_code == 2 and "'--seed'" in res.output
