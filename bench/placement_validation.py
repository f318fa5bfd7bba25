"""Validation of world placement: root error of each method on clips and cameras the benchmark never plays.

``python bench/placement_validation.py [--quick] [--json PATH]`` prints tables; the full run writes
``docs/benchmarks/placement_validation.md``. The defaults of ``--placement`` and of the depth placement
are chosen here, not on ``bench/perception.py``'s clips.

Data: the lifter's own *validation* subjects, which it was not trained on and which
``bench/perception.py`` does not play: T05 (CMU 135, karate kata) from ``../shared/data/mocap_h36m_more``,
T08 (HDM05 ``dg``: depositing on the floor, reaching high, kicking, sneaking, squatting, throwing,
hopping, jogging in a circle) from its ``hdm05`` folder, and the two jump clips of T03 (both feet off the
floor for a good part of each). Each clip keeps its own motion, its mean pelvis put on a spot up to
0.5 m left or right of the axis of a camera (the bench camera of ``bench/perception.py``: 1000 x 1000
px, f = 1145 px, no distortion) 2, 3 or 4 m away and 1.3 or 2.2 m high, looking at the spot 1 m above
the floor. The 2D is the realistic detector model (:func:`hdt_service.data.detections.detect`,
seeded), lifted the way the service lifts one track (joint filling, masking, the causal stream of the
shipped ``ac-hpe``). ``occluded``: the same frames with both ankles' confidence set to 0.1 in bursts
covering about 40 % of the frames (feet behind a bench), which the floor contact must not use.

Without depth (:mod:`hdt_service.perception.placement`): ``reprojection`` (translation only, the
lifter's size), ``ground`` (the pelvis ray and the lowest ankle on the floor) and ``floor-scale``
(:class:`~hdt_service.perception.placement.FloorScale`: reprojection of the pose scaled per track by the
feet's floor contact, mixed with the lifter's own size) with its variants. Errors are those of the
root (pelvis), over the frames 1.75-4.25 m from the camera, each track from its first frame (the
floor-scale factor starts empty).

With depth (:func:`hdt_service.perception.depth.root_from_depth`): every 25th frame of the same views
rendered as ``bench/perception.py`` renders depth (spheres along the bones, a wall at 7 m, noise and
holes), the lifted pose and the noisy 2D as above; the sampled joints and the way x, y are found vary.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import cover_in_bursts, machine_info, markdown_table, parse_args, write_outputs
from bench.perception import look_at

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
FPS = 50.0
T08_ACTIONS = ("DepositFloor dg_depositFloorR_013", "GrabHigh dg_grabHighR_012", "Kick dg_kickLFront1Reps_013",
               "Sneak dg_sneak2StepsLStart_007", "Squat dg_squat1Reps_025", "Throw dg_throwBasketball_007",
               "Hop dg_hopBothLegs1hops_022", "JogCircle dg_jogLeftCircle4StepsRstart_008")  # fmt: skip
DISTANCES = (2.0, 3.0, 4.0)
HEIGHTS = (1.3, 2.2)


def validation_clips() -> list[tuple[str, np.ndarray]]:
    """(name, ``(T, 17, 3)`` world metres) of the validation clips (see the module docstring)."""
    from hdt_service.data.h36m import load_3d

    out = []
    more = load_3d(SHARED / "mocap_h36m_more" / "data_3d_h36m.npz", subjects=["T05"])
    out += [(f"T05 {a}", v) for a, v in sorted(more["T05"].items())]
    hdm = load_3d(SHARED / "mocap_h36m_more" / "hdm05" / "data_3d_h36m.npz", subjects=["T08"])
    out += [(f"T08 {a.split(' ')[0]}", hdm["T08"][a]) for a in T08_ACTIONS]
    jumps = load_3d(SHARED / "mocap_h36m" / "data_3d_h36m.npz", subjects=["T03"])
    out += [(f"T03 {a}", v) for a, v in sorted(jumps["T03"].items())]
    return [(n, np.asarray(v, dtype=np.float64)) for n, v in out]


def scenarios(quick: bool, clean: bool = False) -> list[dict[str, Any]]:
    """Every (clip, camera) view: the world motion, the camera, the detections and the lifted poses.

    ``clean``: the exact projections with confidence 1 instead of the detector model (what a file of
    ground-truth 2D gives); the views, cameras and random draws are the same.
    """
    import torch

    from bench.perception import lift_like_the_service
    from hdt_service.data.detections import detect
    from hdt_service.perception.lifter.registry import load_lifter

    torch.set_num_threads(1)
    lifter = load_lifter("ac-hpe")
    clips = validation_clips()
    if quick:
        clips = [clips[0], clips[-1]]
    rng = np.random.default_rng(0)
    out = []
    for k, (name, clip) in enumerate(clips):
        for dist in DISTANCES if not quick else (3.0,):
            for height in HEIGHTS if not quick else (1.3,):
                lateral = rng.uniform(-0.5, 0.5)
                world = clip.copy()
                world[..., :2] += np.array([0.0, lateral]) - world[:, 0, :2].mean(0)
                if quick:
                    world = world[:150]
                cam = look_at(f"v{k}", np.array([dist, 0.0, height]), np.array([0.0, lateral, 1.0]))
                exact = cam.project_world(world)
                px = detect(exact, rng).astype(np.float64)
                if clean:  # the detector's draws are still made, so the next views stay the same
                    px = np.concatenate([exact, np.ones((*exact.shape[:2], 1))], axis=-1).astype(np.float64)
                t0 = time.process_time()
                pose = lift_like_the_service(lifter, cam, px, 0.1)
                out.append({"clip": name, "distance": dist, "height": height, "cam": cam, "world": world,
                            "px": px, "pose": pose, "lift_ms": 1e3 * (time.process_time() - t0) / len(px)})
                print(f"lifted {name} at {dist} m, {height} m high: {len(px)} frames", flush=True)
    return out


def occlude(px: np.ndarray, rng: np.random.Generator, fraction: float = 0.4, mean_len: int = 40) -> np.ndarray:
    """``px`` with both ankles' confidence 0.1 in bursts covering about ``fraction`` of the frames."""
    out = px.copy()
    hidden = cover_in_bursts(rng, len(px), fraction, mean_len)
    out[hidden, 3, 2] = np.minimum(out[hidden, 3, 2], 0.1)
    out[hidden, 6, 2] = np.minimum(out[hidden, 6, 2], 0.1)
    return out


