"""The REST / websocket API and the dashboard of one cell (``hdt serve api``; ``docs/api.md``).

``app.create_app(settings, bus)`` builds the FastAPI app: one router per resource (``routers/``), the
durable task store (``store``), the live view of the bus (``live``), the websocket streams
(``streams``, ``fanout``), security guards (``security``), Prometheus metrics (``prometheus``),
pydantic models generated from the twin's msgspec Structs (``from_msgspec``, ``models``) and the
static dashboard (``static/``). The process around it is ``hdt_service/services/api.py``.
"""
