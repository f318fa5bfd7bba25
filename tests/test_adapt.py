"""``hdt adapt``: the split by clip, D union D_new, argument and format errors, results.json, the adapted policy
evaluated again by ``hdt eval planner --policy``."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hdt_service.cli import app
from hdt_service.data.h36m import load_3d, save_3d
from hdt_service.eval import planner as pe
from hdt_service.planning.adapt import AdaptError, ReplayMixHuman, placed_clips, split_clips
from hdt_service.planning.factory import shipped_policy
from hdt_service.sim.human import StaticHuman, reach_clip, standing_skeleton

SUMMARY_KEYS = set(pe.SUMMARY_KEYS)
TIMING = {"decision_ms_p50", "decision_ms_p99"}


def _worker_clips(n: int, seed: int = 0) -> dict[str, dict[str, np.ndarray]]:
    """``n`` short reaching clips of one worker (floor at z = 0, world metres), Human3.6M layout."""
    rng = np.random.default_rng(seed)
    clips = {}
    for i in range(n):
        targets = np.stack([rng.uniform(0.25, 0.45, 2), rng.uniform(-0.2, 0.2, 2), rng.uniform(0.85, 1.0, 2)], axis=1)
        clips[f"Reach {i:02d}"] = reach_clip(targets, hand="r" if i % 2 else "l", seconds_per_move=0.6, hold_s=0.2)
    return {"W9": clips}


def _run(*args: str):
    return CliRunner().invoke(app, list(args))


def _error_line(res) -> str:
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: "), res.output
    return lines[0]


# -- the split ---------------------------------------------------------------

def test_the_split_holds_out_whole_clips_every_third_in_sorted_order() -> None:
    positions = _worker_clips(7)
    split = split_clips(positions)
    assert split.heldout == (("W9", "Reach 02"), ("W9", "Reach 05"))
    assert set(split.finetune) | set(split.heldout) == {("W9", a) for a in positions["W9"]}
    assert not set(split.finetune) & set(split.heldout)
    assert "i % 3 == 2" in split.rule and "5 fine-tune, 2 held out" in split.rule


def test_the_split_depends_only_on_the_clip_names() -> None:
    positions = _worker_clips(5)
    shuffled = {"W9": dict(reversed(list(positions["W9"].items())))}
    assert split_clips(positions) == split_clips(shuffled)


def test_two_clips_hold_out_the_last_and_one_clip_is_refused() -> None:
    two = split_clips(_worker_clips(2))
    assert two.finetune == (("W9", "Reach 00"),) and two.heldout == (("W9", "Reach 01"),)
    with pytest.raises(AdaptError, match="at least 2"):
        split_clips(_worker_clips(1))


def test_the_replay_set_mixes_the_old_and_the_new_worker_per_episode() -> None:
    old, new = StaticHuman(standing_skeleton()), StaticHuman(standing_skeleton() + [0.3, 0.0, 0.0])
    mix = ReplayMixHuman(old, new, new_fraction=0.5)
    rng = np.random.default_rng(0)
    firsts = [mix.reset(rng)[0, 0] for _ in range(200)]
    assert 60 < mix.episodes["new"] < 140 and mix.episodes["old"] + mix.episodes["new"] == 200
    assert set(np.round(firsts, 6)) == {round(float(old.skeleton[0, 0]), 6), round(float(new.skeleton[0, 0]), 6)}
    only_old = ReplayMixHuman(old, new, new_fraction=0.0)
    assert all(only_old.reset(rng) is old.skeleton for _ in range(20))
    with pytest.raises(AdaptError, match="new_fraction"):
        ReplayMixHuman(old, new, new_fraction=1.5)


# -- command-line errors -------------------------------------------------------

def test_a_missing_motions_file_is_one_error_line(tmp_path: Path) -> None:
    line = _error_line(_run("adapt", "--motions", str(tmp_path / "none.npz"), "--out", str(tmp_path / "o")))
    assert "no such file" in line


def test_a_motions_file_that_is_not_human36m_is_one_error_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_text("not a zip")
    line = _error_line(_run("adapt", "--motions", str(bad), "--out", str(tmp_path / "o"), "--task", "drawer"))
    assert str(bad) in line


def test_a_single_clip_is_refused_before_any_training(tmp_path: Path) -> None:
    one = tmp_path / "one.npz"
    save_3d(one, _worker_clips(1))
    line = _error_line(_run("adapt", "--motions", str(one), "--out", str(tmp_path / "o"), "--task", "drawer"))
    assert "at least 2" in line
    assert not (tmp_path / "o" / "policy.zip").exists()


def test_motion_in_millimetres_is_one_error_line_before_any_training(tmp_path: Path) -> None:
    mm = tmp_path / "mm.npz"
    save_3d(mm, {s: {a: c * 1000.0 for a, c in acts.items()} for s, acts in _worker_clips(3).items()})
    line = _error_line(_run("adapt", "--motions", str(mm), "--out", str(tmp_path / "o"), "--task", "drawer"))
    assert "millimetres? the file must be in metres" in line
    assert not (tmp_path / "o" / "policy.zip").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--task", "juggle"], "--task must be one of"),
    (["--policy", "/no/such/policy"], "does not exist"),
    (["--steps", "0"], "--steps"),
    (["--new-fraction", "2"], "--new-fraction"),
    (["--ssm", "maybe"], "--ssm must be on or off"),
])
def test_bad_options_are_one_error_line(tmp_path: Path, args: list[str], message: str) -> None:
    motions = tmp_path / "m.npz"
    save_3d(motions, _worker_clips(3))
    assert message in _error_line(_run("adapt", "--motions", str(motions), "--out", str(tmp_path / "o"), *args))


def test_an_out_that_is_a_file_is_one_error_line(tmp_path: Path) -> None:
    motions, out = tmp_path / "m.npz", tmp_path / "file"
    save_3d(motions, _worker_clips(3))
    out.write_text("x")
    assert "not a folder" in _error_line(_run("adapt", "--motions", str(motions), "--out", str(out)))


@pytest.mark.slow
def test_the_fine_tuning_seed_decides_the_fine_tuned_weights(tmp_path: Path) -> None:
    import io
    import zipfile

    import torch

    from hdt_service.planning.adapt import FinetuneConfig, finetune

    clips = tmp_path / "clips.npz"
    save_3d(clips, _worker_clips(2))
    source = shipped_policy("drawer_open", "hybrid")

    def weights(seed: int, name: str) -> list[np.ndarray]:
        finetune(source, clips, tmp_path / name, FinetuneConfig(steps=1, envs=1, seed=seed), progress=False)
        with zipfile.ZipFile(tmp_path / name / "policy.zip") as z:
            state = torch.load(io.BytesIO(z.read("policy.pth")), map_location="cpu")
        return [v.numpy().copy() for v in state.values()]

    a, again, other = weights(2, "a"), weights(2, "again"), weights(3, "other")
    assert all(np.array_equal(x, y) for x, y in zip(a, again, strict=True))  # one seed, one result
    assert not all(np.array_equal(x, y) for x, y in zip(a, other, strict=True))  # (the saved seed overrode both)


# -- hdt eval planner --policy -------------------------------------------------

def test_a_residual_policy_runs_as_the_hybrid_and_the_switchers_near_side() -> None:
    residual = str(shipped_policy("pick_place", "hybrid") / "policy.zip")
    ev = pe.PlannerEval("pick_place", ("ppo", "hybrid", "switcher"), 1, 0, policy=residual)
    assert ev.policies("hybrid") == (residual, residual)
    assert ev.policies("switcher")[0] == residual
    assert ev.policies("ppo") == (None, residual)  # the plain PPO stays the shipped one
    plain = str(shipped_policy("pick_place", "ppo"))
    ev = pe.PlannerEval("pick_place", ("ppo", "hybrid"), 1, 0, policy=plain)
    assert ev.policies("ppo") == (plain, None) and ev.policies("hybrid") == (plain, None)


# -- a whole (tiny) run ----------------------------------------------------------

@pytest.fixture(scope="module")
def adapted(tmp_path_factory):
    root = tmp_path_factory.mktemp("adapt")
    motions, out = root / "worker.npz", root / "adapted"
    save_3d(motions, _worker_clips(3))
    res = _run("adapt", "--motions", str(motions), "--task", "drawer", "--steps", "1", "--episodes", "1", "--envs", "1",
               "--workers", "1", "--no-progress", "--out", str(out))
    assert res.exit_code == 0, res.output
    return res, out


@pytest.mark.slow
def test_results_json_holds_before_and_after_as_hdt_eval_planner_writes_them(adapted) -> None:
    res, out = adapted
    results = json.loads((out / "results.json").read_text())
    assert {"before", "after", "split"} <= set(results)
    for side in ("before", "after"):
        r = results[side]
        assert set(r) == {"task", "episodes", "seed", "human", "ssm", "controllers"}
        assert (r["task"], r["episodes"], r["seed"], r["ssm"]) == ("drawer", 1, 0, True)
        assert r["human"] == f"mocap:{out / 'heldout.npz'}"
        assert list(r["controllers"]) == ["hybrid"] and set(r["controllers"]["hybrid"]) == SUMMARY_KEYS
    assert results["split"]["heldout"] == ["W9/Reach 02"]
    assert results["split"]["finetune"] == ["W9/Reach 00", "W9/Reach 01"]
    assert "held out when i % 3 == 2" in res.output  # the split is stated in the output too
    assert list(load_3d(out / "heldout.npz")["W9"]) == ["Reach 02"]
    for f in ("policy.zip", "obs_norm.npz", "card.json", "card.md", "episodes.csv", "comparison.png",
              "worker_hmm.npz", "finetune.npz"):
        assert (out / f).is_file(), f
    card = json.loads((out / "card.json").read_text())
    assert card["config"]["task"] == "drawer_open" and card["command"].startswith("hdt adapt --motions")
    assert card["adaptation"]["motions_sha256"] and card["eval"]["after"] == results["after"]["controllers"]["hybrid"]
    assert json.loads((out / "progress.json").read_text())["stage"] == "done"
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert [r["side"] for r in rows] == ["before", "after"] and {r["seed"] for r in rows} == {"0"}


@pytest.mark.slow
def test_ssm_off_takes_the_limit_out_of_both_measurements_and_of_the_fine_tuning(tmp_path: Path) -> None:
    motions, out = tmp_path / "worker.npz", tmp_path / "raw"
    save_3d(motions, _worker_clips(3))
    res = _run("adapt", "--motions", str(motions), "--task", "drawer", "--steps", "1", "--episodes", "1", "--envs", "1",
               "--workers", "1", "--no-progress", "--ssm", "off", "--finetune-seed", "4", "--out", str(out))
    assert res.exit_code == 0, res.output
    results = json.loads((out / "results.json").read_text())
    assert results["before"]["ssm"] is False and results["after"]["ssm"] is False
    assert "--ssm off" in results["adaptation"]["recompute_after"]
    assert results["adaptation"]["finetune"]["ssm"] is False
    assert results["adaptation"]["finetune"]["seed"] == 4 and "--finetune-seed 4" in results["adaptation"]["command"]
    card = json.loads((out / "card.json").read_text())
    assert card["adaptation"]["finetune"]["ssm"] is False and "--ssm off" in card["command"]
    assert card["config"]["ssm"] is True  # the source policy's own training (with the limit) stays on record


def test_placement_recorded_keeps_the_clips_where_they_are_and_bench_puts_them_at_the_stand() -> None:
    clips = _worker_clips(2)
    raw = placed_clips(clips, None)
    np.testing.assert_array_equal(raw[0], clips["W9"]["Reach 00"])
    np.testing.assert_array_equal(raw[1], clips["W9"]["Reach 01"])
    placed = placed_clips(clips, 0.8)
    assert abs(float(np.median(placed[0][:, 0, 0])) - 0.8) < 0.1 and not np.allclose(placed[0], raw[0])


@pytest.mark.slow
def test_placement_recorded_measures_and_fine_tunes_on_the_clips_as_recorded(tmp_path: Path) -> None:
    motions, out = tmp_path / "cell.npz", tmp_path / "as_recorded"
    clips = _worker_clips(3)
    near = standing_skeleton(stand_xy=np.array([0.6, 0.3]))[0] - clips["W9"]["Reach 00"][0, 0]
    save_3d(motions, {"W9": {a: c + near for a, c in clips["W9"].items()}})  # world skeletons of this cell
    res = _run("adapt", "--motions", str(motions), "--task", "drawer", "--steps", "1", "--episodes", "1", "--envs", "1",
               "--workers", "1", "--no-progress", "--placement", "recorded", "--out", str(out))
    assert res.exit_code == 0, res.output
    results = json.loads((out / "results.json").read_text())
    assert results["before"]["human"] == results["after"]["human"] == f"recorded:{out / 'heldout.npz'}"
    assert f"--human recorded:{out / 'heldout.npz'}" in results["adaptation"]["recompute_after"]
    assert results["adaptation"]["finetune"]["stand_x_m"] is None
    assert "replayed where it was recorded" in results["adaptation"]["replay_set"]
    assert "--placement must be" in _error_line(_run("adapt", "--motions", str(motions), "--placement", "floor",
                                                     "--out", str(tmp_path / "o")))


@pytest.mark.slow
def test_hdt_eval_planner_with_the_adapted_policy_recomputes_after(adapted, tmp_path: Path) -> None:
    _, out = adapted
    results = json.loads((out / "results.json").read_text())
    res = _run("eval", "planner", "--task", "drawer", "--controllers", "hybrid", "--episodes", "1", "--seed", "0",
               "--human", f"mocap:{out / 'heldout.npz'}", "--policy", str(out / "policy.zip"), "--out", str(tmp_path))
    assert res.exit_code == 0, res.output
    again = json.loads((tmp_path / "results.json").read_text())["controllers"]["hybrid"]
    after = results["after"]["controllers"]["hybrid"]
    assert {k: v for k, v in again.items() if k not in TIMING} == {k: v for k, v in after.items() if k not in TIMING}
