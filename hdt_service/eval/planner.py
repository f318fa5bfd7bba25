"""Planner evaluation: several controllers over the same seeded episodes (``hdt eval planner``).

Every controller runs the episodes of seeds ``seed .. seed + episodes - 1`` on an env of its own
(built fresh for it, in every worker process). ``HRCEnv.reset(seed=...)`` seeds everything an
episode draws - the worker's motion, the board (moving target) and its speed, the task's start
pose - and the controller is reset with the same seed, so controller A's episode 7 and controller
B's episode 7 face the same worker and the same target, and an episode's numbers depend only on
its seed: ``--workers K`` (K processes, each building its env and controllers once and running
chunks of seeds) gives the numbers of ``--workers 1``, decision times aside.

Workers (``--human``):

* ``hmm``: the env's default worker, an HMM fitted on procedural reach clips, hands at 10-20 cm/s,
  pelvis 0.55 m from the robot base.
* ``mocap``: the recorded HRC motions (Human3.6M format, world metres, z up) at
  ``../shared/data/hrc_motions/data_3d_h36m.npz`` from the repository root, or the file named by
  ``HDT_HRC_MOTIONS``; ``mocap:FILE.npz``: any such file. Each episode replays one clip from a
  random frame, placed with its working position :data:`MOCAP_STAND_X_M` from the robot base.
* ``erratic``: walks straight into the robot at 1.0-1.6 m/s and keeps pushing its hands in.

The board moves at the env's default 5-10 cm/s.

``--mpc KEY=VALUE`` (repeatable) sets one of :class:`~hdt_service.planning.mpc.MPCConfig`'s weights or
its horizon wherever an MPC runs (the MPC alone, the residual policies' base, the switcher's far
side): ``--mpc w_path=0`` evaluates the MPC without its pull to the stage's path, ``--mpc horizon=15``
a longer horizon. The residual policies were trained on the default MPC; other settings change
what they correct.
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from hdt_service.eval.episodes import EpisodeResult, run_episode, summarise
from hdt_service.eval.policy_cli import TASKS  # the command line's task names -> the env's, as hdt train policy
from hdt_service.planning.controller import Controller
from hdt_service.planning.factory import CONTROLLERS, make_controller
from hdt_service.planning.mpc import MPCConfig
from hdt_service.planning.ssm import SSMConfig
from hdt_service.sim.env import HRCEnv

HUMANS = ("hmm", "mocap", "erratic", "mocap:FILE.npz", "recorded:FILE.npz")
"""The worker specs ``--human`` takes."""
HRC_MOTIONS_ENV = "HDT_HRC_MOTIONS"
"""Environment variable naming the recorded HRC motions file ``--human mocap`` replays."""
DEFAULT_HRC_MOTIONS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "hrc_motions" / \
    "data_3d_h36m.npz"
"""Where ``--human mocap`` finds the recorded HRC motions without :data:`HRC_MOTIONS_ENV`."""
MOCAP_STAND_X_M = 0.8
"""Where a recorded worker's working position stands along x, metres from the robot base.

