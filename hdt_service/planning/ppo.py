"""PPO policies (Stable-Baselines3) as controllers: plain, or as a residual on the MPC (the hybrid paper).

* :class:`PlanningEnv` - the gymnasium env a policy trains on: the HRC env, optionally with a base
  controller whose action the policy corrects (``residual``), the separation limit in the loop,
  and a curriculum over the worker's speed. The observation is the :class:`HRCState` vector, plus
  the base action for a residual policy; the reward is the hybrid paper's
  ``beta * task + alpha * tracking + gamma * adaptation``: the env's staged reward (eqs 16-20,
  beta = 1), ``-|correction|^2`` (stay close to the MPC plan; residual only) and ``-1`` for every
  step the separation limit holds the robot (adapt to the worker: keep out of the zone where the
  robot must stop).
* :class:`PolicyController` - a trained policy as a :class:`Controller`: observation
  normalisation (statistics stored as plain arrays next to the weights, no pickle), the policy's
  deterministic action, and the base controller for a residual.

A policy folder holds ``policy.zip`` (SB3), ``obs_norm.npz`` (mean, var, clip) and ``card.json``
(the configuration it was trained with). SB3's zip is loaded with SB3's own loader: trusted input
(shipped in ``models/`` or trained here), as every model file is.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from hdt_service.planning.controller import ACTION_SIZE, Action, Controller
from hdt_service.planning.ssm import SeparationLimit, SSMConfig
from hdt_service.sim.env import EnvConfig, HRCEnv
from hdt_service.sim.state import VECTOR_SIZE, HRCState

if TYPE_CHECKING:
    from hdt_service.planning.mpc import MPCConfig


class PolicyError(ValueError):
    """A policy folder that is missing a file or was trained for another observation (the message says which)."""


@dataclass
class PolicyConfig:
    """How a policy is trained and run (saved as ``card.json`` next to the weights).

    Attributes:
        task: ``pick_place``, ``button_press`` or ``drawer_open``.
        residual: ``mpc`` (the hybrid: the policy corrects the MPC's step) or ``none`` (plain PPO).
        residual_scale: the policy's correction is this fraction of a full step (residual only).
        alpha_tracking: weight of the tracking term ``-|correction|^2`` (residual only).
        gamma_adapt: weight of the adaptation term, ``-1`` per step held by the separation limit.
        ssm: the separation limit runs in the training loop (the policy learns with it, as it is run).
        human: worker model of the training env (``hmm``, ``static``, ``none``, ``erratic``).
        curriculum: worker hand speed ramps from ``curriculum_start`` of the paper's 10-20 cm/s to
            all of it over the first ``curriculum_fraction`` of training.
        curriculum_start, curriculum_fraction: see ``curriculum``.
        seed: training seed.
    """

    task: str = "pick_place"
    residual: str = "mpc"
    residual_scale: float = 0.5
    alpha_tracking: float = 0.05
    gamma_adapt: float = 0.0
    ssm: bool = True
    human: str = "hmm"
    curriculum: bool = True
    curriculum_start: float = 0.25
    curriculum_fraction: float = 0.5
    seed: int = 0
    env: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.residual not in ("mpc", "none"):
            raise PolicyError(f"residual must be 'mpc' or 'none', got {self.residual!r}")

    @property
    def obs_size(self) -> int:
        return VECTOR_SIZE + (ACTION_SIZE if self.residual != "none" else 0)


def base_controller(cfg: PolicyConfig, env_config: EnvConfig, mpc: MPCConfig | None = None) -> Controller | None:
    """The controller a residual policy corrects (the MPC, with ``mpc``'s settings), or None for plain PPO."""
    if cfg.residual == "none":
        return None
    from hdt_service.planning.mpc import MPCController

    return MPCController(env_config, mpc, task=cfg.task)


def compose(base: Action | None, correction: np.ndarray, cfg: PolicyConfig, name: str) -> Action:
    """The executed action: ``base + residual_scale * correction`` (gripper from the base), or the policy's own."""
    if base is None:
        return Action.from_array(correction, controller=name)
    delta = np.clip(base.delta + cfg.residual_scale * np.asarray(correction[:6], dtype=np.float64), -1.0, 1.0)
    return Action(delta, base.gripper, controller=name)


def observation(state: HRCState, base: Action | None) -> np.ndarray:
    """The policy's observation: the state vector, plus the base action for a residual policy."""
    v = state.to_vector()
    return v if base is None else np.concatenate([v, base.to_array()])


class PlanningEnv(gym.Env):
    """The HRC env as a policy sees it in training (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's convention

    def __init__(self, cfg: PolicyConfig) -> None:
        self.cfg = cfg
        self.env = HRCEnv(cfg.task, human=cfg.human, **cfg.env)
        self.base = base_controller(cfg, self.env.cfg)
        self.limit = SeparationLimit(SSMConfig(), self.env.cfg.beta_pos_m, self.env.dt) if cfg.ssm else None
        high = np.full(cfg.obs_size, 10.0, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(ACTION_SIZE,), dtype=np.float32)
        self._base_action: Action | None = None
        self.progress = 1.0  # fraction of the curriculum reached (set by the trainer)

    def set_progress(self, fraction: float) -> None:
        """Curriculum: worker hand speed at ``curriculum_start`` .. 1 of the paper's range as training goes."""
        self.progress = float(min(max(fraction, 0.0), 1.0))
        human = self.env.human
        if self.cfg.curriculum and hasattr(human, "cfg") and hasattr(human.cfg, "speed_min"):
            from dataclasses import replace

            from hdt_service.sim.human import HMMHumanConfig

            level = self.cfg.curriculum_start + (1 - self.cfg.curriculum_start) * min(
                self.progress / max(self.cfg.curriculum_fraction, 1e-9), 1.0)
            d = HMMHumanConfig()
            human.cfg = replace(human.cfg, speed_min=d.speed_min * level, speed_max=d.speed_max * level)

    def _obs(self) -> np.ndarray:
        state = self.env.state
        self._base_action = self.base.act(state) if self.base is not None else None
        return np.clip(observation(state, self._base_action), -10.0, 10.0).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        _, info = self.env.reset(seed=seed)
        if self.base is not None:
            self.base.reset(seed)
        return self._obs(), info

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        act = compose(self._base_action, a, self.cfg, "ppo")
        if self.limit is not None:
            act, _ = self.limit.limit(self.env.state, act)
        _, reward, terminated, truncated, info = self.env.step(act.to_array())
        reward -= self.cfg.gamma_adapt * float(act.stop)
        if self.base is not None:
            reward -= self.cfg.alpha_tracking * float(np.sum((self.cfg.residual_scale * a[:6]) ** 2))
        return self._obs(), float(reward), terminated, truncated, info


class PolicyController:
    """A trained policy folder (``policy.zip``, ``obs_norm.npz``, ``card.json``) as a controller.

    Args:
        path: the policy folder (or its ``policy.zip``).
        env_config: the env's config (for the base MPC of a residual policy).
        name: the controller's name (``ppo`` or ``hybrid``; default from the card).
        mpc: the base MPC's settings (default :class:`~hdt_service.planning.mpc.MPCConfig`'s).
    """

    def __init__(self, path: str | Path, env_config: EnvConfig | None = None, name: str | None = None,
                 mpc: MPCConfig | None = None) -> None:
        from stable_baselines3 import PPO

        folder = Path(path)
        folder = folder.parent if folder.suffix == ".zip" else folder
        for f in ("policy.zip", "obs_norm.npz", "card.json"):
            if not (folder / f).is_file():
                raise PolicyError(f"{folder} is not a policy folder: {f} is missing")
        card = json.loads((folder / "card.json").read_text())
        cfg_fields = {k: v for k, v in card.get("config", {}).items() if k in PolicyConfig.__dataclass_fields__}
        self.cfg = PolicyConfig(**cfg_fields)
        with np.load(folder / "obs_norm.npz", allow_pickle=False) as z:
            self._mean, self._var, self._clip = z["mean"], z["var"], float(z["clip"])
        if self._mean.shape != (self.cfg.obs_size,):
            raise PolicyError(f"{folder}: observation statistics of shape {self._mean.shape}, the card says "
                              f"({self.cfg.obs_size},)")
        self.model = PPO.load(folder / "policy.zip", device="cpu")
        self._mean_action = _mean_action_network(self.model)
        self.base = base_controller(self.cfg, env_config or EnvConfig(), mpc)
        self.name = name or ("hybrid" if self.cfg.residual != "none" else "ppo")
        self.folder = folder
        self.last_base: Action | None = None  # the base controller's action of the last decision

    def reset(self, seed: int | None = None) -> None:
        if self.base is not None:
            self.base.reset(seed)

    def act(self, state: HRCState) -> Action:
        base = self.last_base = self.base.act(state) if self.base is not None else None
        obs = np.clip(observation(state, base), -10.0, 10.0)
        obs = np.clip((obs - self._mean) / np.sqrt(self._var + 1e-8), -self._clip, self._clip)
        a = self._deterministic_action(obs.astype(np.float32))
        action = compose(base, np.asarray(a, dtype=np.float64), self.cfg, self.name)
        if base is not None and hasattr(self.base, "reclear"):
            # the correction is not the step the MPC checked against the obstacles: check what is executed
            action = Action(self.base.reclear(state, action.delta), action.gripper, controller=self.name)
        return action


    def _deterministic_action(self, obs: np.ndarray) -> np.ndarray:
        """The policy's deterministic action for one normalised observation (float32), clipped to the action space.

        ``model.predict(obs, deterministic=True)`` gives the same numbers (to float32 rounding), but
        its checks, the conversion to a batch and back and the distribution object cost more than
        the network (two thirds of a 0.15 ms decision), and so do torch's per-layer calls on one
        observation: the mean of a diagonal Gaussian policy is its action network's output, run here
        as the few float32 matrix products it is.
        """
        if self._mean_action is None:
            a, _ = self.model.predict(obs, deterministic=True)
            return np.asarray(a)
        space = self.model.action_space
        return np.clip(self._mean_action(obs), space.low, space.high)


_ACTIVATIONS = {"Tanh": np.tanh, "ReLU": lambda x: np.maximum(x, 0.0), "Identity": lambda x: x}


def _mean_action_network(model: Any):
    """``obs (n,) float32 -> mean action`` of an SB3 PPO policy with a diagonal Gaussian head on an MLP
    (flattened observation, Linear layers and Tanh / ReLU), as numpy float32 products; None for any
    other policy (squashed, state-dependent noise, another extractor or layer: ``predict`` is used)."""
    import torch
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor

    policy = model.policy
    if (type(policy) is not ActorCriticPolicy or not isinstance(policy.action_dist, DiagGaussianDistribution)
            or policy.squash_output or type(policy.pi_features_extractor) is not FlattenExtractor):
        return None
    layers: list = []
    for module in [*policy.mlp_extractor.policy_net, policy.action_net]:
        if isinstance(module, torch.nn.Linear):
            weight = module.weight.detach().cpu().numpy().astype(np.float32)
            bias = (module.bias.detach().cpu().numpy().astype(np.float32) if module.bias is not None
                    else np.zeros(len(weight), dtype=np.float32))
            layers.append((weight, bias))
        elif type(module).__name__ in _ACTIVATIONS:
            layers.append(_ACTIVATIONS[type(module).__name__])
        else:
            return None

    def mean_action(obs: np.ndarray) -> np.ndarray:
        x = obs.astype(np.float32, copy=False)
        for layer in layers:
            x = layer(x) if callable(layer) else layer[0] @ x + layer[1]
        return x

    return mean_action


def save_obs_norm(path: Path, mean: np.ndarray, var: np.ndarray, clip: float) -> None:
    """Observation statistics as a plain npz (no pickle), what :class:`PolicyController` reads."""
    np.savez(path, mean=np.asarray(mean, dtype=np.float64), var=np.asarray(var, dtype=np.float64),
             clip=np.float64(clip))


def config_dict(cfg: PolicyConfig) -> dict[str, Any]:
    return asdict(cfg)
