"""Benchmark of ``hdt serve perception`` on detector files: latency, CPU, world placement, accuracy under noise.

``python bench/perception.py [--quick] [--json PATH]`` prints tables; the full run writes
``docs/benchmarks/perception.md`` and ``docs/benchmarks/perception.png``.

Data: real motion capture the shipped lifters were not trained on and were not chosen on: the test
subjects of ``models/ac-hpe.md``, T03 (CMU, ``../shared/data/mocap_h36m``: two jumps) and T07 (HDM05 actor
bk, ``../shared/data/mocap_h36m_more/hdm05``: the first take of each action group). Until 2026-12-24 this
benchmark used T03 and T04, but T04 is a training subject of the lifters since the issue-15 recipe.

1. **Live** (one and three people at 30 Hz): the clips are played in place (each frame's pelvis
   moved to a fixed spot, the pose untouched) in front of a bench camera 3 m away (1000 x 1000 px,
   f = 1145 px, Human3.6M's intrinsics, no distortion), projected, written as an OpenPose BODY_25
   ``--write_json`` folder, and streamed by ``hdt serve perception --source openpose:DIR --fps 30``
   in its own process. This process is a plain Zenoh subscriber (listening peer, loopback) and takes
   its wall clock when each skeleton arrives: end-to-end latency = arrival - the frame's ``t_ns``
   (its nominal capture time, ``t0 + k / fps``), so pacing lateness, tracking, lifting, placement,
   encoding and Zenoh all count. CPU: user + system time of the perception process (psutil) between
   its first and last published skeleton, over that wall time (1.0 = one core).
2. **World placement**: the root (pelvis) of every published skeleton against the true pelvis of
   that frame, without depth (reprojection) and with ``--depth DIR``: depth images rendered from
   the true 3D (below), written as 16-bit PNG millimetres.
3. **Accuracy** (P1 MPJPE, root-relative, mm): the shipped lifter run as the service runs it
   (:class:`JointFiller`, the 2D pose prior or masking, causal :class:`StreamingLifter`) on the held-out
   2D of all four Human3.6M-rig cameras, clean and with the detector-noise model of the issue's target
   (20 % of the joints dropped at random, 3 px of Gaussian jitter), with and without filling, with the
   joints gone in 0.5 s bursts instead, with the head never seen (a detector that never finds the eyes),
   and with the realistic model of ``hdt_service.data.detections.detect``; each with the service's pose
   prior and masked. Mean over actions.

Depth images (how they are made): every bone is a chain of spheres 2 cm apart (radii: torso 12 cm
on the pelvis-thorax line plus 9 cm hip-to-shoulder on each side, thighs 8, shins 5, upper arms
4.5, forearms 3.5, neck 6, head 10 cm), splatted into a z-buffer with each sphere's front surface;
the background is a wall 7 m away; then RealSense-like noise: Gaussian with sigma = 0.0015 z^2 m
(1.4 cm at 3 m) and 1 % of the pixels dropped to 0. This body is not the depth placement's own
body model (``hdt_service/perception/depth.py``), on purpose.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import DOCS, cover_in_bursts, machine_info, markdown_table, parse_args, write_outputs
from hdt_service.skeleton.camera import Camera
from hdt_service.skeleton.layouts import H36M17

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
HELD_OUT = ((SHARED / "mocap_h36m", "T03"), (SHARED / "mocap_h36m_more" / "hdm05", "T07"))
"""(folder, subject): the lifters' test subjects (never trained or chosen on)."""
LIVE_ONE = "T07 DepositFloor"  # the clip of the one-person runs: bending to put something on the floor
LIVE_THREE = ("T07 DepositFloor", "T07 GrabHigh", "T07 Throw")  # the three people's clips
SWEEP_CLIP = "T07 Throw"  # the placement-against-distance clip (the longest standing take, 201 frames)
NS = 1_000_000_000
FPS_DATA = 50.0
FPS_LIVE = 30.0
DISTANCE_M = 3.0
ANKLE_HEIGHT_M = 0.07  # the service's default ``ankle_height_m`` (floor-scale and ground placement)
LATERAL_3 = (-0.8, 0.0, 0.8)  # where the three people stand, metres left/right of the optical axis

# bones as (from, to, radius m) in H36M-17 indices; hip-shoulder sides give the trunk its width
BONES = [(0, 8, 0.12), (1, 14, 0.09), (4, 11, 0.09), (1, 2, 0.08), (2, 3, 0.05), (4, 5, 0.08), (5, 6, 0.05),
         (14, 15, 0.045), (15, 16, 0.035), (11, 12, 0.045), (12, 13, 0.035), (8, 9, 0.06), (9, 10, 0.10)]


# -------------------------------------------------------------------- data --
def look_at(cam_id: str, eye: np.ndarray, target: np.ndarray, res: int = 1000, f: float = 1145.0) -> Camera:
    """A distortion-free camera at ``eye`` looking at ``target`` (world z up; image x right, y down)."""
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    return Camera(id=cam_id, res_w=res, res_h=res, focal_length=np.array([f, f]), center=np.array([res / 2, res / 2]),
                  R_world_to_cam=np.stack([right, down, fwd]), translation=np.asarray(eye, dtype=np.float64))


