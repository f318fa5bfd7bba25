"""One service shape: a settings section per service, an injected bus, run(stop) / close(), serve()."""

from __future__ import annotations

import threading

import pytest
from pydantic import ValidationError

from hdt_service.services.base import serve
from hdt_service.services.simtwin import SimTwinSettings
from hdt_service.services.twin import TwinService, TwinSettings
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import free_tcp_port, hub_settings, node_settings, wait_for


def test_a_service_section_comes_from_double_underscore_variables(monkeypatch) -> None:
    monkeypatch.setenv("HDT_SIMTWIN__RATE_HZ", "30")
    monkeypatch.setenv("HDT_CELL", "cell7")
    st = SimTwinSettings()
    assert st.simtwin.rate_hz == 30.0 and st.cell == "cell7"


def test_a_service_section_comes_from_its_toml_table(monkeypatch, tmp_path) -> None:
    toml = tmp_path / "hdt.toml"
    toml.write_text('cell = "bench2"\n\n[simtwin]\ntask = "drawer_open"\ncommand_timeout_s = 0.2\n')
    monkeypatch.setenv("HDT_CONFIG", str(toml))
    st = SimTwinSettings()
    assert (st.cell, st.simtwin.task, st.simtwin.command_timeout_s) == ("bench2", "drawer_open", 0.2)


def test_a_bad_section_value_is_refused_by_field(monkeypatch) -> None:
    monkeypatch.setenv("HDT_TWIN__STATUS_INTERVAL_S", "0")
    with pytest.raises(ValidationError, match="status_interval_s"):
        TwinSettings()


def test_the_banner_prints_every_field_of_the_section() -> None:
    text = SimTwinSettings().describe()
    assert "  cell = 'cell0'" in text and "  simtwin.rate_hz = 50.0" in text and "  simtwin.task = 'pick_place'" in text


def test_serve_builds_the_service_on_its_bus_declares_it_alive_and_stops_on_the_event() -> None:
    port = free_tcp_port()
    stop, ready = threading.Event(), threading.Event()
    settings = hub_settings(port).extend(TwinSettings)
    runner = threading.Thread(target=serve, args=(TwinService, settings),
                              kwargs={"name": "twin", "hub": True, "stop": stop, "on_ready": lambda _s: ready.set()})
    runner.start()
    try:
        assert ready.wait(10), "the service never became ready"
        with Bus(node_settings(port), service="probe") as probe:
            watcher = probe.watch_alive()
            assert wait_for(lambda: "twin" in watcher.services(), 10)
            assert probe.snapshot(timeout=5).cell == "cell0"
    finally:
        stop.set()
        runner.join(timeout=10)
    assert not runner.is_alive()


def test_the_blas_pool_follows_hdt_blas_threads_and_a_bad_value_says_so(monkeypatch) -> None:
    from threadpoolctl import threadpool_info, threadpool_limits

    from hdt_service.services.base import limit_blas_threads

    def counts() -> list[int]:
        return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]

    original = counts()
    with threadpool_limits(limits=None):  # whatever the test sets is put back
        monkeypatch.setenv("HDT_BLAS_THREADS", "0")  # 0: the pool as it is, whatever the service asks
        limit_blas_threads(1)
        assert counts() == original
        monkeypatch.delenv("HDT_BLAS_THREADS")
        limit_blas_threads(1)
        assert counts() and set(counts()) == {1}
        monkeypatch.setenv("HDT_BLAS_THREADS", "two")
        with pytest.raises(ValueError, match="HDT_BLAS_THREADS='two': not a whole number"):
            limit_blas_threads(None)
    assert counts() == original
