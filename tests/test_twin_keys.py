"""The key space: builders, parsing, and message/key consistency."""

from __future__ import annotations

import pytest

from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.keys import STREAM_TYPES, Keys, KeySpaceError, check_message_key, parse_key

K = Keys("cell0")


def test_keys_follow_the_design_key_space() -> None:
    assert K.skeleton("0") == "hdt/cell0/human/0/skeleton"
    assert K.keypoints2d("0") == "hdt/cell0/human/0/keypoints2d"
    assert K.object_pose("cup") == "hdt/cell0/object/cup/pose"
    assert K.robot_state == "hdt/cell0/robot/state"
    assert K.robot_command == "hdt/cell0/robot/command"
    assert K.plan == "hdt/cell0/plan"
    assert K.safety == "hdt/cell0/safety"
    assert K.task("t1") == "hdt/cell0/task/t1"
    assert K.twin == "hdt/cell0/twin"
    assert K.alive("twin") == "hdt/cell0/alive/twin"
    assert K.everything == "hdt/cell0/**"
    assert K.sim_render == "hdt/cell0/sim/render"


def test_every_message_parses_back_to_its_stream() -> None:
    for msg in samples.every_message(1):
        key = parse_key(K.for_message(msg))
        assert key.cell == "cell0"
        assert key.message_type is type(msg)
        check_message_key(key, msg)
    assert set(STREAM_TYPES.values()) == set(s.STREAM_MESSAGES)


@pytest.mark.parametrize(
    "key",
    ["hdt/cell0", "hdt/cell0/human/0", "hdt/cell0/robot/arm", "other/cell0/plan", "hdt/cell0/plan/x", "hdt//plan"],
)
def test_keys_outside_the_key_space_are_rejected(key: str) -> None:
    with pytest.raises(KeySpaceError, match="not an hdt stream key"):
        parse_key(key)


@pytest.mark.parametrize("bad", ["a/b", "*", "", "x y", "a$", "0\n"])
def test_ids_must_be_one_key_chunk(bad: str) -> None:
    with pytest.raises(KeySpaceError, match="key chunk"):
        K.skeleton(bad)


def test_a_message_on_another_tracks_key_is_a_key_mismatch() -> None:
    msg = samples.skeleton(1, track="3")
    with pytest.raises(s.MessageError) as e:
        check_message_key(parse_key(K.skeleton("4")), msg)
    assert e.value.reason == "key_mismatch"


def test_a_message_on_another_streams_key_is_wrong_schema() -> None:
    with pytest.raises(s.MessageError) as e:
        check_message_key(parse_key(K.plan), samples.skeleton(1))
    assert e.value.reason == "wrong_schema"


def test_task_progress_has_its_own_key_under_the_task() -> None:
    assert K.task_progress("t1") == "hdt/cell0/task/t1/progress"
    assert K.task_progresses == "hdt/cell0/task/*/progress"
    assert parse_key("hdt/cell0/task/t1/progress").stream == "task_progress"
    assert parse_key("hdt/cell0/task/t1").stream == "task"
