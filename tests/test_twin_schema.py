"""Message schemas: round trips, validation on decode, and the exported JSON Schema files."""

from __future__ import annotations

import json

import jsonschema
import msgspec
import numpy as np
import pytest

from hdt_service.twin import samples
from hdt_service.twin import schema as s
from hdt_service.twin.schema_export import DEFAULT_OUT, render_all, stale_files

T = 1_700_000_000_000_000_000
MESSAGES = samples.every_message(T, seq=3)


def _ids(m: s.Message) -> str:
    return m.short


def _load_schema(cls: type[s.Message]) -> dict:
    return json.loads((DEFAULT_OUT / f"{cls.short}.schema.json").read_text())


def _reason(payload: bytes | str, expected: type[s.Message] | None = None) -> str:
    with pytest.raises(s.MessageError) as e:
        s.decode(payload, expected)
    return e.value.reason


def _skeleton_obj() -> dict:
    return json.loads(s.encode(MESSAGES[0]))


@pytest.mark.parametrize("msg", MESSAGES, ids=_ids)
def test_every_message_round_trips_through_json(msg: s.Message) -> None:
    payload = s.encode(msg)
    assert json.loads(payload)["schema"] == s.msg_schema(msg)
    assert s.decode(payload) == msg
    assert s.decode(payload, type(msg)) == msg


def test_every_stream_type_has_an_example() -> None:
    assert [type(m) for m in MESSAGES] == list(s.STREAM_MESSAGES)


def test_messages_carry_schema_t_ns_seq_and_frame_first() -> None:
    for msg in MESSAGES:
        keys = list(json.loads(s.encode(msg)))
        assert keys[:4] == ["schema", "t_ns", "seq", "frame"]


def test_committed_schema_files_are_up_to_date() -> None:
    assert stale_files(DEFAULT_OUT) == [], "run: python -m hdt_service.twin.schema_export"
    assert len(render_all()) == len(s.ALL_MESSAGES)


@pytest.mark.parametrize("msg", MESSAGES, ids=_ids)
def test_exported_schema_accepts_every_published_message(msg: s.Message) -> None:
    schema = _load_schema(type(msg))
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.Draft202012Validator(schema).validate(json.loads(s.encode(msg)))


def test_exported_snapshot_schema_is_self_contained_and_accepts_a_snapshot() -> None:
    entries = {
        f"hdt/cell0/{m.short}": s.StreamEntry(
            message=m, t_recv_ns=T, age_s=0.1, stale=False, stale_limit_s=2.0, count=1
        )
        for m in MESSAGES
    }
    snap = s.TwinSnapshot(t_ns=T, cell="cell0", streams=entries, drops={"bad_json": 2}, received=10, valid=8)
    schema = _load_schema(s.TwinSnapshot)
    assert "http" not in json.dumps(schema).replace(schema["$schema"], "").replace(schema["$id"], "")
    jsonschema.Draft202012Validator(schema).validate(json.loads(s.encode(snap)))
    assert s.decode(s.encode(snap), s.TwinSnapshot) == snap


@pytest.mark.parametrize(
    "mutate",
    [
        lambda o: o["joints"].pop(),  # 16 joints
        lambda o: o["confidence"].append(1.0),  # 18 confidences
        lambda o: o.__setitem__("extra", 1),  # unknown field
        lambda o: o.__setitem__("schema", "hdt.skeleton/2"),  # unknown version
        lambda o: o["joints"][0].append(0.0),  # 4 coordinates
        lambda o: o.__setitem__("track", "a/b"),  # not a key chunk
        lambda o: o.__setitem__("track", "a\n"),  # trailing newline (Python's $ would allow it)
        lambda o: o.__setitem__("t_ns", -1),
        lambda o: o["confidence"].__setitem__(0, 1.5),
    ],
)
def test_exported_schema_and_decoder_both_reject_a_bad_skeleton(mutate) -> None:
    obj = _skeleton_obj()
    mutate(obj)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft202012Validator(_load_schema(s.Skeleton)).validate(obj)
    with pytest.raises(s.MessageError):
        s.decode(json.dumps(obj))


