"""``/api/v1/cells``: the cells whose services are alive on the bus, and which one this API serves.

An API serves one cell (``HDT_CELL``: its tasks, twin and dashboard); a plant runs several through one
router or a mesh of routers (``docs/deployment.md``). This listing asks the bus for every liveliness token
``hdt/*/alive/*``, so a dashboard or an operator finds the other cells and their APIs.
"""

from __future__ import annotations

from fastapi import APIRouter, Depends
from pydantic import BaseModel, Field

from hdt_service.api.context import ApiContext, context
from hdt_service.twin.keys import ROOT

router = APIRouter(prefix="/api/v1/cells", tags=["cells"])
QUERY_TIMEOUT_S = 1.0


class CellView(BaseModel):
    cell: str = Field(description="the cell's name, the second chunk of its keys (hdt/<cell>/...)")
    alive: list[str] = Field(description="services whose liveliness tokens hdt/<cell>/alive/<service> are up")
    served: bool = Field(description="this API serves the cell (its tasks, twin and dashboard)")


class CellsView(BaseModel):
    served: str = Field(description="the cell this API serves (HDT_CELL)")
    cells: list[CellView] = Field(description="every cell with a live service on the bus, by name")


@router.get("", response_model=CellsView, summary="The cells on the bus and the one this API serves")
def cells(ctx: ApiContext = Depends(context)) -> CellsView:
    """Every cell with at least one live service (a liveliness query on ``hdt/*/alive/*``, answered within
    a second), and the one this API serves, listed even when none of its services is up."""
    live = ctx.require_live()
    found: dict[str, set[str]] = {ctx.settings.cell: set()}
    for reply in live.bus.session.liveliness().get(f"{ROOT}/*/alive/*", timeout=QUERY_TIMEOUT_S):
        if reply.ok is None:
            continue
        parts = str(reply.ok.key_expr).split("/")
        if len(parts) == 4 and parts[0] == ROOT and parts[2] == "alive":
            found.setdefault(parts[1], set()).add(parts[3])
    return CellsView(served=ctx.settings.cell, cells=[
        CellView(cell=c, alive=sorted(found[c]), served=c == ctx.settings.cell) for c in sorted(found)])
