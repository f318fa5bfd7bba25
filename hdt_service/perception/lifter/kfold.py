"""Model selection by subject: k-fold cross-validation of training recipes over the real subjects.

``python -m hdt_service.perception.lifter.kfold --config FILE --folds T01 T02,T04,T05 ... --setting NAME:JSON ...``

For each fold, the fold's subjects are taken out of every source's training subjects and become its
validation subjects; the config's validation subjects are trained on in the other folds, its test
subjects stay out of training and are never looked at here. Each setting (a JSON object of config overrides, e.g.
``{"augment": {"p_virtual": 0}}``) is trained on every fold for ``--steps`` steps (from scratch, or
fine-tuned from ``--init-from`` weights when the CPU budget allows no more) and
scored on the fold's subjects with clean ground-truth 2D and with the detector-noise model. The
summary (mean and spread over folds) is what chooses the recipe of the shipped models; the numbers
the shipped models are reported with come from other subjects (the config's test subjects).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from hdt_service.perception.lifter.config import TrainConfig, load_config
from hdt_service.perception.lifter.data import Sequence, detector_noise
from hdt_service.perception.lifter.evaluate import evaluate
from hdt_service.perception.lifter.lifter import Lifter, build_network, load_torch_file
from hdt_service.perception.lifter.masking import mask_missing

NOISE = {"drop": 0.2, "jitter_px": 3.0}
"""The detector noise of the noisy score: 20 % of the joints dropped, 3 px jitter (issue 14's target)."""


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` merged in (nested dicts merged, everything else replaced)."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def fold_config(cfg: TrainConfig, fold: list[str], setting: dict[str, Any], out_dir: str, steps: int,
                max_minutes: float, init_from: str = "") -> TrainConfig:
    """``cfg`` trained without ``fold`` (validated on it), with ``setting``'s overrides, nothing shipped."""
    raw = merge(cfg.model_dump(), setting)
    drop_3d_only = bool(raw.pop("drop_3d_only_sources", False))
    data = []
    for src in raw["data"]:
        real = src["train_subjects"] + [s for s in src["val_subjects"] if s not in src["train_subjects"]]
        train = [s for s in real if s not in fold and s not in src["test_subjects"]]
        val = [s for s in fold if s in real]
        if drop_3d_only and not (Path(src["dir"]) / "data_2d_h36m_gt.npz").is_file():
            continue
        if train or val:
            data.append({**src, "train_subjects": train, "val_subjects": val, "test_subjects": []})
    raw.update(data=data, ship=[], out_dir=out_dir, steps=steps, max_minutes=max_minutes, init_from=init_from,
               command=f"kfold fold {','.join(fold)}")
    return TrainConfig.model_validate(raw)


def noisy(seqs: list[Sequence], seed: int) -> list[Sequence]:
    """The sequences with the detector-noise model (:data:`NOISE`) on their 2D, masked as at inference."""
    out = []
    for i, s in enumerate(seqs):
        rng = np.random.default_rng([seed, i])
        # Screen units: x spans 2 over the image width (1000 px for the Human3.6M rigs used here).
        kp = detector_noise(s.inputs, rng, jitter=NOISE["jitter_px"] * 2 / 1000, drop=NOISE["drop"])
        kp[kp[..., 2] == 0] = 0.0
        out.append(Sequence(s.subject, s.action, s.camera, mask_missing(kp), s.targets))
    return out


def run_fold(cfg: TrainConfig) -> dict[str, Any]:
    """Train one fold (resumes a finished run) and score it on the fold's subjects."""
    from hdt_service.perception.lifter.train import load_split, train, window_length

    state = train(cfg)
    ck = load_torch_file(Path(cfg.out_dir) / "checkpoint.pt")
    net = build_network(cfg.kind, cfg.model)
    net.load_state_dict(ck["net"])
    lifter = Lifter(cfg.kind, net, cfg.model, None, "fold")
    split = load_split(cfg, window_length(cfg, net))
    seqs = [q for v in split.val.values() for q in v]
    clean, dirty = evaluate(lifter, seqs), evaluate(lifter, noisy(seqs, cfg.seed))
    return {"subjects": sorted({q.subject for q in seqs}), "frames": clean.frames, "steps": state["steps_done"],
            "minutes": state["train_seconds"] / 60, "p1_mm": clean.p1_mm, "p2_mm": clean.p2_mm,
            "n_mpjpe_mm": clean.n_mpjpe_mm, "noisy_p1_mm": dirty.p1_mm, "noisy_p2_mm": dirty.p2_mm}


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and standard deviation over folds of every error."""
    keys = ("p1_mm", "p2_mm", "n_mpjpe_mm", "noisy_p1_mm", "noisy_p2_mm")
    return {k: {"mean": float(np.mean([r[k] for r in rows])), "std": float(np.std([r[k] for r in rows]))}
            for k in keys}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--folds", nargs="+", required=True, help="comma-separated subjects per fold")
    ap.add_argument("--setting", action="append", required=True, help="NAME:JSON config overrides")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--max-minutes", type=float, default=10.0)
    ap.add_argument("--out", default="runs/lifter/kfold")
    ap.add_argument("--init-from", default="", help="start every fold from these weights (a short fine-tune; "
                    "then no fold may hold out a subject those weights trained on)")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    folds = [f.split(",") for f in args.folds]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"config": args.config, "steps": args.steps, "folds": folds, "noise": NOISE,
                              "init_from": args.init_from,
                              "settings": {}}
    for spec in args.setting:
        name, _, js = spec.partition(":")
        setting = json.loads(js or "{}")
        rows = []
        for k, fold in enumerate(folds):
            fc = fold_config(cfg, fold, setting, str(out / name / f"fold{k}"), args.steps, args.max_minutes,
                             args.init_from)
            rows.append(run_fold(fc))
            print(json.dumps({"setting": name, "fold": fold, **rows[-1]}), flush=True)
        result["settings"][name] = {"overrides": setting, "folds": rows, "summary": summarise(rows)}
        (out / "kfold.json").write_text(json.dumps(result, indent=1))
    for name, r in result["settings"].items():
        s = r["summary"]
        print(f"{name}: " + ", ".join(f"{k} {v['mean']:.1f} ± {v['std']:.1f}" for k, v in s.items()))


if __name__ == "__main__":
    main()
