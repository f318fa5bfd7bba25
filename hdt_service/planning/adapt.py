"""Online adaptation to a new worker (the A-IPPO paper's incremental learning, eqs 21-22).

The policy was trained offline on simulated workers (the replay set D: episodes of its training
worker, ``PolicyConfig.human``). A new worker's recorded motion D_new (Human3.6M-format clips,
world metres, z up) is split by clip into fine-tune and held-out clips (:func:`split_clips`); the
fine-tune clips extend

* the **worker model**: the worker HMM refitted on D's clips plus the fine-tune clips
  (:func:`refit_worker_hmm`), and the replayed-mocap worker's clip set (the fine-tune clips,
  placed as an evaluation places recorded workers);
* the **replay set**: fine-tuning episodes draw their worker from D union D_new
  (:class:`ReplayMixHuman`: the training worker with probability ``1 - new_fraction``, a fine-tune
  clip otherwise), so the policy learns the new habit without forgetting the old ones.

The policy then continues PPO training from its weights and observation statistics on that
mixture (:func:`finetune`, through :func:`~hdt_service.planning.train.train_policy`). Measuring it
before and after on the held-out clips is the evaluation layer's job (:mod:`hdt_service.eval.adapt`).
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hdt_service.planning.ppo import PlanningEnv, PolicyConfig, PolicyError
from hdt_service.sim.human import ClipHuman, HumanModel, WorkerHMM, default_reach_clips, place_clip

HOLDOUT_EVERY = 3
"""Clip ``i`` (0-based, clips sorted by subject then action) is held out when ``i % HOLDOUT_EVERY ==
HOLDOUT_EVERY - 1``: every third clip, a third of the clips, spread over the file's order."""
POLICY_FILES = ("policy.zip", "obs_norm.npz", "card.json")
"""What a policy folder holds (:class:`~hdt_service.planning.ppo.PolicyController` reads them)."""


class AdaptError(ValueError):
    """A bad adaptation input (too few clips, a policy that does not fit): the message says which and why."""


# -- the split ---------------------------------------------------------------

@dataclass(frozen=True)
class ClipSplit:
    """Fine-tune and held-out clips of a new worker's file, as ``(subject, action)`` names.

    Attributes:
        finetune: clips the fine-tuning sees (added to the worker model and the replay set).
        heldout: clips only the before / after evaluation sees.
        rule: the rule that made the split, in words (stated in the output and in ``results.json``).
    """

    finetune: tuple[tuple[str, str], ...]
    heldout: tuple[tuple[str, str], ...]
    rule: str

    def as_dict(self) -> dict[str, Any]:
        return {"rule": self.rule, "finetune": [f"{s}/{a}" for s, a in self.finetune],
                "heldout": [f"{s}/{a}" for s, a in self.heldout]}


def split_clips(positions: dict[str, dict[str, np.ndarray]], every: int = HOLDOUT_EVERY) -> ClipSplit:
    """Split a Human3.6M-format set by clip (deterministic: it depends only on the clip names).

    Clips sorted by (subject, action); clip ``i`` is held out when ``i % every == every - 1``, and with
    fewer than ``every`` clips the last one is. Whole clips go one way or the other: no frame of a
    held-out clip is seen by the fine-tuning. Needs at least two clips (:class:`AdaptError`).
    """
    if every < 2:
        raise AdaptError(f"every must be >= 2, got {every}")
    names = sorted((str(s), str(a)) for s, acts in positions.items() for a in acts)
    if len(names) < 2:
        raise AdaptError(f"the motions hold {len(names)} clip(s); adaptation needs at least 2 (fine-tune and "
                         "held-out clips are whole clips)")
    held = [i for i in range(len(names)) if i % every == every - 1] or [len(names) - 1]
    rule = (f"clips sorted by (subject, action); clip i (0-based) held out when i % {every} == {every - 1} "
            f"(the last clip when fewer than {every}); {len(names) - len(held)} fine-tune, {len(held)} held out")
    return ClipSplit(tuple(n for i, n in enumerate(names) if i not in held), tuple(names[i] for i in held), rule)


