"""Zenoh session configuration from settings: the embedded default, explicit endpoints, router mode."""

from __future__ import annotations

import json

import pytest

from hdt_service.config import DEFAULT_ENDPOINT, ConfigFileError, Settings
from hdt_service.twin.bus import LOOPBACK_ANY_PORT, zenoh_config


@pytest.fixture(autouse=True)
def _no_zenoh_env(monkeypatch) -> None:
    for name in ("MODE", "LISTEN", "CONNECT", "MULTICAST_SCOUTING"):
        monkeypatch.delenv(f"HDT_ZENOH_{name}", raising=False)
    monkeypatch.delenv("HDT_CONFIG", raising=False)


def _conf(settings: Settings, hub: bool) -> dict:
    c = zenoh_config(settings, hub=hub)
    return {k: json.loads(c.get_json(k)) for k in ("mode", "listen/endpoints", "connect/endpoints")} | {
        "multicast": json.loads(c.get_json("scouting/multicast/enabled"))
    }


def test_the_twin_listens_on_the_default_endpoint_and_connects_nowhere() -> None:
    c = _conf(Settings(), hub=True)
    assert c == {"mode": "peer", "listen/endpoints": [DEFAULT_ENDPOINT], "connect/endpoints": [], "multicast": False}


def test_other_services_connect_to_the_twin_and_listen_on_loopback_only() -> None:
    c = _conf(Settings(), hub=False)
    assert c["listen/endpoints"] == [LOOPBACK_ANY_PORT]
    assert c["connect/endpoints"] == [DEFAULT_ENDPOINT]
    assert c["multicast"] is False


def test_endpoints_from_the_environment_win(monkeypatch) -> None:
    monkeypatch.setenv("HDT_ZENOH_LISTEN", "tcp/127.0.0.1:17000")
    monkeypatch.setenv("HDT_ZENOH_CONNECT", "tcp/127.0.0.1:17001,tcp/127.0.0.1:17002")
    c = _conf(Settings(), hub=False)
    assert c["listen/endpoints"] == ["tcp/127.0.0.1:17000"]
    assert c["connect/endpoints"] == ["tcp/127.0.0.1:17001", "tcp/127.0.0.1:17002"]


def test_client_mode_connects_to_the_router(monkeypatch) -> None:
    monkeypatch.setenv("HDT_ZENOH_MODE", "client")
    monkeypatch.setenv("HDT_ZENOH_CONNECT", "tcp/zenoh:7447")
    c = _conf(Settings(), hub=True)
    assert (c["mode"], c["connect/endpoints"], c["listen/endpoints"]) == ("client", ["tcp/zenoh:7447"], [])


def test_a_missing_config_file_is_an_error_naming_it(monkeypatch) -> None:
    monkeypatch.setenv("HDT_CONFIG", "/nonexistent/hdt.toml")
    with pytest.raises(ConfigFileError, match=r"HDT_CONFIG=/nonexistent/hdt\.toml: no such file"):
        Settings()


def test_a_config_file_that_is_not_toml_is_an_error_naming_it(monkeypatch, tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("cell = [\n")
    monkeypatch.setenv("HDT_CONFIG", str(bad))
    with pytest.raises(ConfigFileError, match=r"bad\.toml: not valid TOML"):
        Settings()


def test_a_config_file_is_read(monkeypatch, tmp_path) -> None:
    good = tmp_path / "hdt.toml"
    good.write_text('cell = "bench7"\n')
    monkeypatch.setenv("HDT_CONFIG", str(good))
    assert Settings().cell == "bench7"
