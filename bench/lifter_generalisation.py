"""Lifter generalisation benchmark: people and cameras the models never saw (issue 15).

For the four shipped lifters (``ac-hpe``, ``ac-hpe-full``, ``tcn``, ``mlp``) and, for comparison, the
weights they replace (``--baseline-rev``, read from git into ``runs/lifter/baseline/``):

* accuracy on real people no model trained on, scored exactly as ``hdt eval h36m --model NAME`` scores
  (``hdt_service.eval.h36m.score_lifter``, ground-truth 2D through the four Human3.6M rigs): P1, P2,
  N-MPJPE, the global rotation left after scale alignment (Procrustes angle), P1 per camera with the
  spread over the four cameras, P1 per action group; and with detector-style noise on the 2D
  (``--noise drop=0.2,jitter=3``, seed 0), the rise of P1;
* the hypothesis of the P1 >> P2 gap: the same people seen through virtual cameras at 4 m at
  elevations 0-60 degrees (four azimuths): P1, N-MPJPE, P2 and the rotation angle per elevation;
* the causal cached stream (``CausalStream``) of ``ac-hpe-full``: ms per frame on one thread and its
  P1 beside the offline P1;
* the subject k-fold that chose the training recipe (``runs/lifter/kfold-mlp/kfold.json``, from
  ``python -m hdt_service.perception.lifter.kfold``), when present.

Sets: ``test`` = T03 (CMU) + T07 (HDM05), never used to choose anything; ``val`` = T05 (CMU) + T08
(HDM05), the validation subjects that decided whether new weights ship. The baseline weights trained
on T01, T02 and were tuned on T03, T04.

    python bench/lifter_generalisation.py [--quick] [--json PATH]
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import REPO, machine_info, markdown_table, parse_args, write_outputs
from hdt_service.data.h36m import load_2d, load_3d
from hdt_service.eval import h36m as ev
from hdt_service.metrics.pose import mpjpe, n_mpjpe, p_mpjpe
from hdt_service.perception.lifter.causal import CausalStream, predict_causal, push_many
from hdt_service.perception.lifter.data import look_at, view_through
from hdt_service.perception.lifter.lifter import Lifter
from hdt_service.perception.lifter.registry import load_lifter
from hdt_service.skeleton.camera import Camera, cameras_for, load_cameras

DATA = REPO.parent / "shared" / "data"
SETS = {
    "test": [(DATA / "mocap_h36m", ["T03"]), (DATA / "mocap_h36m_more" / "hdm05", ["T07"])],
    "val": [(DATA / "mocap_h36m_more", ["T05"]), (DATA / "mocap_h36m_more" / "hdm05", ["T08"])],
}
NAMES = ("ac-hpe", "ac-hpe-full", "tcn", "mlp")
BASELINE_REV = "0f98a9d"  # the last commit with the issue-13 weights
TORCH_STREAM_REV = "98f2ee8"  # the last commit whose CausalStream made its PyTorch calls per frame
FLOAT_CACHE_REV = "f4713d0"  # the last commit whose stream kernel cached keys and values as float32
ONE_CHANNEL_REV = "3ae8a1f"  # the last commit whose temporal attention passed over the cache a channel at a time
COLD_BYTES = 48 << 20  # read before each timed push: more than this host's 32 MiB L3
NOISE = ev.Noise2D(drop=0.2, jitter=3.0, seed=0)
ELEVATIONS = (0, 30, 60)
TIMING_COLUMNS = ["model", "median_ms", "mean_ms", "p99_ms", "min_ms", "max_abs_diff_from_this_m"]
AZIMUTHS = (0, 90, 180, 270)
KFOLD = REPO / "runs" / "lifter" / "kfold-mlp" / "kfold.json"
CACHE = REPO / "runs" / "lifter" / "generalisation-cache.json"
"""Results per (weights sha256, measurement): a rerun measures only weights it has not measured yet."""


def cached(lf: Lifter, what: str, quick: bool, fn: Any) -> Any:
    """``fn()``, or its stored result for these weights (by sha256 of the weights file) and ``what``."""
    from hdt_service.perception.lifter.cards import sha256
    from hdt_service.perception.lifter.registry import checkpoint_path

    key = f"{sha256(checkpoint_path(lf.name) if not lf.name.endswith('.pt') else Path(lf.name))}:"
    key += f"{lf.prune}:{what}:{'quick' if quick else 'full'}"
    store = json.loads(CACHE.read_text()) if CACHE.is_file() else {}
    if key not in store:
        store[key] = fn()
        store = {**(json.loads(CACHE.read_text()) if CACHE.is_file() else {}), key: store[key]}
        CACHE.parent.mkdir(parents=True, exist_ok=True)
        CACHE.write_text(json.dumps(store))
    return store[key]


def baseline(name: str, rev: str) -> Lifter:
    """The weights of ``name`` at git revision ``rev`` (written under runs/lifter/baseline/)."""
    out = REPO / "runs" / "lifter" / "baseline" / rev / f"{name}.pt"
    if not out.is_file():
        out.parent.mkdir(parents=True, exist_ok=True)
        blob = subprocess.run(["git", "show", f"{rev}:models/{name}.pt"], cwd=REPO, capture_output=True, check=True)
        out.write_bytes(blob.stdout)
    return Lifter.load(out, name=str(out))


def rotation_deg(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per-frame angle (degrees) of the rotation that best aligns root-relative ``pred`` to ``target``."""
    p = pred - pred.mean(-2, keepdims=True)
    t = target - target.mean(-2, keepdims=True)
    U, _, Vt = np.linalg.svd(np.swapaxes(p, -1, -2) @ t)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones(U.shape[:-1])
    D[..., -1] = d
    R = (U * D[..., None, :]) @ Vt
    return np.degrees(np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))


