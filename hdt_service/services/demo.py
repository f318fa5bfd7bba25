"""``hdt demo``: the whole loop on this one machine, on the bundled sample.

1. **Lifters offline**: every shipped lifter (``models/``) is scored with
   ``hdt eval h36m --model`` semantics on the bundled sample's held-out subject
   (S9, 4 cameras) -> ``<out>/eval/<model>/`` (per-action plots on one y scale) and
   ``<out>/eval/models.png`` (the models side by side); a progress bar over the models.
2. **Live twin**: in one process, the twin service (hub, embedded Zenoh
   default), the perception service (ac-hpe, causal stream with cached
   keys/values, reprojection placement)
   and a Rerun recorder, all on real Zenoh sessions; the sample's 2D keypoints of
   one camera are published at 50 Hz as a camera would. The demo measures what
   came out the other end: world-frame skeletons against the ground truth
   (absolute and root-relative error), end-to-end latency, and the twin snapshot.
3. **Simulation**: episodes of the three HRC tasks in the gymnasium env with the
   scripted policy and the HMM worker -> success, collisions, minimum separation.

Before any of it, the hub's port is checked (:func:`hub_settings`). Everything lands in ``<out>``
(default ``runs/demo``); ``summary.md`` says what was measured, ``summary.json`` also which build
(version, commit) ran when.
"""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from hdt_service.config import Settings

log = logging.getLogger("hdt.demo")
REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "pose_data" / "sample"


@dataclass
class DemoResult:
    """What the demo measured (mm, ms, counts); written as ``summary.json``.

    ``run``: which build ran and when (``version``, ``commit``, ``started`` and ``finished`` as
    ISO 8601 UTC, ``seconds``).
    """

    run: dict[str, Any] = field(default_factory=dict)
    lifters: dict[str, dict[str, float]] = field(default_factory=dict)
    live: dict[str, Any] = field(default_factory=dict)
    sim: dict[str, dict[str, float]] = field(default_factory=dict)


# --------------------------------------------------------------- 1. lifters --


def evaluate_lifters(out: Path, sample: Path, subject: str = "S9", progress: bool = True
                     ) -> dict[str, dict[str, float]]:  # fmt: skip
    """Score every shipped lifter on ``subject`` of ``sample``; ``{model: mean metrics (mm)}``.

    Writes ``<out>/eval/<model>/`` (every ``per_action.png`` on one y scale, so the bars compare across
    models) and ``<out>/eval/models.png`` (P1 per action, one bar per model). ``progress``: a bar
    over the models on stderr.
    """
    from tqdm import tqdm

    from hdt_service.data.h36m import load_2d, load_3d
    from hdt_service.eval import h36m as ev
    from hdt_service.eval.report import axis_top_mm, plot_models, write_report
    from hdt_service.perception.lifter.registry import KNOWN, load_lifter, models_dir
    from hdt_service.skeleton.camera import load_cameras

    gt = load_3d(sample / "data_3d_h36m.npz")
    d2 = load_2d(sample / "data_2d_h36m_gt.npz")
    rig = load_cameras(sample / "cameras.json")
    shipped = [name for name in KNOWN if (models_dir() / f"{name}.pt").is_file()]
    for name in sorted(set(KNOWN) - set(shipped)):
        log.warning("lifter %s is not shipped in %s; skipped", name, models_dir())
    evals: dict[str, ev.EvalResult] = {}
    bar = tqdm(shipped, desc="1/3 lifters", unit="model", disable=not progress)
    for name in bar:
        bar.set_postfix_str(name)
        clips = ev.score_lifter(gt, d2, rig, [subject], [0, 1, 2, 3], load_lifter(name), progress=False)
        per_action, mean = ev.aggregate(clips)
        inputs = {"data_3d": str(sample / "data_3d_h36m.npz"), "model": name, "subjects": [subject],
                  "cameras": [0, 1, 2, 3]}  # fmt: skip
        evals[name] = ev.EvalResult(per_action, mean, inputs)
        log.info("lifter %-12s P1 %.1f mm  P2 %.1f mm", name, mean["p1_mm"], mean["p2_mm"])
    top = axis_top_mm(list(evals.values()))
    for name, result in evals.items():
        write_report(result, out / "eval" / name, f"{name} on {subject}", ymax=top)
    if evals:
        plot_models(evals, out / "eval" / "models.png", title=f"P1 (MPJPE) per action on {subject}, by model")
    return {name: dict(r.mean) for name, r in evals.items()}


