"""One source of truth: the API's pydantic models are generated from the twin's msgspec Structs and agree with them."""

from __future__ import annotations

import json
import time
from typing import get_args

import msgspec
import pytest
from pydantic import ValidationError

from hdt_service.api import models as m
from hdt_service.api.from_msgspec import literal_values, model_of
from hdt_service.config import Settings
from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.keys import Keys
from hdt_service.twin.state import TwinState

T0 = 1_700_000_000_000_000_000


def _snapshot() -> s.TwinSnapshot:
    state, keys = TwinState.from_settings(Settings()), Keys("cell0")
    for msg in samples.every_message(T0):
        state.record(keys.for_message(msg), msg, T0)
    return state.snapshot(T0, cell="cell0")


@pytest.mark.parametrize("msg", [*samples.every_message(T0), _snapshot()], ids=lambda x: type(x).__name__)
def test_the_generated_model_reads_and_writes_every_message_exactly_as_msgspec(msg) -> None:
    model = model_of(type(msg))
    wire = s.encode(msg)
    back = model.model_validate_json(wire)
    assert json.loads(back.model_dump_json(by_alias=True)) == json.loads(wire)


@pytest.mark.parametrize("cls", s.ALL_MESSAGES, ids=lambda c: c.__name__)
def test_the_generated_json_schema_has_the_fields_and_required_set_of_the_exported_one(cls) -> None:
    exported = s.json_schema(cls)
    generated = model_of(cls).model_json_schema(by_alias=True)
    assert set(generated["properties"]) == set(exported["properties"])
    assert set(generated.get("required", ())) == set(exported.get("required", ()))
    for name, prop in exported["properties"].items():
        if "enum" in prop:
            got = generated["properties"][name]
            assert set(got.get("enum", [got.get("const")])) == set(prop["enum"]), name


@pytest.mark.parametrize(
    ("cls", "field", "bad"),
    [(s.SafetyState, "alert", "panic"), (s.SafetyState, "speed_scale", 1.5), (s.Task, "id", "a/b"),
     (s.Plan, "controller", "magic"), (s.Skeleton, "joints", [[0.0, 0.0, 0.0]] * 16)],
)  # fmt: skip
def test_the_generated_model_refuses_what_msgspec_refuses(cls, field, bad) -> None:
    msg = next(x for x in samples.every_message(T0) if isinstance(x, cls))
    data = {**msgspec.to_builtins(msg), field: bad}
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert(data, cls)
    with pytest.raises(ValidationError):
        model_of(cls).model_validate(data)


def test_the_api_vocabulary_is_within_the_bus_vocabulary() -> None:
    assert set(get_args(m.ApiAssignee)) <= set(literal_values(s.Task, "assignee"))
    for kind in get_args(m.TaskKind):  # every kind is a valid bus Task.kind
        s.validate(s.Task(t_ns=T0, id="t1", kind=kind, status="pending"))
    sim_tasks = set(get_args(m.AdaptationCreate.model_fields["task"].annotation))
    assert sim_tasks <= set(get_args(m.TaskKind))


def test_task_target_fields_take_the_bus_types_and_bounds() -> None:
    m.TaskTarget(position=(0.1, 0.2, 0.3), object="cup-1")
    for bad in ({"position": (0.0, 0.0, 2e4)}, {"object": "a b"}, {"place": (0.0, float("nan"), 0.0)}):
        with pytest.raises(ValidationError):
            m.TaskTarget(**bad)


def test_a_stored_task_publishes_as_a_valid_bus_task() -> None:
    from hdt_service.api.store import TaskRow
    from hdt_service.api.tasks import bus_message

    now = time.time_ns()
    row = TaskRow(id="t1", kind="hand_over", target={"object": "wrench", "place": [0.1, 0.2, 0.3]}, priority=5,
                  assignee="human", state="running", created_ns=now, updated_ns=now, started_ns=now,
                  finished_ns=None, reason="", progress=0.4, stage="approach")  # fmt: skip
    msg = s.validate(bus_message(row, seq=3))
    assert (msg.status, msg.assignee, msg.progress, msg.target) == ("active", "human", 0.4, None)
