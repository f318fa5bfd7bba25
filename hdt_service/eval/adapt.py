"""``hdt adapt``: adapt a policy to a new worker and measure it before and after on the worker's held-out clips.

The steps (each named in ``progress.json`` while it runs, for the API's adaptation resource):

1. ``split``: the new worker's Human3.6M-format file is split by clip
   (:func:`~hdt_service.planning.adapt.split_clips`); ``finetune.npz`` and ``heldout.npz`` are written.
2. ``before``: the policy as given, on the held-out clips (the recorded-motion worker of
   ``hdt eval planner --human mocap:DIR/heldout.npz``, or ``recorded:`` with ``placement="recorded"``, seeds
   ``seed .. seed + episodes - 1``).
3. ``worker_model``: the worker HMM refitted on D union D_new (``worker_hmm.npz``).
4. ``finetune``: PPO continues on episodes whose worker is drawn from D union D_new
   (:func:`~hdt_service.planning.adapt.finetune`); the adapted policy folder is ``DIR`` itself
   (``policy.zip``, ``obs_norm.npz``, ``card.json``, ``card.md``).
5. ``after``: the adapted policy on the same held-out episodes.

Both sides are :func:`~hdt_service.eval.planner.results_dict` of the same
:class:`~hdt_service.eval.planner.PlannerEval` but for the policy, so ``results.json``'s
``before`` and ``after`` have exactly the fields of ``hdt eval planner``'s ``results.json``, and
``hdt eval planner --policy DIR/policy.zip --human mocap:DIR/heldout.npz`` (``recorded:`` and ``--ssm off`` as
asked; the whole command is ``results.json``'s ``adaptation.recompute_after``) recomputes ``after``.
"""

from __future__ import annotations

import csv
import json
import shlex
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from hdt_service.data.h36m import H36MFormatError, load_world_motion, save_3d
from hdt_service.eval.episodes import EpisodeResult
from hdt_service.eval.planner import MOCAP_STAND_X_M, PlannerEval, parse_human, results_dict, run
from hdt_service.eval.planner_report import _json_safe, plot_comparison
from hdt_service.eval.report import sha256
from hdt_service.planning.adapt import (
    AdaptError,
    ClipSplit,
    FinetuneConfig,
    finetune,
    placed_clips,
    read_policy_config,
    refit_worker_hmm,
    select,
    split_clips,
)
from hdt_service.planning.factory import shipped_policy

PLACEMENTS = ("bench", "recorded")
"""Where the new worker's clips go in the cell (:class:`AdaptRequest`'s ``placement``)."""
STAGES = {"split": 0.01, "before": 0.15, "worker_model": 0.04, "finetune": 0.65, "after": 0.15}
"""The stages of an adaptation and the share of its run time each takes by default (for progress)."""
TASK_LABELS = {"pick_place": "pick-place", "button_press": "button", "drawer_open": "drawer"}


@dataclass(frozen=True)
class AdaptRequest:
    """One ``hdt adapt`` run.

    Attributes:
        motions: the new worker's Human3.6M-format 3D npz (world metres, z up).
        task: the env task (``pick_place``, ``button_press``, ``drawer_open``).
        policy: ``hybrid`` or ``ppo`` (the shipped policy of that kind for the task) or a policy
            folder / ``policy.zip``.
        out: the output folder (becomes the adapted policy folder).
        finetune: :class:`~hdt_service.planning.adapt.FinetuneConfig` (steps, envs, mix).
        episodes: held-out evaluation episodes per side; seed: the first episode's seed.
        workers: processes running the evaluation episodes.
        placement: ``bench`` (each clip's working position put :data:`~hdt_service.eval.planner.MOCAP_STAND_X_M`
            from the robot, facing it: ``hdt eval planner --human mocap:``) or ``recorded`` (the clips stay
            where they are: world skeletons of this cell, ``hdt data from-recording``; ``--human recorded:``).
        ssm: the separation limit in both measurements and in the fine-tuning loop (False: the raw
            policy, learning to keep clear of the new worker by itself, as the A-IPPO paper measures it).
        command: the command line that asked for it (for the card).
    """

    motions: Path
    task: str
    policy: str
    out: Path
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    episodes: int = 30
    seed: int = 0
    workers: int = 2
    placement: str = "bench"
    ssm: bool = True
    command: str = ""

    def __post_init__(self) -> None:
        if self.placement not in PLACEMENTS:
            raise AdaptError(f"placement must be one of {', '.join(PLACEMENTS)}, got {self.placement!r}")

    @property
    def human_spec(self) -> str:
        """``hdt eval planner --human``'s prefix for the held-out clips (``mocap`` or ``recorded``)."""
        return "mocap" if self.placement == "bench" else "recorded"

    @property
    def stand_x_m(self) -> float | None:
        """Where the clips' working position is put, metres from the robot base; None: as recorded."""
        return MOCAP_STAND_X_M if self.placement == "bench" else None


