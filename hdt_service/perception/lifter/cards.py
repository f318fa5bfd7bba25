"""Shipping trained lifters: weights + a model card generated from the config and measured metrics.

Every number in a card is measured by :func:`ship_models` at the end of the
training run that produced the weights (held-out accuracy, FLOPs, params).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from hdt_service.perception.lifter.config import PruneCfg, TrainConfig
from hdt_service.perception.lifter.data import Sequence
from hdt_service.perception.lifter.evaluate import clip_flops, evaluate
from hdt_service.perception.lifter.kinds import kind_of
from hdt_service.perception.lifter.lifter import Lifter, PruneSpec

CMU_ACK = ("The data used in this project was obtained from mocap.cs.cmu.edu. "
           "The database was created with funding from NSF EIA-0196217.")
HDM05_ACK = ("The data used in this project was obtained from HDM05. HDM05 (Motion Capture Database HDM05, "
             "http://resources.mpi-inf.mpg.de/HDM05/) is licensed under the Creative Commons Attribution-ShareAlike "
             "3.0 Unported License (CC BY-SA 3.0); the converted clips used here are an adaptation under the same "
             "licence. Citation: M. M\u00fcller, T. R\u00f6der, M. Clausen, B. Eberhardt, B. Kr\u00fcger, A. Weber, "
             "\"Documentation Mocap Database HDM05\", Technical report CG-2007-2, Universit\u00e4t Bonn, June 2007.")
HRC_ACK = ("Motion data from JakobThumm/human-robot-animations (\u00a9 2023 Jakob Thumm, MIT License), recorded for "
           "J. Thumm, F. Trost and M. Althoff, \"Human-Robot Gym: Benchmarking Reinforcement Learning in "
           "Human-Robot Collaboration\", ICRA 2024 (arXiv:2310.06208); converted to the Human3.6M layout, legs "
           "synthesised (`../shared/data/hrc_motions/README.md`).")


def acknowledgements(cfg: TrainConfig) -> list[str]:
    """The acknowledgement (and licence) paragraphs owed to the data sources of ``cfg``."""
    return acknowledgements_for([s.dir for s in cfg.data])


def acknowledgements_for(folders: list[str]) -> list[str]:
    """The acknowledgement (and licence) paragraphs owed to data read from ``folders``."""
    dirs = [str(d).replace("\\", "/").lower() for d in folders]
    out = []
    if any("mocap_h36m" in d for d in dirs):
        out.append(CMU_ACK)
    if any("hdm05" in d for d in dirs):
        out.append(HDM05_ACK)
    if any("hrc_motions" in d for d in dirs):
        out.append(HRC_ACK)
    return out or [CMU_ACK]


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    h.update(path.read_bytes())
    return h.hexdigest()


def as_lifter(cfg: TrainConfig, net: torch.nn.Module, prune: PruneCfg | None, name: str) -> Lifter:
    """The network ``net`` trained per ``cfg`` as a :class:`Lifter` named ``name``, pruned per ``prune``."""
    spec = PruneSpec(**prune.model_dump()) if prune is not None else None
    return Lifter(cfg.kind, net, asdict(net.cfg), spec, name)  # type: ignore[call-overload]


def ship_models(cfg: TrainConfig, net: torch.nn.Module, tests: dict[str, list[Sequence]],
                state: dict[str, Any]) -> dict[str, Any]:
    """Evaluate and write every ``cfg.ship`` entry to ``cfg.models_dir``; returns their metrics."""
    out: dict[str, Any] = {}
    if not cfg.ship:
        return out
    mdir = Path(cfg.models_dir)
    mdir.mkdir(parents=True, exist_ok=True)
    causal: dict[str, Any] | None = None
    if kind_of(cfg.kind).supports_cached_stream and cfg.p_causal > 0:
        # The causal stream runs the weights unpruned, so one measurement serves every entry.
        from hdt_service.perception.lifter.causal import DEFAULT_CHUNKS, predict_causal

        lf = as_lifter(cfg, net, None, "causal")
        causal = {label: evaluate(lf, seqs, predict=lambda kp: predict_causal(lf, kp, DEFAULT_CHUNKS)).as_dict()
                  for label, seqs in tests.items()}
    for entry in cfg.ship:
        lifter = as_lifter(cfg, net, entry.prune, entry.name)
        acc = {label: evaluate(lifter, seqs).as_dict() for label, seqs in tests.items()}
        metrics = {"params": lifter.num_params(), "flops_per_clip": clip_flops(lifter),
                   "clip_frames": lifter.clip_len, "model_cfg": lifter.model_cfg, "heldout": acc}
        if causal is not None:
            metrics["heldout_causal"] = causal
            metrics["causal_chunks"] = DEFAULT_CHUNKS
        path = mdir / f"{entry.name}.pt"
        lifter.save(path, extra={"name": entry.name, "train_config": cfg.model_dump(), "metrics": metrics,
                                 "training": state, "description": entry.description})
        metrics["sha256"] = sha256(path)
        (mdir / f"{entry.name}.json").write_text(json.dumps(metrics, indent=1))
        (mdir / f"{entry.name}.md").write_text(render_card(cfg, entry.name, entry.description, lifter.prune,
                                                           metrics, state))
        out[entry.name] = metrics
    return out


def _acc_table(heldout: dict[str, Any], cfg: TrainConfig) -> list[str]:
    subj: dict[str, list[str]] = {}
    for s in cfg.data:
        label = s.label or Path(s.dir).name
        subj.setdefault(label, []).extend(s.test_subjects)
        subj.setdefault(f"val-{label}", []).extend(s.val_subjects)
    rows = ["| held-out set | subjects | frames | P1 MPJPE (mm) | P2 P-MPJPE (mm) | P1 / P2 without neck+head (mm) |",
            "|---|---|---|---|---|---|"]
    for label, a in heldout.items():
        role = " (validation: chose the model)" if label.startswith("val-") else ""
        rows.append(f"| {label}{role} | {', '.join(subj.get(label, []))} | {a['frames']} | {a['p1_mm']:.1f} | "
                    f"{a['p2_mm']:.1f} | {a['p1_body_mm']:.1f} / {a['p2_body_mm']:.1f} |")
    return rows


def render_card(cfg: TrainConfig, name: str, description: str, prune: Any, metrics: dict[str, Any],
                state: dict[str, Any]) -> str:
    """Markdown model card."""
    fl = metrics["flops_per_clip"]
    src = "\n".join(f"- `{s.dir}`{f' [{s.weight:g}]' if s.weight else ''}: train "
                    f"{', '.join(s.train_subjects) or '-'}; validation {', '.join(s.val_subjects) or '-'}; test "
                    f"{', '.join(s.test_subjects) or '-'}" for s in cfg.data)
    per_action = []
    for label, a in metrics["heldout"].items():
        per_action.append(f"\n**{label}** per action (P1 / P2 mm): " + ", ".join(
            f"{act} {v[0]:.1f} / {v[1]:.1f}" for act, v in a["per_action"].items()))
    # Shipped names load by name; other models (the pruner ablation) by path.
    ref = name if Path(cfg.models_dir) == Path("models") else f"{Path(cfg.models_dir) / name}.pt"
    lines = [
        f"# `{name}` lifter",
        "",
        description or f"A `{cfg.kind}` lifter.",
        "",
        "Input `(T, 17, 3)` normalised screen x, y + confidence (H36M-17 order); output `(T, 17, 3)` "
        "root-relative camera-frame metres. Load with `hdt_service.perception.lifter.registry.load_lifter"
        f"(\"{ref}\")` or `hdt eval h36m --model {ref}`.",
        "",
        "## Network",
        f"- kind: `{cfg.kind}`; size: `{json.dumps(metrics.get('model_cfg', cfg.model))}`",
        f"- pruning at inference: `{json.dumps(prune.__dict__) if prune else 'none'}`",
        f"- parameters: {metrics['params']:,}",
        f"- FLOPs per forward pass on one clip of {metrics['clip_frames']} input frames "
        f"({kind_of(cfg.kind).clip_output}; torch.utils.flop_counter, "
        f"attention counted): {fl['total'] / 1e9:.3f} GFLOPs; linear layers only: {fl['linear'] / 1e9:.3f}; "
        f"attention matmuls: {fl['attention'] / 1e9:.3f}",
        f"- weights: `{Path(cfg.models_dir) / name}.pt`, sha256 `{metrics['sha256']}`",
        "",
        "## Training",
        f"- command: `{cfg.command or 'hdt train lifter --config <file>'}`",
        *([f"- fine-tune: started from the weights of `{cfg.init_from}` (sha256 `{state['init_sha256']}`); "
           "the steps below are this run's own"] if cfg.init_from else []),
        f"- steps: {state['steps_done']} of {cfg.steps} (batch {cfg.batch_size}, window {state['window']} frames), "
        f"{state['train_seconds'] / 60:.1f} min wall time on {cfg.threads} CPU thread(s)",
        (f"- training data: {state['train_frames']:,} frames of 3D ({state['train_clips']} clips; each window "
         f"seen through one real rig camera or a virtual one), {state['train_windows']:,} windows (stride "
         f"{cfg.stride}); sampling weight per source in brackets:" if "train_clips" in state else
         f"- training data: {state['train_frames']:,} frames x camera views, {state['train_windows']:,} windows "
         f"(stride {cfg.stride}), every window equally likely:"),
        src,
        f"- 2D input: ground-truth projections (real rig, or virtual cameras with probability "
        f"{cfg.augment.p_virtual}) with augmentation `{cfg.augment.model_dump_json()}`",
        f"- loss: MPJPE + {cfg.loss.w_nmpjpe} N-MPJPE + {cfg.loss.w_velocity} velocity; AdamW lr {cfg.lr}, "
        f"seed {cfg.seed}",
    ]
    if cfg.prune_training is not None:
        why = ("one set of weights for pruned and unpruned inference" if cfg.prune_training.p_unpruned > 0
               else "every step pruned")
        lines.append(f"- pruning during training ({why}): `{cfg.prune_training.model_dump_json()}`")
    if cfg.p_causal:
        lines.append(f"- causal steps: {cfg.p_causal:.0%} of the steps ran the network unpruned with causal "
                     "temporal attention, so these weights also stream causally with cached keys/values")
    lines += ["", "## Held-out accuracy (clean ground-truth 2D, mean over actions)", "",
              *_acc_table(metrics["heldout"], cfg), *per_action, ""]
    if "heldout_causal" in metrics:
        lines += ["### Causal streaming (look-ahead 0)", "",
                  "What `StreamingLifter(lifter, lookahead=0)` emits (`hdt eval h36m --model "
                  f"{name} --causal`): each pose from past frames only, the network unpruned with causal temporal "
                  f"attention and cached keys/values, K = {metrics['causal_chunks']} staggered clip(s) "
                  "(`hdt_service/perception/lifter/causal.py`).", "",
                  *_acc_table(metrics["heldout_causal"], cfg), ""]
    lines += [
              "These numbers come from the training run above (small data, short CPU training). "
              "They are not comparable to published Human3.6M results.", "",
              "## Data acknowledgement", ""]
    for ack in acknowledgements(cfg):
        lines += [ack, ""]
    return "\n".join(lines)


def rerender_card(run_dir: str | Path, name: str, models_dir: str | Path | None = None) -> Path:
    """Write ``NAME.md`` again from a finished run's saved config and measured metrics (no re-evaluation).

    ``models_dir``: ship the candidate there first (copy its ``.pt`` and ``.json`` from the run's
    ``models_dir``) and write the card for that place, so that it names the weights where they are
    (a run that trains to ``runs/`` and ships to ``models/`` once it beat the shipped weights).
    """
    import shutil

    run = Path(run_dir)
    cfg = TrainConfig.model_validate_json((run / "config.json").read_text())
    src = Path(cfg.models_dir)
    if not (src / f"{name}.pt").is_file():  # checked before anything is copied
        raise FileNotFoundError(f"{src / name}.pt: the run {run} shipped no model called {name!r}")
    if json.loads((src / f"{name}.json").read_text()).get("sha256") != sha256(src / f"{name}.pt"):
        raise ValueError(f"{src / name}.pt does not match the sha256 its {name}.json records")
    if models_dir is not None and Path(models_dir).resolve() != src.resolve():
        dst = Path(models_dir)
        dst.mkdir(parents=True, exist_ok=True)
        for ext in (".pt", ".json"):
            shutil.copyfile(src / f"{name}{ext}", dst / f"{name}{ext}")
        cfg = cfg.model_copy(update={"models_dir": str(models_dir)})
    mdir = Path(cfg.models_dir)
    state = json.loads((run / "metrics.json").read_text())
    metrics = json.loads((mdir / f"{name}.json").read_text())
    entry = next((e for e in cfg.ship if e.name == name), None)
    if entry is None:
        raise ValueError(f"the run {run} has no [[ship]] entry {name!r}")
    prune = Lifter.load(mdir / f"{name}.pt").prune
    path = mdir / f"{name}.md"
    path.write_text(render_card(cfg, name, entry.description, prune, metrics, state))
    return path
