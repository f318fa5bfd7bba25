"""Held-out evaluation and model card of a trained policy (``hdt train policy`` writes both).

The evaluation runs the policy as it is deployed: wrapped in the separation limit, on seeds no
training episode used, through the one :func:`~hdt_service.eval.episodes.run_episode`.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from hdt_service.planning.ppo import PolicyConfig, PolicyController
from hdt_service.planning.train import NET_ARCH

EVAL_SEEDS = range(100_000, 100_050)
"""Held-out seeds of the card's evaluation (training envs are seeded from the config's seed, far below)."""


def evaluate_policy(folder: Path, cfg: PolicyConfig, seeds: range = EVAL_SEEDS) -> dict[str, float]:
    """Held-out episodes of the trained policy with the separation limit, as it is run; rates and means."""
    from hdt_service.eval.episodes import run_episodes, summarise
    from hdt_service.planning.ssm import Limited, SeparationLimit
    from hdt_service.sim.env import HRCEnv

    env = HRCEnv(cfg.task, human=cfg.human, **cfg.env)
    ctrl = PolicyController(folder, env.cfg)
    limited = Limited(ctrl, SeparationLimit(beta_pos_m=env.cfg.beta_pos_m, control_dt_s=env.dt,
                                            beta_rot_rad=env.cfg.beta_rot_rad, robot=env.robot))
    results = run_episodes(env, limited, seeds)
    m = summarise(results)
    m["contact_while_stopped_rate"] = float(np.mean([r.contact_while_stopped for r in results]))
    m["seeds"] = f"{seeds.start}..{seeds.stop - 1}"
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in m.items()}


def write_card(out: Path, cfg: PolicyConfig, card: dict[str, Any]) -> None:
    """The model card ``card.md`` next to the weights."""
    ev = card.get("eval", {})
    lines = [
        f"# PPO policy: {cfg.task}, {'residual on the MPC (hybrid)' if cfg.residual != 'none' else 'plain PPO'}",
        "",
        "- **What**: a Stable-Baselines3 PPO policy (MLP " + "x".join(map(str, NET_ARCH)) + ") on hdt's HRC env "
        "(`hdt_service.planning.ppo.PlanningEnv`), observation = the HRC state vector"
        + (" + the MPC's action; it outputs a correction of the MPC's step" if cfg.residual != "none" else ""),
        f"- **Data**: simulated episodes only: worker `{cfg.human}` (hand speed curriculum "
        f"{cfg.curriculum_start:.0%} -> 100 % of 10-20 cm/s over the first {cfg.curriculum_fraction:.0%} of training)"
        if cfg.curriculum else f"- **Data**: simulated episodes only: worker `{cfg.human}`",
        f"- **Separation limit in the loop**: {cfg.ssm}",
        f"- **Command**: `{card.get('command') or 'hdt train policy ...'}`",
        f"- **Seed**: {cfg.seed}; {card['steps']} steps on {card['envs']} envs, {card['train_minutes']} min",
        f"- **PPO**: {card['ppo']}",
        "- **Curve**: `curve.png` (moving means over 100 episodes)",
        "",
        f"## Held-out evaluation (seeds {ev.get('seeds', '?')}, separation limit on)",
        "",
        "| success | collision | contact while stopped | overtime | mean steps | deviation m | min separation m |",
        "|---|---|---|---|---|---|---|",
        f"| {ev.get('success_rate', float('nan')):.2f} | {ev.get('collision_rate', float('nan')):.2f} | "
        f"{ev.get('contact_while_stopped_rate', float('nan')):.2f} | {ev.get('overtime_rate', float('nan')):.2f} | "
        f"{ev.get('mean_steps', float('nan')):.0f} | {ev.get('deviation_m', float('nan')):.3f} | "
        f"{ev.get('min_separation_m', float('nan')):.3f} |",
        "",
        "Files: `policy.zip` (SB3; trusted input, loaded with SB3's loader), `obs_norm.npz` (observation "
        "mean / variance / clip, plain arrays), `card.json` (the configuration), `checkpoints/`.",
    ]
    (out / "card.md").write_text("\n".join(lines) + "\n")


def finish_card(out: Path, cfg: PolicyConfig, card: dict[str, Any]) -> dict[str, Any]:
    """Evaluate the policy in ``out`` and write its ``card.json`` and ``card.md``; returns the card."""
    card = {**card, "eval": evaluate_policy(out, cfg)}
    (out / "card.json").write_text(json.dumps({"config": asdict(cfg), **card}, indent=1, default=str))
    write_card(out, cfg, card)
    return card
