"""Benchmark of object 6D pose from depth (OVE6D-style): accuracy and time per object on generated scenes.

``python bench/objects.py [--quick] [--json PATH]`` prints tables; the full run writes
``docs/benchmarks/objects.md`` and ``docs/benchmarks/objects.png``.

Scenes: each object of :func:`hdt_service.perception.objects.meshes.unseen_parts` (hand-built parts
the encoder never saw: mug, bracket, T-pipe, wedge, plate; can and cube are symmetric and scored with
ADD-S) and one mesh from the encoder's training set, at a uniformly random orientation, 0.45-0.9 m in
front of a 640x480 camera (f = 600 px) somewhere in its view, with a wall 0.25 m behind. Depth is
rendered by trimesh ray casting (not the estimator's rasteriser), then RealSense-class noise
(:class:`~hdt_service.perception.objects.render.SensorNoise`: sigma 1.2 mm + 1.9 mm/m^2 (z - 0.4)^2,
edge dropout, 1 mm quantisation). Occlusion 30 %: a plate 5 cm in front of the object covers the
part of it beyond a random straight line, 30 % of its pixels; the estimator gets the visible mask
(as from an instance segmenter); one extra row gives it no mask (plane removal and clustering).

Estimator: viewpoint retrieval (learned or classical descriptor), in-plane rotation, verification by
rendering, ICP; when the best verified agreement is below 0.9 (typically an occluded object, whose
visible silhouette no longer matches its viewpoint's template) point-pair-feature hypotheses
(:mod:`hdt_service.perception.objects.ppf`) are verified and refined as well (column ``ppf``; the
``ppf False`` row is the estimator without them). The estimator was developed on scenes from other
seeds (the benchmark's seed + 7777), not on these.

Scored: ADD(-S) < 0.1 diameter recall, median rotation / translation error, milliseconds per object
(the estimator's own timing), for the learned and the classical descriptor, with and without ICP.
Tracking: from the true pose moved by 3 degrees and 5 mm (what 10 Hz of a hand-carried part gives),
one tracking update (projective ICP + verification). The process runs on one core, one thread.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import contextlib

from bench.common import DOCS, machine_info, markdown_table, parse_args, write_outputs

CAMERA = dict(fx=600.0, fy=600.0, cx=319.5, cy=239.5, width=640, height=480)


def _one_core() -> None:
    """One core, one thread: numpy's BLAS pool too (it was started, two threads, when numpy loaded)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})
    import torch

    torch.set_num_threads(1)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def objects(quick: bool) -> list[tuple[str, Any, bool, bool]]:
    """(name, trimesh, symmetric, unseen) of the benchmark's objects."""
    from hdt_service.perception.objects.meshes import random_part, unseen_parts

    out = [(n, m, s, True) for n, (m, s) in unseen_parts().items()]
    out += [(f"train{seed}", random_part(seed), False, False) for seed in (3,)]
    if quick:
        out = [o for o in out if o[0] in ("mug", "can", "train3")]
    return out


def make_scene(model, mesh, rng: np.random.Generator, occlusion: float):
    """A noisy depth frame of ``model`` at a random pose; returns depth, visible mask, R, t, wall depth."""
    from hdt_service.perception.objects.meshes import random_rotation
    from hdt_service.perception.objects.render import Intrinsics, SensorNoise, render_depth

    K = Intrinsics(**CAMERA)
    R = random_rotation(rng)
    z = rng.uniform(0.45, 0.9)
    # anywhere in the central 70 % of the image
    u, v = rng.uniform(0.15, 0.85) * K.width, rng.uniform(0.15, 0.85) * K.height
    centre = np.array([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z])
    t = centre - R @ model.centre
    obj = render_depth(model.vertices, model.faces, R, t, K, backend="rays", mesh=mesh)
    wall = np.full(obj.shape, z + 0.25, dtype=np.float32)
    mask = obj > 0
    depth = np.where(mask, obj, wall)
    if occlusion > 0:
        vv, uu = np.nonzero(mask)
        a = rng.uniform(0, 2 * np.pi)
        proj = uu * np.cos(a) + vv * np.sin(a)
        cut = np.quantile(proj, 1.0 - occlusion)
        H, W = obj.shape
        gv, gu = np.mgrid[0:H, 0:W]
        plate = (gu * np.cos(a) + gv * np.sin(a)) > cut
        # the plate spans the object's neighbourhood only (a finite occluder)
        box = np.zeros_like(mask)
        pad = 20
        box[max(vv.min() - pad, 0):vv.max() + pad, max(uu.min() - pad, 0):uu.max() + pad] = True
        plate &= box
        depth = np.where(plate, obj[mask].min() - 0.05, depth)
        mask = mask & ~plate
    depth = SensorNoise().apply(depth.astype(np.float32), rng)
    return depth, mask, R, t


