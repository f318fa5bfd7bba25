"""Causal restart benchmark: the causal stream with its clip restarted every R frames instead of every F.

The causal stream (``CausalStream``, K = 1) restarts its clip every F = 81 frames, so a pose has 0 to 80
frames of past context. Does a shorter restart period help? On the validation subjects (T05 + T08, the
four Human3.6M rigs, ground-truth 2D, ``ac-hpe-full``), for each period R: the frame-mean P1 (root-relative
MPJPE over every frame), the ``hdt eval h36m`` P1 (mean over action groups, per folder) and the velocity
error MPJVE (mm per frame), beside the offline windows; and the causal error by slot in the F-frame clip.

Each pose of period R comes from the causal network on the R-frame clip that starts at its restart (a causal
clip may be shorter than F; its slots are those of a full clip).

    python bench/causal_restart.py [--quick] [--json PATH]
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import machine_info, markdown_table, parse_args, write_outputs
from bench.lifter_generalisation import SETS
from hdt_service.data.h36m import load_2d, load_3d
from hdt_service.eval import h36m as ev
from hdt_service.perception.lifter.lifter import Lifter, clean_keypoints
from hdt_service.perception.lifter.registry import load_lifter
from hdt_service.skeleton.camera import cameras_for, load_cameras

PERIODS = (81, 41, 20, 9, 5, 3, 1)
SLOT_BINS = ((0, 1), (1, 3), (3, 9), (9, 20), (20, 40), (40, 60), (60, 81))


def predict_restarting(lf: Lifter, keypoints: np.ndarray, period: int, batch: int = 64) -> np.ndarray:
    """``(T, 17, 3)`` metres: frame t from the causal network on the clip of ``period`` frames begun at
    ``t - t % period`` (period = F: what ``predict_causal`` computes with one clip)."""
    kp = torch.from_numpy(clean_keypoints(keypoints))
    T = kp.shape[0]
    starts = np.arange(0, T, period)
    out = torch.empty(T, 17, 3)
    with torch.no_grad():
        for i in range(0, len(starts), batch):
            group = starts[i : i + batch]
            idx = torch.from_numpy(np.minimum(group[:, None] + np.arange(period)[None], T - 1))
            y = lf.net(kp[idx], causal=True)
            for s, ys in zip(group, y, strict=True):
                n = min(period, T - s)
                out[s : s + n] = ys[:n]
    return out.numpy()


def measure(lf: Lifter, run: Any, quick: bool) -> dict[str, Any]:
    """Frame-mean P1, per-folder ``hdt eval`` P1, MPJVE and P1 by slot of the F-frame clip, of ``run(kp)``."""
    F = lf.clip_len
    err, vel, by_folder = [], [], {}
    slot_sum, slot_n = np.zeros(F), np.zeros(F)
    for folder, subjects in SETS["val"][:1] if quick else SETS["val"]:
        gt, d2 = load_3d(folder / "data_3d_h36m.npz"), load_2d(folder / "data_2d_h36m_gt.npz")
        if quick:
            gt = {s: dict(list(gt[s].items())[:2]) for s in subjects}
        rig = load_cameras(folder / "cameras.json")
        preds: list[np.ndarray] = []

        def keep(kp: np.ndarray, preds: list = preds) -> np.ndarray:
            preds.append(np.asarray(run(kp)))
            return preds[-1]

        clips = ev.score_lifter(gt, d2, rig, subjects, [0, 1, 2, 3], keep)
        for c, p in zip(clips, preds, strict=True):
            t = cameras_for(c.subject, rig)[c.camera].world_to_camera(gt[c.subject][c.action].astype(np.float64))
            pr, tr = p - p[:, :1], t - t[:, :1]
            e = np.linalg.norm(pr - tr, axis=-1).mean(-1) * 1e3
            err.append(e)
            vel.append(np.linalg.norm(np.diff(pr, axis=0) - np.diff(tr, axis=0), axis=-1).mean(-1) * 1e3)
            np.add.at(slot_sum, np.arange(len(e)) % F, e)
            np.add.at(slot_n, np.arange(len(e)) % F, 1)
        by_folder[",".join(subjects)] = ev.aggregate(clips)[1]["p1_mm"]
    slots = {f"{lo}-{hi - 1}": float(slot_sum[lo:hi].sum() / max(slot_n[lo:hi].sum(), 1)) for lo, hi in SLOT_BINS}
    return {"p1_frames": float(np.concatenate(err).mean()), "mpjve": float(np.concatenate(vel).mean()),
            "p1_eval": by_folder, "frames": int(sum(len(e) for e in err)), "p1_by_slot": slots}


def main() -> None:
    args = parse_args(__doc__.splitlines()[0])
    torch.set_num_threads(2)
    lf = load_lifter("ac-hpe-full")
    periods = (81, 9) if args.quick else PERIODS
    runs: dict[str, dict[str, Any]] = {"offline": measure(lf, lf.predict_sequence, args.quick)}
    for R in tqdm(periods, desc="restart periods"):
        runs[f"R={R}"] = measure(lf, lambda kp, R=R: predict_restarting(lf, kp, R), args.quick)
    rows = [{"mode": k, "frames": v["frames"], "P1 (frame mean) mm": v["p1_frames"], "MPJVE mm/frame": v["mpjve"],
             **{f"P1 {subj} mm": p for subj, p in v["p1_eval"].items()}} for k, v in runs.items()]
    slot_rows = [{"mode": k, **{f"slots {s}": e for s, e in runs[k]["p1_by_slot"].items()}}
                 for k in ("offline", f"R={lf.clip_len}")]
    print(markdown_table(rows))
    print(markdown_table(slot_rows))
    body = "\n".join([
        "`ac-hpe-full` on the validation subjects (T05, CMU; T08, HDM05), ground-truth 2D through the four "
        "Human3.6M rigs. `offline` = `hdt eval h36m --model ac-hpe-full` (bidirectional windows); `R=81` = "
        "what the causal stream emits (`--causal`, one clip restarted every 81 frames); `R=n` = the clip "
        "restarted every n frames. P1 (frame mean) = root-relative MPJPE over every frame; `P1 <subject>` = "
        "`hdt eval h36m`'s P1 (mean over action groups); MPJVE = the error of the frame-to-frame motion.", "",
        markdown_table(rows), "",
        "## P1 by slot in the 81-frame clip (frame t at slot t mod 81), mm", "",
        "The causal error grows with the slot; the restart periods above say whether less context is what "
        "lowers it at the first slots.", "",
        markdown_table(slot_rows), "",
    ])
    path = write_outputs("causal_restart", args, {"runs": runs}, body, machine_info(("torch", "numpy")))
    if path:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