# ------------------------------------------------------------ 2. live twin --


DEFAULT_PORT = 7447
"""Zenoh's standard port: the demo's hub listens there unless told otherwise or it is taken."""


class DemoError(ValueError):
    """The demo cannot start as asked; the message names the flag or variable to change."""


def _tcp_host_port(endpoint: str) -> tuple[str, int] | None:
    """``(host, port)`` of an IPv4/hostname ``tcp/HOST:PORT`` endpoint, else None (not checked)."""
    m = re.fullmatch(r"tcp/([^:/\[\]]+):(\d+)", endpoint.strip())
    return (m[1], int(m[2])) if m else None


def hub_settings(port: int | None) -> Settings:
    """The demo hub's settings, checked before any work is done.

    ``port`` (``--port``), else ``HDT_ZENOH_LISTEN``: the user chose it, so a taken port is a
    :class:`DemoError` that says which flag to change. Else :data:`DEFAULT_PORT`, or a free port
    when that one is taken (a warning says which).
    """
    from hdt_service.twin.ports import free_tcp_port, port_free

    taken = "is taken (is zenohd or `hdt serve twin` running?)"
    base = Settings()
    if port is None and not base.zenoh_listen:
        port = DEFAULT_PORT
        if not port_free(port):
            port = free_tcp_port()
            log.warning("tcp/127.0.0.1:%d %s: the demo's hub uses port %d", DEFAULT_PORT, taken, port)
    elif port is not None:
        if not port_free(port):
            raise DemoError(f"tcp/127.0.0.1:{port} {taken}: pass a free --port, or leave --port out and the demo "
                            "picks one")  # fmt: skip
    elif (hp := _tcp_host_port(base.zenoh_listen[0])) is not None and not port_free(hp[1], hp[0]):
        raise DemoError(f"HDT_ZENOH_LISTEN={base.zenoh_listen[0]} {taken}: pass a free --port, or unset "
                        "HDT_ZENOH_LISTEN and the demo picks one")  # fmt: skip
    if port is not None:
        return base.model_copy(update={"zenoh_listen": [f"tcp/127.0.0.1:{port}"], "zenoh_connect": []})
    return base


