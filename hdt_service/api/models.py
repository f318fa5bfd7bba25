"""Request and response models of the REST API (pydantic), built on the twin's message schemas.

Bus messages inside responses (robot state, plan, safety, the twin snapshot) are the models
:func:`~hdt_service.api.from_msgspec.model_of` generates from the msgspec Structs, and the API's own
fields that mean a bus field (a target position, an object id, a progress fraction, a bus status)
take that field's generated type: one declaration of the wire format, in ``twin/schema.py``.

Task states of the API and the bus ``Task.status`` they are published as (:data:`TO_BUS`):

======================  =====================  =============================================
API ``state``           bus ``Task.status``    meaning
======================  =====================  =============================================
``queued``              ``pending``            assigned, no planner has taken it yet
``running``             ``active``             the planner accepted it (``paused`` on the bus
                                               reads back as ``running``: held, not finished)
``succeeded``           ``done``               the planner reported success
``failed``              ``failed``             the planner reported failure (``reason``)
``cancelled``           ``cancelled``          cancelled through the API
======================  =====================  =============================================
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, StrictInt

from hdt_service.api.from_msgspec import field_type, model_of
from hdt_service.twin import schema as s

TaskKind = Literal["pick_place", "button_press", "drawer_open", "fetch_tool", "hand_over"]
TaskState = Literal["queued", "running", "succeeded", "failed", "cancelled"]
ApiAssignee = Literal["robot", "human"]
"""Who does the task (a subset of the bus ``Task.assignee`` values)."""

TO_BUS: dict[str, str] = {"queued": "pending", "running": "active", "succeeded": "done", "failed": "failed",
                          "cancelled": "cancelled"}  # fmt: skip
FROM_BUS: dict[str, str] = {"pending": "queued", "active": "running", "paused": "running", "done": "succeeded",
                            "failed": "failed", "cancelled": "cancelled"}  # fmt: skip
TERMINAL: frozenset[str] = frozenset({"succeeded", "failed", "cancelled"})

Vec3 = field_type(s.Waypoint, "position")
ObjectId = field_type(s.ObjectPose, "id")
Progress = field_type(s.Task, "progress")
Description = field_type(s.Task, "description")
BusStatus = field_type(s.Task, "status")
TimeNs = field_type(s.Message, "t_ns")
RequestTimeNs = Annotated[TimeNs, Strict()]
Controller = field_type(s.Plan, "controller")
Alert = field_type(s.SafetyState, "alert")

RobotStateModel = model_of(s.RobotState)
PlanModel = model_of(s.Plan)
SafetyStateModel = model_of(s.SafetyState)
TwinSnapshotModel = model_of(s.TwinSnapshot)

REQUEST = ConfigDict(extra="forbid", regex_engine="python-re", allow_inf_nan=False)
"""Request bodies: unknown fields refused, no NaN or infinity; integers are strict ("3" and 3.0 are not 3)."""


class ErrorBody(BaseModel):
    """Every 4xx answer: what was wrong, in one line."""

    detail: str = Field(description="what was wrong with the request")


# ------------------------------------------------------------------- tasks --
class TaskTarget(BaseModel):
    """Where the task acts, world frame metres (every field optional; the scene supplies what is missing)."""

    model_config = REQUEST
    position: Vec3 | None = Field(None, description="point to reach, world metres")
    object: ObjectId | None = Field(None, description="id of the object to act on (its hdt/<cell>/object/<id>/pose)")
    place: Vec3 | None = Field(None, description="where the object must end up, world metres")


class TaskCreate(BaseModel):
    """A task assignment (``POST /api/v1/tasks``)."""

    model_config = REQUEST
    kind: TaskKind
    target: TaskTarget = Field(default_factory=TaskTarget)
    priority: StrictInt = Field(0, ge=0, le=100, description="0 (lowest) to 100; higher runs first")
    assignee: ApiAssignee = "robot"
    description: Description = ""


class TaskView(BaseModel):
    """A task as the API keeps it; ``bus_status`` is what ``hdt/<cell>/task/<id>`` carries (see the mapping)."""

    id: str
    kind: str
    target: dict[str, Any]
    priority: int
    assignee: str
    state: TaskState
    bus_status: BusStatus
    progress: Progress
    stage: str = Field(description="the planner's last reported stage ('' before any)")
    reason: str = Field(description="why it failed or was cancelled ('' otherwise)")
    created_ns: TimeNs
    updated_ns: TimeNs
    started_ns: TimeNs | None
    finished_ns: TimeNs | None
    duration_s: float | None = Field(description="finished (or now) minus started, seconds; None before it starts")


class TaskList(BaseModel):
    tasks: list[TaskView]
    limit: int
    offset: int


class TaskEventView(BaseModel):
    """One entry of a task's history: the assignment, planner progress, a cancellation."""

    id: int
    t_ns: TimeNs
    event: str = Field(description="assigned, accepted, stage, succeeded, failed, cancelled, republished ...")
    state: TaskState
    detail: str