def resolve_policy(task: str, name_or_path: str) -> Path:
    """The policy folder of ``--policy``: ``hybrid`` / ``ppo`` (shipped for ``task``) or a folder / ``policy.zip``."""
    folder = shipped_policy(task, name_or_path) if name_or_path in ("hybrid", "ppo") else Path(name_or_path)
    folder = folder.parent if folder.suffix == ".zip" else folder
    if not folder.exists():
        raise AdaptError(f"--policy {name_or_path}: {folder} does not exist (a name, hybrid or ppo, or a policy "
                         "folder / its policy.zip)")
    return folder


def held_out_eval(req: AdaptRequest, controller: str, policy: Path, heldout: Path) -> PlannerEval:
    """The held-out evaluation of ``policy`` (as ``controller``: ``hybrid`` or ``ppo``); the limit if ``req.ssm``."""
    worker = parse_human(f"{req.human_spec}:{heldout}")
    return PlannerEval(req.task, (controller,), req.episodes, req.seed, worker, req.ssm,
                       policy=str(policy) if controller == "ppo" else None,
                       hybrid_policy=str(policy) if controller == "hybrid" else None)


class Progress:
    """Writes ``progress.json`` (stage, fraction done, elapsed seconds) in the output folder as the run goes."""

    def __init__(self, out: Path, echo: Callable[[str], None]) -> None:
        self.path, self.echo, self.t0 = out / "progress.json", echo, time.perf_counter()
        self.stage, self.within = "split", 0.0

    def fraction(self) -> float:
        names = list(STAGES)
        done = sum(STAGES[n] for n in names[:names.index(self.stage)]) if self.stage in STAGES else 1.0
        return min(1.0, done + STAGES.get(self.stage, 0.0) * self.within)

    def set(self, stage: str, within: float = 0.0, note: str | None = None) -> None:
        changed = stage != self.stage
        self.stage, self.within = stage, float(min(max(within, 0.0), 1.0))
        doc = {"stage": stage, "fraction": round(self.fraction(), 4),
               "elapsed_s": round(time.perf_counter() - self.t0, 1)}
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(doc))
        tmp.replace(self.path)  # readers never see half a file
        if note is not None or changed:
            self.echo(f"[{doc['elapsed_s']:6.1f} s] {stage}: {note or ''}".rstrip(": "))


