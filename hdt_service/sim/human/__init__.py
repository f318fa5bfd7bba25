"""The simulated worker: a capsule body driven by an H36M-17 skeleton.

Skeleton sources (all give ``(17, 3)`` world metres, z up, H36M-17 order):

* :class:`LiveHuman` - the latest skeleton from the twin bus (set by the simtwin service);
* :class:`ClipHuman` - a recorded clip in the Human3.6M format, replayed at its frame rate;
* :class:`HMMHuman` - a hidden Markov model of worker arm motion (:class:`WorkerHMM`, hmmlearn)
  fitted on such clips, with a predictability knob from habitual to erratic and the paper's
  stop-and-go worker, moving the hands at 10-20 cm/s;
* :class:`StaticHuman` - a worker standing still.

Cell layout: the worker stands across the bench from the robot, at
``HUMAN_STAND_XY`` facing -x (towards the robot at the origin); the floor is
``FLOOR_Z`` (the bench top is z = 0).

One module per concept, each importing only those above it in this list:

* :mod:`~hdt_service.sim.human.errors` - :class:`HumanModelError`;
* :mod:`~hdt_service.sim.human.body` - joint indices, skeleton validation, capsule colliders;
* :mod:`~hdt_service.sim.human.placement` - the stand / facing / floor constants, placing clips and poses;
* :mod:`~hdt_service.sim.human.reach` - two-link elbow IK and the procedural reach clips;
* :mod:`~hdt_service.sim.human.hmm` - :class:`WorkerHMM`, the fitted model of hand motion;
* :mod:`~hdt_service.sim.human.models` - the :class:`HumanModel` protocol and its implementations.
"""

from hdt_service.sim.human.body import (
    CAPSULE_SPECS,
    HAND_LENGTH_M,
    HUMAN_CAPSULE_NAMES,
    HUMAN_RADII,
    J,
    capsule_speeds,
    capsule_speeds_between,
    check_skeleton,
    skeleton_capsules,
)
from hdt_service.sim.human.errors import HumanModelError
from hdt_service.sim.human.hmm import WorkerHMM, body_frame_wrists
from hdt_service.sim.human.models import (
    ClipHuman,
    ErraticConfig,
    ErraticHuman,
    HMMHuman,
    HMMHumanConfig,
    HumanModel,
    LiveHuman,
    StaticHuman,
)
from hdt_service.sim.human.placement import (
    FLOOR_Z,
    FPS_CLIP,
    HUMAN_FACING,
    HUMAN_STAND_XY,
    body_to_world,
    heading,
    place_clip,
    standing_skeleton,
)
from hdt_service.sim.human.reach import default_reach_clips, reach_clip, two_link_elbow

__all__ = [
    "CAPSULE_SPECS",
    "FLOOR_Z",
    "FPS_CLIP",
    "HAND_LENGTH_M",
    "HUMAN_CAPSULE_NAMES",
    "HUMAN_FACING",
    "HUMAN_RADII",
    "HUMAN_STAND_XY",
    "ClipHuman",
    "ErraticConfig",
    "ErraticHuman",
    "HMMHuman",
    "HMMHumanConfig",
    "HumanModel",
    "HumanModelError",
    "J",
    "LiveHuman",
    "StaticHuman",
    "WorkerHMM",
    "body_frame_wrists",
    "body_to_world",
    "capsule_speeds",
    "capsule_speeds_between",
    "check_skeleton",
    "default_reach_clips",
    "heading",
    "place_clip",
    "reach_clip",
    "skeleton_capsules",
    "standing_skeleton",
    "two_link_elbow",
]
