"""``hdt serve router``: a Zenoh router from the Python package, where no ``zenohd`` is installed.

The same role as the ``eclipse/zenoh`` container of ``docker/compose.yaml``: it listens (default
``tcp/127.0.0.1:7447``, or ``HDT_ZENOH_LISTEN`` / ``--listen``), every hdt service connects to it as a
Zenoh client (``HDT_ZENOH_MODE=client``), and it routes publications, queries and liveliness between
them. ``hdt up`` starts one; tests restart it to check that the services reconnect. Multicast scouting
stays off unless ``HDT_ZENOH_MULTICAST_SCOUTING=true``. Routers of several machines form a mesh when each
lists the others in ``--connect`` (``docs/deployment.md``).
"""

from __future__ import annotations

import json
import logging
import threading

from hdt_service.config import DEFAULT_ENDPOINT, Settings
from hdt_service.lifecycle import stop_event
from hdt_service.logs import setup_logging

SERVICE = "router"
log = logging.getLogger(f"hdt.{SERVICE}")


def router_config(settings: Settings):  # -> zenoh.Config (zenoh is imported lazily)
    """The Zenoh configuration of the router: mode ``router``, the settings' listen (default
    ``tcp/127.0.0.1:7447``) and connect endpoints (other routers of a mesh), multicast scouting as set."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(settings.zenoh_multicast_scouting)))
    conf.insert_json5("listen/endpoints", json.dumps(list(settings.zenoh_listen) or [DEFAULT_ENDPOINT]))
    conf.insert_json5("connect/endpoints", json.dumps(list(settings.zenoh_connect)))
    return conf


def run(settings: Settings, stop: threading.Event | None = None) -> None:
    """Route until ``stop`` is set (SIGINT / SIGTERM when None)."""
    import zenoh

    setup_logging(SERVICE)
    log.info("effective config:\n%s", settings.describe())
    stop = stop_event(stop)
    with zenoh.open(router_config(settings)) as session:
        listen = list(settings.zenoh_listen) or [DEFAULT_ENDPOINT]
        log.info("router up: zid %s, listening on %s", session.zid(), ", ".join(listen))
        while not stop.wait(0.5):  # a timed wait: the signal handler runs between waits
            pass
    log.info("router stopped")