def _sb3_progress(progress: Progress, total: int):
    """An SB3 callback reporting fine-tuning progress to ``progress`` every rollout."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Report(BaseCallback):
        def _on_rollout_end(self) -> None:
            start = getattr(self, "_start", None)
            if start is None:
                start = self._start = self.num_timesteps - self.model.n_steps * self.model.n_envs
            progress.set("finetune", (self.num_timesteps - start) / max(total, 1))

        def _on_step(self) -> bool:
            return True

    return Report()


def _episodes_progress(progress: Progress, stage: str, total: int, bar: Any) -> Callable[[int], None]:
    done = [0]

    def tick(n: int) -> None:
        done[0] += n
        bar.update(n)
        progress.set(stage, done[0] / max(total, 1))

    return tick


def paired_success_change(before: list[EpisodeResult], after: list[EpisodeResult], reps: int = 2000,
                          seed: int = 0) -> dict[str, float]:
    """Success and collision rate changes (after - before) over the paired episodes, with 95 % bootstrap intervals."""
    rng = np.random.default_rng(seed)
    out: dict[str, float] = {}
    for key in ("success", "collision"):
        d = np.array([float(getattr(a, key)) - float(getattr(b, key)) for a, b in zip(after, before, strict=True)])
        boot = d[rng.integers(0, len(d), size=(reps, len(d)))].mean(axis=1)
        out[f"{key}_change"] = float(d.mean())
        out[f"{key}_change_low"], out[f"{key}_change_high"] = (float(v) for v in np.percentile(boot, [2.5, 97.5]))
    return out


def adapt(req: AdaptRequest, echo: Callable[[str], None] = print, bars: bool = True) -> dict[str, Any]:
    """Run the adaptation of the module docstring; returns ``results.json``'s contents (also written to ``out``)."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    out = req.out
    out.mkdir(parents=True, exist_ok=True)
    progress = Progress(out, echo)
    source = resolve_policy(req.task, req.policy)
    policy_cfg, source_card = read_policy_config(source)
    if policy_cfg.task != req.task:
        raise AdaptError(f"--policy {req.policy}: trained for {policy_cfg.task}, not {req.task}")
    controller = "hybrid" if policy_cfg.residual != "none" else "ppo"
    try:
        positions = load_world_motion(req.motions)
    except H36MFormatError as e:
        raise AdaptError(str(e)) from None
    split = split_clips(positions)
    finetune_path, heldout_path = out / "finetune.npz", out / "heldout.npz"
    save_3d(finetune_path, select(positions, split.finetune))
    save_3d(heldout_path, select(positions, split.heldout))
    progress.set("split", 1.0, split.rule)
    echo(f"  fine-tune clips: {', '.join(f'{s}/{a}' for s, a in split.finetune)}")
    echo(f"  held-out clips:  {', '.join(f'{s}/{a}' for s, a in split.heldout)}")

    sides: dict[str, tuple[dict[str, Any], list[EpisodeResult]]] = {}

    def measure(stage: str, policy: Path) -> None:
        ev = held_out_eval(req, controller, policy, heldout_path)
        progress.set(stage, 0.0, f"{controller} with {policy} on {req.episodes} held-out episodes")
        with tqdm(total=req.episodes, desc=stage, unit="ep", disable=not bars) as bar:
            results = run(ev, req.workers, progress=_episodes_progress(progress, stage, req.episodes, bar))
        summary = results_dict(ev, TASK_LABELS[req.task], results)
        sides[stage] = (summary, results[controller])
        m = summary["controllers"][controller]
        echo(f"  {stage}: success {m['success_rate']:.1%}, collision {m['collision_rate']:.1%}, "
             f"overtime {m['overtime_rate']:.1%}")

    measure("before", source)

    progress.set("worker_model", 0.0, "refitting the worker HMM on D union D_new")
    stand = req.stand_x_m
    hmm, hmm_info = refit_worker_hmm(placed_clips(select(positions, split.finetune), stand),
                                     placed_clips(select(positions, split.heldout), stand))
    hmm.save(out / "worker_hmm.npz")
    echo(f"  worker HMM: held-out log-likelihood per frame {hmm_info['heldout_loglik_per_frame_before']} -> "
         f"{hmm_info['heldout_loglik_per_frame_after']}")

    cfg = replace(req.finetune, stand_x_m=stand, ssm=req.ssm)  # the new worker stands where it is evaluated
    progress.set("finetune", 0.0, f"PPO {cfg.steps} steps on {cfg.envs} env(s), worker from D union D_new "
                 f"({cfg.new_fraction:.0%} new clips)")
    train_card = finetune(source, finetune_path, out, cfg, progress=bars,
                          callbacks=[_sb3_progress(progress, cfg.steps)])
    measure("after", out)

    before, after = sides["before"][0], sides["after"][0]
    minutes = (time.perf_counter() - t0) / 60
    recompute = (f"hdt eval planner --task {TASK_LABELS[req.task]} --controllers {controller} "
                 f"--episodes {req.episodes} --seed {req.seed} --human {req.human_spec}:{heldout_path} "
                 f"--ssm {'on' if req.ssm else 'off'} "
                 f"--policy {out / 'policy.zip'} --out DIR")
    adaptation = {
        "motions": str(req.motions), "motions_sha256": sha256(req.motions), "policy": str(source),
        "controller": controller, "finetune": {**asdict(cfg), "steps_done": train_card["steps"] - source_card.get(
            "steps", 0), "train_minutes": train_card["train_minutes"]},
        "replay_set": f"D union D_new: each fine-tuning episode's worker is the policy's training worker "
                      f"({policy_cfg.human!r}, D) with probability {1 - cfg.new_fraction:.2f}, else a fine-tune clip "
                      "replayed " + (f"{stand} m from the robot" if stand is not None else "where it was recorded") +
                      " (D_new)",
        "worker_model": hmm_info, "paired": paired_success_change(sides["before"][1], sides["after"][1]),
        "minutes": round(minutes, 2), "command": req.command, "recompute_after": recompute,
    }
    summary = {"before": before, "after": after, "split": split.as_dict(), "adaptation": adaptation}
    (out / "results.json").write_text(json.dumps(_json_safe(summary), indent=1, allow_nan=False))
    _write_outputs(out, summary, sides, policy_cfg, train_card, source_card, split)
    progress.set("done", 1.0, f"wrote {out}/results.json, policy.zip, card.md in {minutes:.1f} min")
    return summary