The recorded people stand at the table and reach across it, further than the procedural worker,
whose 0.55 m would put them inside the robot's home pose. Measured over 40 pick-and-place episodes
(seeds 0-39, no separation limit): at 0.55 m a robot standing at home is touched in 40 % of the
episodes, at 0.7 m in 7 %, at 0.8 m in 5 %, at 0.9 m never; the scripted controller, which ignores
the worker, collides in 57 / 20 / 15 / 10 % of them. 0.8 m keeps the recorded hands in the robot's
task paths (the worker is still an obstacle to plan around) without a worker standing in the robot,
and it is the placement ``bench/sim_policies.py`` uses for the HMM fitted on the same recordings,
so the two recorded-motion workers compare."""


class PlannerEvalError(ValueError):
    """A bad evaluation request (task, worker, controllers, episodes): the message says which and why."""


@dataclass(frozen=True)
class Worker:
    """The worker of an evaluation, as ``--human`` named it.

    Attributes:
        spec: what was asked (``hmm``, ``mocap``, ``erratic``, ``mocap:FILE.npz``, ``recorded:FILE.npz``).
        kind: the env's worker kind (:func:`~hdt_service.sim.env.make_human`).
        clip_path: the recorded motions file (``mocap`` and ``recorded``).
        stand_x_m: where the worker stands along x, metres (``None``: the env's default).
    """

    spec: str
    kind: str
    clip_path: str | None = None
    stand_x_m: float | None = None

    def env_kwargs(self) -> dict[str, Any]:
        """The worker arguments of :class:`~hdt_service.sim.env.HRCEnv`."""
        return {"human": self.kind, "clip_path": self.clip_path, "stand_x_m": self.stand_x_m}


def hrc_motions_path() -> Path:
    """The recorded HRC motions file of ``--human mocap`` (:data:`HRC_MOTIONS_ENV`, else the default)."""
    return Path(os.environ.get(HRC_MOTIONS_ENV) or DEFAULT_HRC_MOTIONS)


def parse_human(spec: str) -> Worker:
    """The :class:`Worker` of a ``--human`` spec; a missing motions file is a :class:`PlannerEvalError`."""
    if spec in ("hmm", "erratic"):
        return Worker(spec, spec)
    if spec == "mocap" or spec.startswith("mocap:"):
        if spec == "mocap":
            path = hrc_motions_path()
            if not path.is_file():
                raise PlannerEvalError(f"--human mocap: recorded HRC motions not found at {path} (set "
                                       f"{HRC_MOTIONS_ENV} to a Human3.6M-format 3D npz, or pass "
                                       "--human mocap:FILE.npz)")
        else:
            path = Path(spec.split(":", 1)[1])
            if not path.is_file():
                raise PlannerEvalError(f"--human {spec}: no such file {path}")
        return Worker(spec, "clip", str(path), MOCAP_STAND_X_M)
    if spec.startswith("recorded:"):
        path = Path(spec.split(":", 1)[1])
        if not path.is_file():
            raise PlannerEvalError(f"--human {spec}: no such file {path} (make one from a bus recording with "
                                   "`hdt data from-recording REC.jsonl --out OUT.npz`)")
        return Worker(spec, "recorded", str(path))
    raise PlannerEvalError(f"--human must be one of {', '.join(HUMANS)}; got {spec!r}")


def parse_mpc(items: Sequence[str]) -> tuple[tuple[str, float | int], ...]:
    """``--mpc KEY=VALUE`` items as ``((key, value), ...)``: known :class:`MPCConfig` numbers, finite, >= 0.

    Integer settings (``horizon``, ``max_pairs``) must be whole numbers >= 1. A key given twice, an
    unknown key or a value that is not a number is a :class:`PlannerEvalError` naming the known keys.
    """
    known = {f.name: f.type for f in fields(MPCConfig) if f.name != "ssm"}
    out: dict[str, float | int] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or key not in known:
            raise PlannerEvalError(f"--mpc {item!r}: expected KEY=VALUE with KEY one of {', '.join(known)}")
        if key in out:
            raise PlannerEvalError(f"--mpc sets {key} twice")
        try:
            value = float(text)
        except ValueError:
            raise PlannerEvalError(f"--mpc {item!r}: {text!r} is not a number") from None
        if not math.isfinite(value) or value < 0.0:
            raise PlannerEvalError(f"--mpc {item!r}: must be a finite number >= 0")
        if known[key] in (int, "int"):
            if value != int(value) or value < 1:
                raise PlannerEvalError(f"--mpc {item!r}: {key} must be a whole number >= 1")
            out[key] = int(value)
        else:
            out[key] = value
    return tuple(out.items())


def parse_task(name: str) -> str:
    """The env task of a command-line task name (``pick-place`` -> ``pick_place``)."""
    if name not in TASKS:
        raise PlannerEvalError(f"--task must be one of {', '.join(TASKS)}; got {name!r}")
    return TASKS[name]


def parse_controllers(text: str) -> tuple[str, ...]:
    """Comma-separated controller names, each known to :func:`~hdt_service.planning.factory.make_controller`."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise PlannerEvalError("--controllers is empty")
    for n in names:
        if n not in CONTROLLERS:
            raise PlannerEvalError(f"--controllers: unknown controller {n!r} (known: {', '.join(CONTROLLERS)})")
    twice = next((n for i, n in enumerate(names) if n in names[:i]), None)
    if twice is not None:
        raise PlannerEvalError(f"--controllers names {twice!r} twice")
    return names


@dataclass(frozen=True)
class PlannerEval:
    """One evaluation: which controllers, on which task, against which worker, over which seeds.

    Attributes:
        task: the env task (``pick_place``, ``button_press``, ``drawer_open``).
        controllers: controller names (:data:`~hdt_service.planning.factory.CONTROLLERS`).
        episodes: episodes per controller (>= 1); seed: the first episode's seed (>= 0).
        worker: the :class:`Worker`.
        ssm: wrap every controller in the ISO/TS 15066 separation limit (``SSMConfig()``).
        policy, hybrid_policy: policy folders for the ``ppo`` side and the hybrid (default: shipped).
        max_steps: the env's step limit (``None``: the task's default, what the command uses).
        mpc: :class:`MPCConfig` settings that differ from its defaults (:func:`parse_mpc`).
    """

    task: str
    controllers: tuple[str, ...]
    episodes: int
    seed: int
    worker: Worker = field(default_factory=lambda: Worker("hmm", "hmm"))
    ssm: bool = True
    policy: str | None = None
    hybrid_policy: str | None = None
    max_steps: int | None = None
    mpc: tuple[tuple[str, float | int], ...] = ()

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise PlannerEvalError(f"--episodes must be at least 1, got {self.episodes}")
        if self.seed < 0:
            raise PlannerEvalError(f"--seed must be >= 0, got {self.seed}")

    @property
    def seeds(self) -> range:
        """The episode seeds every controller runs."""
        return range(self.seed, self.seed + self.episodes)

    def policies(self, name: str) -> tuple[str | None, str | None]:
        """The ``(policy, hybrid_policy)`` the controller ``name`` is built with.

        ``policy`` is the one policy of ``--policy``, whatever its kind: a residual policy (an adapted
        hybrid, ``hdt adapt``) is what the hybrid runs (unless ``hybrid_policy`` names another) and the
        switcher's near side, and the plain PPO stays the shipped one; a plain policy is the PPO's and
        the switcher's near side, as before.
        """
        if self.policy is None or not is_residual_policy(self.policy):
            return self.policy, self.hybrid_policy
        hybrid = self.hybrid_policy if self.hybrid_policy is not None else self.policy
        return (None if name == "ppo" else self.policy), hybrid

    def build(self, name: str) -> tuple[HRCEnv, Controller]:
        """A fresh env and the controller ``name`` for it (raises ``ValueError`` subclasses, e.g. ``PolicyError``)."""
        env = HRCEnv(self.task, **self.worker.env_kwargs(), max_steps=self.max_steps)
        policy, hybrid_policy = self.policies(name)
        ctrl = make_controller(name, self.task, env.cfg, policy=policy, hybrid_policy=hybrid_policy,
                               limit=SSMConfig() if self.ssm else None, seed=self.seed,
                               mpc=MPCConfig(**dict(self.mpc)) if self.mpc else None)
        return env, ctrl


def is_residual_policy(path: str | Path) -> bool:
    """Whether the policy folder (or ``policy.zip``) at ``path`` is a residual on the MPC (its card says so).

    An unreadable or missing card is False here: building the controller then names what is wrong.
    """
    folder = Path(path)
    folder = folder.parent if folder.suffix == ".zip" else folder
    try:
        card = json.loads((folder / "card.json").read_text())
        return str(card["config"].get("residual", "none")) != "none"
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return False


# -- running -----------------------------------------------------------------

@contextmanager
def one_thread() -> Iterator[None]:
    """torch (where loaded) and the BLAS pools on one thread for the block, as the worker processes run."""
    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # only a speed knob
        limits = None
    else:
        limits = threadpool_limits(1)
    try:
        if torch is not None:
            torch.set_num_threads(1)
        yield
    finally:
        if limits is not None:
            limits.restore_original_limits()
        if torch is not None and before is not None:
            torch.set_num_threads(before)


_BUILT: dict[tuple[PlannerEval, str], tuple[HRCEnv, Controller]] = {}
"""A worker process's envs and controllers, built once per (evaluation, controller)."""


def _init_worker() -> None:
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return
    threadpool_limits(1)


def _run_chunk(job: tuple[PlannerEval, str, Sequence[int]]) -> tuple[str, list[EpisodeResult]]:
    """In a worker process: the episodes of ``seeds`` for one controller (env and controller built once)."""
    ev, name, seeds = job
    if (ev, name) not in _BUILT:
        _BUILT[ev, name] = ev.build(name)
        if "torch" in sys.modules:  # a learned controller loaded it
            sys.modules["torch"].set_num_threads(1)
    env, ctrl = _BUILT[ev, name]
    return name, [run_episode(env, ctrl, s) for s in seeds]


def chunk_size(episodes: int, workers: int) -> int:
    """Seeds per job: about eight jobs per worker and controller (a smooth progress bar), at most 25."""
    return max(1, min(25, math.ceil(episodes / (workers * 8))))


def build_all(ev: PlannerEval) -> dict[str, tuple[HRCEnv, Controller]]:
    """Every controller of ``ev`` with an env of its own: a bad worker file or a missing policy fails here."""
    return {name: ev.build(name) for name in ev.controllers}


def run(ev: PlannerEval, workers: int = 1, progress: Callable[[int], None] | None = None,
        built: dict[str, tuple[HRCEnv, Controller]] | None = None) -> dict[str, list[EpisodeResult]]:
    """Every controller's episodes (in seed order), ``controller name -> results``.

    ``built`` (from :func:`build_all`, else built here first, so that a bad worker file or a missing
    policy fails before any episode runs) are the envs and controllers of one process; ``workers`` > 1
    runs the episodes in that many ``spawn`` processes instead, each building its own.
    ``progress(n)`` is called as ``n`` more episodes finish.
    """
    if workers < 1:
        raise PlannerEvalError(f"--workers must be at least 1, got {workers}")
    built = built if built is not None else build_all(ev)
    tick = progress or (lambda n: None)
    out: dict[str, list[EpisodeResult]] = {name: [] for name in ev.controllers}
    if workers == 1:
        with one_thread():
            for name, (env, ctrl) in built.items():
                for s in ev.seeds:
                    out[name].append(run_episode(env, ctrl, s))
                    tick(1)
        return out
    del built
    import multiprocessing as mp

    size = chunk_size(ev.episodes, workers)
    seeds = list(ev.seeds)
    jobs = [(ev, name, seeds[i:i + size]) for i in range(0, len(seeds), size) for name in ev.controllers]
    with mp.get_context("spawn").Pool(workers, initializer=_init_worker) as pool:
        for name, results in pool.imap_unordered(_run_chunk, jobs):
            out[name].extend(results)
            tick(len(results))
    return {name: sorted(rs, key=lambda r: r.seed) for name, rs in out.items()}


# -- summary -------------------------------------------------------------------

SUMMARY_KEYS = ("success_rate", "collision_rate", "contact_while_stopped_rate", "overtime_rate",
                "protective_stop_rate", "mean_steps", "completion_time_s", "deviation_m", "min_separation_m",
                "switches_per_episode", "decision_ms_p50", "decision_ms_p99")
"""The fields of one controller in ``results.json``, in order."""


def summarise_controller(results: Sequence[EpisodeResult]) -> dict[str, float]:
    """One controller's line of ``results.json`` (:data:`SUMMARY_KEYS`).

    Rates are fractions of the episodes: ``collision_rate`` counts contacts with a moving robot,
    ``contact_while_stopped_rate`` episodes where the worker touched the robot while it stood still.
    ``protective_stop_rate`` is the fraction of all control steps (pooled over episodes) whose action
    was a protective stop: held by the separation limit (with ``--ssm off`` only a controller's own stop).
    ``completion_time_s`` is the mean over the successful episodes (NaN if none); ``deviation_m`` and
    ``min_separation_m`` are means over episodes of each episode's mean TCP distance from the stage's
    straight reference path and of its smallest true robot-worker/obstacle gap (metres, negative:
    penetration). ``decision_ms_p50/p99`` are percentiles over every control step of every episode of
    the controller's ``act`` time (the separation limit included when it wraps the controller).
    """
    base = summarise(results)
    steps = sum(r.steps for r in results)
    ms = np.concatenate([r.decision_ms for r in results if r.decision_ms is not None] or [np.zeros(1)])
    return {
        "success_rate": base["success_rate"], "collision_rate": base["collision_rate"],
        "contact_while_stopped_rate": float(np.mean([r.contact_while_stopped for r in results])),
        "overtime_rate": base["overtime_rate"],
        "protective_stop_rate": sum(r.protective_stop_steps for r in results) / max(steps, 1),
        "mean_steps": base["mean_steps"], "completion_time_s": base["completion_time_s"],
        "deviation_m": base["deviation_m"], "min_separation_m": base["min_separation_m"],
        "switches_per_episode": float(np.mean([r.switches for r in results])),
        "decision_ms_p50": float(np.percentile(ms, 50)), "decision_ms_p99": float(np.percentile(ms, 99)),
    }


def results_dict(ev: PlannerEval, task_label: str, results: dict[str, list[EpisodeResult]]) -> dict[str, Any]:
    """``results.json``: ``{"task", "episodes", "seed", "human", "ssm", "controllers": {name: summary}}``.

    With ``--mpc`` settings, an ``"mpc": {key: value}`` entry says which (absent with the defaults).
    """
    out: dict[str, Any] = {"task": task_label, "episodes": ev.episodes, "seed": ev.seed, "human": ev.worker.spec,
                           "ssm": ev.ssm}
    if ev.mpc:
        out["mpc"] = dict(ev.mpc)
    out["controllers"] = {name: summarise_controller(rs) for name, rs in results.items()}
    return out
