"""``hdt train lifter``: a few steps on tiny data, resume, shipped weights + card (not a real training run)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from lifter_tinydata import write_tiny_set
from typer.testing import CliRunner

from hdt_service.cli import app
from hdt_service.perception.lifter.registry import load_lifter

MODELS = {
    "dstformer": {"num_frames": 9, "dim": 16, "depth": 2, "heads": 2, "dim_rep": 16},
    "tcn": {"filter_widths": [3, 3], "channels": 16},
    "mlp": {"hidden": 16},
}


def write_config(tmp: Path, kind: str, steps: int) -> Path:
    data = write_tiny_set(tmp / "data")
    cfg = {
        "kind": kind, "model": MODELS[kind], "out_dir": str(tmp / "run"), "models_dir": str(tmp / "models"),
        "steps": steps, "eval_every": 2, "batch_size": 4, "out_frames": 3, "stride": 4, "val_windows": 4,
        "data": [{"dir": str(data), "train_subjects": ["S1"], "test_subjects": ["S9"], "label": "tiny"}],
        "ship": [{"name": f"tiny-{kind}", "prune": {"pruner": "dadc", "keep": 3} if kind == "dstformer" else None}],
    }
    if kind == "dstformer":
        cfg["prune_training"] = {"other_blocks": [1, 2]}
    path = tmp / "cfg.json"
    path.write_text(json.dumps(cfg))
    return path


@pytest.mark.parametrize("kind", sorted(MODELS))
def test_training_ships_a_loadable_model_with_a_card(tmp_path: Path, kind: str) -> None:
    res = CliRunner().invoke(app, ["train", "lifter", "--config", str(write_config(tmp_path, kind, 2))])
    assert res.exit_code == 0, res.output
    lf = load_lifter(str(tmp_path / "models" / f"tiny-{kind}.pt"))
    assert lf.kind == kind
    metrics = json.loads((tmp_path / "models" / f"tiny-{kind}.json").read_text())
    card = (tmp_path / "models" / f"tiny-{kind}.md").read_text()
    assert f"{metrics['heldout']['tiny']['p1_mm']:.1f}" in card
    assert (tmp_path / "run" / "learning_curve.png").is_file()


def test_rerun_resumes_from_the_checkpoint(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, "mlp", 2)
    runner = CliRunner()
    assert runner.invoke(app, ["train", "lifter", "--config", str(cfg)]).exit_code == 0
    res = runner.invoke(app, ["train", "lifter", "--config", str(cfg), "--steps", "4"])
    assert res.exit_code == 0, res.output
    curve = json.loads((tmp_path / "run" / "curve.json").read_text())
    assert [c["step"] for c in curve] == [2, 4]


def test_a_crafted_checkpoint_to_resume_from_is_refused_and_runs_nothing(tmp_path: Path) -> None:
    import os

    import torch

    marker = tmp_path / "code_ran"

    class RunsShell:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    cfg = write_config(tmp_path, "mlp", 2)
    (tmp_path / "run").mkdir()
    torch.save({"net": RunsShell()}, tmp_path / "run" / "checkpoint.pt")
    res = CliRunner().invoke(app, ["train", "lifter", "--config", str(cfg)])
    assert res.exit_code == 1 and "checkpoint.pt: not a readable torch checkpoint (refused" in res.output
    assert not marker.exists()


def test_command_line_overrides_reach_the_saved_config(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, "mlp", 2)
    out = tmp_path / "seed3"
    res = CliRunner().invoke(app, ["train", "lifter", "--config", str(cfg), "--seed", "3", "--out-dir", str(out)])
    assert res.exit_code == 0, res.output
    saved = json.loads((out / "config.json").read_text())
    assert saved["seed"] == 3 and saved["out_dir"] == str(out)
    bad = CliRunner().invoke(app, ["train", "lifter", "--config", str(cfg), "--seed", "-1"])
    assert bad.exit_code == 2 and "--seed" in bad.output


def test_invalid_config_names_the_bad_field(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"kind": "dstformer", "data": [], "stepz": 3}))
    res = CliRunner().invoke(app, ["train", "lifter", "--config", str(path)])
    assert res.exit_code == 2
    assert "stepz" in res.output


def test_causal_steps_ship_weights_that_stream_with_cached_keys(tmp_path: Path) -> None:
    from hdt_service.perception.lifter.streaming import StreamingLifter

    path = write_config(tmp_path, "dstformer", 2)
    cfg = json.loads(path.read_text())
    path.write_text(json.dumps({**cfg, "p_causal": 0.5}))
    res = CliRunner().invoke(app, ["train", "lifter", "--config", str(path)])
    assert res.exit_code == 0, res.output
    curve = json.loads((tmp_path / "run" / "curve.json").read_text())
    assert all(c["val_causal_mpjpe_mm"] > 0 for c in curve)
    lf = load_lifter(str(tmp_path / "models" / "tiny-dstformer.pt"))
    assert lf.trained_causal
    assert StreamingLifter(lf, lookahead=0).mode == "cached"


def test_init_from_starts_a_fine_tune_from_shipped_weights(tmp_path: Path) -> None:
    import torch

    from hdt_service.perception.lifter.cards import sha256
    from hdt_service.perception.lifter.config import load_config
    from hdt_service.perception.lifter.lifter import build_network
    from hdt_service.perception.lifter.train import init_weights

    base_cfg = write_config(tmp_path / "base", "dstformer", 2)
    assert CliRunner().invoke(app, ["train", "lifter", "--config", str(base_cfg)]).exit_code == 0
    base = tmp_path / "base" / "models" / "tiny-dstformer.pt"
    path = write_config(tmp_path / "ft", "dstformer", 2)
    cfg = json.loads(path.read_text())
    path.write_text(json.dumps({**cfg, "init_from": str(base)}))

    net = build_network("dstformer", MODELS["dstformer"])
    init_weights(load_config(path), net)
    want = load_lifter(str(base)).net.state_dict()
    assert all(torch.equal(v, want[k]) for k, v in net.state_dict().items())

    res = CliRunner().invoke(app, ["train", "lifter", "--config", str(path)])
    assert res.exit_code == 0, res.output
    card = (tmp_path / "ft" / "models" / "tiny-dstformer.md").read_text()
    assert f"started from the weights of `{base}` (sha256 `{sha256(base)}`)" in card


def test_init_from_a_network_of_another_size_is_refused(tmp_path: Path) -> None:
    base_cfg = write_config(tmp_path / "base", "mlp", 2)
    assert CliRunner().invoke(app, ["train", "lifter", "--config", str(base_cfg)]).exit_code == 0
    path = write_config(tmp_path / "ft", "dstformer", 2)
    cfg = json.loads(path.read_text())
    path.write_text(json.dumps({**cfg, "init_from": str(tmp_path / "base" / "models" / "tiny-mlp.pt")}))
    res = CliRunner().invoke(app, ["train", "lifter", "--config", str(path)])
    assert res.exit_code == 1
    assert "init_from" in res.output and "mlp" in res.output
    assert not (tmp_path / "ft" / "run" / "checkpoint.pt").exists()


def test_ship_lifter_copies_a_candidate_and_writes_its_card_for_where_it_ships(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, "mlp", 2)
    runner = CliRunner()
    assert runner.invoke(app, ["train", "lifter", "--config", str(cfg)]).exit_code == 0
    dest = tmp_path / "shipped"
    res = runner.invoke(app, ["train", "ship-lifter", str(tmp_path / "run"), "--name", "tiny-mlp",
                              "--models-dir", str(dest)])  # fmt: skip
    assert res.exit_code == 0, res.output
    src_card = (tmp_path / "models" / "tiny-mlp.md").read_text()
    card = (dest / "tiny-mlp.md").read_text()
    assert f"`{dest / 'tiny-mlp.pt'}`" in card and str(tmp_path / "models") not in card
    assert card.replace(str(dest), "X") == src_card.replace(str(tmp_path / "models"), "X")  # nothing else moved
    assert (dest / "tiny-mlp.pt").read_bytes() == (tmp_path / "models" / "tiny-mlp.pt").read_bytes()
    assert load_lifter(str(dest / "tiny-mlp.pt")).kind == "mlp"
    # a name the run did not ship, and weights that do not match their metrics, are refused
    bad = runner.invoke(app, ["train", "ship-lifter", str(tmp_path / "run"), "--name", "nope", "--models-dir",
                              str(dest)])  # fmt: skip
    assert bad.exit_code == 2 and "nope" in bad.output
    (tmp_path / "models" / "tiny-mlp.pt").write_bytes(b"not the weights")
    bad = runner.invoke(app, ["train", "ship-lifter", str(tmp_path / "run"), "--name", "tiny-mlp",
                              "--models-dir", str(tmp_path / "other")])  # fmt: skip
    assert bad.exit_code == 2 and "sha256" in bad.output and not (tmp_path / "other").exists()