def place(method: str, sc: dict[str, Any], px: np.ndarray, **kw: Any) -> np.ndarray:
    """``(T, 3)`` world root of every frame of one view by ``method`` (NaN where the method refuses a frame)."""
    from hdt_service.perception.placement import FloorScale, PlacementError, place_by_reprojection, place_on_ground

    cam, pose = sc["cam"], sc["pose"]
    roots = np.full((len(pose), 3), np.nan)
    conf = px[..., 2]
    tracker = FloorScale(cam, **kw) if method == "floor-scale" else None
    for t in range(len(pose)):
        try:
            if method == "reprojection":
                w = place_by_reprojection(pose[t][None], px[t][None, :, :2], cam, confidence=conf[t][None])[0]
            elif method == "ground":
                if conf[t, 0] <= 0:
                    continue
                w = place_on_ground(pose[t][None], px[t][None, 0, :2], cam, ankle_height_m=0.07)[0]
            else:
                w = tracker.place(pose[t], px[t, :, :2], conf[t])
        except PlacementError:
            continue
        roots[t] = w[0]
    return roots


def evaluate(views: list[dict[str, Any]], methods: dict[str, dict[str, Any]], occluded: bool) -> list[dict[str, Any]]:
    """Rows of root error per (method, distance) over the views, 2-4 m frames only."""
    rng = np.random.default_rng(1)
    errs: dict[tuple[str, float], list[np.ndarray]] = {}
    for sc in views:
        px = occlude(sc["px"], rng) if occluded else sc["px"]
        truth = sc["world"][:, 0]
        d = np.linalg.norm(sc["cam"].world_to_camera(truth), axis=-1)
        ok = (d >= 1.75) & (d <= 4.25)
        for label, (method, kw) in methods.items():
            est = place(method, sc, px, **kw)
            e = np.linalg.norm(est - truth, axis=-1)[ok]
            errs.setdefault((label, sc["distance"]), []).append(e)
            errs.setdefault((label, "all"), []).append(e)
    rows = []
    for (label, dist), chunks in errs.items():
        e = np.concatenate(chunks)
        good = e[np.isfinite(e)]
        rows.append({"placement": label, "occluded feet": "yes" if occluded else "no", "camera distance m": dist,
                     "frames": len(e), "placed": f"{100 * len(good) / max(len(e), 1):.0f} %",
                     "root mean cm": 100 * float(good.mean()), "root median cm": 100 * float(np.median(good)),
                     "root p95 cm": 100 * float(np.percentile(good, 95))})  # fmt: skip
    return rows


METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "reprojection": ("reprojection", {}),
    "ground": ("ground", {}),
    "floor-scale (default: contact over-foot, lifter weight 0.35, window 5, ankle 0.07 m)": ("floor-scale", {}),
    "floor-scale, over-foot, lifter weight 0": ("floor-scale", {"lifter_weight": 0.0}),
    "floor-scale, over-foot, lifter weight 0.5": ("floor-scale", {"lifter_weight": 0.5}),
    "floor-scale, contact ankle, lifter weight 0 (the default until 2026-12-24 evening)":
        ("floor-scale", {"contact": "ankle", "lifter_weight": 0.0}),
    "floor-scale, contact ankle, lifter weight 0.25": ("floor-scale", {"contact": "ankle", "lifter_weight": 0.25}),
    "floor-scale, over-foot, lifter weight 0.35, window 15": ("floor-scale", {"window": 15}),
}


def depth_rows(views: list[dict[str, Any]], step: int, default_only: bool = False) -> list[dict[str, Any]]:
    """Root error with depth, per variant of :func:`root_from_depth`, on every ``step``-th frame of the views."""
    from bench.perception import render_depth
    from hdt_service.perception.depth import TORSO, root_from_depth

    variants = {"pelvis + hips (default)": {}, "pelvis + hips, x y from the pelvis ray": {"xy_from_pelvis": True},
                "pelvis, hips, spine": {"joints": TORSO[:4]},
                "whole torso (the previous default)": {"joints": TORSO},
                "whole torso, x y from the pelvis ray": {"joints": TORSO, "xy_from_pelvis": True}}  # fmt: skip
    if default_only:
        variants = {"pelvis + hips (default)": {}}
    rng = np.random.default_rng(5)
    errs: dict[str, list[float]] = {k: [] for k in variants}
    for v in views:
        cam = v["cam"]
        for k in range(0, len(v["px"]), step):
            true = cam.world_to_camera(v["world"][k, 0])
            if not 1.75 <= np.linalg.norm(true) <= 4.25:
                continue
            depth = render_depth(cam, v["world"][k][None], rng).astype(np.float32) / 1000.0
            for name, kw in variants.items():
                root = root_from_depth(v["px"][k], depth, cam, v["pose"][k], **kw)
                errs[name].append(float(np.linalg.norm(root - true)) if root is not None else np.nan)
    rows = []
    for name, e in errs.items():
        e = np.asarray(e)
        ok = e[np.isfinite(e)]
        rows.append({"depth placement": name, "frames": len(e), "placed": f"{100 * len(ok) / max(len(e), 1):.0f} %",
                     "root mean cm": 100 * float(ok.mean()), "root median cm": 100 * float(np.median(ok)),
                     "root p95 cm": 100 * float(np.percentile(ok, 95))})  # fmt: skip
    return rows


DEMO_CLIP_TEXT = ("Floor-scale on the bundled demo clip (`pose_data/demo`: worker W04 at the cell's bench, its "
                  "camera, the cell's floor), exact 2D: the default against the default before it, where `hdt demo` "
                  "stands the worker. Offsets are world x (away from the robot base), y, z, cm.")