def select(positions: dict[str, dict[str, np.ndarray]], names: tuple[tuple[str, str], ...]
           ) -> dict[str, dict[str, np.ndarray]]:  # fmt: skip
    """The clips ``names`` of ``positions`` as a Human3.6M-format dict (``{subject: {action: (T, 17, 3)}}``)."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for s, a in names:
        out.setdefault(s, {})[a] = positions[s][a]
    return out


# -- the worker model and the replay set -------------------------------------

class ReplayMixHuman:
    """D union D_new as one worker: each episode is the training worker's or a replayed new clip's.

    Args:
        old: the policy's training worker (the replay set D), e.g. the env's HMM worker.
        new: the new worker's fine-tune clips (D_new), e.g. a :class:`~hdt_service.sim.human.ClipHuman`.
        new_fraction: probability that an episode's worker is from D_new (drawn with the episode's rng).
    """

    def __init__(self, old: HumanModel, new: HumanModel, new_fraction: float = 0.5) -> None:
        if not 0.0 <= new_fraction <= 1.0:
            raise AdaptError(f"new_fraction must lie in [0, 1], got {new_fraction}")
        self.old, self.new, self.new_fraction = old, new, float(new_fraction)
        self.active: HumanModel = old
        self.episodes = {"old": 0, "new": 0}

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        use_new = bool(rng.random() < self.new_fraction)
        self.active = self.new if use_new else self.old
        self.episodes["new" if use_new else "old"] += 1
        return self.active.reset(rng)

    def step(self, dt: float) -> np.ndarray:
        return self.active.step(dt)


def placed_clips(positions: dict[str, dict[str, np.ndarray]], stand_x_m: float | None) -> list[np.ndarray]:
    """Every clip ``(T, 17, 3)`` of ``positions`` placed in the cell, working position ``stand_x_m`` from the robot.

    ``stand_x_m`` None keeps each clip where it is (world skeletons of this cell, as recorded).
    """
    clips = [np.asarray(c, dtype=np.float64) for _, acts in sorted(positions.items()) for _, c in sorted(acts.items())]
    if stand_x_m is None:
        return clips
    return [place_clip(c, stand_xy=np.array([stand_x_m, 0.0])) for c in clips]


class AdaptEnv(PlanningEnv):
    """The policy's training env (:class:`~hdt_service.planning.ppo.PlanningEnv`) with D union D_new as its worker.

    Args:
        cfg: the policy's configuration (the env, the base MPC, the limit in the loop, the reward).
        clips_path: a Human3.6M-format 3D npz of the fine-tune clips (read here: a path travels to
            every training process, the arrays do not).
        stand_x_m: where the new worker's working position stands, metres from the robot base (None:
            the clips stay where they were recorded).
        new_fraction: see :class:`ReplayMixHuman`.
    """

    def __init__(self, cfg: PolicyConfig, clips_path: str, stand_x_m: float | None, new_fraction: float) -> None:
        from hdt_service.data.h36m import load_3d

        super().__init__(cfg)
        new = ClipHuman(placed_clips(load_3d(clips_path), stand_x_m))
        if self.env.human is None:
            raise AdaptError(f"the policy was trained without a worker (human={cfg.human!r}): nothing to replay as D")
        self.mix = ReplayMixHuman(self.env.human, new, new_fraction)
        self.env.human = self.mix


def adapt_env_factory(clips_path: str, stand_x_m: float | None, new_fraction: float
                      ) -> Callable[[PolicyConfig, int], Callable[[], AdaptEnv]]:  # fmt: skip
    """An ``env_factory`` for :func:`~hdt_service.planning.train.train_policy` that builds :class:`AdaptEnv`."""

    def factory(cfg: PolicyConfig, rank: int) -> Callable[[], AdaptEnv]:
        def build() -> AdaptEnv:
            import torch

            torch.set_num_threads(1)
            return AdaptEnv(cfg, clips_path, stand_x_m, new_fraction)

        return build

    return factory


def refit_worker_hmm(new_clips: list[np.ndarray], heldout_clips: list[np.ndarray], n_states: int = 6,
                     n_iter: int = 20, seed: int = 0) -> tuple[WorkerHMM, dict[str, Any]]:
    """The worker HMM refitted on D's clips plus the new worker's fine-tune clips (``(T, 17, 3)`` world metres).

    D's clips are the procedural reach clips the env's default worker HMM is fitted on (same states,
    iterations and seed as :func:`~hdt_service.sim.env.default_worker_hmm`). Returns the model and
    the mean log-likelihood per frame of the held-out clips under the old and the refitted model
    (higher: the model describes the new worker's unseen motion better).
    """
    import logging

    from hdt_service.sim.env import default_worker_hmm

    monitor = logging.getLogger("hmmlearn.base")
    level = monitor.level
    monitor.setLevel(logging.ERROR)  # EM's convergence notes on short clips are noise here
    try:
        old = default_worker_hmm()
        new = WorkerHMM.fit([*default_reach_clips(), *new_clips], n_states=n_states, n_iter=n_iter, seed=seed)
    finally:
        monitor.setLevel(level)
    info = {"states": new.n_states, "fitted_on": f"{len(default_reach_clips())} procedural reach clips (D) + "
            f"{len(new_clips)} fine-tune clips (D_new)", "frames": new.meta.get("frames"),
            "heldout_loglik_per_frame_before": round(old.log_likelihood_per_frame(heldout_clips), 3),
            "heldout_loglik_per_frame_after": round(new.log_likelihood_per_frame(heldout_clips), 3)}
    return new, info


# -- the fine-tuning ---------------------------------------------------------

@dataclass(frozen=True)
class FinetuneConfig:
    """How :func:`finetune` continues training a policy on D union D_new.

    Attributes:
        steps: environment steps of PPO fine-tuning (added to the policy's own).
        envs: parallel training envs, one process each.
        new_fraction: probability that a fine-tuning episode replays a new worker's clip (else D's worker).
        stand_x_m: where the new worker's working position stands, metres from the robot base (None: where
            the clips were recorded).
        seed: seed of the fine-tuning envs (the policy's own training used its card's seed).
        ssm: the separation limit in the fine-tuning loop (None: as the policy was trained).
    """

    steps: int = 20_000
    envs: int = 2
    new_fraction: float = 0.5
    stand_x_m: float | None = 0.8
    seed: int = 1
    ssm: bool | None = None

    def __post_init__(self) -> None:
        if self.steps < 1 or self.envs < 1:
            raise AdaptError(f"steps and envs must be >= 1, got {self.steps} and {self.envs}")
        if not 0.0 <= self.new_fraction <= 1.0:
            raise AdaptError(f"new_fraction must lie in [0, 1], got {self.new_fraction}")


def read_policy_config(folder: Path) -> tuple[PolicyConfig, dict[str, Any]]:
    """The :class:`PolicyConfig` and the whole card of a policy folder (or of its ``policy.zip``)."""
    folder = folder.parent if folder.suffix == ".zip" else folder
    for f in POLICY_FILES:
        if not (folder / f).is_file():
            raise PolicyError(f"{folder} is not a policy folder: {f} is missing")
    try:
        card = json.loads((folder / "card.json").read_text())
        fields = {k: v for k, v in card.get("config", {}).items() if k in PolicyConfig.__dataclass_fields__}
        return PolicyConfig(**fields), card
    except (ValueError, TypeError, AttributeError) as e:
        raise PolicyError(f"{folder}/card.json: not a policy card ({e})") from None


def finetune(source: Path, finetune_clips: Path, out: Path, cfg: FinetuneConfig, *, progress: bool = True,
             callbacks: list[Any] | None = None) -> dict[str, Any]:
    """Continue training the policy folder ``source`` on D union D_new; write the adapted policy folder ``out``.

    ``finetune_clips`` is the npz of the fine-tune clips (:class:`AdaptEnv`). The weights and the
    observation statistics start from ``source``'s; the policy's own configuration (task, residual,
    reward weights, the limit in the loop unless ``cfg.ssm`` says otherwise) is kept, without the speed
    curriculum (the new worker moves as recorded). ``callbacks`` are extra SB3 callbacks (progress
    reporting). Returns the training card of :func:`~hdt_service.planning.train.train_policy`.
    """
    from hdt_service.planning.train import train_policy

    source = source.parent if source.suffix == ".zip" else source
    policy_cfg, _ = read_policy_config(source)
    out.mkdir(parents=True, exist_ok=True)
    for f in ("policy.zip", "obs_norm.npz"):
        if source.resolve() != out.resolve():
            shutil.copyfile(source / f, out / f)
    tuned = replace(policy_cfg, curriculum=False, seed=cfg.seed,
                    ssm=policy_cfg.ssm if cfg.ssm is None else cfg.ssm)
    t0 = time.time()
    card = train_policy(tuned, cfg.steps, cfg.envs, out, resume=True, checkpoint_every=0, progress=progress,
                        env_factory=adapt_env_factory(str(finetune_clips), cfg.stand_x_m, cfg.new_fraction),
                        callbacks=callbacks)
    card["finetune"] = {**asdict(cfg), "source": str(source), "seconds": round(time.time() - t0, 1)}
    return card