def live_twin(out: Path, sample: Path, subject: str = "S9", action: str = "Reach", camera: int = 0,
              hub: Settings | None = None) -> dict[str, Any]:  # fmt: skip
    """Run twin + perception + Rerun recorder on real Zenoh sessions and stream one clip's 2D through them.

    ``hub``: the hub's settings (:func:`hub_settings`; default: ``hub_settings(None)``).
    """
    from hdt_service.data.h36m import load_2d, load_3d
    from hdt_service.metrics.pose import mpjpe
    from hdt_service.perception.lifter.registry import load_lifter
    from hdt_service.services.perception import PerceptionService
    from hdt_service.services.twin import TwinService
    from hdt_service.skeleton.camera import load_cameras
    from hdt_service.twin import schema as s
    from hdt_service.twin.bus import Bus
    from hdt_service.viz.live import VizOptions
    from hdt_service.viz.live import run as viz_run

    gt = load_3d(sample / "data_3d_h36m.npz")[subject][action].astype(np.float64)
    kp2d = load_2d(sample / "data_2d_h36m_gt.npz").positions[subject][action][camera]
    cam = load_cameras(sample / "cameras.json")[subject][camera]
    hub = hub if hub is not None else hub_settings(None)
    endpoint = (hub.zenoh_listen or ["tcp/127.0.0.1:7447"])[0]
    node = hub.model_copy(update={"zenoh_listen": [], "zenoh_connect": [endpoint]})

    received: dict[int, tuple[np.ndarray, int]] = {}  # source t_ns -> (joints, receive t_ns)
    lock = threading.Lock()
    stop_viz = threading.Event()
    rrd = out / "live.rrd"
    stop_services = threading.Event()
    with Bus(hub, service="twin", hub=True) as hub_bus, Bus(node, service="perception") as perc_bus:
        twin = TwinService(hub, hub_bus)
        perc = PerceptionService(node, perc_bus, lifter=load_lifter("ac-hpe"), cameras={cam.id: cam})
        hub_bus.declare_alive("twin")
        perc_bus.declare_alive("perception")
        services = [threading.Thread(target=svc.run, args=(stop_services,), daemon=True) for svc in (twin, perc)]
        for t in services:
            t.start()

        def on_skeleton(d) -> None:
            with lock:
                received[d.message.t_ns] = (d.message.joints_array(), d.t_recv_ns)

        twin.bus.subscribe(twin.bus.keys.skeleton("0"), on_skeleton, expected=s.Skeleton)
        viz = threading.Thread(target=viz_run, args=(node, VizOptions(save=rrd), stop_viz), daemon=True)
        viz.start()
        time.sleep(1.5)  # let the sessions meet and the subscriptions propagate
        pub = twin.bus.publisher(twin.bus.keys.keypoints2d("0"))
        period = 1 / 50
        t_start = time.monotonic()
        sent: list[int] = []
        for i, px in enumerate(kp2d[: len(gt)]):
            t_ns = time.time_ns()
            msg = s.Keypoints2D(
                t_ns=t_ns, seq=i + 1, frame=f"camera:{cam.id}", track="0", camera=cam.id,
                keypoints=px[:, :2].tolist(), confidence=[1.0] * 17, res_w=cam.res_w, res_h=cam.res_h,
            )  # fmt: skip
            pub.put(msg)
            sent.append(t_ns)
            time.sleep(max(0.0, t_start + (i + 1) * period - time.monotonic()))
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            with lock:
                if len(received) >= len(sent):
                    break
            time.sleep(0.05)
        snapshot = twin.snapshot()
        stats = perc.stats()
        stream = f"{perc.stream_mode} stream, look-ahead {perc.lookahead} frames"
        stop_services.set()
        for t in services:
            t.join(timeout=5)
        perc.close()
        twin.close()
    stop_viz.set()
    viz.join(timeout=10)

    (out / "twin_snapshot.json").write_bytes(s.encode(snapshot))
    frames = [i for i, t in enumerate(sent) if t in received]
    if not frames:
        raise RuntimeError(f"no skeleton came back from the perception service (stats {stats})")
    pred = np.stack([received[sent[i]][0] for i in frames])
    target = gt[frames]
    latency_ms = np.array([(received[sent[i]][1] - sent[i]) / 1e6 for i in frames])
    return {
        "clip": f"{subject} {action} camera {camera} ({cam.id})",
        "frames_sent": len(sent),
        "skeletons_received": len(frames),
        "world_mpjpe_mm": float(mpjpe(pred, target, root=None).mean() * 1000),
        "root_relative_mpjpe_mm": float(mpjpe(pred, target).mean() * 1000),
        "pelvis_error_mm": float(np.linalg.norm(pred[:, 0] - target[:, 0], axis=-1).mean() * 1000),
        "latency_ms_p50": float(np.percentile(latency_ms, 50)),
        "latency_ms_p99": float(np.percentile(latency_ms, 99)),
        "perception_stats": stats,
        "perception_stream": stream,
        "twin_streams": sorted(snapshot.streams),
        "rerun_recording": str(rrd),
    }


# ----------------------------------------------------------- 3. simulation --


def simulate(episodes: int = 5, seed: int = 0) -> dict[str, dict[str, float]]:
    """Scripted controller, HMM worker, ``episodes`` per task; rates and means per task."""
    import gymnasium

    import hdt_service.sim  # noqa: F401  (registers the envs)
    from hdt_service.eval.episodes import run_episodes, summarise
    from hdt_service.planning.reference import ScriptedController
    from hdt_service.sim import ENV_IDS

    out: dict[str, dict[str, float]] = {}
    for env_id in ENV_IDS:
        env = gymnasium.make(env_id, human="hmm")
        m = summarise(run_episodes(env, ScriptedController(env.unwrapped.cfg), range(seed, seed + episodes)))
        env.close()
        out[env_id] = {k: m[k] for k in ("episodes", "success_rate", "collision_rate", "overtime_rate", "mean_steps",
                                         "min_d_rh_m")}
        log.info("sim %-20s success %.0f %%  collision %.0f %%", env_id, 100 * out[env_id]["success_rate"],
                 100 * out[env_id]["collision_rate"])  # fmt: skip
    return out