@cache
def _subject_3d(folder: Path, subject: str) -> dict[str, np.ndarray]:
    """One subject's takes of a Human3.6M-format folder (loaded once per run)."""
    from hdt_service.data.h36m import load_3d

    return load_3d(folder / "data_3d_h36m.npz", subjects=[subject])[subject]


def held_out_takes() -> list[tuple[Path, str, str]]:
    """``(folder, subject, action)`` of every held-out take: all of T03's, the first of each of T07's action groups."""
    out = []
    for folder, subject in HELD_OUT:
        actions = sorted(_subject_3d(folder, subject))
        firsts: dict[str, str] = {}
        for a in actions:
            firsts.setdefault(a.split(" ")[0], a)
        out += [(folder, subject, a) for a in (actions if subject == "T03" else firsts.values())]
    return out


def held_out_clips() -> dict[str, np.ndarray]:
    """The held-out takes ``(T, 17, 3)`` world metres by ``"SUBJECT GROUP"`` (T03's jumps: ``"T03 Jump 16_01"``...)."""
    out = {}
    for folder, subject, action in held_out_takes():
        clip = _subject_3d(folder, subject)[action]
        key = f"{subject} {action}" if subject == "T03" else f"{subject} {action.split(' ')[0]}"
        out[key] = clip
    return out


def in_place(clip: np.ndarray, spot: np.ndarray, frames: int) -> np.ndarray:
    """``(frames, 17, 3)``: the clip resampled 50 -> 30 Hz and looped, each pelvis moved onto ``spot`` (x, y)."""
    idx = np.round(np.arange(frames) * FPS_DATA / FPS_LIVE).astype(int) % len(clip)
    out = clip[idx].astype(np.float64).copy()
    out[..., :2] += spot - out[:, :1, :2]
    return out


