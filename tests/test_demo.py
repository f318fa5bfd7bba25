"""`hdt demo` end to end on the bundled sample (what `make demo` runs), on a free loopback port."""

from __future__ import annotations

import json
import math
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


def test_hdt_demo_on_a_taken_port_says_so_in_one_line_before_any_lifter_work(monkeypatch, tmp_path) -> None:
    def no_work(*args, **kwargs):
        raise AssertionError("the lifter step started before the port check")

    monkeypatch.setattr(demo, "evaluate_lifters", no_work)
    with _taken_port() as port:
        res = CliRunner().invoke(app, ["demo", "--port", str(port), "--out", str(tmp_path / "d")])
    assert res.exit_code == 2, res.output
    assert res.output.strip().startswith("error:") and len(res.output.strip().splitlines()) == 1, res.output
    assert f"127.0.0.1:{port} is taken" in res.output and "--port" in res.output
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_demo_runs_the_whole_loop_and_reports_what_it_measured(tmp_path, capfd) -> None:
    res = demo.run(tmp_path, episodes=1, port=free_tcp_port())
    assert "1/3 lifters: 100%" in capfd.readouterr().err  # the lifter step's progress bar
    assert set(res.lifters) == {"ac-hpe", "ac-hpe-full", "tcn", "mlp"}
    assert all(math.isfinite(m["p1_mm"]) and m["p1_mm"] > 0 for m in res.lifters.values())
    for name in res.lifters:
        assert (tmp_path / "eval" / name / "results.json").is_file()
    live = res.live
    assert live["frames_sent"] == 150
    assert live["skeletons_received"] >= 140  # the last look-ahead frames are never owed
    assert math.isfinite(live["world_mpjpe_mm"]) and live["latency_ms_p50"] > 0
    assert "hdt/cell0/human/0/skeleton" in live["twin_streams"]
    assert (tmp_path / "live.rrd").stat().st_size > 0
    assert set(res.sim) == {"hdt/PickPlace-v0", "hdt/ButtonPress-v0", "hdt/DrawerOpen-v0"}
    assert (tmp_path / "eval" / "models.png").stat().st_size > 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["live"]["skeletons_received"] == live["skeletons_received"]
    assert summary["run"]["version"] and summary["run"]["started"] and summary["run"]["seconds"] > 0
    assert "Live twin" in (tmp_path / "summary.md").read_text()