def score(lf: Any, sets: list[tuple[Path, list[str]]], noise: ev.Noise2D | None, quick: bool
          ) -> dict[str, Any]:
    """``hdt eval h36m``'s scoring of ``lf`` on every folder of a set, aggregated over them."""
    clips, rot = [], []
    for folder, subjects in sets:
        gt, d2 = load_3d(folder / "data_3d_h36m.npz"), load_2d(folder / "data_2d_h36m_gt.npz")
        if quick:
            gt = {s: dict(list(gt[s].items())[::8]) for s in subjects}
        rig = load_cameras(folder / "cameras.json")
        preds: list[np.ndarray] = []
        run = lf.predict_sequence if hasattr(lf, "predict_sequence") else lf

        def keep(kp: np.ndarray, run: Any = run, preds: list = preds) -> np.ndarray:
            preds.append(np.asarray(run(kp)))
            return preds[-1]

        got = ev.score_lifter(gt, d2, rig, subjects, [0, 1, 2, 3], keep, noise=noise)
        for c, p in zip(got, preds, strict=True):
            cam = cameras_for(c.subject, rig)[c.camera]
            t = cam.world_to_camera(gt[c.subject][c.action].astype(np.float64))
            rot.append(rotation_deg(p - p[:, :1], t - t[:, :1]))
        clips += got
    per_action, mean = ev.aggregate(clips)
    cams = {}
    for k in range(4):
        _, m = ev.aggregate([c for c in clips if c.camera == k])
        cams[k] = m["p1_mm"]
    return {"p1": mean["p1_mm"], "p2": mean["p2_mm"], "n_mpjpe": mean["n_mpjpe_mm"],
            "rot_deg": float(np.mean(np.concatenate(rot))), "frames": sum(c.frames for c in clips),
            "per_camera": cams, "camera_spread": max(cams.values()) - min(cams.values()),
            "camera_std": float(np.std(list(cams.values()))),
            "per_action": {a: s.p1_mm for a, s in per_action.items()}}


def elevation_sweep(lf: Lifter, quick: bool) -> dict[int, dict[str, float]]:
    """P1, N-MPJPE, P2 and rotation angle through virtual cameras at 4 m, per elevation (test set 3D)."""
    worlds = []
    for folder, subjects in SETS["test"]:
        gt = load_3d(folder / "data_3d_h36m.npz")
        for s in subjects:
            worlds += list(gt[s].values())[:: (24 if quick else 8)]
    out = {}
    for el in ELEVATIONS:
        e1, en, e2, er = [], [], [], []
        for w in worlds:
            root = w[:, 0].mean(0)
            for az in AZIMUTHS:
                a, e = np.deg2rad(az), np.deg2rad(el)
                centre = root + 4.0 * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
                cam = Camera("sweep", 1000, 1000, np.array([1145.0, 1145.0]), np.array([500.0, 500.0]),
                             R_world_to_cam=look_at(centre, root), translation=centre)
                x, y = view_through(cam, w)
                p = lf.predict_sequence(x)
                e1.append(mpjpe(p, y))
                en.append(n_mpjpe(p, y))
                e2.append(p_mpjpe(p, y))
                er.append(rotation_deg(p - p[:, :1], y))
        out[el] = {k: float(np.mean(np.concatenate(v))) * (1 if k == "rot_deg" else 1e3)
                   for k, v in (("p1", e1), ("n_mpjpe", en), ("p2", e2), ("rot_deg", er))}
    return out


