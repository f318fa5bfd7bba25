"""Action generators of the synthetic human: bench work, walking, turning, sitting, bending, idling.

Each generator ``(body, rng, duration_s, extent) -> Controls`` plans a
purposeful movement sequence for one clip in a local frame (subject near the
origin, facing +x at the start; metres, z-up); :mod:`hdt_service.data.synth`
places the clip in the capture volume. ``extent`` (<= 1) shrinks how far the
subject travels, used when a clip does not fit all cameras' views.

One module per kind of motion: :mod:`.bench` (the six bench tasks),
:mod:`.locomotion` (walking, turning), :mod:`.sitting`, :mod:`.bending`,
:mod:`.idling`; :mod:`.common` holds what they share. Each names its
parameters as module constants with their units.
"""

from __future__ import annotations

from hdt_service.data.actions.bench import BENCH_TASKS, bench_generator
from hdt_service.data.actions.bending import bend
from hdt_service.data.actions.common import Generator
from hdt_service.data.actions.idling import idle
from hdt_service.data.actions.locomotion import turn, walk
from hdt_service.data.actions.sitting import sit

ACTIONS: dict[str, Generator] = {
    **{name: bench_generator(task) for name, task in BENCH_TASKS.items()},
    "Walk": walk,
    "Turn": turn,
    "Sit": sit,
    "Bend": bend,
    "Idle": idle,
}
"""Action groups (VideoPose3D-style names; takes are ``"Walk"``, ``"Walk 1"``, ...)."""

BENCH_ACTIONS = tuple(BENCH_TASKS)
"""The actions done standing at the bench (hand speeds stay below ~2 m/s)."""

__all__ = ["ACTIONS", "BENCH_ACTIONS", "Generator"]
