"""``hdt eval planner``: the results layout, seeds shared by every controller, workers, worker specs, errors."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from hdt_service.cli import app
from hdt_service.data.h36m import save_3d
from hdt_service.eval import planner as pe
from hdt_service.sim.human import default_reach_clips

SUMMARY_KEYS = {"success_rate", "collision_rate", "contact_while_stopped_rate", "overtime_rate",
                "protective_stop_rate", "mean_steps", "completion_time_s", "deviation_m", "min_separation_m",
                "switches_per_episode", "decision_ms_p50", "decision_ms_p99"}
TIMING = {"decision_ms_p50", "decision_ms_p99"}


def _run(*args: str):
    return CliRunner().invoke(app, ["eval", "planner", *args])


def _without_timing(results: dict) -> dict:
    return {**results, "controllers": {n: {k: v for k, v in m.items() if k not in TIMING}
                                       for n, m in results["controllers"].items()}}


def _rows(results: dict) -> list[dict]:
    """Per-episode outcomes of :func:`pe.run` without the timing fields."""
    return [{k: v for k, v in r.as_dict().items() if not k.startswith("decision_ms")}
            for rs in results.values() for r in rs]


@pytest.fixture(scope="module")
def mpc_and_scripted(tmp_path_factory):
    out = tmp_path_factory.mktemp("planner")
    res = _run("--task", "button", "--episodes", "3", "--controllers", "mpc,scripted", "--seed", "3", "--out", str(out))
    assert res.exit_code == 0, res.output
    return res, out


def test_results_json_has_exactly_the_documented_layout(mpc_and_scripted) -> None:
    _, out = mpc_and_scripted
    results = json.loads((out / "results.json").read_text())
    assert set(results) == {"task", "episodes", "seed", "human", "ssm", "controllers"}
    assert (results["task"], results["episodes"], results["seed"], results["human"], results["ssm"]) == \
        ("button", 3, 3, "hmm", True)
    assert list(results["controllers"]) == ["mpc", "scripted"]
    for m in results["controllers"].values():
        assert set(m) == SUMMARY_KEYS
        assert all(0.0 <= m[k] <= 1.0 for k in m if k.endswith("_rate"))
        assert 0 < m["decision_ms_p50"] <= m["decision_ms_p99"]


def test_every_controller_runs_the_same_seeds_and_the_outputs_are_written(mpc_and_scripted) -> None:
    res, out = mpc_and_scripted
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert [(r["controller"], int(r["seed"])) for r in rows] == [(c, s) for c in ("mpc", "scripted") for s in (3, 4, 5)]
    assert (out / "comparison.png").stat().st_size > 0
    assert "success %" in res.output and "collision %" in res.output


def test_controllers_face_the_same_worker_and_target_for_a_seed() -> None:
    ev = pe.PlannerEval("button_press", ("scripted", "standing"), 2, 11)
    (env_a, _), (env_b, _) = pe.build_all(ev).values()
    for seed in ev.seeds:
        obs_a, _ = env_a.reset(seed=seed)
        obs_b, _ = env_b.reset(seed=seed)
        np.testing.assert_array_equal(obs_a, obs_b)
        np.testing.assert_array_equal(env_a.skeleton, env_b.skeleton)
        assert env_a.board.y == env_b.board.y


def test_the_same_seeds_give_the_same_numbers(tmp_path) -> None:
    args = ("--task", "drawer", "--episodes", "3", "--controllers", "scripted", "--human", "erratic", "--seed", "2")
    runs = [_run(*args, "--out", str(tmp_path / name)) for name in ("a", "b")]
    assert all(r.exit_code == 0 for r in runs), [r.output for r in runs]
    a, b = (json.loads((tmp_path / name / "results.json").read_text()) for name in ("a", "b"))
    assert _without_timing(a) == _without_timing(b)


def test_two_workers_give_the_results_of_one() -> None:
    ev = pe.PlannerEval("pick_place", ("mpc", "scripted"), 4, 3, pe.parse_human("erratic"), max_steps=40)
    one, two = pe.run(ev, workers=1), pe.run(ev, workers=2)
    assert [r.seed for r in two["mpc"]] == [3, 4, 5, 6]
    assert _rows(one) == _rows(two)


def test_the_limited_mpc_never_collides_with_the_erratic_worker() -> None:
    ev = pe.PlannerEval("pick_place", ("mpc",), 6, 0, pe.parse_human("erratic"), ssm=True, max_steps=60)
    results = pe.run(ev)["mpc"]
    assert not any(r.collision for r in results)
    assert any(r.contact_while_stopped for r in results)  # the worker does walk into the standing robot


def _motions_file(tmp_path):
    path = tmp_path / "motions.npz"
    save_3d(path, {"S1": {f"Reach {i}": c.astype(np.float32) for i, c in enumerate(default_reach_clips(n=2))}},
            joints=17)
    return path


def test_mocap_replays_the_file_named_by_the_environment_at_its_stand(tmp_path, monkeypatch) -> None:
    path = _motions_file(tmp_path)
    monkeypatch.setenv(pe.HRC_MOTIONS_ENV, str(path))
    worker = pe.parse_human("mocap")
    assert (worker.kind, worker.clip_path, worker.stand_x_m) == ("clip", str(path), pe.MOCAP_STAND_X_M)
    env, _ = pe.PlannerEval("button_press", ("scripted",), 1, 0, worker).build("scripted")
    env.reset(seed=0)
    assert abs(np.median(env.human.clips[0][:, 0, 0]) - pe.MOCAP_STAND_X_M) < 0.1  # pelvis x near the stand


def test_mocap_file_spec_names_its_file(tmp_path) -> None:
    path = _motions_file(tmp_path)
    assert pe.parse_human(f"mocap:{path}").clip_path == str(path)


def test_a_recorded_worker_is_replayed_where_the_cameras_saw_it(tmp_path) -> None:
    """Bus recording -> `hdt data from-recording` -> `--human recorded:FILE.npz`: the skeletons as they were."""
    from hdt_service.sim.human import standing_skeleton
    from hdt_service.twin import schema as s
    from hdt_service.twin.recording import RecordLine, encode_line

    seen = standing_skeleton(stand_xy=np.array([0.42, 0.17]))  # not the env's stand (0.55, 0), nor mocap's 0.8
    rec = tmp_path / "cell.jsonl"
    t0 = 1_700_000_000_000_000_000
    with rec.open("wb") as f:
        for i in range(120):  # 4 s at 30 Hz, the hand moving along y
            joints = seen.copy()
            joints[16, 1] += 0.002 * i
            msg = s.skeleton_from_array(joints, track="0", t_ns=t0 + i * 33_333_333, seq=i)
            f.write(encode_line(RecordLine.of("hdt/cell0/human/0/skeleton", msg.t_ns, s.encode(msg))))
    out = tmp_path / "worker.npz"
    assert CliRunner().invoke(app, ["data", "from-recording", str(rec), "--out", str(out)]).exit_code == 0
    worker = pe.parse_human(f"recorded:{out}")
    assert (worker.kind, worker.clip_path, worker.stand_x_m) == ("recorded", str(out), None)
    env, _ = pe.PlannerEval("pick_place", ("mpc",), 1, 0, worker).build("mpc")
    clip = env.human.clips[0]
    assert np.abs(clip[0] - seen).max() < 1e-5  # not moved, not turned
    assert clip[-1, 16, 1] - clip[0, 16, 1] == pytest.approx(0.002 * 119, abs=1e-3)
    with pytest.raises(pe.PlannerEvalError, match="from-recording"):
        pe.parse_human(f"recorded:{tmp_path / 'none.npz'}")


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--controllers", "mpc,telepathic"], ["unknown controller 'telepathic'"]),
        (["--controllers", "mpc,mpc"], ["'mpc' twice"]),
        (["--task", "juggle"], ["--task must be one of pick-place, button, drawer"]),
        (["--human", "ghost"], ["--human must be one of"]),
        (["--human", "mocap:/nonexistent/motions.npz"], ["no such file"]),
        (["--episodes", "0"], ["'--episodes'"]),
        (["--ssm", "maybe"], ["--ssm must be on or off"]),
        (["--controllers", "ppo", "--policy", "/nonexistent/policy"], ["no ppo policy for button_press"]),
        (["--mpc", "foo=1"], ["--mpc 'foo=1'", "KEY one of horizon, q_pos, w_path"]),
        (["--mpc", "w_path"], ["expected KEY=VALUE"]),
        (["--mpc", "w_path=abc"], ["'abc' is not a number"]),
        (["--mpc", "w_path=-1"], ["finite number >= 0"]),
        (["--mpc", "q_pos=nan"], ["finite number >= 0"]),
        (["--mpc", "horizon=2.5"], ["horizon must be a whole number >= 1"]),
        (["--mpc", "ssm=1"], ["KEY one of"]),
    ],
)
def test_a_bad_argument_is_one_error_line_and_exit_2(tmp_path, args: list[str], words: list[str]) -> None:
    base = {"--task": "button", "--controllers": "scripted", "--human": "erratic", "--episodes": "1"}
    for flag, value in zip(args[::2], args[1::2], strict=True):
        base[flag] = value
    res = _run(*(x for kv in base.items() for x in kv), "--out", str(tmp_path / "out"))
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.output
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_mpc_settings_reach_every_mpc_and_are_recorded(tmp_path) -> None:
    """``--mpc`` sets the MPC alone, the hybrid's base and the switcher's far side; results.json says so."""
    from hdt_service.planning.mpc import MPCController

    assert pe.parse_mpc(["w_path=0", "horizon=12"]) == (("w_path", 0.0), ("horizon", 12))
    with pytest.raises(pe.PlannerEvalError, match="sets w_path twice"):
        pe.parse_mpc(["w_path=0", "w_path=1"])
    ev = pe.PlannerEval("button_press", ("mpc", "hybrid", "switcher"), 1, 0,
                        mpc=pe.parse_mpc(["w_path=0", "horizon=12"]))
    for name in ev.controllers:
        _, ctrl = ev.build(name)
        inner = ctrl.controller  # inside the separation limit
        mpcs = [inner] if name == "mpc" else [inner.base] if name == "hybrid" else [inner.far, inner.near.base]
        for m in mpcs:
            assert isinstance(m, MPCController) and (m.cfg.w_path, m.cfg.horizon) == (0.0, 12), name
    res = _run("--task", "button", "--episodes", "1", "--controllers", "mpc", "--mpc", "w_path=0",
               "--out", str(tmp_path / "o"))
    assert res.exit_code == 0, res.output
    results = json.loads((tmp_path / "o" / "results.json").read_text())
    assert results["mpc"] == {"w_path": 0.0} and list(results)[-1] == "controllers"


def test_mocap_without_the_recorded_motions_is_one_error_line(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(pe.HRC_MOTIONS_ENV, str(tmp_path / "missing.npz"))
    res = _run("--task", "button", "--controllers", "scripted", "--human", "mocap", "--out", str(tmp_path / "o"))
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [res.output.strip()]
    assert "recorded HRC motions not found" in res.output and "HDT_HRC_MOTIONS" in res.output