def _write_outputs(out: Path, summary: dict[str, Any], sides: dict[str, tuple[dict[str, Any], list[EpisodeResult]]],
                   policy_cfg: Any, train_card: dict[str, Any], source_card: dict[str, Any], split: ClipSplit) -> None:
    """``card.json`` / ``card.md`` of the adapted policy, ``episodes.csv`` and ``comparison.png`` (before vs after)."""
    ad = summary["adaptation"]
    ctrl = ad["controller"]
    card = {"config": asdict(policy_cfg), **{k: v for k, v in train_card.items() if k != "finetune"},
            "adapted_from": ad["policy"], "source_steps": source_card.get("steps"),
            "adaptation": {k: ad[k] for k in ("motions", "motions_sha256", "finetune", "replay_set", "worker_model",
                                              "command", "recompute_after")},
            "split": summary["split"], "eval": {"before": summary["before"]["controllers"][ctrl],
                                                "after": summary["after"]["controllers"][ctrl]}}
    card["command"] = ad["command"]
    (out / "card.json").write_text(json.dumps(_json_safe(card), indent=1, allow_nan=False, default=str))
    both = {"task": summary["before"]["task"], "episodes": summary["before"]["episodes"],
            "seed": summary["before"]["seed"], "human": summary["before"]["human"], "ssm": summary["before"]["ssm"],
            "controllers": {f"{ctrl} before": summary["before"]["controllers"][ctrl],
                            f"{ctrl} after": summary["after"]["controllers"][ctrl]}}
    plot_comparison(both, out / "comparison.png")
    _episodes_csv(sides, out / "episodes.csv")
    b, a, p = card["eval"]["before"], card["eval"]["after"], ad["paired"]

    def row(name: str, m: dict[str, Any]) -> str:
        return (f"| {name} | {m['success_rate']:.1%} | {m['collision_rate']:.1%} | "
                f"{m['contact_while_stopped_rate']:.1%} | {m['overtime_rate']:.1%} | {m['mean_steps']:.0f} | "
                f"{m['min_separation_m']:.3f} |")

    ft = ad["finetune"]
    lines = [
        f"# Adapted policy: {policy_cfg.task}, {ctrl}, adapted to a new worker",
        "",
        f"- **Adapted from**: `{ad['policy']}` ({source_card.get('steps', '?')} training steps; its own card there)",
        f"- **Data**: the new worker's motions `{ad['motions']}` (sha256 `{ad['motions_sha256']}`), split by clip: "
        f"{split.rule}. Fine-tune: {', '.join(summary['split']['finetune'])}. Held out: "
        f"{', '.join(summary['split']['heldout'])}.",
        f"- **Replay set**: {ad['replay_set']}",
        f"- **Worker model**: HMM refitted on D union D_new ({ad['worker_model']['fitted_on']}), `worker_hmm.npz`; "
        f"held-out log-likelihood per frame {ad['worker_model']['heldout_loglik_per_frame_before']} (old) -> "
        f"{ad['worker_model']['heldout_loglik_per_frame_after']} (refitted)",
        f"- **Command**: `{ad['command'] or 'hdt adapt ...'}`",
        f"- **Seed**: fine-tuning envs {ft['seed']}; {ft['steps_done']} PPO steps on {ft['envs']} env(s), "
        f"{ft['train_minutes']} min; the whole run {ad['minutes']} min",
        "",
        f"## Held-out clips, before and after (seeds {summary['before']['seed']}.."
        f"{summary['before']['seed'] + summary['before']['episodes'] - 1}, separation limit on)",
        "",
        "| policy | success | collision | contact while stopped | overtime | mean steps | min separation m |",
        "|---|---|---|---|---|---|---|",
        row("before", b),
        row("after", a),
        "",
        f"Paired over the same episodes: success {p['success_change']:+.1%} (95 % bootstrap interval "
        f"{p['success_change_low']:+.1%} to {p['success_change_high']:+.1%}), collision {p['collision_change']:+.1%} "
        f"({p['collision_change_low']:+.1%} to {p['collision_change_high']:+.1%}).",
        "",
        f"Recompute `after`: `{ad['recompute_after']}`.",
        "",
        "Files: `policy.zip` (SB3), `obs_norm.npz`, `card.json`, `results.json` (before / after as `hdt eval planner` "
        "writes them), `episodes.csv`, `comparison.png`, `finetune.npz` / `heldout.npz` (the split), "
        "`worker_hmm.npz`, `curve.png` (fine-tuning).",
    ]
    (out / "card.md").write_text("\n".join(lines) + "\n")


def _episodes_csv(sides: dict[str, tuple[dict[str, Any], list[EpisodeResult]]], path: Path) -> None:
    """A row per side and held-out episode: ``side`` (before / after), then the fields of ``hdt eval planner``."""
    rows = [{"side": side, **r.as_dict()} for side in ("before", "after") for r in sides[side][1]]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def command_line(argv: list[str]) -> str:
    """``hdt ARGV...`` quoted for a shell (the card's command: every setting spelled out)."""
    return "hdt " + " ".join(shlex.quote(a) for a in argv)
