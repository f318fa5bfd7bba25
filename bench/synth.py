"""Benchmark of ``hdt data synth``: generation time and how human the motion is.

``python bench/synth.py [--quick] [--json PATH]`` prints tables; the full run
writes ``docs/benchmarks/synth.md``.

* time: :func:`hdt_service.data.synth.synthesize` for 7 subjects x 11 actions
  x 20 s (one take each), with and without the detector model, against the
  issue's budget of well under a minute; and the time to write the files;
* motion: per action, the joint speeds (median, 99th percentile, maximum) and
  accelerations, the wrist's peak speed, how rigid the bones are;
* walking next to real motion capture: the same statistics for the synthetic
  ``Walk`` takes and for the real walking clips of ``../shared/data/mocap_h36m``
  (CMU, skipped if the folder is absent);
* detections: pixel error of the simulated detector against the exact 2D.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import REPO, machine_info, markdown_table, parse_args, write_outputs
from hdt_service.data import synth as sy
from hdt_service.data.actions import ACTIONS
from hdt_service.data.body import bone_lengths
from hdt_service.data.h36m import load_3d
from hdt_service.skeleton.layouts import H36M17

REAL = REPO.parent / "shared" / "data" / "mocap_h36m" / "data_3d_h36m.npz"
BUDGET_S = 60.0
FPS = 50.0


def motion_stats(clips: list[np.ndarray]) -> dict[str, float]:
    """Speed/acceleration statistics over all joints and frames of ``clips`` ``[(T, 17, 3)]``."""
    v = np.concatenate([np.linalg.norm(np.diff(c, axis=0), axis=-1).ravel() * FPS for c in clips])
    a = np.concatenate([np.linalg.norm(np.diff(c, 2, axis=0), axis=-1).ravel() * FPS**2 for c in clips])
    wrists = [H36M17.index("l_wrist"), H36M17.index("r_wrist")]
    wv = max(float(np.linalg.norm(np.diff(c[:, wrists], axis=0), axis=-1).max()) * FPS for c in clips)
    return {
        "speed_p50_m_s": float(np.median(v)), "speed_p99_m_s": float(np.percentile(v, 99)),
        "speed_max_m_s": float(v.max()), "accel_p99_m_s2": float(np.percentile(a, 99)),
        "accel_max_m_s2": float(a.max()), "wrist_peak_m_s": wv,
    }


def time_generation(subjects: tuple[str, ...], seconds: float, detections: bool) -> tuple[float, sy.SynthSet]:
    t0 = time.perf_counter()
    data = sy.synthesize(subjects=subjects, seed=0, seconds_per_action=seconds, takes=1, detections=detections)
    return time.perf_counter() - t0, data


def detection_stats(data: sy.SynthSet) -> dict[str, float]:
    assert data.detections is not None
    errs, dropped, total = [], 0, 0
    for s, acts in data.dataset_2d.positions.items():
        for a, views in acts.items():
            for gt, det in zip(views, data.detections.positions[s][a], strict=True):
                ok = det[..., 2] > 0
                errs.append(np.linalg.norm(det[..., :2] - gt, axis=-1)[ok])
                dropped += int((~ok).sum())
                total += ok.size
    e = np.concatenate(errs)
    return {"median_px": float(np.median(e)), "mean_px": float(e.mean()), "p95_px": float(np.percentile(e, 95)),
            "dropped_fraction": dropped / total}


def main() -> None:
    args = parse_args(__doc__.splitlines()[0])
    subjects = sy.DEFAULT_SUBJECTS[:2] if args.quick else sy.DEFAULT_SUBJECTS
    seconds = 5.0 if args.quick else 20.0
    t_plain, _ = time_generation(subjects, seconds, detections=False)
    t_det, data = time_generation(subjects, seconds, detections=True)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        data.write(tmp)
        t_write = time.perf_counter() - t0
        size_mb = sum(p.stat().st_size for p in Path(tmp).iterdir()) / 1e6
    frames = sum(c.shape[0] for acts in data.positions_3d.values() for c in acts.values())
    timing = [
        {"job": f"synthesize {len(subjects)} subj x {len(ACTIONS)} actions x {seconds:g} s", "detections": "no",
         "seconds": t_plain, "frames": frames, "share_of_60s_budget": t_plain / BUDGET_S},
        {"job": "same", "detections": "yes", "seconds": t_det, "frames": frames,
         "share_of_60s_budget": t_det / BUDGET_S},
        {"job": f"write files ({size_mb:.0f} MB)", "detections": "yes", "seconds": t_write, "frames": frames,
         "share_of_60s_budget": t_write / BUDGET_S},
    ]
    motion = []
    for a in ACTIONS:
        clips = [acts[a].astype(np.float64) for acts in data.positions_3d.values()]
        bones = max(float(np.ptp(bone_lengths(c), axis=0).max()) for c in clips)
        motion.append({"action": a, **motion_stats(clips), "bone_ptp_mm": 1000 * bones})
    walk = [{"data": "synthetic Walk", **motion_stats([acts["Walk"].astype(np.float64)
                                                      for acts in data.positions_3d.values()])}]
    if REAL.is_file():
        real = load_3d(REAL)
        clips = [c.astype(np.float64) for acts in real.values() for a, c in acts.items() if a.startswith("Walk")]
        walk.append({"data": f"real CMU walking ({len(clips)} clips)", **motion_stats(clips)})
    heights = {s: b.height for s, b in data.bodies.items()}
    det = detection_stats(data)

    body = (
        "## Generation time\n\n" + markdown_table(timing)
        + f"\nTarget: well under {BUDGET_S:.0f} s for ~7 subjects x ~10 actions x 20 s.\n\n"
        + "## Motion per action (all subjects)\n\n" + markdown_table(motion)
        + "\n## Walking next to real motion capture\n\n" + markdown_table(walk)
        + "\nThe real clips are walking on uneven terrain and start-walk-stop (CMU subjects 03 and 131), "
        "slower than the synthetic 1.0-1.4 m/s loops, so their median speed is lower; the synthetic "
        "feet swing with a minimum-jerk profile, which peaks higher than a real swing.\n"
        + "\n## Subjects\n\n" + markdown_table([{"subject": s, "height_m": h} for s, h in heights.items()])
        + "\n## Simulated detections vs exact projections (1000-pixel images)\n\n" + markdown_table([det])
    )
    print(body)
    results: dict[str, Any] = {"timing": timing, "motion": motion, "walk": walk, "heights": heights,
                               "detections": det}
    path = write_outputs("synth", args, results, body, machine_info(("numpy", "scipy")))
    if path:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
