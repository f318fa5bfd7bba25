"""``hdt train policy``: PPO (Stable-Baselines3) on the HRC env, plain or as a residual on the MPC.

Vectorised envs (one process each), observation and reward normalisation (``VecNormalize``; the
observation statistics are saved as plain arrays), the separation limit in the loop, a curriculum
over the worker's speed, checkpoints, a learning-curve PNG and a model card with a held-out
evaluation (:mod:`hdt_service.eval.policies`). See :mod:`hdt_service.planning.ppo` for the env and
the controller.
"""

from __future__ import annotations

import json
import logging
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from hdt_service.planning.ppo import PlanningEnv, PolicyConfig, save_obs_norm

log = logging.getLogger("hdt.train.policy")

PPO_KWARGS: dict[str, Any] = {"n_steps": 512, "batch_size": 256, "n_epochs": 5, "learning_rate": 3e-4,
                              "gamma": 0.99, "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0}
"""PPO's hyper-parameters here (SB3 defaults except a shorter rollout per env and fewer epochs, for
two CPU cores); saved in the card."""
NET_ARCH = [128, 128]
"""Hidden layers of the policy and value networks."""
LOG_STD_INIT = -1.5
"""Initial log standard deviation of the actions (std 0.22): a residual policy starts as small
corrections of the MPC, not as noise that swamps it (SB3's action head starts near a zero mean)."""


def _make_env(cfg: PolicyConfig, rank: int):
    def build() -> PlanningEnv:
        import torch

        torch.set_num_threads(1)
        return PlanningEnv(cfg)

    return build


def _save(model, venv, out: Path, cfg: PolicyConfig, extra: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "policy.zip")
    rms = venv.obs_rms
    save_obs_norm(out / "obs_norm.npz", rms.mean, rms.var, venv.clip_obs)
    (out / "card.json").write_text(json.dumps({"config": asdict(cfg), **extra}, indent=1, default=str))


def train_policy(cfg: PolicyConfig, steps: int, envs: int, out: Path, *, resume: bool = False,
                 checkpoint_every: int = 50_000, progress: bool = True,
                 env_factory: Callable[[PolicyConfig, int], Callable[[], Any]] = _make_env,
                 callbacks: list[Any] | None = None) -> dict[str, Any]:
    """Train, checkpoint and save a policy folder at ``out``; returns the card's contents.

    ``env_factory(cfg, rank)`` gives each training process its env builder (default: :class:`PlanningEnv`;
    adaptation trains on its own worker mix, :mod:`hdt_service.planning.adapt`); ``callbacks`` are extra
    SB3 callbacks run beside the curriculum and checkpoint hooks.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor, VecNormalize

    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    factories = [env_factory(cfg, i) for i in range(envs)]
    base = SubprocVecEnv(factories, start_method="forkserver") if envs > 1 else DummyVecEnv(factories)
    base.seed(cfg.seed)
    venv = VecMonitor(base, filename=str(out / "monitor"), info_keywords=("success", "collision",
                                                                         "contact_while_stopped"))
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=PPO_KWARGS["gamma"])
    done_before = 0
    if resume and (out / "policy.zip").is_file():
        with np.load(out / "obs_norm.npz", allow_pickle=False) as z:
            venv.obs_rms.mean, venv.obs_rms.var = z["mean"], z["var"]
        model = PPO.load(out / "policy.zip", env=venv, device="cpu")
        # PPO.load reseeds torch, the action space and the envs with the seed saved in the zip (the first
        # run's), which overrides base.seed above: without this every fine-tune of one source, whatever its
        # seed, trained weight for weight the same
        model.seed = cfg.seed
        model.set_random_seed(cfg.seed)
        done_before = int(model.num_timesteps)
        log.info("resuming %s at %d steps", out, done_before)
    else:
        model = PPO("MlpPolicy", venv, seed=cfg.seed, device="cpu", verbose=0,
                    policy_kwargs={"net_arch": NET_ARCH, "log_std_init": LOG_STD_INIT}, **PPO_KWARGS)
    # SB3's own training log (losses, KL, clip fraction per update) goes beside the policy, as CSV, one folder
    # per run (a resumed run would otherwise overwrite the log before it); without a logger of ours every
    # learn() made a fresh SB3-<date> folder under /tmp
    model.set_logger(configure(str(out / "log" / f"from_step_{done_before}"), ["csv"]))
    total = done_before + steps
    checkpoints: list[int] = []

    class Hooks(BaseCallback):
        """Curriculum progress to every env; a checkpoint every ``checkpoint_every`` steps."""

        def _on_step(self) -> bool:
            n = self.model.num_timesteps
            if n % 2048 < envs:
                venv.env_method("set_progress", n / max(total, 1))
            if checkpoint_every and n // checkpoint_every > len(checkpoints):
                checkpoints.append(n)
                _save(self.model, venv, out / "checkpoints" / f"step_{n}", cfg, {"steps": n})
            return True

    t0 = time.time()
    model.learn(total_timesteps=steps, callback=[Hooks(), *(callbacks or [])], progress_bar=progress,
                reset_num_timesteps=not resume)
    minutes = (time.time() - t0) / 60
    venv.close()
    card: dict[str, Any] = {
        "steps": int(model.num_timesteps), "envs": envs, "train_minutes": round(minutes, 1),
        "ppo": PPO_KWARGS, "net_arch": NET_ARCH, "log_std_init": LOG_STD_INIT,
        "command": "hdt " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[0].endswith("hdt") else "",
        "checkpoints": checkpoints,
    }
    _save(model, venv, out, cfg, card)
    plot_curve(out / "monitor.monitor.csv", out / "curve.png", title=f"{cfg.task}, residual {cfg.residual}")
    return card


def plot_curve(monitor_csv: Path, png: Path, title: str) -> None:
    """Episode return and success rate (moving means over 100 episodes) against environment steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [line.split(",") for line in monitor_csv.read_text().splitlines()[2:] if line]
    if not rows:
        return
    r = np.array([float(x[0]) for x in rows])
    length = np.cumsum([float(x[1]) for x in rows])
    success = np.array([x[3].strip().lower() in ("true", "1", "1.0") for x in rows], dtype=float)
    k = max(1, min(100, len(r) // 5))
    kernel = np.ones(k) / k
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(length[k - 1:], np.convolve(r, kernel, "valid"), label="episode return")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("return (moving mean)")
    ax2 = ax.twinx()
    ax2.plot(length[k - 1:], np.convolve(success, kernel, "valid"), color="tab:green", label="success rate")
    ax2.set_ylim(0, 1)
    ax2.set_ylabel("success rate")
    ax.set_title(f"PPO learning curve: {title}")
    fig.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
