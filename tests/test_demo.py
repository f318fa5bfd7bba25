"""`hdt demo` end to end on the bundled sample (what `make demo` runs), on a free loopback port."""

from __future__ import annotations

import json
import math

import pytest

from hdt_service.services import demo
from hdt_service.twin.testing import free_tcp_port


@pytest.mark.slow
def test_demo_runs_the_whole_loop_and_reports_what_it_measured(tmp_path) -> None:
    res = demo.run(tmp_path, episodes=1, port=free_tcp_port())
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
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["live"]["skeletons_received"] == live["skeletons_received"]
    assert "Live twin" in (tmp_path / "summary.md").read_text()
