"""Controllers by name: what ``hdt eval planner --controllers`` and ``hdt serve planner --controller`` build.

``mpc``, ``ppo``, ``switcher`` (MPC far, a PPO policy near), ``hybrid`` (PPO residual on the MPC),
and the reference controllers ``scripted``, ``standing``, ``random``, ``reckless``. The learned ones
load a policy folder (:class:`~hdt_service.planning.ppo.PolicyController`): ``--policy PATH`` for
``ppo``, ``--hybrid-policy PATH`` for the hybrid, else the shipped ones in
``models/policies/<task>/{ppo,hybrid}``. The switcher's near side is ``--policy`` when given,
else the shipped residual PPO (the hybrid's policy): the plain PPO we could train here does not
finish the task (its card says how far it got), and the A-IPPO paper's near-human policy is a PPO
policy of whichever form learns. ``limit`` wraps the result in the separation limit,
which then acts last on every action.
"""

from __future__ import annotations

from pathlib import Path

from hdt_service.planning.controller import Controller
from hdt_service.planning.mpc import MPCConfig, MPCController
from hdt_service.planning.reference import REFERENCE, make_reference
from hdt_service.planning.ssm import Limited, SeparationLimit, SSMConfig
from hdt_service.planning.switcher import SwitchConfig, Switcher
from hdt_service.sim.env import EnvConfig

CONTROLLERS = ("mpc", "ppo", "switcher", "hybrid", *REFERENCE)
"""Every controller name :func:`make_controller` knows."""
MODELS_DIR = Path(__file__).resolve().parents[2] / "models" / "policies"


def shipped_policy(task: str, kind: str) -> Path:
    """The shipped policy folder of ``kind`` (``ppo`` or ``hybrid``) for ``task``."""
    return MODELS_DIR / task / kind


def _policy(task: str, kind: str, path: str | Path | None, env_config: EnvConfig, name: str,
            mpc: MPCConfig | None = None):
    from hdt_service.planning.ppo import PolicyController, PolicyError

    folder = Path(path) if path is not None else shipped_policy(task, kind)
    if not folder.exists():
        cli_task = {"pick_place": "pick-place", "button_press": "button", "drawer_open": "drawer"}.get(task, task)
        raise PolicyError(f"no {kind} policy for {task}: {folder} does not exist (train one with "
                          f"`hdt train policy --task {cli_task} --out DIR` and pass it)")
    ctrl = PolicyController(folder, env_config, name=name, mpc=mpc)
    if ctrl.cfg.task != task:
        raise PolicyError(f"{folder} was trained for {ctrl.cfg.task}, not {task}")
    return ctrl


def make_controller(name: str, task: str, env_config: EnvConfig | None = None, *, policy: str | Path | None = None,
                    hybrid_policy: str | Path | None = None, switch: SwitchConfig | None = None,
                    limit: SSMConfig | None = None, seed: int = 0, mpc: MPCConfig | None = None) -> Controller:
    """The controller called ``name`` for ``task`` (see the module docstring); ``limit`` adds the separation limit.

    ``mpc`` sets the MPC's weights and horizon wherever one runs: the MPC alone, a residual policy's base
    (the hybrid's, the switcher's), the switcher's far side (default :class:`MPCConfig`'s).

    Raises ``ValueError`` (``PolicyError`` for a missing or mismatched policy) with the reason.
    """
    env_config = env_config or EnvConfig()
    if name == "mpc":
        ctrl: Controller = MPCController(env_config, mpc, task=task)
    elif name == "ppo":
        ctrl = _policy(task, "ppo", policy, env_config, "ppo")
    elif name == "hybrid":
        ctrl = _policy(task, "hybrid", hybrid_policy, env_config, "hybrid", mpc)
    elif name == "switcher":
        near = _policy(task, "ppo", policy, env_config, "ppo", mpc) if policy is not None else \
            _policy(task, "hybrid", hybrid_policy, env_config, "ppo", mpc)
        # a residual policy's own MPC is the far side: one QP per decision, not two
        far = near.base if near.base is not None else MPCController(env_config, mpc, task=task)
        ctrl = Switcher(far, near, switch)
    elif name in REFERENCE:
        ctrl = make_reference(name, env_config, seed)
    else:
        raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)}; got {name!r}")
    if limit is None:
        return ctrl
    from hdt_service.sim.robot import load_ur3

    return Limited(ctrl, SeparationLimit(limit, env_config.beta_pos_m, 1.0 / env_config.control_hz,
                                         env_config.beta_rot_rad, load_ur3()))


def warm_up(controller: Controller, task: str, env_config: EnvConfig | None = None, *, steps: int = 40,
            limit: SeparationLimit | None = None, human: str = "erratic", seed: int = 0) -> float:
    """Drive ``controller`` (and ``limit``, if given) through ``steps`` steps of a simulated episode, then reset it.

    Returns the seconds it took. The compiled kernels (numba, ``cache=True``) compile on their first
    call and are cached on disk after that; on a fresh install (a new container, a clean clone) the
    planner's first decision (the switcher: MPC and PPO) took 20 s. A live service calls this before it
    declares itself up, so its first decision on the bus is not the one that compiles. The ``erratic``
    worker comes close within the first steps, which reaches the separation constraints' kernels too.
    """
    import time

    from hdt_service.sim.env import HRCEnv

    t0 = time.perf_counter()
    env = HRCEnv(task, human=human, config=env_config or EnvConfig())
    try:
        env.reset(seed=seed)
        controller.reset(seed)
        for _ in range(steps):
            action = controller.act(env.state)
            if limit is not None:
                action, _ = limit.limit(env.state, action)
            _, _, terminated, truncated, _ = env.step(action.to_array())
            if terminated or truncated:
                env.reset(seed=seed + 1)
                controller.reset(seed)
    finally:  # also after a failing controller: nothing of the simulated episode is carried into live use
        env.close()
        controller.reset(0)
        if limit is not None:  # the simulated worker's speeds must not be held into the live stream
            limit.forget()
    return time.perf_counter() - t0