def render_depth(cam: Camera, people: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``(H, W)`` uint16 millimetres of ``people (P, 17, 3)`` world metres (see the module docstring)."""
    H, W = cam.res_h, cam.res_w
    z = np.full((H, W), 7.0)
    f = float(cam.focal_length[0])
    for person in people:
        pc = cam.world_to_camera(person)
        for a, b, r in BONES:
            n = max(2, int(np.linalg.norm(pc[b] - pc[a]) / 0.02) + 1)
            for c in np.linspace(pc[a], pc[b], n):
                if c[2] <= r:
                    continue
                u, v = cam.project(c)
                R = f * r / c[2]
                u0, u1 = int(max(0, np.floor(u - R))), int(min(W - 1, np.ceil(u + R)))
                v0, v1 = int(max(0, np.floor(v - R))), int(min(H - 1, np.ceil(v + R)))
                if u0 > u1 or v0 > v1:
                    continue
                uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
                rho = np.hypot(uu - u, vv - v) * c[2] / f
                inside = rho < r
                surf = np.where(inside, c[2] - np.sqrt(np.maximum(r * r - rho * rho, 0.0)), np.inf)
                z[v0:v1 + 1, u0:u1 + 1] = np.minimum(z[v0:v1 + 1, u0:u1 + 1], surf)
    z = z + rng.normal(size=z.shape) * 0.0015 * z**2
    z[rng.random(z.shape) < 0.01] = 0.0
    return np.clip(np.round(z * 1000.0), 0, 65535).astype(np.uint16)


def render_all(cam: Camera, people: np.ndarray, depth_dir: Path) -> None:
    """Every frame's depth image of ``people (T, P, 17, 3)`` as ``depth_dir/<frame:012d>.png`` (seeded)."""
    import cv2

    rng = np.random.default_rng(0)
    for k in range(len(people)):
        cv2.imwrite(str(depth_dir / f"{k:012d}.png"), render_depth(cam, people[k], rng))


# -------------------------------------------------------------------- live --
def _zenoh_listener(port: int, inbox: list, lock: threading.Lock):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    session = zenoh.open(conf)

    def on_sample(smp) -> None:
        t_rx = time.time_ns()
        with lock:
            inbox.append((t_rx, bytes(smp.payload.to_bytes())))

    session.declare_subscriber("hdt/cell0/human/*/skeleton", on_sample)
    return session


def run_live(work: Path, cam: Camera, people_world: np.ndarray, depth_dir: Path | None, model: str,
             timeout_s: float, nice: int = 0, placement: str = "reprojection") -> dict[str, Any]:
    """Stream one OpenPose folder through ``hdt serve perception`` in its own process; measure at the subscriber."""
    import psutil

    from hdt_service.perception.sources import write_openpose_folder
    from hdt_service.skeleton.camera import save_cameras
    from hdt_service.twin.testing import child_env, free_tcp_port

    T, P = people_world.shape[:2]
    folder = work / f"openpose_{P}p"
    if not folder.exists():
        px = cam.project_world(people_world)  # (T, P, 17, 2)
        write_openpose_folder(folder, [np.concatenate([px[k], np.ones((P, 17, 1))], -1) for k in range(T)])
    cams = work / "cams.json"
    save_cameras(cams, {"bench": [cam]})
    port = free_tcp_port()
    inbox: list = []
    lock = threading.Lock()
    session = _zenoh_listener(port, inbox, lock)
    args = [sys.executable, "-m", "hdt_service.cli", "serve", "perception", "--source", f"openpose:{folder}",
            "--cameras-file", str(cams), "--fps", str(FPS_LIVE), "--model", model,
            "--placement", placement]  # fmt: skip
    if depth_dir is not None:
        args += ["--depth", str(depth_dir)]
    env = child_env(port, listen=False, extra={"OMP_NUM_THREADS": "1"})
    if nice:  # the service at another scheduling priority (a real-time service would get its own)
        args = ["nice", "-n", str(nice), *args]
    load_before = os.getloadavg()[0]
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    ps = psutil.Process(proc.pid)
    samples: list[tuple[float, float]] = []  # (wall ns, cpu seconds) while it runs

    def sample() -> None:
        while proc.poll() is None:
            try:
                ct = ps.cpu_times()
                samples.append((time.time_ns(), ct.user + ct.system))
            except psutil.Error:
                return
            time.sleep(0.1)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    try:
        _, err = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
    sampler.join(2)
    time.sleep(0.3)
    session.close()
    if proc.returncode != 0:
        raise RuntimeError(f"hdt serve perception failed ({proc.returncode}):\n{err[-3000:]}")
    msgs = [(t, json.loads(p)) for t, p in inbox]
    if not msgs:
        raise RuntimeError(f"no skeleton arrived:\n{err[-3000:]}")
    lat = np.array([(t - m["t_ns"]) / 1e6 for t, m in msgs])
    svc_lat = np.array([m["latency_s"] * 1e3 for _, m in msgs if m.get("latency_s") is not None])
    t_first, t_last = min(t for t, _ in msgs), max(t for t, _ in msgs)
    win = [(w, c) for w, c in samples if t_first <= w <= t_last + 0.15 * NS]
    cpu = (win[-1][1] - win[0][1]) / ((win[-1][0] - win[0][0]) / NS) if len(win) >= 2 else float("nan")
    # CPU per frame: the same window's CPU seconds over the frames published in it (load-independent-ish)
    in_win = sum(1 for t, _ in msgs if win and win[0][0] <= t <= win[-1][0]) / P
    cpu_ms = 1000 * (win[-1][1] - win[0][1]) / in_win if len(win) >= 2 and in_win else float("nan")
    # root error: each skeleton against the nearest true person of its frame
    errs, p1 = [], []
    for _, m in msgs:
        k = m["frame_index"]
        est = np.asarray(m["joints"])
        truth = people_world[k]
        d = np.linalg.norm(truth[:, 0] - est[0], axis=-1)
        j = int(np.argmin(d))
        errs.append(d[j])
        p1.append(np.linalg.norm((est - est[:1]) - (truth[j] - truth[j, :1]), axis=-1).mean())
    cam_dist = np.linalg.norm(cam.world_to_camera(people_world[:, :, 0]), axis=-1)
    return {
        "people": P, "frames": T, "depth": depth_dir is not None, "nice": nice, "placement": placement,
        "load_avg_1min": round((load_before + os.getloadavg()[0]) / 2, 1), "skeletons": len(msgs), "expected": T * P,
        "tracks": len({m["track"] for _, m in msgs}),
        "latency_ms": lat.tolist(),
        "e2e_p50_ms": float(np.percentile(lat, 50)), "e2e_p99_ms": float(np.percentile(lat, 99)),
        "e2e_max_ms": float(lat.max()),
        "svc_p50_ms": float(np.percentile(svc_lat, 50)), "svc_p99_ms": float(np.percentile(svc_lat, 99)),
        "cpu_cores": float(cpu), "cpu_ms_per_frame": float(cpu_ms),
        "root_err_m": errs,
        "root_mean_cm": 100 * float(np.mean(errs)), "root_median_cm": 100 * float(np.median(errs)),
        "root_p95_cm": 100 * float(np.percentile(errs, 95)),
        "p1_mm": 1000 * float(np.mean(p1)),
        "distance_m": [float(cam_dist.min()), float(cam_dist.max())],
    }


def depth_cost(depth_dir: Path, cam: Camera, people: np.ndarray, n: int = 30) -> list[dict[str, Any]]:
    """CPU ms per frame (``time.process_time``) of the depth path's parts, on the bench's own files."""
    from hdt_service.perception.depth import load_depth, root_from_depth

    files = sorted(depth_dir.glob("*.png"))[:n]
    t0 = time.process_time()
    depths = [load_depth(f) for f in files]
    png = (time.process_time() - t0) / len(files)
    npy = depth_dir.parent / "one_depth.npy"
    np.save(npy, depths[0])
    t0 = time.process_time()
    for _ in files:
        load_depth(npy)
    npy_ms = (time.process_time() - t0) / len(files)
    t0 = time.process_time()
    for k, d in enumerate(depths):
        pc = cam.world_to_camera(people[k, 0])
        root_from_depth(np.concatenate([cam.project(pc), np.ones((17, 1))], 1), d, cam, pc - pc[:1])
    root = (time.process_time() - t0) / len(files)
    # what the service reads: the rows of the frame's torso joints (DepthFrames.rows_for)
    from hdt_service.perception.depth import HIPS

    def rows(k: int) -> tuple[int, int]:
        v = cam.project_world(people[k, 0])[list(HIPS), 1]
        return int(v.min()) - 24, int(np.ceil(v.max())) + 24

    t0 = time.process_time()
    for k, f in enumerate(files):
        load_depth(f, rows=rows(k))
    png_rows = (time.process_time() - t0) / len(files)
    t0 = time.process_time()
    for k, _ in enumerate(files):
        load_depth(npy, rows=rows(k))
    npy_rows = (time.process_time() - t0) / len(files)
    r0, r1 = rows(0)
    return [{"part": f"load_depth, 16-bit PNG {cam.res_w}x{cam.res_h}, whole image", "CPU ms / frame": 1000 * png},
            {"part": f"load_depth, 16-bit PNG, pelvis and hip rows only ({r0}-{r1} in frame 0: the service's read)",
             "CPU ms / frame": 1000 * png_rows},
            {"part": f"load_depth, float32 .npy {cam.res_w}x{cam.res_h}, whole image",
             "CPU ms / frame": 1000 * npy_ms},
            {"part": "load_depth, float32 .npy, rows of the pelvis and hips only (memory-mapped)",
             "CPU ms / frame": 1000 * npy_rows},
            {"part": "root_from_depth (pelvis and hip samples, body model, 3 rounds)", "CPU ms / frame": 1000 * root}]


# ---------------------------------------------------------------- accuracy --
def lift_like_the_service(lifter, cam: Camera, px: np.ndarray, fill_limit_s: float,
                          pose_prior: str = "pose_prior") -> np.ndarray:
    """``(T, 17, 3)`` root-relative camera-frame poses of ``px (T, 17, 3)`` pixels + confidence, as the
    service lifts one track: hold-then-missing filling, the lifter's input (masked joints shown at the
    ``pose_prior``'s conditional mean; ``"none"``: masked), the causal streaming lifter."""
    from hdt_service.perception.lifter.pose_prior import lifter_input, load_pose_prior
    from hdt_service.perception.lifter.streaming import StreamingLifter
    from hdt_service.perception.tracking import JointFiller
    from hdt_service.skeleton.camera import normalize_screen

    prior = load_pose_prior(pose_prior)
    filler = JointFiller(fill_limit_s)
    stream = StreamingLifter(lifter, lookahead=0)
    out = []
    for k in range(len(px)):
        f = filler.fill(int(k * NS / FPS_DATA), px[k])
        out.append(stream.push(lifter_input(normalize_screen(f.keypoints, cam.res_w, cam.res_h), f.missing, prior)))
    return np.stack(out)


def bursts_and_jitter(clean: np.ndarray, rng: np.random.Generator, fraction: float = 0.2, mean_s: float = 0.5,
                      jitter_px: float = 3.0) -> np.ndarray:
    """``clean (T, 17, 3)`` with each joint missing (0, 0, 0) in bursts (geometric lengths, mean ``mean_s``)
    covering about ``fraction`` of its frames, and Gaussian jitter of ``jitter_px`` on the rest."""
    out = clean.copy()
    n = len(out)
    out[..., :2] += rng.normal(scale=jitter_px, size=(n, 17, 2))
    gone = np.stack([cover_in_bursts(rng, n, fraction, mean_s * FPS_DATA) for _ in range(17)], axis=1)
    out[gone] = 0.0
    return out


def accuracy(model: str, quick: bool) -> list[dict[str, Any]]:
    """P1 per condition (mean over actions) on the held-out subjects' 2D ground truth."""
    import torch
    from tqdm import tqdm

    from hdt_service.data.detections import detect, drop_and_jitter
    from hdt_service.data.h36m import load_2d
    from hdt_service.metrics.pose import mpjpe
    from hdt_service.perception.lifter.registry import load_lifter
    from hdt_service.skeleton.camera import cameras_for, load_cameras

    torch.set_num_threads(1)
    lifter = load_lifter(model)
    views = []
    loaded = {}  # folder -> (its 2D, its camera rig), read once
    for folder, subject, action in held_out_takes():
        world = _subject_3d(folder, subject)[action]
        if folder not in loaded:
            loaded[folder] = (load_2d(folder / "data_2d_h36m_gt.npz"), load_cameras(folder / "cameras.json"))
        d2, rig = loaded[folder]
        for c, cam in enumerate(cameras_for(subject, rig)):
            if quick and c > 0:
                continue
            px = d2.positions[subject][action][c][: len(world), :, :2].astype(np.float64)
            cam_xyz = cam.world_to_camera(world)
            views.append((action.split(" ")[0], cam, px, cam_xyz - cam_xyz[:, :1]))
    if quick:
        views = views[:2]
    conditions = [("clean 2D", None, 0.1, "pose_prior"),
                  ("20 % dropped + 3 px, fill 0.1 s, pose prior (service default)", "iid", 0.1, "pose_prior"),
                  ("20 % dropped + 3 px, fill 0.1 s, masked (--pose-prior none)", "iid", 0.1, "none"),
                  ("20 % dropped + 3 px, no fill, masked", "iid", 0.0, "none"),
                  ("20 % in 0.5 s bursts + 3 px, fill 0.1 s, pose prior", "bursts", 0.1, "pose_prior"),
                  ("20 % in 0.5 s bursts + 3 px, fill 0.1 s, masked", "bursts", 0.1, "none"),
                  ("head never seen (no eyes), pose prior", "nohead", 0.1, "pose_prior"),
                  ("head never seen (no eyes), masked", "nohead", 0.1, "none"),
                  ("detector model (detect), fill 0.1 s, pose prior", "detect", 0.1, "pose_prior"),
                  ("detector model (detect), fill 0.1 s, masked", "detect", 0.1, "none")]  # fmt: skip
    rows = []
    bar = tqdm(total=len(conditions) * len(views), desc=f"accuracy {model}", disable=not sys.stderr.isatty())
    for name, noise, fill, prior in conditions:
        rng = np.random.default_rng(0)
        per_action: dict[str, list[np.ndarray]] = {}
        frames = 0
        t0 = time.perf_counter()
        for action, cam, px, target in views:
            clean = np.concatenate([px, np.ones((len(px), 17, 1))], -1)
            if noise == "iid":
                seen = drop_and_jitter(clean, rng, drop=0.2, jitter_px=3.0).astype(np.float64)
            elif noise == "bursts":
                seen = bursts_and_jitter(clean, rng)
            elif noise == "nohead":
                seen = clean.copy()
                seen[:, H36M17.index("head")] = 0.0
            elif noise == "detect":
                seen = detect(px, rng).astype(np.float64)
            else:
                seen = clean
            pred = lift_like_the_service(lifter, cam, seen, fill, prior)
            per_action.setdefault(action, []).append(mpjpe(pred, target))
            frames += len(px)
            bar.update(1)
        rows.append({"model": model, "condition": name, "frames": frames,
                     "P1 mm": 1000 * float(np.mean([np.concatenate(v).mean() for v in per_action.values()])),
                     "ms/frame": 1000 * (time.perf_counter() - t0) / frames})  # fmt: skip
    bar.close()
    clean = rows[0]["P1 mm"]
    for r in rows:
        r["vs clean"] = f"{100 * (r['P1 mm'] / clean - 1):+.1f} %"
    return rows


def placement_vs_distance(model: str, frames: int) -> list[dict[str, Any]]:
    """Offline, the service's lifting path: reprojection root error and the lifted pose's scale at 2-5.5 m."""
    import torch

    from hdt_service.data.body import bone_lengths
    from hdt_service.perception.lifter.registry import load_lifter
    from hdt_service.perception.placement import FloorScale, place_by_reprojection

    torch.set_num_threads(1)
    lifter = load_lifter(model)
    clip = held_out_clips()[SWEEP_CLIP]
    rows = []
    for dist in (2.0, 3.0, 4.0, 5.5):
        cam = look_at("b", np.array([dist, 0.0, 1.3]), np.array([0.0, 0.0, 1.0]))
        w = in_place(clip, np.array([0.0, 0.0]), frames)
        px = np.concatenate([cam.project_world(w), np.ones((frames, 17, 1))], -1)
        pose = lift_like_the_service(lifter, cam, px, 0.1)
        est = cam.world_to_camera(place_by_reprojection(pose, px[..., :2], cam)[:, 0])
        floor = FloorScale(cam, ankle_height_m=ANKLE_HEIGHT_M)
        placed = [floor.place(p, k[:, :2], k[:, 2])[0] for p, k in zip(pose, px, strict=True)]
        est_fs = cam.world_to_camera(np.stack(placed))
        true = cam.world_to_camera(w[:, 0])
        size = bone_lengths(pose).sum(-1).mean() / bone_lengths(w).sum(-1).mean()
        err = np.linalg.norm(est - true, axis=-1)
        err_fs = np.linalg.norm(est_fs - true, axis=-1)
        rows.append({"camera distance m": dist, "reprojection: root error cm": 100 * float(err.mean()),
                     "along the optical axis cm": 100 * float((est[:, 2] - true[:, 2]).mean()),
                     "lifted size / true size": float(size),
                     "floor-scale: root error cm": 100 * float(err_fs.mean()),
                     "floor-scale: along axis cm": 100 * float((est_fs[:, 2] - true[:, 2]).mean())})  # fmt: skip
    return rows


# -------------------------------------------------------------------- main --
def plot(live: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for r in [r for r in live if r["placement"] == "reprojection"]:
        lat = np.sort(r["latency_ms"])
        a1.plot(lat, np.arange(1, len(lat) + 1) / len(lat), ls="-" if not r["nice"] else ":",
                label=f"{r['people']} person(s){', depth' if r['depth'] else ''}"
                      + (f", nice {r['nice']}" if r["nice"] else ""))  # fmt: skip
    a1.axvline(20, color="k", ls="--", lw=0.8, label="target p99 20 ms (1 person)")
    a1.set(xlabel="end-to-end latency, ms (frame time -> skeleton at the subscriber)", ylabel="fraction of skeletons",
           xscale="log", title="latency at 30 Hz")  # fmt: skip
    a1.legend(fontsize=8)
    for r in live:
        if r["people"] == 1 and not r["nice"]:
            e = np.sort(np.asarray(r["root_err_m"]) * 100)
            a2.plot(e, np.arange(1, len(e) + 1) / len(e), label="with depth" if r["depth"] else r["placement"])
    a2.axvline(5, color="g", ls="--", lw=0.8, label="target 5 cm (depth)")
    a2.axvline(15, color="r", ls="--", lw=0.8, label="target 15 cm (no depth)")
    a2.set(xlabel=f"root (pelvis) error, cm, camera {DISTANCE_M:.0f} m away", ylabel="fraction of frames",
           title="world placement, one person")  # fmt: skip
    a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(__doc__.splitlines()[0], argv)

    model = os.environ.get("HDT_BENCH_MODEL", "ac-hpe")
    # HDT_BENCH_SERVICE_NICE=-10: the live runs once more with the service at that priority (root only)
    extra_nice = int(os.environ.get("HDT_BENCH_SERVICE_NICE", "0"))
    nices = [0] + ([extra_nice] if extra_nice else [])
    frames = 90 if args.quick else 600
    clips = held_out_clips()
    cam = look_at("bench", np.array([DISTANCE_M, 0.0, 1.3]), np.array([0.0, 0.0, 1.0]))
    # a camera on the +x axis looks along -x; "lateral" is world y
    one = in_place(clips[LIVE_ONE], np.array([0.0, 0.0]), frames)[:, None]
    spots = zip(LIVE_THREE, LATERAL_3, strict=True)
    three = np.stack([in_place(clips[c], np.array([0.0, y]), frames) for c, y in spots], 1)
    live = []
    with tempfile.TemporaryDirectory(prefix="hdt-bench-perception-") as tmp:
        work = Path(tmp)
        depth_dir = work / "depth"
        depth_dir.mkdir()
        # the rendering is minutes of CPU: in a child at the lowest priority (the live runs stay at nice 0)
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=1, initializer=os.nice, initargs=(19,)) as pool:
            pool.submit(render_all, cam, one, depth_dir).result()
        dcost = depth_cost(depth_dir, cam, one)
        print(markdown_table(dcost))
        timeout = 120 + frames / FPS_LIVE * 3
        runs = [(nice, people, depth, "reprojection") for nice in nices
                for people, depth in ((one, None), (one, depth_dir), (three, None))]
        runs += [(0, one, None, "floor-scale"), (0, three, None, "floor-scale")]  # the placement without depth
        for nice, people, depth, placement in runs:
            r = run_live(work, cam, people, depth, model, timeout, nice, placement)
            live.append(r)
            print(f"live {r['people']}p depth={r['depth']} nice={nice} placement={placement}: p50 "
                  f"{r['e2e_p50_ms']:.1f} ms, p99 {r['e2e_p99_ms']:.1f} ms, cpu {r['cpu_cores']:.2f}, "
                  f"root {r['root_mean_cm']:.1f} cm", flush=True)  # fmt: skip
    os.nice(19)  # the long offline part: measured in ms/frame only as a side note, so it yields to others
    sweep = placement_vs_distance(model, 60 if args.quick else 300)
    print(markdown_table(sweep))
    acc = accuracy(model, args.quick)
    machine = machine_info(("torch", "eclipse-zenoh", "numpy"))
    machine["load_average_1min_at_end"] = round(os.getloadavg()[0], 2)
    # every run (all service priorities), without the per-frame arrays: render() derives its tables from this
    results = {"live": [{k: v for k, v in r.items() if k not in ("latency_ms", "root_err_m")} for r in live],
               "placement_vs_distance": sweep, "accuracy": acc, "depth_cost": dcost}  # fmt: skip
    body = render(results, machine, model, frames)
    out = write_outputs("perception", args, results, body, machine)
    if out is not None:
        plot([r for r in live if r["nice"] == 0], DOCS / "perception.png")
        print(f"wrote {out}")
    return 0


def render(results: dict[str, Any], machine: dict[str, Any], model: str, frames: int) -> str:
    """The markdown body of ``docs/benchmarks/perception.md`` from the results (``--json``) of a run."""
    runs, sweep, acc, dcost = (results[k] for k in ("live", "placement_vs_distance", "accuracy", "depth_cost"))
    placed = [r for r in runs if r["nice"] == 0]  # every placement, the service at the default priority
    live = [r for r in runs if r["placement"] == "reprojection"]  # the timing runs, at every priority
    live_rows = [{"service nice": r["nice"], "load avg": r["load_avg_1min"], "people": r["people"],
                  "depth": "yes" if r["depth"] else "no", "frames": r["frames"],
                  "skeletons": f"{r['skeletons']} / {r['expected']}", "tracks": r["tracks"],
                  "e2e p50 ms": r["e2e_p50_ms"], "e2e p99 ms": r["e2e_p99_ms"], "e2e max ms": r["e2e_max_ms"],
                  "in-service p99 ms": r["svc_p99_ms"], "CPU (cores)": r["cpu_cores"],
                  "CPU ms / frame": r["cpu_ms_per_frame"]} for r in live]  # fmt: skip
    place_rows = [{"people": r["people"], "placement": "depth (--depth)" if r["depth"] else r["placement"],
                   "camera distance m": f"{r['distance_m'][0]:.2f}-{r['distance_m'][1]:.2f}",
                   "root mean cm": r["root_mean_cm"], "root median cm": r["root_median_cm"],
                   "root p95 cm": r["root_p95_cm"], "P1 of published mm": r["p1_mm"],
                   "CPU ms / frame": r["cpu_ms_per_frame"], "skeletons": f"{r['skeletons']} / {r['expected']}"}
                  for r in placed]  # fmt: skip
    for rows in (live_rows, place_rows, acc):
        print(markdown_table(rows))
    return body_markdown(model, frames, live_rows, place_rows, sweep, acc, live, machine, dcost, placed)


def body_markdown(model, frames, live_rows, place_rows, sweep, acc, live, machine, dcost, placed) -> str:
    clean, iid = acc[0]["P1 mm"], acc[1]["P1 mm"]
    met = lambda ok: "met" if ok else "**not met**"  # noqa: E731
    rise = 100 * (iid / clean - 1)
    depth_p = live[1]
    timing = []
    for k in range(0, len(live), 3):
        one_p, three_p = live[k], live[k + 2]
        at = f" (service at nice {one_p['nice']})" if one_p["nice"] else ""
        timing.append(f"| one person at 30 Hz: p99 end-to-end <= 20 ms{at} | {one_p['e2e_p99_ms']:.1f} ms "
                      f"(load {one_p['load_avg_1min']}) | {met(one_p['e2e_p99_ms'] <= 20)} |")
        timing.append(f"| one person: under one core{at} | {one_p['cpu_cores']:.2f} cores, "
                      f"{one_p['cpu_ms_per_frame']:.1f} ms CPU per frame | {met(one_p['cpu_cores'] < 1)} |")
        ok3 = three_p["skeletons"] >= 0.99 * three_p["expected"] and three_p["e2e_p99_ms"] <= 1000 / 30
        timing.append(f"| three people at 30 Hz in real time (every skeleton, p99 under one frame, 33 ms){at} | "
                      f"{three_p['skeletons']} / {three_p['expected']} skeletons, p99 {three_p['e2e_p99_ms']:.1f} ms, "
                      f"{three_p['cpu_cores']:.2f} cores, {three_p['cpu_ms_per_frame']:.1f} ms CPU per frame | "
                      f"{met(ok3)} |")
    one_p, three_r = live[0], live[2]
    floor_p = next(r for r in placed if r["placement"] == "floor-scale" and r["people"] == 1)
    floor_3 = next(r for r in placed if r["placement"] == "floor-scale" and r["people"] == 3)
    near = [r for r in sweep if 2.0 <= r["camera distance m"] <= 4.0]

    def worst_24(how: str) -> float:
        return max(r[f"{how}: root error cm"] for r in near)

    def sweep_24(how: str) -> str:
        return " / ".join(f"{r[f'{how}: root error cm']:.1f}" for r in near) + " cm at " + \
            " / ".join(f"{r['camera distance m']:g}" for r in near) + " m"

    sizes = [r["lifted size / true size"] for r in sweep]
    size_lo, size_hi = min(sizes), max(sizes)
    along = [r["along the optical axis cm"] for r in sweep]
    along_lo, along_hi = min(along), max(along)
    timing_rows = "\n".join(timing)
    three_names = ", ".join(f"`{c.split()[1]}`" for c in LIVE_THREE)
    return f"""Lifter: `{model}` (shipped, causal stream). Load average (1 min) at the end of the run:
{machine['load_average_1min_at_end']} on this 2-core machine (the benchmark's own processes count: a load near 1
means nothing else ran).

How it is measured: see the docstring of `bench/perception.py`. In short: held-out real motion capture
(the lifters' test subjects; one person: T07 `{LIVE_ONE.split()[1]}`, three: {three_names}; each take looped)
played in place 3 m from a bench camera, written as OpenPose BODY_25 JSON, streamed by
`hdt serve perception --source openpose:DIR --fps 30` in its own process; this process is the Zenoh
subscriber. End-to-end latency = arrival at the subscriber - the frame's nominal capture time. CPU =
the perception process's user + system time over the streaming window (1.0 = one core).
{frames} frames (20 s at 30 Hz) per run.

## Latency and CPU at 30 Hz

{markdown_table(live_rows)}
`in-service p99`: the `latency_s` the service writes into each message (frame time -> its publish call),
without Zenoh and the subscriber. `CPU ms / frame` is the figure the machine's load changes least: the
work one frame needs; the latencies are what this shared machine's scheduler made of it at the load
average shown (2 cores; a load of 19 means about ten runnable threads per core), where a frame that
needs 6 ms of CPU can wait tens of milliseconds for a core.

## World placement (root = pelvis)

{markdown_table(place_rows)}
What the depth path costs per frame, on this machine (CPU time, `time.process_time`):

{markdown_table(dcost)}
With `--depth` a frame costs the lifter's few ms plus these. The service reads only the rows of the
frame's pelvis and hips (decompression stops after the last one; `DepthFrames.rows_for`), on a thread
of its own, two frames ahead of the frame, and waits for the image only where the frame's poses are
placed, after the lift: the decode runs beside the lifting of the frames before (read and lift in
series had needed more than a 33 ms period, and the run fell behind). At 30 Hz a 1000 x 1000 PNG read
whole is {dcost[0]['CPU ms / frame'] * 30 / 1000:.2f} of a core, those rows
{dcost[1]['CPU ms / frame'] * 30 / 1000:.2f}. A camera driver hands the image over in memory, without
the decode; `.npy` files cost what the fourth row says.

Depth images are rendered from the true 3D (a body of spheres along the bones, a wall at 7 m, noise of
sigma 0.0015 z^2 and 1 % holes; the docstring has the radii), 16-bit PNG millimetres, read by the
service through `--depth DIR` (files matched to frames by name).

Placement without depth against distance (offline, the same lifting path, T07 `{SWEEP_CLIP.split()[1]}` in place
and looped, clean 2D; `floor-scale` with the service's defaults):

{markdown_table(sweep)}
Reprojection can only be as right as the lifted pose's metric size: the root depth error is the size
error times the distance. Here the lifted person is {size_lo:.2f}-{size_hi:.2f} of the true size (2D alone
cannot tell a tall person far away from a short one near; the lifter falls back on the sizes it was trained
on), so the root lands {along_lo:+.0f} to {along_hi:+.0f} cm off along the optical axis (negative: nearer
the camera than the person).
`floor-scale` (`hdt_service.perception.placement.FloorScale`) scales the pose per track so that the
pelvis lies as far from the camera, horizontally, as the point where the pixel ray of the foot on the
floor meets the plane `ankle_height_m` above it (`contact="over-foot"`), that factor mixed 65:35 with
the lifter's own size (`lifter_weight=0.35`); its parameters were chosen on other clips and cameras
(`bench/placement_validation.py`), not on these.

## Accuracy with clean and noisy 2D (test subjects T03, T07; four cameras; P1 = MPJPE, mean over actions)

{markdown_table(acc)}
The service's path: `JointFiller` (missing joints held for up to the fill limit), the lifter's input
(`pose_prior.lifter_input`: a joint reported missing shown at the 2D pose prior's conditional mean, or
masked with `--pose-prior none`), the causal `StreamingLifter`; 2D noise seeded (`numpy` generator 0,
the same draws for the prior's row and the masked one).

## Targets

| target | measured | |
|---|---|---|
{timing_rows}
| root error <= 15 cm without depth (3 m), `--placement reprojection` | mean {one_p['root_mean_cm']:.1f} cm \
| {met(one_p['root_mean_cm'] <= 15)} |
| the same, three people (3 m) | mean {three_r['root_mean_cm']:.1f} cm | {met(three_r['root_mean_cm'] <= 15)} |
| the same at 2-4 m (offline, table above) | {sweep_24('reprojection')} | {met(worst_24('reprojection') <= 15)} |
| root error <= 15 cm without depth (3 m), `--placement floor-scale` | mean {floor_p['root_mean_cm']:.1f} cm \
(other clips and cameras: `bench/placement_validation.py`) | {met(floor_p['root_mean_cm'] <= 15)} |
| the same, three people (3 m) | mean {floor_3['root_mean_cm']:.1f} cm | {met(floor_3['root_mean_cm'] <= 15)} |
| the same at 2-4 m (offline, table above) | {sweep_24('floor-scale')} | {met(worst_24('floor-scale') <= 15)} |
| root error <= 5 cm with depth (3 m) | mean {depth_p['root_mean_cm']:.1f} cm | {met(depth_p['root_mean_cm'] <= 5)} |
| 20 % dropped + 3 px: P1 <= +15 % over clean | {rise:+.1f} % ({clean:.1f} -> {iid:.1f} mm) | {met(rise <= 15)} |
"""


if __name__ == "__main__":
    raise SystemExit(main())