def test_truncated_json_is_bad_json() -> None:
    assert _reason(s.encode(MESSAGES[0])[:-5]) == "bad_json"
    assert _reason(b"\xff\xfe not utf-8") == "bad_json"


def test_nan_and_infinity_literals_are_non_finite() -> None:
    text = s.encode(MESSAGES[0]).decode()
    assert _reason(text.replace("0.95", "NaN", 1)) == "non_finite"
    assert _reason(text.replace("0.95", "-Infinity", 1)) == "non_finite"


def test_a_number_overflowing_a_double_is_non_finite() -> None:
    assert _reason(s.encode(MESSAGES[0]).decode().replace("0.95", "1e999", 1)) == "non_finite"


def test_a_missing_or_unknown_schema_is_unknown_schema() -> None:
    assert _reason(b'{"t_ns": 1}') == "unknown_schema"
    assert _reason(b'{"schema": "hdt.nothing/1", "t_ns": 1}') == "unknown_schema"
    assert _reason(b"[1, 2, 3]") == "unknown_schema"
    assert _reason(b'{"schema": ["hdt.skeleton/1"], "t_ns": 1}') == "unknown_schema"  # unhashable tag
    assert _reason(b'{"schema": {"a": 1}}') == "unknown_schema"


def test_a_skeleton_without_17_joints_is_joint_count() -> None:
    obj = _skeleton_obj()
    obj["joints"] = obj["joints"][:16]
    assert _reason(json.dumps(obj)) == "joint_count"


def test_a_non_unit_quaternion_is_invalid() -> None:
    obj = json.loads(s.encode(MESSAGES[2]))
    obj["orientation"] = [1.0, 1.0, 0.0, 0.0]
    assert _reason(json.dumps(obj)) == "invalid"
    with pytest.raises(ValueError, match="unit quaternion"):
        msgspec.structs.replace(MESSAGES[2], orientation=(1.0, 1.0, 0.0, 0.0))


def test_keypoints_must_be_in_their_cameras_frame() -> None:
    obj = json.loads(s.encode(MESSAGES[1]))
    obj["frame"] = "world"
    assert _reason(json.dumps(obj)) == "invalid"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft202012Validator(_load_schema(s.Keypoints2D)).validate(obj)
    obj["frame"] = "camera:other"
    assert _reason(json.dumps(obj)) == "invalid"


def test_an_unknown_enum_value_is_invalid() -> None:
    obj = json.loads(s.encode(MESSAGES[6]))
    obj["alert"] = "panic"
    assert _reason(json.dumps(obj)) == "invalid"


def test_robot_state_lengths_must_agree_with_joint_names() -> None:
    obj = json.loads(s.encode(MESSAGES[3]))
    obj["joint_velocities"] = obj["joint_velocities"][:5]
    assert _reason(json.dumps(obj)) == "invalid"


def test_a_command_mode_needs_its_target() -> None:
    with pytest.raises(ValueError, match="needs joint_positions"):
        s.RobotCommand(t_ns=T, mode="joint_position")
    assert s.RobotCommand(t_ns=T, mode="stop").mode == "stop"


def test_decoding_with_an_expected_type_rejects_other_messages() -> None:
    assert _reason(s.encode(MESSAGES[2]), s.Skeleton) == "wrong_schema"


def test_validate_names_nan_in_a_hand_built_message() -> None:
    bad = msgspec.structs.replace(MESSAGES[6], d_rh=float("nan"))
    with pytest.raises(s.MessageError) as e:
        s.validate(bad)
    assert e.value.reason == "non_finite"


def test_skeleton_from_array_checks_shape_and_finiteness() -> None:
    with pytest.raises(s.MessageError, match=r"\(17, 3\)"):
        s.skeleton_from_array(np.zeros((16, 3)), track="0", t_ns=T, seq=0)
    joints = samples.STANDING_17.copy()
    joints[3, 1] = np.nan
    with pytest.raises(s.MessageError) as e:
        s.skeleton_from_array(joints, track="0", t_ns=T, seq=0)
    assert e.value.reason == "non_finite"
    sk = s.skeleton_from_array(samples.STANDING_17, track="7", t_ns=T, seq=1)
    np.testing.assert_allclose(sk.joints_array(), samples.STANDING_17)