def demo_clip_rows() -> list[dict[str, Any]]:
    """Rows of :data:`DEMO_CLIP_TEXT`: root error, mean offset and pelvis speed of each placement."""
    import torch

    from bench.perception import lift_like_the_service
    from hdt_service.data.h36m import load_3d
    from hdt_service.perception.lifter.registry import load_lifter
    from hdt_service.perception.placement import FloorScale
    from hdt_service.services.up import DEMO_CLIP
    from hdt_service.sim.human import FLOOR_Z
    from hdt_service.skeleton.camera import load_cameras

    torch.set_num_threads(1)
    cam = next(iter(load_cameras(DEMO_CLIP / "cameras.json").values()))[0]
    world = np.asarray(load_3d(DEMO_CLIP / "data_3d_h36m.npz", subjects=["W04"])["W04"]["PickPlace 00"], dtype=float)
    px = np.concatenate([cam.project_world(world), np.ones((len(world), 17, 1))], axis=-1)
    pose = lift_like_the_service(load_lifter("ac-hpe"), cam, px, 0.1)
    rows = []
    for label, kw in (("floor-scale (default)", {}), ("contact ankle, lifter weight 0 (the default before)",
                                                      {"contact": "ankle", "lifter_weight": 0.0})):
        floor = FloorScale(cam, floor_z=FLOOR_Z, **kw)
        est = np.stack([floor.place(p, k[:, :2], k[:, 2])[0] for p, k in zip(pose, px, strict=True)])
        err = est - world[:, 0]
        speed = np.linalg.norm(np.diff(est, axis=0), axis=-1) * FPS
        x, y, z = 100 * err.mean(0)
        mean = 100 * float(np.linalg.norm(err, axis=1).mean())
        rows.append({"placement": label, "frames": len(est), "root mean cm": mean, "mean offset x cm": x,
                     "y cm": y, "z cm": z, "pelvis speed p50 m/s": float(np.median(speed)),
                     "p95 m/s": float(np.percentile(speed, 95))})  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    args = parse_args(__doc__.splitlines()[0], argv)
    views = scenarios(args.quick)
    rows = evaluate(views, METHODS, occluded=False) + evaluate(views, METHODS, occluded=True)
    rows.sort(key=lambda r: (r["occluded feet"], str(r["camera distance m"]) != "all", str(r["camera distance m"])))
    print(markdown_table(rows))
    drows = depth_rows(views, 50 if args.quick else 25)
    print(markdown_table(drows))
    # the same views with ground-truth 2D (what an outside check with exact keypoint files sees): measured,
    # never used to choose
    clean = scenarios(args.quick, clean=True)
    shown = ("reprojection", next(k for k in METHODS if "(default" in k), next(k for k in METHODS if "until" in k))
    crows = evaluate(clean, {k: METHODS[k] for k in shown}, occluded=False)
    crows.sort(key=lambda r: (str(r["camera distance m"]) != "all", str(r["camera distance m"])))
    cdrows = depth_rows(clean, 50 if args.quick else 25, default_only=True)
    print(markdown_table(crows))
    print(markdown_table(cdrows))
    demo = demo_clip_rows()
    print(markdown_table(demo))
    frames = sum(len(v["px"]) for v in views)
    body = (__doc__.split("\n\n", 2)[2].strip() + f"\n\n{len(views)} views, {frames} frames.\n\n"
            "## Root error without depth\n\n" + markdown_table(rows) + "\n"
            "## Root error with depth\n\n" + markdown_table(drows) + "\n"
            "## The same views with exact 2D\n\n"
            "Ground-truth 2D, confidence 1 (what a keypoint file of exact projections gives); measured here, not "
            "used to choose anything.\n\n" + markdown_table(crows) + "\n" + markdown_table(cdrows) + "\n"
            "## The demo's clip\n\n" + DEMO_CLIP_TEXT + "\n\n"
            + markdown_table(demo))  # fmt: skip
    write_outputs("placement_validation", args, {"rows": rows, "depth": drows, "clean_rows": crows,
                                                 "clean_depth": cdrows, "demo_clip": demo}, body,
                  machine_info(("torch", "numpy")))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