class TaskCancel(BaseModel):
    """Optional body of a cancellation."""

    model_config = REQUEST
    reason: Description = ""


# ------------------------------------------------------------------ status --
class StreamAge(BaseModel):
    age_s: float | None = Field(description="seconds since the latest message's t_ns; None: never received")
    stale: bool = Field(description="older than its staleness limit, or never received")


class RobotStatus(StreamAge):
    state: RobotStateModel | None = Field(description="the latest hdt/<cell>/robot/state")
    controller: Controller | None = Field(description="controller in use (from the latest plan)")
    speed_scale: float | None = Field(description="speed scaling now (from the latest safety state)")


class HumanTrack(StreamAge):
    track: str
    last_seen_ns: TimeNs
    source: str
    mean_confidence: float


class ServiceStatus(BaseModel):
    alive: list[str] = Field(description="services whose liveliness tokens hdt/<cell>/alive/<name> are up")
    planner: bool
    twin: bool
    perception: bool
    simtwin: bool


class StatusView(BaseModel):
    t_ns: TimeNs
    cell: str
    robot: RobotStatus
    humans: list[HumanTrack]
    services: ServiceStatus
    current_task: TaskView | None = Field(description="the running task, else the next queued one")
    queued: int


class PlanView(StreamAge):
    plan: PlanModel | None = Field(description="the latest hdt/<cell>/plan")
    planner_alive: bool


# ------------------------------------------------------------------ safety --
class IncidentView(BaseModel):
    """An interval with an alert above ``clear`` or a protective stop; ``alert`` is its worst level."""

    id: int
    t_start_ns: TimeNs
    t_end_ns: TimeNs | None
    duration_s: float | None = Field(description="seconds; None while it lasts")
    alert: Alert
    protective_stop: bool
    min_d_rh: float | None = Field(description="closest robot-human distance during it, metres")
    reason: str


class SafetyView(StreamAge):
    current: SafetyStateModel | None = Field(description="the latest hdt/<cell>/safety")
    incidents: list[IncidentView] = Field(description="newest first")
    protective_stops: int = Field(description="incidents among those listed with a protective stop")


# ----------------------------------------------------------------- history --
class HistoryItem(BaseModel):
    type: Literal["task", "incident"]
    id: str
    t_start_ns: TimeNs
    t_end_ns: TimeNs | None
    duration_s: float | None
    summary: str


class HistoryView(BaseModel):
    items: list[HistoryItem] = Field(description="past tasks and safety interactions, newest first")


class RecordingCreate(BaseModel):
    """A recording file's entry in the index (the API never opens the file)."""

    model_config = REQUEST
    path: str = Field(min_length=1, max_length=4096)
    t_start_ns: RequestTimeNs
    t_end_ns: RequestTimeNs
    note: Description = ""


class RecordingView(BaseModel):
    id: int
    path: str
    t_start_ns: TimeNs
    t_end_ns: TimeNs
    note: str


# -------------------------------------------------------------- adaptation --
class AdaptationCreate(BaseModel):
    """Adapt the policy on a recorded interval: ``hdt data from-recording`` of the interval, then ``hdt adapt``.

    ``t_start_ns`` / ``t_end_ns`` bound the skeletons' own times; ``recording`` names the indexed recording
    (default: the newest that covers the interval)."""

    model_config = REQUEST
    t_start_ns: RequestTimeNs
    t_end_ns: RequestTimeNs
    task: Literal["pick_place", "button_press", "drawer_open"] = "pick_place"
    recording: StrictInt | None = Field(None, ge=1, description="id of an indexed recording (default: any that "
                                        "covers the interval)")  # fmt: skip
    steps: StrictInt | None = Field(None, ge=1, le=100_000_000, description="fine-tuning steps (hdt adapt's default)")
    episodes: StrictInt | None = Field(None, ge=1, le=100_000, description="held-out evaluation episodes per side "
                                       "(hdt adapt's default)")  # fmt: skip
    placement: Literal["recorded", "bench"] = Field("recorded", description="recorded: the worker stays where the "
                                                    "cameras saw them (hdt adapt --placement recorded); bench: put "
                                                    "0.8 m from the robot")  # fmt: skip


class AdaptationView(BaseModel):
    id: int
    t_ns: TimeNs
    request: dict[str, Any]
    state: Literal["unavailable", "running", "succeeded", "failed"]
    detail: str
    result: dict[str, Any] | None


class Health(BaseModel):
    ok: bool
    checks: dict[str, bool] = Field(default_factory=dict)
    detail: str = ""
