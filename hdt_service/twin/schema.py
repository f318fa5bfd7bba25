"""Message schemas of the live twin: one msgspec Struct per message, JSON on the wire.

Every message is a JSON object carrying ``schema`` (name and version, e.g.
``"hdt.skeleton/1"``), ``t_ns`` (integer nanoseconds since the epoch, when the
content was valid), ``seq`` (monotonic per stream, from 0) and ``frame`` (the
coordinate frame of every position in it: ``"world"`` is z-up metres with the
robot base at the origin; a camera frame is ``"camera:<id>"``, x right, y down,
z forward). Units are metres, seconds, radians; quaternions are (w, x, y, z).

Decoding validates beyond JSON types: every number is finite and within bounds
(NaN / infinity are rejected), skeletons have exactly 17 joints (H36M-17
order), quaternions have unit norm (±1e-3), enums are closed, lengths that must
agree do, unknown fields are rejected. Construction runs the cross-field checks
too; :func:`validate` runs all of them (encode + decode) on a hand-built message.

Usage::

    from hdt_service.twin import schema as s

    msg = s.Skeleton(track="0", t_ns=time.time_ns(), seq=0, joints=joints_17x3, confidence=(1.0,) * 17)
    payload = s.encode(msg)           # bytes, UTF-8 JSON
    back = s.decode(payload)          # -> Skeleton (any message, dispatched on "schema")
    s.decode(payload, s.Skeleton)     # only a Skeleton, else MessageError

Non-Python clients get the same contract from ``docs/schemas/<name>.schema.json``
(JSON Schema draft 2020-12), written by ``python -m hdt_service.twin.schema_export``.
Checks a JSON Schema cannot express (quaternion norm, equal lengths) are named in
each field's description.
"""

from __future__ import annotations

import inspect
import math
from typing import Annotated, Any, ClassVar, Literal, TypeVar

import msgspec
import numpy as np
from msgspec import Meta

# ----------------------------------------------------------------- scalars --
# Bounds make non-finite numbers invalid (and say so in the exported JSON Schema);
# JSON itself cannot carry NaN, and msgspec rejects numbers that overflow to inf.
BOUND = 1e9
Real = Annotated[float, Meta(ge=-BOUND, le=BOUND, description="finite real number")]
Metres = Annotated[float, Meta(ge=-1e4, le=1e4, description="metres, finite")]
Distance = Annotated[float, Meta(ge=0.0, le=1e4, description="non-negative distance, metres")]
Seconds = Annotated[float, Meta(ge=0.0, le=1e6, description="non-negative duration, seconds")]
Unit = Annotated[float, Meta(ge=0.0, le=1.0, description="fraction in [0, 1]")]
Pixel = Annotated[float, Meta(ge=-1e5, le=1e5, description="pixels, finite")]
QuatComponent = Annotated[float, Meta(ge=-1.001, le=1.001)]
TimeNs = Annotated[int, Meta(ge=0, le=2**63 - 1, description="integer nanoseconds since the Unix epoch")]
Seq = Annotated[int, Meta(ge=0, le=2**63 - 1, description="monotonic sequence number per stream")]
# ``(?!\n)$``: Python's ``$`` also matches before a trailing newline, ECMA-262's does not; this is exact in both.
KeyChunk = Annotated[
    str,
    Meta(pattern=r"^[A-Za-z0-9_.-]{1,64}(?!\n)$", description="one key chunk: letters, digits, _ . - (no / * $ ? #)"),
]
Frame = Annotated[
    str,
    Meta(pattern=r"^[A-Za-z0-9_.:-]{1,64}(?!\n)$", description='coordinate frame: "world" or "camera:<id>"'),
]
CameraFrame = Annotated[
    str,
    Meta(pattern=r"^camera:[A-Za-z0-9_.-]{1,64}(?!\n)$", description='image frame "camera:<id>" of the message camera'),
]
Name = Annotated[str, Meta(min_length=1, max_length=128)]
Text = Annotated[str, Meta(max_length=4096)]