@functools.cache  # written and imported once per revision: the timing runs five times
def old_stream_module(rev: str) -> Any:
    """The module ``causal`` as it was at git revision ``rev`` (to time the code before and after, paired)."""
    import importlib.util

    def load(name: str, path: Path) -> Any:
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
        sys.modules[name] = mod
        spec.loader.exec_module(mod)  # type: ignore[union-attr]
        return mod

    def show(file: str) -> str | None:
        got = subprocess.run(["git", "show", f"{rev}:hdt_service/perception/lifter/{file}"], cwd=REPO,
                             capture_output=True, text=True)
        return got.stdout if got.returncode == 0 else None

    folder = REPO / "runs" / "lifter" / "baseline" / rev
    folder.mkdir(parents=True, exist_ok=True)
    src = show("causal.py")
    if src is None:
        raise RuntimeError(f"git show {rev}:hdt_service/perception/lifter/causal.py failed (is {rev} in this clone?)")
    kernel = show("stream_kernel.py")
    if kernel is not None:  # that revision's kernel beside its causal.py, not this one's
        (folder / "stream_kernel.py").write_text(kernel)
        load(f"stream_kernel_{rev}", folder / "stream_kernel.py")
        src = src.replace("hdt_service.perception.lifter.stream_kernel", f"stream_kernel_{rev}")
    (folder / "causal.py").write_text(src)
    return load(f"causal_{rev}", folder / "causal.py")


