"""The websockets: ``/ws/twin?rate=HZ`` (the twin, 1-60 Hz) and ``/ws/alerts`` (safety alerts as they come).

Each client gets its own bounded queue (drop-oldest) and its own sending task, so a client that
reads slowly, or not at all, loses its own oldest frames and never delays the others. A bad
``rate`` closes the socket with code 1008 and the reason; past ``ws_max_clients`` clients, 1013.
"""

from __future__ import annotations

import asyncio
import contextlib

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from hdt_service.api.context import ws_context
from hdt_service.api.fanout import ClientQueue
from hdt_service.api.streams import LiveStreams, RateError, parse_rate
from hdt_service.twin import schema as s

router = APIRouter()
POLICY_VIOLATION, TRY_AGAIN_LATER, UNAVAILABLE = 1008, 1013, 1011


def close_reason(text: str) -> str:
    """``text`` cut to the 123 bytes of UTF-8 a close frame's reason may hold."""
    return text.encode("utf-8")[:123].decode("utf-8", "ignore")


async def _pump(ws: WebSocket, q: ClientQueue) -> None:
    while True:
        await ws.send_text(await q.get())


async def _until_closed(ws: WebSocket) -> None:
    """Read (and ignore) what the client sends until it closes: how a disconnect is noticed."""
    while True:
        message = await ws.receive()
        if message["type"] == "websocket.disconnect":
            return


async def _serve(ws: WebSocket, q: ClientQueue) -> None:
    tasks = [asyncio.create_task(_pump(ws, q)), asyncio.create_task(_until_closed(ws))]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError, OSError):
                await t


async def _admit(ws: WebSocket) -> LiveStreams | None:
    """The streams, or None after closing the socket with the reason (not on the bus yet, too many clients)."""
    streams = ws_context(ws).streams
    if streams is None:
        await ws.close(code=UNAVAILABLE, reason="the API is not connected to the bus yet")
        return None
    if streams.full():
        await ws.close(code=TRY_AGAIN_LATER, reason=f"{streams.max_clients} websocket clients already")
        return None
    return streams


@router.websocket("/ws/twin")
async def ws_twin(ws: WebSocket) -> None:
    """The twin snapshot (``hdt.twin_snapshot/1`` JSON text frames) at ``rate`` Hz (default 10)."""
    await ws.accept()
    try:
        rate = parse_rate(ws.query_params.get("rate"))
    except RateError as e:
        await ws.close(code=POLICY_VIOLATION, reason=close_reason(str(e)))
        return
    streams = await _admit(ws)
    if streams is None:
        return
    q = streams.join_twin(rate)
    try:
        await _serve(ws, q)
    finally:
        streams.leave_twin(rate, q)


@router.websocket("/ws/alerts")
async def ws_alerts(ws: WebSocket) -> None:
    """Safety alerts (``hdt.safety/1`` JSON text frames): the latest safety state at once, then every change of
    alert level, protective stop, stale worker or collision, the moment the API receives it."""
    await ws.accept()
    streams = await _admit(ws)
    if streams is None:
        return
    q = streams.alerts.join()
    live = ws_context(ws).live
    current = None if live is None else live.latest(live.bus.keys.safety)[0]
    if current is not None:  # where things stand, then every change
        q.put(s.encode(current).decode())
    try:
        await _serve(ws, q)
    finally:
        streams.alerts.leave(q)