def run(quick: bool) -> dict[str, Any]:
    from tqdm import tqdm

    from hdt_service.metrics.objects import add_or_s, rotation_error, translation_error
    from hdt_service.perception.objects.codebook import get_codebook
    from hdt_service.perception.objects.encoder import (
        DEFAULT_WEIGHTS,
        ClassicalEncoder,
        LearnedEncoder,
        load_encoder,
    )
    from hdt_service.perception.objects.estimate import Estimator, EstimatorConfig
    from hdt_service.perception.objects.geometry import exp_so3
    from hdt_service.perception.objects.model import ObjectModel
    from hdt_service.perception.objects.render import Intrinsics

    K = Intrinsics(**CAMERA)
    n_scenes = 4 if quick else 40
    n_views = 600 if quick else 2000
    encoders = {"classical": ClassicalEncoder()}
    if DEFAULT_WEIGHTS.is_file():
        encoders["learned"] = LearnedEncoder()
    main_encoder = load_encoder("auto").name  # what hdt uses by default: the no-mask and tracking rows
    # (encoder, icp, ppf): both descriptors with and without ICP, and the default without point pairs
    configs = [(e, icp, True) for e in encoders for icp in (True, False)] + [(main_encoder, True, False)]
    records = []
    for name, mesh, sym, unseen in tqdm(objects(quick), desc="objects", unit="object"):
        model = ObjectModel.from_trimesh(mesh, name)
        ests = {}
        for e, icp, ppf in configs:
            cb = get_codebook(model, encoders[e], n_views)
            ests[(e, icp, ppf)] = Estimator(model, cb, encoders[e], EstimatorConfig(icp=icp, ppf=ppf), symmetric=sym)
        rng = np.random.default_rng(sum(map(ord, name)))
        if not records:  # numba's compiled kernels load on the first call: not timed
            depth, mask, _, _ = make_scene(model, mesh, np.random.default_rng(1), 0.0)
            for est in ests.values():
                est.estimate(depth, K, mask)
        for occ in (0.0, 0.3):
            for _ in range(n_scenes):
                depth, mask, R, t = make_scene(model, mesh, rng, occ)
                base = {"object": name, "unseen": unseen, "symmetric": sym, "occlusion": occ,
                        "diameter": model.diameter}
                for (e, icp, ppf), est in ests.items():
                    c0 = time.thread_time()
                    r = est.estimate(depth, K, mask)
                    cpu = 1e3 * (time.thread_time() - c0)
                    records.append({**base, "mode": "full", "encoder": e, "icp": icp, "ppf": ppf, "ms": r.ms,
                                    "cpu_ms": cpu,
                                    "err": add_or_s(r.R, r.t, R, t, model.samples, sym),
                                    "rot_deg": np.degrees(rotation_error(r.R, R)),
                                    "trans_mm": 1e3 * translation_error(r.t, t), "score": r.score})
                main = ests[(main_encoder, True, True)]
                if occ == 0.0:
                    try:
                        c0 = time.thread_time()
                        r = main.estimate(depth, K, None)
                        rec = {"err": add_or_s(r.R, r.t, R, t, model.samples, sym), "ms": r.ms,
                               "cpu_ms": 1e3 * (time.thread_time() - c0),
                               "rot_deg": np.degrees(rotation_error(r.R, R)),
                               "trans_mm": 1e3 * translation_error(r.t, t), "score": r.score}
                    except ValueError:
                        rec = {"err": np.inf, "ms": np.nan, "cpu_ms": np.nan, "rot_deg": np.nan, "trans_mm": np.nan,
                               "score": 0.0}
                    records.append({**base, "mode": "nomask", "encoder": main.encoder.name, "icp": True, "ppf": True,
                                    **rec})
                axis = rng.standard_normal(3)
                R0 = exp_so3(np.radians(3.0) * axis / np.linalg.norm(axis)) @ R
                d = rng.standard_normal(3)
                t0 = t + 0.005 * d / np.linalg.norm(d)
                c0 = time.thread_time()
                r = main.track(depth, K, R0, t0)
                cpu = 1e3 * (time.thread_time() - c0)
                records.append({**base, "mode": "track", "encoder": "-", "icp": True, "ppf": "-", "ms": r.ms,
                                "cpu_ms": cpu,
                                "err": add_or_s(r.R, r.t, R, t, model.samples, sym),
                                "rot_deg": np.degrees(rotation_error(r.R, R)),
                                "trans_mm": 1e3 * translation_error(r.t, t), "score": r.score})
    return {"records": records, "n_scenes": n_scenes, "n_views": n_views}