def stream_timing(lf: Lifter, frames: int, people: int = 1) -> dict[str, dict[str, float]]:
    """Per-frame wall ms of ``CausalStream.push`` (``people`` > 1: of ``push_many`` on that many streams) on one
    thread after the first clip: this code, the code at :data:`ONE_CHANNEL_REV`, at :data:`FLOAT_CACHE_REV`, at
    :data:`TORCH_STREAM_REV` and (one person) at :data:`BASELINE_REV`, pushed in turn, each push with the caches
    cold (same weights, same frames; median, mean, p99, min; the largest difference of this code's poses from
    each)."""
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    kp = rng.uniform(-0.5, 0.5, (lf.clip_len + frames, people, 17, 3)).astype(np.float32)
    kp[..., 2] = 1
    impls: dict[str, Any] = {"this code": (CausalStream, push_many)}
    revs = (ONE_CHANNEL_REV, FLOAT_CACHE_REV, TORCH_STREAM_REV)
    for rev in (*revs, BASELINE_REV) if people == 1 else revs:
        mod = old_stream_module(rev)
        impls[f"code at {rev}"] = (mod.CausalStream, getattr(mod, "push_many", None))
    streams = {k: [cls(lf) for _ in range(people)] for k, (cls, _) in impls.items()}

    def push(k: str, t: int) -> np.ndarray:
        if people == 1:
            return streams[k][0].push(kp[t, 0])[None]
        return impls[k][1](streams[k], kp[t])

    ts: dict[str, list[float]] = {k: [] for k in streams}
    diff = {k: 0.0 for k in streams}
    # Each push after reading more memory than the L3 cache holds, untimed: in the cell the other processes run
    # between two frames of a person, and without it each code found the caches as the one before left them
    # (the PyTorch calls' pushes left them cold, a kernel's own repeats warm: on 2026-12-25 the same kernel took
    # 1.73 ms paired with its float32 twin alone and 2.17 ms among the PyTorch calls, minutes apart).
    spill = np.ones(COLD_BYTES // 4, dtype=np.float32)
    with threadpool_limits(1):  # BLAS, where a kernel calls it, on one thread too
        for k in streams:
            for t in range(lf.clip_len):
                push(k, t)
        for t in range(lf.clip_len, lf.clip_len + frames):
            out = {}
            for k in streams:
                spill.sum()
                t0 = time.perf_counter()
                out[k] = push(k, t)
                ts[k].append((time.perf_counter() - t0) * 1e3)
            for k in streams:
                diff[k] = max(diff[k], float(np.abs(out[k] - out["this code"]).max()))
    torch.set_num_threads(2)
    res = {k: {"median_ms": float(np.median(v)), "mean_ms": float(np.mean(v)), "p99_ms": float(np.percentile(v, 99)),
               "min_ms": float(np.min(v))} for k, v in ts.items()}
    for k in streams:
        if k != "this code":
            res[k]["max_abs_diff_from_this_m"] = diff[k]
    return res


def main() -> None:
    args = parse_args(__doc__.splitlines()[0])
    torch.set_num_threads(2)
    models: dict[str, Lifter] = {}
    # HDT_BENCH_ONLY_BEFORE=1: measure (and cache) only the old weights, e.g. while the new ones train.
    only_before = os.environ.get("HDT_BENCH_ONLY_BEFORE") == "1"
    # HDT_BENCH_MODELS=a,b: only these names (the CPU budget of a shared machine); default all four.
    names = [n for n in os.environ.get("HDT_BENCH_MODELS", ",".join(NAMES)).split(",") if n]
    for n in names:
        if not only_before:
            models[n] = load_lifter(n)
        models[f"{n} (before)"] = baseline(n, BASELINE_REV)
    rows, per_action, sweeps = [], defaultdict(dict), {}
    set_names = [x for x in os.environ.get("HDT_BENCH_SETS", "test,val").split(",") if x]
    for name, lf in models.items():
        for set_name, sets in ((k, SETS[k]) for k in set_names):
            clean = cached(lf, f"{set_name}:clean", args.quick,
                           lambda lf=lf, sets=sets: score(lf, sets, None, args.quick))
            # The noisy and the causal scores on the test set only (the CPU budget of a shared machine).
            noisy = clean if set_name != "test" else cached(
                lf, f"{set_name}:noisy", args.quick, lambda lf=lf, sets=sets: score(lf, sets, NOISE, args.quick))
            row = {"model": name, "set": set_name, "frames": clean["frames"], "P1": clean["p1"],
                   "N-MPJPE": clean["n_mpjpe"], "P2": clean["p2"], "N-P2": clean["n_mpjpe"] - clean["p2"],
                   "rot_deg": clean["rot_deg"], **{f"P1_cam{k}": v for k, v in clean["per_camera"].items()},
                   "cam_spread": clean["camera_spread"]}
            if set_name == "test":
                row["P1_noisy"], row["noise_rise_%"] = noisy["p1"], 100 * (noisy["p1"] / clean["p1"] - 1)
            if lf.supports_cached_stream and lf.trained_causal and lf.prune is None and set_name == "test":
                row["P1_causal"] = cached(lf, f"{set_name}:causal", args.quick, lambda lf=lf, sets=sets: score(
                    lambda kp: predict_causal(lf, kp), sets, None, args.quick))["p1"]
                row["causal_+%"] = 100 * (row["P1_causal"] / clean["p1"] - 1)
            rows.append(row)
            if set_name == "test":
                per_action[name] = clean["per_action"]
            print(json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
        if name.startswith("ac-hpe-full"):
            sweeps[name] = {int(k): v for k, v in cached(lf, "sweep", args.quick,
                                                         lambda lf=lf: elevation_sweep(lf, args.quick)).items()}
            print(name, json.dumps(sweeps[name]), flush=True)
    if only_before:
        return
    timing: dict[str, Any] = {}
    if "ac-hpe-full" in models:
        lf, n = models["ac-hpe-full"], 60 if args.quick else 400
        timing = stream_timing(lf, n)
        # This shared host's speed changes from minute to minute: the same pairing again, for the spread.
        timing["repeats"] = [{k: v["median_ms"] for k, v in stream_timing(lf, n).items()}
                             for _ in range(1 if args.quick else 3)]
        timing["three people"] = stream_timing(lf, n, people=3)
    print(json.dumps(timing))
    kfold = json.loads(KFOLD.read_text()) if KFOLD.is_file() else None
    tg = targets(rows, timing)
    body = render(rows, per_action, sweeps, timing, kfold, tg)
    print(markdown_table(rows, columns(rows)))
    print(markdown_table(tg))
    path = write_outputs("lifter_generalisation", args, {"rows": rows, "per_action": per_action, "sweeps": sweeps,
                                                         "timing": timing, "kfold": kfold, "targets": tg},
                         body, machine_info(("torch", "numpy")))
    if path:
        print(f"wrote {path}")


def columns(rows: list[dict[str, Any]]) -> list[str]:
    """Every key of ``rows``, in first-seen order (the test rows have more columns than the validation rows)."""
    return list(dict.fromkeys(k for r in rows for k in r))


def targets(rows: list[dict[str, Any]], timing: dict[str, Any]) -> list[dict[str, Any]]:
    """The issue's targets on the test set, for the models measured (a target needing a missing one is left out)."""
    r = {(x["model"], x["set"]): x for x in rows}
    out = []

    def add(target: str, measured: str, met: bool) -> None:
        out.append({"target": target, "measured": measured, "met": "yes" if met else "NO"})

    a, f = r.get(("ac-hpe", "test")), r.get(("ac-hpe-full", "test"))
    for b in ("tcn", "mlp"):
        for m in ("P1", "P2"):
            if a and (b, "test") in r:
                gain = 1 - a[m] / r[b, "test"][m]
                add(f"ac-hpe >= 5 % better than {b} in {m} (test)", f"{a[m]:.1f} vs {r[b, 'test'][m]:.1f} mm "
                    f"({gain:+.1%})", gain >= 0.05)
    if a and f:
        add("ac-hpe P1 within +1 % of ac-hpe-full (test)", f"{a['P1']:.1f} vs {f['P1']:.1f} mm "
            f"({a['P1'] / f['P1'] - 1:+.1%})", a["P1"] <= 1.01 * f["P1"])
    for m in (a, f):
        if m:
            add(f"{m['model']} P1 <= 70 mm on unseen people (test)", f"{m['P1']:.1f} mm", m["P1"] <= 70)
            add(f"{m['model']}: spread over the four cameras <= 5 mm (test)", f"{m['cam_spread']:.1f} mm",
                m["cam_spread"] <= 5)
            add(f"{m['model']}: P1 rises <= 15 % with drop=0.2, jitter=3 px (test)", f"{m['P1']:.1f} -> "
                f"{m['P1_noisy']:.1f} mm ({m['noise_rise_%']:+.1f} %)", m["noise_rise_%"] <= 15)
    if "this code" in timing:
        t, b = timing["this code"], timing[f"code at {TORCH_STREAM_REV}"]
        again = [r["this code"] for r in timing.get("repeats", [])]
        # Judged on the median of the runs' medians: one run on this shared host can be a fast or a slow minute.
        add("causal cached stream <= 2 ms per frame, one thread", f"median {t['median_ms']:.2f} ms, mean "
            f"{t['mean_ms']:.2f} ms, min {t['min_ms']:.2f} ms (the PyTorch calls of {TORCH_STREAM_REV}, "
            f"interleaved: median {b['median_ms']:.2f}, min {b['min_ms']:.2f} ms); medians of the runs again: "
            f"{', '.join(f'{m:.2f}' for m in again)} ms", float(np.median([t["median_ms"], *again])) <= 2)
    if f and "causal_+%" in f:
        add("causal stream within +3 % of the offline P1 (test)", f"{f['P1_causal']:.1f} vs {f['P1']:.1f} mm "
            f"({f['causal_+%']:+.1f} %)", f["causal_+%"] <= 3)
    return out


def render(rows: list[dict[str, Any]], per_action: dict[str, dict[str, float]], sweeps: dict[str, Any],
           timing: dict[str, Any], kfold: dict[str, Any] | None, tg: list[dict[str, Any]]) -> str:
    acts = sorted({a for v in per_action.values() for a in v})
    pa = [{"model": m, **{a: v.get(a, float("nan")) for a in acts}} for m, v in per_action.items()]
    sw = [{"model": m, "elevation_deg": el, **v} for m, s in sweeps.items() for el, v in s.items()]
    chosen = [f"{k}={os.environ[k]}" for k in ("HDT_BENCH_MODELS", "HDT_BENCH_SETS") if os.environ.get(k)]
    lines = [
        *([f"Run with `{' '.join(chosen)}` (the CPU budget of a shared machine): only those models and sets.", ""]
          if chosen else []),
        "Models: the shipped `models/NAME.pt` and, as `NAME (before)`, the weights at commit "
        f"`{BASELINE_REV}` (issue 13: trained on T01, T02 and the synthetic set, tuned on T03, T04). "
        "Sets: `test` = T03 (CMU subject 16: two jumps, 328 frames) and T07 (HDM05 actor bk), "
        "which no new model trained on or was chosen on; `val` = T05 (CMU 135) and T08 (HDM05 dg), the "
        "validation subjects that decided whether new weights ship. Scored like `hdt eval h36m --model NAME "
        "--cameras 0,1,2,3` (ground-truth 2D through the four Human3.6M rigs of each subject; mean over action "
        "groups, mm). `N-P2` = N-MPJPE - P2: what a rotation would still fix after scale; `rot_deg` = mean angle "
        "of the Procrustes rotation between prediction and truth. `P1_noisy` = with `--noise drop=0.2,jitter=3` "
        "(20 % of the joints dropped the OpenPose way and masked, 3 px jitter, seed 0). `P1_causal` = what the "
        "causal cached stream emits (`--causal`).", "",
        markdown_table(rows, columns(rows)), "",
        "## P1 per action group (test set, clean 2D)", "", markdown_table(pa), "",
        "## Camera elevation (the P1 >> P2 hypothesis)", "",
        f"The test people's 3D seen through virtual cameras 4 m away at azimuths {list(AZIMUTHS)} degrees, "
        "looking at the pelvis (f = 1145 px, 1000 x 1000 px, no distortion), per elevation above the pelvis.", "",
        markdown_table(sw), "",
        "## Causal cached stream timing (`ac-hpe-full`, one thread, random 2D, after the first 81 frames; this "
        "code (one compiled kernel per frame, int16 key/value cache, the temporal attention four channels a pass), "
        f"the code at `{ONE_CHANNEL_REV}` (the same kernel, one channel a pass), at `{FLOAT_CACHE_REV}` (one "
        f"channel a pass, a float32 cache), at `{TORCH_STREAM_REV}` (PyTorch calls) and at `{BASELINE_REV}` pushed in "
        f"turn, the same frames, each push after reading {COLD_BYTES >> 20} MiB, more than the L3 cache: the "
        "caches as the cell's other processes leave them between two frames)", "",
        markdown_table([{"model": k, **v} for k, v in timing.items() if k not in ("repeats", "three people")],
                       TIMING_COLUMNS), "",
        "The same pairing run again (median ms per frame; the host's speed drifts between runs):", "",
        markdown_table([{"run": i + 2, **r} for i, r in enumerate(timing.get("repeats", []))]), "",
        "Three people, `push_many` on three streams (one call per frame; ms per frame for all three):", "",
        markdown_table([{"model": k, **v} for k, v in timing.get("three people", {}).items()], TIMING_COLUMNS), "",
    ]
    if kfold:
        krows = []
        for name, s in kfold["settings"].items():
            krows.append({"setting": name, **{f"{k}": f"{v['mean']:.1f} ± {v['std']:.1f}"
                                              for k, v in s["summary"].items()}})
        lines += ["## Recipe choice: k-fold by subject", "",
                  f"`python -m hdt_service.perception.lifter.kfold --config {kfold['config']} --folds "
                  f"{' '.join(','.join(f) for f in kfold['folds'])} --steps {kfold['steps']} ...` "
                  "(short runs per fold, " + (f"fine-tuned from the shipped `{kfold['init_from']}` weights"
                                               if kfold.get("init_from") else "from scratch")
                  + ", validated on the fold's subjects through their rig cameras; mean ± std over folds, mm; "
                  "noisy = drop 0.2, jitter 3 px):",
                  "", markdown_table(krows), ""]
    lines += ["## Targets (issue 15)", "", markdown_table(tg), "",
              "Timings on a shared 2-core machine: other work ran beside this benchmark.", "",
              "Data: CMU (mocap.cs.cmu.edu, NSF EIA-0196217); HDM05 (CC BY-SA 3.0; M. Müller et al., "
              "Documentation Mocap Database HDM05, CG-2007-2, Universität Bonn, 2007).", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