Vec3 = Annotated[tuple[Metres, Metres, Metres], Meta(description="(x, y, z) metres")]
Quat = Annotated[
    tuple[QuatComponent, QuatComponent, QuatComponent, QuatComponent],
    Meta(description="unit quaternion (w, x, y, z); decoders reject |q| outside 1 ± 1e-3"),
]
QUAT_TOL = 1e-3
NUM_JOINTS = 17
Joints3D = Annotated[
    tuple[Vec3, ...],
    Meta(min_length=NUM_JOINTS, max_length=NUM_JOINTS, description="17 joints, H36M-17 order, (x, y, z) metres"),
]
Joints2D = Annotated[
    tuple[tuple[Pixel, Pixel], ...],
    Meta(min_length=NUM_JOINTS, max_length=NUM_JOINTS, description="17 joints, H36M-17 order, (u, v) pixels"),
]
Confidence17 = Annotated[
    tuple[Unit, ...], Meta(min_length=NUM_JOINTS, max_length=NUM_JOINTS, description="per-joint confidence in [0, 1]")
]
Missing17 = Annotated[
    tuple[bool, ...],
    Meta(min_length=NUM_JOINTS, max_length=NUM_JOINTS, description="per joint: True = not observed in 2D"),
]
FrameIndex = Annotated[int, Meta(ge=0, le=2**63 - 1, description="index of the source frame (file order), from 0")]
Latency = Annotated[
    float, Meta(ge=0.0, le=1e6, description="seconds from t_ns (the source frame's time) to publication")
]
MAX_DOF = 64
JointVector = Annotated[tuple[Real, ...], Meta(max_length=MAX_DOF, description="one value per joint (rad or m)")]


