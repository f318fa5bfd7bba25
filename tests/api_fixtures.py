"""Fixtures of the API tests (``pytest_plugins = ("api_fixtures",)``): ``api``, one running server per module
on a temporary store beside a hub bus; ``http``, an httpx client of it (redirects not followed)."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
from api_server import RunningApi, running_api


@pytest.fixture(scope="module")
def api(tmp_path_factory) -> Iterator[RunningApi]:
    with running_api(tmp_path_factory.mktemp("api") / "api.db") as running:
        yield running


@pytest.fixture(scope="module")
def http(api: RunningApi) -> Iterator[httpx.Client]:
    with api.client(follow_redirects=False) as c:
        yield c