def summarise(records: list[dict], keys: tuple[str, ...]) -> list[dict]:
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    rows = []
    for key, rs in groups.items():
        err = np.array([r["err"] for r in rs])
        diam = np.array([r["diameter"] for r in rs])
        ms = np.array([r["ms"] for r in rs], dtype=float)
        cpu = np.array([r["cpu_ms"] for r in rs], dtype=float)
        rows.append({**dict(zip(keys, key, strict=True)), "n": len(rs),
                     "recall_0.1d": float(np.mean(err < 0.1 * diam)),
                     "median_rot_deg": float(np.nanmedian([r["rot_deg"] for r in rs])),
                     "median_trans_mm": float(np.nanmedian([r["trans_mm"] for r in rs])),
                     "median_ms": float(np.nanmedian(ms)), "p90_ms": float(np.nanpercentile(ms, 90)),
                     "median_cpu_ms": float(np.nanmedian(cpu)), "p90_cpu_ms": float(np.nanpercentile(cpu, 90))})
    return rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    full = [r for r in rows if r["mode"] == "full" and r["unseen"]]
    labels = [f"{r['encoder']}{'+icp' if r['icp'] else ''}{'' if r['ppf'] else '-ppf'}\n"
              f"occ {int(100 * r['occlusion'])}%" for r in full]
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    ax[0].bar(range(len(full)), [100 * r["recall_0.1d"] for r in full], color="tab:blue")
    ax[0].axhline(95, color="tab:green", ls="--", label="target 95 % (unoccluded)")
    ax[0].axhline(80, color="tab:orange", ls="--", label="target 80 % (30 % occluded)")
    ax[0].set_xticks(range(len(full)), labels, fontsize=7)
    ax[0].set_ylabel("ADD(-S) < 0.1 d recall, %")
    ax[0].set_title("unseen objects")
    ax[0].legend(fontsize=7, loc="lower left")
    ax[1].bar(range(len(full)), [r["median_ms"] for r in full], color="tab:gray")
    ax[1].axhline(50, color="tab:red", ls="--", label="target 50 ms")
    ax[1].set_xticks(range(len(full)), labels, fontsize=7)
    ax[1].set_ylabel("median ms per object (one core)")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    args = parse_args(__doc__.splitlines()[0])
    _one_core()
    t0 = time.time()
    res = run(args.quick)
    recs = res["records"]
    table = summarise(recs, ("mode", "unseen", "occlusion", "encoder", "icp", "ppf"))
    table.sort(key=lambda r: (r["mode"] != "full", not r["unseen"], r["occlusion"], r["encoder"], not r["icp"],
                              r["ppf"] is not True))
    cols = ["mode", "unseen", "occlusion", "encoder", "icp", "ppf", "n", "recall_0.1d", "median_rot_deg",
            "median_trans_mm", "median_ms", "p90_ms", "median_cpu_ms", "p90_cpu_ms"]
    print(markdown_table(table, cols))
    from hdt_service.perception.objects.encoder import load_encoder

    main_enc = load_encoder("auto").name
    per_obj = summarise([r for r in recs if r["mode"] == "full" and r["encoder"] == main_enc and r["icp"]
                         and r["ppf"] is True],
                        ("object", "occlusion"))
    per_obj.sort(key=lambda r: (r["occlusion"], r["object"]))
    print(markdown_table(per_obj))
    def row(mode: str, occ: float, enc: str = main_enc, icp: bool = True) -> dict:
        return next(r for r in table if r["mode"] == mode and r["unseen"] and r["occlusion"] == occ
                    and r["encoder"] == (enc if mode != "track" else "-") and r["icp"] == icp
                    and r["ppf"] == (True if mode != "track" else "-"))

    full0, full3, trk = row("full", 0.0), row("full", 0.3), row("track", 0.0)
    targets = [
        ("ADD(-S) 0.1 d recall, unseen, unoccluded, noisy", ">= 95 %", f"{100 * full0['recall_0.1d']:.1f} %",
         full0["recall_0.1d"] >= 0.95),
        ("ADD(-S) 0.1 d recall, unseen, 30 % occluded", ">= 80 %", f"{100 * full3['recall_0.1d']:.1f} %",
         full3["recall_0.1d"] >= 0.80),
        ("full estimation per object, CPU median (p90); wall median", "<= 50 ms",
         f"{full0['median_cpu_ms']:.1f} ms ({full0['p90_cpu_ms']:.1f}); wall {full0['median_ms']:.1f} ms",
         full0["median_cpu_ms"] <= 50),
        ("full estimation per object, 30 % occluded, CPU median (p90); wall median", "<= 50 ms",
         f"{full3['median_cpu_ms']:.1f} ms ({full3['p90_cpu_ms']:.1f}); wall {full3['median_ms']:.1f} ms",
         full3["median_cpu_ms"] <= 50),
        ("tracking update per object, CPU median (p90); wall median", "<= 10 ms",
         f"{trk['median_cpu_ms']:.2f} ms ({trk['p90_cpu_ms']:.1f}); wall {trk['median_ms']:.2f} ms",
         trk["median_cpu_ms"] <= 10),
    ]
    target_md = (f"## Targets (the default: {main_enc} descriptor, point pairs, ICP, visible mask given)\n\n"
                 "| target | wanted | measured | met |\n|---|---|---|---|\n"
                 + "".join(f"| {a} | {b} | {c} | {'yes' if ok else '**no**'} |\n" for a, b, c, ok in targets))
    print(target_md)
    machine = machine_info(("numpy", "numba", "scipy", "trimesh", "opencv-python-headless", "torch"))
    load = os.getloadavg()
    elapsed = time.time() - t0
    body = (__doc__.split("\n", 2)[2].split("Scored:")[0] + "\n"
            f"{res['n_scenes']} scenes per object and occlusion level; codebooks of {res['n_views']} views; "
            f"run took {elapsed:.0f} s; load average at the end {load[0]:.1f} / {load[1]:.1f} (1 / 5 min; 2 "
            "would be both cores busy). Wall times (``ms``: the estimator's own perf_counter timing) include "
            "any waiting for the CPU; ``cpu_ms`` is the calling thread's CPU time (``time.thread_time``) over "
            "the same call, with numpy's BLAS and torch on one thread: what one quiet core would take (cache "
            "sharing aside). The time targets are judged on its median; p90 in brackets. (Runs before "
            "2026-12-24 took the process's CPU time with numpy's BLAS pool left at two threads: that also "
            "counted the second BLAS thread's spinning, about twice the work actually done.)\n\n"
            + target_md + "\n"
            "## Summary (mode full = retrieval + in-plane + verification (+ point-pair hypotheses when the best "
            "verified agreement is below 0.9) (+ ICP); nomask = no mask given; track = one tracking update)\n\n"
            + markdown_table(table, cols)
            + f"\n## Per object ({main_enc} descriptor, the default of `auto`, point pairs, ICP)\n\n"
            + markdown_table(per_obj) +
            "\n![recall and time](objects.png)\n")
    results = {"summary": table, "per_object": per_obj, "records": recs, "elapsed_s": elapsed, "load": load}
    path = write_outputs("objects", args, results, body, machine)
    if path is not None:
        plot(table, DOCS / "objects.png")
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