class MessageError(ValueError):
    """A payload is not a valid hdt message; ``reason`` is one of :data:`DROP_REASONS`."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def _check_quat(q: tuple[float, ...] | None, field: str) -> None:
    if q is None:
        return
    n = math.sqrt(sum(c * c for c in q))
    if abs(n - 1.0) > QUAT_TOL:
        raise ValueError(f"{field} must be a unit quaternion (w, x, y, z), |q| = {n:.6f}")


# ---------------------------------------------------------------- messages --
class Message(msgspec.Struct, kw_only=True, frozen=True, forbid_unknown_fields=True, tag_field="schema"):
    """Fields every message carries (``schema`` is the tag, written first)."""

    t_ns: TimeNs
    seq: Seq = 0
    frame: Frame = "world"

    short: ClassVar[str] = "message"
    """Short name: the JSON Schema file is ``docs/schemas/<name>.schema.json``."""


class Skeleton(Message, tag="hdt.skeleton/1", kw_only=True):
    """A tracked human's 3D skeleton (H36M-17 joints) at ``t_ns``.

    ``joints``: 17 (x, y, z) metres in ``frame`` (normally ``world``); ``confidence``:
    per joint in [0, 1]; ``camera``: id of the source camera (None if fused; for a
    replay, the camera whose 2D keypoints went out alongside); ``source``: what made it,
    ``perception`` (lifted from 2D keypoints), ``replay`` (recorded 3D ground truth played
    back, ``hdt replay h36m:``) or ``sim`` (a simulated worker), so ground truth and lifted
    poses on the same key stay apart.

    Optional (absent from older publishers): ``missing``, 17 flags, True where the 2D joint was
    not observed (undetected beyond the perception service's fill limit: its 3D position is the
    lifter's guess and its ``confidence`` is 0); ``frame_index``, the index of the source frame
    (file order of an OpenPose folder, sorted image ids of a COCO file, the clip's frame);
    ``latency_s``, seconds from ``t_ns`` (the source frame's time) to this message's publication.
    """

    short: ClassVar[str] = "skeleton"
    track: KeyChunk
    joints: Joints3D
    confidence: Confidence17
    camera: KeyChunk | None = None
    source: Literal["perception", "replay", "sim"] = "perception"
    layout: Literal["h36m17"] = "h36m17"
    missing: Missing17 | None = None
    frame_index: FrameIndex | None = None
    latency_s: Latency | None = None

    def joints_array(self) -> np.ndarray:
        """``(17, 3)`` float64 metres in ``frame``."""
        return np.asarray(self.joints, dtype=np.float64)


class Keypoints2D(Message, tag="hdt.keypoints2d/1", kw_only=True):
    """A tracked human's 2D keypoints in one camera image (``frame`` must be ``camera:<camera>``).

    ``keypoints``: 17 (u, v) pixels, H36M-17 order; ``confidence`` per joint in
    [0, 1] (0 = not detected); ``res_w``/``res_h``: image size in pixels. Optional:
    ``frame_index`` (the source frame's index) and ``latency_s`` (seconds from ``t_ns`` to
    publication), as in :class:`Skeleton`.
    """

    short: ClassVar[str] = "keypoints2d"
    frame: CameraFrame
    track: KeyChunk
    camera: KeyChunk
    keypoints: Joints2D
    confidence: Confidence17
    res_w: Annotated[int, Meta(ge=1, le=100_000)]
    res_h: Annotated[int, Meta(ge=1, le=100_000)]
    layout: Literal["h36m17"] = "h36m17"
    frame_index: FrameIndex | None = None
    latency_s: Latency | None = None

    def __post_init__(self) -> None:
        if self.frame != f"camera:{self.camera}":
            raise ValueError(f"frame must be 'camera:{self.camera}' (the camera's image), got {self.frame!r}")


class ObjectPose(Message, tag="hdt.object_pose/1", kw_only=True):
    """The 6D pose of one object: ``position`` metres and ``orientation`` (w, x, y, z) in ``frame``.

    ``id`` is the object instance (a key chunk), ``model`` the name of its 3D
    model, ``confidence`` the estimator's score in [0, 1].
    """

    short: ClassVar[str] = "object_pose"
    id: KeyChunk
    model: Name
    position: Vec3
    orientation: Quat
    confidence: Unit = 1.0

    def __post_init__(self) -> None:
        _check_quat(self.orientation, "orientation")


class RobotState(Message, tag="hdt.robot_state/1", kw_only=True):
    """Measured robot state: joints (rad or m, rad/s or m/s), end-effector pose, gripper.

    ``joint_positions`` and ``joint_velocities`` have one entry per
    ``joint_names``; ``ee_position``/``ee_orientation`` are the tool frame in
    ``frame``; ``gripper`` is the opening fraction (0 closed, 1 fully open);
    ``link_positions`` (optional) are the world origins of ``link_names``, for
    drawing and distance checks; ``protective_stop`` says the robot side holds the arm
    (no fresh command, a ``stop`` command, a rejected command), ``stop_reason`` why.
    """

    short: ClassVar[str] = "robot_state"
    model: Name
    joint_names: Annotated[tuple[Name, ...], Meta(max_length=MAX_DOF)]
    joint_positions: JointVector
    joint_velocities: JointVector
    ee_position: Vec3
    ee_orientation: Quat
    gripper: Unit = 0.0
    link_names: Annotated[tuple[Name, ...], Meta(max_length=MAX_DOF)] = ()
    link_positions: Annotated[tuple[Vec3, ...], Meta(max_length=MAX_DOF)] = ()
    protective_stop: bool = False
    stop_reason: Annotated[str, Meta(max_length=256)] = ""

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        if len(self.joint_positions) != n or len(self.joint_velocities) != n:
            raise ValueError(
                f"joint_positions ({len(self.joint_positions)}) and joint_velocities "
                f"({len(self.joint_velocities)}) must have one entry per joint_names ({n})"
            )
        if len(self.link_positions) != len(self.link_names):
            raise ValueError(
                f"link_positions ({len(self.link_positions)}) must match link_names ({len(self.link_names)})"
            )
        _check_quat(self.ee_orientation, "ee_orientation")


CommandMode = Literal["joint_position", "joint_velocity", "ee_pose", "ee_delta", "stop"]
_MODE_NEEDS: dict[str, tuple[str, ...]] = {
    "joint_position": ("joint_positions",),
    "joint_velocity": ("joint_velocities",),
    "ee_pose": ("ee_position", "ee_orientation"),
    "ee_delta": ("ee_delta",),
    "stop": (),
}


class RobotCommand(Message, tag="hdt.robot_command/1", kw_only=True):
    """A command to the robot; ``mode`` says which target fields are set.

    * ``joint_position``: ``joint_positions`` (rad or m), ``joint_velocity``: ``joint_velocities`` (rad/s or m/s);
    * ``ee_pose``: ``ee_position`` (m) + ``ee_orientation`` (w, x, y, z) in ``frame``;
    * ``ee_delta``: ``ee_delta`` = (dx, dy, dz, dRx, dRy, dRz), metres and radians, in ``frame``;
    * ``stop``: protective stop, no target.

    ``gripper`` (optional) is the target opening fraction; ``speed_scale`` in
    [0, 1] is the speed-and-separation scaling already applied; ``controller``
    names the producer (``mpc``, ``ppo``...).
    """

    short: ClassVar[str] = "robot_command"
    mode: CommandMode
    joint_positions: JointVector = ()
    joint_velocities: JointVector = ()
    ee_position: Vec3 | None = None
    ee_orientation: Quat | None = None
    ee_delta: tuple[Real, Real, Real, Real, Real, Real] | None = None
    gripper: Unit | None = None
    speed_scale: Unit = 1.0
    controller: Annotated[str, Meta(max_length=64)] = ""

    def __post_init__(self) -> None:
        for field in _MODE_NEEDS[self.mode]:
            if not getattr(self, field):
                raise ValueError(f"mode {self.mode!r} needs {field}")
        _check_quat(self.ee_orientation, "ee_orientation")


class Waypoint(msgspec.Struct, kw_only=True, frozen=True, forbid_unknown_fields=True):
    """One point of a planned path: ``position`` metres, optional ``orientation`` (w, x, y, z),
    ``t_s`` seconds after the plan's ``t_ns``."""

    position: Vec3
    orientation: Quat | None = None
    t_s: Seconds = 0.0

    def __post_init__(self) -> None:
        _check_quat(self.orientation, "orientation")


Controller = Literal["geometric", "ppo", "mpc", "hybrid", "protective_stop", "idle"]


class Plan(Message, tag="hdt.plan/1", kw_only=True):
    """The planned end-effector path, the controller that produced it and its horizon (seconds)."""

    short: ClassVar[str] = "plan"
    controller: Controller
    waypoints: Annotated[tuple[Waypoint, ...], Meta(max_length=10_000)]
    horizon_s: Seconds
    task: KeyChunk | None = None


AlertLevel = Literal["clear", "warning", "slow", "stop"]
StopCause = Literal["separation", "worker_unknown", "inputs_stale", "service_lost", "robot_model", "controller"]
"""Why the planner holds the arm: the separation limit (the worker within the protective distance of a
standing robot); the worker unknown (skeleton stale or missing, "unknown and close"); the robot state or
scene missing or stale; a watched service's liveliness lost; a robot state the planner's model cannot take;
the controller failed to decide (or asked for a hold)."""


class SafetyState(Message, tag="hdt.safety/1", kw_only=True):
    """Speed-and-separation monitoring state.

    ``d_rh``: minimum robot-human distance, metres (None: no human known);
    ``d_ro``: minimum robot-obstacle distance (None: no obstacle); ``separation_limit``:
    the ISO/TS 15066 protective separation distance now; ``alert``: closed set of
    levels; ``protective_stop``: the robot is held; ``speed_scale`` in [0, 1];
    ``human_stale``: the skeleton is older than its staleness limit ("unknown and close");
    ``stop_causes``: in a protective stop, every :data:`StopCause` that holds the arm now (``reason``
    says each in words); empty while the robot may move.
    """

    short: ClassVar[str] = "safety"
    d_rh: Distance | None
    d_ro: Distance | None
    separation_limit: Distance
    alert: AlertLevel
    protective_stop: bool
    speed_scale: Unit = 1.0
    human_stale: bool = False
    collision: bool = False
    reason: Annotated[str, Meta(max_length=256)] = ""
    stop_causes: Annotated[tuple[StopCause, ...], Meta(max_length=8)] = ()


TaskStatus = Literal["pending", "active", "paused", "done", "failed", "cancelled"]
Assignee = Literal["robot", "human", "shared", "unassigned"]


class Task(Message, tag="hdt.task/1", kw_only=True):
    """One task of the cell (e.g. ``pick_place``, ``button``, ``drawer``) and its allocation and progress."""

    short: ClassVar[str] = "task"
    id: KeyChunk
    kind: Name
    status: TaskStatus
    assignee: Assignee = "unassigned"
    progress: Unit = 0.0
    target: Vec3 | None = None
    description: Text = ""


class Capsule(msgspec.Struct, kw_only=True, frozen=True, forbid_unknown_fields=True):
    """A capsule obstacle: segment ``a``-``b`` (world metres) swept by ``radius`` (metres)."""

    a: Vec3
    b: Vec3
    radius: Distance


TaskStage = Literal["approach", "manipulate", "execute", "done"]


class SceneState(Message, tag="hdt.scene/1", kw_only=True):
    """The task scene as the simulation twin (or a cell's own driver) runs it: what a planner needs besides humans.

    ``task``: the fixture being worked on (``pick_place``, ``button_press``, ``drawer_open``; None: no task);
    ``stage``: the task's stage; ``target``: P_t, the point the gripper must reach now; ``place``: P_p,
    where the manipulated thing must end up; ``obstacles``: static capsule hazards; ``plane_z``: the
    bench top the arm must stay above (None: none); ``board_y`` / ``board_velocity``: the moving
    target board on its track (metres, m/s); ``contacts``: simulated contacts of the robot with the
    worker or the scene now (``robot body-other geom``). World frame, metres.
    """

    short: ClassVar[str] = "scene"
    task: Name | None
    stage: TaskStage = "approach"
    target: Vec3 | None = None
    place: Vec3 | None = None
    obstacles: Annotated[tuple[Capsule, ...], Meta(max_length=64)] = ()
    plane_z: Real | None = 0.0
    board_y: Real = 0.0
    board_velocity: Real = 0.0
    contacts: Annotated[tuple[Annotated[str, Meta(max_length=128)], ...], Meta(max_length=64)] = ()


ProgressEvent = Literal["accepted", "stage", "succeeded", "failed"]


class TaskProgress(Message, tag="hdt.task_progress/1", kw_only=True):
    """The planner's progress on one assigned task, one message per event (key ``hdt/<cell>/task/<id>/progress``).

    ``event``: ``accepted`` (the planner took the task), ``stage`` (the task's stage changed),
    ``succeeded`` (the task is done) or ``failed`` (given up, ``reason`` says why); ``kind``: the
    task's kind as assigned; ``stage``: the task's stage now (None: unknown); ``progress``: the
    fraction of the task's stages completed, in [0, 1]; ``controller``: the controller driving the robot.
    """

    short: ClassVar[str] = "task_progress"
    id: KeyChunk
    kind: Name
    event: ProgressEvent
    stage: TaskStage | None = None
    progress: Unit = 0.0
    reason: Annotated[str, Meta(max_length=256)] = ""
    controller: Annotated[str, Meta(max_length=64)] = ""


STREAM_MESSAGES: tuple[type[Message], ...] = (
    Skeleton,
    Keypoints2D,
    ObjectPose,
    RobotState,
    RobotCommand,
    Plan,
    SafetyState,
    Task,
    SceneState,
    TaskProgress,
)
"""Every message that travels on a stream key, in key-space order."""

AnyMessage = (Skeleton | Keypoints2D | ObjectPose | RobotState | RobotCommand | Plan | SafetyState | Task | SceneState
              | TaskProgress)


# ---------------------------------------------------------------- snapshot --
class StreamEntry(msgspec.Struct, kw_only=True, frozen=True, forbid_unknown_fields=True):
    """The latest message of one stream as the twin holds it.

    ``t_recv_ns``: when the twin received it; ``age_s``: seconds since ``message.t_ns``
    at snapshot time (clamped at 0); ``stale``: ``age_s > stale_limit_s``; ``count``:
    messages received on this key.
    """

    message: AnyMessage
    t_recv_ns: TimeNs
    age_s: Annotated[float, Meta(ge=0.0, le=1e12)]
    stale: bool
    stale_limit_s: Seconds
    count: Annotated[int, Meta(ge=0)]


class TwinSnapshot(Message, tag="hdt.twin_snapshot/1", kw_only=True):
    """Reply of the ``hdt/<cell>/twin`` queryable: every stream's latest message, age, staleness,
    and the per-reason counters of dropped messages (``received = valid + sum(drops)``)."""

    short: ClassVar[str] = "twin_snapshot"
    cell: KeyChunk
    streams: dict[str, StreamEntry]
    drops: dict[str, Annotated[int, Meta(ge=0)]]
    received: Annotated[int, Meta(ge=0)]
    valid: Annotated[int, Meta(ge=0)]
    alive: tuple[KeyChunk, ...] = ()


ALL_MESSAGES: tuple[type[Message], ...] = (*STREAM_MESSAGES, TwinSnapshot)
BY_SCHEMA: dict[str, type[Message]] = {m.__struct_config__.tag: m for m in ALL_MESSAGES}
BY_NAME: dict[str, type[Message]] = {m.short: m for m in ALL_MESSAGES}

DROP_REASONS: tuple[str, ...] = (
    "oversize",  # payload longer than Settings.max_payload_bytes
    "bad_json",  # not UTF-8 JSON
    "non_finite",  # NaN, Infinity or a number that overflows a double
    "unknown_schema",  # no "schema" field, or one this version does not know
    "wrong_schema",  # a known message on a key (or subscription) meant for another
    "joint_count",  # a skeleton / keypoints message without exactly 17 joints
    "invalid",  # any other failed check (types, bounds, quaternion norm, enums ...)
    "too_deep",  # JSON nested deeper than MAX_NESTING (refused before parsing)
    "stream_limit",  # a new key while the twin keeps Settings.twin_max_streams fresh streams
    "key_mismatch",  # the message's track / object / task id differs from its key's
    "unknown_key",  # a key outside the key space
    "queue_full",  # the subscriber's queue overflowed; the oldest sample was dropped
    "handler_error",  # the subscriber's handler raised
    "internal_error",  # validation itself failed (a bug in hdt: logged with its traceback)
)

# ------------------------------------------------------------------ codecs --
_encoder = msgspec.json.Encoder()
_any_decoder = msgspec.json.Decoder(AnyMessage | TwinSnapshot)
_decoders: dict[type, msgspec.json.Decoder] = {}
_raw_decoder = msgspec.json.Decoder()
M = TypeVar("M", bound=Message)


def encode(msg: Message) -> bytes:
    """UTF-8 JSON bytes of ``msg`` (``schema`` first, every field present)."""
    return _encoder.encode(msg)


MAX_NESTING = 32
"""Deepest JSON nesting of arrays and objects a payload may have (a snapshot needs 6)."""


def nesting_depth(payload: bytes | bytearray | memoryview | str) -> int:
    """Deepest nesting of ``[``/``{`` outside JSON strings, by a linear scan in numpy (no parsing, no recursion).

    Malformed JSON gets some number; only well-formed payloads get their true depth.
    """
    raw = payload.encode("utf-8") if isinstance(payload, str) else bytes(payload)
    a = np.frombuffer(raw, dtype=np.uint8)
    idx = np.arange(a.size, dtype=np.int32)
    # a quote is escaped if an odd number of backslashes runs up to it
    last_plain = np.maximum.accumulate(np.where(a != ord("\\"), idx, -1))
    quotes = np.flatnonzero(a == ord('"'))
    before = np.where(quotes > 0, last_plain[np.maximum(quotes - 1, 0)], 0)
    run = np.where(quotes > 0, quotes - 1 - before, 0)
    toggles = np.zeros(a.size, dtype=np.int8)
    toggles[quotes[run % 2 == 0]] = 1
    outside = np.bitwise_xor.accumulate(toggles) == 0
    step = (np.isin(a, (ord("["), ord("{"))).astype(np.int32) - np.isin(a, (ord("]"), ord("}")))) * outside
    return int(np.cumsum(step).max(initial=0))


def decode(payload: bytes | bytearray | memoryview | str, expected: type[M] | None = None) -> M:
    """Decode and validate one message; raise :class:`MessageError` (with a reason) if invalid.

    A payload nested deeper than :data:`MAX_NESTING` is refused (``too_deep``) before any parser
    sees it. With ``expected``, any other (valid) message type is a ``wrong_schema`` error.
    """
    raw = payload.encode("utf-8") if isinstance(payload, str) else bytes(payload)
    if raw.count(b"[") + raw.count(b"{") > MAX_NESTING:  # only payloads with that many brackets pay for the scan
        depth = nesting_depth(raw)
        if depth > MAX_NESTING:
            raise MessageError("too_deep", f"JSON nested {depth} levels deep (at most {MAX_NESTING})")
    try:
        msg = _any_decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        raise MessageError(classify(payload, e), str(e)) from None
    if expected is not None and type(msg) is not expected:
        raise MessageError("wrong_schema", f"expected {expected.__struct_config__.tag}, got {msg_schema(msg)}")
    return msg  # type: ignore[return-value]


def decoder_for(cls: type[M]) -> msgspec.json.Decoder:
    """A msgspec decoder of one message type (cached), for hot loops that know the type."""
    if cls not in _decoders:
        _decoders[cls] = msgspec.json.Decoder(cls)
    return _decoders[cls]


def validate(msg: M) -> M:
    """Run every decode-time check on a hand-built message; return it or raise :class:`MessageError`."""
    encode_checked(msg)
    return msg


def encode_checked(msg: Message) -> bytes:
    """:func:`encode`, then decode the bytes as a receiver would; raise :class:`MessageError` if invalid.

    NaN in an optional field would be written as ``null`` and read back as None, so a
    decoded message that differs from ``msg`` is checked for non-finite numbers too.
    """
    try:
        payload = _encoder.encode(msg)
    except (TypeError, OverflowError) as e:
        raise MessageError("invalid", str(e)) from None
    try:
        back = decode(payload, type(msg))
    except MessageError as e:
        if _has_non_finite(msgspec.to_builtins(msg)):
            raise MessageError("non_finite", f"{type(msg).__name__} holds NaN or infinity ({e.detail})") from None
        raise
    if back != msg and _has_non_finite(msgspec.to_builtins(msg)):
        raise MessageError("non_finite", f"{type(msg).__name__} holds NaN or infinity")
    return payload


def _has_non_finite(obj: Any) -> bool:
    if isinstance(obj, float):
        return not math.isfinite(obj)
    if isinstance(obj, dict):
        return any(_has_non_finite(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return any(_has_non_finite(v) for v in obj)
    return False


def msg_schema(msg: Message) -> str:
    """The ``schema`` tag of a message, e.g. ``hdt.skeleton/1``."""
    return type(msg).__struct_config__.tag  # type: ignore[return-value]


def classify(payload: Any, error: Exception) -> str:
    """Name the drop reason of a payload the typed decoder rejected (slow path, bad messages only)."""
    text = str(error)
    if nesting_depth(payload) > MAX_NESTING:
        return "too_deep"
    if "Number out of range" in text:
        return "non_finite"
    try:
        obj = _raw_decoder.decode(payload)
    except msgspec.ValidationError:
        return "non_finite"
    except msgspec.DecodeError:
        return "non_finite" if _is_json_with_non_finite(payload) else "bad_json"
    tag = obj.get("schema") if isinstance(obj, dict) else None
    if not isinstance(tag, str) or tag not in BY_SCHEMA:
        return "unknown_schema"
    field = {"hdt.skeleton/1": "joints", "hdt.keypoints2d/1": "keypoints"}.get(tag)
    if field is not None:
        for f in (field, "confidence"):
            v = obj.get(f)
            if isinstance(v, list) and len(v) != NUM_JOINTS:
                return "joint_count"
    return "invalid"


def _is_json_with_non_finite(payload: Any) -> bool:
    """True if ``payload`` is JSON only once NaN / Infinity literals are allowed (Python's json does)."""
    import json

    try:
        text = payload if isinstance(payload, str) else bytes(payload).decode("utf-8")
        json.loads(text)
    except (ValueError, RecursionError):
        return False
    return True


# --------------------------------------------------------------- builders --
def skeleton_from_array(
    joints: np.ndarray,
    *,
    track: str,
    t_ns: int,
    seq: int,
    confidence: np.ndarray | None = None,
    camera: str | None = None,
    frame: str = "world",
) -> Skeleton:
    """A :class:`Skeleton` from ``joints: (17, 3)`` metres in ``frame`` and ``confidence: (17,)`` (default 1)."""
    j = np.asarray(joints, dtype=np.float64)
    if j.shape != (NUM_JOINTS, 3):
        raise MessageError("joint_count", f"joints must have shape (17, 3), got {j.shape}")
    if not np.isfinite(j).all():
        raise MessageError("non_finite", "joints contain NaN or infinity")
    c = np.ones(NUM_JOINTS) if confidence is None else np.asarray(confidence, dtype=np.float64)
    if c.shape != (NUM_JOINTS,):
        raise MessageError("joint_count", f"confidence must have shape (17,), got {c.shape}")
    return Skeleton(
        track=track,
        t_ns=int(t_ns),
        seq=int(seq),
        frame=frame,
        joints=tuple(tuple(p) for p in j.tolist()),
        confidence=tuple(c.tolist()),
        camera=camera,
    )


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """A self-contained JSON Schema (draft 2020-12) of one message, with every referenced definition."""
    (_root,), components = msgspec.json.schema_components([cls], ref_template="#/$defs/{name}")
    out: dict[str, Any] = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": f"https://hdt.example/schemas/{cls.short}.schema.json",
    }
    out.update(components[cls.__name__])
    out["title"] = cls.__struct_config__.tag
    out["description"] = inspect.cleandoc(cls.__doc__ or "")
    defs = {k: v for k, v in components.items() if k != cls.__name__}
    if defs:
        out["$defs"] = defs
    return out
