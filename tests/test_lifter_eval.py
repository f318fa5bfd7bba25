"""``hdt eval h36m --model <checkpoint>`` end to end on a tiny synthetic set, against the lifter's own scoring."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import torch
from lifter_tinydata import write_tiny_set
from typer.testing import CliRunner

from hdt_service.cli import app
from hdt_service.perception.lifter.data import load_sequences
from hdt_service.perception.lifter.evaluate import evaluate
from hdt_service.perception.lifter.lifter import Lifter, PruneSpec
from hdt_service.perception.lifter.model import DSTConfig, DSTformer


def test_eval_h36m_runs_a_lifter_checkpoint_and_agrees_with_the_lifter_metrics(tmp_path: Path) -> None:
    data = write_tiny_set(tmp_path / "data")
    torch.manual_seed(0)
    cfg = DSTConfig(num_frames=9, dim=16, depth=2, heads=2, dim_rep=16)
    lifter = Lifter("dstformer", DSTformer(cfg), asdict(cfg), PruneSpec(keep=3))
    lifter.save(tmp_path / "tiny.pt")
    res = CliRunner().invoke(app, [
        "eval", "h36m", "--model", str(tmp_path / "tiny.pt"), "--data-3d", str(data / "data_3d_h36m.npz"),
        "--data-2d", str(data / "data_2d_h36m_gt.npz"), "--subjects", "S9", "--out", str(tmp_path / "out"),
    ])
    assert res.exit_code == 0, res.output
    result = json.loads((tmp_path / "out" / "results.json").read_text())
    ours = evaluate(lifter, load_sequences(data, ["S9"]))
    assert abs(result["mean"]["p1_mm"] - ours.p1_mm) < 1e-3
    assert abs(result["mean"]["p2_mm"] - ours.p2_mm) < 1e-3
