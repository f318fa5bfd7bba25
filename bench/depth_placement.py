"""Benchmark of the depth placement library (``hdt_service/perception/depth.py``): root error and time per call.

``python bench/depth_placement.py [--quick] [--json PATH]`` prints a table; the full run writes
``docs/benchmarks/depth_placement.md`` and ``docs/benchmarks/depth_placement.png``.

Scenes (``tests/depth_scene.py``, the renderer of the depth tests): a person of ellipsoids (a trunk
0.34 m wide and 0.22 m deep, limbs, head, deltoids; *not* the capsule body model the placement
dresses the lifted pose in) standing or working with forearms across the belly, turned by a uniformly
random angle, 2-4 m from a 480 x 360 camera (f = 430 px, mild radial and tangential distortion) at
1.2-2.2 m height, with a floor and a back wall. The exact depth goes through a stereo sensor's
faults: per-pixel noise of 1 % of the depth, a smooth 1 cm ripple, 20 % of the pixels lost, half of
the depth-edge pixels lost and the rest "flying". The 2D detections are the true projections plus
1.5 px of noise (confidence 0.9); the lifted pose is the true root-relative pose scaled by a random
0.95-1.05 (a lifter's size error) plus 2 cm of noise per coordinate. ``girth`` scales the rendered
trunk's width and depth (0.85 / 1.2: a slimmer and a heavier person than the model).

Methods on the same inputs: ``depth`` (:func:`root_from_depth` with its defaults: the pelvis and hips
sampled), ``depth, whole torso`` (all seven torso joints sampled, the default before; better with these
nearly exact poses, worse with a real lifter's: ``bench/placement_validation.py``), ``depth, no body
model`` (the ablation: every joint a fixed 8 cm behind the surface its pixel sees) and ``reprojection``
(:func:`~hdt_service.perception.placement.place_by_reprojection`, the placement without depth: its
depth error is the pose's size error times the distance).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import DOCS, machine_info, markdown_table, parse_args, write_outputs
from hdt_service.perception.depth import TORSO, root_from_depth
from hdt_service.perception.placement import place_by_reprojection
from tests.depth_scene import STANDING, body_to_world, looking_camera, render_depth, sensor, working_pose

METHODS = ("depth", "depth, whole torso", "depth, no body model", "reprojection")


def scene(rng: np.random.Generator, dist: float, girth: float) -> dict[str, Any]:
    pose = STANDING if rng.random() < 0.5 else working_pose()
    yaw = rng.uniform(0, 2 * np.pi)
    world = body_to_world(pose, yaw, (rng.uniform(-0.4, 0.4), 0.0))
    cam = looking_camera(np.array([rng.uniform(-0.5, 0.5), -dist, rng.uniform(1.2, 2.2)]), np.array([0.0, 0.0, 1.1]))
    depth = sensor(render_depth(cam, world, yaw, girth=girth), rng)
    X = cam.world_to_camera(world)
    px = cam.project(X) + rng.normal(0.0, 1.5, (17, 2))
    rel = (X - X[0]) * rng.uniform(0.95, 1.05) + rng.normal(0.0, 0.02, (17, 3))  # a lifter's size and joint errors
    rel[0] = 0.0
    return {"cam": cam, "X": X, "depth": depth, "kp": np.concatenate([px, np.full((17, 1), 0.9)], 1), "rel": rel}


def run(n_per_cell: int, seed: int = 0) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    rows = []
    cells = [(d, g) for g in (1.0, 0.85, 1.2) for d in (2.0, 2.5, 3.0, 3.5, 4.0)]
    for dist, girth in tqdm(cells, desc="scenes", disable=not sys.stderr.isatty()):
        for _ in range(n_per_cell):
            sc = scene(rng, dist + rng.uniform(-0.25, 0.25), girth)
            true_root = sc["X"][0]
            for method in METHODS:
                t = time.process_time()
                if method == "reprojection":
                    world = place_by_reprojection(sc["rel"][None], sc["kp"][None, :, :2], sc["cam"])[0]
                    root = sc["cam"].world_to_camera(world[0])
                else:
                    kw = {"joints": TORSO} if method == "depth, whole torso" else {}
                    root = root_from_depth(sc["kp"], sc["depth"], sc["cam"], sc["rel"],
                                           body_model=method != "depth, no body model", **kw)  # fmt: skip
                ms = (time.process_time() - t) * 1e3
                err = float(np.linalg.norm(root - true_root)) if root is not None else float("nan")
                rows.append({"dist": dist, "girth": girth, "method": method, "err_cm": err * 100, "ms": ms})
    return rows


def summarise(rows: list[dict[str, Any]], key: str) -> list[dict[str, Any]]:
    out = []
    for value in sorted({r[key] for r in rows}):
        for method in METHODS:
            e = np.array([r["err_cm"] for r in rows if r[key] == value and r["method"] == method])
            ok = e[np.isfinite(e)]
            out.append({key: value, "method": method, "scenes": len(e), "none": int((~np.isfinite(e)).sum()),
                        "median cm": float(np.median(ok)), "p95 cm": float(np.percentile(ok, 95)),
                        "max cm": float(ok.max()), "<= 5 cm": f"{100 * np.mean(ok <= 5):.0f} %"})  # fmt: skip
    return out


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for method in METHODS:
        e = np.sort([r["err_cm"] for r in rows if r["method"] == method and np.isfinite(r["err_cm"])])
        ax.plot(e, np.arange(1, len(e) + 1) / len(e), label=method)
    ax.axvline(5, color="g", ls="--", lw=0.8, label="target 5 cm (depth)")
    ax.set_xlabel("root error, cm (2-4 m, all body sizes)")
    ax.set_ylabel("fraction of scenes")
    ax.set_xlim(0, 20)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    args = parse_args(__doc__.split("\n\n")[0])
    n = 2 if args.quick else 12
    rows = run(n)
    by_dist = summarise([r for r in rows if r["girth"] == 1.0], "dist")
    by_girth = summarise(rows, "girth")
    ms = np.array([r["ms"] for r in rows if r["method"] == "depth"])
    timing = (f"root_from_depth: p50 {np.median(ms):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms of CPU time "
              f"(``time.process_time``) per call ({len(ms)} calls)")  # fmt: skip
    print(markdown_table(by_dist))
    print(markdown_table(by_girth))
    print(timing)
    body = (
        __doc__.split("\n\n", 2)[2].strip() + "\n\n"
        "## Root error by distance (body of the default size)\n\n" + markdown_table(by_dist) + "\n"
        "## Root error by body size (all distances)\n\n" + markdown_table(by_girth) + "\n"
        f"## Time\n\n{timing}, one thread, on this shared machine (other people's jobs ran beside it).\n\n"
        "![root error CDF](depth_placement.png)\n"
    )
    if not args.quick:
        DOCS.mkdir(parents=True, exist_ok=True)
        plot(rows, DOCS / "depth_placement.png")
    write_outputs("depth_placement", args, {"rows": rows}, body, machine_info(("numpy", "opencv-python-headless")))


if __name__ == "__main__":
    main()
