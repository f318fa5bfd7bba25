"""`hdt demo` (what `make demo` runs): port checks, the loop's metrics, the whole loop end to end on free ports."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from typer.testing import CliRunner

from hdt_service.cli import app
from hdt_service.services import demo
from hdt_service.twin.ports import port_free
from hdt_service.twin.testing import free_tcp_port


@contextmanager
def _taken_port() -> Iterator[int]:
    """A loopback port something listens on (as zenohd or `hdt serve twin` would) for the block's duration."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        yield int(sock.getsockname()[1])


def test_a_taken_port_given_with_port_is_refused_naming_the_flag(monkeypatch) -> None:
    monkeypatch.delenv("HDT_ZENOH_LISTEN", raising=False)
    with _taken_port() as port, pytest.raises(demo.DemoError, match=f"127.0.0.1:{port} is taken.*--port"):
        demo.hub_settings(port)


def test_a_taken_hdt_zenoh_listen_is_refused_naming_the_variable(monkeypatch) -> None:
    with _taken_port() as port:
        monkeypatch.setenv("HDT_ZENOH_LISTEN", f"tcp/127.0.0.1:{port}")
        with pytest.raises(demo.DemoError, match=r"HDT_ZENOH_LISTEN=.* is taken"):
            demo.hub_settings(None)


def test_a_taken_default_port_falls_back_to_a_free_one(monkeypatch) -> None:
    monkeypatch.delenv("HDT_ZENOH_LISTEN", raising=False)
    with _taken_port() as port:
        monkeypatch.setattr(demo, "DEFAULT_PORT", port)
        (endpoint,) = demo.hub_settings(None).zenoh_listen
        chosen = int(endpoint.rsplit(":", 1)[1])
        assert chosen != port and port_free(chosen)


def test_hdt_demo_on_a_taken_port_says_so_in_one_line_before_any_service_starts(monkeypatch, tmp_path) -> None:
    def no_work(*args, **kwargs):
        raise AssertionError("the loop started before the port check")

    monkeypatch.setattr(demo, "run_loop", no_work)
    with _taken_port() as port:
        res = CliRunner().invoke(app, ["demo", "--headless", "--port", str(port), "--out", str(tmp_path / "d")])
    assert res.exit_code == 2, res.output
    assert res.output.strip().startswith("error:") and len(res.output.strip().splitlines()) == 1, res.output
    assert f"127.0.0.1:{port} is taken" in res.output and "--port" in res.output
    assert not (tmp_path / "d").exists()


def test_the_loop_metrics_count_edges_not_messages() -> None:
    from hdt_service.twin import schema as s

    m = demo.LoopMetrics()
    for i, (stop, coll, d) in enumerate([(False, False, 0.5), (True, False, 0.1), (True, False, 0.08),
                                         (False, False, 0.3), (True, True, 0.0), (False, False, 0.4),
                                         (False, True, 0.0), (False, True, 0.0), (False, False, 0.3)]):  # fmt: skip
        m.safety(i, s.SafetyState(t_ns=1, d_rh=d, d_ro=0.2, separation_limit=0.1, alert="info",
                                  protective_stop=stop, collision=coll))  # fmt: skip
    for c in ("idle", "mpc", "mpc", "protective_stop", "mpc", "ppo", "ppo", "protective_stop", "mpc"):
        m.plan(0, s.Plan(t_ns=1, controller=c, waypoints=(), horizon_s=0.0))
    out = m.summary()
    assert out["protective_stops"] == 2 and out["min_separation_m"] == 0.0
    assert out["collisions"] == 1 and out["contacts_while_stopped"] == 1  # moving robot vs held robot
    assert out["controller_switches"] == 2  # mpc -> ppo -> mpc; holding in between is no switch
    assert out["latency_ms"]["keypoints_to_skeleton"] == {"p50": None, "p99": None, "n": 0}


@pytest.mark.slow
def test_hdt_demo_headless_runs_the_whole_loop_and_writes_the_summary(tmp_path) -> None:
    out = tmp_path / "demo"
    res = CliRunner().invoke(app, ["demo", "--headless", "--out", str(out), "--port", str(free_tcp_port()),
                                   "--api-port", str(free_tcp_port())])  # fmt: skip
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    print(json.dumps({k: summary[k] for k in list(summary)[:6]}, indent=1))
    assert list(summary)[:6] == ["task_result", "collisions", "min_separation_m", "controller_switches",
                                 "protective_stops", "latency_ms"]  # fmt: skip
    assert summary["task_result"] == "succeeded", (summary, (out / "services.log").read_text()[-3000:])
    assert summary["collisions"] == 0
    # the worker came close; it may touch the held arm (counted apart), never a moving one (collisions above)
    assert 0.0 <= summary["min_separation_m"] < 0.5
    assert isinstance(summary["controller_switches"], int) and isinstance(summary["protective_stops"], int)
    for stage in demo.STAGES:
        lat = summary["latency_ms"][stage]
        assert lat["n"] > 100 and 0 < lat["p50"] <= lat["p99"], (stage, lat)
    assert summary["loop"]["messages"]["skeletons"] > 500
    # the loop on perception alone: the cube's pose from the estimator set the task's target
    assert summary["loop"]["messages"]["object_poses"] > 10
    # (a fresh install compiles the estimator's kernels: before it is up, not while the robot approaches)
    log_lines = [ln for ln in (out / "services.log").read_text().splitlines()
                 if ln.startswith(("objects", "planner")) and ("hdt.objects: " in ln or "warmed" in ln)]
    assert summary["loop"]["approach_without_target"] < 0.5, (summary["loop"], log_lines[-12:])
    age = summary["loop"]["object_pose_age_ms"]
    assert age["n"] > 10 and 0 < age["p50"] <= age["p99"], age
    assert summary["run"]["version"] and summary["run"]["seconds"] > 0
    assert (out / "live.rrd").stat().st_size > 0 and (out / "services.log").stat().st_size > 0
    assert "dashboard: http://127.0.0.1:" in res.output and "API token: " in res.output
    snapshot = json.loads((out / "twin_snapshot.json").read_text())
    assert "hdt/cell0/robot/state" in snapshot["streams"]
    assert "succeeded" in (out / "summary.md").read_text()