# ---------------------------------------------------------------- summary --


def summary_markdown(res: DemoResult) -> str:
    """The human-readable summary of one demo run."""
    run = res.run
    lines = ["# hdt demo", "", f"hdt {run.get('version')} (commit {run.get('commit') or 'unknown'}), started "
             f"{run.get('started')}, {run.get('seconds', 0):.0f} s", "",
             "## 1. Lifters on the bundled sample (S9, 4 cameras, camera frame)", "",
             "| model | P1 mm | P2 mm | N-MPJPE mm | MPJVE mm/frame |", "|---|---|---|---|---|"]  # fmt: skip
    for name, m in res.lifters.items():
        lines.append(f"| {name} | {m['p1_mm']:.1f} | {m['p2_mm']:.1f} | {m['n_mpjpe_mm']:.1f} | {m['mpjve_mm']:.2f} |")
    if res.lifters:
        lines += ["", "Per action: `eval/<model>/per_action.png` (one y scale for all models), side by side: "
                  "`eval/models.png`."]  # fmt: skip
    lv = res.live
    lines += ["", "## 2. Live twin (real Zenoh sessions: keypoints2d -> perception -> skeleton -> twin)", ""]
    if lv:
        lines += [
            f"- clip: {lv['clip']}; lifter ac-hpe, {lv['perception_stream']}; {lv['frames_sent']} frames sent at "
            "50 Hz, "
            f"{lv['skeletons_received']} world skeletons received",
            f"- world-frame error (placement included): {lv['world_mpjpe_mm']:.1f} mm; "
            f"root-relative: {lv['root_relative_mpjpe_mm']:.1f} mm; pelvis position: {lv['pelvis_error_mm']:.1f} mm",
            f"- keypoints-published to skeleton-received latency: p50 {lv['latency_ms_p50']:.1f} ms, "
            f"p99 {lv['latency_ms_p99']:.1f} ms",
            f"- twin streams: {', '.join(lv['twin_streams'])}",
            f"- Rerun recording: `{lv['rerun_recording']}` (open with `rerun {lv['rerun_recording']}`)",
        ]
    lines += ["", "## 3. Simulation (HMM worker; the scripted reference policy follows the task stages and "
              "ignores the worker, so its collisions show what a planner must avoid)", "",
              "| env | episodes | success | collision | overtime | mean steps | min d_rh m |",
              "|---|---|---|---|---|---|---|"]  # fmt: skip
    for env_id, m in res.sim.items():
        lines.append(f"| {env_id} | {m['episodes']} | {m['success_rate']:.0%} | {m['collision_rate']:.0%} | "
                     f"{m['overtime_rate']:.0%} | {m['mean_steps']:.0f} | {m['min_d_rh_m']:.3f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def run(out: Path, episodes: int = 5, port: int | None = None, sample: Path = SAMPLE, progress: bool = True
        ) -> DemoResult:  # fmt: skip
    """All three parts; writes ``summary.json`` and ``summary.md`` into ``out``.

    The hub's port is checked first (:func:`hub_settings`): a taken port the user chose is a
    :class:`DemoError` before any work.
    """
    from hdt_service import build_info

    hub = hub_settings(port)
    out.mkdir(parents=True, exist_ok=True)
    started, t0 = datetime.now(UTC), time.monotonic()
    res = DemoResult(run={**build_info(), "started": started.isoformat(timespec="seconds")})
    log.info("1/3 lifters on %s", sample)
    res.lifters = evaluate_lifters(out, sample, progress=progress)
    log.info("2/3 live twin over Zenoh")
    res.live = live_twin(out, sample, hub=hub)
    log.info("3/3 simulation, %d episodes per task", episodes)
    res.sim = simulate(episodes)
    res.run.update(finished=datetime.now(UTC).isoformat(timespec="seconds"), seconds=round(time.monotonic() - t0, 1))
    (out / "summary.json").write_text(json.dumps(asdict(res), indent=1))
    (out / "summary.md").write_text(summary_markdown(res))
    return res