def test_the_loop_metrics_split_the_held_time_by_what_held_the_arm() -> None:
    from hdt_service.twin import schema as s

    m = demo.LoopMetrics()
    ms = 1_000_000
    m.task_assigned_ns, m.task_finished_ns = 40 * ms, 90 * ms
    # (time ms, stop, causes), 20 ms apart, one gap of 2 s (the planner silent: counted as HOLD_GAP_S only)
    seq = [(0, True, ("worker_unknown",)), (20, True, ("worker_unknown",)), (40, False, ()),
           (60, True, ("separation",)), (80, True, ("separation", "worker_unknown")), (100, True, ("separation",)),
           (2100, True, ("separation",)), (2120, False, ()), (2140, True, ())]  # fmt: skip
    for t, stop, causes in seq:
        m.safety(t * ms, s.SafetyState(t_ns=t * ms, d_rh=0.3, d_ro=None, separation_limit=0.2,
                                       alert="stop" if stop else "clear", protective_stop=stop,
                                       stop_causes=causes))  # fmt: skip
    out = m.summary()
    assert out["protective_stops"] == 3
    causes = out["stop_causes"]
    assert list(causes) == ["separation", "worker_unknown", "unstated"]  # most held first
    assert causes["separation"] == {"stops": 1, "held_s": pytest.approx(0.06 + demo.HOLD_GAP_S),
                                    "held_in_task_s": pytest.approx(0.04)}  # fmt: skip (60-100 ms in the task)
    # before the task (0-40 ms) and joined the separation stop once (80-100 ms)
    assert causes["worker_unknown"] == {"stops": 2, "held_s": pytest.approx(0.06), "held_in_task_s": 0.02}
    assert causes["unstated"] == {"stops": 1, "held_s": 0.0, "held_in_task_s": 0.0}  # a planner without causes
    assert "separation 1 stops" in demo.summary_markdown(demo.DemoResult(loop=out))


def test_latencies_pair_messages_by_arrival_time_not_by_handling_order() -> None:
    from hdt_service.twin import schema as s

    m = demo.LoopMetrics()
    ms = 1_000_000
    sk = s.Skeleton(t_ns=100 * ms, track="0", joints=[[0.0, 0.0, 0.0]] * 17, confidence=[1.0] * 17)
    cmd = s.RobotCommand(t_ns=1, mode="stop")
    state = s.RobotState(t_ns=1, model="ur3", joint_names=("j",), joint_positions=(0.0,), joint_velocities=(0.0,),
                         ee_position=(0.0, 0.0, 0.0), ee_orientation=(1.0, 0.0, 0.0, 0.0))  # fmt: skip
    # the command handler runs ahead of the skeleton handler: arrival times decide
    for t in (95, 106, 130):
        m.command(t * ms, cmd)
    m.skeleton(104 * ms, sk)  # frame at 100 ms, arrived at 104 ms
    m.state(110 * ms, state)
    lat = m.latencies_ms()
    assert lat["keypoints_to_skeleton"].tolist() == [4.0]
    assert lat["skeleton_to_command"].tolist() == [2.0]  # 104 -> the command at 106, not 95 or 130
    assert lat["keypoints_to_command"].tolist() == [6.0]
    assert lat["command_to_state"].tolist() == [15.0, 4.0]  # 95 -> 110, 106 -> 110; 130 has no state after it
    # a skeleton before the planner's first command is not paired with it (no command was due yet)
    m2 = demo.LoopMetrics()
    m2.skeleton(20 * ms, sk)  # perception streams before the task: no command is due
    for t_skel, t_cmd in ((60, 61), (104, 106)):
        m2.command(t_cmd * ms, cmd)
        m2.skeleton(t_skel * ms, sk)
    lat2 = m2.latencies_ms()
    assert lat2["skeleton_to_command"].tolist() == [2.0]  # 60 arrived before the first command (61) too
    assert lat2["keypoints_to_skeleton"].tolist() == [-80.0, -40.0, 4.0]
